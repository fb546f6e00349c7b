"""Candidate regions (`decode.candidate_boxes`) and the region-only decode of `find_tags`.

The fast path decodes only regions of high local contrast, so each test here checks that
no tag is lost: every tag inside some box, a tag entering or moving between frames found
in the frame it appears in (the fast path keeps no positions across frames), the 2× copy's
boxes re-decoded at full resolution when they may hide another tag, and the whole-frame
pass where candidates cover most of the frame.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from scanner.decode import (
    CANDIDATE_MAX_AREA,
    DecodeConfig,
    ZxingDecoder,
    candidate_boxes,
    downscaled,
    explains,
    find_tags,
    merge_boxes,
)
from scanner.model import RawCode
from scanner.pipeline import Pipeline, PipelineConfig
from tests.scanner.synth import TagSpec, apply_lighting, background, draw_tag, grid_scene

DECODER = ZxingDecoder()


def _quarter(img: np.ndarray) -> np.ndarray:
    return downscaled(downscaled(img, 2), 2)


def _covered(boxes, drawn) -> None:
    """Each tag's whole symbol (its corners at up to 0.71 sides) lies inside one box."""
    for t in drawn:
        reach = 0.72 * t.side_px
        x, y = t.center_px
        assert any(x0 <= x - reach and x + reach <= x1 and y0 <= y - reach and y + reach <= y1
                   for x0, y0, x1, y1 in boxes), t.payload


@pytest.mark.parametrize("size,module_px,light", [
    ((3840, 2160), 4.0, None),
    ((3840, 2160), 4.0, (0.25, 10, 40)),  # dark, with a ramp: 64 grey levels of print contrast
    ((1920, 1080), 3.0, None),
    ((1920, 1080), 2.5, (0.6, 90, 0)),  # washed out and tiny
    ((3840, 2160), 9.0, None),  # large modules: the symbol's blob has holes
])
def test_every_tag_lies_in_a_candidate_box(size, module_px, light) -> None:
    img, drawn = grid_scene(*size, 12, module_px, seed=7)
    if light:
        img = apply_lighting(img, *light)
    boxes = candidate_boxes(_quarter(img), *size)
    _covered(boxes, drawn)
    # and the boxes are regions, not the frame (12 large ringed tags take ~half of it)
    assert sum((x1 - x0) * (y1 - y0) for x0, y0, x1, y1 in boxes) < CANDIDATE_MAX_AREA * size[0] * size[1]


def test_plain_ground_gives_almost_no_area() -> None:
    img = background(1920, 1080, seed=3)
    boxes = candidate_boxes(_quarter(img), 1920, 1080)
    assert sum((x1 - x0) * (y1 - y0) for x0, y0, x1, y1 in boxes) < 0.02 * 1920 * 1080


def test_merge_boxes() -> None:
    assert merge_boxes([(0, 0, 10, 10), (20, 0, 30, 10)]) == [(0, 0, 10, 10), (20, 0, 30, 10)]
    assert merge_boxes([(0, 0, 10, 10), (5, 5, 15, 15)]) == [(0, 0, 15, 15)]
    # a chain: the first merge makes a box that overlaps the third
    assert merge_boxes([(0, 0, 10, 10), (9, 0, 20, 10), (19, 5, 30, 8), (50, 50, 60, 60)]) == \
        [(0, 0, 30, 10), (50, 50, 60, 60)]
    assert merge_boxes([(0, 0, 10, 10), (10, 0, 20, 10)]) == [(0, 0, 10, 10), (10, 0, 20, 10)]  # touching only


def _code(cx: float, cy: float, side: float) -> RawCode:
    h = side / 2
    return RawCode("A", ((cx - h, cy - h), (cx + h, cy - h), (cx + h, cy + h), (cx - h, cy + h)))


def test_explains() -> None:
    code = _code(500.0, 500.0, 100.0)
    assert explains((400, 400, 600, 600), [code])
    assert not explains((400, 400, 600, 600), [])
    # a neighbour's symbol 1.4 sides away makes the box reach past 1.3 sides (+ growth, margin)
    assert not explains((400, 400, 500 + 140 + 50 + 40 + 1, 600), [code])
    assert explains((400, 400, 700, 600), [code, _code(640.0, 500.0, 100.0)])


def test_4k_frame_is_decoded_in_regions_only() -> None:
    img, drawn = grid_scene(3840, 2160, 20, 4.0, seed=11)
    codes, passes = find_tags(img, DECODER, DecodeConfig(), None)
    assert passes == ["roi"]
    assert sorted(c.text for c in codes) == sorted(t.payload for t in drawn)


