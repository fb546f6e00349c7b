"""Scenario placement: inside the free area, no overlaps, unique IDs, tags on the tops; files."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import jsonschema
import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from shapely.geometry import Point, Polygon, box

from sitl.cli import main
from sitl.errors import ScenarioError
from sitl.scenario import PRESETS, LayoutSpec, RingSpec, place_products, preset_counts, tag_corners_m
from sitl.scenario_io import load_schema, read_scenario, scenario_from_dict, scenario_to_dict, write_scenario
from sitl.texture import label_side_m

ROOT = Path(__file__).resolve().parents[2]
DEMO_YARD = ROOT / "missions" / "demo-yard.geojson"
ID_RE = re.compile(r"^SB-\d{6}$")


def random_yard(seed: int) -> shapely.Geometry:
    """A star-shaped random polygon of roughly 60–120 m with a rectangular hole."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(5, 12))
    angles = np.sort(rng.uniform(0, 2 * math.pi, n))
    radii = rng.uniform(40, 70, n)
    outer = Polygon(np.column_stack([radii * np.cos(angles), radii * np.sin(angles)])).buffer(0)
    hole = box(-8, -5, 8, 5)
    return outer.difference(shapely.affinity.rotate(hole, float(rng.uniform(0, 180))))


def check_invariants(area: shapely.Geometry, scenario, spec: LayoutSpec) -> None:
    footprints = [p.footprint() for p in scenario.products]
    for p, fp in zip(scenario.products, footprints):
        assert area.buffer(1e-6).contains(fp), p.id
        label = Polygon(tag_corners_m(p, label_side_m(scenario.tag, scenario.ring if p.has_ring else None)))
        assert fp.contains(label), f"{p.id}: tag label leaves the top face"
        assert spec.min_height_m <= p.height_m <= spec.max_height_m
    tree = shapely.STRtree(footprints)
    for i, fp in enumerate(footprints):
        for j in tree.query(fp):
            if j != i:
                assert fp.intersection(footprints[j]).area < 1e-9, "stacks overlap"
                assert fp.distance(footprints[j]) >= spec.min_gap_m - 1e-9 > 0, "stacks touch"
    ids = [p.id for p in scenario.products]
    assert len(set(ids)) == len(ids)
    assert all(ID_RE.match(i) for i in ids)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), n=st.integers(1, 40))
def test_placement_invariants_on_random_yards(seed: int, n: int) -> None:
    area = random_yard(seed)
    spec = LayoutSpec()
    try:
        scenario = place_products(area, n, seed, spec)
    except ScenarioError as exc:
        assert "holds" in str(exc)
        return
    assert len(scenario.products) == n
    check_invariants(area, scenario, spec)


def test_demo_yard_full_preset_and_ring_share() -> None:
    from planner.geojson_io import load_yard

    yard = load_yard(DEMO_YARD)
    env, n = preset_counts("outdoor-98")
    scenario = place_products(yard.free_area, n, 7, environment=env)
    check_invariants(yard.free_area, scenario, LayoutSpec())
    share = sum(p.has_ring for p in scenario.products) / n
    assert 0.55 <= share <= 0.85
    rotations = np.array([p.tag_rotation_deg for p in scenario.products])
    assert rotations.std() > 60  # spread over the circle, not one orientation


def test_rows_follow_the_long_axis() -> None:
    area = shapely.affinity.rotate(box(0, 0, 100, 30), 30, origin=(0, 0))
    scenario = place_products(area, 20, 1)
    axes = np.array([p.axis_deg % 180 for p in scenario.products])
    assert np.all(np.abs(axes - 60.0) < 2.0)  # the long edge points 60° clockwise from north


def test_deterministic_and_seed_sensitive() -> None:
    area = box(0, 0, 80, 50)
    a, b, c = place_products(area, 15, 3), place_products(area, 15, 3), place_products(area, 15, 4)
    assert a == b
    assert a != c


def test_presets_match_the_papers_tables() -> None:
    assert sorted(n for e, n in PRESETS.values() if e == "indoor") == [5, 22, 30, 43, 90]
    assert sorted(n for e, n in PRESETS.values() if e == "outdoor") == [4, 12, 21, 67, 98]
    with pytest.raises(ScenarioError):
        preset_counts("indoor-7")


def test_too_many_products_is_a_clear_error() -> None:
    with pytest.raises(ScenarioError, match="holds"):
        place_products(box(0, 0, 20, 20), 50, 0)


