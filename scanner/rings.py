"""Ring markers (candidate circles, verified sub-pixel) and Algorithm 2 (association).

Two placements of the marker are looked for:

* **Around the tag** (printed concentric with it, radius ~0.9 tag side). The paper's pixel
  lengths (radius 15–50 px) are taken to hold for a tag whose side is `reference_side_px`
  (30 px) and are scaled by the actual tag side, so that they hold at any altitude: radii
  of 0.75 (outside the symbol) to 1.67 tag sides. The ring is first verified about the
  tag's own centre (`refine_ring`, no candidate needed); else a candidate circle within twice
  `assoc_sides` of the tag admits a sub-pixel search and verification (`refine_ring`); the
  ring must then be centred within `assoc_sides` (0.25) tag sides of the tag's centre.
  This placement is outside the paper's 7–15 cm for any tag above 8 cm, hence a search of
  its own.
* **Beside the tag** (the paper's marker, radius `min_radius_m`–`max_radius_m` = 7–15 cm,
  anywhere near the tag). Needs the metric scale: the tag's own measured side over the
  known tag size gives pixels per metre at the tag's plane, which the marker shares.
  Candidate circles whose centre lies within `search_sides` (4) tag sides of the tag
  centre are verified by `refine_ring`; verified rings within `threshold_sides` (3) tag
  sides are the tag's candidates. The threshold covers a marker stuck next to the label
  (its centre ~1.6 sides away for a 20 cm tag and a 10 cm marker on its own disc) with room
  to spare, and stays under half the ~8.5 sides (1.7 m) between tags on neighbouring
  stacks, so a ring within it is nearer its own tag than any other tag's.

Candidate circles come from `RingConfig.detector`: "contours" (`frame_circles`: the round
light holes that dark closed strokes enclose, found once per frame on a downscaled copy of
it), "hough" (the paper's `cv2.HoughCircles` with its parameters, dp 1.2, minDist 20 px,
param1 50, param2 30, on a small region about each tag, downscaled so the tag is ~20 px
wide or the smallest ring ~8 px: a full-frame 4K transform finds thousands of false
circles and costs seconds), or "both" (contours, then Hough for a tag where they verify
nothing). The verification is the same for all.

Algorithm 2 (`associate`) then gives each tag the nearest candidate ring, one ring per tag
and one tag per ring across the frame (greedy, nearest pair first), and the product's
position is that ring's centre (for a frame without it, see `scanner.pipeline`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from statistics import median
from typing import Sequence

import cv2
import numpy as np

from scanner.errors import BadParameter
from scanner.model import Point, Ring, Tag

MIN_RING_CONTRAST = 20.0  # grey levels between a ring's darkest line and its surroundings
RING_RAY_SHARE = 0.6  # the share of rays on which a ring must show: a strap or glare may hide the rest
DETECTORS = ("hough", "contours", "both")
MIN_HOLE_FILL = 0.6  # a hole's area over its enclosing circle's: a disc seen ≤ 30° off-axis fills 0.87
MAX_RING_RMS_NARROW = 0.12  # edge-point scatter allowed, as a share of the search half-width
DEFAULT_RING_THRESHOLD_SIDES = 3.0  # Algorithm 2's association threshold (see the module's docstring)


@dataclass(frozen=True)
class RingConfig:
    """The ring search. Pixel lengths hold for a tag of `reference_side_px`; `*_sides` are
    in tag sides, `*_m` in metres at the tag's plane (they need the tag size)."""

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
    # Markers beside the tag: the paper's 7–15 cm radius, looked for near the tag.
    beside: bool = True
    min_radius_m: float = 0.07
    max_radius_m: float = 0.15
    search_sides: float = 4.0
    threshold_sides: float = DEFAULT_RING_THRESHOLD_SIDES
    radius_tolerance: float = 0.03  # the scale's own error: a 7.0 cm ring may measure 6.9 cm
    work_ring_px: float = 8.0  # the smallest admissible ring's radius where Hough looks beside the tag
    max_refines: int = 8  # candidate circles verified per tag, nearest first (~0.05 ms each, ~0.4 re-centred)
    # Where candidate circles come from: "hough" (the paper's cv2.HoughCircles on a region
    # about each tag), "contours" (`frame_circles`: the light holes of dark closed strokes,
    # found once per frame), or "both" (contours, then Hough for a tag where they verify nothing).
    detector: str = "contours"
    hole_contrast: float = 6.0  # grey levels a stroke pixel lies below its neighbourhood's mean (contours)

    def __post_init__(self) -> None:
        if not 0 < self.min_radius_m < self.max_radius_m:
            raise BadParameter(f"ring radius range must satisfy 0 < min < max, got "
                             f"{self.min_radius_m}–{self.max_radius_m} m")
        if self.detector not in DETECTORS:
            raise BadParameter(f"ring detector must be one of {', '.join(DETECTORS)}, got {self.detector!r}")
        if not 0 < self.threshold_sides <= self.search_sides:
            raise BadParameter(f"the association threshold ({self.threshold_sides} sides) must be positive and "
                             f"within the search radius ({self.search_sides} sides)")

    def scaled(self, side_px: float) -> tuple[float, int, int, float]:
        """(minDist, minRadius, maxRadius, association threshold) in pixels for a tag of `side_px`."""
        k = side_px / self.reference_side_px
        return (max(1.0, self.min_dist_px * k), max(1, int(self.min_radius_px * k)),
                max(2, int(math.ceil(self.max_radius_px * k))), self.assoc_sides * side_px)


