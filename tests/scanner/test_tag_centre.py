"""Tag centre accuracy on frames from a generator independent of `tests/scanner/synth.py`.

Each case is one segno symbol (version 2 or 3, error level M) printed on a white plate with
a 4-module quiet zone, rotated and scaled by one affine map onto a textured grey frame, then
lit unevenly (glare, a shadow edge), blurred (Gaussian or linear motion), noisy, and
JPEG-compressed as the table says. The
symbol is drawn by supersampling: the plate, at `PLATE_PX_PER_MODULE` pixels per module, is
warped onto a grid `SUPERSAMPLE` times finer than the frame and area-averaged down, as a
sensor integrates light over each pixel. So the true centre of the module grid is known
exactly from the map.

Coordinates follow OpenCV (and `scanner.model`): the centre of pixel (column i, row j) is
at (i, j), so a pixel covers [i − ½, i + ½). On the fine grid, fine pixel u maps to frame
coordinate (u + ½) / SUPERSAMPLE − ½; on the plate, module edge m lies at plate pixel
m · PLATE_PX_PER_MODULE − ½.

The tags are read the way `yard-scan detect` reads them (`Pipeline` with a thorough
`DecodeConfig`) and the way a flight does (the fast path, with the module-size hint of a
previous frame); the error is `Tag.center_px` against the true centre. The centre of the
decoder's corners (`decode.tag_geometry`, what a tag falls back to when its finder patterns
cannot be measured) is held to the same bound, and tags cut by the frame's edge take that
fallback. `MAX_CENTRE_ERROR_PX` is the requirement; the measured errors are far smaller
(docs/scanner.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np
import pytest
import segno
import zxingcpp

from scanner.decode import DecodeConfig, tag_geometry
from scanner.finders import finder_geometry
from scanner.model import Tag
from scanner.pipeline import Pipeline, PipelineConfig
from scanner.rings import RingConfig

FRAME_W_PX, FRAME_H_PX = 1280, 480  # ≥ 1280 px wide: the candidate-region path of 4K frames
CANVAS_PAD_PX = 200  # the plate is drawn on a larger canvas, so it may reach past the frame's edge
PLATE_PX_PER_MODULE = 8
SUPERSAMPLE = 4
PAPER_GREY, INK_GREY = 215, 35
MAX_CENTRE_ERROR_PX = 2.5
TYPICAL_CENTRE_ERROR_PX = 0.25  # 95th percentile over the table (measured 0.04; the darkness centroid 1.05)
MAX_CORNER_BIAS_PX = 0.15  # mean corner-centre offset per axis; zxing's own convention put it at +0.5
ANGLES_DEG = (0, 7, 23, 45, 61, 90, 133, 200, 317)
MODULE_PX = (3, 4, 5, 6)
PAYLOAD_VERSION = {"SB-123456": 2, "SB-907311": 3}


@dataclass(frozen=True)
class Degradation:
    """What the light and the camera add to a tag: glare (an additive Gaussian blob of
    `glare_dn` beside the tag's centre, saturating), a soft shadow edge across it (the light
    falls by `shadow_share`), Gaussian blur σ, a linear motion blur, noise, JPEG quality
    (0 = none)."""

    name: str
    gauss_sigma_px: float = 0.0
    motion_len_px: int = 0  # odd, so the kernel is symmetric about its centre pixel
    motion_angle_deg: float = 0.0
    jpeg_quality: int = 0
    noise_sigma: float = 3.0
    glare_dn: float = 0.0
    shadow_share: float = 0.0


SHARP = Degradation("sharp")
GAUSS = Degradation("gauss", gauss_sigma_px=1.0)
MOTION = Degradation("motion+jpeg", motion_len_px=5, motion_angle_deg=30.0, jpeg_quality=70)
BLUR_JPEG = Degradation("blur+jpeg", gauss_sigma_px=1.4, jpeg_quality=60, noise_sigma=4.0)
GLARE = Degradation("glare+blur", gauss_sigma_px=0.8, jpeg_quality=75, glare_dn=110.0)
SHADOW = Degradation("shadow+motion", motion_len_px=5, motion_angle_deg=100.0, jpeg_quality=70, shadow_share=0.55)
DEGRADATIONS = (SHARP, GAUSS, MOTION, BLUR_JPEG, GLARE, SHADOW)
GLARE_SIGMA_SIDES, GLARE_OFFSET_SIDES = 0.35, 0.45  # blob size and distance from the tag centre
SHADOW_OFFSET_SIDES, SHADOW_PENUMBRA_SIDES = 0.15, 0.3  # the shadow edge's distance from the centre, width


@dataclass(frozen=True)
class Case:
    """One frame: a symbol of `payload` at `module_px`, rotated by `angle_deg`, degraded.

    With `edge_margin_modules`, the symbol's leftmost point lies that many modules inside the
    frame's left edge (the quiet zone is cut), else its centre is near the frame's.
    """

    payload: str
    module_px: int
    angle_deg: float
    degradation: Degradation
    seed: int
    edge_margin_modules: float | None = None

    @property
    def name(self) -> str:
        edge = "" if self.edge_margin_modules is None else f"-edge{self.edge_margin_modules:g}"
        return f"{self.module_px}px-{self.angle_deg:g}deg-{self.degradation.name}{edge}"


def _cases() -> list[Case]:
    """Every size × every angle, each with two of the degradations in turn (so every size meets
    each of them at three angles); payloads alternate between the two versions."""
    payloads = sorted(PAYLOAD_VERSION)
    k = len(DEGRADATIONS)
    combos = [(m, a, DEGRADATIONS[(2 * i + j + m) % k])
              for m in MODULE_PX for i, a in enumerate(ANGLES_DEG) for j in (0, 1)]
    return [Case(payloads[i % 2], m, float(a), d, seed=1000 + i) for i, (m, a, d) in enumerate(combos)]


def _edge_cases() -> list[Case]:
    return [Case("SB-123456", m, float(a), GAUSS, seed=2000 + 10 * m + i, edge_margin_modules=1.0)
            for m in MODULE_PX for i, a in enumerate((0, 45, 200))]


CASES = _cases()
EDGE_CASES = _edge_cases()


@lru_cache(maxsize=None)
def _matrix(payload: str) -> np.ndarray:
    """The module matrix (1 = dark) of `payload` at its table version, without quiet zone."""
    qr = segno.make_qr(payload, error="m", version=PAYLOAD_VERSION[payload], boost_error=False)
    return np.array(qr.matrix, np.uint8)


def textured_background(seed: int, width_px: int = FRAME_W_PX, height_px: int = FRAME_H_PX) -> np.ndarray:
    """Grey ground (float): blotches at three scales, straight dark bars (steel), fine grain."""
    rng = np.random.default_rng(seed)
    img = np.full((height_px, width_px), 120.0, np.float32)
    for cell_px, sigma in ((160, 20.0), (24, 10.0), (5, 6.0)):
        coarse = rng.normal(0.0, sigma, (height_px // cell_px + 2, width_px // cell_px + 2))
        img += cv2.resize(coarse.astype(np.float32), (width_px, height_px), interpolation=cv2.INTER_CUBIC)
    for _ in range(6 * width_px // FRAME_W_PX):  # bar edges: long straight contrast lines across the frame
        y = int(rng.integers(0, height_px))
        cv2.line(img, (0, y), (width_px - 1, y + int(rng.integers(-80, 80))), 60.0, int(rng.integers(4, 14)),
                 cv2.LINE_AA)
    return img


def plate_transform(module_px: float, angle_deg: float, centre_px: tuple[float, float],
                    plate_modules: int) -> np.ndarray:
    """2×3 map from plate pixels to fine-grid pixels that rotates the plate by `angle_deg`
    (clockwise on screen, y down), scales it to `module_px` and puts its centre at `centre_px`."""
    k, p = SUPERSAMPLE, PLATE_PX_PER_MODULE
    a = math.radians(angle_deg)
    lin = (module_px * k / p) * np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    centre_plate = np.full(2, plate_modules / 2.0 * p - 0.5)
    centre_fine = k * (np.asarray(centre_px, np.float64) + 0.5) - 0.5
    return np.hstack([lin, (centre_fine - lin @ centre_plate)[:, None]])


def plate(modules_grey: np.ndarray) -> np.ndarray:
    """A square plate of grey modules at PLATE_PX_PER_MODULE, with a second channel of ones
    that marks where the plate is (its cover, after the warp)."""
    grey = modules_grey.astype(np.float32).repeat(PLATE_PX_PER_MODULE, 0).repeat(PLATE_PX_PER_MODULE, 1)
    return np.dstack([grey, np.ones_like(grey)])


@lru_cache(maxsize=None)
def symbol_plate(payload: str, quiet_modules: int = 4) -> np.ndarray:
    """The printed plate of `payload`: its symbol centred in a quiet zone of `quiet_modules`."""
    matrix = _matrix(payload)
    modules = np.full((matrix.shape[0] + 2 * quiet_modules,) * 2, PAPER_GREY, np.float32)
    modules[quiet_modules:-quiet_modules or None, quiet_modules:-quiet_modules or None] = np.where(
        matrix > 0, INK_GREY, PAPER_GREY)
    out = plate(modules)
    out.flags.writeable = False
    return out


def draw_plate(frame: np.ndarray, plate_img: np.ndarray, module_px: float, angle_deg: float,
               centre_px: tuple[float, float]) -> None:
    """Place `plate_img` (from `plate`) on the float `frame` in place, its centre at `centre_px`.

    The plate is warped onto the fine grid (bilinear, so its edges stay symmetric) and
    area-averaged down; the ground shows through where the plate covers a pixel only in part.
    Both steps are linear, so the warped grey (outside the plate 0) is already grey × cover,
    and since the ground is constant over a fine block, blending after the averaging is exact.
    """
    plate_modules, k = plate_img.shape[0] // PLATE_PX_PER_MODULE, SUPERSAMPLE
    a = math.radians(angle_deg)
    reach = int(math.ceil(module_px * plate_modules / 2 * (abs(math.cos(a)) + abs(math.sin(a))))) + 2
    x0, y0 = int(centre_px[0]) - reach, int(centre_px[1]) - reach
    size = 2 * reach + 1
    m = plate_transform(module_px, angle_deg, (centre_px[0] - x0, centre_px[1] - y0), plate_modules)
    fine = cv2.warpAffine(plate_img, m, (size * k, size * k), flags=cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=(0.0, 0.0))
    ink, cover = cv2.resize(fine, (size, size), interpolation=cv2.INTER_AREA).transpose(2, 0, 1)
    ground = frame[y0:y0 + size, x0:x0 + size]
    ground[...] = ink + (1.0 - cover) * ground


def _motion_kernel(length_px: int, angle_deg: float) -> np.ndarray:
    """A normalised line kernel, symmetric about its centre pixel (no shift of the image)."""
    kernel = np.zeros((length_px, length_px), np.float32)
    kernel[length_px // 2, :] = 1.0
    c = (length_px - 1) / 2.0
    kernel = cv2.warpAffine(kernel, cv2.getRotationMatrix2D((c, c), angle_deg, 1.0), (length_px, length_px))
    kernel = 0.5 * (kernel + kernel[::-1, ::-1])  # exact point symmetry despite interpolation
    return kernel / kernel.sum()


def degrade(frame: np.ndarray, d: Degradation, seed: int) -> np.ndarray:
    """The float frame as the camera delivers it: blurred, noisy, quantised, maybe JPEG'd."""
    img = frame
    if d.gauss_sigma_px:
        img = cv2.GaussianBlur(img, (0, 0), d.gauss_sigma_px)
    if d.motion_len_px:
        img = cv2.filter2D(img, -1, _motion_kernel(d.motion_len_px, d.motion_angle_deg))
    img = img + d.noise_sigma * np.random.default_rng(seed).standard_normal(img.shape, np.float32)
    out = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    if d.jpeg_quality:
        ok, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, d.jpeg_quality])
        assert ok
        out = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)
    return out


