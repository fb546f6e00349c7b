from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st
from shapely.geometry import Point

from planner.errors import YardError
from planner.geojson_io import MAX_FILE_BYTES, load_yard, parse_yard

from .conftest import BAD, MISSIONS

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
