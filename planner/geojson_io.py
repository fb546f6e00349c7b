"""Yard GeoJSON in, path GeoJSON out.

Input conventions (RFC 7946, WGS84 [lon, lat] order):

* a FeatureCollection, a Feature or a bare geometry (a GeometryCollection's parts count as
  features of their own);
* the yard is the (Multi)Polygon whose ``properties.role`` is ``"yard"``; without one, the
  largest (Multi)Polygon without a role (no ``role``, or a null or blank one), which in a
  usable file is the one that contains all the others; if every polygon has a role, the first
  one whose role is not ``"no-fly"``;
* obstacles are the yard's interior rings, the (Multi)Polygons with ``role: "no-fly"``
  (clipped to the yard; ignored, with a warning, when wholly outside it) and every other
  polygon without a role (each part of a MultiPolygon on its own) that lies within the yard's
  outline, up to `EDGE_TOLERANCE_M` of drawing slop over its edge. Such a polygon that lies
  outside the yard or crosses its outline is refused: without a role it cannot be told apart
  from a second yard, a neighbour's building or a mis-drawn outline, and clipping a building
  silently is not safe;
* a polygon with a role yard-plan does not know (``"storage"``, ``3``) is ignored when it
  lies outside the yard and refused when it reaches into it (the planner cannot tell whether
  to sweep over it);
* a Point with ``role: "dock"`` is the take-off, landing and recharge station. Without one,
  the dock is the point of the yard's outline (outside obstacles) nearest the yard's centroid;
* everything else (other Points, LineStrings, features without geometry) is ignored.

`Yard.features` says what each feature was taken as (`describe_feature` words it). `load_yard`
and `parse_yard` raise only `YardError`, with a one-line message naming the problem and, for
geometry, the place (lon, lat) and the feature (index and escaped name).
"""

from __future__ import annotations

import json
import logging
import math
import os
import unicodedata
from pathlib import Path
from typing import Any, Iterator, NamedTuple

import shapely
from shapely.geometry import MultiPolygon, Point, Polygon
from shapely.ops import nearest_points
from shapely.validation import explain_validity

from planner.errors import YardError
from planner.frame import geometry_to_local, geometry_to_wgs84
from planner.model import Area, FeatureUse, Plan, Yard, area_parts
from yardcore.geodesy import LocalFrame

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
EDGE_TOLERANCE_M = 0.5  # how far a polygon without a role may stick out over the yard's edge (drawing slop)
ROLES = ("yard", "no-fly", "dock")
MAX_NAME_CHARS = 60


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
    n_vertices = sum(_count_positions(geom.get("coordinates")) for geom, _, _ in features if geom is not None)
    if n_vertices > MAX_VERTICES:
        raise YardError(f"{n_vertices} vertices, over the limit of {MAX_VERTICES}")

    docks = _docks(features)
    polygons = {i: _polygonal(g, lab) for i, (g, _, lab) in enumerate(features) if _is_polygonal(g)}
    picked = _pick_yard(features, polygons)
    if picked is None:
        raise YardError("no polygon: the file holds no Polygon or MultiPolygon for the yard")
    yard_i, why_yard = picked
    _, props, label = features[yard_i]
    yard_ll = polygons[yard_i]
    if len(docks) > 1:
        raise YardError(f"{len(docks)} Points have role \"dock\"; give at most one")
    dock_ll = _point(*features[docks[0]][::2]) if docks else None

    minx, miny, maxx, maxy = yard_ll.bounds
    frame = LocalFrame(origin_lat=(miny + maxy) / 2.0, origin_lon=(minx + maxx) / 2.0)
    yard_m = geometry_to_local(frame, yard_ll)
    span_m = math.hypot(yard_m.bounds[2] - yard_m.bounds[0], yard_m.bounds[3] - yard_m.bounds[1])
    if span_m > MAX_SPAN_M:
        raise YardError(f"the yard spans {span_m / 1000:.1f} km, over the {MAX_SPAN_M / 1000:.0f} km limit")
    boundary = _valid(shapely.union_all([Polygon(p.exterior) for p in area_parts(yard_m)]))
    holes = [Polygon(r) for p in area_parts(yard_m) for r in p.interiors]
    outline = _outline(boundary, f"{_called(label, props)}, {why_yard}")
    others = {i: geometry_to_local(frame, a) for i, a in polygons.items() if i != yard_i}
    obstacles, uses = _take_features(features, yard_i, why_yard + _holes_note(len(holes)), others, docks,
                                     frame, outline)
    obstacles = _clip_obstacles(holes, boundary) + obstacles
    free = _valid(boundary.difference(shapely.union_all(obstacles))) if obstacles else boundary
    if free.is_empty or free.area < 1e-3:
        raise YardError("the obstacles cover the whole yard: no free area is left to sweep")

    if dock_ll is not None:
        dock_xy = _check_dock(frame, dock_ll, boundary, free)
    else:
        dock_xy = _derive_dock(boundary, obstacles, free)
    name = _name(props)
    name = name or (obj.get("name") if isinstance(obj.get("name"), str) else None) or default_name
    return Yard(name=name, frame=frame, boundary=boundary, obstacles=tuple(obstacles),
                free_area=free, dock_xy=dock_xy, dock_given=dock_ll is not None,
                features=uses)


