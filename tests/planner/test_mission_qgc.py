from __future__ import annotations

import asyncio
import json
import math
from pathlib import Path

import pytest
from pymavlink import mavutil

from planner.mission import MISSION_SEQ_OFFSET, MissionItem, seq_for_waypoint, sortie_mission_items, waypoint_for_seq
from planner.model import Plan
from planner.outputs import write_outputs
from planner.qgc import qgc_plan
from tests.conftest import free_udp_port

mav = mavutil.mavlink


def _items(plan: Plan, k: int = 0, end: str = "land") -> list[MissionItem]:
    return sortie_mission_items(plan.sorties[k], plan.yard.frame, plan.yard.dock_xy, plan.speed_m_s,
                                plan.altitude_m, end=end)  # type: ignore[arg-type]


def test_item_layout_and_seq_mapping(demo_plan: Plan) -> None:
    s = demo_plan.sorties[0]
    items = _items(demo_plan)
    assert [i.seq for i in items] == list(range(len(items)))
    assert len(items) == len(s.waypoints) + 3
    assert items[0].command == mav.MAV_CMD_NAV_TAKEOFF and items[0].z == pytest.approx(demo_plan.altitude_m)
    assert items[1].command == mav.MAV_CMD_DO_CHANGE_SPEED and items[1].param2 == demo_plan.speed_m_s
    assert items[1].frame == mav.MAV_FRAME_MISSION
    assert items[-1].command == mav.MAV_CMD_NAV_LAND and items[-1].z == 0.0
    lon, lat = demo_plan.yard.dock_lonlat
    assert (items[-1].x, items[-1].y) == (round(lat * 1e7), round(lon * 1e7)) == (items[0].x, items[0].y)
    for j, w in enumerate(s.waypoints):
        it = items[seq_for_waypoint(j)]
        assert it.command == mav.MAV_CMD_NAV_WAYPOINT and it.frame == mav.MAV_FRAME_GLOBAL_RELATIVE_ALT
        wl, wa = demo_plan.yard.frame.to_wgs84(w.x_m, w.y_m)
        assert abs(it.x - float(wa) * 1e7) <= 0.5 and abs(it.y - float(wl) * 1e7) <= 0.5
        assert waypoint_for_seq(it.seq, len(s.waypoints)) == j
    assert waypoint_for_seq(0, len(s.waypoints)) is None and waypoint_for_seq(len(items) - 1, len(s.waypoints)) is None
    assert MISSION_SEQ_OFFSET == 2


def test_rtl_ending_is_a_mission_frame_item(demo_plan: Plan) -> None:
    last = _items(demo_plan, end="rtl")[-1]
    assert last.command == mav.MAV_CMD_NAV_RETURN_TO_LAUNCH and last.frame == mav.MAV_FRAME_MISSION
    assert (last.x, last.y) == (0, 0)


def test_qgc_plan_format(demo_plan: Plan) -> None:
    items = _items(demo_plan)
    lon, lat = demo_plan.yard.dock_lonlat
    doc = json.loads(json.dumps(qgc_plan(items, lat, lon, demo_plan.speed_m_s), allow_nan=False))
    assert doc["fileType"] == "Plan" and doc["version"] == 1
    m = doc["mission"]
    assert m["version"] == 2 and m["firmwareType"] == mav.MAV_AUTOPILOT_PX4
    assert m["vehicleType"] == mav.MAV_TYPE_QUADROTOR
    assert m["plannedHomePosition"][:2] == [lat, lon]
    assert doc["geoFence"]["version"] == 2 and doc["rallyPoints"]["version"] == 2
    assert len(m["items"]) == len(items)
    for it, q in zip(items, m["items"]):
        assert q["type"] == "SimpleItem" and q["command"] == it.command and q["frame"] == it.frame
        assert q["doJumpId"] == it.seq + 1 and q["autoContinue"] is True and len(q["params"]) == 7
        if it.frame == mav.MAV_FRAME_GLOBAL_RELATIVE_ALT:
            assert round(q["params"][4] * 1e7) == it.x and round(q["params"][5] * 1e7) == it.y
            assert q["Altitude"] == it.z and q["AltitudeMode"] == 1
        if math.isnan(it.param4):
            assert q["params"][3] is None


def _same(a: MissionItem, b) -> bool:  # b: mavsdk MissionItem
    def eq(x: float, y: float) -> bool:
        return (math.isnan(x) and math.isnan(y)) or math.isclose(x, y, rel_tol=1e-6, abs_tol=1e-6)
    return (a.seq == b.seq and a.frame == b.frame and a.command == b.command and a.x == b.x and a.y == b.y
            and a.autocontinue == b.autocontinue and a.mission_type == b.mission_type
            and all(eq(getattr(a, f), getattr(b, f)) for f in ("param1", "param2", "param3", "param4", "z")))


async def test_plans_import_through_mavsdk_qgc_importer(large_plan: Plan, tmp_path: Path) -> None:
    """Every sortie-NN.plan imports through MAVSDK's own importer and yields exactly our items."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync

    write_outputs(tmp_path, large_plan)
    port = free_udp_port()
    async with Mavsdk(Configuration.create_with_component_type(ComponentType.AUTOPILOT)) as autopilot, \
            Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as gcs:
        await gcs.add_any_connection(f"udpin://127.0.0.1:{port}")
        await autopilot.add_any_connection(f"udpout://127.0.0.1:{port}")
        async with asyncio.timeout(15):
            system = await gcs.first_autopilot(timeout_s=10.0)
        assert system is not None, "the in-process autopilot did not appear"
        mission_raw = MissionRawAsync(system)
        files = sorted(tmp_path.glob("sortie-*.plan"))
        assert len(files) == len(large_plan.sorties) > 1
        for k, path in enumerate(files):
            async with asyncio.timeout(15):
                data = await mission_raw.import_qgroundcontrol_mission(str(path))
            ours = _items(large_plan, k)
            assert len(data.mission_items) == len(ours)
            assert all(_same(a, b) for a, b in zip(ours, data.mission_items))
