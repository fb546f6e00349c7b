"""Yard GeoJSON in, path GeoJSON out.

Input conventions (RFC 7946, WGS84 [lon, lat] order):

* a FeatureCollection, a Feature or a bare geometry;
* the yard is the (Multi)Polygon whose ``properties.role`` is ``"yard"``; without one, the
  first (Multi)Polygon that is not ``"no-fly"``;
* interior rings of the yard and (Multi)Polygons with ``role: "no-fly"`` are obstacles;
* a Point with ``role: "dock"`` is the take-off, landing and recharge station. Without one,
  the dock is the point of the yard's outline (outside obstacles) nearest the yard's centroid.

`load_yard` and `parse_yard` raise only `YardError`, with a one-line message naming the
problem and, for geometry, the place (lon, lat).
"""

from __future__ import annotations

import json
import logging
import math
import os
from pathlib import Path
from typing import Any, Iterator

import shapely
from shapely.geometry import MultiPolygon, Point, Polygon
from shapely.ops import nearest_points
from shapely.validation import explain_validity

from planner.errors import YardError
from planner.frame import LocalFrame
from planner.model import Area, Plan, Yard, area_parts

log = logging.getLogger(__name__)

MAX_FILE_BYTES = 50 * 1024 * 1024
MAX_VERTICES = 100_000
MAX_SPAN_M = 20_000.0
WGS84_CRS_NAMES = frozenset({
    "urn:ogc:def:crs:ogc:1.3:crs84", "urn:ogc:def:crs:ogc::crs84", "crs84",
    "epsg:4326", "urn:ogc:def:crs:epsg::4326",
})
GEOMETRY_TYPES = frozenset({"Point", "MultiPoint", "LineString", "MultiLineString",
                            "Polygon", "MultiPolygon", "GeometryCollection"})
DOCK_TOLERANCE_M = 0.5


def load_yard(path: str | os.PathLike[str]) -> Yard:
    """Read a yard GeoJSON file. Raises `YardError` (only) on any problem with it."""
    p = Path(path)
    try:
        size = p.stat().st_size
    except OSError as exc:
        raise YardError(f"{p}: cannot read: {exc.strerror or exc}") from None
    if size > MAX_FILE_BYTES:
        raise YardError(f"{p}: file is {size / 1e6:.1f} MB, over the {MAX_FILE_BYTES // 2**20} MB limit")
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise YardError(f"{p}: cannot read: {exc.strerror or exc}") from None
    if not raw.strip():
        raise YardError(f"{p}: empty file")
    try:
        obj = json.loads(raw.decode("utf-8-sig"), parse_constant=_reject_constant)
    except UnicodeDecodeError as exc:
        raise YardError(f"{p}: not JSON: not UTF-8 text (byte {exc.start})") from None
    except json.JSONDecodeError as exc:
        raise YardError(f"{p}: not JSON: {exc.msg} at line {exc.lineno} column {exc.colno}") from None
    except (RecursionError, ValueError) as exc:
        raise YardError(f"{p}: not JSON: {exc}") from None
    try:
        return parse_yard(obj, default_name=p.stem)
    except YardError as exc:
        raise YardError(f"{p}: {exc}") from None


def parse_yard(obj: Any, default_name: str = "yard") -> Yard:
    """Build a `Yard` from already-parsed GeoJSON. Raises `YardError` (only)."""
    try:
        return _parse_yard(obj, default_name)
    except YardError:
        raise
    except RecursionError:
        raise YardError("GeoJSON nested too deeply") from None
    except (shapely.errors.ShapelyError, ValueError, TypeError, ArithmeticError) as exc:
        # Defensive: geometry libraries can still fail on pathological but well-formed input.
        raise YardError(f"unusable geometry: {exc}") from None


def _reject_constant(name: str) -> float:
    raise ValueError(f"{name} is not a valid JSON number")


# --------------------------------------------------------------------------- parsing


