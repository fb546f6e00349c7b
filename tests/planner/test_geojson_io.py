from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from shapely.geometry import LineString, Point, shape

from planner.cli import feature_lines, main
from planner.errors import YardError
from planner.frame import geometry_to_local
from planner.geojson_io import MAX_FILE_BYTES, describe_feature, load_yard, parse_yard
from planner.model import FeatureUse
from planner.pipeline import PlanOptions, plan_yard
from planner.route import flyable_area
from tests.planner.conftest import BAD, MISSIONS, ROOT

EDITORS = ROOT / "tests" / "data" / "editors"

# (fixture, words the one-line message must contain)
BAD_CASES = [
    ("not-json.geojson", "not JSON"),
    ("not-geojson.json", "not GeoJSON"),
    ("no-polygon.geojson", "no polygon"),
    ("ring-not-closed.geojson", "not closed"),
    ("ring-too-short.geojson", "at least 4 positions"),
    ("self-intersecting.geojson", "self-intersection at lon"),
    ("latlon-swapped.geojson", "swapped"),
    ("out-of-range.geojson", "out of range"),
    ("projected-crs.geojson", "CRS"),
    ("metres.geojson", "metres"),
    ("dock-outside.geojson", "outside the yard"),
    ("obstacle-covers-yard.geojson", "cover the whole yard"),
    ("empty.geojson", "empty file"),
    ("unlabelled-outside-yard.geojson", 'feature 1 "hall 3" lies outside the yard, 20.8 m from it'),
    ("unlabelled-crosses-yard.geojson", "feature 1 crosses the yard's outline"),
    ("unknown-role-in-yard.geojson", 'feature 1 "hall 3" has role "building"'),
]


@pytest.mark.parametrize(("name", "words"), BAD_CASES)
def test_bad_input_gives_one_clear_line(name: str, words: str) -> None:
    with pytest.raises(YardError) as exc:
        load_yard(BAD / name)
    msg = str(exc.value)
    assert words in msg and "\n" not in msg and name in msg


def test_self_intersection_names_the_place() -> None:
    with pytest.raises(YardError, match=r"lon 6\.76\d+, lat 51\.43\d+"):
        load_yard(BAD / "self-intersecting.geojson")


def test_file_over_50_mb_is_refused_before_reading(tmp_path: Path) -> None:
    big = tmp_path / "big.geojson"
    with big.open("wb") as f:
        f.truncate(MAX_FILE_BYTES + 1)  # sparse: costs no disk
    with pytest.raises(YardError, match="MB"):
        load_yard(big)


def test_more_than_100k_vertices_is_refused(tmp_path: Path) -> None:
    ring = [[6.76 + 1e-7 * i, 51.43] for i in range(100_001)]
    path = tmp_path / "dense.geojson"
    path.write_text(json.dumps({"type": "Polygon", "coordinates": [ring + [ring[0]]]}))
    with pytest.raises(YardError, match="100000"):
        load_yard(path)


def test_missing_file_is_a_yard_error(tmp_path: Path) -> None:
    with pytest.raises(YardError, match="cannot read"):
        load_yard(tmp_path / "nope.geojson")


SQUARE = [[6.76, 51.43], [6.7615, 51.43], [6.7615, 51.4309], [6.76, 51.4309], [6.76, 51.43]]
HOLE = [[6.7605, 51.4303], [6.7605, 51.4306], [6.7610, 51.4306], [6.7610, 51.4303], [6.7605, 51.4303]]


@pytest.mark.parametrize("wrap", ["geometry", "feature", "collection"])
def test_accepts_bare_geometry_feature_and_collection(wrap: str) -> None:
    geom = {"type": "Polygon", "coordinates": [SQUARE, HOLE]}
    obj: dict[str, Any] = {
        "geometry": geom,
        "feature": {"type": "Feature", "properties": None, "geometry": geom},
        "collection": {"type": "FeatureCollection", "features": [{"type": "Feature", "properties": {}, "geometry": geom}]},
    }[wrap]
    yard = parse_yard(obj)
    assert len(yard.obstacles) == 1
    assert yard.area_m2 == pytest.approx(104 * 100, rel=0.02)
    assert yard.free_area_m2 == pytest.approx(yard.area_m2 - yard.obstacles[0].area, rel=1e-9)
    assert not yard.dock_given
    # Derived dock: on the outline, at the point nearest the centroid.
    assert yard.boundary.exterior.distance(Point(yard.dock_xy)) < 1e-6


