"""QR decoding: a pluggable `Decoder` Protocol, the zxing-cpp backend, an optional pyzbar one,
and `find_tags`, the multi-pass strategy that makes 4K frames cheap.

zxing-cpp on a whole 4K frame costs ~32 ms even restricted to QR without rotation,
downscale or inversion search (61 ms with the library's defaults), so by default
(`DecodeConfig.candidates`, frames ≥ 1280 px wide) it reads regions only (measured on
composed 4K frames with 20 tags; see benchmarks/scanner_bench.py):

1. Candidate regions (`candidate_boxes`, ~1 ms on 4K): on the frame at 1/4 scale, each
   pixel's score is the smallest local grey range over a 15 px square; a symbol keeps its
   print contrast there while edges, rings, grain and noise do not. Blobs above a threshold that
   adapts to the frame's texture become boxes (~3 tag sides for a ringed tag).
2. Each box is decoded as a full-resolution view; while the previous frame's smallest
   module was ≥ 3.8 px, on the 2× copy first (a quarter of the work; 114/120 tags read
   there at 4 px/module, 118/120 at 5), and again at full resolution unless the codes
   found explain the whole box (`explains`). A box in which a symbol was located but not
   read is decoded again grown by a quarter.
3. If the boxes cover more than 80 % of the frame, whole frames are cheaper: the earlier
   strategy, at the scale the module hint allows — a 2× downscaled copy from 5.8 px/module
   (the 2× pass alone finds 200/200 at 6 px/module, 198/200 at 5, 188/200 at 4), a 1.5×
   (bilinear) copy from 4.4 px/module (200/200 at 4.5), else full resolution; without a
   hint (the first frame, a still) at full resolution, as the boxes would have been (on 6
   independent textured frames at 3–4 px/module the 2× copy read 52 tags, full resolution 72).
4. Fallback passes only where a symbol was located but not decoded (`RawCode.valid` is
   False): zxing's global-histogram binariser, then CLAHE, histogram equalisation, and
   blur plus adaptive threshold (the paper's preprocessing), on that region only
   (`fallback_regions`: about each finder of a "symbol" far larger than the frame's, which
   is finders of several symbols grouped).
5. A full-resolution pass when nothing was decoded (`full_res_if_empty`), or always
   (`thorough`, the offline `detect`).

Codes read on a downscaled copy get exact corners later (`refine_code`, or the pipeline's
sub-pixel corners on the full-resolution frame).

Corners follow `scanner.model`'s pixel convention (the centre of pixel (i, j) at (i, j)).
zxing-cpp reports whole-pixel positions in the other one (pixel i covers [i, i + 1)), so
`ZxingDecoder` moves them by −½ px; without that, every corner-based centre sat
(+0.5, +0.5) px off (measured on `tests/scanner/test_tag_centre.py`'s frames: median 0.7 px,
now 0.3 px), and codes read on a downscaled copy are mapped back centre to centre (`_shift`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Protocol

import cv2
import numpy as np

from scanner.errors import DecoderUnavailable
from scanner.model import Point, RawCode

CANDIDATE_MIN_WIDTH_PX = 1280  # narrower frames are decoded whole (a 720p frame takes ~3 ms)
CANDIDATE_GRADIENT_PX = 7  # local grey range window, in quarter-resolution pixels (28 px)
CANDIDATE_ERODE_PX = 15  # drops thin high-range bands (ring strokes, plate edges); a tag core survives
CANDIDATE_MIN_CONTRAST = 24.0  # grey levels; zxing's binariser needs a local range of ~24 anyway
CANDIDATE_P90_GAIN = 1.5  # threshold = 1.5 × the frame's 90th-percentile score (the ground's texture) ...
CANDIDATE_TOP_SHARE = 0.5  # ... but at most half the frame's best score (tags covering > 10 % of it)
CANDIDATE_MARGIN_PX = 12  # full-resolution margin around a region (quiet zone for the finder scan)
EXPLAINED_SIDES = 1.45  # a box within this many tag sides of a 2×-decoded code holds nothing else
CANDIDATE_MAX_AREA = 0.8  # above this share of the frame, one whole-frame pass is cheaper
MIN_MODULE_PX_FOR_HALF_BOXES = 3.8  # 4 px/module nominal, less 5 %: boxes go to the 2× copy first
MIN_MODULE_PX_FOR_DOWNSCALE = 5.8  # 6 px/module nominal, less the decoder's ~3 % side error
MIN_MODULE_PX_FOR_THIRD = 4.4  # 1.5× downscale from 4.5 px/module nominal
FULL_RES_WIDTH_PX = 2560  # frames narrower than this are decoded at full resolution
QR_MODULES_V1 = 21
MAX_LOCATED_SIDE_RATIO = 2.0  # a located symbol wider than this × the frame's decoded ones is finders of several
ZXING_PIXEL_ORIGIN_PX = 0.5  # where zxing-cpp puts the centre of pixel (0, 0): it counts from pixel edges


Box = tuple[int, int, int, int]  # x0, y0, x1, y1 (exclusive), full-resolution pixels


class Decoder(Protocol):
    """Finds QR symbols in a greyscale uint8 image. Corners are TL, TR, BR, BL of the symbol,
    with the centre of pixel (i, j) at (i, j) (`scanner.model`)."""

    name: str

    def decode(self, gray: np.ndarray) -> list[RawCode]: ...


def _corners(points: Sequence[Point]) -> tuple[Point, Point, Point, Point]:
    tl, tr, br, bl = ((float(x), float(y)) for x, y in points)
    return tl, tr, br, bl


def _modules(barcode: object) -> int:
    try:
        return 17 + 4 * int(barcode.extra.get("Version", 1))  # type: ignore[attr-defined]
    except (AttributeError, TypeError, ValueError):
        return QR_MODULES_V1


class ZxingDecoder:
    """zxing-cpp restricted to QR codes, no rotation/downscale/invert search (we do our own).

    With `return_errors`, symbols that were located but failed to decode come back with
    `valid=False`, which drives the fallback passes. Corners are the outer corners of the
    symbol as zxing-cpp places them (whole pixels; the fourth, BR, is extrapolated), moved
    into the model's pixel convention.
    """

    name = "zxing-cpp"

    def __init__(self, try_rotate: bool = False, try_invert: bool = False, return_errors: bool = True) -> None:
        import zxingcpp

        self._zx = zxingcpp
        self._kw = dict(formats=zxingcpp.BarcodeFormat.QRCode, try_rotate=try_rotate, try_downscale=False,
                        try_invert=try_invert, return_errors=return_errors)

    def decode(self, gray: np.ndarray) -> list[RawCode]:
        return self._decode(gray, self._kw)

    def decode_global(self, gray: np.ndarray) -> list[RawCode]:
        """`decode` with zxing's global-histogram binariser (a fallback for small regions)."""
        return self._decode(gray, {**self._kw, "binarizer": self._zx.Binarizer.GlobalHistogram})

    def _decode(self, gray: np.ndarray, kw: dict) -> list[RawCode]:
        out = []
        o = ZXING_PIXEL_ORIGIN_PX
        for b in self._zx.read_barcodes(gray, **kw):
            p = b.position
            corners = _corners([(q.x - o, q.y - o) for q in (p.top_left, p.top_right, p.bottom_right, p.bottom_left)])
            out.append(RawCode(b.text if b.valid else "", corners, bool(b.valid), _modules(b)))
        return out