def true_centre_px(case: Case) -> tuple[float, float]:
    """Where `case` puts the centre of its symbol's module grid, in frame pixels."""
    rng = np.random.default_rng(case.seed)
    x, y = FRAME_W_PX / 2 + float(rng.uniform(-40, 40)), FRAME_H_PX / 2 + float(rng.uniform(-40, 40))
    if case.edge_margin_modules is not None:
        a = math.radians(case.angle_deg)
        half_extent = case.module_px * _matrix(case.payload).shape[0] / 2 * (abs(math.cos(a)) + abs(math.sin(a)))
        x = -0.5 + half_extent + case.edge_margin_modules * case.module_px  # the frame's left edge is at −½
    return x, y


def light(frame: np.ndarray, d: Degradation, centre_px: tuple[float, float], side_px: float, seed: int) -> None:
    """Uneven light on the float `frame` in place: `d`'s glare blob and shadow edge, each on a
    side of the tag (at a random bearing) so that they fall across some finder patterns."""
    rng = np.random.default_rng(seed + 1)
    yy, xx = np.mgrid[0:frame.shape[0], 0:frame.shape[1]].astype(np.float32)
    if d.glare_dn:
        a = rng.uniform(0.0, 2.0 * math.pi)
        gx = centre_px[0] + GLARE_OFFSET_SIDES * side_px * math.cos(a)
        gy = centre_px[1] + GLARE_OFFSET_SIDES * side_px * math.sin(a)
        frame += d.glare_dn * np.exp(-((xx - gx) ** 2 + (yy - gy) ** 2) / (2.0 * (GLARE_SIGMA_SIDES * side_px) ** 2))
    if d.shadow_share:
        a = rng.uniform(0.0, 2.0 * math.pi)
        dist = (xx - centre_px[0]) * math.cos(a) + (yy - centre_px[1]) * math.sin(a) - SHADOW_OFFSET_SIDES * side_px
        t = np.clip(0.5 + dist / (SHADOW_PENUMBRA_SIDES * side_px), 0.0, 1.0)
        frame *= 1.0 - d.shadow_share * t * t * (3.0 - 2.0 * t)  # smoothstep: a soft edge


