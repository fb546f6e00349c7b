"""Scenario files: yard in (the planner's GeoJSON conventions), scenario.json and products.geojson out.

`scenario.json` follows `sitl/scenario.schema.json` (schema id ``yardscan.scenario/1``, package data).
Every product carries both its local position (`x_m`, `y_m` in the frame centred on
`frame_origin`, the same azimuthal equidistant frame as the planner's) and its WGS84
`lat`/`lon`: its true position, the centre of its ring marker (the tag's centre unless the
ring lies beside the tag; the tag's own centre is `tag.x_m`, `tag.y_m`). Files are written
atomically. Files written before ring placements existed read as rings around the tags.
"""

from __future__ import annotations

import importlib.resources
import json
import math
import os
from pathlib import Path
from typing import Any

from shapely.geometry.base import BaseGeometry

from sitl.errors import ScenarioError
from sitl.scenario import ENVIRONMENTS, RING_PLACEMENTS, Product, RingSpec, Scenario, TagSpec
from yardcore.atomic_io import read_json, write_json_atomic
from yardcore.geodesy import LocalFrame

SCHEMA_ID = "yardscan.scenario/1"
MAX_SCENARIO_BYTES = 64 * 1024 * 1024
# Package data, so an installed wheel finds it as a source checkout does.
SCHEMA_RESOURCE = importlib.resources.files("sitl").joinpath("scenario.schema.json")


def load_schema() -> dict[str, Any]:
    """The scenario's JSON Schema (draft 2020-12), as shipped with the package."""
    return json.loads(SCHEMA_RESOURCE.read_text(encoding="utf-8"))


def load_free_area(path: str | os.PathLike[str]) -> tuple[BaseGeometry, LocalFrame]:
    """(free area in local metres, LocalFrame) of a yard GeoJSON, via the planner's reader."""
    from planner.errors import YardError
    from planner.geojson_io import load_yard

    try:
        yard = load_yard(path)
    except YardError as exc:
        raise ScenarioError(str(exc)) from None
    return yard.free_area, yard.frame


def frame_of(scenario: Scenario) -> LocalFrame:
    return LocalFrame(scenario.origin_lat, scenario.origin_lon)


def scenario_to_dict(scenario: Scenario) -> dict[str, Any]:
    frame = frame_of(scenario)
    products = []
    for p in scenario.products:
        lon, lat = frame.to_wgs84(p.x_m, p.y_m)
        tag_x, tag_y = p.tag_xy_m
        ring = scenario.ring_of(p)
        products.append({
            "id": p.id,
            "lat": round(float(lat), 9),
            "lon": round(float(lon), 9),
            "x_m": round(p.x_m, 5),
            "y_m": round(p.y_m, 5),
            "stack": {
                "x_m": round(p.stack_x_m, 5), "y_m": round(p.stack_y_m, 5), "axis_deg": round(p.axis_deg, 4),
                "length_m": p.length_m, "width_m": p.width_m, "height_m": round(p.height_m, 4),
            },
            "tag": {"payload": p.id, "rotation_deg": round(p.tag_rotation_deg, 4), "z_m": round(p.height_m, 4),
                    "x_m": round(tag_x, 5), "y_m": round(tag_y, 5)},
            "ring": (None if ring is None else
                     {"radius_m": ring.radius_m, "width_m": ring.width_m, "placement": p.ring_placement,
                      "x_m": round(p.x_m, 5), "y_m": round(p.y_m, 5)}),
        })
    return {
        "schema": SCHEMA_ID,
        "environment": scenario.environment,
        "preset": scenario.preset,
        "seed": scenario.seed,
        "frame_origin": {"lat": scenario.origin_lat, "lon": scenario.origin_lon},
        "tag": {"size_m": scenario.tag.size_m, "modules": scenario.tag.modules,
                "quiet_zone_modules": scenario.tag.quiet_zone_modules, "version": scenario.tag.version},
        "ring": _ring_dict(scenario.ring),
        "ring_placement": scenario.ring_placement,
        "beside_ring": _ring_dict(scenario.beside_ring),
        "products": products,
    }


def _ring_dict(ring: RingSpec) -> dict[str, Any]:
    return {"radius_m": ring.radius_m, "width_m": ring.width_m, "label_radius_m": round(ring.label_radius_m, 6)}


def products_geojson(scenario: Scenario) -> dict[str, Any]:
    frame = frame_of(scenario)
    features = []
    for p in scenario.products:
        lon, lat = frame.to_wgs84(p.x_m, p.y_m)
        features.append({
            "type": "Feature",
            "geometry": {"type": "Point", "coordinates": [round(float(lon), 9), round(float(lat), 9)]},
            "properties": {"id": p.id, "height_m": round(p.height_m, 4), "ring": p.has_ring,
                           "ring_placement": p.ring_placement if p.has_ring else None},
        })
    return {"type": "FeatureCollection", "features": features}




def products_geojson_path(scenario_path: str | os.PathLike[str]) -> Path:
    return Path(scenario_path).with_name("products.geojson")


def write_scenario(path: str | os.PathLike[str], scenario: Scenario) -> tuple[Path, Path]:
    """Write scenario.json at `path` and products.geojson beside it; returns both paths."""
    p = Path(path)
    write_json_atomic(p, scenario_to_dict(scenario))
    g = products_geojson_path(p)
    write_json_atomic(g, products_geojson(scenario))
    return p, g


def _num(obj: dict[str, Any], key: str, where: str, positive: bool = False) -> float:
    v = obj.get(key)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ScenarioError(f"{where}: '{key}' must be a finite number, got {v!r}")
    if positive and v <= 0:
        raise ScenarioError(f"{where}: '{key}' must be positive, got {v!r}")
    return float(v)