def _check_crs(obj: dict[str, Any]) -> None:
    crs = obj.get("crs")
    if crs is None:
        return
    props = crs.get("properties") if isinstance(crs, dict) else None
    name = props.get("name") if isinstance(props, dict) else None
    if not isinstance(name, str) or name.strip().lower() not in WGS84_CRS_NAMES:
        raise YardError(f"projected or unknown CRS {name or crs!r}: GeoJSON must be WGS84 lon/lat (RFC 7946)")


Feature = tuple[dict[str, Any] | None, dict[str, Any], str]  # geometry (None: none given), properties, label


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
        yield None, props, label  # listed as ignored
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


# --------------------------------------------------------------------------- what each feature is


class _Outline(NamedTuple):
    """The yard's outline (local metres) and what judging the other polygons against it needs."""

    boundary: Area
    reach: Area   # the outline grown by EDGE_TOLERANCE_M: a polygon it covers lies within the yard
    core: Area    # the outline shrunk by EDGE_TOLERANCE_M: a polygon missing it lies outside the yard
    called: str   # how messages name the yard, e.g. 'feature 0 "North", the largest polygon without a role'


def _outline(boundary: Area, called: str) -> _Outline:
    core = boundary.buffer(-EDGE_TOLERANCE_M, join_style="mitre")
    return _Outline(boundary, boundary.buffer(EDGE_TOLERANCE_M, join_style="mitre"),
                    core if not core.is_empty else boundary, called)


def _role(props: dict[str, Any]) -> Any:
    """`properties.role`, or None when the feature has none (missing, null or blank)."""
    role = props.get("role")
    if isinstance(role, str) and not role.strip():
        return None
    return role


def _name(props: dict[str, Any]) -> str | None:
    """`properties.name` if it is a non-empty string."""
    name = props.get("name")
    return name if isinstance(name, str) and name else None


def _is_polygonal(geom: dict[str, Any] | None) -> bool:
    return geom is not None and geom["type"] in ("Polygon", "MultiPolygon")


def _docks(features: list[Feature]) -> list[int]:
    """Indices of the features with role "dock" and a geometry; each must be a Point."""
    docks = [i for i, (g, props, _) in enumerate(features) if g is not None and _role(props) == "dock"]
    for i in docks:
        geom, _, label = features[i]
        if geom["type"] != "Point":
            raise YardError(f"{label}: the dock must be a Point, got {geom['type']}")
    return docks


def _pick_yard(features: list[Feature], polygons: dict[int, Area]) -> tuple[int, str] | None:
    """The index of the yard's feature and why it is the yard; None without any polygon.

    The polygon with role "yard" (at most one); else the largest polygon without a role; else
    (every polygon has a role) the first whose role is not "no-fly".
    """
    roles = {i: _role(features[i][1]) for i in polygons}
    yards = [i for i, r in roles.items() if r == "yard"]
    if len(yards) > 1:
        raise YardError(f"{len(yards)} polygons have role \"yard\"; "
                        "give exactly one (a MultiPolygon for several parts)")
    if yards:
        return yards[0], 'role "yard"'
    roleless = [i for i, r in roles.items() if r is None]
    if len(roleless) == 1:
        return roleless[0], "the only polygon without a role"
    if roleless:
        return max(roleless, key=lambda i: _area_deg2(polygons[i])), \
            f"the largest of the {len(roleless)} polygons without a role"
    first = next((i for i, r in roles.items() if r != "no-fly"), None)
    if first is None:
        return None
    return first, 'the first polygon whose role is not "no-fly" (none has role "yard" or no role)'