def test_roles_pick_yard_nofly_and_dock() -> None:
    decoy = [[6.70, 51.40], [6.701, 51.40], [6.701, 51.401], [6.70, 51.40]]
    nofly = [[6.7601, 51.4301], [6.7603, 51.4301], [6.7603, 51.4303], [6.7601, 51.4303], [6.7601, 51.4301]]
    obj = {"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {"role": "storage"}, "geometry": {"type": "Polygon", "coordinates": [decoy]}},
        {"type": "Feature", "properties": {"role": "yard", "name": "Main"}, "geometry": {"type": "Polygon", "coordinates": [SQUARE]}},
        {"type": "Feature", "properties": {"role": "no-fly"}, "geometry": {"type": "Polygon", "coordinates": [nofly]}},
        {"type": "Feature", "properties": {"role": "dock"}, "geometry": {"type": "Point", "coordinates": [6.7607, 51.4300]}},
    ]}
    yard = parse_yard(obj)
    assert yard.name == "Main" and yard.dock_given and len(yard.obstacles) == 1
    lon, lat = yard.dock_lonlat
    assert lon == pytest.approx(6.7607) and lat == pytest.approx(51.43)


def test_dock_inside_an_obstacle_is_refused() -> None:
    obj = {"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {"role": "yard"}, "geometry": {"type": "Polygon", "coordinates": [SQUARE, HOLE]}},
        {"type": "Feature", "properties": {"role": "dock"}, "geometry": {"type": "Point", "coordinates": [6.7607, 51.43045]}},
    ]}
    with pytest.raises(YardError, match="inside an obstacle"):
        parse_yard(obj)


@pytest.mark.parametrize("name", ["demo-yard", "hall", "l-yard", "large-yard"])
def test_sample_missions_load(name: str) -> None:
    yard = load_yard(MISSIONS / f"{name}.geojson")
    assert yard.free_area_m2 > 0 and yard.free_area.distance(Point(yard.dock_xy)) < 0.5


def test_sample_sizes_match_the_issue() -> None:
    demo = load_yard(MISSIONS / "demo-yard.geojson")
    assert 1.5e4 <= demo.area_m2 <= 3e4 and len(demo.obstacles) == 1 and demo.dock_given
    assert load_yard(MISSIONS / "large-yard.geojson").area_m2 >= 20e4


# --------------------------------------------------------------------------- unlabelled polygons (map editors)


def _buildings(path: Path) -> list[Any]:
    """The polygons of an editor's file other than the largest one (the yard), in lon/lat."""
    obj = json.loads(path.read_text())
    geoms = obj["geometries"] if obj["type"] == "GeometryCollection" else [f["geometry"] for f in obj["features"]]
    polys = [shape(g) for g in geoms if g["type"] in ("Polygon", "MultiPolygon")]
    return sorted(polys, key=lambda g: g.area)[:-1]


@pytest.mark.parametrize("name", ["geojsonio-yard", "qgis-yard", "josm-yard", "bare-geometrycollection"])
def test_unlabelled_building_from_a_map_editor_is_avoided(name: str) -> None:
    path = EDITORS / f"{name}.geojson"
    yard = load_yard(path)
    buildings = [geometry_to_local(yard.frame, b) for b in _buildings(path)]
    assert len(yard.obstacles) == sum(len(getattr(b, "geoms", [b])) for b in buildings) >= 1
    assert 0.9e4 <= yard.area_m2 <= 0.93e4  # the yard is the big polygon, whatever the order
    plan = plan_yard(yard, PlanOptions(angle_deg=0.0))
    for b in buildings:
        assert yard.free_area.intersection(b).area < 1e-6
        assert flyable_area(plan.yard.free_area, plan.margin_m).intersection(b).area < 1e-6
        assert not any(b.intersects(Point(w.xy)) for w in plan.route.waypoints if w.kind == "sweep")
        for s in plan.sorties:
            assert LineString(s.xy).intersection(b).length < 1e-6
    assert plan.coverage_ratio >= 0.995


