from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from planner.cli import build_parser, exit_code, main
from planner.errors import (
    InfeasiblePlan,
    ParameterError,
    PlanFileError,
    PlannerError,
    UploadRejected,
    VehicleError,
    VehicleUnreachable,
    YardError,
)
from planner.plan_io import read_plan
from tests.planner.conftest import BAD, MISSIONS


def test_error_hierarchy_and_exit_codes() -> None:
    for cls in (YardError, InfeasiblePlan, VehicleError, PlanFileError, ParameterError):
        assert issubclass(cls, PlannerError)
    assert issubclass(VehicleUnreachable, VehicleError) and issubclass(UploadRejected, VehicleError)
    assert [exit_code(e("x")) for e in (YardError, InfeasiblePlan, ParameterError, PlanFileError)] == [2, 2, 2, 2]
    assert exit_code(VehicleUnreachable("x")) == 3
    assert exit_code(UploadRejected("x")) == 1 and exit_code(PlannerError("x")) == 1


def test_plan_writes_all_outputs_and_prints_the_summary(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "demo"
    assert main(["plan", str(MISSIONS / "demo-yard.geojson"), "-o", str(out)]) == 0
    text = capsys.readouterr().out
    for word in ("altitude", "spacing", "angle", "swaths", "sorties", "length", "flight time", "coverage"):
        assert word in text
    assert {p.name for p in out.iterdir()} == {"plan.json", "sortie-01.plan", "path.geojson", "preview.png"}
    assert (out / "preview.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    path = json.loads((out / "path.geojson").read_text())
    lines = [f for f in path["features"] if f["geometry"]["type"] == "LineString"]
    assert [f["properties"]["sortie"] for f in lines] == [1]
    roles = [f["properties"].get("role") for f in path["features"]]
    assert roles.count("yard") == 1 and roles.count("dock") == 1 and roles.count("no-fly") == 1
    assert read_plan(out).coverage_ratio >= 0.995


def test_every_option_is_honoured(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "o"
    rc = main(["plan", str(MISSIONS / "l-yard.geojson"), "-o", str(out), "--altitude-m", "9", "--angle-deg", "30",
               "--tag-size-m", "0.3", "--tag-modules", "29", "--tag-height-m", "1.0", "--hfov-deg", "60",
               "--side-overlap", "0.4", "--battery-wh", "40", "--reserve", "0.3", "--speed-m-s", "4",
               "--hover-w", "120", "--overlap-m", "3", "--margin-m", "1.5", "--corner-s", "0.5"])
    assert rc == 0
    plan = read_plan(out)
    assert plan.altitude_m == 9 and plan.angle_deg == 30 and plan.tag.size_m == 0.3 and plan.tag.modules == 29
    assert plan.camera.hfov_deg == 60 and plan.battery.capacity_wh == 40 and plan.battery.reserve == 0.3
    assert plan.speed_m_s == 4 and plan.energy.hover_w == 120 and plan.overlap_m == 3 and plan.margin_m == 1.5
    assert plan.corner_s == 0.5
    assert plan.spacing_m == pytest.approx(plan.camera.footprint_m(9 - 1.0)[0] * 0.6)
    assert "no dock given" in capsys.readouterr().err


def test_forced_altitude_above_readable_warns(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["plan", str(MISSIONS / "hall.geojson"), "-o", str(tmp_path), "--altitude-m", "12"]) == 0
    err = capsys.readouterr().err
    assert "unreadable" in err and "px per module" in err


@pytest.mark.parametrize("name", sorted(p.name for p in BAD.iterdir() if p.suffix in (".json", ".geojson")))
def test_bad_inputs_exit_2_with_one_line(name: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["plan", str(BAD / name), "-o", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("yard-plan: error: ")
    assert not (tmp_path / "o").exists()


def test_infeasible_battery_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["plan", str(MISSIONS / "demo-yard.geojson"), "-o", str(tmp_path), "--battery-wh", "0.5"]) == 2
    assert "cannot fit even one swath" in capsys.readouterr().err


@pytest.mark.parametrize("args", [["--speed-m-s", "-1"], ["--reserve", "1.5"], ["--hfov-deg", "400"],
                                  ["--side-overlap", "1"]])
def test_out_of_range_options_exit_2(args: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["plan", str(MISSIONS / "hall.geojson"), "-o", str(tmp_path), *args]) == 2
    assert capsys.readouterr().err.startswith("yard-plan: error: ")


def test_console_script_runs_without_traceback(tmp_path: Path) -> None:
    exe = Path(sys.executable).with_name("yard-plan")
    r = subprocess.run([str(exe), "plan", str(BAD / "not-json.geojson"), "-o", str(tmp_path)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "Traceback" not in r.stderr and r.stderr.count("\n") == 1


def test_parser_has_room_for_more_subcommands() -> None:
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    assert "plan" in sub.choices  # type: ignore[union-attr]


def test_fly_listens_on_loopback_unless_told_otherwise() -> None:
    args = build_parser().parse_args(["fly", "out/plan"])
    assert args.connect == "udpin://127.0.0.1:14540"
    args = build_parser().parse_args(["fly", "out/plan", "--connect", "udpin://0.0.0.0:14540"])
    assert args.connect == "udpin://0.0.0.0:14540"
