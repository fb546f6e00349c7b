"""Schema-valid yardscan.twin/1 documents for warehouse tests and benchmarks.

A grid of products in a rectangular yard; each product's position is given in WGS84 through
the planner's own frame, relations link grid neighbours with the paper's directions. Tests
move, drop and rename products to make the flights they need.
"""

from __future__ import annotations

import datetime as dt
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from yardcore.geodesy import LocalFrame

LAT0, LON0 = 51.4300, 6.7600
YARD_W_M, YARD_H_M = 120.0, 80.0


def yard_geojson(path: Path, name: str = "test yard", *, w_m: float = YARD_W_M, h_m: float = YARD_H_M) -> Path:
    """A w × h metre yard with a building in one corner and a dock, in the planner's format."""
    frame = LocalFrame(LAT0, LON0)

    def ll(x: float, y: float) -> list[float]:
        lon, lat = frame.to_wgs84(x, y)
        return [round(float(lon), 9), round(float(lat), 9)]

    hw, hh = w_m / 2, h_m / 2
    ring = [ll(-hw, -hh), ll(hw, -hh), ll(hw, hh), ll(-hw, hh), ll(-hw, -hh)]
    bx, by = hw - 15, hh - 10
    building = [ll(bx, by), ll(hw - 2, by), ll(hw - 2, hh - 2), ll(bx, hh - 2), ll(bx, by)]
    path.write_text(json.dumps({"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {"role": "yard", "name": name},
         "geometry": {"type": "Polygon", "coordinates": [ring]}},
        {"type": "Feature", "properties": {"role": "no-fly"},
         "geometry": {"type": "Polygon", "coordinates": [building]}},
        {"type": "Feature", "properties": {"role": "dock"},
         "geometry": {"type": "Point", "coordinates": ll(-hw + 3, -hh + 3)}},
    ]}), encoding="utf-8")
    return path


@dataclass
class Flight:
    """A flight's view: product id → (x_m, y_m) in the yard's frame (origin = the yard's centre)."""

    positions: dict[str, tuple[float, float]]
    t_s: float = 1_765_000_000.0
    trust: dict[str, float] = field(default_factory=dict)
    seen_area_m: tuple[float, float, float, float] | None = (-60.0, -40.0, 60.0, 40.0)  # minx, miny, maxx, maxy
    relations_k: int = 4
    extra: dict[str, Any] = field(default_factory=dict)


def grid_positions(n: int, *, prefix: str = "P", spacing_m: float = 1.2, x0: float = -55.0,
                   y0: float = -35.0, cols: int | None = None) -> dict[str, tuple[float, float]]:
    cols = cols or max(1, int(math.ceil(math.sqrt(n * 1.5))))
    return {f"{prefix}{i:05d}": (x0 + (i % cols) * spacing_m, y0 + (i // cols) * spacing_m) for i in range(n)}


def direction(dx: float, dy: float) -> str:
    if math.hypot(dx, dy) < 0.05:
        return "SAME"
    names = ["UP", "UP-RIGHT", "RIGHT", "DOWN-RIGHT", "DOWN", "DOWN-LEFT", "LEFT", "UP-LEFT"]
    return names[int(((math.degrees(math.atan2(dx, dy)) % 360) + 22.5) // 45) % 8]


def make_twin(f: Flight, frame: LocalFrame | None = None) -> dict[str, Any]:
    """A yardscan.twin/1 document for flight `f`."""
    frame = frame or LocalFrame(LAT0, LON0)
    ids = sorted(f.positions)
    xs = [f.positions[i][0] for i in ids]
    ys = [f.positions[i][1] for i in ids]
    lons, lats = frame.to_wgs84(xs, ys) if ids else ([], [])
    seen = {"frame_index": 1, "t_s": f.t_s, "sortie": 1, "waypoint": 3}
    first = {"frame_index": 0, "t_s": f.t_s - 60, "sortie": 1, "waypoint": 2}
    products = []
    for k, pid in enumerate(ids):
        trust = f.trust.get(pid, 4.2)
        products.append({
            "id": pid, "trust": trust, "observations": 5, "ring_observations": 0,
            "flag": "ok" if trust >= 2.5 else "verify", "first_seen": first, "last_seen": seen,
            "position": {"x_m": xs[k] - xs[0], "y_m": ys[k] - ys[0], "sigma_m": 0.05,
                         "lat": float(lats[k]), "lon": float(lons[k]), "geo_sigma_m": 0.08, "geo_observations": 5},
            "waypoints": [{"sortie": 1, "waypoint": 3, "observations": 5}],
            "geo": {"lat": float(lats[k]), "lon": float(lons[k]), "observations": 5, "spread_m": 0.05}})
    relations = []
    by_row = sorted(ids, key=lambda i: (f.positions[i][1], f.positions[i][0]))
    for k, a in enumerate(by_row):
        ax, ay = f.positions[a]
        for b in by_row[k + 1:k + 1 + f.relations_k]:
            bx, by = f.positions[b]
            for src, dst, dx, dy in ((a, b, bx - ax, by - ay), (b, a, ax - bx, ay - by)):
                relations.append({
                    "from": src, "to": dst, "direction": direction(dx, dy), "frame": "north-up", "trust": 4.0,
                    "trust_raw": 4.0, "observations": 3, "contradictions": 0, "misses": 0, "reciprocal": True,
                    "offset_m": [dx, dy], "offset_sigma_m": 0.03, "offset_observations": 3})
    twin: dict[str, Any] = {
        "schema": "yardscan.twin/1",
        "generated_at": dt.datetime.fromtimestamp(f.t_s + 5, dt.timezone.utc).isoformat().replace("+00:00", "Z"),
        "source": {"kind": "daemon", "uri": "test://flight", "frames_processed": 100, "frames_with_tags": 90,
                   "detections": 400},
        "parameters": {"tau_px": 15.0, "tau_m": None, "tag_size_m": 0.2, "id_pattern": ".*", "verify_below": 2.5},
        "frame": "north-up",
        "layout": {"anchor_id": ids[0] if ids else None, "georeferenced": True,
                   "origin": {"lat": float(lats[0]), "lon": float(lons[0])} if ids else None},
        "products": products, "relations": relations,
    }
    if f.seen_area_m is not None:
        x0, y0, x1, y1 = f.seen_area_m
        corners = [frame.to_wgs84(x, y) for x, y in ((x0, y0), (x1, y0), (x1, y1), (x0, y1), (x0, y0))]
        twin["seen_area"] = {"type": "Polygon",
                             "coordinates": [[[float(lon), float(lat)] for lon, lat in corners]]}
    twin.update(f.extra)
    return twin
