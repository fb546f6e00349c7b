"""Registering a yard: the planner's yard GeoJSON, read by the planner itself."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import sqlalchemy as sa
from shapely.geometry import mapping
from sqlalchemy.engine import Connection

from planner.errors import YardError
from planner.frame import geometry_to_wgs84
from planner.geojson_io import load_yard
from planner.model import Yard
from warehouse.auth import check_name
from warehouse.errors import BadInput, BadYardFile, Conflict
from warehouse.tables import yards


def read_yard_file(path: Path) -> tuple[Yard, str]:
    """The planner's `Yard` and the outline to keep (yard, obstacles, dock as a WGS84
    FeatureCollection, the way the pages and the API give it back)."""
    try:
        yard = load_yard(path)
    except YardError as exc:
        raise BadYardFile(str(exc)) from None
    f = yard.frame
    dock_lon, dock_lat = yard.dock_lonlat
    features: list[dict[str, Any]] = [
        {"type": "Feature", "properties": {"role": "yard", "name": yard.name},
         "geometry": mapping(geometry_to_wgs84(f, yard.boundary))},
        *({"type": "Feature", "properties": {"role": "no-fly"}, "geometry": mapping(geometry_to_wgs84(f, o))}
          for o in yard.obstacles),
        {"type": "Feature", "properties": {"role": "dock"},
         "geometry": {"type": "Point", "coordinates": [dock_lon, dock_lat]}},
    ]
    return yard, json.dumps({"type": "FeatureCollection", "features": features}, separators=(",", ":"))


def add_yard(conn: Connection, yard_id: str, path: Path, now_s: float, *, replace: bool = False) -> Yard:
    """Register the yard in `path` as `yard_id`; Conflict if the id exists (unless `replace`)."""
    check_name(yard_id, "yard id")
    if "/" in yard_id:
        raise BadInput("a yard id cannot contain '/' (it is a path segment of every URL)")
    yard, outline = read_yard_file(path)
    dock_lon, dock_lat = yard.dock_lonlat
    values = {"name": yard.name, "geojson": outline, "origin_lat": yard.frame.origin_lat,
              "origin_lon": yard.frame.origin_lon, "dock_lat": dock_lat, "dock_lon": dock_lon}
    exists = conn.execute(sa.select(yards.c.id).where(yards.c.id == yard_id)).first() is not None
    if exists and not replace:
        raise Conflict(f"yard {yard_id!r} exists already (pass --replace to update its outline)")
    if exists:  # the local frame stays: stored positions are in metres from the original origin
        conn.execute(yards.update().where(yards.c.id == yard_id).values(
            **{k: v for k, v in values.items() if not k.startswith("origin_")}))
    else:
        conn.execute(yards.insert().values(id=yard_id, created_at=now_s, **values))
    return yard
