"""QR decoding: a pluggable `Decoder` Protocol, the zxing-cpp backend, an optional pyzbar one,
and `find_tags`, the multi-pass strategy that makes 4K frames cheap.

Strategy (measured on 4K frames with 20 tags; see benchmarks/scanner_bench.py):

1. Decode a 2× downscaled grey copy (~4 ms instead of ~35 ms at full resolution). Measured
   on 10 composed 4K frames of 20 tags at random rotations, the downscaled pass alone finds
   200/200 at 6 px/module, 198/200 at 5 and 5.5, 187/200 at 4.5 and 188/200 at 4, so the
   pipeline uses it only while the previous frame's smallest module was ≥ 6 px. Between 4.5
   and 6 px/module it decodes a 1.5× (bilinear) copy instead: 160/160 at 5 px/module,
   200/200 at 4.5, but 198/200 at 4 (so not below 4.5), in ~10 ms against ~32 ms at full
   resolution.
2. Refine hits on a full-resolution view around them: decode the small region again for
   exact corners (a view, not a copy, of the frame). The pipeline does this only for tags
   without a ring, since a ring's centre is the product's position (Algorithm 2).
3. Fallback passes only where a symbol was located but not decoded (`RawCode.valid` is
   False): CLAHE, histogram equalisation, and blur plus adaptive threshold (the paper's
   preprocessing), on that region only.
4. A full-resolution pass when the downscaled pass found nothing, or when the caller says
   tags may be small (`module_px_hint` below `MIN_MODULE_PX_FOR_DOWNSCALE`; the pipeline
   feeds back the smallest module size of the previous frame).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, Sequence

import cv2
import numpy as np

from .errors import DecoderUnavailable
from .model import Point, RawCode

MIN_MODULE_PX_FOR_DOWNSCALE = 5.8  # 6 px/module nominal, less the decoder's ~3 % side error
MIN_MODULE_PX_FOR_THIRD = 4.4  # 1.5× downscale from 4.5 px/module nominal
FULL_RES_WIDTH_PX = 2560  # frames narrower than this are decoded at full resolution
QR_MODULES_V1 = 21


class Decoder(Protocol):
    """Finds QR symbols in a greyscale uint8 image. Corners are TL, TR, BR, BL of the symbol."""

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
    `valid=False`, which drives the fallback passes.
    """

    name = "zxing-cpp"

    def __init__(self, try_rotate: bool = False, try_invert: bool = False, return_errors: bool = True) -> None:
        import zxingcpp

        self._zx = zxingcpp
        self._kw = dict(formats=zxingcpp.BarcodeFormat.QRCode, try_rotate=try_rotate, try_downscale=False,
                        try_invert=try_invert, return_errors=return_errors)

    def decode(self, gray: np.ndarray) -> list[RawCode]:
        out = []
        for b in self._zx.read_barcodes(gray, **self._kw):
            p = b.position
            corners = _corners([(p.top_left.x, p.top_left.y), (p.top_right.x, p.top_right.y),
                                (p.bottom_right.x, p.bottom_right.y), (p.bottom_left.x, p.bottom_left.y)])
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
    return _corners([(x * scale + dx, y * scale + dy) for x, y in corners])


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


def find_tags(gray: np.ndarray, decoder: Decoder, config: DecodeConfig = DecodeConfig(),
              module_px_hint: float | None = None,
              small: np.ndarray | None = None) -> tuple[list[FoundCode], list[str]]:
    """All QR symbols in the full-resolution grey `gray`, with full-resolution corners.

    `small` may carry the frame already downscaled by `decode_factor(...)`. Returns the
    codes (deduplicated by position) and the names of the passes that ran.
    """
    h, w = gray.shape[:2]
    factor = decode_factor(w, config, module_px_hint)
    passes: list[str] = []
    found: list[FoundCode] = []
    located: list[tuple[Point, float]] = []  # (centre, side) of symbols seen but not decoded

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
                located.append((centre, side))

    if factor > 1:
        if small is None:
            small = downscaled(gray, factor)
        absorb(decoder.decode(small), gray.shape[1] / small.shape[1], f"downscale{factor:g}")
        passes.append(f"downscale{factor:g}")
        if config.refine:
            found = [refine_code(gray, decoder, f) for f in found]
    if factor == 1 or config.thorough or (config.full_res_if_empty and not found):
        absorb(decoder.decode(gray), 1.0, "full")
        passes.append("full")
    if config.fallback and located:
        passes.append("fallback")
        for centre, side in located:
            for g in _decode_region(decoder, gray, centre, side + 16.0, variants=True):
                if not _near_any(_centre(g.corners_px), found, 0.5 * _side_px(g.corners_px)):
                    found.append(g)
    return found, passes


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