class PyzbarDecoder:
    """ZBar through pyzbar, the paper's decoder (needs the system library libzbar0)."""

    name = "pyzbar"

    def __init__(self) -> None:
        try:
            from pyzbar import pyzbar
        except ImportError as exc:  # pyzbar missing, or present but libzbar0 is not
            raise DecoderUnavailable(
                f"the pyzbar decoder needs the pyzbar package and the zbar library "
                f"(pip install 'yardscan[zbar]'; apt-get install libzbar0): {exc}") from None
        self._pz = pyzbar

    def decode(self, gray: np.ndarray) -> list[RawCode]:
        out = []
        for s in self._pz.decode(gray, symbols=[self._pz.ZBarSymbol.QRCODE]):
            pts = [(float(p.x), float(p.y)) for p in s.polygon]
            if len(pts) != 4:
                x, y, w, h = s.rect
                pts = [(x, y), (x + w, y), (x + w, y + h), (x, y + h)]
            text = s.data.decode("utf-8", errors="replace")
            out.append(RawCode(text, _corners(pts), True))
        return out


def make_decoder(name: str) -> Decoder:
    """`zxing` (default) or `pyzbar`."""
    if name in ("zxing", "zxing-cpp"):
        return ZxingDecoder()
    if name in ("pyzbar", "zbar"):
        return PyzbarDecoder()
    raise DecoderUnavailable(f"unknown decoder {name!r} (choose zxing or pyzbar)")


