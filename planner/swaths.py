"""Parallel sweep lines clipped to the flyable area, by an exact scanline over its edges.

Angles are compass bearings of the swath direction: `angle_deg` is measured clockwise from
north, in [0, 180) (a swath and its reverse are the same line). Internally the area is
rotated so that the swaths run along +x; then line k sits at y = c_k and its crossings with
every ring edge (half-open in y, so a vertex on a line counts once) paired left to right
are the segments inside the area (even-odd rule). This is O(crossings), so scanning all
180 candidate angles of a 100 ha yard costs milliseconds.

Line placement: the first and last lines sit `edge_offset_m` inside the area's extreme
extent across the sweep, and the lines between are evenly spread at most `spacing_m` apart.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely

from planner.model import Area, Swath, area_parts

MIN_SEGMENT_M = 1e-3


@dataclass(frozen=True)
class Edges:
    """All ring edges of an area as (E, 4) array rows [x0, y0, x1, y1] (local metres)."""

    xyxy: np.ndarray

    @staticmethod
    def of(area: Area) -> Edges:
        rows = []
        for poly in area_parts(area):
            for ring in (poly.exterior, *poly.interiors):
                c = shapely.get_coordinates(ring)
                rows.append(np.hstack([c[:-1], c[1:]]))
        return Edges(np.vstack(rows) if rows else np.zeros((0, 4)))


def bearing_vectors(angle_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """(along-track unit vector, across-track unit vector) for a sweep bearing, in x-east/y-north."""
    t = math.radians(angle_deg)
    d = np.array([math.sin(t), math.cos(t)])
    return d, np.array([-d[1], d[0]])


def _scan(edges: Edges, angle_deg: float, spacing_m: float, edge_offset_m: float
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Segments in the rotated frame: arrays (x0, x1, y) with x0 < x1, sorted by (y, x0)."""
    d, n = bearing_vectors(angle_deg)
    e = edges.xyxy
    u0, u1 = e[:, 0] * d[0] + e[:, 1] * d[1], e[:, 2] * d[0] + e[:, 3] * d[1]
    v0, v1 = e[:, 0] * n[0] + e[:, 1] * n[1], e[:, 2] * n[0] + e[:, 3] * n[1]
    vmin, vmax = float(min(v0.min(), v1.min())), float(max(v0.max(), v1.max()))
    levels = line_levels(vmin, vmax, spacing_m, edge_offset_m)
    c0 = levels[0]
    step = levels[1] - levels[0] if len(levels) > 1 else 1.0
    lo, hi = np.minimum(v0, v1), np.maximum(v0, v1)
    keep = hi > lo
    u0, u1, v0, v1, lo, hi = u0[keep], u1[keep], v0[keep], v1[keep], lo[keep], hi[keep]
    # Line k crosses an edge iff lo <= c_k < hi.
    k_lo = np.maximum(np.ceil((lo - c0) / step - 1e-12), 0).astype(np.int64)
    k_hi = np.minimum(np.ceil((hi - c0) / step - 1e-12) - 1, len(levels) - 1).astype(np.int64)
    counts = np.maximum(k_hi - k_lo + 1, 0)
    if counts.sum() == 0:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    idx = np.repeat(np.arange(len(counts)), counts)
    k = np.repeat(k_lo, counts) + (np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts))
    c = levels[k]
    # Guard the half-open rule against rounding in the level index.
    ok = (lo[idx] <= c) & (c < hi[idx])
    idx, k, c = idx[ok], k[ok], c[ok]
    x = u0[idx] + (c - v0[idx]) * (u1[idx] - u0[idx]) / (v1[idx] - v0[idx])
    order = np.lexsort((x, k))
    k, x = k[order], x[order]
    # Pair crossings per line: ranks within each line, even with odd.
    starts = np.r_[0, np.flatnonzero(np.diff(k)) + 1]
    run = np.diff(np.r_[starts, len(k)])
    rank = np.arange(len(k)) - np.repeat(starts, run)
    even = np.flatnonzero(rank % 2 == 0)
    even = even[(even + 1 < len(k))]
    even = even[k[even + 1] == k[even]]
    x0, x1, kk = x[even], x[even + 1], k[even]
    long_enough = x1 - x0 > MIN_SEGMENT_M
    return x0[long_enough], x1[long_enough], levels[kk[long_enough]]


def line_levels(vmin: float, vmax: float, spacing_m: float, edge_offset_m: float) -> np.ndarray:
    """Across-track positions of the sweep lines over the extent [vmin, vmax]."""
    if spacing_m <= 0:
        raise ValueError("spacing_m must be positive")
    inner = (vmax - vmin) - 2.0 * edge_offset_m
    if inner <= 0:
        return np.array([(vmin + vmax) / 2.0])
    n = int(math.ceil(inner / spacing_m - 1e-9)) + 1
    return vmin + edge_offset_m + np.linspace(0.0, inner, n)


def sweep_stats(edges: Edges, angle_deg: float, spacing_m: float, edge_offset_m: float) -> tuple[int, float]:
    """(segment count, total segment length in m) of the sweep at `angle_deg`. Cheap."""
    x0, x1, _ = _scan(edges, angle_deg, spacing_m, edge_offset_m)
    return len(x0), float((x1 - x0).sum())


def generate_swaths(area: Area, angle_deg: float, spacing_m: float, edge_offset_m: float,
                    edges: Edges | None = None) -> tuple[Swath, ...]:
    """The swath segments of `area` at bearing `angle_deg`, in local metres, oriented along it.

    Every line may give several segments on non-convex areas and around holes. Indices run
    in scan order (across-track, then along-track).
    """
    x0, x1, v = _scan(edges or Edges.of(area), angle_deg, spacing_m, edge_offset_m)
    d, n = bearing_vectors(angle_deg)
    a = np.outer(x0, d) + np.outer(v, n)
    b = np.outer(x1, d) + np.outer(v, n)
    return tuple(Swath(i, (float(a[i, 0]), float(a[i, 1])), (float(b[i, 0]), float(b[i, 1])))
                 for i in range(len(x0)))


def line_bearing_deg(bearing_deg: float) -> float:
    """`bearing_deg` as the bearing of a line: in [0, 180), to 1e-6°.

    Rounded before the modulo: a direction a hair short of 180° (or of 0° from below) would
    otherwise come out as 180.0, which is the same line as 0° and outside plan.json's range.
    """
    return round(bearing_deg, 6) % 180.0


def axis_bearing_deg(dx_m: float, dy_m: float) -> float:
    """The bearing in [0, 180) of the line along (dx_m east, dy_m north), to 1e-6°."""
    return line_bearing_deg(math.degrees(math.atan2(dx_m, dy_m)))


def edge_directions_deg(area: Area, min_length_m: float = 0.0) -> list[float]:
    """Bearings in [0, 180) of the area's ring edges at least `min_length_m` long."""
    e = Edges.of(area).xyxy
    dx, dy = e[:, 2] - e[:, 0], e[:, 3] - e[:, 1]
    keep = np.hypot(dx, dy) >= min_length_m
    return sorted({axis_bearing_deg(float(x), float(y)) for x, y in zip(dx[keep], dy[keep])})
