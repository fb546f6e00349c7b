"""`yard-sitl forklift`: the next day's twin (what the warehouse makes of it: tests/warehouse)."""

from __future__ import annotations

import pytest

from scanner.twin_io import validate_twin
from sitl.errors import ScenarioError
from sitl.forklift import next_day
from tests.warehouse.twins import Flight, grid_positions, make_twin
from yardcore.geodesy import latlon_to_offset


def test_next_day_moves_removes_and_shifts_time() -> None:
    twin = make_twin(Flight(grid_positions(12)))
    out = next_day(twin, moved=3, removed=2, distance_m=5.0, days=2.0, seed=4)
    validate_twin(out)
    f = out["forklift"]
    assert len(f["moved"]) == 3 and len(f["removed"]) == 2 and not set(f["moved"]) & set(f["removed"])
    before = {p["id"]: p for p in twin["products"]}
    after = {p["id"]: p for p in out["products"]}
    assert set(after) == set(before) - set(f["removed"])
    for pid, p in after.items():
        e, n = latlon_to_offset(before[pid]["position"]["lat"], before[pid]["position"]["lon"],
                                p["position"]["lat"], p["position"]["lon"])
        assert (e, n) == pytest.approx((0.0, 5.0 if pid in f["moved"] else 0.0), abs=1e-6)
        assert p["last_seen"]["t_s"] == before[pid]["last_seen"]["t_s"] + 2 * 86400
    assert all(r["from"] in after and r["to"] in after for r in out["relations"])
    assert out["generated_at"] > twin["generated_at"]
    assert next_day(twin, seed=4) == next_day(twin, seed=4)  # seeded
    with pytest.raises(ScenarioError):
        next_day(twin, moved=10, removed=5)