@dataclass(frozen=True)
class DecodeConfig:
    """Knobs of `find_tags`. `downscale` None = automatic (2 on frames ≥ 2560 px wide)."""

    downscale: float | None = None
    fallback: bool = True
    full_res_if_empty: bool = True
    thorough: bool = False  # always run the full-resolution pass as well (offline `detect`)
    candidates: bool = True  # decode full-resolution regions of high local contrast only (see find_tags)
    track: bool = True  # also decode where the previous frame's tags should be (`Pipeline`, `tracking`)
    refine: bool = True  # re-decode downscaled hits at full resolution (the pipeline defers this)


@dataclass(frozen=True)
class FoundCode:
    text: str
    corners_px: tuple[Point, Point, Point, Point]
    pass_name: str
    modules: int = QR_MODULES_V1


def _side_px(corners: Sequence[Point]) -> float:
    tl, tr, _, bl = corners
    return 0.5 * (math.dist(tl, tr) + math.dist(tl, bl))


def _centre(corners: Sequence[Point]) -> Point:
    # TR and BL are finder-pattern corners; BR is only an estimate, so use that diagonal.
    _, tr, _, bl = corners
    return (0.5 * (tr[0] + bl[0]), 0.5 * (tr[1] + bl[1]))


def _roi(shape: tuple[int, ...], centre: Point, half_px: float) -> tuple[int, int, int, int]:
    h, w = shape[:2]
    x0 = max(0, int(centre[0] - half_px))
    y0 = max(0, int(centre[1] - half_px))
    x1 = min(w, int(math.ceil(centre[0] + half_px)) + 1)
    y1 = min(h, int(math.ceil(centre[1] + half_px)) + 1)
    return x0, y0, x1, y1


def _shift(corners: Sequence[Point], dx: float, dy: float, scale: float = 1.0) -> tuple[Point, Point, Point, Point]:
    """`corners` of a view at offset (dx, dy), or of a copy shrunk by `scale`, in full-resolution pixels.

    A shrunk copy's pixel centre x lies at scale · (x + ½) − ½ of the original: its pixel
    edges, not its centres, coincide with the original's (`cv2.resize`, area or bilinear).
    """
    half = 0.5 * (scale - 1.0)
    return _corners([(x * scale + half + dx, y * scale + half + dy) for x, y in corners])