def make_frame(case: Case) -> tuple[np.ndarray, tuple[float, float]]:
    """The degraded uint8 frame of `case` and the true centre of its symbol's module grid."""
    pad = CANVAS_PAD_PX
    canvas = textured_background(case.seed, FRAME_W_PX + 2 * pad, FRAME_H_PX + 2 * pad)
    x, y = true_centre_px(case)
    draw_plate(canvas, symbol_plate(case.payload), case.module_px, case.angle_deg, (x + pad, y + pad))
    frame = np.ascontiguousarray(canvas[pad:-pad, pad:-pad])
    if case.degradation.glare_dn or case.degradation.shadow_share:
        light(frame, case.degradation, (x, y), case.module_px * _matrix(case.payload).shape[0], case.seed)
    return degrade(frame, case.degradation, case.seed), (x, y)


def bare_zxing_reads(gray: np.ndarray, payload: str) -> bool:
    """Whether zxing-cpp, QR only but with its default search (rotation, downscale, inversion,
    its local binariser) on the whole frame, reads `payload`."""
    return any(b.valid and b.text == payload
               for b in zxingcpp.read_barcodes(gray, formats=zxingcpp.BarcodeFormat.QRCode))


DETECT = Pipeline(PipelineConfig(decode=DecodeConfig(thorough=True), rings=RingConfig(enabled=False)))
FLIGHT = Pipeline(PipelineConfig(rings=RingConfig(enabled=False)))


