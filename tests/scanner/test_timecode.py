"""The burnt-in capture timecode: round trip through the stream's JPEG, damage rejected,
no QR tag read in it, and the vehicle-time lookup it keys."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from scanner.decode import ZxingDecoder
from scanner.telemetry import MissionTracker
from scanner.timecode import CELLS, cell_px, draw_timecode, read_timecode, region_px
from sitl.stream import StreamConfig

STREAM_QUALITY = StreamConfig.__dataclass_fields__["jpeg_quality"].default


def jpeg_round_trip(image: np.ndarray, quality: int = STREAM_QUALITY) -> np.ndarray:
    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, quality])
    assert ok
    return cv2.imdecode(buf, cv2.IMREAD_COLOR)


def scenery(h: int, w: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return cv2.GaussianBlur((rng.random((h, w, 3)) * 255).astype(np.uint8), (5, 5), 0)


@pytest.mark.parametrize("w, h", [(1920, 1080), (3840, 2160), (640, 360)])
@pytest.mark.parametrize("value", [0, 1, 123_456_789, 0xFFFFFFFF])
def test_round_trip_through_jpeg_at_the_stream_quality(w: int, h: int, value: int) -> None:
    frame = draw_timecode(scenery(h, w), value)
    assert read_timecode(jpeg_round_trip(frame)) == value
    assert read_timecode(cv2.cvtColor(jpeg_round_trip(frame), cv2.COLOR_BGR2GRAY)) == value
    assert read_timecode(jpeg_round_trip(frame, quality=50)) == value


def test_the_code_stays_in_its_corner_strip() -> None:
    frame = draw_timecode(np.full((1080, 1920, 3), 128, np.uint8), 42)
    strip_w, strip_h = region_px(1920)
    assert (strip_w, strip_h) == (CELLS * cell_px(1920), cell_px(1920)) == (384, 8)
    assert np.all(frame[strip_h:] == 128) and np.all(frame[:, strip_w:] == 128)


def test_frames_without_a_code_and_corrupted_codes_are_rejected() -> None:
    assert read_timecode(scenery(1080, 1920)) is None
    assert read_timecode(np.zeros((1080, 1920, 3), np.uint8)) is None
    assert read_timecode(np.full((1080, 1920, 3), 255, np.uint8)) is None
    assert read_timecode(np.zeros((8, 8), np.uint8)) is None  # too small to carry one
    c = cell_px(1920)
    good = draw_timecode(scenery(1080, 1920), 987_654_321)
    for cell in (0, 3, 10, 30, 40, CELLS - 1):  # start, value, CRC and stop cells
        bad = good.copy()
        bad[:c, cell * c:(cell + 1) * c] = 255 - bad[:c, cell * c:(cell + 1) * c]  # one bit flipped
        assert read_timecode(jpeg_round_trip(bad)) is None, cell
    smudged = good.copy()
    smudged[:c, 12 * c:13 * c] = 128  # an ambiguous grey cell
    assert read_timecode(jpeg_round_trip(smudged)) is None
    with pytest.raises(ValueError):
        draw_timecode(scenery(1080, 1920), 1 << 32)


def test_the_code_is_not_taken_for_a_qr_tag(pipeline) -> None:
    frame = jpeg_round_trip(draw_timecode(np.full((1080, 1920, 3), 200, np.uint8), 0x5A5A5A5A))
    gray = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
    assert ZxingDecoder().decode(gray) == [] and ZxingDecoder().decode_global(gray) == []
    assert pipeline.process_frame(frame).detections == ()


def position(t_boot_ms: int, lat: float) -> dict:
    return {"mavpackettype": "GLOBAL_POSITION_INT", "time_boot_ms": t_boot_ms, "lat": int(lat * 1e7),
            "lon": 80_000_000, "alt": 520_000, "relative_alt": 20_000, "hdg": 9000}


def test_vehicle_time_lookup_is_exact_and_survives_a_reboot() -> None:
    tracker = MissionTracker(history_s=30.0)
    for k in range(20):
        tracker.update(position(5000 + 100 * k, 47.0 + k * 1e-5), 100.0 + 0.1 * k)
        tracker.update({"mavpackettype": "ATTITUDE", "roll": 0.0, "pitch": 0.0, "yaw": 0.0}, 100.05 + 0.1 * k)
    state = tracker.at_vehicle_time(5300)
    assert state is not None and state.time_boot_ms == 5300 and state.t_s == pytest.approx(100.3)
    assert state.lat_deg == pytest.approx(47.00003)
    assert tracker.at_vehicle_time(5350) is None  # no such sample: the caller falls back
    assert tracker.at_vehicle_time(5350, tolerance_ms=60).time_boot_ms in (5300, 5400)
    tracker.update(position(200, 48.0), 103.0)  # the vehicle rebooted: old vehicle times are void
    assert tracker.at_vehicle_time(5300) is None and tracker.at_vehicle_time(200).lat_deg == 48.0