def test_files_round_trip_and_follow_the_schema(tmp_path: Path) -> None:
    scenario = place_products(box(0, 0, 80, 50), 12, 5).with_origin(51.43, 6.76)
    path, geo = write_scenario(tmp_path / "scenario.json", scenario)
    doc = json.loads(path.read_text())
    schema = load_schema()
    jsonschema.validate(doc, schema)
    back = read_scenario(path)
    assert [p.id for p in back.products] == [p.id for p in scenario.products]
    for p, q in zip(scenario.products, back.products):
        assert math.isclose(p.x_m, q.x_m, abs_tol=1e-4) and p.has_ring == q.has_ring
    fc = json.loads(geo.read_text())
    assert [f["properties"]["id"] for f in fc["features"]] == [p.id for p in scenario.products]
    lon, lat = fc["features"][0]["geometry"]["coordinates"]
    assert math.isclose(lat, doc["products"][0]["lat"]) and math.isclose(lon, doc["products"][0]["lon"])


@pytest.mark.parametrize("mutate, message", [
    (lambda d: d.update(schema="nope"), "not a yardscan.scenario/1"),
    (lambda d: d["products"][0].update(x_m="a"), "x_m"),
    (lambda d: d["products"][1].update(id=d["products"][0]["id"]), "duplicate"),
    (lambda d: d["tag"].update(modules=24), "modules"),
])
def test_bad_scenarios_are_rejected(mutate, message: str) -> None:
    d = scenario_to_dict(place_products(box(0, 0, 80, 50), 3, 5).with_origin(51.43, 6.76))
    mutate(d)
    with pytest.raises(ScenarioError, match=message):
        scenario_from_dict(d)