def scenario_from_dict(d: Any, where: str = "scenario") -> Scenario:
    """Parse a scenario.json object; raises ScenarioError naming the first problem."""
    if not isinstance(d, dict) or d.get("schema") != SCHEMA_ID:
        raise ScenarioError(f"{where}: not a {SCHEMA_ID} file")
    env = d.get("environment")
    if env not in ENVIRONMENTS:
        raise ScenarioError(f"{where}: 'environment' must be one of {ENVIRONMENTS}, got {env!r}")
    origin = d.get("frame_origin")
    tag, ring = d.get("tag"), d.get("ring")
    if not isinstance(origin, dict) or not isinstance(tag, dict) or not isinstance(ring, dict):
        raise ScenarioError(f"{where}: 'frame_origin', 'tag' and 'ring' must be objects")
    lat0, lon0 = _num(origin, "lat", f"{where}: frame_origin"), _num(origin, "lon", f"{where}: frame_origin")
    if not (-90 <= lat0 <= 90 and -180 <= lon0 <= 180):
        raise ScenarioError(f"{where}: frame_origin ({lat0}, {lon0}) is not a WGS84 position")
    modules = tag.get("modules")
    if not isinstance(modules, int) or isinstance(modules, bool):
        raise ScenarioError(f"{where}: tag 'modules' must be an integer")
    tag_spec = TagSpec(_num(tag, "size_m", f"{where}: tag", True), modules,
                       int(tag.get("quiet_zone_modules", 2)))
    ring_spec = RingSpec(_num(ring, "radius_m", f"{where}: ring", True), _num(ring, "width_m", f"{where}: ring", True))
    placement = d.get("ring_placement", "around")
    if placement not in RING_PLACEMENTS:
        raise ScenarioError(f"{where}: 'ring_placement' must be one of {RING_PLACEMENTS}, got {placement!r}")
    beside = d.get("beside_ring", {})
    if not isinstance(beside, dict):
        raise ScenarioError(f"{where}: 'beside_ring' must be an object")
    beside_spec = (RingSpec(_num(beside, "radius_m", f"{where}: beside_ring", True),
                            _num(beside, "width_m", f"{where}: beside_ring", True)) if beside else RingSpec.beside())
    raw = d.get("products")
    if not isinstance(raw, list):
        raise ScenarioError(f"{where}: 'products' must be a list")
    products, seen = [], set()
    for i, q in enumerate(raw):
        w = f"{where}: products[{i}]"
        if not isinstance(q, dict) or not isinstance(q.get("id"), str) or not q["id"]:
            raise ScenarioError(f"{w}: needs a non-empty string 'id'")
        if q["id"] in seen:
            raise ScenarioError(f"{w}: duplicate id {q['id']!r}")
        seen.add(q["id"])
        stack, tq, rq = q.get("stack"), q.get("tag"), q.get("ring")
        if not isinstance(stack, dict) or not isinstance(tq, dict):
            raise ScenarioError(f"{w}: 'stack' and 'tag' must be objects")
        if rq is not None and not isinstance(rq, dict):
            raise ScenarioError(f"{w}: 'ring' must be an object or null")
        ring_at = (rq or {}).get("placement", "around")
        if ring_at not in ("around", "beside"):
            raise ScenarioError(f"{w}.ring: 'placement' must be 'around' or 'beside', got {ring_at!r}")
        x_m, y_m = _num(q, "x_m", w), _num(q, "y_m", w)
        # The tag's own centre: written since rings could lie beside tags; before, the position.
        tag_x = _num(tq, "x_m", f"{w}.tag") if "x_m" in tq else x_m
        tag_y = _num(tq, "y_m", f"{w}.tag") if "y_m" in tq else y_m
        at_position = (tag_x, tag_y) == (x_m, y_m)
        if ring_at == "beside" and at_position:
            raise ScenarioError(f"{w}: a ring beside its tag needs the tag's own centre (tag 'x_m', 'y_m')")
        products.append(Product(
            id=q["id"], x_m=x_m, y_m=y_m,
            stack_x_m=_num(stack, "x_m", f"{w}.stack"), stack_y_m=_num(stack, "y_m", f"{w}.stack"),
            axis_deg=_num(stack, "axis_deg", f"{w}.stack"),
            length_m=_num(stack, "length_m", f"{w}.stack", True), width_m=_num(stack, "width_m", f"{w}.stack", True),
            height_m=_num(stack, "height_m", f"{w}.stack", True),
            tag_rotation_deg=_num(tq, "rotation_deg", f"{w}.tag"), has_ring=rq is not None,
            ring_placement=ring_at,
            tag_x_m=None if at_position else tag_x, tag_y_m=None if at_position else tag_y,
        ))
    seed = d.get("seed", 0)
    return Scenario(products=tuple(products), environment=env, seed=int(seed) if isinstance(seed, int) else 0,
                    tag=tag_spec, ring=ring_spec, origin_lat=lat0, origin_lon=lon0, preset=d.get("preset"),
                    ring_placement=placement, beside_ring=beside_spec)


def read_scenario(path: str | os.PathLike[str]) -> Scenario:
    """Read and check a scenario.json. Raises ScenarioError (only) with a one-line message."""
    p = Path(path)
    try:
        too_large = p.stat().st_size > MAX_SCENARIO_BYTES
    except OSError as exc:
        raise ScenarioError(f"{p}: cannot read: {exc.strerror or exc}") from None
    if too_large:
        raise ScenarioError(f"{p}: file is larger than {MAX_SCENARIO_BYTES // 2**20} MB")
    return scenario_from_dict(read_json(p, ScenarioError), str(p))