@dataclass(frozen=True)
class Reading:
    """What the scanner made of one case's frame: the tag (None: not read) per reading mode."""

    truth_px: tuple[float, float]
    bare: bool
    tags: dict[str, Tag | None]


def _read(pipeline: Pipeline, gray: np.ndarray, payload: str, module_px_hint: float | None) -> Tag | None:
    pipeline.tracks = ()  # every case is a first sighting
    pipeline.module_px_hint = module_px_hint
    tags = [d.tag for d in pipeline.process_frame(gray).detections if d.id == payload]
    return tags[0] if tags else None


@lru_cache(maxsize=None)
def reading(case: Case) -> Reading:
    """`case` read by `detect` (thorough, no module hint) and in flight (fast path, the hint a
    previous frame of this tag would leave: its module size)."""
    gray, truth = make_frame(case)
    tags = {"detect": _read(DETECT, gray, case.payload, None),
            "flight": _read(FLIGHT, gray, case.payload, float(case.module_px))}
    return Reading(truth, bare_zxing_reads(gray, case.payload), tags)


def _check_centres(case: Case) -> None:
    r = reading(case)
    for mode, tag in r.tags.items():
        if tag is None:
            assert not r.bare, f"bare zxing-cpp reads this tag, {mode} does not"
            continue
        error = math.dist(tag.center_px, r.truth_px)
        assert error <= MAX_CENTRE_ERROR_PX, (mode, "centre", error)
        # The centre a tag falls back to when its finder patterns cannot be measured.
        corner_error = math.dist(tag_geometry(tag.corners_px)[0], r.truth_px)
        assert corner_error <= MAX_CENTRE_ERROR_PX, (mode, "corners", corner_error)


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_tag_centre_within_tolerance(case: Case) -> None:
    _check_centres(case)