def _parse_yard(obj: Any, default_name: str) -> Yard:
    if not isinstance(obj, dict) or not isinstance(obj.get("type"), str):
        raise YardError("not GeoJSON: expected an object with a \"type\" member")
    _check_crs(obj)
    features = list(_features(obj))
    n_vertices = sum(_count_positions(geom.get("coordinates")) for geom, _, _ in features)
    if n_vertices > MAX_VERTICES:
        raise YardError(f"{n_vertices} vertices, over the limit of {MAX_VERTICES}")

    yard_feat, nofly_feats, dock_feats = _classify(features)
    if yard_feat is None:
        raise YardError("no polygon: the file holds no Polygon or MultiPolygon for the yard")
    geom, props, label = yard_feat
    yard_ll = _polygonal(geom, label)
    nofly_ll = [_polygonal(g, lab) for g, _, lab in nofly_feats]
    if len(dock_feats) > 1:
        raise YardError(f"{len(dock_feats)} Points have role \"dock\"; give at most one")
    dock_ll = _point(*dock_feats[0][::2]) if dock_feats else None

    minx, miny, maxx, maxy = yard_ll.bounds
    frame = LocalFrame(origin_lat=(miny + maxy) / 2.0, origin_lon=(minx + maxx) / 2.0)
    yard_m = frame.geometry_to_local(yard_ll)
    span_m = math.hypot(yard_m.bounds[2] - yard_m.bounds[0], yard_m.bounds[3] - yard_m.bounds[1])
    if span_m > MAX_SPAN_M:
        raise YardError(f"the yard spans {span_m / 1000:.1f} km, over the {MAX_SPAN_M / 1000:.0f} km limit")
    boundary = _valid(shapely.union_all([Polygon(p.exterior) for p in area_parts(yard_m)]))
    holes = [Polygon(r) for p in area_parts(yard_m) for r in p.interiors]
    obstacles = _clip_obstacles(holes + [frame.geometry_to_local(g) for g in nofly_ll], boundary)
    free = _valid(boundary.difference(shapely.union_all(obstacles))) if obstacles else boundary
    if free.is_empty or free.area < 1e-3:
        raise YardError("the obstacles cover the whole yard: no free area is left to sweep")

    if dock_ll is not None:
        dock_xy = _check_dock(frame, dock_ll, boundary, free)
    else:
        dock_xy = _derive_dock(boundary, obstacles, free)
    name = props.get("name") if isinstance(props.get("name"), str) else None
    name = name or (obj.get("name") if isinstance(obj.get("name"), str) else None) or default_name
    return Yard(name=name, frame=frame, boundary=boundary, obstacles=tuple(obstacles),
                free_area=free, dock_xy=dock_xy, dock_given=dock_ll is not None)


def _check_crs(obj: dict[str, Any]) -> None:
    crs = obj.get("crs")
    if crs is None:
        return
    props = crs.get("properties") if isinstance(crs, dict) else None
    name = props.get("name") if isinstance(props, dict) else None
    if not isinstance(name, str) or name.strip().lower() not in WGS84_CRS_NAMES:
        raise YardError(f"projected or unknown CRS {name or crs!r}: GeoJSON must be WGS84 lon/lat (RFC 7946)")


Feature = tuple[dict[str, Any], dict[str, Any], str]


def _features(obj: dict[str, Any]) -> Iterator[Feature]:
    kind = obj["type"]
    if kind == "FeatureCollection":
        feats = obj.get("features")
        if not isinstance(feats, list):
            raise YardError("not GeoJSON: FeatureCollection without a \"features\" array")
        for i, f in enumerate(feats):
            yield from _feature(f, f"feature {i}")
    elif kind == "Feature":
        yield from _feature(obj, "the feature")
    elif kind in GEOMETRY_TYPES:
        yield from _geometry(obj, {}, "the geometry")
    else:
        raise YardError(f"not GeoJSON: unknown type {kind[:40]!r}")


def _feature(f: Any, label: str) -> Iterator[Feature]:
    if not isinstance(f, dict) or f.get("type") != "Feature":
        raise YardError(f"not GeoJSON: {label} is not a Feature object")
    _check_crs(f)
    props = f.get("properties")
    if props is None:
        props = {}
    if not isinstance(props, dict):
        raise YardError(f"not GeoJSON: {label} has non-object properties")
    geom = f.get("geometry")
    if geom is None:
        return
    yield from _geometry(geom, props, label)


def _geometry(geom: Any, props: dict[str, Any], label: str) -> Iterator[Feature]:
    if not isinstance(geom, dict) or geom.get("type") not in GEOMETRY_TYPES:
        raise YardError(f"not GeoJSON: {label} has no valid geometry type")
    if geom["type"] == "GeometryCollection":
        parts = geom.get("geometries")
        if not isinstance(parts, list):
            raise YardError(f"not GeoJSON: {label} GeometryCollection without \"geometries\"")
        for j, g in enumerate(parts):
            yield from _geometry(g, props, f"{label} part {j}")
        return
    if "coordinates" not in geom:
        raise YardError(f"not GeoJSON: {label} {geom['type']} has no coordinates")
    yield geom, props, label


