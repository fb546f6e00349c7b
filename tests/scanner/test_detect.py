"""Detection on composed frames: every tag found, centres within 2 px, rings where drawn."""

from __future__ import annotations

import math

import numpy as np
import pytest

from scanner.decode import DecodeConfig, FoundCode, PyzbarDecoder, fallback_regions, find_tags
from scanner.errors import BadImage, DecoderUnavailable
from scanner.model import RawCode
from scanner.pipeline import Pipeline, PipelineConfig, to_gray
from tests.scanner.synth import TagSpec, apply_lighting, background, draw_tag, grid_scene

THOROUGH = Pipeline(PipelineConfig(tag_size_m=0.2, decode=DecodeConfig(thorough=True)))


def _check(result, drawn, tol_px: float = 2.0) -> None:
    by_id = {d.id: d for d in result.detections}
    assert sorted(by_id) == sorted(t.payload for t in drawn)
    for t in drawn:
        d = by_id[t.payload]
        assert math.dist(d.tag.center_px, t.center_px) <= tol_px, (t.payload, d.tag.center_px, t.center_px)
        assert math.dist(d.position_px, t.center_px) <= tol_px
        if t.ring_radius_px is None:
            assert d.ring is None, t.payload
        else:
            assert d.ring is not None, t.payload
            assert d.position_px == d.ring.center_px
            assert abs(d.ring.radius_px - t.ring_radius_px) < 0.15 * t.side_px


@pytest.mark.parametrize("module_px,angle_step", [(3.0, 37.0), (4.0, 61.0), (6.0, 23.0), (9.0, 90.0)])
def test_scales_and_rotations(module_px: float, angle_step: float) -> None:
    img = background(1920, 1080, seed=int(module_px))
    drawn = []
    for i in range(6):
        cx = 220 + i * 290.0 + 0.37 * i
        cy = 300 + (i % 2) * 420.0 + 0.61
        drawn.append(draw_tag(img, TagSpec(f"P-{i}", (cx, cy), module_px, angle_step * i, ring=i % 2 == 0)))
    _check(THOROUGH.process_frame(img), drawn)


@pytest.mark.parametrize("gain,offset,gradient", [(0.35, 0, 0), (0.6, 90, 0), (1.0, 0, 120), (0.25, 10, 40)])
def test_lighting(gain: float, offset: float, gradient: float) -> None:
    img, drawn = grid_scene(1920, 1080, 8, 5.0, seed=3)
    _check(THOROUGH.process_frame(apply_lighting(img, gain, offset, gradient)), drawn)


def test_4k_fast_path_twenty_tags(pipeline: Pipeline) -> None:
    img, drawn = grid_scene(3840, 2160, 20, 5.0, seed=1)
    pipeline.module_px_hint = None
    pipeline.tracks = ()
    r = pipeline.process_frame(img)
    _check(r, drawn)
    assert r.decode_passes == ("roi",)  # candidate regions only: no whole-frame pass


def test_colour_frame_same_as_grey() -> None:
    img, drawn = grid_scene(1280, 720, 4, 5.0, seed=5)
    bgr = np.dstack([img, img, img])
    _check(THOROUGH.process_frame(bgr), drawn)


def test_frame_without_tags() -> None:
    r = THOROUGH.process_frame(background(640, 480))
    assert r.detections == () and r.relations == ()


def test_odd_payloads_rejected_others_kept() -> None:
    img = background(1280, 720, seed=9)
    good = draw_tag(img, TagSpec("SB-000001", (300.0, 360.0), 5.0, 10.0))
    draw_tag(img, TagSpec("<img src=x onerror=alert(1)>", (700.0, 360.0), 4.0, 0.0))
    draw_tag(img, TagSpec("../../../etc/passwd", (1050.0, 360.0), 5.0, 0.0))
    r = THOROUGH.process_frame(img)
    assert [d.id for d in r.detections] == [good.payload]
    assert len(r.rejected) == 2
    for rej in r.rejected:
        assert "<" not in rej.text and "/" not in rej.text


def test_duplicate_ids_in_one_frame_are_rejected() -> None:
    img = background(1280, 720, seed=2)
    draw_tag(img, TagSpec("SB-7", (300.0, 360.0), 5.0))
    draw_tag(img, TagSpec("SB-7", (900.0, 360.0), 5.0))
    draw_tag(img, TagSpec("SB-8", (600.0, 200.0), 5.0))
    r = THOROUGH.process_frame(img)
    assert [d.id for d in r.detections] == ["SB-8"]
    assert [x.reason for x in r.rejected] == ["duplicate id in one frame"]


@pytest.mark.parametrize("bad", [np.zeros((0, 0), np.uint8), np.zeros((10, 10), np.float32),
                                 np.zeros((10, 10, 2), np.uint8), "not an image", None])
def test_bad_frames(bad: object) -> None:
    with pytest.raises(BadImage):
        to_gray(bad)