@pytest.mark.parametrize("case", EDGE_CASES, ids=[c.name for c in EDGE_CASES])
def test_tag_centre_at_the_frame_edge(case: Case) -> None:
    _check_centres(case)


def test_edge_cases_take_the_corner_fallback() -> None:
    """The edge table does test the fallback: a finder's window leaves the frame there."""
    fallbacks = 0
    for case in EDGE_CASES:
        r = reading(case)
        tag = r.tags["detect"]
        assert tag is not None, case.name  # a module of quiet zone is enough for zxing-cpp
        modules = _matrix(case.payload).shape[0]
        fallbacks += finder_geometry(make_frame(case)[0], tag.corners_px, modules) is None
    assert fallbacks >= len(EDGE_CASES) * 3 // 4


def test_the_centre_is_sub_pixel() -> None:
    """Most centres are far inside the requirement: a bias creeping back (from uneven light on
    the finder patterns, or a pixel convention) shows here first."""
    errors = [math.dist(tag.center_px, reading(c).truth_px)
              for c in CASES for tag in reading(c).tags.values() if tag is not None]
    assert float(np.percentile(errors, 95)) < TYPICAL_CENTRE_ERROR_PX


def test_decoder_corners_follow_the_pixel_convention() -> None:
    """Over the table, the centre of the decoder's corners is unbiased in x and in y (zxing-cpp
    counts from pixel edges; `scanner.model` puts pixel centres at integers)."""
    offsets = [np.subtract(tag_geometry(tag.corners_px)[0], reading(c).truth_px)
               for c in CASES for tag in reading(c).tags.values() if tag is not None]
    assert len(offsets) > len(CASES)
    bias = np.mean(offsets, axis=0)
    assert np.all(np.abs(bias) < MAX_CORNER_BIAS_PX), bias


@pytest.mark.parametrize("angle_deg", [0.0, 23.0, 200.0])
def test_the_generator_puts_a_module_where_the_map_says(angle_deg: float) -> None:
    """Generator check: the ink centroid of one dark module of a 3 × 3 plate lies at the plate
    centre plus the module's offset, rotated clockwise and scaled (pixel centres at integers)."""
    for row, col in ((1, 1), (0, 2)):
        frame = np.full((FRAME_H_PX, FRAME_W_PX), PAPER_GREY, np.float32)
        modules = np.full((3, 3), PAPER_GREY, np.float32)
        modules[row, col] = INK_GREY
        centre, module_px = (400.3, 300.7), 6.0
        draw_plate(frame, plate(modules), module_px, angle_deg, centre)
        ink = PAPER_GREY - frame
        ys, xs = np.nonzero(ink > 1e-3)
        w = ink[ys, xs]
        a = math.radians(angle_deg)
        dx, dy = (col - 1) * module_px, (row - 1) * module_px
        expected = (centre[0] + dx * math.cos(a) - dy * math.sin(a), centre[1] + dx * math.sin(a) + dy * math.cos(a))
        assert math.dist((float((xs * w).sum() / w.sum()), float((ys * w).sum() / w.sum())), expected) < 0.01