def _classify(features: list[Feature]) -> tuple[Feature | None, list[Feature], list[Feature]]:
    polys = [f for f in features if f[0]["type"] in ("Polygon", "MultiPolygon")]
    role = lambda f: f[1].get("role")  # noqa: E731
    yards = [f for f in polys if role(f) == "yard"]
    if len(yards) > 1:
        raise YardError(f"{len(yards)} polygons have role \"yard\"; "
                        "give exactly one (a MultiPolygon for several parts)")
    yard = yards[0] if yards else next((f for f in polys if role(f) != "no-fly"), None)
    nofly = [f for f in polys if role(f) == "no-fly" and f is not yard]
    docks = [f for f in features if role(f) == "dock"]
    for g, _, lab in docks:
        if g["type"] != "Point":
            raise YardError(f"{lab}: the dock must be a Point, got {g['type']}")
    return yard, nofly, docks


def _count_positions(coords: Any) -> int:
    if isinstance(coords, list) and coords and not isinstance(coords[0], list):
        return 1
    if isinstance(coords, list):
        return sum(_count_positions(c) for c in coords)
    return 0


def _position(p: Any, label: str) -> tuple[float, float]:
    if not isinstance(p, list) or not 2 <= len(p) <= 3:
        raise YardError(f"{label}: a position must be [lon, lat] or [lon, lat, alt], got {_short(p)}")
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in p):
        raise YardError(f"{label}: non-numeric coordinate in {_short(p)}")
    lon, lat = float(p[0]), float(p[1])
    if not (math.isfinite(lon) and math.isfinite(lat)):
        raise YardError(f"{label}: non-finite coordinate in {_short(p)}")
    if abs(lon) > 1000.0 or abs(lat) > 1000.0:
        raise YardError(f"{label}: coordinate {_short(p)} looks like metres in a projected CRS; "
                        "GeoJSON needs WGS84 [lon, lat] degrees")
    if abs(lat) > 90.0:
        hint = "; are lon/lat swapped? GeoJSON order is [lon, lat]" if abs(lon) <= 90.0 else ""
        raise YardError(f"{label}: latitude {lat:g} out of range [-90, 90]{hint}")
    if abs(lon) > 180.0:
        raise YardError(f"{label}: longitude {lon:g} out of range [-180, 180]")
    return lon, lat


def _ring(coords: Any, label: str) -> list[tuple[float, float]]:
    if not isinstance(coords, list):
        raise YardError(f"{label}: a ring must be an array of positions")
    pts = [_position(p, label) for p in coords]
    if len(pts) < 4:
        raise YardError(f"{label}: a ring needs at least 4 positions, got {len(pts)}")
    if pts[0] != pts[-1]:
        raise YardError(f"{label}: ring is not closed (first position {_fmt(pts[0])} != last {_fmt(pts[-1])})")
    return pts


def _polygon_ll(coords: Any, label: str) -> Polygon:
    if not isinstance(coords, list) or not coords:
        raise YardError(f"{label}: a Polygon needs at least one ring")
    rings = [_ring(r, f"{label} ring {i}") for i, r in enumerate(coords)]
    poly = Polygon(rings[0], rings[1:])
    if not poly.is_valid:
        raise YardError(f"{label}: invalid polygon: {_explain(poly)}")
    if poly.area <= 0:
        raise YardError(f"{label}: polygon has zero area")
    return poly


def _polygonal(geom: dict[str, Any], label: str) -> Area:
    coords = geom["coordinates"]
    if geom["type"] == "Polygon":
        return _polygon_ll(coords, label)
    if not isinstance(coords, list) or not coords:
        raise YardError(f"{label}: a MultiPolygon needs at least one polygon")
    parts = [_polygon_ll(c, f"{label} polygon {i}") for i, c in enumerate(coords)]
    multi = MultiPolygon(parts)
    if not multi.is_valid:
        raise YardError(f"{label}: invalid MultiPolygon: {_explain(multi)}")
    return multi


