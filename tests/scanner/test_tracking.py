"""Frame-to-frame tracking: a tag read in the last frame is looked for where the motion puts it."""

from __future__ import annotations

import numpy as np
import pytest

from scanner.decode import DecodeConfig, candidate_boxes, downscaled
from scanner.pipeline import Pipeline, PipelineConfig
from scanner.tracking import Track, frame_motion_px, predicted_boxes
from tests.scanner.synth import TagSpec, draw_tag


def test_motion_is_the_median_of_the_tags_seen_twice() -> None:
    prev = [Track("A", (100.0, 100.0), 80.0), Track("B", (500.0, 100.0), 80.0), Track("C", (900.0, 100.0), 80.0)]
    assert frame_motion_px(prev, {"A": (90.0, 130.0), "B": (491.0, 131.0), "C": (870.0, 100.0)}) == (-10.0, 30.0)
    assert frame_motion_px(prev, {"X": (1.0, 1.0)}) is None


def test_predicted_boxes() -> None:
    prev = [Track("A", (1000.0, 500.0), 80.0), Track("B", (300.0, 500.0), 80.0), Track("C", (50.0, 500.0), 80.0)]
    boxes = predicted_boxes(prev, {"A": (900.0, 520.0)}, 1920, 1080)
    # B moved by (−100, +20); C's centre left the frame
    half = 1.2 * 80 + 24
    assert boxes == [("B", (int(200 - half), int(520 - half), int(200 + half) + 1, int(520 + half) + 1))]
    assert predicted_boxes(prev, {}, 1920, 1080) == []


def _textured(seed: int, shift_px: int) -> np.ndarray:
    """Ground of 8 px blocks with ~100 grey levels of range: it sets the candidate threshold high."""
    rng = np.random.default_rng(seed)
    blocks = rng.integers(70, 190, (2160 // 8, 3840 // 8 + 200)).astype(np.uint8)
    img = np.kron(blocks, np.ones((8, 8), np.uint8))
    return np.ascontiguousarray(img[:, shift_px:shift_px + 3840])


def _frame(shift_px: int, faint: bool) -> tuple[np.ndarray, dict[str, tuple[float, float]]]:
    img = _textured(1, shift_px)
    truth = {}
    for i, (x, y) in enumerate([(900.0, 700.0), (1800.0, 1400.0), (2600.0, 600.0), (3300.0, 1500.0)]):
        spec = TagSpec(f"SB-T{i}", (x - shift_px, y), 5.0, 25.0 * i)
        draw_tag(img, spec)
        truth[spec.payload] = spec.center_px
    if faint:  # the first tag under glare: ~45 grey levels of print contrast left
        x, y = truth["SB-T0"]
        roi = img[int(y) - 110:int(y) + 110, int(x) - 110:int(x) + 110]
        roi[...] = (180 + roi.astype(np.float32) * 0.18).astype(np.uint8)
    return img, truth


@pytest.mark.parametrize("track", [True, False])
def test_a_tag_that_fades_is_found_where_the_motion_puts_it(track: bool) -> None:
    pipe = Pipeline(PipelineConfig(tag_size_m=0.2, decode=DecodeConfig(track=track)))
    first, truth = _frame(0, faint=False)
    assert sorted(d.id for d in pipe.process_frame(first, frame_index=0).detections) == sorted(truth)
    second, truth = _frame(400, faint=True)
    x, y = truth["SB-T0"]
    # the faded tag is no candidate of its own any more ...
    assert not any(x0 <= x <= x1 and y0 <= y <= y1
                   for x0, y0, x1, y1 in candidate_boxes(downscaled(downscaled(second, 2), 2), 3840, 2160))
    r = pipe.process_frame(second, frame_index=1)
    found = {d.id for d in r.detections}
    if track:  # ... but the tracked box, moved by the other tags' motion, reads it
        assert found == set(truth) and "track" in r.decode_passes
    else:  # the mechanism is what finds it
        assert found == set(truth) - {"SB-T0"}
