"""Invariants of whole plans on seeded random yards with holes (hypothesis draws the seeds)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from shapely.geometry import LineString

from planner.coverage import coverage_ratio, sweep_legs
from planner.errors import InfeasiblePlan
from planner.geojson_io import parse_yard
from planner.model import Battery, Plan, Route
from planner.pipeline import PlanOptions, plan_yard
from planner.route import PathFinder, entry_point, flyable_area, order_swaths
from planner.sorties import route_of, split_route
from planner.swaths import generate_swaths
from tests.planner.yardgen import random_yard_geojson
from yardcore.camera import readable_altitude_m
from yardcore.energy import power_w

TOL_M = 1e-3
yards = st.tuples(st.integers(0, 10_000), st.floats(5e3, 3e4), st.integers(0, 4), st.booleans(), st.booleans())
SETTINGS = settings(max_examples=25, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])


def _plan(seed: int, area: float, holes: int, convex: bool, dock: bool, battery_wh: float = 20.0) -> Plan:
    yard = parse_yard(random_yard_geojson(seed, area, holes, convex, gap_m=20.0, dock=dock))
    return plan_yard(yard, PlanOptions(battery=Battery(battery_wh, 0.25)))


def integrate_energy_wh(xy: np.ndarray, plan: Plan, dt_s: float = 0.05) -> float:
    """Step-by-step integration of `power_w`, the way the simulator's battery does it."""
    m, v, alt = plan.energy, plan.speed_m_s, plan.altitude_m
    e_j = 0.0
    for rate, height in ((m.climb_rate_m_s, alt), (-m.descent_rate_m_s, alt)):
        t_end = height / abs(rate)
        steps = int(t_end / dt_s)
        e_j += power_w(m, 0.0, rate) * (steps * dt_s + (t_end - steps * dt_s))
    length = float(np.hypot(*np.diff(xy, axis=0).T).sum())
    t, t_end = 0.0, length / v
    while t < t_end:
        h = min(dt_s, t_end - t)
        e_j += power_w(m, v) * h
        t += h
    from planner.sorties import corner_count
    e_j += corner_count(xy) * power_w(m, 0.0) * plan.corner_s
    return e_j / 3600.0


@SETTINGS
@given(yards)
def test_plans_cover_stay_inside_and_fit_the_battery(params) -> None:
    plan = _plan(*params)
    yard = plan.yard
    fly = flyable_area(yard.free_area, plan.margin_m)
    fw, fh = plan.footprint_m
    # Coverage ≥ 99.5 %, recomputed from the sorties' own sweep legs.
    legs = np.concatenate([sweep_legs(Route(s.waypoints)) for s in plan.sorties])
    assert coverage_ratio(legs, yard.free_area, fw, fh) >= 0.995
    assert plan.coverage_ratio >= 0.995
    usable = plan.battery.usable_wh
    inside = fly.buffer(TOL_M)
    near_dock = yard.free_area.buffer(0.5 + TOL_M)
    obstacles = shapely.union_all(yard.obstacles) if yard.obstacles else None
    for s in plan.sorties:
        xy = s.xy
        assert s.waypoints[0].xy == yard.dock_xy and s.waypoints[-1].xy == yard.dock_xy
        # Nothing outside the yard; nothing across an obstacle; only the dock hop leaves the flyable area.
        path = LineString(xy)
        assert near_dock.covers(path)
        if obstacles is not None:
            assert path.intersection(obstacles).length < TOL_M
        for a, b in zip(xy[1:-2], xy[2:-1]):
            assert inside.covers(LineString([a, b]) if tuple(a) != tuple(b) else shapely.Point(a))
        # Within the energy budget, and the estimate matches a step-by-step integration.
        assert s.energy_wh <= usable + 1e-9
        assert integrate_energy_wh(xy, plan) == pytest.approx(s.energy_wh, rel=2e-3)
        assert s.length_m == pytest.approx(float(np.hypot(*np.diff(xy, axis=0).T).sum()))
    # The plan's route is the sorties' route parts, in order.
    assert route_of(plan.sorties).waypoints == plan.route.waypoints
    assert [s.route_start for s in plan.sorties] == [0] + [s.route_stop for s in plan.sorties[:-1]]


def _intervals(route: Route, swath_dirs: dict[int, tuple[np.ndarray, np.ndarray]]) -> dict[int, list[tuple[float, float]]]:
    out: dict[int, list[tuple[float, float]]] = {}
    xy = route.xy
    for i in range(len(route) - 1):
        if route.is_sweep_leg(i):
            sid = route.waypoints[i].swath
            a, d = swath_dirs[sid]
            t0, t1 = sorted(((xy[i] - a) @ d, (xy[i + 1] - a) @ d))
            out.setdefault(sid, []).append((t0, t1))
    return out


def _merged(iv: list[tuple[float, float]]) -> list[tuple[float, float]]:
    out: list[list[float]] = []
    for a, b in sorted(iv):
        if out and a <= out[-1][1] + 1e-6:
            out[-1][1] = max(out[-1][1], b)
        else:
            out.append([a, b])
    return [(round(a, 4), round(b, 4)) for a, b in out]


@SETTINGS
@given(yards, st.floats(4.0, 30.0))
def test_concatenated_sorties_fly_exactly_the_full_route(params, battery_wh: float) -> None:
    seed, area, holes, convex, dock = params
    yard = parse_yard(random_yard_geojson(seed, area, holes, convex, gap_m=20.0, dock=dock))
    opts = PlanOptions()
    alt = readable_altitude_m(opts.camera, 0.2, 25, 1.5)
    fw, _ = opts.camera.footprint_m(alt)
    fly = flyable_area(yard.free_area, 1.0)
    finder = PathFinder(fly)
    swaths = generate_swaths(fly, 33.0, 0.7 * fw, 3.0)
    route = order_swaths(swaths, entry_point(fly, yard.dock_xy), finder)
    try:
        sorties = split_route(route, yard.dock_xy, fly, opts.energy, battery_wh, 0.25, 5.0, alt, 2.0, finder=finder)
    except InfeasiblePlan:  # a small pack may not reach the far end of a big yard
        assert battery_wh < 12.0
        return
    dirs = {s.index: (np.array(s.a_xy), (np.array(s.b_xy) - s.a_xy) / s.length_m) for s in swaths}
    want = {k: _merged(v) for k, v in _intervals(route, dirs).items()}
    got = {k: _merged(v) for k, v in _intervals(Route(tuple(w for s in sorties for w in s.waypoints)), dirs).items()}
    assert got == want
    assert all(s.energy_wh <= battery_wh * 0.75 + 1e-9 for s in sorties)
    # Every route waypoint appears in order, with cut/resume points the only additions.
    flown = [w.xy for w in route_of(sorties).waypoints if w.kind == "sweep"]
    orig = [w.xy for w in route.waypoints if w.kind == "sweep"]
    it = iter(flown)
    assert all(any(math.dist(p, q) < 1e-6 for q in it) for p in orig)