def _point(geom: dict[str, Any], label: str) -> tuple[float, float]:
    return _position(geom["coordinates"], label)


def _explain(geom: shapely.Geometry) -> str:
    """shapely's reason, e.g. 'self-intersection at lon 11.50012, lat 48.10034'."""
    why = explain_validity(geom)
    if "[" in why:
        reason, _, where = why.partition("[")
        try:
            lon, lat = (float(v) for v in where.rstrip("]").split()[:2])
            return f"{reason.strip().lower()} at lon {lon:.6f}, lat {lat:.6f}"
        except ValueError:
            pass
    return why.lower()


def _valid(geom: shapely.Geometry) -> Area:
    if not geom.is_valid:
        geom = shapely.make_valid(geom)
    parts = [p for p in area_parts(geom) if p.area > 0]
    if not parts:
        return Polygon()
    return parts[0] if len(parts) == 1 else MultiPolygon(parts)


def _clip_obstacles(obstacles: list[shapely.Geometry], boundary: Area) -> list[Polygon]:
    clipped: list[Polygon] = []
    for ob in obstacles:
        inside = _valid(ob.intersection(boundary))
        if inside.is_empty:
            log.warning("an obstacle lies entirely outside the yard; ignored")
        clipped.extend(area_parts(inside))
    return clipped


def _check_dock(frame: LocalFrame, dock_ll: tuple[float, float], boundary: Area, free: Area) -> tuple[float, float]:
    x, y = frame.to_local(dock_ll[0], dock_ll[1])
    p = Point(float(x), float(y))
    where = f"lon {dock_ll[0]:.6f}, lat {dock_ll[1]:.6f}"
    d_yard = boundary.distance(p)
    if d_yard > DOCK_TOLERANCE_M:
        raise YardError(f"the dock at {where} lies outside the yard, {d_yard:.1f} m from its boundary")
    if free.distance(p) > DOCK_TOLERANCE_M:
        raise YardError(f"the dock at {where} lies inside an obstacle")
    return float(x), float(y)


def _derive_dock(boundary: Area, obstacles: list[Polygon], free: Area) -> tuple[float, float]:
    centroid = boundary.centroid
    outline = boundary.boundary
    if obstacles:
        outline = outline.difference(shapely.union_all(obstacles))
    target = outline if not outline.is_empty else free
    p = nearest_points(target, centroid)[0]
    return float(p.x), float(p.y)


def _short(v: Any) -> str:
    s = json.dumps(v) if not isinstance(v, float) else repr(v)
    return s if len(s) <= 40 else s[:37] + "..."


def _fmt(p: tuple[float, float]) -> str:
    return f"[{p[0]:.6f}, {p[1]:.6f}]"


# --------------------------------------------------------------------------- output


def path_feature_collection(plan: Plan) -> dict[str, Any]:
    """path.geojson: the yard, its obstacles, the dock and one LineString per sortie.

    The yard and obstacles carry the same roles as the input, so the file loads back as a yard.
    """
    from shapely.geometry import LineString, mapping

    y, f = plan.yard, plan.yard.frame
    feats: list[dict[str, Any]] = [
        {"type": "Feature", "properties": {"role": "yard", "name": y.name, "area_m2": y.area_m2,
                                           "free_area_m2": y.free_area_m2},
         "geometry": mapping(f.geometry_to_wgs84(y.boundary))},
    ]
    feats += [{"type": "Feature", "properties": {"role": "no-fly"}, "geometry": mapping(f.geometry_to_wgs84(o))}
              for o in y.obstacles]
    feats.append({"type": "Feature", "properties": {"role": "dock", "given": y.dock_given},
                  "geometry": mapping(f.geometry_to_wgs84(Point(y.dock_xy)))})
    for s in plan.sorties:
        feats.append({"type": "Feature",
                      "properties": {"sortie": s.index, "length_m": round(s.length_m, 2),
                                     "energy_wh": round(s.energy_wh, 3), "duration_s": round(s.duration_s, 1)},
                      "geometry": mapping(f.geometry_to_wgs84(LineString(s.xy)))})
    return json.loads(json.dumps({"type": "FeatureCollection", "name": y.name, "features": feats}))


def write_path_geojson(path: str | os.PathLike[str], plan: Plan) -> None:
    """Write path.geojson atomically."""
    from planner.atomic_io import write_json_atomic
    write_json_atomic(path, path_feature_collection(plan))
