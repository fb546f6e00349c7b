"""`yard-sitl demo --px4` on a tiny yard: PX4 SIH is the vehicle; the camera stream and the scanner
daemon follow PX4's own telemetry and mission progress, and the twin is scored as in the
simulated demo. Every process runs in one loopback-only network namespace."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from scanner.twin_io import read_twin
from tests.integration.test_demo import REPO, tiny_yard
from tests.px4.conftest import PX4_BIN
from yardcore.flight_log import read_flight_log


@pytest.mark.timeout(900)
def test_demo_on_px4_flies_two_sorties_and_scans_every_product(tmp_path):
    out = tmp_path / "demo"
    yard = tiny_yard(tmp_path / "tiny.geojson")
    proc = subprocess.run(
        [sys.executable, "-m", "sitl.cli", "demo", "--px4", str(PX4_BIN), "--yard", str(yard),
         "--products", "5", "--battery-wh", "1.4", "--out", str(out), "--no-progress",
         "--no-serve", "--timeout-s", "600"],
        cwd=REPO, capture_output=True, text=True, timeout=850)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "on PX4 SITL (SIH)" in proc.stdout and "| Products | Detected |" in proc.stdout
    print(proc.stdout)

    starts = [e for e in read_flight_log(out / "flight-log.jsonl") if e["event"] == "sortie_start"]
    assert len(starts) >= 2
    log = (out / "px4" / "px4.log").read_text(errors="replace")
    assert "Startup script returned successfully" in log

    twin = read_twin(out / "twin.json")
    truth = {p["id"] for p in json.loads((out / "scenario.json").read_text())["products"]}
    assert {p["id"] for p in twin["products"]} == truth
    for p in twin["products"]:  # keyed to PX4's mission progress
        assert p["waypoints"] and all(w["sortie"] in range(1, len(starts) + 1)
                                      for w in p["waypoints"])
    metrics = json.loads((out / "eval.json").read_text())
    assert metrics["detected"] == 5 and metrics["relations_judged"] > 0
