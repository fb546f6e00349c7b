"""Ring markers (Hough circles in a region around each tag) and Algorithm 2 (association).

The paper's HoughCircles parameters are the defaults (dp 1.2, minDist 20 px, param1 50,
param2 30, radius 15–50 px), but the pixel lengths are taken to hold for a tag whose side
is `reference_side_px` (30 px) and are scaled by the actual tag side, so that they hold
at any altitude: the ring search covers radii of 0.5–1.67 tag sides. A Hough circle within
twice `assoc_sides` of the tag admits a sub-pixel search and verification
(`refine_ring`); Algorithm 2 then associates the verified ring whose centre lies within
`assoc_sides` (0.25) tag sides of the tag's centre. Running only on a region of interest
avoids the thousands of false circles (and ~27 s) of a full-frame 4K transform.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import cv2
import numpy as np

from scanner.model import Point, Ring, Tag

MIN_RING_CONTRAST = 20.0  # grey levels between a ring's darkest line and its surroundings
MAX_RING_RMS_NARROW = 0.12  # edge-point scatter allowed, as a share of the search half-width


@dataclass(frozen=True)
class RingConfig:
    enabled: bool = True
    dp: float = 1.2
    min_dist_px: float = 20.0
    param1: float = 50.0
    param2: float = 30.0
    min_radius_px: float = 15.0
    max_radius_px: float = 50.0
    reference_side_px: float = 30.0
    work_side_px: float = 20.0
    assoc_sides: float = 0.25
    inner_sides: float = 0.75
    refine_narrow_sides: float = 0.12
    median_ksize: int = 3

    def scaled(self, side_px: float) -> tuple[float, int, int, float]:
        """(minDist, minRadius, maxRadius, association threshold) in pixels for a tag of `side_px`."""
        k = side_px / self.reference_side_px
        return (max(1.0, self.min_dist_px * k), max(1, int(self.min_radius_px * k)),
                max(2, int(math.ceil(self.max_radius_px * k))), self.assoc_sides * side_px)


def _shrunk(corners: tuple[Point, ...], k: float) -> list[Point]:
    mx = sum(x for x, _ in corners) / len(corners)
    my = sum(y for _, y in corners) / len(corners)
    return [(mx + k * (x - mx), my + k * (y - my)) for x, y in corners]


def hough_circles(gray: np.ndarray, config: RingConfig, min_dist: float, r_min: int, r_max: int) -> np.ndarray:
    """`cv2.HoughCircles` after a median blur; an (N, 3) array of (x, y, r)."""
    blurred = cv2.medianBlur(gray, config.median_ksize)
    found = cv2.HoughCircles(blurred, cv2.HOUGH_GRADIENT, dp=config.dp, minDist=min_dist, param1=config.param1,
                             param2=config.param2, minRadius=r_min, maxRadius=r_max)
    return np.zeros((0, 3), np.float32) if found is None else found[0]


def candidates(center_px: Point, circles: np.ndarray, threshold_px: float) -> list[Ring]:
    """Algorithm 2's association: circles whose centre lies within `threshold_px` of the tag
    centre `center_px`, nearest first (the first that verifies is the tag's ring)."""
    if len(circles) == 0:
        return []
    d = np.hypot(circles[:, 0] - center_px[0], circles[:, 1] - center_px[1])
    order = np.argsort(d, kind="stable")
    return [Ring((float(circles[i, 0]), float(circles[i, 1])), float(circles[i, 2]))
            for i in order if d[i] <= threshold_px]


_UNIT = {}


def _unit_rays(rays: int) -> tuple[np.ndarray, np.ndarray]:
    if rays not in _UNIT:
        angles = np.linspace(0.0, 2.0 * np.pi, rays, endpoint=False)
        _UNIT[rays] = (np.cos(angles).astype(np.float32)[:, None], np.sin(angles).astype(np.float32)[:, None])
    return _UNIT[rays]


def _profiles(gray: np.ndarray, cx: float, cy: float, radii: np.ndarray, rays: int) -> np.ndarray:
    cos, sin = _unit_rays(rays)
    cx, cy = np.float32(cx), np.float32(cy)
    return cv2.remap(gray, cx + cos * radii, cy + sin * radii, cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_REPLICATE).astype(np.float32)


def _ray_minima(prof: np.ndarray, radii: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray] | None:
    """Per ray, the centre of its dark stroke: the darkness-weighted mean radius below the
    ray's mid-grey (robust to flat-bottomed wide strokes). (rows, radii) or None.

    Rays whose darkest sample lies on the window's edge (no stroke inside) are dropped.
    """
    n = prof.shape[1]
    k = prof.argmin(axis=1)
    rows = ((k > 0) & (k < n - 1)).nonzero()[0]
    if len(rows) < 0.7 * prof.shape[0]:
        return None
    p = prof[rows]
    lo, hi = p.min(axis=1, keepdims=True), p.max(axis=1, keepdims=True)
    if float((hi - lo).sum()) < MIN_RING_CONTRAST * len(rows):  # mean contrast (np.mean costs ~10 µs)
        return None
    w = np.maximum(0.5 * (lo + hi) - p, 0.0)
    return rows, (w @ radii.astype(np.float64)) / np.maximum(w.sum(axis=1), 1e-9)


def _fit_circle(px: np.ndarray, py: np.ndarray) -> tuple[float, float, float] | None:
    """Kåsa fit x² + y² = 2ax + 2by + c, solved in closed form about the centroid."""
    n = len(px)
    mx, my = float(px.sum()) / n, float(py.sum()) / n
    u, v = px - mx, py - my
    z = u * u + v * v
    suu, svv, suv = float(u @ u), float(v @ v), float(u @ v)
    suz, svz = float(u @ z), float(v @ z)
    det = suu * svv - suv * suv
    if det <= 1e-12:
        return None
    a0 = 0.5 * (suz * svv - svz * suv) / det
    b0 = 0.5 * (svz * suu - suz * suv) / det
    r2 = float(z.sum()) / n + a0 * a0 + b0 * b0
    return a0 + mx, b0 + my, math.sqrt(max(r2, 0.0))


def refine_ring(gray: np.ndarray, center_px: Point, r_lo_px: float, r_hi_px: float, narrow_px: float,
                rays: int = 32) -> Ring | None:
    """The dark ring about `center_px` with radius in [r_lo, r_hi], sub-pixel; None if there is none.

    1. The darkest radius of the mean radial profile: a ring is dark on every ray, while
       clutter (bar stripes, QR texture, shadows) averages out.
    2. On each of `rays` profiles, the darkest point within ±`narrow_px` of that radius
       (parabolic sub-sample), then a least-squares circle (Kåsa); repeated once about the
       fitted centre. A true ring gives an interior minimum on most rays, a clear contrast,
       and points on the circle; anything else is rejected.
    """
    cx, cy = center_px
    step = max(0.5, (r_hi_px - r_lo_px) / 48.0)
    radii = np.arange(max(1.0, r_lo_px), r_hi_px, step, dtype=np.float32)
    if len(radii) < 5:
        return None
    mean = _profiles(gray, cx, cy, radii, rays).sum(axis=0) * np.float32(1.0 / rays)
    k0 = int(mean.argmin())
    if float(mean.sum()) / len(mean) - float(mean[k0]) < MIN_RING_CONTRAST:
        return None  # no radius is dark on (nearly) every ray: clutter, not a ring
    r0 = float(radii[k0])
    narrow = narrow_px
    for _ in range(2):
        step = max(0.5, narrow / 12.0)
        radii = np.arange(max(1.0, r0 - narrow), r0 + narrow, step, dtype=np.float32)
        found = _ray_minima(_profiles(gray, cx, cy, radii, rays), radii, step)
        if found is None:
            return None
        rows, r_edge = found
        cos, sin = _unit_rays(rays)
        px = cx + cos[rows, 0] * r_edge
        py = cy + sin[rows, 0] * r_edge
        fit = _fit_circle(px, py)
        if fit is None:
            return None
        moved = math.hypot(fit[0] - cx, fit[1] - cy) + abs(fit[2] - r0)
        cx, cy, r0 = fit
        if moved < 0.25:  # already centred: a second pass would change nothing
            break
        narrow = max(2.0, 0.6 * narrow)
    dev = np.hypot(px - cx, py - cy) - r0
    rms = math.sqrt(float(dev @ dev) / len(dev))
    if rms > max(0.75, MAX_RING_RMS_NARROW * narrow_px) or not r_lo_px <= r0 <= r_hi_px:
        return None
    return Ring((float(cx), float(cy)), float(r0))


def find_ring(gray: np.ndarray, tag: Tag, config: RingConfig = RingConfig(),
              pyramid: Sequence[tuple[np.ndarray, int]] | tuple[np.ndarray, int] | None = None) -> Ring | None:
    """The ring around `tag`, searched in a region of the full-resolution `gray` (a view).

    The Hough transform runs on that region halved (`cv2.pyrDown`) until the tag is less
    than twice `work_side_px` wide, then resized to about `work_side_px` (Hough's cost
    grows fast with the radius range), with the paper's parameters scaled to that size; the
    circle is then refined at full resolution by `refine_ring`. `pyramid` = (downscaled
    frame, integer factor) pairs (or one pair) let the halving start from a copy that
    already exists: the coarsest one not coarser than the work level.
    """
    if not config.enabled:
        return None
    _, _, r_max, assoc = config.scaled(tag.side_px)
    cx, cy = tag.center_px
    half = r_max + 2 * config.median_ksize + 2
    level = 0
    while tag.side_px / 2 ** (level + 1) >= config.work_side_px:
        level += 1
    src, f = gray, 1
    levels = [pyramid] if isinstance(pyramid, tuple) else list(pyramid or [])
    for img, k in levels:
        if f < k <= 2 ** level:
            src, f = img, k
    h, w = src.shape[:2]
    # Region in the source level (pixel centres: x_level = (x + ½)/f − ½), whole work pixels.
    step = 2 ** level // f
    lx, ly, lhalf = (cx + 0.5) / f - 0.5, (cy + 0.5) / f - 0.5, half / f
    x0, y0 = max(0, int(lx - lhalf)), max(0, int(ly - lhalf))
    x1 = min(w, x0 + int(2 * lhalf / step + 1) * step)
    y1 = min(h, y0 + int(2 * lhalf / step + 1) * step)
    small = src[y0:y1, x0:x1]
    if small.size == 0:
        return None
    while step > 1 and min(small.shape[:2]) >= 2:
        small = cv2.pyrDown(small)
        step //= 2
    rest = config.work_side_px / (tag.side_px / 2 ** level)
    if rest < 0.8:
        small = cv2.resize(small, (max(1, round(small.shape[1] * rest)), max(1, round(small.shape[0] * rest))),
                           interpolation=cv2.INTER_LINEAR)
    sq = small.shape[1] / (x1 - x0) / f  # work pixels per full-resolution pixel
    # Blank the symbol itself: its module edges are most of Canny's edge pixels, and a ring
    # cannot lie inside a readable symbol.
    if small.base is not None or small is src:
        small = small.copy()
    # Full-resolution x ↔ work pixel c: c = (x − x0·f + ½)·sq − ½ (pixel centres at integers).
    quad = np.array([[(x - x0 * f + 0.5) * sq - 0.5, (y - y0 * f + 0.5) * sq - 0.5]
                     for x, y in _shrunk(tag.corners_px, 0.92)], np.float32)
    cv2.fillConvexPoly(small, np.round(quad * 16).astype(np.int32), int(small.max()), cv2.LINE_8, 4)
    min_dist, r_min, r_max_s, _ = config.scaled(tag.side_px * sq)
    if min(small.shape[:2]) < 2 * r_min:
        return None
    circles = hough_circles(small, config, min_dist, r_min, r_max_s)
    if len(circles) == 0:
        return None
    full = np.column_stack([(circles[:, 0] + 0.5) / sq - 0.5 + x0 * f, (circles[:, 1] + 0.5) / sq - 0.5 + y0 * f,
                            circles[:, 2] / sq])
    gh, gw = gray.shape[:2]
    fx0, fy0 = max(0, int(cx - half)), max(0, int(cy - half))
    fregion = gray[fy0:min(gh, int(cy + half) + 1), fx0:min(gw, int(cx + half) + 1)]
    # Hough's centres are quantised to a work pixel and pulled by clutter (bar stripes), so
    # it only has to place a circle within twice the association threshold; Algorithm 2's
    # threshold then applies to the refined, verified ring.
    ranked = candidates(tag.center_px, full, 2.0 * assoc)
    if not ranked:
        return None
    # A ring lies outside the symbol (corners at 0.71 sides) and within the paper's radius
    # range; search it from the tag's sub-pixel centre first (rings are printed concentric),
    # then from the associated Hough centres (quantised to a work pixel).
    r_lo = max(float(r_min) / sq, config.inner_sides * tag.side_px)
    r_hi = float(r_max)
    narrow = max(3.0, config.refine_narrow_sides * tag.side_px)
    for start in [tag.center_px] + [c.center_px for c in ranked]:
        fine = refine_ring(fregion, (start[0] - fx0, start[1] - fy0), r_lo, r_hi, narrow)
        if fine is None:
            continue
        ring = Ring((fine.center_px[0] + fx0, fine.center_px[1] + fy0), fine.radius_px)
        if math.dist(ring.center_px, tag.center_px) <= assoc:
            return ring
    return None
