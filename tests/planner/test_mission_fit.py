"""The mission fit: de-duplication of MISSION_ITEM_REACHED, item mapping, read-back comparison,
fingerprint and MIS_DIST_1WP."""

from __future__ import annotations

import dataclasses
import math

import pytest

from planner.errors import VehicleError
from planner.mission import sortie_mission_items, waypoint_for_seq
from planner.mission_fit import (
    MAV_CMD_NAV_TAKEOFF,
    MAV_CMD_NAV_WAYPOINT,
    fit_first_waypoint,
    fresh_reached,
    map_items_to_waypoints,
    mission_fingerprint,
    mission_mismatch,
    waypoint_seq,
)
from tests.planner.fly_fixtures import small_plan


def _items(plan, k=0):
    s = plan.sorties[k]
    return sortie_mission_items(s, plan.yard.frame, plan.yard.dock_xy, plan.speed_m_s,
                                plan.altitude_m)


@pytest.mark.parametrize("last, seqs, expected", [
    (-1, [], []),
    (-1, [0, 0, 0, 1, 1, 2], [0, 1, 2]),
    (3, [3, 3, 3], []),  # PX4's once-a-second repeat of the last item
    (3, [2, 5, 4, 5, 6], [5, 6]),  # a gap (link loss) jumps; stale seqs are dropped
])
def test_fresh_reached_drops_repeats_and_stale(last, seqs, expected):
    assert fresh_reached(last, seqs) == expected


def test_items_map_to_sortie_waypoints_in_order():
    plan = small_plan()
    items = _items(plan)
    mapping = map_items_to_waypoints(items, plan.sorties[0], plan.yard.frame)
    n = len(plan.sorties[0].waypoints)
    assert mapping == [waypoint_for_seq(s, n) for s in range(len(items))]


def test_mission_mismatch():
    plan = small_plan()
    items = _items(plan)
    assert mission_mismatch(items, list(items)) is None
    # PX4 may hand back the _INT variant of a frame, and float32-rounded floats.
    echoed = [dataclasses.replace(i, frame=6 if i.frame == 3 else i.frame,
                                  z=float(f"{i.z:.6g}")) for i in items]
    assert mission_mismatch(items, echoed) is None
    moved = list(items)
    moved[4] = dataclasses.replace(moved[4], x=moved[4].x + 10)
    assert "item 4" in mission_mismatch(items, moved)
    assert "items sent" in mission_mismatch(items, items[:-1])
    assert mission_fingerprint(items) == mission_fingerprint(echoed)
    assert mission_fingerprint(items) != mission_fingerprint(moved)


def _distance_m(frame, a, b):
    ax, ay = frame.to_local(a.y / 1e7, a.x / 1e7)
    bx, by = frame.to_local(b.y / 1e7, b.x / 1e7)
    return math.hypot(float(ax) - float(bx), float(ay) - float(by))


def test_fit_first_waypoint_inserts_transits_within_mis_dist_1wp():
    plan = small_plan()
    frame = plan.yard.frame
    items = _items(plan)
    dock = plan.yard.dock_xy
    vehicle_xy = (dock[0] - 100.0, dock[1] - 30.0)
    fitted, inserted = fit_first_waypoint(items, vehicle_xy, frame, 40.0)
    assert inserted == math.ceil(math.hypot(100, 30) / 32.0) - 1
    assert [i.seq for i in fitted] == list(range(len(items) + inserted))
    takeoff = fitted[0]
    assert takeoff.command == MAV_CMD_NAV_TAKEOFF
    tx, ty = frame.to_local(takeoff.y / 1e7, takeoff.x / 1e7)
    assert math.hypot(float(tx) - vehicle_xy[0], float(ty) - vehicle_xy[1]) < 0.05
    wps = [i for i in fitted if i.command == MAV_CMD_NAV_WAYPOINT]
    assert _distance_m(frame, takeoff, wps[0]) <= 40.0
    for a, b in zip(wps[: inserted + 1], wps[1: inserted + 1]):
        assert _distance_m(frame, a, b) <= 40.0
    # The inserted items map to no plan waypoint; the plan's own still map in order.
    mapping = map_items_to_waypoints(fitted, plan.sorties[0], frame)
    assert mapping[2: 2 + inserted] == [None] * inserted
    assert [j for j in mapping if j is not None] == list(range(len(plan.sorties[0].waypoints)))


def test_fit_first_waypoint_leaves_near_missions_alone_and_refuses_far_vehicles():
    plan = small_plan()
    items = _items(plan)
    assert fit_first_waypoint(items, plan.yard.dock_xy, plan.yard.frame, 900.0) == (items, 0)
    assert fit_first_waypoint(items, (5000.0, 0.0), plan.yard.frame, None) == (items, 0)
    with pytest.raises(VehicleError, match="MIS_DIST_1WP"):
        fit_first_waypoint(items, (5000.0, 0.0), plan.yard.frame, 900.0)


def test_waypoint_seq_inverts_the_item_map():
    plan = small_plan()
    items, _ = fit_first_waypoint(_items(plan), (plan.yard.dock_xy[0] - 100.0, plan.yard.dock_xy[1]),
                                  plan.yard.frame, 40.0)
    seq_map = map_items_to_waypoints(items, plan.sorties[0], plan.yard.frame)
    for j in range(len(plan.sorties[0].waypoints)):
        assert seq_map[waypoint_seq(seq_map, j)] == j
    assert waypoint_seq(seq_map, -1) == -1  # nothing reached yet
    assert waypoint_seq(seq_map, len(plan.sorties[0].waypoints)) == -1  # not in this mission
