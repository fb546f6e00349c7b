"""A small seeded yard and its plan, shared by the flight-executor tests."""

from __future__ import annotations

from functools import lru_cache

from planner.geojson_io import parse_yard
from planner.model import Battery, Plan
from planner.pipeline import PlanOptions, plan_yard

LAT0, LON0 = 47.3977, 8.5456  # PX4 SITL's default home, so PX4 itself can fly it


def small_yard_geojson(width_m: float = 80.0, height_m: float = 60.0) -> dict:
    dlat = height_m / 111_320.0
    dlon = width_m / (111_320.0 * 0.67636)
    ring = [[LON0, LAT0], [LON0 + dlon, LAT0], [LON0 + dlon, LAT0 + dlat], [LON0, LAT0 + dlat],
            [LON0, LAT0]]
    return {"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {"role": "yard", "name": "test yard"},
         "geometry": {"type": "Polygon", "coordinates": [ring]}},
        {"type": "Feature", "properties": {"role": "dock"},
         "geometry": {"type": "Point", "coordinates": [LON0 + dlon * 0.05, LAT0 + dlat * 0.05]}},
    ]}


@lru_cache(maxsize=8)
def small_plan(battery_wh: float = 5.0, size_m: tuple[float, float] = (80.0, 60.0)) -> Plan:
    """A `size_m` (width, height) yard, by default 80 × 60 m, where a 5 Wh pack needs 3
    sorties (40 × 60 m: 3 sorties on 3 Wh, one on 20 Wh)."""
    return plan_yard(parse_yard(small_yard_geojson(*size_m)),
                     PlanOptions(battery=Battery(battery_wh, 0.25)))