def _area_deg2(area: Area) -> float:
    """Area in lon/lat degrees², scaled by cos(latitude): comparable between polygons of one site."""
    return float(area.area) * math.cos(math.radians(area.centroid.y))


def _take_features(features: list[Feature], yard_i: int, why_yard: str, others: dict[int, Area],
                   docks: list[int], frame: LocalFrame,
                   yard: _Outline) -> tuple[list[Polygon], tuple[FeatureUse, ...]]:
    """The obstacles the polygons other than the yard (`others`, by feature index, in local
    metres) add, and the use of every feature in file order. Raises `YardError` for a polygon
    that must not be there (see `_judge_polygon`)."""
    _, props, label = features[yard_i]
    uses = {yard_i: FeatureUse(label, _name(props), "yard", why_yard)}
    obstacles: list[Polygon] = []
    for i, area_m in others.items():
        parts, uses[i] = _judge_polygon(features[i], frame, area_m, yard)
        obstacles.extend(parts)
    uses.update({i: FeatureUse(features[i][2], _name(features[i][1]), "dock", 'role "dock"') for i in docks})
    return obstacles, tuple(uses[i] if i in uses else _ignored(f) for i, f in enumerate(features))


def _holes_note(n_holes: int) -> str:
    if n_holes == 0:
        return ""
    if n_holes == 1:
        return "; its interior ring taken as an obstacle"
    return f"; its {n_holes} interior rings taken as obstacles"


def _judge_polygon(feature: Feature, frame: LocalFrame, area_m: Area,
                   yard: _Outline) -> tuple[list[Polygon], FeatureUse]:
    """A polygon other than the yard: the obstacle parts it adds and what it was taken as.

    role "no-fly": clipped to the yard, ignored if wholly outside it; no role: an obstacle if
    every part lies within the yard, else `YardError`; any other role: ignored if wholly
    outside the yard, else `YardError`.
    """
    _, props, label = feature
    role, name = _role(props), _name(props)
    if role == "no-fly":
        parts = _clip_obstacles([area_m], yard.boundary)
        if not parts:
            return [], FeatureUse(label, name, "ignored", 'role "no-fly", but it lies outside the yard')
        clipped = sum(p.area for p in parts) < area_m.area * (1 - 1e-9)
        detail = 'role "no-fly", clipped to the yard' if clipped else 'role "no-fly"'
        return parts, FeatureUse(label, name, "obstacle", detail)
    pieces = area_parts(area_m)
    where = [(_part_label(label, j, area_m), _placement(p, yard)) for j, p in enumerate(pieces)]
    if role is None:
        for (part_label, place), piece in zip(where, pieces):
            if place != "within":
                raise YardError(_not_within(_called(part_label, props), place, piece, frame, yard))
        detail = ("no role, within the yard" if len(pieces) == 1
                  else f"no role; its {len(pieces)} polygons lie within the yard")
        return _clip_obstacles(pieces, yard.boundary), FeatureUse(label, name, "obstacle", detail)
    for (part_label, place), piece in zip(where, pieces):
        if place != "outside":
            lon, lat = _lonlat(frame, piece.intersection(yard.boundary).representative_point())
            raise YardError(f"{_called(part_label, props)} has role {_short(role)}, which yard-plan does not know "
                            f"({', '.join(map(json.dumps, ROLES))}), and reaches into the yard around lon {lon:.6f}, "
                            f"lat {lat:.6f}: give it role \"no-fly\" to keep the drone out, or keep that value "
                            "under another property to have it ignored")
    return [], FeatureUse(label, name, "ignored",
                          f"role {_short(role)} is not a yard-plan role, and it lies outside the yard")


def _part_label(label: str, j: int, area: Area) -> str:
    return f"{label} polygon {j}" if isinstance(area, MultiPolygon) else label


def _placement(piece: Polygon, yard: _Outline) -> str:
    """"within" the yard's outline (up to EDGE_TOLERANCE_M over its edge), "outside" it (sharing
    at most that much with it) or "crosses" its edge."""
    if yard.reach.covers(piece):
        return "within"
    return "crosses" if piece.intersects(yard.core) else "outside"


