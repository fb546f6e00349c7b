"""The return policy: PX4's take-off, RTL and landing energy, the plan's count of the progress
made, the RTL decision, the landing reserve, and what a cut-short sortie leaves."""

from __future__ import annotations

import dataclasses
import math

import pytest

from planner.return_policy import (
    PERCENT_ONLY_MARGIN,
    Px4Profile,
    coverage_done,
    finish_energy_wh,
    flown_energy_wh,
    landing_energy_wh,
    landing_reserve,
    last_full_swath,
    new_sweep_m,
    planned_path_m,
    remainder_route,
    remaining_sortie_m,
    return_due,
    return_energy_wh,
    scaled_model,
    sortie_overhead_wh,
    split_capacity_wh,
    swath_runs,
    takeoff_energy_wh,
)
from planner.route import flyable_area
from planner.sorties import FlightProfile, route_of, split_route
from tests.planner.fly_fixtures import small_plan
from yardcore.energy import (
    EnergyModel,
    horizontal_energy_wh,
    hover_energy_wh,
    power_w,
    vertical_energy_wh,
)


def test_remainder_mid_swath_backs_off_by_the_overlap():
    plan = small_plan()
    route = plan.route
    sortie = plan.sorties[1]
    # Waypoints 1 and 2 are the two ends of one swath; the vehicle stopped halfway.
    a, b = sortie.waypoints[1], sortie.waypoints[2]
    assert a.swath == b.swath is not None
    stop = ((a.x_m + b.x_m) / 2, (a.y_m + b.y_m) / 2)
    rest = remainder_route(route, sortie, 1, stop, plan.overlap_m)
    first = rest.waypoints[0]
    assert first.swath == a.swath and first.route_index is None
    half = math.hypot(b.x_m - a.x_m, b.y_m - a.y_m) / 2
    assert math.hypot(first.x_m - a.x_m, first.y_m - a.y_m) == pytest.approx(half - plan.overlap_m)
    assert rest.waypoints[1].route_index == b.route_index
    assert rest.waypoints[-1] == route.waypoints[-1]
    # The remainder splits into sorties with the planner's own rules, heavier model included.
    sorties = split_route(rest, plan.yard.dock_xy, flyable_area(plan.yard.free_area, plan.margin_m),
                          scaled_model(plan.energy, 1.5), plan.battery.capacity_wh,
                          plan.battery.reserve, plan.speed_m_s, plan.altitude_m, plan.overlap_m)
    assert sorties and all(s.energy_wh <= plan.battery.usable_wh + 1e-9 for s in sorties)
    assert route_of(sorties).waypoints[0].xy == pytest.approx(first.xy)


def test_remainder_before_the_swath_starts_at_its_beginning():
    plan = small_plan()
    sortie = plan.sorties[1]
    # Stopped on the dock leg: nothing of the sweep was flown, the whole rest is left.
    rest = remainder_route(plan.route, sortie, 0, sortie.waypoints[0].xy, plan.overlap_m)
    r = sortie.waypoints[1].route_index
    assert rest.waypoints[0].route_index == r
    assert len(rest) == len(plan.route) - r


def test_remainder_after_the_last_sweep_point_is_empty():
    plan = small_plan()
    sortie = plan.sorties[0]
    last_sweep = max(j for j, w in enumerate(sortie.waypoints) if w.route_index is not None)
    assert remainder_route(plan.route, sortie, last_sweep, None, plan.overlap_m) is None
    assert coverage_done(sortie, last_sweep)
    assert not coverage_done(sortie, last_sweep - 1)


def test_last_full_swath():
    plan = small_plan()
    s = plan.sorties[1]
    assert last_full_swath(s, 1) is None
    assert last_full_swath(s, 2) == s.waypoints[2].swath


def test_new_sweep_counts_whole_legs_and_the_part_of_a_cut_leg_beyond_the_overlap():
    plan = small_plan()
    s = plan.sorties[1]
    wps = s.waypoints
    k = next(j for j in range(len(wps) - 1)
             if wps[j].swath is not None and wps[j].swath == wps[j + 1].swath)
    a, b = wps[k], wps[k + 1]
    leg_m = math.hypot(b.x_m - a.x_m, b.y_m - a.y_m)
    assert new_sweep_m(s, k, None, plan.overlap_m) == 0.0  # at the swath's start
    assert new_sweep_m(s, k + 1, None, plan.overlap_m) == pytest.approx(leg_m)
    mid = ((a.x_m + b.x_m) / 2, (a.y_m + b.y_m) / 2)
    assert new_sweep_m(s, k, mid, plan.overlap_m) == \
        pytest.approx(max(leg_m / 2 - plan.overlap_m, 0.0))
    near = (a.x_m + (b.x_m - a.x_m) * 0.01, a.y_m + (b.y_m - a.y_m) * 0.01)
    assert new_sweep_m(s, k, near, plan.overlap_m) == 0.0  # within the overlap: flown again