def test_the_summary_says_what_each_feature_was_taken_as(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["plan", str(EDITORS / "josm-yard.geojson"), "-o", str(tmp_path / "o"), "--angle-deg", "0"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("yard         North yard: 0.92 ha, free 0.86 ha, 1 obstacle(s)")
    assert out[2:6] == [
        'feature 0    "Hall 3": obstacle (no role, within the yard)',
        'feature 1    "North yard": yard (the largest of the 2 polygons without a role)',
        "feature 2    ignored (a LineString: only polygons and the dock Point are read)",
        'feature 3    ignored (a Point without role "dock")',
    ]


def test_unlabelled_polygon_outside_the_yard_exits_2_with_one_line(tmp_path: Path,
                                                                    capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["plan", str(BAD / "unlabelled-outside-yard.geojson"), "-o", str(tmp_path / "o")]) == 2
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("yard-plan: error: ") and "Traceback" not in captured.err
    assert 'feature 1 "hall 3" lies outside the yard' in err[0] and "lon 6.7622" in err[0]
    assert not (tmp_path / "o").exists() and captured.out == ""


def _poly(ring: list[list[float]], props: dict[str, Any] | None = None) -> dict[str, Any]:
    return {"type": "Feature", "properties": props, "geometry": {"type": "Polygon", "coordinates": [ring]}}


def _rect(lon0: float, lat0: float, lon1: float, lat1: float) -> list[list[float]]:
    return [[lon0, lat0], [lon1, lat0], [lon1, lat1], [lon0, lat1], [lon0, lat0]]


def test_unlabelled_polygon_beside_a_role_yard_is_an_obstacle_or_refused() -> None:
    inside = parse_yard({"type": "FeatureCollection", "features": [
        _poly(SQUARE, {"role": "yard"}), _poly(HOLE, {"building": "yes"})]})
    assert len(inside.obstacles) == 1 and inside.obstacles[0].area == pytest.approx(34.8 * 33.4, rel=0.02)
    assert [u.taken_as for u in inside.features] == ["yard", "obstacle"]
    outside = _rect(6.7620, 51.4302, 6.7624, 51.43038)
    with pytest.raises(YardError, match=r'^feature 1 lies outside the yard, .*\(feature 0, role "yard"\)'):
        parse_yard({"type": "FeatureCollection", "features": [_poly(SQUARE, {"role": "yard"}), _poly(outside)]})


def test_each_part_of_a_multipolygon_is_judged() -> None:
    shed_outside = _rect(6.7620, 51.4302, 6.7621, 51.43026)
    obj = {"type": "FeatureCollection", "features": [
        _poly(SQUARE, {"id": 1, "name": None}),
        {"type": "Feature", "properties": {"id": 2, "name": "hall 3"},
         "geometry": {"type": "MultiPolygon", "coordinates": [[HOLE], [shed_outside]]}}]}
    with pytest.raises(YardError, match=r'^feature 1 polygon 1 "hall 3" lies outside the yard'):
        parse_yard(obj)


def test_snapped_or_slightly_overdrawn_building_is_clipped_to_the_yard() -> None:
    snapped = _rect(6.7605, 51.43, 6.7607, 51.4301)  # shares the yard's south edge
    over = _rect(6.7610, 51.430 - 2e-6, 6.7612, 51.4301)  # 0.2 m over it
    yard = parse_yard({"type": "FeatureCollection", "features": [_poly(SQUARE), _poly(snapped), _poly(over)]})
    assert len(yard.obstacles) == 2 and all(o.difference(yard.boundary).area < 1e-6 for o in yard.obstacles)
    assert yard.obstacles[1].area == pytest.approx(yard.obstacles[0].area, rel=1e-4)  # the 0.2 m over is cut off
    assert yard.free_area_m2 == pytest.approx(yard.area_m2 - sum(o.area for o in yard.obstacles), rel=1e-9)


def test_roles_outside_the_yard_and_other_geometries_are_listed_as_ignored() -> None:
    far = _rect(6.70, 51.40, 6.701, 51.401)
    obj = {"type": "FeatureCollection", "features": [
        _poly(SQUARE, {"name": "Main"}), _poly(far, {"role": "storage"}), _poly(far, {"role": "no-fly"}),
        {"type": "Feature", "properties": {"name": "nothing"}, "geometry": None},
        {"type": "Feature", "properties": {"role": "dock"},
         "geometry": {"type": "Point", "coordinates": [6.7607, 51.43]}},
    ]}
    yard = parse_yard(obj)
    assert yard.obstacles == () and yard.dock_given
    assert [(u.label, describe_feature(u)) for u in yard.features] == [
        ("feature 0", '"Main": yard (the only polygon without a role)'),
        ("feature 1", 'ignored (role "storage" is not a yard-plan role, and it lies outside the yard)'),
        ("feature 2", 'ignored (role "no-fly", but it lies outside the yard)'),
        ("feature 3", '"nothing": ignored (no geometry)'),
        ("feature 4", 'dock (role "dock")'),
    ]


def test_with_only_roled_polygons_the_first_not_no_fly_is_the_yard() -> None:
    yard = parse_yard({"type": "FeatureCollection", "features": [_poly(HOLE, {"role": "no-fly"}),
                                                                 _poly(SQUARE, {"role": "area"})]})
    assert len(yard.obstacles) == 1 and yard.features[1].taken_as == "yard"


def test_names_are_escaped_in_the_summary_and_in_errors() -> None:
    evil = "hall\n3\x1b[2J\u202e\\"
    yard = parse_yard({"type": "FeatureCollection", "features": [_poly(SQUARE), _poly(HOLE, {"name": evil})]})
    line = describe_feature(yard.features[1])
    assert line == '"hall\\n3\\x1b[2J\\u202e\\\\": obstacle (no role, within the yard)'
    assert line.isprintable()
    with pytest.raises(YardError) as exc:
        parse_yard({"type": "FeatureCollection", "features": [
            _poly(SQUARE), _poly(_rect(6.7620, 51.4302, 6.7624, 51.43038), {"name": evil})]})
    assert str(exc.value).isprintable() and "hall\\n3" in str(exc.value)


def test_feature_lines_are_capped() -> None:
    uses = [FeatureUse(f"feature {i}", None, "ignored", "a Point without role \"dock\"") for i in range(45)]
    lines = feature_lines(uses, limit=40)
    assert len(lines) == 41 and lines[-1] == "...          5 more feature(s): 5 ignored"


# --------------------------------------------------------------------------- fuzzing

numbers = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**6, 10**6),
                    st.floats(-200, 200), st.booleans(), st.none(), st.text(max_size=3))
