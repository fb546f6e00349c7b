"""Shared planner fixtures: the sample missions, planned once per session."""

from __future__ import annotations

from pathlib import Path

import pytest

from planner.geojson_io import load_yard
from planner.model import Plan, Yard
from planner.pipeline import PlanOptions, plan_yard

ROOT = Path(__file__).resolve().parents[2]
MISSIONS = ROOT / "missions"
BAD = ROOT / "tests" / "data" / "bad"


@pytest.fixture(scope="session")
def demo_yard() -> Yard:
    return load_yard(MISSIONS / "demo-yard.geojson")


@pytest.fixture(scope="session")
def demo_plan(demo_yard: Yard) -> Plan:
    return plan_yard(demo_yard)


@pytest.fixture(scope="session")
def large_plan() -> Plan:
    return plan_yard(load_yard(MISSIONS / "large-yard.geojson"))


@pytest.fixture(scope="session")
def small_battery_plan(demo_yard: Yard) -> Plan:
    """The demo yard on a small battery: several sorties, some cut mid-swath."""
    from planner.model import Battery
    return plan_yard(demo_yard, PlanOptions(battery=Battery(capacity_wh=8.0, reserve=0.25)))
