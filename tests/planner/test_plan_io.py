from __future__ import annotations

import json
from pathlib import Path

import jsonschema
import pytest

from planner.errors import PlanFileError, PlannerError
from planner.model import Plan
from planner.plan_io import load_schema, plan_to_dict, read_plan, write_plan


def test_plan_json_validates_against_the_schema(small_battery_plan: Plan) -> None:
    doc = json.loads(json.dumps(plan_to_dict(small_battery_plan)))
    jsonschema.Draft202012Validator.check_schema(load_schema())
    jsonschema.validate(doc, load_schema(), cls=jsonschema.Draft202012Validator)
    assert doc["schema"] == "yardscan.plan/1"
    assert len(doc["sorties"]) == len(small_battery_plan.sorties) > 1
    for key in ("frame_origin", "speed_m_s", "energy_model", "overlap_m", "tag", "camera", "dock", "battery"):
        assert key in doc
    assert set(doc["energy_model"]) == {"hover_w", "drag_w_s2_m2", "mass_kg", "climb_efficiency",
                                        "descent_recovery", "climb_rate_m_s", "descent_rate_m_s"}
    w = doc["sorties"][0]["waypoints"]
    assert w[0]["route_index"] is None and w[0]["swath"] is None and w[0]["kind"] == "transit"
    sweep = [p for s in doc["sorties"] for p in s["waypoints"] if p["kind"] == "sweep"]
    assert all(isinstance(p["swath"], int) and isinstance(p["route_index"], int) for p in sweep)


def test_route_index_points_into_the_route(small_battery_plan: Plan) -> None:
    doc = plan_to_dict(small_battery_plan)
    for s in doc["sorties"]:
        for p in s["waypoints"]:
            if p["route_index"] is not None:
                r = doc["route"][p["route_index"]]
                assert (r["lat"], r["lon"], r["swath"], r["kind"]) == (p["lat"], p["lon"], p["swath"], p["kind"])
        idx = [p["route_index"] for p in s["waypoints"] if p["route_index"] is not None]
        assert idx == list(range(s["route_start"], s["route_stop"]))


def test_write_then_read_round_trips(small_battery_plan: Plan, tmp_path: Path) -> None:
    path = write_plan(tmp_path / "out", small_battery_plan)
    assert path.name == "plan.json" and not list(path.parent.glob(".*tmp"))
    back = read_plan(path)
    assert len(back.sorties) == len(small_battery_plan.sorties)
    assert back.yard.free_area.symmetric_difference(small_battery_plan.yard.free_area).area < 1e-3
    for a, b in zip(back.route.waypoints, small_battery_plan.route.waypoints):
        assert abs(a.x_m - b.x_m) < 1e-6 and abs(a.y_m - b.y_m) < 1e-6 and (a.kind, a.swath) == (b.kind, b.swath)
    assert back.energy == small_battery_plan.energy and back.camera == small_battery_plan.camera
    assert back.length_m == pytest.approx(small_battery_plan.length_m)
    assert read_plan(tmp_path / "out").altitude_m == small_battery_plan.altitude_m  # a directory works too


@pytest.mark.parametrize(("content", "words"), [
    (None, "cannot read"),
    ("{", "not JSON"),
    ('{"schema": "other/1"}', "not a yardscan.plan/1"),
    ('{"schema": "yardscan.plan/1", "yard": {}}', "schema violation"),
])
def test_bad_plan_files_raise_plan_file_error(tmp_path: Path, content: str | None, words: str) -> None:
    path = tmp_path / "plan.json"
    if content is not None:
        path.write_text(content)
    with pytest.raises(PlanFileError, match=words) as exc:
        read_plan(path)
    assert isinstance(exc.value, PlannerError) and "\n" not in str(exc.value)


def test_tampered_plan_names_the_field(small_battery_plan: Plan, tmp_path: Path) -> None:
    doc = plan_to_dict(small_battery_plan)
    doc["sorties"][0]["waypoints"][1]["kind"] = "hover"
    (tmp_path / "plan.json").write_text(json.dumps(doc))
    with pytest.raises(PlanFileError, match="sorties/0/waypoints/1/kind"):
        read_plan(tmp_path / "plan.json")


def test_without_jsonschema_broken_plans_still_raise_plan_file_error(small_battery_plan: Plan, tmp_path: Path,
                                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    import planner.plan_io as plan_io
    monkeypatch.setattr(plan_io, "_validator", lambda: None)
    doc = plan_to_dict(small_battery_plan)
    del doc["sorties"][0]["route_start"]
    (tmp_path / "plan.json").write_text(json.dumps(doc))
    with pytest.raises(PlanFileError, match="inconsistent plan"):
        read_plan(tmp_path / "plan.json")


def test_a_yard_swept_due_north_south_reads_back(tmp_path: Path) -> None:
    # A 40 × 60 m rectangle: its long sides run a hair off due south, whose bearing once came
    # out as 180.0 and made the planner write a plan.json that its own reader refused.
    from planner.geojson_io import parse_yard
    from planner.model import Battery
    from planner.pipeline import PlanOptions, plan_yard
    from tests.planner.fly_fixtures import small_yard_geojson

    plan = plan_yard(parse_yard(small_yard_geojson(40.0, 60.0)),
                     PlanOptions(battery=Battery(20.0, 0.25)))
    write_plan(tmp_path, plan)
    back = read_plan(tmp_path / "plan.json")
    assert 0.0 <= back.angle_deg < 180.0 and back.angle_deg == plan.angle_deg