def test_return_energy_follows_px4_rtl():
    model = EnergyModel()
    px4 = Px4Profile(return_alt_m=30.0, land_speed_m_s=0.7, slow_below_m=10.0, turn_s=7.0,
                        disarm_s=6.0)
    landing_from_30 = (vertical_energy_wh(model, -20.0)
                       + power_w(model, 0.0, -0.7) * (10.0 / 0.7) / 3600.0
                       + hover_energy_wh(model, 6.0))
    assert landing_energy_wh(model, 30.0, px4) == pytest.approx(landing_from_30)
    low = return_energy_wh(model, 100.0, 7.0, 5.0, px4)
    assert low == pytest.approx(hover_energy_wh(model, 7.0) + vertical_energy_wh(model, 23.0)
                                + horizontal_energy_wh(model, 100.0, 5.0) + landing_from_30)
    high = return_energy_wh(model, 100.0, 40.0, 5.0, px4)  # above RTL_RETURN_ALT: no climb
    assert high == pytest.approx(hover_energy_wh(model, 7.0) + horizontal_energy_wh(model, 100.0, 5.0)
                                 + landing_energy_wh(model, 40.0, px4))
    assert return_energy_wh(scaled_model(model, 1.5), 100.0, 7.0, 5.0, px4) == \
        pytest.approx(1.5 * low)
    # The measured PX4 return (84 m from 6.6 m, RTL_RETURN_ALT 10 m: 47 s to the disarm) at
    # hover power costs about what 47 s of hovering does; climb, line and descent alone, half.
    measured = return_energy_wh(model, 84.0, 6.6, 5.0, dataclasses.replace(px4, return_alt_m=10.0))
    assert measured == pytest.approx(hover_energy_wh(model, 47.0), rel=0.15)
    with pytest.raises(ValueError):
        Px4Profile(land_speed_m_s=0.0)


def test_remainders_never_skip_route_waypoints_or_swath_metres():
    # Every sortie of the plan, stopped halfway along every leg: the remainder holds every
    # unreached route waypoint in order, and on a sweep leg it starts no later than the stop
    # point minus the overlap.
    plan = small_plan()
    route = plan.route
    for sortie in plan.sorties:
        wps = sortie.waypoints
        for j in range(len(wps) - 1):
            a, b = wps[j], wps[j + 1]
            stop = ((a.x_m + b.x_m) / 2, (a.y_m + b.y_m) / 2)
            rest = remainder_route(route, sortie, j, stop, plan.overlap_m)
            unreached = [w.route_index for w in wps[j + 1:] if w.route_index is not None]
            if not unreached:
                assert rest is None
                continue
            kept = [w.route_index for w in rest.waypoints if w.route_index is not None]
            assert kept == list(range(unreached[0], len(route))), (sortie.index, j)
            if a.swath is not None and a.swath == b.swath:
                start = rest.waypoints[0]
                along = math.hypot(start.x_m - a.x_m, start.y_m - a.y_m)
                half = math.hypot(b.x_m - a.x_m, b.y_m - a.y_m) / 2
                assert start.swath == a.swath
                assert along == pytest.approx(max(half - plan.overlap_m, 0.0), abs=1e-6)


@pytest.mark.parametrize("remaining, need, reserve, finish, return_, due", [
    (3.0, 1.0, 1.0, 2.5, 0.9, False),   # the RTL fits above the reserve: fly on
    (1.5, 1.0, 1.0, 2.5, 0.9, True),    # it does not, and finishing is dearer: return now
    (1.5, 1.0, 1.0, 0.55, 0.9, False),  # finishing dips 0.05 Wh (tolerance 0.1) into the reserve
    # The demo's 1.4 Wh pack on PX4: the RTL climbs to 30 m and costs 1.2 Wh, finishing the
    # sortie 0.39 Wh; returning spent the whole pack and PX4's battery failsafe took over.
    (0.686, 1.201, 0.35, 0.393, 1.15, False),
    (0.2, 1.0, 0.35, 0.9, 0.9, False),  # neither fits: the planned path home is no dearer
])
def test_return_due(remaining, need, reserve, finish, return_, due):
    assert return_due(remaining, need, reserve, finish, return_, 0.1) is due


