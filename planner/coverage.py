"""What the camera sees along the sweep, and repair swaths for what it would miss.

The nadir camera's long image side lies across the track, so flying a leg a → b sweeps the
rectangle from a − h/2 to b + h/2 along the track and ±w/2 across it, where (w, h) is the
footprint on the stack-top plane (where the tags lie) at the sweep altitude. Coverage is the union of these rectangles over the
sweep legs (transit legs are not counted) intersected with the free area, divided by the
free area.

Lanes spaced at w·(1 − overlap) leave slivers where an edge runs almost parallel to the
lanes between two of them (a building's side, the inner corner of an L). `repair_swaths`
adds short extra swaths along the largest uncovered pieces until the target is met.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import shapely

from planner.model import Area, Route, Swath, area_parts
from planner.swaths import bearing_vectors

REPAIR_TARGET = 0.998
REPAIR_ROUNDS = 3
_REPAIR_SAMPLES = 9


def leg_footprints(legs: np.ndarray, footprint_w_m: float, footprint_h_m: float) -> np.ndarray:
    """Footprint rectangles (shapely array) swept along legs given as an (N, 2, 2) array."""
    legs = np.asarray(legs, dtype=float).reshape(-1, 2, 2)
    d = legs[:, 1] - legs[:, 0]
    n = np.hypot(d[:, 0], d[:, 1])
    ok = n > 1e-9
    legs, d, n = legs[ok], d[ok], n[ok]
    u = d / n[:, None]
    ext = np.stack([legs[:, 0] - u * footprint_h_m / 2, legs[:, 1] + u * footprint_h_m / 2], axis=1)
    return shapely.buffer(shapely.linestrings(ext), footprint_w_m / 2, cap_style="flat", join_style="mitre")


def sweep_legs(route: Route) -> np.ndarray:
    """The route's sweep legs as an (N, 2, 2) array."""
    xy = route.xy
    idx = [i for i in range(len(route) - 1) if route.is_sweep_leg(i)]
    return np.stack([xy[idx], xy[[i + 1 for i in idx]]], axis=1) if idx else np.zeros((0, 2, 2))


def swath_legs(swaths: Sequence[Swath]) -> np.ndarray:
    return np.array([[s.a_xy, s.b_xy] for s in swaths], dtype=float).reshape(-1, 2, 2)


def covered_area(legs: np.ndarray, free_area: Area, footprint_w_m: float, footprint_h_m: float) -> Area:
    """The part of the free area the camera sees along `legs`."""
    fps = leg_footprints(legs, footprint_w_m, footprint_h_m)
    if len(fps) == 0:
        return shapely.Polygon()
    return shapely.intersection(shapely.union_all(fps), free_area)


def coverage_ratio(legs: np.ndarray, free_area: Area, footprint_w_m: float, footprint_h_m: float) -> float:
    """Covered fraction (0..1) of the free area for the given sweep legs."""
    if free_area.area <= 0:
        return 0.0
    # The intersection's area can exceed the free area's by a rounding error; a ratio is at most 1.
    return min(1.0, float(covered_area(legs, free_area, footprint_w_m, footprint_h_m).area / free_area.area))


def repair_swaths(swaths: Sequence[Swath], free_area: Area, flyable: Area, angle_deg: float,
                  footprint_w_m: float, footprint_h_m: float, target: float = REPAIR_TARGET
                  ) -> tuple[Swath, ...]:
    """`swaths` plus extra swaths (parallel to them, inside `flyable`) over uncovered pieces.

    Works round by round on the largest uncovered pieces until `target` coverage is reached
    or a round adds nothing. The extra swaths get the next free indices.
    """
    out = list(swaths)
    d, n = bearing_vectors(angle_deg)
    total = free_area.area
    for _ in range(REPAIR_ROUNDS):
        seen = covered_area(swath_legs(out), free_area, footprint_w_m, footprint_h_m)
        gaps = [piece for g in area_parts(shapely.difference(free_area, seen))
                for piece in _strips(g, n, footprint_w_m / 2)]
        gaps.sort(key=lambda g: -g.area)
        if total <= 0 or 1.0 - sum(g.area for g in gaps) / total >= target:
            break
        added = 0
        missing = sum(g.area for g in gaps) - (1.0 - target) * total
        for gap in gaps:
            if missing <= 0 or gap.area < 1e-3 * footprint_w_m * footprint_h_m:
                break
            new = _repair_one(gap, flyable, d, n, footprint_w_m, footprint_h_m, len(out))
            if new:
                out.extend(new)
                added += 1
                missing -= gap.area
        if not added:
            break
    return tuple(out)


def _strips(gap: Area, n: np.ndarray, width_m: float) -> list[Area]:
    """`gap` cut into across-track strips `width_m` wide, so each piece fits under one swath."""
    c = shapely.get_coordinates(gap)
    across = c @ n
    lo, hi = float(across.min()), float(across.max())
    if hi - lo <= 2 * width_m:
        return [gap]
    d = np.array([n[1], -n[0]])
    along = c @ d
    a0, a1 = float(along.min()) - 1.0, float(along.max()) + 1.0
    pieces = []
    for v in np.arange(lo, hi, width_m):
        v1 = v + width_m
        strip = shapely.Polygon([a0 * d + v * n, a1 * d + v * n, a1 * d + v1 * n, a0 * d + v1 * n])
        pieces.extend(p for p in area_parts(shapely.intersection(gap, strip)) if p.area > 0)
    return pieces


def _repair_one(gap: Area, flyable: Area, d: np.ndarray, n: np.ndarray, w: float, h: float,
                next_index: int) -> list[Swath]:
    c = shapely.get_coordinates(gap.exterior if hasattr(gap, "exterior") else gap)
    along, across = c @ d, c @ n
    lo_v, hi_v = across.max() - w / 2, across.min() + w / 2
    if lo_v > hi_v:
        lo_v = hi_v = (across.min() + across.max()) / 2
    # Search a little beyond the ideal band: the gap may lie in the margin next to `flyable`.
    vs = np.linspace(lo_v - w / 2, hi_v + w / 2, _REPAIR_SAMPLES)
    u0, u1 = along.min() - h / 2, along.max() + h / 2
    best, best_gain = [], 0.0
    for v in vs:
        line = shapely.LineString([u0 * d + v * n, u1 * d + v * n])
        pieces = [g for g in _lines(shapely.intersection(line, flyable)) if g.length > 1e-3]
        if not pieces:
            continue
        legs = np.array([shapely.get_coordinates(g)[[0, -1]] for g in pieces])
        gain = shapely.intersection(shapely.union_all(leg_footprints(legs, w, h)), gap).area
        if gain > best_gain:
            best, best_gain = legs, gain
    swaths = []
    for leg in best:
        a, b = (leg[0], leg[1]) if (leg[1] - leg[0]) @ d >= 0 else (leg[1], leg[0])
        swaths.append(Swath(next_index + len(swaths), (float(a[0]), float(a[1])), (float(b[0]), float(b[1]))))
    return swaths


def _lines(geom: shapely.Geometry) -> list[shapely.LineString]:
    if geom.is_empty:
        return []
    if isinstance(geom, shapely.LineString):
        return [geom]
    return [g for g in getattr(geom, "geoms", []) if isinstance(g, shapely.LineString)]