class _BinaryOnlyDecoder:
    """A fake that locates symbols anywhere but decodes only binarised (0/255) images."""

    name = "fake"

    def decode(self, gray: np.ndarray) -> list[RawCode]:
        h, w = gray.shape[:2]
        corners = ((w * 0.4, h * 0.4), (w * 0.6, h * 0.4), (w * 0.6, h * 0.6), (w * 0.4, h * 0.6))
        binary = bool(np.isin(gray, (0, 255)).all())
        return [RawCode("SB-1" if binary else "", corners, binary)]


def test_fallback_preprocessing_only_where_located() -> None:
    gray = background(800, 600, seed=1)
    codes, passes = find_tags(gray, _BinaryOnlyDecoder(), DecodeConfig(downscale=1))
    assert passes == ["full", "fallback"]
    assert [(c.text, c.pass_name) for c in codes] == [("SB-1", "adaptive")]
    codes, passes = find_tags(gray, _BinaryOnlyDecoder(), DecodeConfig(downscale=1, fallback=False))
    assert codes == [] and passes == ["full"]


def _square(x0: float, y0: float, side: float) -> tuple:
    return (x0, y0), (x0 + side, y0), (x0 + side, y0 + side), (x0, y0 + side)


# A located 800 px "symbol" with 25 modules: its finders lie 112 px in from TL, TR and BL.
JUNK = RawCode("", _square(100.0, 100.0, 800.0), False, 25)
FOUND_AT_TR = FoundCode("SB-1", _square(738.0, 162.0, 100.0), "full", 25)  # holds the TR finder (788, 212)


@pytest.mark.parametrize("located,found,hint,expected", [
    # a symbol of a plausible size: the region about it
    ([RawCode("", _square(425.0, 425.0, 150.0), False, 25)], [FOUND_AT_TR], None, [((500.0, 500.0), 166.0)]),
    # 8 times the size of the code read: three finders of other symbols; the one a code holds is skipped
    ([JUNK], [FOUND_AT_TR], None, [((212.0, 212.0), 216.0), ((212.0, 788.0), 216.0)]),
    # nothing read: the typical side is a version-1 symbol at the module hint (84 px)
    ([JUNK], [], 4.0, [((212.0, 212.0), 184.0), ((788.0, 212.0), 184.0), ((212.0, 788.0), 184.0)]),
    # nothing to compare with: the whole located symbol, as it is
    ([JUNK], [], None, [((500.0, 500.0), 816.0)]),
])
def test_fallback_regions(located, found, hint, expected) -> None:
    got = fallback_regions(located, found, hint)
    assert len(got) == len(expected)
    for (centre, half), (want_centre, want_half) in zip(got, expected):
        assert math.dist(centre, want_centre) < 1e-6 and half == pytest.approx(want_half)


class _GroupingDecoder:
    """A fake that, on the whole frame, reads one symbol and locates one eight times as wide
    as the frame's symbols (finders of several symbols grouped), and reads nothing in regions."""

    name = "fake"

    def __init__(self) -> None:
        self.shapes: list[tuple[int, int]] = []

    def decode(self, gray: np.ndarray) -> list[RawCode]:
        self.shapes.append(gray.shape[:2])
        if gray.shape[1] < 1000:
            return []
        return [RawCode("SB-1", FOUND_AT_TR.corners_px, True, 25), JUNK]


def test_a_located_symbol_far_larger_than_the_frame_s_is_retried_at_its_finders_only() -> None:
    decoder = _GroupingDecoder()
    codes, passes = find_tags(background(1200, 1000, seed=1), decoder, DecodeConfig(downscale=1))
    assert passes == ["full", "fallback"] and [c.text for c in codes] == ["SB-1"]
    regions = decoder.shapes[1:]
    # the two finders SB-1 does not hold, each as it is and in the 3 preprocessed variants;
    # never the 1632 px square about the whole
    assert len(regions) == 2 * 4 and max(max(s) for s in regions) <= 2 * 216 + 1


def test_pyzbar_missing_gives_clear_error(monkeypatch: pytest.MonkeyPatch) -> None:
    import sys

    monkeypatch.setitem(sys.modules, "pyzbar", None)
    with pytest.raises(DecoderUnavailable, match="libzbar0"):
        PyzbarDecoder()


@pytest.mark.parametrize("circles,threshold,expected", [
    ([], 10.0, []),
    ([(105, 100, 30)], 10.0, [(105, 100)]),              # within
    ([(111, 100, 30)], 10.0, []),                        # outside
    ([(108, 100, 30), (101, 101, 40)], 10.0, [(101, 101), (108, 100)]),  # nearest first
    ([(100, 110, 30)], 10.0, [(100, 110)]),              # boundary counts
])
def test_algorithm_2_association(circles, threshold, expected) -> None:
    from scanner.rings import candidates

    arr = np.array(circles, np.float32).reshape(-1, 3)
    assert [r.center_px for r in candidates((100.0, 100.0), arr, threshold)] == expected
