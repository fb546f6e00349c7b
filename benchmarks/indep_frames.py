"""Independent test frames: QR tags and ring markers on yard-like 4K backgrounds, with ground truth.

A frame generator for measuring the scanner on images it was not developed against. It
shares nothing with our renderer (sitl/render.py, sitl/texture.py) nor with the scanner's
composed test frames (tests/scanner/synth.py): it imports neither, and only numpy, OpenCV
and segno.

    from benchmarks.indep_frames import make_frame, make_set, pan_frames
    frame = make_frame("hard", seed=3)        # grey uint8 3840×2160, frame.tags = ground truth

Pixel convention: OpenCV's, the centre of pixel (column i, row j) is at (i, j).

Scale: every tag is a 0.20 m QR symbol (version 2 or 3, payload "SB-" + 6 digits, segno,
error level M or Q); a tag's module size in px is drawn from its set's range, which sets
its own scale (px per metre = modules × module px / 0.20 m). Ring markers are paper sheets
(a white disc or square) with a black ring of radius 0.35–0.75 tag sides (7–15 cm) and a
stroke of 0.075–0.125 sides, lying BESIDE a tag (never concentric with it).

A frame is made in two steps:

1. the scene (`_scene`), in float grey levels: ground (sums of blurred random fields at
   three scales and a grain), stacks of steel bars (cylinder-shaded stripes of 2.5–5 cm
   bars with rust, straps across), the ring sheets and the labels (each label drawn by one
   affine warp of its module matrix on a 4× supersampled grid, then area-averaged, so its
   centre and corners are exact), straps partly across some labels, soft cast shadows;
2. the camera (`_expose`): lighting falloff (a random gradient, vignetting and a
   low-frequency field), glare (additive elliptical Gaussian blobs, saturating), defocus,
   motion blur (speed × exposure at the frame's ground sample distance, along the image's
   y axis ± 10°, the flight direction), sensor noise, 8-bit clipping, a JPEG round trip.

`pan_frames` makes one scene larger than the frame and crops a slow pan over it, with the
camera step per frame (frame-fixed lighting and glare, new noise, own JPEG), as a video.

Sets (`SETS`): `easy` (4–6 px/module, print contrast ~150–215 DN, mild noise, JPEG 80–92,
no motion blur) and `hard` (3–4 px/module, contrast ~25–140 DN and a darker frame, noise
4–8 DN, JPEG 55–80, motion blur 1–5 m/s × 1/250 s (up to ~2.5 modules), straps partly across 20 % of the tags,
glare on 20 %, more shadows). Every frame is a pure function of (set, seed, size).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np
import segno

TAG_SIZE_M = 0.20
WIDTH_PX, HEIGHT_PX = 3840, 2160
SUPERSAMPLE = 4  # label drawing: samples per pixel along each axis
LABEL_PX_PER_MODULE = 8  # the label's source image (module edges fall on its pixel edges)
STACK_LENGTH_M, STACK_WIDTH_M = 6.0, 1.2
STACK_GAP_M, STACK_END_GAP_M = 0.5, 1.0
STRAP_WIDTH_M = 0.05
FPS = 30.0

Point = tuple[float, float]


@dataclass(frozen=True)
class SetSpec:
    """The random ranges of one set (uniform within each (lo, hi))."""

    name: str
    module_px: tuple[float, float]
    tags_per_frame: tuple[int, int]
    paper_dn: tuple[float, float]
    ink_dn: tuple[float, float]
    noise_dn: tuple[float, float]
    jpeg_quality: tuple[int, int]
    defocus_sigma_px: tuple[float, float]
    light: tuple[float, float]  # lowest and highest gain across a frame
    shadows: tuple[int, int]
    shadow_strength: tuple[float, float]
    glare_blobs: tuple[int, int]  # glare anywhere in the frame
    glare_dn: tuple[float, float]
    speed_m_s: tuple[float, float] | None = None  # motion blur; None = none
    exposure_s: float = 1 / 250
    glare_on_tags: float = 0.0  # share of tags with a glare blob on them
    straps_on_tags: float = 0.0  # share of tags a strap partly crosses
    ring_share: float = 0.5
    unrotated_share: float = 0.2  # tags at exactly 0°
    versions: tuple[int, ...] = (2, 3)


SETS: dict[str, SetSpec] = {
    "easy": SetSpec("easy", module_px=(4.0, 6.0), tags_per_frame=(18, 26), paper_dn=(200.0, 235.0),
                    ink_dn=(20.0, 50.0), noise_dn=(1.5, 3.5), jpeg_quality=(80, 92), defocus_sigma_px=(0.3, 0.6),
                    light=(0.8, 1.05), shadows=(0, 2), shadow_strength=(0.25, 0.45), glare_blobs=(0, 2),
                    glare_dn=(40.0, 100.0)),
    "hard": SetSpec("hard", module_px=(3.0, 4.0), tags_per_frame=(18, 26), paper_dn=(140.0, 200.0),
                    ink_dn=(60.0, 115.0), noise_dn=(4.0, 8.0), jpeg_quality=(55, 80), defocus_sigma_px=(0.5, 0.9),
                    light=(0.5, 1.05), shadows=(2, 5), shadow_strength=(0.35, 0.6), glare_blobs=(2, 4),
                    glare_dn=(80.0, 180.0), speed_m_s=(1.0, 5.0), glare_on_tags=0.2, straps_on_tags=0.2),
}
_SET_KEY = {"easy": 1, "hard": 2}


@dataclass(frozen=True)
class TagTruth:
    """One drawn tag. `center_px` and `corners_px` (TL, TR, BR, BL of the symbol, without its
    quiet zone) are where it was drawn; `ring_*` describe the ring beside it, if any."""

    payload: str
    center_px: Point
    corners_px: tuple[Point, Point, Point, Point]
    module_px: float
    side_px: float
    version: int
    angle_deg: float
    ring_center_px: Point | None = None
    ring_radius_px: float | None = None
    strapped: bool = False
    glared: bool = False

    def shifted(self, dx: float, dy: float) -> TagTruth:
        ring = None if self.ring_center_px is None else (self.ring_center_px[0] + dx, self.ring_center_px[1] + dy)
        corners = tuple((x + dx, y + dy) for x, y in self.corners_px)
        return TagTruth(self.payload, (self.center_px[0] + dx, self.center_px[1] + dy), corners,  # type: ignore[arg-type]
                        self.module_px, self.side_px, self.version, self.angle_deg, ring, self.ring_radius_px,
                        self.strapped, self.glared)


@dataclass(frozen=True)
class Glare:
    center_px: Point
    sigma_px: tuple[float, float]
    angle_deg: float
    peak_dn: float


@dataclass(frozen=True)
class Frame:
    """A grey uint8 frame and its ground truth: the tags fully in view (`tags`) and every
    payload drawn in the scene (`scene_payloads`; a pan's frame may show part of others)."""

    image: np.ndarray
    tags: tuple[TagTruth, ...]
    set_name: str
    seed: int
    index: int
    px_per_m: float
    blur_px: float
    jpeg_quality: int
    scene_payloads: frozenset[str] = field(default_factory=frozenset)

    @property
    def payloads(self) -> set[str]:
        return {t.payload for t in self.tags}

    @property
    def rings(self) -> list[tuple[str, Point, float]]:
        return [(t.payload, t.ring_center_px, t.ring_radius_px) for t in self.tags
                if t.ring_center_px is not None and t.ring_radius_px is not None]


# ----------------------------------------------------------------------------- the scene


@dataclass
class _Scene:
    canvas: np.ndarray  # float32 grey levels
    tags: list[TagTruth]
    px_per_m: float


def _field(rng: np.random.Generator, w: int, h: int, cell_px: float) -> np.ndarray:
    """A smooth random field (σ ≈ 1) with features of about `cell_px`: random values on a
    coarse grid, cubic upsampling (Perlin-like value noise)."""
    gw, gh = max(2, int(math.ceil(w / cell_px)) + 2), max(2, int(math.ceil(h / cell_px)) + 2)
    coarse = rng.standard_normal((gh, gw)).astype(np.float32)
    return cv2.resize(coarse, (w, h), interpolation=cv2.INTER_CUBIC)


def _ground(rng: np.random.Generator, w: int, h: int, px_per_m: float) -> np.ndarray:
    base = rng.uniform(90.0, 140.0)
    # the octaves summed at half resolution (they are smooth there), then one upsampling
    hw, hh = (w + 1) // 2, (h + 1) // 2
    g = np.full((hh, hw), base, np.float32)
    for cell_m, amp in ((1.5, 16.0), (0.35, 9.0), (0.08, 6.0)):
        g += np.float32(amp * rng.uniform(0.6, 1.4)) * _field(rng, hw, hh, cell_m * px_per_m / 2)
    # gravel grain: a random field at half resolution
    g += np.float32(rng.uniform(4.0, 9.0)) * rng.standard_normal((hh, hw), dtype=np.float32)
    return cv2.resize(g, (w, h), interpolation=cv2.INTER_LINEAR)


def _stack_image(rng: np.random.Generator, px_per_m: float) -> np.ndarray:
    """One stack's top seen from above, axis-aligned: columns along the bars, rows across them."""
    length_px, width_px = int(round(STACK_LENGTH_M * px_per_m)), int(round(STACK_WIDTH_M * px_per_m))
    bar_px = rng.uniform(0.025, 0.05) * px_per_m
    base = rng.uniform(80.0, 150.0)
    v = np.arange(width_px, dtype=np.float32) + np.float32(rng.uniform(0, bar_px))
    idx = np.floor(v / bar_px).astype(int)
    t = v / np.float32(bar_px) - idx
    shade = np.sqrt(np.clip(1.0 - (2.0 * t - 1.0) ** 2, 0.0, 1.0))
    bars = base * rng.uniform(0.85, 1.15, idx.max() + 1).astype(np.float32)[idx]
    highlight = np.float32(rng.uniform(20.0, 60.0)) * np.exp(-((t - 0.38) / 0.09) ** 2)
    row = bars * (0.3 + 0.7 * shade) + highlight
    rust = 1.0 + 0.12 * _field(rng, length_px, width_px, 0.15 * px_per_m)
    img = (row[:, None] * rust).astype(np.float32)
    for _ in range(int(rng.integers(2, 4))):  # straps across the bars
        u = rng.uniform(0.1, 0.9) * length_px
        half = 0.5 * STRAP_WIDTH_M * px_per_m
        cols = np.arange(length_px, dtype=np.float32)
        cover = np.clip(half + 0.5 - np.abs(cols - np.float32(u)), 0.0, 1.0)
        img = img * (1.0 - cover[None, :]) + np.float32(rng.uniform(30.0, 80.0)) * cover[None, :]
    return img


def _paste_rotated(canvas: np.ndarray, src: np.ndarray, centre: Point, angle_deg: float) -> None:
    """Composite `src` (its centre at `centre`, rotated by `angle_deg`) onto `canvas`, clipped."""
    h, w = canvas.shape
    sh, sw = src.shape
    a = math.radians(angle_deg)
    ca, sa = math.cos(a), math.sin(a)
    hx, hy = sw / 2.0, sh / 2.0
    ext_x, ext_y = abs(ca) * hx + abs(sa) * hy, abs(sa) * hx + abs(ca) * hy
    x0, y0 = max(0, int(math.floor(centre[0] - ext_x)) - 1), max(0, int(math.floor(centre[1] - ext_y)) - 1)
    x1, y1 = min(w, int(math.ceil(centre[0] + ext_x)) + 2), min(h, int(math.ceil(centre[1] + ext_y)) + 2)
    if x1 <= x0 or y1 <= y0:
        return
    # src pixel (i, j) centre ↔ local (i + ½ − hx, j + ½ − hy) → frame, then − ROI origin
    m = np.array([[ca, -sa, 0.0], [sa, ca, 0.0]])
    m[:, 2] = (np.array(centre) - (x0, y0) + m[:, :2] @ np.array([0.5 - hx, 0.5 - hy]))
    size = (x1 - x0, y1 - y0)
    warped = cv2.warpAffine(src, m, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    alpha = cv2.warpAffine(np.ones_like(src), m, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                           borderValue=0)
    roi = canvas[y0:y1, x0:x1]
    roi += alpha * (warped - roi)


def _stacks(canvas: np.ndarray, rng: np.random.Generator, px_per_m: float) -> float:
    """Rows of stacks across the frame along a random yard axis; returns the axis (deg)."""
    h, w = canvas.shape
    axis = rng.uniform(0.0, 180.0)
    a = math.radians(axis)
    along, across = np.array([math.cos(a), math.sin(a)]), np.array([-math.sin(a), math.cos(a)])
    centre = np.array([w / 2.0, h / 2.0]) + rng.uniform(-0.5, 0.5, 2) * px_per_m
    pitch_across = (STACK_WIDTH_M + STACK_GAP_M) * px_per_m
    pitch_along = (STACK_LENGTH_M + STACK_END_GAP_M) * px_per_m
    reach = math.hypot(w, h) / 2 + STACK_LENGTH_M * px_per_m
    n_across, n_along = int(reach / pitch_across) + 1, int(reach / pitch_along) + 1
    for i in range(-n_across, n_across + 1):
        stagger = rng.uniform(0.0, pitch_along)
        for j in range(-n_along, n_along + 1):
            if rng.random() < 0.15:  # an empty slot: ground shows
                continue
            c = centre + across * (i * pitch_across + rng.uniform(-0.1, 0.1) * px_per_m) + along * (j * pitch_along + stagger)
            if not (-reach < c[0] - w / 2 < reach and -reach < c[1] - h / 2 < reach):
                continue
            half = 0.5 * STACK_LENGTH_M * px_per_m
            if c[0] < -half or c[0] > w + half or c[1] < -half or c[1] > h + half:
                continue
            _paste_rotated(canvas, _stack_image(rng, px_per_m), (float(c[0]), float(c[1])),
                           axis + rng.uniform(-3.0, 3.0))
    return axis


def _qr_matrix(payload: str, version: int, error: str) -> np.ndarray:
    qr = segno.make_qr(payload, version=version, error=error, boost_error=False)
    return np.array([list(row) for row in qr.matrix], np.uint8)


def _draw_label(canvas: np.ndarray, matrix: np.ndarray, centre: Point, module_px: float, angle_deg: float,
                quiet: int, paper: float, ink: float) -> tuple[Point, Point, Point, Point]:
    """Draw the label (symbol + `quiet` modules of paper) centred at `centre`; the symbol's corners."""
    n = matrix.shape[0]
    k = LABEL_PX_PER_MODULE
    label = np.pad(np.kron(1 - matrix, np.ones((k, k), np.uint8)), quiet * k, constant_values=1).astype(np.float32)
    a = math.radians(angle_deg)
    ca, sa = math.cos(a), math.sin(a)
    rot = np.array([[ca, -sa], [sa, ca]]) * module_px
    # symbol-centred module coordinates s → frame x = centre + rot @ s
    corners = [tuple(float(v) for v in np.array(centre) + rot @ np.array(s))
               for s in ((-n / 2, -n / 2), (n / 2, -n / 2), (n / 2, n / 2), (-n / 2, n / 2))]
    half_label = (n / 2 + quiet) * module_px * (abs(ca) + abs(sa))
    h, w = canvas.shape
    x0, y0 = int(math.floor(centre[0] - half_label)) - 1, int(math.floor(centre[1] - half_label)) - 1
    x1, y1 = int(math.ceil(centre[0] + half_label)) + 2, int(math.ceil(centre[1] + half_label)) + 2
    if x0 < 0 or y0 < 0 or x1 > w or y1 > h:
        raise ValueError("label outside the canvas")
    ss = SUPERSAMPLE
    # label pixel p → module coordinate u = (p + ½)/k − quiet − n/2 (symbol-centred)
    # → frame x = centre + rot @ u → supersampled q = (x − x0 + ½)·ss − ½
    lin = rot / k * ss
    off = (np.array(centre) - (x0, y0) + 0.5) * ss - 0.5 + rot @ np.full(2, 0.5 / k - quiet - n / 2) * ss
    m = np.column_stack([lin, off])
    size = ((x1 - x0) * ss, (y1 - y0) * ss)
    sup = cv2.warpAffine(label, m, size, flags=cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=-1)
    alpha = (sup >= 0).astype(np.float32)
    sup = np.maximum(sup, 0)
    value = cv2.resize(sup, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)
    cover = cv2.resize(alpha, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)
    roi = canvas[y0:y1, x0:x1]
    # value = mean over the label's samples of (1 paper / 0 ink) × their coverage
    drawn = ink * cover + (paper - ink) * value
    roi += drawn - cover * roi
    return corners[0], corners[1], corners[2], corners[3]


def _disc_cover(h: int, w: int, cx: float, cy: float, r: float, width: float | None = None) -> np.ndarray:
    """Anti-aliased coverage (0..1) of a disc (or, with `width`, a ring stroke) in an h × w grid."""
    yy, xx = np.ogrid[0:h, 0:w]
    d = np.hypot(xx.astype(np.float32) - np.float32(cx), yy.astype(np.float32) - np.float32(cy))
    if width is None:
        return np.clip(r + 0.5 - d, 0.0, 1.0)
    return np.clip(width / 2 + 0.5 - np.abs(d - np.float32(r)), 0.0, 1.0)


def _draw_ring_sheet(canvas: np.ndarray, rng: np.random.Generator, centre: Point, radius: float, stroke: float,
                     sheet: float, paper: float, ink: float) -> None:
    h, w = canvas.shape
    reach = sheet * math.sqrt(2) + 2
    x0, y0 = max(0, int(centre[0] - reach)), max(0, int(centre[1] - reach))
    x1, y1 = min(w, int(centre[0] + reach) + 2), min(h, int(centre[1] + reach) + 2)
    roi = canvas[y0:y1, x0:x1]
    cx, cy = centre[0] - x0, centre[1] - y0
    if rng.random() < 0.5:
        paper_cover = _disc_cover(y1 - y0, x1 - x0, cx, cy, sheet)
    else:  # a square sheet, rotated
        a = math.radians(rng.uniform(0, 90))
        yy, xx = np.ogrid[0:y1 - y0, 0:x1 - x0]
        dx, dy = xx.astype(np.float32) - np.float32(cx), yy.astype(np.float32) - np.float32(cy)
        u = np.abs(dx * math.cos(a) + dy * math.sin(a))
        v = np.abs(-dx * math.sin(a) + dy * math.cos(a))
        paper_cover = np.clip(sheet + 0.5 - np.maximum(u, v), 0.0, 1.0)
    roi += paper_cover * (paper - roi)
    ring_cover = _disc_cover(y1 - y0, x1 - x0, cx, cy, radius, stroke)
    roi += ring_cover * (ink - roi)


def _strap_over(canvas: np.ndarray, rng: np.random.Generator, tag: TagTruth) -> None:
    """A dark strap (0.05 m = 0.25 tag sides wide) across part of the tag."""
    side = tag.side_px
    psi = math.radians(rng.uniform(0, 180))
    nx, ny = math.cos(psi), math.sin(psi)
    offset = rng.choice([-1.0, 1.0]) * rng.uniform(0.2, 0.6) * side
    half_w = 0.5 * STRAP_WIDTH_M / TAG_SIZE_M * side
    h, w = canvas.shape
    reach = 1.6 * side
    cx, cy = tag.center_px
    x0, y0 = max(0, int(cx - reach)), max(0, int(cy - reach))
    x1, y1 = min(w, int(cx + reach) + 1), min(h, int(cy + reach) + 1)
    yy, xx = np.ogrid[y0:y1, x0:x1]
    d = (xx.astype(np.float32) - np.float32(cx)) * nx + (yy.astype(np.float32) - np.float32(cy)) * ny - offset
    cover = np.clip(half_w + 0.5 - np.abs(d), 0.0, 1.0)
    roi = canvas[y0:y1, x0:x1]
    roi += cover * (np.float32(rng.uniform(25.0, 70.0)) - roi)


def _shadows(canvas: np.ndarray, rng: np.random.Generator, spec: SetSpec, px_per_m: float) -> None:
    """Soft cast shadows: elongated quads (a stack's shadow, a pole's, the drone's) darkening the scene."""
    n = int(rng.integers(spec.shadows[0], spec.shadows[1] + 1))
    if n == 0:
        return
    h, w = canvas.shape
    q = 4
    mask = np.zeros(((h + q - 1) // q, (w + q - 1) // q), np.float32)
    for _ in range(n):
        c = rng.uniform((0, 0), (w, h))
        length, width = rng.uniform(1.0, 4.0) * px_per_m, rng.uniform(0.4, 1.5) * px_per_m
        a = math.radians(rng.uniform(0, 180))
        u, v = np.array([math.cos(a), math.sin(a)]), np.array([-math.sin(a), math.cos(a)])
        pts = np.array([c + su * length / 2 * u + sv * width / 2 * v for su, sv in ((-1, -1), (1, -1), (1, 1), (-1, 1))])
        poly = np.round(pts / q * 16).astype(np.int32)
        strength = rng.uniform(*spec.shadow_strength)
        layer = np.zeros_like(mask)
        cv2.fillConvexPoly(layer, poly, float(strength), cv2.LINE_AA, 4)
        mask = np.maximum(mask, layer)
    penumbra = rng.uniform(0.03, 0.12) * px_per_m / q
    mask = cv2.GaussianBlur(mask, (0, 0), max(0.5, penumbra))
    canvas *= 1.0 - cv2.resize(mask, (w, h), interpolation=cv2.INTER_LINEAR)


def _payloads(rng: np.random.Generator, n: int) -> list[str]:
    return [f"SB-{k:06d}" for k in rng.choice(1_000_000, size=n, replace=False)]


def _scene(spec: SetSpec, rng: np.random.Generator, w: int, h: int, n_tags: int) -> _Scene:
    m_nominal = sum(spec.module_px) / 2
    px_per_m = 25 * m_nominal / TAG_SIZE_M
    canvas = _ground(rng, w, h, px_per_m)
    _stacks(canvas, rng, px_per_m)
    paper_frame, ink_frame = rng.uniform(*spec.paper_dn), rng.uniform(*spec.ink_dn)
    payloads = _payloads(rng, n_tags)
    placed: list[tuple[float, float, float]] = []  # discs (x, y, r) that nothing may overlap
    tags: list[TagTruth] = []
    margin = 6.0
    for payload in payloads:
        for _attempt in range(60):
            version = int(rng.choice(spec.versions))
            n = 17 + 4 * version
            module = rng.uniform(*spec.module_px)
            side = n * module
            quiet = int(rng.integers(2, 5))
            angle = 0.0 if rng.random() < spec.unrotated_share else rng.uniform(0.0, 360.0)
            r_tag = (n / 2 + quiet) * module * math.sqrt(2)
            cx, cy = rng.uniform(r_tag + margin, w - r_tag - margin), rng.uniform(r_tag + margin, h - r_tag - margin)
            discs = [(cx, cy, r_tag)]
            ring = None
            if rng.random() < spec.ring_share:
                radius = rng.uniform(0.35, 0.75) * side
                stroke = rng.uniform(0.075, 0.125) * side
                sheet = radius + stroke / 2 + 0.05 * side
                phi = rng.uniform(0, 2 * math.pi)
                dist = r_tag + sheet * math.sqrt(2) + rng.uniform(0.05, 0.5) * side
                rx, ry = cx + dist * math.cos(phi), cy + dist * math.sin(phi)
                reach = sheet * math.sqrt(2)
                if not (reach + margin < rx < w - reach - margin and reach + margin < ry < h - reach - margin):
                    continue
                discs.append((rx, ry, reach))
                ring = (rx, ry, radius, stroke, sheet)
            gap = 0.1 * side
            if any(math.hypot(x - px, y - py) < r + pr + gap for x, y, r in discs for px, py, pr in placed):
                continue
            break
        else:
            continue  # no room left for this tag
        placed.extend(discs)
        paper = paper_frame * rng.uniform(0.95, 1.05)
        ink = ink_frame * rng.uniform(0.9, 1.1)
        if ring is not None:
            _draw_ring_sheet(canvas, rng, (ring[0], ring[1]), ring[2], ring[3], ring[4], paper, ink)
        matrix = _qr_matrix(payload, version, str(rng.choice(["m", "q"])))
        corners = _draw_label(canvas, matrix, (cx, cy), module, angle, quiet, paper, ink)
        tags.append(TagTruth(payload, (float(cx), float(cy)), corners, float(module), float(side), version,
                             float(angle), None if ring is None else (float(ring[0]), float(ring[1])),
                             None if ring is None else float(ring[2])))
    for i, t in enumerate(tags):
        if rng.random() < spec.straps_on_tags:
            _strap_over(canvas, rng, t)
            tags[i] = TagTruth(t.payload, t.center_px, t.corners_px, t.module_px, t.side_px, t.version, t.angle_deg,
                               t.ring_center_px, t.ring_radius_px, strapped=True)
    _shadows(canvas, rng, spec, px_per_m)
    return _Scene(canvas, tags, px_per_m)


# ----------------------------------------------------------------------------- the camera


def _light_field(rng: np.random.Generator, spec: SetSpec, w: int, h: int) -> np.ndarray:
    q = 8
    sw, sh = (w + q - 1) // q, (h + q - 1) // q
    yy, xx = np.mgrid[0:sh, 0:sw].astype(np.float32)
    a = rng.uniform(0, 2 * math.pi)
    g = (xx - sw / 2) * math.cos(a) + (yy - sh / 2) * math.sin(a)
    g = (g - g.min()) / max(float(g.max() - g.min()), 1e-6)
    r2 = ((xx - sw / 2) ** 2 + (yy - sh / 2) ** 2) / ((sw / 2) ** 2 + (sh / 2) ** 2)
    field = g * (1.0 - np.float32(rng.uniform(0.1, 0.3)) * r2) * (1.0 + 0.05 * _field(rng, sw, sh, sw / 3))
    field = (field - field.min()) / max(float(field.max() - field.min()), 1e-6)
    lo, hi = spec.light
    return cv2.resize(lo + (hi - lo) * field, (w, h), interpolation=cv2.INTER_LINEAR)


def _glare_field(glare: tuple[Glare, ...], w: int, h: int) -> np.ndarray | None:
    """The glare blobs' additive light (they are smooth: drawn at 1/4 resolution, upsampled)."""
    if not glare:
        return None
    q = 4
    sw, sh = (w + q - 1) // q, (h + q - 1) // q
    out = np.zeros((sh, sw), np.float32)
    for g in glare:
        sx, sy = g.sigma_px[0] / q, g.sigma_px[1] / q
        reach = 3.2 * max(sx, sy)
        cx, cy = (g.center_px[0] + 0.5) / q - 0.5, (g.center_px[1] + 0.5) / q - 0.5
        x0, y0 = max(0, int(cx - reach)), max(0, int(cy - reach))
        x1, y1 = min(sw, int(cx + reach) + 1), min(sh, int(cy + reach) + 1)
        if x1 <= x0 or y1 <= y0:
            continue
        yy, xx = np.ogrid[y0:y1, x0:x1]
        dx, dy = xx.astype(np.float32) - np.float32(cx), yy.astype(np.float32) - np.float32(cy)
        a = math.radians(g.angle_deg)
        u = dx * math.cos(a) + dy * math.sin(a)
        v = -dx * math.sin(a) + dy * math.cos(a)
        out[y0:y1, x0:x1] += np.float32(g.peak_dn) * np.exp(-0.5 * ((u / sx) ** 2 + (v / sy) ** 2))
    return cv2.resize(out, (w, h), interpolation=cv2.INTER_LINEAR)


def _random_glare(rng: np.random.Generator, spec: SetSpec, w: int, h: int, px_per_m: float) -> list[Glare]:
    out = []
    for _ in range(int(rng.integers(spec.glare_blobs[0], spec.glare_blobs[1] + 1))):
        s = rng.uniform(0.15, 0.5) * px_per_m
        out.append(Glare((rng.uniform(0, w), rng.uniform(0, h)), (s * rng.uniform(1.0, 2.5), s), rng.uniform(0, 180),
                         rng.uniform(*spec.glare_dn)))
    return out


def _motion_kernel(length_px: float, angle_deg: float) -> np.ndarray | None:
    """A normalised line kernel of `length_px` (a box of that length along `angle_deg`)."""
    if length_px < 0.5:
        return None
    size = int(math.ceil(length_px)) | 1
    size += 2
    k = np.zeros((size, size), np.float32)
    c = (size - 1) / 2
    a = math.radians(angle_deg)
    for t in np.linspace(-length_px / 2, length_px / 2, int(length_px * 8) + 1):
        x, y = c + t * math.cos(a), c + t * math.sin(a)
        i, j = int(math.floor(x)), int(math.floor(y))
        fx, fy = x - i, y - j
        k[j, i] += (1 - fx) * (1 - fy)
        k[j, i + 1] += fx * (1 - fy)
        k[j + 1, i] += (1 - fx) * fy
        k[j + 1, i + 1] += fx * fy
    return k / k.sum()


@dataclass(frozen=True)
class _Camera:
    light: np.ndarray
    glare: tuple[Glare, ...]
    defocus: float
    blur_px: float
    blur_angle_deg: float
    noise_dn: float
    jpeg_quality: int


def _camera(rng: np.random.Generator, spec: SetSpec, w: int, h: int, px_per_m: float, glare: list[Glare],
            speed_m_s: float | None = None) -> _Camera:
    if spec.speed_m_s is None:
        blur = 0.0
    else:
        speed = speed_m_s if speed_m_s is not None else rng.uniform(*spec.speed_m_s)
        blur = speed * spec.exposure_s * px_per_m
    return _Camera(_light_field(rng, spec, w, h), tuple(glare), rng.uniform(*spec.defocus_sigma_px), blur,
                   90.0 + rng.uniform(-10.0, 10.0), rng.uniform(*spec.noise_dn),
                   int(rng.integers(spec.jpeg_quality[0], spec.jpeg_quality[1] + 1)))


def _expose(scene: np.ndarray, cam: _Camera, rng: np.random.Generator) -> np.ndarray:
    img = scene * cam.light
    glare = _glare_field(cam.glare, img.shape[1], img.shape[0])
    if glare is not None:
        img += glare
    img = cv2.GaussianBlur(img, (0, 0), cam.defocus)
    kernel = _motion_kernel(cam.blur_px, cam.blur_angle_deg)
    if kernel is not None:
        img = cv2.filter2D(img, -1, kernel, borderType=cv2.BORDER_REFLECT)
    img += np.float32(cam.noise_dn) * rng.standard_normal(img.shape, dtype=np.float32)
    out = np.clip(img + 0.5, 0, 255).astype(np.uint8)
    ok, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, cam.jpeg_quality])
    assert ok
    return cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)


def _tag_glare(rng: np.random.Generator, spec: SetSpec, tags: list[TagTruth]) -> tuple[list[Glare], list[TagTruth]]:
    out, marked = [], []
    for t in tags:
        if rng.random() < spec.glare_on_tags:
            s = rng.uniform(0.25, 0.6) * t.side_px
            c = (t.center_px[0] + rng.uniform(-0.4, 0.4) * t.side_px, t.center_px[1] + rng.uniform(-0.4, 0.4) * t.side_px)
            out.append(Glare(c, (s * rng.uniform(1.0, 2.5), s), rng.uniform(0, 180), rng.uniform(*spec.glare_dn)))
            t = TagTruth(t.payload, t.center_px, t.corners_px, t.module_px, t.side_px, t.version, t.angle_deg,
                         t.ring_center_px, t.ring_radius_px, t.strapped, glared=True)
        marked.append(t)
    return out, marked


def _n_tags(spec: SetSpec, rng: np.random.Generator, area_share: float) -> int:
    return int(round(rng.integers(spec.tags_per_frame[0], spec.tags_per_frame[1] + 1) * area_share))


def make_frame(set_name: str, seed: int, width: int = WIDTH_PX, height: int = HEIGHT_PX) -> Frame:
    """One still frame of set `set_name` ("easy" or "hard"); a pure function of its arguments."""
    spec = SETS[set_name]
    rng = np.random.default_rng([_SET_KEY[set_name], 0, seed, width, height])
    scene = _scene(spec, rng, width, height, _n_tags(spec, rng, width * height / (WIDTH_PX * HEIGHT_PX)))
    on_tags, tags = _tag_glare(rng, spec, scene.tags)
    cam = _camera(rng, spec, width, height, scene.px_per_m, _random_glare(rng, spec, width, height, scene.px_per_m)
                  + on_tags)
    image = _expose(scene.canvas, cam, rng)
    return Frame(image, tuple(tags), set_name, seed, 0, scene.px_per_m, cam.blur_px, cam.jpeg_quality,
                 frozenset(t.payload for t in tags))


def make_set(set_name: str, count: int, seed: int = 0, width: int = WIDTH_PX, height: int = HEIGHT_PX) -> list[Frame]:
    """`count` still frames, seeds `seed`, `seed + 1`, ..."""
    return [make_frame(set_name, seed + i, width, height) for i in range(count)]


def pan_frames(set_name: str, seed: int, count: int, speed_m_s: float = 3.0, fps: float = FPS,
               width: int = WIDTH_PX, height: int = HEIGHT_PX) -> list[Frame]:
    """`count` consecutive frames of a pan over one scene at `speed_m_s` (the camera moves
    up the image, so the scene moves down by speed / fps × GSD px a frame).

    Lighting and glare are fixed in the frame (the sun's specular spot moves with the
    camera), noise and JPEG are new in every frame; a hard set's motion blur follows
    `speed_m_s`. A frame's `tags` are the tags whose symbol lies fully in it.
    """
    spec = SETS[set_name]
    rng = np.random.default_rng([_SET_KEY[set_name], 1, seed, width, height, count])
    px_per_m = 25 * (sum(spec.module_px) / 2) / TAG_SIZE_M
    step = speed_m_s / fps * px_per_m
    total_h = int(math.ceil(height + step * (count - 1))) + 1
    scene = _scene(spec, rng, width, total_h, _n_tags(spec, rng, width * total_h / (WIDTH_PX * HEIGHT_PX)))
    cam = _camera(rng, spec, width, height, px_per_m, _random_glare(rng, spec, width, height, px_per_m), speed_m_s)
    frames = []
    for k in range(count):
        # frame k shows canvas rows [y0, y0 + height); the scene moves down by `step` a frame
        y = total_h - height - k * step
        y0 = int(math.floor(y))
        frac = y - y0
        crop = scene.canvas[y0:y0 + height + 1]
        # sub-pixel shift by linear interpolation between rows (the scene is smooth at this scale)
        crop = (1 - frac) * crop[:height] + frac * crop[1:height + 1] if frac > 1e-6 else crop[:height].copy()
        tags = []
        for t in scene.tags:
            s = t.shifted(0.0, -y)
            ys = [c[1] for c in s.corners_px]
            if min(ys) >= s.module_px and max(ys) <= height - 1 - s.module_px:
                tags.append(s)
        image = _expose(crop.astype(np.float32), cam, np.random.default_rng([_SET_KEY[set_name], 2, seed, k]))
        frames.append(Frame(image, tuple(tags), set_name, seed, k, px_per_m, cam.blur_px, cam.jpeg_quality,
                            frozenset(t.payload for t in scene.tags)))
    return frames