def test_flown_energy_grows_along_the_sortie_and_ends_at_its_planned_energy():
    plan = small_plan()
    sortie = plan.sorties[0]
    profile = FlightProfile(plan.energy, plan.speed_m_s, plan.altitude_m, plan.corner_s)
    wps = sortie.waypoints
    px4 = Px4Profile()
    counts = [flown_energy_wh(sortie, k, wps[k].xy, profile, px4) for k in range(len(wps))]
    assert counts[0] == pytest.approx(takeoff_energy_wh(plan.energy, plan.altitude_m, px4))
    assert all(b >= a for a, b in zip(counts, counts[1:]))
    # Landed at the end of the path: the planner's own sortie energy with PX4's take-off and
    # landing in place of its climb and descent.
    assert counts[-1] + landing_energy_wh(plan.energy, plan.altitude_m, px4) == \
        pytest.approx(sortie.energy_wh + sortie_overhead_wh(plan.energy, plan.altitude_m, px4))
    # Half-way along a leg, between its two ends.
    k = 3
    mid = ((wps[k].x_m + wps[k + 1].x_m) / 2, (wps[k].y_m + wps[k + 1].y_m) / 2)
    assert counts[k] < flown_energy_wh(sortie, k, mid, profile, px4) < counts[k + 1] + 1e-9
    # PX4's take-off (4 s spooling up, 1.5 m/s) costs more than the planner's 3 m/s climb.
    assert takeoff_energy_wh(plan.energy, plan.altitude_m, px4) > \
        vertical_energy_wh(plan.energy, plan.altitude_m) + hover_energy_wh(plan.energy, 4.0)


def test_flown_and_finish_energy_add_up_to_the_planned_sortie_with_px4s_ends():
    # Split half-way along every leg: the way flown and the way left, corners and all, are the
    # planner's sortie with PX4's take-off and landing for its climb and descent.
    plan = small_plan()
    profile = FlightProfile(plan.energy, plan.speed_m_s, plan.altitude_m, plan.corner_s)
    px4 = Px4Profile()
    for sortie in plan.sorties:
        whole = sortie.energy_wh + sortie_overhead_wh(plan.energy, plan.altitude_m, px4)
        wps = sortie.waypoints
        for k in range(len(wps) - 1):
            mid = ((wps[k].x_m + wps[k + 1].x_m) / 2, (wps[k].y_m + wps[k + 1].y_m) / 2)
            assert flown_energy_wh(sortie, k, mid, profile, px4) + \
                finish_energy_wh(sortie, k, mid, profile, px4) == pytest.approx(whole)
    # At the end of the path only PX4's landing is left.
    last = plan.sorties[0].waypoints[-1]
    assert finish_energy_wh(plan.sorties[0], len(plan.sorties[0].waypoints) - 1, last.xy, profile,
                            px4) == pytest.approx(landing_energy_wh(plan.energy, plan.altitude_m, px4))


def test_the_landing_reserve_grows_without_an_energy_counter():
    assert landing_reserve(0.25, energy_counter=True) == 0.25
    assert landing_reserve(0.25, energy_counter=False) == pytest.approx(0.25 + PERCENT_ONLY_MARGIN)
    assert landing_reserve(0.85, energy_counter=False) == 0.9  # never more than 90 % of the pack


def test_the_split_capacity_leaves_the_reserve_after_px4s_take_off_and_landing():
    model = EnergyModel()
    px4 = Px4Profile()
    overhead = sortie_overhead_wh(model, 10.0, px4)
    cap = split_capacity_wh(20.0, model, 10.0, 0.25, px4)
    # What the splitter may plan (its usable share) plus PX4's overhead is the usable pack.
    assert cap * (1 - 0.25) + overhead == pytest.approx(20.0 * (1 - 0.25))
    assert split_capacity_wh(overhead / 2, model, 10.0, 0.25, px4) == 1e-6  # never zero or less


def test_swath_runs_and_path_lengths():
    plan = small_plan()
    runs = swath_runs(plan.route)
    sweep = [w for w in plan.route.waypoints if w.swath is not None]
    assert [w for r in runs for w in r.waypoints] == sweep
    assert all(len({w.swath for w in r.waypoints}) == 1 for r in runs)
    sortie = plan.sorties[0]
    wps = sortie.waypoints
    legs = [math.hypot(b.x_m - a.x_m, b.y_m - a.y_m) for a, b in zip(wps, wps[1:])]
    assert planned_path_m(sortie, -1) == planned_path_m(sortie, 0) == 0.0
    assert planned_path_m(sortie, len(wps) - 1) == pytest.approx(sum(legs))
    assert remaining_sortie_m(sortie, 0, wps[0].xy) == pytest.approx(sum(legs))
    assert remaining_sortie_m(sortie, len(wps) - 1, wps[-1].xy) == 0.0
