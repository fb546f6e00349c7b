"""`yard-sitl demo` end to end on a tiny yard: five products, two sorties with a recharge between,
every component a separate process on loopback (vehicle, camera stream, plan, fly, scan, eval)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from scanner.twin_io import read_twin
from yardcore.flight_log import read_flight_log

REPO = Path(__file__).resolve().parents[2]


def tiny_yard(path: Path) -> Path:
    """A 26 m × 18 m yard with a dock in its south-west corner."""
    lat0, lon0 = 51.4295, 6.7590
    dlat = 18.0 / 111_320.0
    dlon = 26.0 / (111_320.0 * math.cos(math.radians(lat0)))
    ring = [[lon0, lat0], [lon0 + dlon, lat0], [lon0 + dlon, lat0 + dlat], [lon0, lat0 + dlat], [lon0, lat0]]
    path.write_text(json.dumps({"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {"role": "yard", "name": "tiny test yard"},
         "geometry": {"type": "Polygon", "coordinates": [ring]}},
        {"type": "Feature", "properties": {"role": "dock"},
         "geometry": {"type": "Point", "coordinates": [lon0 + 0.05 * dlon, lat0 + 0.05 * dlat]}},
    ]}))
    return path


@pytest.mark.slow
@pytest.mark.timeout(400)
def test_demo_flies_two_sorties_and_scans_every_product(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    yard = tiny_yard(tmp_path / "tiny.geojson")
    proc = subprocess.run(
        [sys.executable, "-m", "sitl.cli", "demo", "--yard", str(yard), "--products", "5", "--battery-wh", "1.4",
         "--out", str(out), "--no-progress", "--timeout-s", "300"],
        cwd=REPO, capture_output=True, text=True, timeout=380)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "| Products | Detected |" in proc.stdout and "demo finished" in proc.stdout

    events = read_flight_log(out / "flight-log.jsonl")
    starts = [e for e in events if e["event"] == "sortie_start"]
    assert len(starts) >= 2 and any(e["event"] == "charge" for e in events)

    twin = read_twin(out / "twin.json")
    truth = {p["id"] for p in json.loads((out / "scenario.json").read_text())["products"]}
    found = {p["id"] for p in twin["products"]}
    assert found == truth
    for p in twin["products"]:  # every observation is keyed to a sortie of the flight
        assert p["waypoints"] and all(w["sortie"] in range(1, len(starts) + 1) for w in p["waypoints"])
    plan_waypoints = {w["waypoint"] for p in twin["products"] for w in p["waypoints"]} - {None}
    assert plan_waypoints, "no observation was keyed to a plan waypoint"
    assert twin["daemon"]["waypoint_basis"] == "route_index" and twin["daemon"]["latency_estimated"]
    assert twin["daemon"]["counters"]["frames_skipped_ground"] > 0

    # The daemon uploaded after each sortie and at exit; the warehouse holds every product once.
    assert "warehouse: " in proc.stdout and "/yards/demo" in proc.stdout
    import sqlalchemy as sa

    engine = sa.create_engine(f"sqlite:///{out / 'warehouse.db'}")
    with engine.connect() as conn:
        flights = conn.execute(sa.text("SELECT count(*) FROM flights")).scalar_one()
        stored = {r[0] for r in conn.execute(sa.text("SELECT product_id FROM products"))}
        area = conn.execute(sa.text("SELECT max(seen_area_m2) FROM flights")).scalar_one()
    engine.dispose()
    assert flights >= 2 and stored == truth and area and area > 100
    assert oct((out / "operator.token").stat().st_mode & 0o777) == "0o600"

    metrics = json.loads((out / "eval.json").read_text())
    assert metrics["detected"] == 5 and metrics["relations_judged"] > 0
    for name in ("plan.json", "preview.png", "eval.md", "logs/vehicle.log", "logs/scanner.log", "logs/fly.log"):
        assert (out / name).exists(), name


@pytest.mark.parametrize(("speed_m_s", "footprint_m", "max_fps", "factor"), [
    (5.0, 4.32, 8.0, 2.3),   # the demo's default camera: 8 fps allow F = 2.3
    (5.0, 4.32, 1.0, 1.0),   # never slower than real time
    (1.0, 60.0, 100.0, 50.0),  # capped
])
def test_speed_factor_keeps_the_ground_under_a_third_of_the_footprint(speed_m_s, footprint_m, max_fps, factor) -> None:
    from sitl.demo import choose_speed_factor, required_fps

    f = choose_speed_factor(speed_m_s, footprint_m, max_fps)
    assert f == pytest.approx(factor)
    fps = required_fps(f, speed_m_s, footprint_m)
    assert f * speed_m_s / fps == pytest.approx(footprint_m / 3)
    assert fps <= max(max_fps, required_fps(1.0, speed_m_s, footprint_m)) + 1e-9


def test_px4_s_own_cpu_lowers_the_speed_factor_until_the_camera_keeps_up() -> None:
    from sitl.demo import choose_speed_factor, required_fps

    share = 0.15 / 1.6  # PX4 SIH's 0.15 cores per unit of F, of 80 % of 2 cores
    f = choose_speed_factor(5.0, 4.32, 9.0, cap=5.0, vehicle_share_per_factor=share)
    assert f < choose_speed_factor(5.0, 4.32, 9.0, cap=5.0)
    # What is left of the budget beside PX4 at F still carries F's frame rate, and F + 0.1 does not.
    assert required_fps(f, 5.0, 4.32) <= 9.0 * (1 - f * share) + 1e-9
    assert required_fps(f + 0.1, 5.0, 4.32) > 9.0 * (1 - (f + 0.1) * share)


def test_bench_presets_parse_and_bad_ones_are_refused() -> None:
    from sitl.cli_demo import parse_presets
    from sitl.errors import ScenarioError

    assert parse_presets("indoor-5,outdoor-98") == [("indoor", 5), ("outdoor", 98)]
    assert len(parse_presets("all")) == 10 and len(parse_presets("outdoor")) == 5
    for bad in ("indoor-6", "bogus", ""):
        with pytest.raises(ScenarioError):
            parse_presets(bad)


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_bench_paper_runs_a_preset_end_to_end_and_records_its_sampling(tmp_path: Path) -> None:
    results = tmp_path / "paper_tables.md"
    proc = subprocess.run(
        [sys.executable, "-m", "sitl.cli", "bench-paper", "--presets", "indoor-5", "--frames-per-footprint", "3",
         "--out", str(tmp_path / "work"), "--results", str(results), "--no-progress"],
        cwd=REPO, capture_output=True, text=True, timeout=280)
    assert proc.returncode == 0, proc.stderr[-3000:]
    text = results.read_text()
    assert "`yard-sitl bench-paper --presets indoor-5 --frames-per-footprint 3`" in text
    assert "## Table 2 — indoor" in text and "## Table 3" not in text
    row = json.loads((tmp_path / "work" / "indoor-5" / "row.json").read_text())
    assert row["frames_per_footprint"] == 3 and row["metrics"]["detected"] == 5
    assert text.splitlines()[text.splitlines().index("## Table 2 — indoor") + 4].startswith("| 5 | ideal | 5 | 5 |")


def test_bench_rows_stored_before_the_sampling_option_read_as_three_frames(tmp_path: Path) -> None:
    from sitl.bench_paper import command_for, stored_rows

    (tmp_path / "outdoor-4").mkdir()
    (tmp_path / "outdoor-4" / "row.json").write_text(json.dumps(
        {"environment": "outdoor", "products": 4, "metrics": {}, "frames": 19, "wall_s": 3.0, "ms_per_frame": 14.0}))
    rows = stored_rows(tmp_path)
    assert [r.frames_per_footprint for r in rows] == [3.0]
    assert command_for(rows) == "yard-sitl bench-paper --presets outdoor-4 --frames-per-footprint 3"


def test_bench_paper_refuses_a_sampling_out_of_range() -> None:
    proc = subprocess.run([sys.executable, "-m", "sitl.cli", "bench-paper", "--frames-per-footprint", "0.5"],
                          cwd=REPO, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "--frames-per-footprint" in proc.stderr
    assert "Traceback" not in proc.stderr


@pytest.mark.parametrize(("total_s", "cores", "fps"), [(0.1, 2, 16.0), (0.125, 2, 12.8), (0.1, 1, 8.0)])
def test_sustainable_fps_spends_a_share_of_the_cores(total_s: float, cores: int, fps: float) -> None:
    from sitl.frame_budget import FrameCost, sustainable_fps

    cost = FrameCost(total_s / 2, total_s / 4, total_s / 8, total_s / 8, 3840, 2160)
    assert cost.total_s == pytest.approx(total_s)
    assert sustainable_fps(cost, cores) == pytest.approx(fps)


def test_frame_budget_measures_every_stage_on_the_planned_flight(tmp_path: Path) -> None:
    from sitl.frame_budget import measure_frame_cost

    yard = tiny_yard(tmp_path / "tiny.geojson")
    for argv in (["sitl.cli", "scenario", str(yard), "--products", "5", "-o", str(tmp_path / "scenario.json")],
                 ["planner.cli", "plan", str(yard), "-o", str(tmp_path)]):
        subprocess.run([sys.executable, "-m", *argv], cwd=REPO, check=True, capture_output=True, timeout=120)
    cost = measure_frame_cost(tmp_path / "scenario.json", tmp_path / "plan.json", "indoor", 0, frames=2)
    assert (cost.image_w_px, cost.image_h_px) == (3840, 2160)
    assert min(cost.render_s, cost.encode_s, cost.decode_s, cost.scan_s) > 0
    assert "CPU per 3840x2160 frame" in cost.describe()
