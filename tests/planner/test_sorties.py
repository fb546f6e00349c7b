from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.geometry import box

from planner.errors import InfeasiblePlan, ParameterError
from planner.model import Route, Sortie, Waypoint
from planner.route import PathFinder, order_swaths
from planner.sorties import FlightProfile, corner_count, plan_sorties, route_of, sortie_energy_wh, split_route
from planner.swaths import generate_swaths
from yardcore.energy import EnergyModel, horizontal_energy_wh, hover_energy_wh, vertical_energy_wh

AREA = box(0, 0, 200, 60)
DOCK = (0.0, 0.0)
E = EnergyModel()


def _route() -> Route:
    sw = generate_swaths(AREA, 90.0, 6.0, 3.0)
    return order_swaths(sw, DOCK, PathFinder(AREA))


def _split(route: Route, battery_wh: float, overlap_m: float = 2.0):
    return split_route(route, DOCK, AREA, E, battery_wh, 0.25, 5.0, 7.0, overlap_m)


def test_energy_formula_is_built_on_the_shared_model() -> None:
    xy = np.array([[0, 0], [100, 0], [100, 10], [0, 10]], dtype=float)
    p = FlightProfile(E, 5.0, 7.0, corner_s=1.0)
    want = (vertical_energy_wh(E, 7.0) + horizontal_energy_wh(E, 210.0, 5.0) + 2 * hover_energy_wh(E, 1.0)
            + vertical_energy_wh(E, -7.0))
    assert sortie_energy_wh(xy, p) == pytest.approx(want)
    assert corner_count(np.array([[0, 0], [5, 0], [10, 0], [10, 5]])) == 1  # collinear points are no corners


def test_a_big_battery_flies_one_sortie_of_the_whole_route() -> None:
    route = _route()
    (s,) = _split(route, 1000.0)
    assert [w.xy for w in s.waypoints[1:-1]] == [w.xy for w in route.waypoints]
    assert s.waypoints[0].xy == DOCK == s.waypoints[-1].xy


def test_sorties_are_cut_at_swath_ends_and_fit_the_budget() -> None:
    route = _route()
    sorties = _split(route, 12.0)
    assert len(sorties) > 1
    for s in sorties:
        assert s.energy_wh <= 12.0 * 0.75 + 1e-9
        core = [w for w in s.waypoints if w.route_index is not None]
        # Starts and ends at a swath end: both ends of each swath are in the same sortie.
        swaths = [w.swath for w in core if w.swath is not None]
        assert all(swaths.count(k) == 2 for k in set(swaths))
    # Each sortie takes as much as fits: adding the next swath would break the budget.
    for s, nxt in zip(sorties, sorties[1:]):
        core = [w for w in s.waypoints if w.route_index is not None]
        following = [w for w in nxt.waypoints if w.route_index is not None][:2]
        longer = split_route(Route(tuple(core + following)), DOCK, AREA, E, 12.0, 0.25, 5.0, 7.0, 2.0)
        assert len(longer) >= 2


def test_long_swaths_are_cut_mid_way_and_resume_with_overlap() -> None:
    # 300 m lanes with the dock under their middle: a 5 Wh pack (~500 m of range) cannot fly
    # a whole lane and come back, but reaches every point.
    area = box(-150, 0, 150, 20)
    finder = PathFinder(area)
    route = order_swaths(generate_swaths(area, 90.0, 6.0, 3.0), DOCK, finder)
    sorties = split_route(route, DOCK, area, E, 5.0, 0.25, 5.0, 7.0, 2.0, finder=finder)
    first, second = sorties[0], sorties[1]
    cut = [w for w in first.waypoints if w.route_index is not None][-1]
    resume = [w for w in second.waypoints if w.route_index is not None][0]
    assert cut.swath == resume.swath == route.waypoints[0].swath
    assert math.dist(cut.xy, resume.xy) == pytest.approx(2.0, abs=1e-6)
    assert -150 < cut.x_m < 150 and abs(cut.y_m - route.waypoints[0].y_m) < 1e-9
    assert all(s.energy_wh <= 5.0 * 0.75 + 1e-9 for s in sorties)
    # The cut is as late as the budget allows (within the bisection's resolution).
    assert first.energy_wh == pytest.approx(5.0 * 0.75, rel=1e-3)


def test_remainder_starting_mid_swath_is_replanned() -> None:
    route = _route()
    # The vehicle returned early 40 m into the leg towards waypoint 3.
    a, b = route.waypoints[2].xy, route.waypoints[3].xy
    stop = (a[0] + 40.0 * np.sign(b[0] - a[0]), a[1])
    rest = route.tail(3, stop)
    assert rest.waypoints[0].swath == route.waypoints[3].swath and rest.waypoints[0].kind == "sweep"
    sorties = _split(rest, 20.0)
    first = [w for w in sorties[0].waypoints if w.route_index is not None]
    assert first[0].xy == pytest.approx(stop) and first[1].xy == pytest.approx(b)
    assert route_of(sorties).waypoints[-1].xy == route.waypoints[-1].xy


def test_unreachable_sweep_is_infeasible_with_a_clear_message() -> None:
    with pytest.raises(InfeasiblePlan, match="cannot fit even one swath"):
        _split(_route(), 0.4)