def test_cli_scenario(tmp_path: Path, capsys) -> None:
    out = tmp_path / "s" / "scenario.json"
    assert main(["scenario", str(DEMO_YARD), "--preset", "indoor-22", "--seed", "3", "-o", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert len(doc["products"]) == 22 and doc["environment"] == "indoor"
    assert (out.parent / "products.geojson").exists()
    bad = tmp_path / "bad.geojson"
    bad.write_text("{not json")
    assert main(["scenario", str(bad), "-o", str(tmp_path / "x.json")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("yard-sitl: error:")
    assert main(["scenario", str(DEMO_YARD), "--products", "5000", "-o", str(tmp_path / "x.json")]) == 2


def test_rings_beside_the_tags_lie_next_to_them_on_the_top_face_and_mark_the_position() -> None:
    area = box(0, 0, 80, 50)
    around = place_products(area, 25, 4)
    spec = LayoutSpec(ring_placement="beside")
    beside = place_products(area, 25, 4, spec)
    assert around == place_products(area, 25, 4, LayoutSpec(ring_placement="around"))
    assert around.ring_placement == "around" and beside.ring_placement == "beside"
    assert beside.beside_ring == RingSpec(0.10, 0.02)
    assert 0 < sum(p.has_ring for p in beside.products) < 25
    for a, b in zip(around.products, beside.products):
        # The same yard, tag for tag: only the rings move.
        assert (b.id, b.stack_x_m, b.height_m, b.tag_rotation_deg, b.has_ring) == \
            (a.id, a.stack_x_m, a.height_m, a.tag_rotation_deg, a.has_ring)
        assert b.tag_xy_m == (a.x_m, a.y_m) and not a.ring_beside
        if not b.has_ring:
            assert (b.x_m, b.y_m) == (a.x_m, a.y_m) and not b.ring_beside
            continue
        assert b.ring_beside and beside.ring_of(b) == beside.beside_ring
        assert math.dist((b.x_m, b.y_m), b.tag_xy_m) == pytest.approx(spec.beside_distance_m)
        disc = Point(b.x_m, b.y_m).buffer(beside.beside_ring.label_radius_m, 64)
        label = Polygon(tag_corners_m(b, label_side_m(beside.tag, None)))
        top = b.footprint()
        assert top.contains(disc) and top.contains(label), b.id
        assert disc.distance(label) >= spec.beside_gap_m - 1e-3, b.id  # clear of the tag whatever its turn


def test_mixed_rings_are_beside_or_around_at_random_and_seeded() -> None:
    area = box(0, 0, 80, 50)
    mixed = place_products(area, 40, 6, LayoutSpec(ring_placement="mixed"))
    beside = place_products(area, 40, 6, LayoutSpec(ring_placement="beside"))
    assert mixed == place_products(area, 40, 6, LayoutSpec(ring_placement="mixed"))
    ringed = [p for p in mixed.products if p.has_ring]
    n_beside = sum(p.ring_beside for p in ringed)
    assert 0 < n_beside < len(ringed)
    for m, b in zip(mixed.products, beside.products):
        if m.ring_beside:  # a ring that lies beside its tag lies where the "beside" yard has it
            assert (m.x_m, m.y_m) == (b.x_m, b.y_m)
        else:
            assert (m.x_m, m.y_m) == m.tag_xy_m == b.tag_xy_m


@pytest.mark.parametrize("kwargs, message", [
    ({"ring_placement": "on top"}, "ring placement"),
    ({"ring_placement": "beside", "stack_width_m": 0.8}, "does not fit"),
    ({"ring_placement": "mixed", "beside_ring": RingSpec(0.3, 0.02)}, "does not fit"),
])
def test_ring_placements_that_cannot_be_made_are_refused(kwargs, message: str) -> None:
    with pytest.raises(ScenarioError, match=message):
        LayoutSpec(**kwargs)


def test_ring_placement_round_trips_and_old_files_read_as_rings_around(tmp_path: Path) -> None:
    scenario = place_products(box(0, 0, 80, 50), 20, 5, LayoutSpec(ring_placement="mixed")).with_origin(51.43, 6.76)
    path, geo = write_scenario(tmp_path / "scenario.json", scenario)
    doc = json.loads(path.read_text())
    jsonschema.validate(doc, load_schema())
    assert doc["ring_placement"] == "mixed" and doc["beside_ring"]["radius_m"] == 0.10
    back = read_scenario(path)
    assert back.ring_placement == "mixed" and back.beside_ring == scenario.beside_ring
    for p, q, f in zip(scenario.products, back.products, json.loads(geo.read_text())["features"]):
        assert (q.has_ring, q.ring_beside) == (p.has_ring, p.ring_beside)
        assert math.dist((p.x_m, p.y_m), (q.x_m, q.y_m)) < 1e-4
        assert math.dist(p.tag_xy_m, q.tag_xy_m) < 1e-4
        assert f["properties"]["ring_placement"] == (p.ring_placement if p.has_ring else None)
    assert any(q.ring_beside for q in back.products)
    # A file written before ring placements existed: no placement anywhere, no tag centre.
    old = scenario_to_dict(place_products(box(0, 0, 80, 50), 20, 5).with_origin(51.43, 6.76))
    del old["ring_placement"], old["beside_ring"]
    for q in old["products"]:
        del q["tag"]["x_m"], q["tag"]["y_m"]
        if q["ring"] is not None:
            del q["ring"]["placement"], q["ring"]["x_m"], q["ring"]["y_m"]
    jsonschema.validate(old, load_schema())
    read = scenario_from_dict(old)
    assert read.ring_placement == "around" and read.beside_ring == RingSpec.beside()
    assert not any(q.ring_beside for q in read.products)
    assert all(q.tag_xy_m == (q.x_m, q.y_m) for q in read.products)


def test_a_ring_beside_its_tag_needs_the_tags_own_centre() -> None:
    d = scenario_to_dict(place_products(box(0, 0, 80, 50), 6, 5, LayoutSpec(ring_placement="beside", ring_share=1.0)))
    q = d["products"][0]
    assert q["ring"]["placement"] == "beside"
    q["tag"]["x_m"], q["tag"]["y_m"] = q["x_m"], q["y_m"]
    with pytest.raises(ScenarioError, match="tag's own centre"):
        scenario_from_dict(d)


def test_cli_scenario_ring_placement(tmp_path: Path, capsys) -> None:
    out = tmp_path / "scenario.json"
    assert main(["scenario", str(DEMO_YARD), "--preset", "indoor-22", "--ring-placement", "beside",
                 "-o", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["ring_placement"] == "beside"
    ringed = [q for q in doc["products"] if q["ring"] is not None]
    assert ringed and all(q["ring"]["placement"] == "beside" and q["ring"]["radius_m"] == 0.10 for q in ringed)
    assert "beside the tag" in capsys.readouterr().out
    default = tmp_path / "default.json"
    assert main(["scenario", str(DEMO_YARD), "--preset", "indoor-22", "-o", str(default)]) == 0
    assert json.loads(default.read_text())["ring_placement"] == "around"