position = st.lists(numbers, min_size=0, max_size=4)
ring = st.lists(position, min_size=0, max_size=8)
near_ring = st.lists(st.tuples(st.floats(6.759, 6.762), st.floats(51.429, 51.432)).map(list), min_size=3, max_size=8) \
    .map(lambda r: r + [r[0]])
geometry = st.fixed_dictionaries({
    "type": st.sampled_from(["Polygon", "MultiPolygon", "Point", "LineString", "GeometryCollection", "Blob"]),
    "coordinates": st.one_of(st.lists(ring, max_size=3), st.lists(near_ring, min_size=1, max_size=3),
                             st.lists(st.lists(near_ring, max_size=2), max_size=2), position, numbers),
})
feature = st.fixed_dictionaries({
    "type": st.sampled_from(["Feature", "Feature", "Nope"]),
    "properties": st.one_of(st.none(), st.fixed_dictionaries({"role": st.sampled_from(["yard", "no-fly", "dock", 3])})),
    "geometry": st.one_of(st.none(), geometry),
})
document = st.one_of(
    st.fixed_dictionaries({"type": st.just("FeatureCollection"), "features": st.lists(feature, max_size=4)}),
    feature, geometry, st.lists(numbers, max_size=3), numbers,
    st.recursive(numbers, lambda c: st.lists(c, max_size=3) | st.dictionaries(st.text(max_size=5), c, max_size=3),
                 max_leaves=10),
)


@settings(max_examples=300, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(document)
def test_fuzzed_documents_raise_only_yard_error(doc: Any) -> None:
    try:
        parse_yard(doc)
    except YardError as exc:
        assert "\n" not in str(exc)


@settings(max_examples=100, deadline=None, derandomize=True)
@given(st.binary(max_size=200))
def test_fuzzed_bytes_raise_only_yard_error(tmp_path_factory: pytest.TempPathFactory, data: bytes) -> None:
    path = tmp_path_factory.mktemp("fuzz") / "f.geojson"
    path.write_bytes(data)
    with pytest.raises(YardError):
        load_yard(path)