def _not_within(called: str, place: str, piece: Polygon, frame: LocalFrame, yard: _Outline) -> str:
    """The one-line refusal of a polygon without a role that does not lie within the yard."""
    rule = f"a polygon without a role must lie within the yard ({yard.called}) to be taken as an obstacle"
    if place == "outside":
        lon, lat = _lonlat(frame, piece.representative_point())
        return (f"{called} lies outside the yard, {yard.boundary.distance(piece):.1f} m from it, around lon "
                f"{lon:.6f}, lat {lat:.6f}: {rule}; remove it or give it a role of its own (then it is ignored)")
    out = _valid(piece.difference(yard.boundary))
    biggest = max(area_parts(out), key=lambda p: p.area, default=piece)
    lon, lat = _lonlat(frame, biggest.representative_point())
    return (f"{called} crosses the yard's outline, {out.area:.0f} m² of it outside around lon {lon:.6f}, "
            f"lat {lat:.6f}: {rule}; fix its outline, or give it role \"no-fly\" to have it clipped to the yard")


def _lonlat(frame: LocalFrame, p: Point) -> tuple[float, float]:
    lon, lat = frame.to_wgs84(p.x, p.y)
    return float(lon), float(lat)


def _ignored(feature: Feature) -> FeatureUse:
    """The use of a feature that is neither a polygon nor the dock."""
    geom, props, label = feature
    if geom is None:
        why = "no geometry"
    elif geom["type"] == "Point":
        why = 'a Point without role "dock"'
    else:
        why = f"a {geom['type']}: only polygons and the dock Point are read"
    return FeatureUse(label, _name(props), "ignored", why)


def _called(label: str, props: dict[str, Any]) -> str:
    """How a message names a feature: 'feature 3' or 'feature 3 "hall 3"' (name escaped)."""
    name = _name(props)
    return label if name is None else f"{label} {quoted(name)}"


def plain_text(text: str, limit: int = MAX_NAME_CHARS) -> str:
    """`text` safe to print on one terminal line: backslashes, control, format and separator
    characters (newlines, ESC, bidi overrides, ...) escaped as \\n, \\x1b, \\u202e; cut to
    `limit` characters with "..." after."""
    out = []
    for ch in text[:limit]:
        if ch == "\\":
            out.append("\\\\")
        elif ch in "\n\r\t":
            out.append({"\n": "\\n", "\r": "\\r", "\t": "\\t"}[ch])
        elif unicodedata.category(ch) in ("Cc", "Cf", "Cs", "Co", "Cn", "Zl", "Zp"):
            out.append(f"\\x{ord(ch):02x}" if ord(ch) < 0x100 else f"\\u{ord(ch):04x}" if ord(ch) < 0x10000
                       else f"\\U{ord(ch):08x}")
        else:
            out.append(ch)
    return "".join(out) + ("..." if len(text) > limit else "")


def quoted(text: str) -> str:
    """`plain_text` in double quotes, with inner double quotes escaped."""
    return '"' + plain_text(text).replace('"', '\\"') + '"'


def describe_feature(use: FeatureUse) -> str:
    """One plain-text line (without the label) for a feature's use, e.g.
    '"hall 3": obstacle (no role, within the yard)' or 'dock (role "dock")'."""
    name = f"{quoted(use.name)}: " if use.name else ""
    return f"{name}{use.taken_as} ({use.detail})"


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
         "geometry": mapping(geometry_to_wgs84(f, y.boundary))},
    ]
    feats += [{"type": "Feature", "properties": {"role": "no-fly"}, "geometry": mapping(geometry_to_wgs84(f, o))}
              for o in y.obstacles]
    feats.append({"type": "Feature", "properties": {"role": "dock", "given": y.dock_given},
                  "geometry": mapping(geometry_to_wgs84(f, Point(y.dock_xy)))})
    for s in plan.sorties:
        feats.append({"type": "Feature",
                      "properties": {"sortie": s.index, "length_m": round(s.length_m, 2),
                                     "energy_wh": round(s.energy_wh, 3), "duration_s": round(s.duration_s, 1)},
                      "geometry": mapping(geometry_to_wgs84(f, LineString(s.xy)))})
    return json.loads(json.dumps({"type": "FeatureCollection", "name": y.name, "features": feats}))


def write_path_geojson(path: str | os.PathLike[str], plan: Plan) -> None:
    """Write path.geojson atomically."""
    from yardcore.atomic_io import write_json_atomic
    write_json_atomic(path, path_feature_collection(plan))