@pytest.mark.parametrize("kw", [{"battery_wh": 0.0}, {"reserve": 1.0}, {"speed_m_s": 0.0}, {"overlap_m": -1.0}])
def test_bad_parameters_are_refused(kw: dict[str, float]) -> None:
    args = {"battery_wh": 50.0, "reserve": 0.25, "speed_m_s": 5.0, "altitude_m": 7.0, "overlap_m": 2.0} | kw
    with pytest.raises(ParameterError):
        split_route(_route(), DOCK, AREA, E, **args)


def test_transits_between_sorties_are_dropped_but_inner_ones_kept() -> None:
    hole = box(0, 0, 200, 60).difference(box(80, 15, 120, 45))
    sw = generate_swaths(hole, 90.0, 6.0, 3.0)
    finder = PathFinder(hole)
    route = order_swaths(sw, DOCK, finder)
    sorties = split_route(route, DOCK, hole, E, 1000.0, 0.25, 5.0, 7.0, 2.0, finder=finder)
    assert len(sorties) == 1
    inner = [w for w in sorties[0].waypoints if w.route_index is not None and w.kind == "transit"]
    assert inner == [Waypoint(w.x_m, w.y_m, w.kind, w.swath, w.route_index) for w in route.waypoints if w.kind == "transit"]


def _covered(sorties, swaths) -> dict[int, list[tuple[float, float]]]:
    dirs = {s.index: (np.array(s.a_xy), (np.array(s.b_xy) - s.a_xy) / s.length_m) for s in swaths}
    out: dict[int, list[tuple[float, float]]] = {}
    for s in sorties:
        r = Route(s.waypoints)
        for i in range(len(r) - 1):
            if r.is_sweep_leg(i):
                a, d = dirs[r.waypoints[i].swath]
                t = sorted(((np.array(r.waypoints[i].xy) - a) @ d, (np.array(r.waypoints[i + 1].xy) - a) @ d))
                out.setdefault(r.waypoints[i].swath, []).append(tuple(t))
    merged = {}
    for k, iv in out.items():
        iv.sort()
        m = [list(iv[0])]
        for a, b in iv[1:]:
            if a <= m[-1][1] + 1e-6:
                m[-1][1] = max(m[-1][1], b)
            else:
                m.append([a, b])
        merged[k] = [(round(a, 6), round(b, 6)) for a, b in m]
    return merged


@pytest.mark.parametrize("battery_wh", [5.0, 12.0, 1000.0])
def test_plan_sorties_flies_every_swath_once_within_budget(battery_wh: float) -> None:
    area = box(-150, 0, 150, 40)
    swaths = generate_swaths(area, 90.0, 6.0, 3.0)
    sorties = plan_sorties(swaths, DOCK, area, E, battery_wh, 0.25, 5.0, 7.0, 2.0)
    assert all(s.energy_wh <= battery_wh * 0.75 + 1e-9 for s in sorties)
    assert _covered(sorties, swaths) == {s.index: [(0.0, round(s.length_m, 6))] for s in swaths}
    assert (len(sorties) == 1) == (battery_wh == 1000.0)


def test_each_sortie_starts_at_the_unflown_end_nearest_the_dock() -> None:
    swaths = generate_swaths(AREA, 90.0, 6.0, 3.0)
    sorties = plan_sorties(swaths, DOCK, AREA, E, 12.0, 0.25, 5.0, 7.0, 2.0)
    assert len(sorties) > 2
    flown: set[int] = set()
    for s in sorties:
        first = next(w for w in s.waypoints if w.route_index is not None)
        unflown = [sw for sw in swaths if sw.index not in flown]
        nearest = min(math.dist(DOCK, xy) for sw in unflown for xy in (sw.a_xy, sw.b_xy))
        assert math.dist(DOCK, first.xy) == pytest.approx(nearest)
        flown |= {w.swath for w in s.waypoints if w.swath is not None}


@settings(max_examples=25, deadline=None, derandomize=True)
@given(st.integers(1, 10_000), st.floats(0.05, 0.95), st.floats(3.0, 40.0))
def test_any_remainder_replans_exactly_the_unflown_part(pick: int, frac: float, battery_wh: float) -> None:
    hole = box(-150, 0, 150, 60).difference(box(-30, 15, 30, 45))
    finder = PathFinder(hole)
    swaths = generate_swaths(hole, 90.0, 6.0, 3.0)
    route = order_swaths(swaths, DOCK, finder)
    legs = [i for i in range(len(route) - 1) if route.is_sweep_leg(i)]
    i = legs[pick % len(legs)]
    a, b = np.array(route.waypoints[i].xy), np.array(route.waypoints[i + 1].xy)
    stop = tuple(a + frac * (b - a))
    rest = route.tail(i + 1, stop)
    try:
        sorties = split_route(rest, DOCK, hole, E, battery_wh, 0.25, 5.0, 7.0, 2.0, finder=finder)
    except InfeasiblePlan:
        assert battery_wh < 6.0  # only a tiny pack may fail to reach the far corners
        return
    assert all(s.energy_wh <= battery_wh * 0.75 + 1e-9 for s in sorties)
    want = _covered([Sortie(0, rest.waypoints, 0, len(rest), 0.0, 0.0, 0.0)], swaths)
    assert _covered(sorties, swaths) == want