# (module px of the tag, the last frame's module hint, passes): a frame textured all over
# is decoded whole, at the scale the hint allows; without a hint at full resolution, as its
# candidate boxes would have been (a 3.5 px/module tag is lost on the 2× copy).
WHOLE_FRAME = [
    pytest.param(5.0, 6.0, ["downscale2"], id="hint of large modules: the 2x copy"),
    pytest.param(3.5, None, ["full"], id="no hint: full resolution"),
    pytest.param(5.0, None, ["full"], id="no hint, large modules: full resolution"),
]


@pytest.mark.parametrize("module_px, hint, expected", WHOLE_FRAME)
def test_textured_frame_falls_back_to_whole_frame_decoding(module_px, hint, expected) -> None:
    rng = np.random.default_rng(0)
    img = np.kron(rng.integers(0, 2, (216, 384)).astype(np.uint8) * 255, np.ones((10, 10), np.uint8))
    drawn = draw_tag(img, TagSpec("SB-TEXTURE", (1900.0, 1000.0), module_px, 20.0, quiet_modules=6))
    codes, passes = find_tags(img, DECODER, DecodeConfig(full_res_if_empty=False), hint)
    assert passes == expected
    assert [c.text for c in codes] == [drawn.payload]


def _sweep_frame(tags: list[TagSpec], seed: int = 5) -> np.ndarray:
    img = background(3840, 2160, seed=seed)
    for spec in tags:
        draw_tag(img, spec)
    return img


def test_tags_moving_and_entering_are_found_in_the_frame_they_appear() -> None:
    """The camera moves 1/3 of the footprint per frame; a tag enters at each frame's edge."""
    pipe = Pipeline(PipelineConfig(tag_size_m=0.2))
    step_px = 3840 / 3
    layout = [(f"SB-M{i:02d}", 300.0 + 520.0 * i, 500.0 + 900.0 * (i % 2), 6.0 if i % 3 else 4.0)
              for i in range(12)]
    for k in range(4):
        visible = [TagSpec(name, (x - k * step_px, y), m, 17.0 * i, ring=i % 2 == 0)
                   for i, (name, x, y, m) in enumerate(layout) if 120 < x - k * step_px < 3720]
        r = pipe.process_frame(_sweep_frame(visible, seed=k), frame_index=k)
        assert "full" not in r.decode_passes
        found = {d.id: d for d in r.detections}
        assert sorted(found) == sorted(s.payload for s in visible), k
        for s in visible:
            assert math.dist(found[s.payload].position_px, s.center_px) <= 2.0


def test_small_tag_beside_a_large_one_on_the_half_resolution_path() -> None:
    """With large modules the boxes go to the 2× copy first; a 2.5 px/module tag next to a
    6 px/module one shares its box, is unreadable there, and must be read at full resolution."""
    big = TagSpec("SB-BIG", (1200.0, 1000.0), 6.0, 0.0)
    small = TagSpec("SB-SMALL", (1200.0 + 1.45 * 25 * 6.0, 1000.0 + 40.0), 2.5, 30.0, quiet_modules=2)
    img = _sweep_frame([big, small])
    codes, passes = find_tags(img, DECODER, DecodeConfig(), 6.0, downscaled(img, 2))
    assert passes == ["roi-half"]
    by_text = {c.text: c for c in codes}
    assert sorted(by_text) == ["SB-BIG", "SB-SMALL"]
    assert by_text["SB-SMALL"].pass_name == "roi"


class _LocalFailsDecoder:
    """A fake whose local binariser only locates the symbol; the global one reads it."""

    name = "fake"

    def decode(self, gray: np.ndarray) -> list[RawCode]:
        h, w = gray.shape[:2]
        return [RawCode("", ((w * 0.3, h * 0.3), (w * 0.7, h * 0.3), (w * 0.7, h * 0.7), (w * 0.3, h * 0.7)), False)]

    def decode_global(self, gray: np.ndarray) -> list[RawCode]:
        h, w = gray.shape[:2]
        return [RawCode("SB-G", ((w * 0.3, h * 0.3), (w * 0.7, h * 0.3), (w * 0.7, h * 0.7), (w * 0.3, h * 0.7)))]


def test_a_located_but_unread_symbol_gets_the_global_binariser() -> None:
    img, _ = grid_scene(1920, 1080, 3, 5.0, seed=2)
    # in its candidate box (grown), then in the region fallback before the preprocessing
    codes, passes = find_tags(img, _LocalFailsDecoder(), DecodeConfig(full_res_if_empty=False), None)
    assert passes == ["roi", "fallback"] and {c.text for c in codes} == {"SB-G"}
    codes, passes = find_tags(img, _LocalFailsDecoder(), DecodeConfig(candidates=False, downscale=1), None)
    assert passes == ["full", "fallback"]
    assert [(c.text, c.pass_name) for c in codes] == [("SB-G", "global")]
