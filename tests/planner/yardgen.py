"""Seeded random yards for invariant tests and the planning benchmark.

A yard is built in local metres (a convex or star-shaped outline and rectangular building
holes kept `gap_m` apart from each other and from the outline, so the free area stays
connected) and returned as GeoJSON, so every test goes through the real loader.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import shapely
from shapely.affinity import rotate, scale, translate
from shapely.geometry import Polygon, box

from yardcore.geodesy import LocalFrame

ORIGIN = LocalFrame(51.43, 6.76)


def outline(rng: np.random.Generator, area_m2: float, convex: bool, n: int = 9) -> Polygon:
    """A random outline of `area_m2`: a convex polygon or a star-shaped one."""
    t = np.sort(rng.uniform(0, 2 * math.pi, n))
    r = rng.uniform(0.75, 1.0, n) if convex else rng.uniform(0.45, 1.0, n)
    aspect = rng.uniform(0.6, 1.0)
    pts = np.column_stack([r * np.cos(t), aspect * r * np.sin(t)])
    poly = Polygon(pts)
    poly = poly.convex_hull if convex else (poly if poly.is_valid else poly.convex_hull)
    k = math.sqrt(area_m2 / poly.area)
    return scale(poly, k, k, origin=(0, 0))


def buildings(rng: np.random.Generator, outer: Polygon, n: int, gap_m: float, hole_fraction: float = 0.12) -> list[Polygon]:
    """Up to `n` rotated rectangles inside `outer`, pairwise and from the outline ≥ gap_m apart."""
    if n == 0:
        return []
    inner = outer.buffer(-gap_m)
    side = math.sqrt(hole_fraction * outer.area / n)
    holes: list[Polygon] = []
    minx, miny, maxx, maxy = inner.bounds
    for _ in range(200 * n):
        if len(holes) == n:
            break
        w, h = side * rng.uniform(0.6, 1.6), side * rng.uniform(0.5, 1.2)
        cx, cy = rng.uniform(minx, maxx), rng.uniform(miny, maxy)
        rect = rotate(translate(box(-w / 2, -h / 2, w / 2, h / 2), cx, cy), rng.uniform(0, 180), origin=(cx, cy))
        if inner.contains(rect) and all(rect.distance(o) >= gap_m for o in holes):
            holes.append(rect)
    return holes


def _ring_ll(ring: shapely.LinearRing) -> list[list[float]]:
    c = shapely.get_coordinates(ring)
    lon, lat = ORIGIN.to_wgs84(c[:, 0], c[:, 1])
    return [[float(a), float(b)] for a, b in zip(lon, lat)]


def random_yard_geojson(seed: int, area_m2: float, n_holes: int, convex: bool = True, gap_m: float = 25.0,
                        dock: bool = False) -> dict[str, Any]:
    """A FeatureCollection with one yard polygon (holes = buildings) and optionally a dock."""
    rng = np.random.default_rng(seed)
    outer = shapely.orient_polygons(outline(rng, area_m2, convex))
    holes = buildings(rng, outer, n_holes, gap_m)
    rings = [_ring_ll(outer.exterior)] + [_ring_ll(shapely.orient_polygons(h).exterior)[::-1] for h in holes]
    feats: list[dict[str, Any]] = [{"type": "Feature", "properties": {"role": "yard", "name": f"random-{seed}"},
                                    "geometry": {"type": "Polygon", "coordinates": rings}}]
    if dock:
        p = outer.exterior.interpolate(rng.uniform(0, 1), normalized=True)
        c = outer.centroid
        q = (p.x + 0.05 * (c.x - p.x), p.y + 0.05 * (c.y - p.y))
        lon, lat = ORIGIN.to_wgs84(q[0], q[1])
        feats.append({"type": "Feature", "properties": {"role": "dock"},
                      "geometry": {"type": "Point", "coordinates": [float(lon), float(lat)]}})
    return {"type": "FeatureCollection", "features": feats}