def with_threshold(config: RingConfig, threshold_sides: float) -> RingConfig:
    """`config` with Algorithm 2's association threshold at `threshold_sides` tag sides (a
    site that sticks its markers right beside the labels lowers it, so that a tag next to
    an unread neighbour is not given that neighbour's marker), the search for candidates
    widened to reach it if need be. BadParameter unless it is a positive finite number."""
    if not (math.isfinite(threshold_sides) and threshold_sides > 0):
        raise BadParameter(f"ring threshold must be a positive number of tag sides, got {threshold_sides!r}")
    return replace(config, threshold_sides=threshold_sides, search_sides=max(config.search_sides, threshold_sides))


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


def hole_circles(image: np.ndarray, r_min: float, r_max: float, contrast: float) -> np.ndarray:
    """Circles (x, y, r) in `image` where a dark closed stroke encloses a round light hole of
    radius about `r_min`–`r_max` (pixels of `image`): an (N, 3) float32 array.

    A pixel is light unless it lies `contrast` below the mean of the square about it that
    is as wide as the largest hole: a ring's stroke is then dark and its inside (white
    paper, the brightest thing near it) light whatever the light level, while the inside
    of a dark disc of that size stays dark (the square reaches the light around it). The
    light regions (4-connected, `cv2.connectedComponentsWithStats`) that do not touch the
    image's edge, whose bounding box has the size of a ring's inside (the stroke takes up
    to a fifth of the radius; blur and a tilt up to 60° more), that fill at least
    `MIN_HOLE_FILL` of the ellipse in that box, and that are `contrast` brighter than the
    band around them (the stroke; inside a large uniform region that band is no darker)
    are the candidates, centred on the region's centroid. Every candidate is verified
    (`refine_ring`) before it counts.
    """
    h, w = image.shape[:2]
    block = 2 * int(math.ceil(1.1 * r_max)) + 1
    light = cv2.adaptiveThreshold(image, 255, cv2.ADAPTIVE_THRESH_MEAN_C, cv2.THRESH_BINARY, block, contrast)
    _, labels, stats, centroids = cv2.connectedComponentsWithStats(light, connectivity=4, ltype=cv2.CV_32S)
    x, y, bw, bh, area = (stats[:, i] for i in range(5))
    big, small = np.maximum(bw, bh), np.minimum(bw, bh)
    keep = ((x > 0) & (y > 0) & (x + bw < w) & (y + bh < h)
            & (big >= r_min) & (big <= 2.2 * r_max) & (small >= 0.5 * big)
            & (area >= MIN_HOLE_FILL * (math.pi / 4) * bw * bh))
    keep[0] = False  # label 0 is the dark pixels
    found = []
    for k in np.flatnonzero(keep):
        x0, y0, x1, y1 = int(x[k]), int(y[k]), int(x[k] + bw[k]), int(y[k] + bh[k])
        m = max(2, int(big[k]) // 4)
        hole = labels[y0:y1, x0:x1] == k
        inside = float(image[y0:y1, x0:x1][hole].sum())
        band = image[max(0, y0 - m):y1 + m, max(0, x0 - m):x1 + m]
        n_band = band.size - int(area[k])
        if n_band > 0 and inside / int(area[k]) >= (float(band.sum()) - inside) / n_band + contrast:
            found.append((centroids[k, 0], centroids[k, 1], 0.25 * (bw[k] + bh[k])))
    return np.array(found, np.float32).reshape(-1, 3)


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


def _share_at_least(values: np.ndarray, share: float) -> np.ndarray:
    """Per column of `values` (rows: rays), the largest v that at least `share` of the rows
    reach (≥ v): an order statistic, so a few outlying rays do not move it."""
    k = max(0, math.ceil(share * values.shape[0]) - 1)
    return -np.partition(-values, k, axis=0)[k]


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
    if _share_at_least(hi[:, 0] - lo[:, 0], RING_RAY_SHARE) < MIN_RING_CONTRAST:
        return None  # clear on too few rays: a few rays across a neighbour's stroke are not a ring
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

    1. The darkest radius of the radial profile that `RING_RAY_SHARE` of the rays reach: a
       ring is dark on most rays, while clutter (bar stripes, QR texture, shadows, a
       neighbour's stroke crossing a few rays) is not; a mean would let a few black rays
       make a dip on a featureless patch.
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
    typical = -_share_at_least(-_profiles(gray, cx, cy, radii, rays), RING_RAY_SHARE)  # dark on that share of rays
    k0 = int(typical.argmin())
    if float(typical.sum()) / len(typical) - float(typical[k0]) < MIN_RING_CONTRAST:
        return None  # no radius is dark on most rays: clutter, not a ring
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




Pyramid = Sequence[tuple[np.ndarray, int]] | tuple[np.ndarray, int] | None


@dataclass(frozen=True)
class _Work:
    """A region of the frame at the Hough transform's working scale (its own copy).

    Full-resolution x ↔ work pixel c: c = (x − ox + ½)·scale − ½ (pixel centres at integers).
    """

    image: np.ndarray
    scale: float
    ox: float
    oy: float

    def to_work(self, x: float, y: float) -> Point:
        return (x - self.ox + 0.5) * self.scale - 0.5, (y - self.oy + 0.5) * self.scale - 0.5

    def to_full(self, circles: np.ndarray) -> np.ndarray:
        """(N, 3) work-pixel circles (x, y, r) at full resolution."""
        k = 1.0 / self.scale
        return np.column_stack([(circles[:, 0] + 0.5) * k - 0.5 + self.ox,
                                (circles[:, 1] + 0.5) * k - 0.5 + self.oy, circles[:, 2] * k])


def _work_region(gray: np.ndarray, center_px: Point, half_px: float, want: float,
                 pyramid: Pyramid = None) -> _Work | None:
    """The square of half-side `half_px` about `center_px`, scaled by about `want` (≤ 1).

    Halved (`cv2.pyrDown`) while the scale stays at or above `want`, then resized by the
    remaining factor when that is below 0.8. `pyramid` = (downscaled frame, integer
    factor) pairs (or one pair) let the halving start from a copy that already exists: the
    coarsest one not coarser than the work level. The image is a copy, free to draw on.
    """
    cx, cy = center_px
    level = 0
    while 2.0 ** -(level + 1) >= want:
        level += 1
    src, f = gray, 1
    levels = [pyramid] if isinstance(pyramid, tuple) else list(pyramid or [])
    for img, k in levels:
        if f < k <= 2 ** level:
            src, f = img, k
    h, w = src.shape[:2]
    # Region in the source level (pixel centres: x_level = (x + ½)/f − ½), whole work pixels.
    step = 2 ** level // f
    lx, ly, lhalf = (cx + 0.5) / f - 0.5, (cy + 0.5) / f - 0.5, half_px / f
    x0, y0 = max(0, int(lx - lhalf)), max(0, int(ly - lhalf))
    x1 = min(w, x0 + int(2 * lhalf / step + 1) * step)
    y1 = min(h, y0 + int(2 * lhalf / step + 1) * step)
    small = src[y0:y1, x0:x1]
    if small.size == 0:
        return None
    while step > 1 and min(small.shape[:2]) >= 2:
        small = cv2.pyrDown(small)
        step //= 2
    rest = want * 2 ** level
    if rest < 0.8:
        small = cv2.resize(small, (max(1, round(small.shape[1] * rest)), max(1, round(small.shape[0] * rest))),
                           interpolation=cv2.INTER_LINEAR)
    if small.base is not None or small is src:
        small = small.copy()
    return _Work(small, small.shape[1] / (x1 - x0) / f, float(x0 * f), float(y0 * f))


def _blank_symbol(work: _Work, tag: Tag) -> None:
    """Paint the symbol white: its module edges are most of Canny's edge pixels, and a ring
    cannot lie inside a readable symbol."""
    quad = np.array([work.to_work(x, y) for x, y in _shrunk(tag.corners_px, 0.92)], np.float32)
    cv2.fillConvexPoly(work.image, np.round(quad * 16).astype(np.int32), int(work.image.max()), cv2.LINE_8, 4)


def _narrow_px(side_px: float, config: RingConfig) -> float:
    """`refine_ring`'s search half-width about a ring's radius, for rings near a tag of `side_px`."""
    return max(3.0, config.refine_narrow_sides * side_px)


def _refined(gray: np.ndarray, start: Point, r_lo: float, r_hi: float, narrow: float) -> Ring | None:
    """`refine_ring` on a view of `gray` just large enough, in full-frame coordinates."""
    gh, gw = gray.shape[:2]
    half = r_hi + narrow + 2.0
    x0, y0 = max(0, int(start[0] - half)), max(0, int(start[1] - half))
    region = gray[y0:min(gh, int(start[1] + half) + 1), x0:min(gw, int(start[0] + half) + 1)]
    if region.size == 0:
        return None
    fine = refine_ring(region, (start[0] - x0, start[1] - y0), r_lo, r_hi, narrow)
    return None if fine is None else Ring((fine.center_px[0] + x0, fine.center_px[1] + y0), fine.radius_px)


def find_ring(gray: np.ndarray, tag: Tag, config: RingConfig = RingConfig(), pyramid: Pyramid = None) -> Ring | None:
    """The ring printed around `tag` (concentric with it), searched by Hough in a region of
    the full-resolution `gray` (a view); None if there is none.

    The transform runs on that region downscaled until the tag is about `work_side_px`
    wide (`_work_region`; Hough's cost grows fast with the radius range), with the paper's
    parameters scaled to that size; the circle is then refined at full resolution by
    `refine_ring` and must be centred within `assoc_sides` of the tag.
    """
    if not config.enabled:
        return None
    _, _, r_max, _ = config.scaled(tag.side_px)
    half = r_max + 2 * config.median_ksize + 2
    level = 0
    while tag.side_px / 2 ** (level + 1) >= config.work_side_px:
        level += 1
    rest = config.work_side_px / (tag.side_px / 2 ** level)  # resized only when below 0.8
    work = _work_region(gray, tag.center_px, half, (rest if rest < 0.8 else 1.0) / 2 ** level, pyramid)
    if work is None:
        return None
    _blank_symbol(work, tag)
    min_dist, r_min, r_max_s, _ = config.scaled(tag.side_px * work.scale)
    if min(work.image.shape[:2]) < 2 * r_min:
        return None
    circles = hough_circles(work.image, config, min_dist, r_min, r_max_s)
    if len(circles) == 0:
        return None
    return _verified_around(gray, tag, config, work.to_full(circles))


def around_radius_px(tag: Tag, config: RingConfig) -> tuple[float, float]:
    """The radius range in pixels of a ring printed around `tag`: outside the symbol (its
    corners lie 0.71 sides out; `inner_sides`) and within the paper's 15–50 px scaled to
    the tag's side (`RingConfig.scaled`)."""
    _, r_min, r_max, _ = config.scaled(tag.side_px)
    return max(float(r_min), config.inner_sides * tag.side_px), float(r_max)


def _verified_around(gray: np.ndarray, tag: Tag, config: RingConfig, circles: np.ndarray) -> Ring | None:
    """The ring around `tag` that `refine_ring` verifies, given candidate `circles`
    (full-resolution (x, y, r)), or None; it must be centred within `assoc_sides`.

    The candidates only have to lie within twice that threshold (a Hough centre is
    quantised to a work pixel and pulled by clutter such as bar stripes); Algorithm 2's
    threshold then applies to the refined ring. The search starts from the candidates'
    centres (the tag's own centre is `_centred_ring`'s).
    """
    _, _, _, assoc = config.scaled(tag.side_px)
    ranked = candidates(tag.center_px, circles, 2.0 * assoc)
    if not ranked:
        return None
    r_lo, r_hi = around_radius_px(tag, config)
    narrow = _narrow_px(tag.side_px, config)
    for start in [c.center_px for c in ranked]:
        ring = _refined(gray, start, r_lo, r_hi, narrow)
        if ring is not None and math.dist(ring.center_px, tag.center_px) <= assoc:
            return ring
    return None


def metric_radius_px(tag: Tag, config: RingConfig, tag_size_m: float) -> tuple[float, float]:
    """The paper's ring radius range (`min_radius_m`–`max_radius_m`) in pixels at `tag`'s
    plane, through the tag's own scale (px per metre = measured side / `tag_size_m`),
    widened by `radius_tolerance` for the error of that scale (a tag side measured 1 %
    short would otherwise reject every ring of exactly 7 cm)."""
    px_per_m = tag.side_px / tag_size_m
    return (config.min_radius_m * px_per_m * (1.0 - config.radius_tolerance),
            config.max_radius_m * px_per_m * (1.0 + config.radius_tolerance))


def find_rings_beside(gray: np.ndarray, tag: Tag, config: RingConfig, tag_size_m: float,
                      pyramid: Pyramid = None) -> tuple[Ring, ...]:
    """Verified rings of the paper's metric radius whose centres lie within
    `threshold_sides` of `tag`'s centre, nearest first (Algorithm 2's candidates).

    One Hough transform on the region within `search_sides` (plus a ring radius) of the
    tag, downscaled so the smallest admissible ring is `work_ring_px`
    (8 px) in radius (a ~23 px tag for a 20 cm tag and a 7 cm ring; at 7 px Hough misses
    some 7–7.5 cm rings); the symbol is blanked first. Candidate circles whose centre lies
    within `search_sides` are verified at full resolution by `refine_ring`, nearest first, at
    most `max_refines`: from the candidate's centre, and if that fails from the centre
    `_ring_centre` finds near it (a Hough centre can lie a third of a radius off).
    """
    if not (config.enabled and config.beside) or not tag_size_m > 0:
        return ()
    r_lo, r_hi = metric_radius_px(tag, config, tag_size_m)
    search = config.search_sides * tag.side_px
    half = search + r_hi + 2 * config.median_ksize + 2
    want = min(1.0, config.work_ring_px / r_lo)
    work = _work_region(gray, tag.center_px, half, want, pyramid)
    if work is None:
        return ()
    _blank_symbol(work, tag)
    k = tag.side_px * work.scale / config.reference_side_px
    r_min, r_max = max(1, round(r_lo * work.scale)), max(2, math.ceil(r_hi * work.scale))
    if min(work.image.shape[:2]) < 2 * r_min:
        return ()
    circles = hough_circles(work.image, config, max(1.0, config.min_dist_px * k), r_min, r_max)
    verify = _Verifier(gray, work.to_full(circles), [(r_lo, r_hi)], tag.side_px, config, recentre=True)
    return verify.beside(tag, r_lo, r_hi)


def _ring_centre(gray: np.ndarray, start: Point, r_lo: float, r_hi: float, reach_px: float,
                 rays: int = 16) -> Point:
    """The point within `reach_px` of `start` about which a dark ring of radius in
    [r_lo, r_hi] shows best: the deepest minimum of the mean radial profile below its mean.

    A Hough centre beside a tag can lie a third of a radius off (its accumulator cells span
    ~5 px at a 20 px tag, and bar stripes pull it); from there the mean radial profile
    smears the stroke and `refine_ring` loses it. About the true centre every ray crosses
    the stroke at one radius, so the minimum is deepest there. Searched on a 5 × 5 grid
    spanning ±`reach_px`, then twice on 3 × 3 grids at half the spacing, each with one
    `cv2.remap` of `rays` × 24 samples per point (~0.3 ms in all, ten `refine_ring`s):
    `refine_ring` only needs a start within a stroke's width.
    """
    radii = np.arange(max(1.0, r_lo), r_hi, max(0.5, (r_hi - r_lo) / 24.0), dtype=np.float32)
    cos, sin = _unit_rays(rays)
    n = len(radii)
    ray_x, ray_y = cos * radii, sin * radii  # (rays, radii) offsets from a centre
    best = (float(start[0]), float(start[1]))
    spacing = reach_px / 2.0
    for size in (5, 3, 3):
        offsets = (np.arange(size, dtype=np.float32) - size // 2) * np.float32(spacing)
        xs, ys = offsets + np.float32(best[0]), offsets + np.float32(best[1])
        # Grid point (row i, column j) is (xs[j], ys[i]); its rays are rows of the maps.
        mapx = np.empty((size, size, rays, n), np.float32)
        mapy = np.empty((size, size, rays, n), np.float32)
        mapx[...] = xs[None, :, None, None] + ray_x
        mapy[...] = ys[:, None, None, None] + ray_y
        prof = cv2.remap(gray, mapx.reshape(-1, n), mapy.reshape(-1, n), cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_REPLICATE)
        total = prof.reshape(size * size, rays, n).sum(axis=1, dtype=np.float32)  # rays × the mean profile
        i, j = divmod(int(np.argmax(total.mean(axis=1) - total.min(axis=1))), size)
        best = (float(xs[j]), float(ys[i]))
        spacing /= 2.0
    return best


def _expected_ring(gray: np.ndarray, tag: Tag, config: RingConfig, tag_size_m: float | None,
                   expected_px: Point | None) -> tuple[Ring] | None:
    """The ring beside `tag` verified at `expected_px`, where earlier frames saw it, or None."""
    if expected_px is None or not tag_size_m or not (config.enabled and config.beside):
        return None
    r_lo, r_hi = metric_radius_px(tag, config, tag_size_m)
    ring = _refined(gray, expected_px, r_lo, r_hi, _narrow_px(tag.side_px, config))
    if ring is not None and math.dist(ring.center_px, tag.center_px) <= config.threshold_sides * tag.side_px:
        return (ring,)
    return None


def _centred_ring(gray: np.ndarray, tag: Tag, config: RingConfig) -> tuple[Ring] | None:
    """The ring printed around `tag` verified from the tag's own centre, or None.

    Such rings are printed concentric, so no candidate circle is needed to know where to
    look: one `refine_ring` (~0.05 ms) decides, as it does for every candidate, against a
    frame's hole map or a Hough transform for the tags it settles."""
    if not config.enabled:
        return None
    r_lo, r_hi = around_radius_px(tag, config)
    ring = _refined(gray, tag.center_px, r_lo, r_hi, _narrow_px(tag.side_px, config))
    if ring is not None and math.dist(ring.center_px, tag.center_px) <= config.assoc_sides * tag.side_px:
        return (ring,)
    return None


def _known_ring(gray: np.ndarray, tag: Tag, config: RingConfig, tag_size_m: float | None,
                expected_px: Point | None) -> tuple[Ring] | None:
    """The ring verified where it is known to be if it is there: beside `tag` where earlier
    frames saw it (`expected_px`), or around it; None if neither holds."""
    return _expected_ring(gray, tag, config, tag_size_m, expected_px) or _centred_ring(gray, tag, config)


def tag_rings(gray: np.ndarray, tag: Tag, config: RingConfig = RingConfig(), tag_size_m: float | None = None,
              pyramid: Pyramid = None, expected_px: Point | None = None) -> tuple[Ring, ...]:
    """Algorithm 2's candidate rings of one tag by the per-tag Hough searches, nearest
    first: the ring around it if there is one (nothing nearer can exist), else the metric
    rings beside it (with `tag_size_m`).

    `expected_px` is where this tag's ring beside it lies if it is the one seen in earlier
    frames (`scanner.pipeline`): verified there first (~0.05 ms, against ~2 ms for both
    searches on bar stripes), then about the tag's own centre (`_centred_ring`), and
    searched for as usual only when neither holds.
    """
    seen = _known_ring(gray, tag, config, tag_size_m, expected_px)
    return seen if seen is not None else _hough_rings(gray, tag, config, tag_size_m, pyramid)


def _hough_rings(gray: np.ndarray, tag: Tag, config: RingConfig, tag_size_m: float | None,
                 pyramid: Pyramid) -> tuple[Ring, ...]:
    """`tag_rings`' Hough searches alone: the ring around `tag`, else the rings beside it."""
    around = find_ring(gray, tag, config, pyramid)
    if around is not None:
        return (around,)
    return find_rings_beside(gray, tag, config, tag_size_m, pyramid) if tag_size_m else ()


def _levels(gray: np.ndarray, pyramid: Pyramid) -> list[tuple[np.ndarray, int]]:
    levels = [pyramid] if isinstance(pyramid, tuple) else list(pyramid or [])
    return [(gray, 1)] + sorted(levels, key=lambda lv: lv[1])


def frame_circles(gray: np.ndarray, tags: Sequence[Tag], r_min_px: float, r_max_px: float, config: RingConfig,
                  pyramid: Pyramid = None, near: Sequence[Tag] = ()) -> np.ndarray:
    """Candidate ring circles (x, y, r), full-resolution pixels: one `hole_circles` pass on
    the coarsest copy of the frame (`pyramid`) where the smallest admissible radius
    `r_min_px` still spans `work_ring_px`, with every tag's symbol blanked (a readable symbol
    holds no ring, and its light modules would be candidates).

    Done once per frame, not once per tag: at a yard's density the regions about the tags
    that a per-tag search reads add up to more than the whole frame at that scale. With
    `near`, only the box that holds their search areas is read (a sparse yard's frame is
    mostly empty); it reaches beyond every candidate those tags can use by the largest
    hole and the threshold's square, so their candidates are the same as on the whole frame.
    """
    src, f = gray, 1
    for img, k in _levels(gray, pyramid):
        if r_min_px / k >= config.work_ring_px:
            src, f = img, k
    h, w = src.shape[:2]
    x0, y0, x1, y1 = 0, 0, w, h
    if near:
        reach = [config.search_sides * t.side_px + 3.5 * r_max_px + 4 * f for t in near]
        x0 = max(0, int(min(t.center_px[0] - r for t, r in zip(near, reach)) / f))
        y0 = max(0, int(min(t.center_px[1] - r for t, r in zip(near, reach)) / f))
        x1 = min(w, int(max(t.center_px[0] + r for t, r in zip(near, reach)) / f) + 2)
        y1 = min(h, int(max(t.center_px[1] + r for t, r in zip(near, reach)) / f) + 2)
    work = _Work(src[y0:y1, x0:x1].copy(), 1.0 / f, float(x0 * f), float(y0 * f))
    for tag in tags:
        _blank_symbol(work, tag)
    return work.to_full(hole_circles(work.image, r_min_px / f, r_max_px / f, config.hole_contrast))


def frame_rings(gray: np.ndarray, tags: Sequence[Tag], config: RingConfig = RingConfig(),
                tag_sizes_m: Sequence[float | None] | None = None, pyramid: Pyramid = None,
                expected_px: Sequence[Point | None] | None = None) -> list[tuple[Ring, ...]]:
    """Algorithm 2's candidate rings of every tag of a frame, each as `tag_rings` gives them.

    With the "contours" detector the candidates of all tags come from one `frame_circles`
    pass; "both" then runs `tag_rings`' Hough search for each tag where they verified no
    ring; "hough" is `tag_rings` for each tag. `tag_sizes_m[i]` (None: no search beside tag
    i) and `expected_px[i]` are as in `tag_rings`.
    """
    sizes = list(tag_sizes_m) if tag_sizes_m is not None else [None] * len(tags)
    expected = list(expected_px) if expected_px is not None else [None] * len(tags)
    if not config.enabled or config.detector == "hough":
        return [tag_rings(gray, t, config, m, pyramid, e) for t, m, e in zip(tags, sizes, expected)]
    out: list[tuple[Ring, ...] | None] = [_known_ring(gray, t, config, m, e) for t, m, e in zip(tags, sizes, expected)]
    todo = [i for i, r in enumerate(out) if r is None]
    if not todo:
        return [r or () for r in out]
    beside = {i: metric_radius_px(tags[i], config, sizes[i]) for i in todo if sizes[i] and config.beside}
    ranges = [around_radius_px(tags[i], config) for i in todo] + list(beside.values())
    circles = frame_circles(gray, tags, min(lo for lo, _ in ranges), max(hi for _, hi in ranges), config, pyramid,
                            [tags[i] for i in todo])
    verify = _Verifier(gray, circles, list(beside.values()), median(tags[i].side_px for i in todo), config)
    for i in todo:
        around = _verified_around(gray, tags[i], config, circles)
        if around is not None:
            out[i] = (around,)
        elif i in beside:
            out[i] = verify.beside(tags[i], *beside[i])
        if not out[i] and config.detector == "both":  # the known places were tried above
            out[i] = _hough_rings(gray, tags[i], config, sizes[i], pyramid)
    return [r or () for r in out]


class _Verifier:
    """Verifies a frame's candidate circles for rings beside tags, each circle at most once.

    Every circle is refined (`refine_ring`) over the union of the tags' metric radius
    ranges, then checked against each tag's own range: neighbouring tags share candidates
    (a ring within one tag's search radius usually lies within another's), and this
    verifies it once for all of them. With `recentre` (Hough's candidates, whose centres
    are coarse), a circle that does not verify is tried again from `_ring_centre`'s centre.
    """

    def __init__(self, gray: np.ndarray, circles: np.ndarray, ranges: Sequence[tuple[float, float]],
                 side_px: float, config: RingConfig, recentre: bool = False) -> None:
        self.gray, self.circles, self.config, self.recentre = gray, circles, config, recentre
        self.r_lo = min((lo for lo, _ in ranges), default=0.0)
        self.r_hi = max((hi for _, hi in ranges), default=0.0)
        self.narrow = _narrow_px(side_px, config)
        self._done: dict[int, Ring | None] = {}

    def _ring(self, j: int) -> Ring | None:
        if j not in self._done:
            start = (float(self.circles[j, 0]), float(self.circles[j, 1]))
            ring = _refined(self.gray, start, self.r_lo, self.r_hi, self.narrow)  # ~0.04 ms: most candidates will do
            if ring is None and self.recentre:  # a Hough centre can lie a third of a radius off
                start = _ring_centre(self.gray, start, self.r_lo, self.r_hi, 0.5 * self.r_lo)
                ring = _refined(self.gray, start, self.r_lo, self.r_hi, self.narrow)
            self._done[j] = ring
        return self._done[j]

    def beside(self, tag: Tag, r_lo: float, r_hi: float) -> tuple[Ring, ...]:
        """Verified rings of radius `r_lo`–`r_hi` within `threshold_sides` of `tag`, nearest
        first, from the candidates within `search_sides` whose hole fits that range (at
        most `max_refines` of them)."""
        c, cfg = self.circles, self.config
        if len(c) == 0:
            return ()
        d = np.hypot(c[:, 0] - tag.center_px[0], c[:, 1] - tag.center_px[1])
        fits = (d <= cfg.search_sides * tag.side_px) & (c[:, 2] >= 0.5 * r_lo) & (c[:, 2] <= 1.1 * r_hi)
        order = [int(j) for j in np.argsort(d, kind="stable") if fits[j]][:cfg.max_refines]
        threshold = cfg.threshold_sides * tag.side_px
        found: list[Ring] = []
        for j in order:
            ring = self._ring(j)
            if (ring is None or not r_lo <= ring.radius_px <= r_hi
                    or math.dist(ring.center_px, tag.center_px) > threshold
                    or any(math.dist(ring.center_px, r.center_px) < 0.5 * r_lo for r in found)):
                continue
            found.append(ring)
        return tuple(sorted(found, key=lambda r: math.dist(r.center_px, tag.center_px)))


def associate(tags: Sequence[Tag], rings: Sequence[Sequence[Ring]], threshold_sides: float) -> tuple[Ring | None, ...]:
    """Algorithm 2 across a frame: each tag's ring (or None), one ring per tag and one tag per ring.

    `rings[i]` are tag i's candidates. Every (tag, ring) pair within `threshold_sides` of
    the tag's side is taken nearest first, skipping tags already served and rings already
    taken; two candidates are one ring when their centres lie within half the smaller
    radius (the searches of two tags refine the same marker to within a fraction of a
    pixel). So a ring between two tags goes to the nearer one, and a tag whose nearest
    ring went to a nearer tag falls back to its next ring.
    """
    pairs = sorted((math.dist(r.center_px, t.center_px), i, r)
                   for i, (t, cands) in enumerate(zip(tags, rings)) for r in cands
                   if math.dist(r.center_px, t.center_px) <= threshold_sides * t.side_px)
    out: list[Ring | None] = [None] * len(tags)
    taken: list[Ring] = []
    for _, i, ring in pairs:
        if out[i] is not None:
            continue
        if any(math.dist(ring.center_px, r.center_px) < 0.5 * min(ring.radius_px, r.radius_px) for r in taken):
            continue
        out[i] = ring
        taken.append(ring)
    return tuple(out)


def concentric(tag: Tag, ring: Ring, config: RingConfig = RingConfig()) -> bool:
    """Whether `ring` is printed around `tag` (centred within `assoc_sides` of it)."""
    return math.dist(ring.center_px, tag.center_px) <= config.assoc_sides * tag.side_px


def _tag_axes(tag: Tag) -> tuple[tuple[float, float], tuple[float, float]]:
    """The symbol's own x (TL → TR) and y (TL → BL) axes in the image, each one tag side
    long: the mean of the two opposite edges, so a corner's error counts half."""
    tl, tr, br, bl = tag.corners_px
    ux = (0.5 * (tr[0] - tl[0] + br[0] - bl[0]), 0.5 * (tr[1] - tl[1] + br[1] - bl[1]))
    uy = (0.5 * (bl[0] - tl[0] + br[0] - tr[0]), 0.5 * (bl[1] - tl[1] + br[1] - tr[1]))
    return ux, uy


def ring_offset_sides(tag: Tag, ring: Ring) -> tuple[float, float] | None:
    """Where `ring`'s centre lies from `tag`'s centre along the symbol's own axes, in tag
    sides (free of the tag's rotation in the image and of its apparent size); None for
    degenerate corners."""
    (ax, ay), (bx, by) = _tag_axes(tag)
    det = ax * by - ay * bx
    if abs(det) < 1e-9:
        return None
    dx, dy = ring.center_px[0] - tag.center_px[0], ring.center_px[1] - tag.center_px[1]
    return (dx * by - dy * bx) / det, (ax * dy - ay * dx) / det


def offset_position(tag: Tag, offset_sides: tuple[float, float]) -> Point:
    """The point `offset_sides` (from `ring_offset_sides`) from `tag`'s centre: where the
    tag's ring lies when it is not seen."""
    (ax, ay), (bx, by) = _tag_axes(tag)
    u, v = offset_sides
    return tag.center_px[0] + u * ax + v * bx, tag.center_px[1] + u * ay + v * by


def ring_may_be_out_of_view(tag: Tag, width_px: int, height_px: int, reach_sides: float, config: RingConfig,
                            tag_size_m: float) -> bool:
    """Whether a ring centred within `reach_sides` of `tag`'s centre could lie, whole or in
    part, outside the image (then not finding one says nothing about where the product is)."""
    reach = reach_sides * tag.side_px + metric_radius_px(tag, config, tag_size_m)[1]
    x, y = tag.center_px
    return x < reach or y < reach or x > width_px - 1 - reach or y > height_px - 1 - reach
