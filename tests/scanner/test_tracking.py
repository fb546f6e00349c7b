"""Frame-to-frame tracking: a tag read in the last frame is looked for where the motion puts it."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from scanner.decode import DecodeConfig, ZxingDecoder, candidate_boxes, downscaled, find_tags, find_tags_in
from scanner.errors import BadParameter
from scanner.pipeline import Pipeline, PipelineConfig
from scanner.tracking import Track, coasted, entry_strips, frame_motion_px, predicted_boxes, search_band
from tests.scanner.synth import TagSpec, draw_tag


def test_motion_is_the_median_of_the_tags_seen_twice() -> None:
    prev = [Track("A", (100.0, 100.0), 80.0), Track("B", (500.0, 100.0), 80.0), Track("C", (900.0, 100.0), 80.0)]
    assert frame_motion_px(prev, {"A": (90.0, 130.0), "B": (491.0, 131.0), "C": (870.0, 100.0)}) == (-10.0, 30.0)
    assert frame_motion_px(prev, {"X": (1.0, 1.0)}) is None
    # a track carried on unread (`coasted`) says where the tag should be, not where it was seen
    coasting = [*prev[:2], Track("C", (900.0, 100.0), 80.0, missed=1)]
    assert frame_motion_px(coasting, {"A": (90.0, 130.0), "B": (491.0, 131.0), "C": (0.0, 0.0)}) == (-9.5, 30.5)


def test_predicted_boxes() -> None:
    prev = [Track("A", (1000.0, 500.0), 80.0), Track("B", (300.0, 500.0), 80.0), Track("C", (50.0, 500.0), 80.0)]
    boxes = predicted_boxes(prev, {"A": (900.0, 520.0)}, 1920, 1080)
    # B moved by (−100, +20); C's centre left the frame
    half = 1.2 * 80 + 24
    assert boxes == [("B", (int(200 - half), int(520 - half), int(200 + half) + 1, int(520 + half) + 1))]
    assert predicted_boxes(prev, {}, 1920, 1080) == []
    # none of them read now: the last frame's motion stands in
    assert predicted_boxes(prev, {}, 1920, 1080, (-100.0, 20.0))[1] == boxes[0]


def test_coasted_keeps_unread_tags_where_the_motion_carries_them_for_a_while() -> None:
    prev = (Track("A", (1000.0, 500.0), 80.0), Track("B", (300.0, 500.0), 80.0, missed=1),
            Track("C", (40.0, 500.0), 80.0), Track("D", (600.0, 500.0), 80.0, missed=2))
    read = (Track("A", (950.0, 510.0), 80.0),)
    kept = coasted(prev, read, (-50.0, 10.0), 3, 1920, 1080)
    # A as read; B moved and missed twice; C's centre left the frame; D missed its third frame
    assert kept == (read[0], Track("B", (250.0, 510.0), 80.0, missed=2))
    assert coasted(prev, read, None, 3, 1920, 1080) == read  # no motion, no prediction
    assert coasted(prev, read, (-50.0, 10.0), 1, 1920, 1080) == read  # one band: nothing coasts


@pytest.mark.parametrize("index, bands, size, overlap, expected", [
    (0, 4, (3840, 2160), 100.0, (0, 0, 1060, 2160)),
    (1, 4, (3840, 2160), 100.0, (860, 0, 2020, 2160)),
    (3, 4, (3840, 2160), 100.0, (2780, 0, 3840, 2160)),
    (4, 4, (3840, 2160), 100.0, (0, 0, 1060, 2160)),  # in turn: index modulo bands
    (1, 3, (3840, 2160), 50.0, (1228, 0, 2612, 2160)),  # ends on multiples of 4
    (1, 2, (1080, 1920), 10.0, (0, 948, 1080, 1920)),  # portrait: bands across the height
    (0, 1, (3840, 2160), 100.0, (0, 0, 3840, 2160)),
])
def test_search_band(index: int, bands: int, size: tuple[int, int], overlap: float, expected) -> None:
    assert search_band(index, bands, *size, overlap) == expected


def test_search_band_needs_a_band() -> None:
    with pytest.raises(BadParameter):
        search_band(0, 0, 3840, 2160, 100.0)


@settings(max_examples=200, deadline=None, derandomize=True)
@given(st.integers(1, 8), st.integers(200, 4000), st.integers(200, 4000), st.floats(8.0, 300.0),
       st.floats(0.0, 1.0))
def test_every_symbol_lies_whole_in_some_band(bands: int, w: int, h: int, overlap: float, at: float) -> None:
    """A symbol of extent up to twice the overlap, anywhere along the longer side, lies within
    one band; the bands cover the frame and each starts on a multiple of 4."""
    long_px = max(w, h)
    extent = min(2.0 * overlap, long_px)
    lo = at * (long_px - extent)
    spans = []
    for k in range(bands):
        x0, y0, x1, y1 = search_band(k, bands, w, h, overlap)
        a, b = (x0, x1) if w >= h else (y0, y1)
        assert (y0, y1) == (0, h) if w >= h else (x0, x1) == (0, w)
        assert a % 4 == 0 and 0 <= a < b <= long_px
        spans.append((a, b))
    assert any(a <= lo and lo + extent <= b for a, b in spans)
    assert spans[0][0] == 0 and spans[-1][1] == long_px
    assert all(nxt[0] <= cur[1] for cur, nxt in zip(spans, spans[1:]))


@pytest.mark.parametrize("region", [(1600, 0, 3840, 2160), (1602, 6, 3840, 2160)])
def test_find_tags_in_a_region_gives_frame_corners(region) -> None:
    """A part of the frame (on the 2× and 4× copies' pixels, or not) reads the tags within it,
    with the corners the whole frame gives."""
    img, truth = _frame(0, faint=False)
    small = downscaled(img, 2)
    quarter = downscaled(small, 2)
    whole = {c.text: c.corners_px for c in find_tags(img, ZxingDecoder(), DecodeConfig(refine=False),
                                                      5.0, small, quarter)[0]}
    part, _ = find_tags_in(img, ZxingDecoder(), [region], DecodeConfig(refine=False), 5.0, small, quarter)
    inside = {t for t, (x, y) in truth.items() if region[0] + 150 < x < region[2] - 150}
    assert {c.text for c in part} == inside and len(inside) == 3
    for c in part:
        assert max(math.dist(p, q) for p, q in zip(c.corners_px, whole[c.text])) < 2.5


def test_a_narrow_region_is_read_as_its_frame_would_be() -> None:
    """A band 1000 px wide of a 4K frame still goes through the candidate boxes on the 2× copy,
    as the whole frame does (a frame that narrow on its own would be decoded whole at full
    resolution)."""
    img, truth = _frame(0, faint=False)
    small = downscaled(img, 2)
    part, passes = find_tags_in(img, ZxingDecoder(), [(2400, 0, 3400, 2160)], DecodeConfig(refine=False), 5.0, small,
                                downscaled(small, 2))
    assert {c.text for c in part} == {"SB-T2", "SB-T3"} and "roi-half" in passes and "full" not in passes
    _, alone = find_tags(np.ascontiguousarray(img[:, 2400:3400]), ZxingDecoder(), DecodeConfig(refine=False), 5.0)
    assert "full" in alone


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


def _pan_frame(k: int) -> tuple[np.ndarray, set[str]]:
    """Frame `k` of a pan 40 px a frame to the left. From frame 3 on, tag SB-N is put down in
    view, and SB-E has come wholly into view across the right edge."""
    img, truth = _frame(40 * k, faint=False)
    if k >= 3:
        draw_tag(img, TagSpec("SB-N", (3500.0 - 40 * (k - 3), 1100.0), 5.0, 10.0))
        draw_tag(img, TagSpec("SB-E", (3760.0 - 40 * (k - 3), 400.0), 5.0, 0.0, quiet_modules=1))
    return img, set(truth) | ({"SB-N", "SB-E"} if k >= 3 else set())


def test_banded_decode_reads_every_tag_and_finds_new_ones_within_the_bands() -> None:
    """Three bands: the first two frames are decoded whole (the motion is not yet known), then
    one band a frame and the strip along the edge the view moves towards; the tags elsewhere
    are read by tracking. A tag that comes into view across that edge is read at once; one
    that appears in the last band's part of the frame when that band's turn comes."""
    pipe = Pipeline(PipelineConfig(tag_size_m=0.2, scan_bands=3))
    seen_new, seen_entering = [], []
    for k in range(6):
        img, present = _pan_frame(k)
        r = pipe.process_frame(img, frame_index=k)
        found = {d.id for d in r.detections}
        assert found <= present and found >= present - {"SB-N"}, k
        assert ("band" in r.decode_passes) == (k >= 2), k
        seen_new.append("SB-N" in found)
        seen_entering.append("SB-E" in found)
    # frames 2, 3, 4 search bands 0, 1, 2: the new tag (x ≈ 3460, band 2) is first read at frame 4
    assert seen_new == [False, False, False, False, True, True]
    assert seen_entering == [False, False, False, True, True, True]


@pytest.mark.parametrize("motion, expected", [
    ((-40.0, 0.3), [(3540, 0, 3840, 2160)]),  # the view moves right: tags come in on the right
    ((40.0, 0.0), [(0, 0, 300, 2160)]),
    ((0.0, 44.0), [(0, 0, 3840, 300)]),
    ((10.0, -10.0), [(0, 0, 300, 2160), (0, 1860, 3840, 2160)]),
    ((0.5, -0.5), []),
])
def test_entry_strips(motion, expected) -> None:
    assert entry_strips(motion, 3840, 2160, 297.0) == expected


def test_scan_bands_must_be_a_whole_number() -> None:
    for bad in (0, -1, 2.5, True):
        with pytest.raises(BadParameter):
            PipelineConfig(scan_bands=bad)
