"""A real twin, then the same yard a day later after a forklift (`yard-sitl forklift`): the
warehouse reports exactly the moved and the removed stacks, on SQLite and on PostgreSQL."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tests.warehouse.twins import Flight, grid_positions, make_twin

REPO = Path(__file__).resolve().parents[2]


def test_the_warehouse_reports_what_the_forklift_did(client, wh, tmp_path: Path) -> None:
    twin = make_twin(Flight(grid_positions(30)))
    path = tmp_path / "twin.json"
    path.write_text(json.dumps(twin))
    r = subprocess.run([sys.executable, "-m", "sitl.cli", "forklift", str(path), "-o", str(tmp_path / "next.json"),
                        "--moved", "3", "--removed", "2"], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    nxt = json.loads((tmp_path / "next.json").read_text())
    headers = {**wh.auth("drone"), "Content-Type": "application/json"}
    client.post(f"/api/v1/yards/{wh.yard_id}/twins", content=json.dumps(twin), headers=headers)
    flight = client.post(f"/api/v1/yards/{wh.yard_id}/twins", content=json.dumps(nxt), headers=headers).json()
    changes = client.get(f"/api/v1/yards/{wh.yard_id}/flights/{flight['flight_id']}/changes",
                         params={"limit": 1000}, headers=wh.auth()).json()["items"]
    kinds = {k: sorted(c["product_id"] for c in changes if c["kind"] == k) for k in ("moved", "missing", "appeared")}
    assert kinds == {"moved": nxt["forklift"]["moved"], "missing": nxt["forklift"]["removed"], "appeared": []}
    assert all(c["distance_m"] == pytest.approx(4.0, abs=0.01) for c in changes if c["kind"] == "moved")