def _preprocessed(region: np.ndarray) -> list[tuple[str, np.ndarray]]:
    """The paper's preprocessing, as fallback variants of one small region (lazily built)."""
    variants = []
    variants.append(("clahe", cv2.createCLAHE(clipLimit=3.0, tileGridSize=(4, 4)).apply(region)))
    variants.append(("equalize", cv2.equalizeHist(region)))
    blurred = cv2.GaussianBlur(region, (5, 5), 0)
    block = max(11, (min(region.shape[:2]) // 6) | 1)
    variants.append(("adaptive", cv2.adaptiveThreshold(blurred, 255, cv2.ADAPTIVE_THRESH_GAUSSIAN_C,
                                                       cv2.THRESH_BINARY, block, 5)))
    return variants


def _decode_region(decoder: Decoder, gray: np.ndarray, centre: Point, half_px: float,
                   variants: bool) -> list[FoundCode]:
    x0, y0, x1, y1 = _roi(gray.shape, centre, half_px)
    region = gray[y0:y1, x0:x1]  # a view
    if region.size == 0:
        return []
    passes = [("roi", region)]
    found: list[FoundCode] = []
    for name, img in passes:
        found = [FoundCode(c.text, _shift(c.corners_px, x0, y0), name, c.modules)
                 for c in decoder.decode(img) if c.valid]
        if found:
            return found
    if variants:
        # zxing's global-histogram binariser suits one symbol in a small region, where its
        # local block binariser can fail on rain streaks or damage (`yard-sitl` renders).
        global_decode = getattr(decoder, "decode_global", None)
        if global_decode is not None:
            found = [FoundCode(c.text, _shift(c.corners_px, x0, y0), "global", c.modules)
                     for c in global_decode(region) if c.valid]
            if found:
                return found
        for name, img in _preprocessed(np.ascontiguousarray(region)):
            found = [FoundCode(c.text, _shift(c.corners_px, x0, y0), name, c.modules)
                 for c in decoder.decode(img) if c.valid]
            if found:
                return found
    return []


def refine_code(gray: np.ndarray, decoder: Decoder, code: FoundCode) -> FoundCode:
    """Exact corners for a code found on a downscaled copy: decode a full-resolution view around it."""
    if code.pass_name.endswith("+refine") or not code.pass_name.startswith("downscale"):
        return code
    side = _side_px(code.corners_px)
    again = _decode_region(decoder, gray, _centre(code.corners_px), 0.5 * side + 4.0 * side / code.modules + 8,
                           variants=False)
    match = [g for g in again if g.text == code.text]
    return FoundCode(code.text, match[0].corners_px, code.pass_name + "+refine", code.modules) if match else code


def _near_any(centre: Point, found: Sequence[FoundCode], radius_px: float) -> bool:
    return any(math.dist(centre, _centre(f.corners_px)) < radius_px for f in found)


def decode_factor(width_px: int, config: DecodeConfig, module_px_hint: float | None) -> float:
    """The downscale factor of the first decode pass: 2, 1.5 or 1 (see the module docstring)."""
    if config.downscale is not None:
        return max(1.0, float(config.downscale))
    if width_px < FULL_RES_WIDTH_PX:
        return 1.0
    if module_px_hint is None or module_px_hint >= MIN_MODULE_PX_FOR_DOWNSCALE:
        return 2.0
    if module_px_hint >= MIN_MODULE_PX_FOR_THIRD:
        return 1.5
    return 1.0


_GRADIENT_KERNEL = cv2.getStructuringElement(cv2.MORPH_RECT, (CANDIDATE_GRADIENT_PX, CANDIDATE_GRADIENT_PX))
_ERODE_KERNEL = np.ones((CANDIDATE_ERODE_PX, CANDIDATE_ERODE_PX), np.uint8)


def candidate_boxes(quarter: np.ndarray, width_px: int, height_px: int) -> list[Box]:
    """Full-resolution boxes that may hold a QR symbol, from the frame at 1/4 scale (`quarter`).

    A symbol has dark and light modules within every ~7 modules, so its grey range (max − min)
    over a 7 px (28 full-resolution px) window stays near the print contrast everywhere
    inside it, also after the 4× area averaging. The score of a pixel is the lowest range
    over the 15 px square around it (an erosion: ring strokes, plate and bar edges, grain
    and noise score low; the core of a symbol of ≥ 2.5 px/module keeps its contrast). The threshold adapts
    to the frame: 1.5 × its 90th-percentile score (textured ground raises it, a dark frame
    lowers it), at most half its best score, at least 24 grey levels. Each blob above it
    gives a box grown back by the erosion (more for large blobs) and `CANDIDATE_MARGIN_PX`;
    overlapping boxes are merged. Measured margins (tag score vs threshold): composed frames
    ≥ 143 vs 24, dark (gain 0.25) 46 vs 24; `yard-sitl` renders: low-light 35 vs 24,
    outdoor 157 vs ≤ 137 (the ground's texture). ~1 ms on 4K.
    """
    # Grey erosion of the range map = the binary erosion of every thresholded mask at once.
    score = cv2.erode(cv2.morphologyEx(quarter, cv2.MORPH_GRADIENT, _GRADIENT_KERNEL), _ERODE_KERNEL)
    sample = score[::4, ::4].ravel()
    if sample.size == 0:
        return []
    k90 = int(0.9 * (sample.size - 1))
    p90, top = float(np.partition(sample, k90)[k90]), float(sample.max())
    threshold = max(CANDIDATE_MIN_CONTRAST, min(CANDIDATE_P90_GAIN * p90, CANDIDATE_TOP_SHARE * top))
    _, mask = cv2.threshold(score, threshold, 255, cv2.THRESH_BINARY)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    fx, fy = width_px / quarter.shape[1], height_px / quarter.shape[0]
    margin = CANDIDATE_MARGIN_PX
    boxes = []
    for c in contours:
        x, y, bw, bh = cv2.boundingRect(c)
        # Back by the erosion, plus 35 % of a blob's size beyond 24 px (≥ 6.5 px/module): there
        # the finder patterns' uniform cores score low and the erosion eats into the corners.
        grow = CANDIDATE_ERODE_PX // 2 + 1 + math.ceil(0.35 * max(0, max(bw, bh) - 24))
        boxes.append((max(0, int((x - grow) * fx) - margin), max(0, int((y - grow) * fy) - margin),
                      min(width_px, math.ceil((x + bw + grow) * fx) + margin),
                      min(height_px, math.ceil((y + bh + grow) * fy) + margin)))
    return merge_boxes(boxes)


def merge_boxes(boxes: Sequence[Box]) -> list[Box]:
    """Union overlapping boxes until none overlap (a symbol split over two boxes is decoded
    whole); boxes that only touch stay apart. Sorted by (x0, y0, x1, y1)."""
    out = sorted(boxes)
    merged = True
    while merged:
        merged = False
        result: list[list[int]] = []
        for bx0, by0, bx1, by1 in out:
            for a in result:
                if bx0 < a[2] and a[0] < bx1 and by0 < a[3] and a[1] < by1:
                    a[0], a[1], a[2], a[3] = min(a[0], bx0), min(a[1], by0), max(a[2], bx1), max(a[3], by1)
                    merged = True
                    break
            else:
                result.append([bx0, by0, bx1, by1])
        out = sorted((a[0], a[1], a[2], a[3]) for a in result)
    return out


def box_area_px(box: Box) -> int:
    return (box[2] - box[0]) * (box[3] - box[1])


def explains(box: Box, codes: Sequence[RawCode]) -> bool:
    """Whether the codes decoded in `box` account for all of it: the box lies within
    `EXPLAINED_SIDES` (1.45) tag sides of some code's centre on every side, plus the box's
    growth and margin.

    Another symbol in the box would reach further: plates cannot overlap, so its core
    extends ≥ 0.98 + 0.5 sides from the decoded centre along one axis. So a box the codes
    do not explain may hide a symbol the 2× copy could not read, and is decoded again at
    full resolution. Some single tags' boxes fail the test too (ring fragments merged into
    the box): that costs time, not tags (measured at 4 and 5 px/module: 114 and 118 of 120
    tags read on the 2× copy, the rest and the empty boxes read again at full resolution).
    """
    if not codes:
        return False
    pad = (CANDIDATE_ERODE_PX // 2 + 1) * 4 + CANDIDATE_MARGIN_PX
    reach = [(_centre(c.corners_px), EXPLAINED_SIDES * _side_px(c.corners_px) + pad) for c in codes]
    x0, y0, x1, y1 = box
    return (min(cx - r for (cx, _), r in reach) <= x0 and max(cx + r for (cx, _), r in reach) >= x1 and
            min(cy - r for (_, cy), r in reach) <= y0 and max(cy + r for (_, cy), r in reach) >= y1)


def uses_candidates(width_px: int, config: DecodeConfig) -> bool:
    """Whether `find_tags` decodes candidate regions (else whole, possibly downscaled, frames)."""
    return config.candidates and config.downscale is None and width_px >= CANDIDATE_MIN_WIDTH_PX


def factor_ok(half: np.ndarray | None, width_px: int, module_px_hint: float | None) -> bool:
    """Whether candidate boxes are decoded on the 2× copy `half` first (the last frame's
    smallest module ≥ `MIN_MODULE_PX_FOR_HALF_BOXES`)."""
    return half is not None and half.shape[1] * 2 == width_px and module_px_hint is not None and \
        module_px_hint >= MIN_MODULE_PX_FOR_HALF_BOXES


def _decode_boxes(gray: np.ndarray, decoder: Decoder, boxes: Sequence[Box], half: np.ndarray | None,
                  absorb: Callable[[list[RawCode], float, str], None]) -> None:
    """Decode each box as a view of `gray`; with `half` (the 2× copy) first there, keeping
    the full-resolution pass for boxes its codes do not `explain`."""
    for box in boxes:
        x0, y0, x1, y1 = box
        if half is not None:
            hx0, hy0 = x0 // 2, y0 // 2
            codes = [RawCode(c.text, _shift(c.corners_px, 2 * hx0, 2 * hy0, 2.0), True, c.modules)
                     for c in decoder.decode(half[hy0:(y1 + 1) // 2, hx0:(x1 + 1) // 2]) if c.valid]
            absorb(codes, 1.0, "downscale2")
            if explains(box, codes):
                continue
        codes = decoder.decode(gray[y0:y1, x0:x1])  # a view, not a copy
        if any(not c.valid for c in codes):
            # A symbol located but not read: the box may cut it (glare can eat into a
            # symbol's score), so decode a box grown by a quarter once more.
            x0, y0, x1, y1 = grown_box(box, 0.25, gray.shape)
            codes = decoder.decode(gray[y0:y1, x0:x1])
            global_decode = getattr(decoder, "decode_global", None)
            if global_decode is not None and any(not c.valid for c in codes):
                # still unread: the whole box under the global binariser (the located
                # quad of a half-read symbol is often too small for the region fallback)
                codes = codes + [c for c in global_decode(gray[y0:y1, x0:x1]) if c.valid]
        absorb([RawCode(c.text, _shift(c.corners_px, x0, y0), c.valid, c.modules) for c in codes], 1.0, "roi")


def grown_box(box: Box, share: float, shape: tuple[int, ...]) -> Box:
    """`box` grown by `share` of its size (at least 16 px) on every side, clipped to the frame."""
    x0, y0, x1, y1 = box
    g = max(16, int(share * max(x1 - x0, y1 - y0)))
    return max(0, x0 - g), max(0, y0 - g), min(shape[1], x1 + g), min(shape[0], y1 + g)


def decode_boxes(gray: np.ndarray, decoder: Decoder, boxes: Sequence[Box], pass_name: str) -> list[FoundCode]:
    """Valid codes in full-resolution views of `gray` (e.g. where tracked tags should be)."""
    out = []
    for x0, y0, x1, y1 in boxes:
        out += [FoundCode(c.text, _shift(c.corners_px, x0, y0), pass_name, c.modules)
                for c in decoder.decode(gray[y0:y1, x0:x1]) if c.valid]
    return out


def decode_candidate_boxes(gray: np.ndarray, decoder: Decoder, boxes: Sequence[Box], pass_name: str,
                           half: np.ndarray | None = None) -> list[FoundCode]:
    """Valid codes in `boxes` of `gray`, each read as `find_tags` reads its candidate boxes
    (on the 2× copy `half` first where given, a grown box and the global binariser where a
    symbol is located but not read). One code per payload."""
    out: list[FoundCode] = []

    def absorb(codes: list[RawCode], _scale: float, _pass_name: str) -> None:
        seen = {f.text for f in out}
        for c in codes:
            if c.valid and c.text not in seen:
                seen.add(c.text)
                out.append(FoundCode(c.text, c.corners_px, pass_name, c.modules))

    _decode_boxes(gray, decoder, boxes, half, absorb)
    return out


def find_tags(gray: np.ndarray, decoder: Decoder, config: DecodeConfig = DecodeConfig(),
              module_px_hint: float | None = None,
              small: np.ndarray | None = None,
              quarter: np.ndarray | None = None,
              frame_width_px: int | None = None) -> tuple[list[FoundCode], list[str]]:
    """All QR symbols in the full-resolution grey `gray`, with full-resolution corners.

    With `uses_candidates(...)` (frames ≥ 1280 px wide, automatic scale), zxing reads only
    the `candidate_boxes` (pass "roi", or "roi-half" when they go to the 2× copy `small`
    first), unless those cover more than 80 % of the frame; then, as without candidates,
    whole frames at `decode_factor(...)` ("downscale2", "downscale1.5" or "full"). `small`
    may carry the frame downscaled 2× (or by `decode_factor(...)` without candidates),
    `quarter` the frame at 1/4 scale. In every mode, a frame where nothing decoded gets a
    whole-frame pass (`full_res_if_empty`). `frame_width_px`, for `gray` a part of a frame:
    the frame's width, which picks the mode and scale as for the whole frame. Returns the
    codes (deduplicated by position) and the names of the passes that ran.
    """
    h, w = gray.shape[:2]
    mode_w = frame_width_px or w
    roi_mode = uses_candidates(mode_w, config)
    factor = 1.0 if roi_mode else decode_factor(mode_w, config, module_px_hint)
    passes: list[str] = []
    found: list[FoundCode] = []
    located: list[RawCode] = []  # symbols seen but not decoded, full-resolution corners

    def absorb(codes: list[RawCode], scale: float, pass_name: str) -> None:
        for c in codes:
            corners = _shift(c.corners_px, 0.0, 0.0, scale)
            centre, side = _centre(corners), max(_side_px(corners), 8.0)
            if c.valid:
                same = [i for i, f in enumerate(found) if f.text == c.text and
                        math.dist(centre, _centre(f.corners_px)) < 0.5 * side]
                if same:  # seen again at a finer scale: keep the finer corners
                    if scale < 2.0 and found[same[0]].pass_name.startswith("downscale"):
                        found[same[0]] = FoundCode(c.text, corners, pass_name, c.modules)
                    continue
                if _near_any(centre, found, 0.5 * side):
                    continue
                found.append(FoundCode(c.text, corners, pass_name, c.modules))
            else:
                located.append(RawCode("", corners, False, c.modules))

    if roi_mode:
        if quarter is None:
            quarter = downscaled(downscaled(gray, 2), 2)
        boxes = candidate_boxes(quarter, w, h)
        if sum(box_area_px(b) for b in boxes) > CANDIDATE_MAX_AREA * w * h:
            # Texture everywhere (or huge tags): whole frames are cheaper, at the hinted
            # scale; without a hint at full resolution, as the boxes would have been (the 2×
            # copy loses symbols below ~6 px/module).
            roi_mode = False
            factor = 1.0 if module_px_hint is None else decode_factor(mode_w, replace(config, candidates=False),
                                                                      module_px_hint)
            if small is not None and small.shape[1] != round(w / factor):
                small = None
        else:
            _decode_boxes(gray, decoder, boxes, small if factor_ok(small, w, module_px_hint) else None, absorb)
            passes.append("roi-half" if factor_ok(small, w, module_px_hint) else "roi")
    if not roi_mode and factor > 1:
        if small is None:
            small = downscaled(gray, factor)
        absorb(decoder.decode(small), gray.shape[1] / small.shape[1], f"downscale{factor:g}")
        passes.append(f"downscale{factor:g}")
        if config.refine:
            found = [refine_code(gray, decoder, f) for f in found]
    if (factor == 1 and not roi_mode) or config.thorough or (config.full_res_if_empty and not found):
        absorb(decoder.decode(gray), 1.0, "full")
        passes.append("full")
    if config.fallback and located:
        passes.append("fallback")
        for centre, half in fallback_regions(located, found, module_px_hint):
            for g in _decode_region(decoder, gray, centre, half, variants=True):
                if not _near_any(_centre(g.corners_px), found, 0.5 * _side_px(g.corners_px)):
                    found.append(g)
    return found, passes


def find_tags_in(gray: np.ndarray, decoder: Decoder, regions: Sequence[Box], config: DecodeConfig = DecodeConfig(),
                 module_px_hint: float | None = None, small: np.ndarray | None = None,
                 quarter: np.ndarray | None = None) -> tuple[list[FoundCode], list[str]]:
    """`find_tags` on each part (x0, y0, x1, y1) of `gray` in `regions`, read as the whole
    frame would be (the same mode and scale), corners in `gray`'s pixels; a symbol read in
    two overlapping regions is kept once, and each pass is named once.

    `small` and `quarter` are the whole frame's 1/2 and 1/4 copies; their parts are used
    where a region's corner falls on their pixels (x0 and y0 multiples of 4), else the
    region's own copies are made."""
    found: list[FoundCode] = []
    passes: list[str] = []
    for x0, y0, x1, y1 in regions:
        aligned = x0 % 4 == 0 and y0 % 4 == 0
        part_small = small[y0 // 2:y1 // 2, x0 // 2:x1 // 2] if small is not None and aligned else None
        part_quarter = quarter[y0 // 4:y1 // 4, x0 // 4:x1 // 4] if quarter is not None and aligned else None
        codes, names = find_tags(gray[y0:y1, x0:x1], decoder, config, module_px_hint, part_small, part_quarter,
                                 gray.shape[1])
        for code in (replace(f, corners_px=_shift(f.corners_px, x0, y0)) for f in codes):
            if not _near_any(_centre(code.corners_px), found, 0.5 * _side_px(code.corners_px)):
                found.append(code)
        passes += [n for n in names if n not in passes]
    return found, passes


def _finder_centres(code: RawCode) -> list[Point]:
    """Where the three finder patterns of `code` lie: 3.5 modules in from its TL, TR and BL
    corners along both edges (BR has none; zxing extrapolates that corner)."""
    tl, tr, br, bl = code.corners_px
    k = 3.5 / max(code.modules, QR_MODULES_V1)
    return [(c[0] + k * (a[0] - c[0]) + k * (b[0] - c[0]), c[1] + k * (a[1] - c[1]) + k * (b[1] - c[1]))
            for c, a, b in ((tl, tr, bl), (tr, tl, br), (bl, br, tl))]


def fallback_regions(located: Sequence[RawCode], found: Sequence[FoundCode],
                     module_px_hint: float | None = None) -> list[tuple[Point, float]]:
    """(centre, half-width) of the regions the fallback passes decode for the symbols that
    were `located` but not decoded, given the codes `found` in the frame.

    A located symbol gets the region about its centre, half as wide as its side plus 16 px.
    One more than `MAX_LOCATED_SIDE_RATIO` times the typical side (the median of the codes
    found; without any, a version-1 symbol at `module_px_hint`) is three finder patterns of
    different symbols taken for one (zxing groups any three that make a right angle): then
    each of its finders gets a region of half-width twice the typical side plus 16 px (a
    finder lies anywhere on its own symbol), unless a code found already holds that finder.
    On a hard 4K pan (`benchmarks/indep_frames.py`) such groupings spanned 4–9 tag sides; a
    region about the whole took up to 200 ms with the variants, and the tags it read lay by
    one of the finders. The finders' regions read as many (69 sightings against 68), and
    the pan's slowest frame took 54 ms instead of 190.
    """
    sides = sorted(_side_px(f.corners_px) for f in found)
    typical = sides[len(sides) // 2] if sides else \
        (QR_MODULES_V1 * module_px_hint if module_px_hint else None)
    regions: list[tuple[Point, float]] = []
    for code in located:
        side = max(_side_px(code.corners_px), 8.0)
        if typical is None or side <= MAX_LOCATED_SIDE_RATIO * typical:
            regions.append((_centre(code.corners_px), side + 16.0))
            continue
        for finder in _finder_centres(code):
            if _near_any(finder, found, 0.75 * typical) or \
                    any(math.dist(finder, c) < 0.5 * typical for c, _ in regions):
                continue
            regions.append((finder, 2.0 * typical + 16.0))
    return regions


def downscaled(gray: np.ndarray, factor: float) -> np.ndarray:
    """`gray` shrunk by `factor`: area averaging for 2 (OpenCV's fast integer path), bilinear
    otherwise (non-integer area resampling costs ~10 ms on 4K; bilinear decodes as well)."""
    h, w = gray.shape[:2]
    if factor == int(factor):
        return cv2.resize(gray, (w // int(factor), h // int(factor)), interpolation=cv2.INTER_AREA)
    return cv2.resize(gray, (round(w / factor), round(h / factor)), interpolation=cv2.INTER_LINEAR)


def tag_geometry(corners: Sequence[Point]) -> tuple[Point, float]:
    """(centre, side) of a symbol from its corners."""
    return _centre(corners), _side_px(corners)
