"""Rolling shutter: row times, deskewing, the image velocity, and the pipeline's correction."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from scanner.errors import BadParameter
from scanner.pipeline import Pipeline, PipelineConfig
from scanner.shutter import deskew_px, image_velocity_px_s, row_times_s
from tests.scanner.synth import TagSpec, background, draw_tag

# (row, height, readout s, expected time s): the middle row is the frame's time.
ROW_TIMES = [
    (0.0, 1000, 0.03, -0.015),
    (500.0, 1000, 0.03, 0.0),
    (1000.0, 1000, 0.03, 0.015),
    (250.0, 1000, 0.0, 0.0),
]


@pytest.mark.parametrize("row, height, readout, expected", ROW_TIMES)
def test_row_times_count_from_the_middle_row(row, height, readout, expected) -> None:
    assert row_times_s(np.array([row]), height, readout)[0] == pytest.approx(expected)


def test_deskew_moves_each_point_back_along_the_motion_by_its_own_time() -> None:
    pts = np.array([[10.0, 20.0], [30.0, 40.0]])
    out = deskew_px(pts, np.array([-0.01, 0.02]), (100.0, -50.0))
    assert out.tolist() == [[11.0, 19.5], [28.0, 41.0]]


# (before, now, dt s, expected px/s): the median of the shared tags; none shared, or no time, gives None.
VELOCITIES = [
    ({"a": (0.0, 0.0)}, {"a": (1.0, 2.0)}, 0.1, (10.0, 20.0)),
    ({"a": (0.0, 0.0), "b": (5.0, 5.0), "c": (9.0, 9.0)}, {"a": (1.0, 0.0), "b": (6.0, 5.0), "c": (19.0, 9.0)},
     0.5, (2.0, 0.0)),
    ({"a": (0.0, 0.0)}, {"b": (1.0, 2.0)}, 0.1, None),
    ({"a": (0.0, 0.0)}, {"a": (1.0, 2.0)}, 0.0, None),
]


@pytest.mark.parametrize("before, now, dt, expected", VELOCITIES)
def test_image_velocity_is_the_median_shared_displacement_over_time(before, now, dt, expected) -> None:
    got = image_velocity_px_s(before, 1.0, now, 1.0 + dt)
    assert got == (pytest.approx(expected) if expected is not None else None)


W, H = 1920, 1080
READOUT_S = 0.03
SPEED_PX_S = (0.0, 900.0)  # the ground moving down the image
TAGS = {"RS-1": (700.0, 250.0), "RS-2": (1250.0, 820.0)}  # scene positions at t = 0


def _scene() -> np.ndarray:
    img = background(W, H + 400, seed=4)
    for name, (x, y) in TAGS.items():
        draw_tag(img, TagSpec(name, (x, y + 200.0), 5.0, 17.0))
    return img


def _frame(scene: np.ndarray, t_s: float, readout_s: float) -> np.ndarray:
    """What a rolling-shutter camera sees at `t_s`: row r shows the ground at t_s + its row time."""
    rows = np.arange(H, dtype=np.float32)
    t = t_s + (rows / H - 0.5) * readout_s
    map_y = np.repeat((rows - SPEED_PX_S[1] * t + 200.0)[:, None], W, axis=1).astype(np.float32)
    map_x = np.repeat(np.arange(W, dtype=np.float32)[None, :], H, axis=0)
    return cv2.remap(scene, map_x, map_y, cv2.INTER_LINEAR)


def _positions(readout_s: float, frames: list[tuple[np.ndarray, float]]) -> dict[str, tuple[float, float]]:
    pipe = Pipeline(PipelineConfig(readout_s=readout_s))
    result = None
    for i, (img, t) in enumerate(frames):
        result = pipe.process_frame(img, None, i, t)
    assert result is not None
    return {d.id: d.position_px for d in result.detections}


def test_the_pipeline_undoes_the_rolling_shutters_stretch_from_the_second_frame_on() -> None:
    """Two tags 570 rows apart read 570 · 900 · 0.03 / 1080 ≈ 14 px further apart under a
    30 ms readout; told the readout, the pipeline measures the motion between two frames and
    puts both where they lay at the second frame's time."""
    scene = _scene()
    frames = [(_frame(scene, t, READOUT_S), t) for t in (0.0, 0.1)]
    truth = {k: (x, y + SPEED_PX_S[1] * 0.1) for k, (x, y) in TAGS.items()}
    true_dy = truth["RS-2"][1] - truth["RS-1"][1]
    raw = _positions(0.0, frames)
    fixed = _positions(READOUT_S, frames)
    assert raw["RS-2"][1] - raw["RS-1"][1] - true_dy > 10.0  # the stretch is there
    for k in TAGS:
        assert math.dist(fixed[k], truth[k]) < 0.5, (k, fixed[k], truth[k])
    # One frame alone gives no motion: nothing is moved.
    assert _positions(READOUT_S, frames[:1]) == _positions(0.0, frames[:1])


@pytest.mark.parametrize("readout_s", [-0.01, 1.5, math.nan])
def test_a_readout_outside_0_to_1000_ms_is_refused(readout_s) -> None:
    with pytest.raises(BadParameter, match="readout"):
        PipelineConfig(readout_s=readout_s)
