"""Composed test frames: QR tags (segno) at known centres, rotations, scales and lighting.

Pixel convention as OpenCV: the centre of pixel (i, j) is at x = i, y = j.

Shared by the scanner tests and `benchmarks/scanner_bench.py`. Every tag is drawn by
one affine warp of its module matrix, so its true centre and corners are known exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import segno


@dataclass(frozen=True)
class TagSpec:
    """One tag to draw: `center_px` is the centre of the QR symbol (not of its quiet zone)."""

    payload: str
    center_px: tuple[float, float]
    module_px: float = 5.0
    angle_deg: float = 0.0
    ring: bool = False
    ring_radius_sides: float = 1.05
    ring_width_sides: float = 0.08
    quiet_modules: int = 4


@dataclass(frozen=True)
class DrawnTag:
    payload: str
    center_px: tuple[float, float]
    side_px: float
    ring_radius_px: float | None


def module_matrix(payload: str) -> np.ndarray:
    """The QR module matrix (1 = dark) of `payload`, error level M, no border."""
    return np.array(segno.make(payload, error="m", micro=False).matrix, dtype=np.uint8)


def background(width_px: int, height_px: int, seed: int = 0, level: int = 128) -> np.ndarray:
    """A concrete-like grey texture: smooth blotches plus fine grain."""
    rng = np.random.default_rng(seed)
    coarse = rng.normal(0.0, 18.0, (height_px // 64 + 2, width_px // 64 + 2)).astype(np.float32)
    coarse = cv2.resize(coarse, (width_px, height_px), interpolation=cv2.INTER_CUBIC)
    grain = rng.normal(0.0, 6.0, (height_px, width_px)).astype(np.float32)
    return np.clip(level + coarse + grain, 0, 255).astype(np.uint8)


def draw_tag(image: np.ndarray, spec: TagSpec) -> DrawnTag:
    """Warp `spec` into the grey `image` in place and return its true geometry."""
    matrix = module_matrix(spec.payload)
    n = matrix.shape[0]
    q = spec.quiet_modules
    # The plate (symbol + quiet zone) at 1 px per module; 255 = white.
    plate = np.full((n + 2 * q, n + 2 * q), 255, np.uint8)
    plate[q:q + n, q:q + n] = np.where(matrix > 0, 0, 255)
    s = spec.module_px
    a = math.radians(spec.angle_deg)
    c, si = math.cos(a) * s, math.sin(a) * s
    cx, cy = spec.center_px
    mid = (n + 2 * q) / 2.0  # plate-pixel coordinate of the symbol centre
    # OpenCV convention: pixel centres at integer coordinates; the plate's centre is mid − ½.
    m = np.array([[c, -si, cx - (c - si) * (mid - 0.5)],
                  [si, c, cy - (si + c) * (mid - 0.5)]], np.float64)
    h, w = image.shape[:2]
    side = n * s
    radius = spec.ring_radius_sides * side if spec.ring else None
    reach = (radius or 0.0) + side * (0.75 + spec.ring_width_sides) + q * s + 4
    x0, x1 = max(0, int(cx - reach)), min(w, int(cx + reach) + 1)
    y0, y1 = max(0, int(cy - reach)), min(h, int(cy + reach) + 1)
    roi = image[y0:y1, x0:x1]
    if spec.ring and radius is not None:
        # White backing disc, then the black annulus, drawn at 1/16 px precision.
        shift = 4
        ctr = (int(round((cx - x0) * 16)), int(round((cy - y0) * 16)))
        outer = radius + spec.ring_width_sides * side / 2
        cv2.circle(roi, ctr, int(round((outer + 0.1 * side) * 16)), 255, -1, cv2.LINE_AA, shift)
        cv2.circle(roi, ctr, int(round(radius * 16)), 0, max(1, int(round(spec.ring_width_sides * side))),
                   cv2.LINE_AA, shift)
    local = m.copy()
    local[0, 2] -= x0
    local[1, 2] -= y0
    size = (x1 - x0, y1 - y0)
    # Plate over the background with an anti-aliased edge (alpha from the same warp).
    warped = cv2.warpAffine(plate, local, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                            borderValue=255).astype(np.float32)
    alpha = cv2.warpAffine(np.full(plate.shape, 1.0, np.float32), local, size, flags=cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
    roi[...] = np.clip(alpha * warped + (1.0 - alpha) * roi, 0, 255).astype(np.uint8)
    return DrawnTag(spec.payload, (cx, cy), side, radius)


def apply_lighting(image: np.ndarray, gain: float = 1.0, offset: float = 0.0,
                   gradient: float = 0.0) -> np.ndarray:
    """Scale brightness: `gain`·I + `offset`, plus a left-to-right ramp of `gradient` grey levels."""
    out = image.astype(np.float32) * gain + offset
    if gradient:
        out += np.linspace(-gradient / 2, gradient / 2, image.shape[1], dtype=np.float32)[None, :]
    return np.clip(out, 0, 255).astype(np.uint8)


def grid_scene(width_px: int, height_px: int, count: int, module_px: float, seed: int = 0,
               ring_share: float = 0.7, prefix: str = "SB-") -> tuple[np.ndarray, list[DrawnTag]]:
    """`count` tags on a jittered grid with random rotations; ~`ring_share` of them ringed."""
    rng = np.random.default_rng(seed)
    img = background(width_px, height_px, seed)
    cols = max(1, int(math.ceil(math.sqrt(count * width_px / height_px))))
    rows = int(math.ceil(count / cols))
    cell_w, cell_h = width_px / cols, height_px / rows
    drawn = []
    for i in range(count):
        r, c = divmod(i, cols)
        jitter = 0.12
        cx = (c + 0.5 + rng.uniform(-jitter, jitter)) * cell_w
        cy = (r + 0.5 + rng.uniform(-jitter, jitter)) * cell_h
        spec = TagSpec(f"{prefix}{seed:02d}{i:04d}", (float(cx), float(cy)), module_px,
                       float(rng.uniform(0, 360)), ring=bool(rng.random() < ring_share))
        drawn.append(draw_tag(img, spec))
    return img, drawn


@dataclass(frozen=True)
class SweepFrame:
    image: np.ndarray
    t_s: float
    lat: float
    lon: float
    heading_deg: float
    waypoint: int


def yard(width_px: int = 3600, height_px: int = 1400, rows: int = 3, cols: int = 6, module_px: float = 5.0,
         seed: int = 0, ring_share: float = 0.7) -> tuple[np.ndarray, list[DrawnTag]]:
    """A top view of a small yard: rows × cols tags on a jittered grid (ground-truth pixels)."""
    rng = np.random.default_rng(seed)
    img = background(width_px, height_px, seed)
    drawn = []
    for r in range(rows):
        for c in range(cols):
            cx = (c + 0.5) * width_px / cols + rng.uniform(-40, 40)
            cy = (r + 0.5) * height_px / rows + rng.uniform(-30, 30)
            spec = TagSpec(f"SB-{r:02d}{c:03d}", (float(cx), float(cy)), module_px, float(rng.uniform(0, 360)),
                           ring=bool(rng.random() < ring_share))
            drawn.append(draw_tag(img, spec))
    return img, drawn


def sweep(yard_img: np.ndarray, frame_w: int = 1280, frame_h: int = 720, step_px: int = 240,
          lat0: float = 47.0, lon0: float = 8.0, m_per_px: float = 0.2 / 105.0,
          lanes: int = 2) -> list[SweepFrame]:
    """A boustrophedon over `yard_img`: lane 0 flies east (heading 90), lane 1 west (heading 270).

    The camera is nadir; a frame's image top points along the heading, so the crop is rotated
    by the heading. (lat0, lon0) is the yard image's top-left corner.
    """
    from yardcore.geodesy import offset_to_latlon

    H, W = yard_img.shape[:2]
    frames = []
    t = 0.0
    for lane in range(lanes):
        cy = frame_w / 2 + lane * (H - frame_w) / max(1, lanes - 1)
        xs = list(range(frame_h // 2, W - frame_h // 2 + 1, step_px))
        heading = 90.0 if lane % 2 == 0 else 270.0
        if heading == 270.0:
            xs = xs[::-1]
        for k, cx in enumerate(xs):
            # Heading 90: image up = east = yard +x, image right = south = yard +y.
            m = cv2.getRotationMatrix2D((float(cx), float(cy)), heading, 1.0)
            m[0, 2] += frame_w / 2 - cx  # principal point (W/2, H/2), as sitl.render
            m[1, 2] += frame_h / 2 - cy
            crop = cv2.warpAffine(yard_img, m, (frame_w, frame_h), flags=cv2.INTER_LINEAR,
                                  borderMode=cv2.BORDER_REFLECT)
            lat, lon = offset_to_latlon(lat0, lon0, cx * m_per_px, -cy * m_per_px)
            frames.append(SweepFrame(crop, t, lat, lon, heading, lane * 100 + k))
            t += 1 / 30
    return frames
