"""The simulated vehicle over loopback UDP, driven by real MAVSDK 4 clients and a pymavlink listener."""

from __future__ import annotations

import asyncio
import json
import math
import time
from typing import Any

import pytest
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.mission import MissionAsync
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.autopilot import Autopilot
from mavsdk.plugins.action import ActionError
from mavsdk.plugins.mission import MissionItem as SdkMissionItem
from mavsdk.plugins.mission import MissionPlan
from mavsdk.plugins.mission_raw import MissionItem as RawItem
from mavsdk.plugins.mission_raw import MissionRawError
from mavsdk.plugins.telemetry import FlightMode, LandedState
from mavsdk.vehicle import Vehicle
from pymavlink.dialects.v20 import common as mavlink

from sitl.vehicle import Px4Mode
from sitl.vehicle.px4 import MissionItem
from tests.sitl.conftest import HOME, local_to_deg_e7, poll, square_mission, waypoint

pytestmark = pytest.mark.timeout(60)


def raw(items: list[MissionItem]) -> list[RawItem]:
    return [RawItem(i.seq, i.frame, i.command, i.current, i.autocontinue, i.param1, i.param2, i.param3, i.param4,
                    i.x, i.y, i.z, i.mission_type) for i in items]


async def ready(lb: Any) -> None:
    await lb.vehicle.wait_until(lambda s: s.ready, timeout_s=10)


async def wait_disarmed_on_ground(tel: TelemetryAsync, timeout_s: float) -> None:
    await poll(tel.armed, lambda armed: not armed, timeout_s)
    await poll(tel.landed_state, lambda s: s == LandedState.ON_GROUND, 5)


async def test_identity_modes_and_params(start_vehicle: Any, connect: Any) -> None:
    lb = await start_vehicle()
    system = await connect(lb.api_url)
    async with asyncio.timeout(5):
        assert await system.autopilot_type() == Autopilot.PX4
        assert await system.vehicle_type() == Vehicle.MULTICOPTER
    await ready(lb)
    tel = TelemetryAsync(system)
    assert await poll(tel.flight_mode, lambda m: m != FlightMode.UNKNOWN, 5) == FlightMode.HOLD  # PX4 boots in Hold
    param = ParamAsync(system)
    async with asyncio.timeout(10):
        assert await param.get_param_float("MIS_DIST_1WP") == 900.0
        assert await param.get_param_float("MIS_TAKEOFF_ALT") == 2.5
        assert await param.get_param_float("RTL_RETURN_ALT") == 30.0
        assert await param.get_param_int("COM_LOW_BAT_ACT") == 3
        action = ActionAsync(system)
        await action.set_takeoff_altitude(4.0)
        assert await action.get_takeoff_altitude() == 4.0
        assert lb.vehicle.core.params["MIS_TAKEOFF_ALT"] == 4.0
        assert await action.get_return_to_launch_altitude() == 30.0
    health = await poll(tel.health, lambda h: h.is_armable, 5)
    assert health.is_global_position_ok and health.is_home_position_ok
    home = await poll(tel.home, lambda h: not math.isnan(h.latitude_deg), 5)
    assert home.latitude_deg == pytest.approx(HOME[0], abs=1e-6)


async def test_arming_during_warm_up_is_rejected(start_vehicle: Any, connect: Any) -> None:
    lb = await start_vehicle(speed_factor=10.0, warmup_s=40.0)
    system = await connect(lb.api_url)
    action, tel = ActionAsync(system), TelemetryAsync(system)
    assert lb.vehicle.sim_time_s < 30.0
    async with asyncio.timeout(10):
        with pytest.raises(ActionError):
            await action.arm()
    async with asyncio.timeout(5):
        assert not (await tel.health()).is_armable
    assert not lb.vehicle.state.armed and not lb.vehicle.state.home_set
    await lb.vehicle.wait_until(lambda s: s.ready, timeout_s=10)
    await poll(tel.health, lambda h: h.is_armable, 5)
    async with asyncio.timeout(10):
        await action.arm()
    await poll(tel.armed, bool, 5)


async def test_mission_raw_flies_to_completion_then_rtl_lands_and_disarms(start_vehicle: Any, connect: Any) -> None:
    lb = await start_vehicle()
    system = await connect(lb.api_url)
    await ready(lb)
    mission, action, tel = MissionRawAsync(system), ActionAsync(system), TelemetryAsync(system)
    items = raw(square_mission(side_m=30.0, alt_m=8.0))
    async with asyncio.timeout(20):
        await mission.upload_mission(items)
        downloaded = await mission.download_mission()
        assert [(i.command, i.x, i.y) for i in downloaded] == [(i.command, i.x, i.y) for i in items]
        await poll(tel.health, lambda h: h.is_armable, 5)
        await action.arm()
        await mission.start_mission()
        progress = []
        async for p in mission.subscribe_mission_progress():
            progress.append((p.current, p.total))
            if p.current == p.total == 4:
                break
    currents = [c for c, _ in progress]
    assert currents == sorted(currents) and {1, 2, 3, 4} <= set(currents)
    async with asyncio.timeout(5):
        assert await mission.is_mission_finished()
    await poll(tel.flight_mode, lambda m: m == FlightMode.RETURN_TO_LAUNCH, 10)
    await poll(tel.landed_state, lambda s: s == LandedState.LANDING, 20)
    await wait_disarmed_on_ground(tel, 20)
    state = lb.vehicle.state
    assert math.hypot(state.east_m, state.north_m) < 1.0
    # disarmed, PX4 goes back to the last mode the user chose that allows arming
    await poll(tel.flight_mode, lambda m: m == FlightMode.MISSION, 5)


async def test_mission_plugin_upload_hold_at_end_then_return_to_launch(start_vehicle: Any, connect: Any) -> None:
    lb = await start_vehicle()
    system = await connect(lb.api_url)
    await ready(lb)
    mission, action, tel = MissionAsync(system), ActionAsync(system), TelemetryAsync(system)
    points = [(0.0, 25.0), (25.0, 25.0), (25.0, 0.0)]
    plan = []
    for east, north in points:
        x, y = local_to_deg_e7(east, north)
        plan.append(SdkMissionItem(latitude_deg=x * 1e-7, longitude_deg=y * 1e-7, relative_altitude_m=6.0,
                                   speed_m_s=7.0, is_fly_through=True, acceptance_radius_m=2.0))
    async with asyncio.timeout(20):
        await mission.upload_mission(MissionPlan(plan))
        await poll(tel.health, lambda h: h.is_armable, 5)
        await action.arm()
        await mission.start_mission()
        await poll(mission.is_mission_finished, bool, 15)
    async with asyncio.timeout(5):
        progress = await mission.mission_progress()
    assert progress.current == progress.total == 3
    await asyncio.sleep(0.2)  # 10 simulated seconds: it holds at the last waypoint
    state = lb.vehicle.state
    assert state.mode is Px4Mode.AUTO_MISSION and not state.landed
    assert math.hypot(state.east_m - 25.0, state.north_m) < 3.0 and state.ground_speed_m_s < 0.2
    async with asyncio.timeout(10):
        await action.return_to_launch()
    await poll(tel.flight_mode, lambda m: m == FlightMode.RETURN_TO_LAUNCH, 5)
    await wait_disarmed_on_ground(tel, 30)


async def test_unsupported_items_are_rejected_at_upload_and_the_old_mission_stays(
        start_vehicle: Any, connect: Any) -> None:
    lb = await start_vehicle()
    system = await connect(lb.api_url)
    mission = MissionRawAsync(system)
    good = raw(square_mission())
    async with asyncio.timeout(20):
        await mission.upload_mission(good)
        bad_cases = [
            dict(command=mavlink.MAV_CMD_DO_JUMP, frame=mavlink.MAV_FRAME_MISSION),
            dict(frame=mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT),
            dict(command=mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, frame=mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT),
        ]
        for case in bad_cases:
            item = raw([waypoint(1, 5.0, 5.0, 10.0)])[0]
            for key, value in case.items():
                setattr(item, key, value)
            with pytest.raises(MissionRawError):
                await mission.upload_mission([good[0], item])
        kept = await mission.download_mission()
    assert [(i.command, i.x) for i in kept] == [(i.command, i.x) for i in good]
    assert len(lb.vehicle.core.mission) == 4


async def test_far_first_waypoint_uploads_but_start_and_arm_are_refused(start_vehicle: Any, connect: Any,
                                                                          listen: Any) -> None:
    lb = await start_vehicle()
    system = await connect(lb.api_url)
    gcs = await listen(lb.listener_port)
    await ready(lb)
    mission, tel = MissionRawAsync(system), TelemetryAsync(system)
    far = raw([waypoint(0, 0.0, 950.0, 10.0), waypoint(1, 10.0, 950.0, 10.0)])
    async with asyncio.timeout(20):
        await mission.upload_mission(far)  # accepted, as PX4 does
        with pytest.raises(MissionRawError):
            await mission.start_mission()
        assert lb.vehicle.state.mode is Px4Mode.AUTO_LOITER
        # Already in Mission mode (with a feasible plan), a far plan then blocks arming. MAVSDK's
        # arm() switches PX4 to Hold first, so send the bare ARM command, as other clients do.
        await mission.upload_mission(raw(square_mission()))
        await mission.start_mission()
        await poll(tel.flight_mode, lambda m: m == FlightMode.MISSION, 5)
        await mission.upload_mission(far)
        await gcs.wait_for(lambda m: m.get_type() == "HEARTBEAT", 5)
        gcs.send(mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                                      1, 0, 0, 0, 0, 0, 0))
        ack = await gcs.wait_for(lambda m: m.get_type() == "COMMAND_ACK", 5)
        first = await gcs.wait_for(lambda m: m.get_type() == "STATUSTEXT" and "Arming denied" in m.text, 5)
        second = await gcs.wait_for(lambda m: m.get_type() == "STATUSTEXT" and m.id == first.id
                                    and m.chunk_seq == 1, 5)
    assert ack.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM
    assert ack.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert first.id != 0 and first.chunk_seq == 0  # 60 characters: two MAVLink 2 chunks
    assert first.text + second.text == "Arming denied: First waypoint too far away: 950 m, 900 m max"
    assert not lb.vehicle.state.armed


async def test_low_battery_failsafe_triggers_rtl(start_vehicle: Any, connect: Any) -> None:
    lb = await start_vehicle()
    system = await connect(lb.api_url)
    await ready(lb)
    mission, action, tel = MissionRawAsync(system), ActionAsync(system), TelemetryAsync(system)
    async with asyncio.timeout(20):
        await mission.upload_mission(raw([waypoint(0, 0.0, 300.0, 10.0), waypoint(1, 50.0, 300.0, 10.0)]))
        await poll(tel.health, lambda h: h.is_armable, 5)
        await action.arm()
        await mission.start_mission()
    await lb.vehicle.wait_until(lambda s: s.north_m > 60.0, timeout_s=10)
    lb.vehicle.set_battery(0.065)  # below BAT_CRIT_THR (7 %)
    await poll(tel.flight_mode, lambda m: m == FlightMode.RETURN_TO_LAUNCH, 5)
    battery = await poll(tel.battery, lambda b: b.remaining_percent <= 7.0, 5)
    assert battery.voltage_v < 15.0
    await wait_disarmed_on_ground(tel, 40)
    assert math.hypot(lb.vehicle.state.east_m, lb.vehicle.state.north_m) < 1.0


async def test_takeoff_hold_land_and_pause_resume(start_vehicle: Any, connect: Any) -> None:
    lb = await start_vehicle()
    system = await connect(lb.api_url)
    await ready(lb)
    mission, action, tel = MissionRawAsync(system), ActionAsync(system), TelemetryAsync(system)
    async with asyncio.timeout(20):
        await poll(tel.health, lambda h: h.is_armable, 5)
        await action.arm()
        await action.takeoff()
        await poll(tel.in_air, bool, 5)
        await poll(tel.flight_mode, lambda m: m == FlightMode.HOLD, 10)  # PX4 holds after takeoff
        assert lb.vehicle.state.relative_alt_m == pytest.approx(2.5, abs=0.8)
        await mission.upload_mission(raw([waypoint(0, 0.0, 200.0, 10.0), waypoint(1, 0.0, 0.0, 10.0)]))
        await mission.start_mission()
        await lb.vehicle.wait_until(lambda s: s.north_m > 40.0, timeout_s=10)
        await mission.pause_mission()
        await poll(tel.flight_mode, lambda m: m == FlightMode.HOLD, 5)
        held = await lb.vehicle.wait_until(lambda s: s.ground_speed_m_s < 0.05, timeout_s=10)
        await lb.vehicle.wait_sim_time(5.0, timeout_s=5)
        assert abs(lb.vehicle.state.north_m - held.north_m) < 0.2
        await mission.start_mission()  # resumes the current item
        await lb.vehicle.wait_until(lambda s: s.mission_seq == 1, timeout_s=10)
        await action.hold()
        await poll(tel.flight_mode, lambda m: m == FlightMode.HOLD, 5)
        await action.land()
        await poll(tel.flight_mode, lambda m: m == FlightMode.LAND, 5)
    await wait_disarmed_on_ground(tel, 30)
    async with asyncio.timeout(10):
        await action.arm()
        await action.disarm()
    await poll(tel.armed, lambda a: not a, 5)


async def test_listener_on_second_link_sees_px4_telemetry_and_dock_charging(start_vehicle: Any, listen: Any
                                                                             ) -> None:
    lb = await start_vehicle(battery_start=0.9, charge_w=5000.0)
    listener = await listen(lb.listener_port)
    for kind in ("GLOBAL_POSITION_INT", "ATTITUDE", "MISSION_CURRENT", "BATTERY_STATUS", "HEARTBEAT",
                 "EXTENDED_SYS_STATE", "SYS_STATUS", "HOME_POSITION"):
        await listener.wait_for(lambda m, k=kind: m.get_type() == k, timeout_s=5)
    hb = listener.of_type("HEARTBEAT")[-1]
    assert hb.autopilot == mavlink.MAV_AUTOPILOT_PX4 and hb.type == mavlink.MAV_TYPE_QUADROTOR
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
    assert Px4Mode.from_custom_mode(hb.custom_mode) is Px4Mode.AUTO_LOITER
    charging = await listener.wait_for(
        lambda m: m.get_type() == "BATTERY_STATUS" and m.charge_state == mavlink.MAV_BATTERY_CHARGE_STATE_CHARGING, 5)
    assert charging.current_battery < 0
    full = await listener.wait_for(lambda m: m.get_type() == "BATTERY_STATUS" and m.battery_remaining == 100, 10)
    assert full.charge_state == mavlink.MAV_BATTERY_CHARGE_STATE_OK
    gpi = listener.of_type("GLOBAL_POSITION_INT")[-1]
    assert gpi.lat == pytest.approx(HOME[0] * 1e7, abs=2) and gpi.relative_alt == 0
    # armed flag and mode through the heartbeat, as the scanner daemon reads them
    core = lb.vehicle.core
    core.store_items(mavlink.MAV_MISSION_TYPE_MISSION, tuple(square_mission(side_m=15.0)))
    assert core.set_mode(Px4Mode.AUTO_MISSION) == 0 and core.arm() == 0
    hb = await listener.wait_for(
        lambda m: m.get_type() == "HEARTBEAT" and m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED, 5)
    assert Px4Mode.from_custom_mode(hb.custom_mode) is Px4Mode.AUTO_MISSION
    reached = await listener.wait_for(lambda m: m.get_type() == "MISSION_ITEM_REACHED" and m.seq == 1, 10)
    assert reached is not None
    current = await listener.wait_for(lambda m: m.get_type() == "MISSION_CURRENT" and m.seq >= 2, 5)
    assert current.total == 4
    att = await listener.wait_for(lambda m: m.get_type() == "ATTITUDE" and abs(m.pitch) > 0.01, 5)
    assert abs(att.pitch) < 0.5


async def test_speed_factor_scales_time(start_vehicle: Any, listen: Any) -> None:
    async def fly(factor: float) -> tuple[float, float, Any]:
        lb = await start_vehicle(speed_factor=factor)
        listener = await listen(lb.listener_port)
        await ready(lb)
        core = lb.vehicle.core
        core.store_items(mavlink.MAV_MISSION_TYPE_MISSION, tuple(square_mission(side_m=20.0, rtl=False)))
        core.set_mode(Px4Mode.AUTO_MISSION)
        wall0, sim0 = time.monotonic(), lb.vehicle.sim_time_s
        core.arm()
        done = await lb.vehicle.wait_until(lambda s: s.mission_finished, timeout_s=30)
        wall = time.monotonic() - wall0
        gpi = await listener.wait_for(lambda m: m.get_type() == "GLOBAL_POSITION_INT"
                                      and m.time_boot_ms >= done.sim_time_s * 1000, 5)
        # the track is sampled every 0.1 s of simulated time, however coarse the wall-clock ticks
        arrival = next(p for p in lb.vehicle.track if p.mission_seq == 2 and to_local_distance(p, 20.0, 0.0) < 2.5)
        return arrival.time_s - sim0, wall, (gpi, lb.vehicle.sim_time_s)

    (sim_slow, wall_slow, _), (sim_fast, wall_fast, (gpi, sim_now)) = await asyncio.gather(fly(15.0), fly(60.0))
    assert sim_fast == pytest.approx(sim_slow, abs=0.12), (sim_fast, sim_slow)  # to the track's sampling
    assert sim_slow > 12.0  # a real flight (10 m climb, 60 m of legs), not a jump
    assert wall_fast < wall_slow, (wall_fast, wall_slow)
    assert gpi.time_boot_ms / 1000.0 <= sim_now + 1e-3  # telemetry stamped with simulated time


async def test_planner_sortie_plan_imports_uploads_and_flies(start_vehicle: Any, connect: Any, tmp_path: Any
                                                              ) -> None:
    from planner.geojson_io import parse_yard
    from planner.outputs import write_outputs
    from planner.pipeline import plan_yard
    from yardcore.geodesy import offset_to_latlon

    def lonlat(east: float, north: float) -> list[float]:
        lat, lon = offset_to_latlon(HOME[0], HOME[1], east, north)
        return [lon, lat]

    ring = [lonlat(0, 0), lonlat(40, 0), lonlat(40, 30), lonlat(0, 30), lonlat(0, 0)]
    yard = {"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {"role": "yard"}, "geometry": {"type": "Polygon", "coordinates": [ring]}},
        {"type": "Feature", "properties": {"role": "dock"}, "geometry": {"type": "Point", "coordinates": lonlat(0, 0)}},
    ]}
    write_outputs(tmp_path, plan_yard(parse_yard(yard)))
    plan_file = tmp_path / "sortie-01.plan"
    n_items = len(json.loads(plan_file.read_text())["mission"]["items"])

    lb = await start_vehicle(log_track=tmp_path / "track.csv")
    system = await connect(lb.api_url)
    await ready(lb)
    mission, action, tel = MissionRawAsync(system), ActionAsync(system), TelemetryAsync(system)
    async with asyncio.timeout(20):
        imported = await mission.import_qgroundcontrol_mission(str(plan_file))
        assert len(imported.mission_items) == n_items
        await mission.upload_mission(imported.mission_items)
        await poll(tel.health, lambda h: h.is_armable, 5)
        await action.arm()
        await mission.start_mission()
        await poll(mission.mission_progress, lambda p: p.current == p.total == n_items, 15)
    await wait_disarmed_on_ground(tel, 20)
    state = lb.vehicle.state
    assert math.hypot(state.east_m, state.north_m) < 1.5  # the sortie lands at the dock
    track = lb.vehicle.track
    assert max(p.relative_alt_m for p in track) > 5.0
    east_max = max(to_local_east(p.lat_deg, p.lon_deg) for p in track)
    assert east_max > 30.0  # it swept the yard


def to_local_distance(point: Any, east_m: float, north_m: float) -> float:
    from yardcore.geodesy import latlon_to_offset
    east, north = latlon_to_offset(HOME[0], HOME[1], point.lat_deg, point.lon_deg)
    return math.hypot(east - east_m, north - north_m)


def to_local_east(lat: float, lon: float) -> float:
    from yardcore.geodesy import latlon_to_offset
    return latlon_to_offset(HOME[0], HOME[1], lat, lon)[0]


async def test_link_suspension_drops_traffic_and_the_mission_goes_on(start_vehicle: Any, listen: Any) -> None:
    lb = await start_vehicle(speed_factor=20.0)
    listener = await listen(lb.listener_port)
    await ready(lb)
    core = lb.vehicle.core
    core.store_items(mavlink.MAV_MISSION_TYPE_MISSION, tuple(square_mission(side_m=40.0)))
    core.set_mode(Px4Mode.AUTO_MISSION)
    core.arm()
    await lb.vehicle.wait_until(lambda s: s.mission_seq == 1, timeout_s=10)
    lb.vehicle.suspend_link(30.0)
    seq_before, count_before, t_cut = lb.vehicle.state.mission_seq, len(listener.messages), lb.vehicle.sim_time_s
    assert not lb.vehicle.link_up
    await lb.vehicle.wait_until(lambda s: s.sim_time_s >= t_cut + 10.0, timeout_s=5)
    assert not lb.vehicle.link_up
    stamped = [m.time_boot_ms / 1000.0 for m in listener.messages[count_before:] if hasattr(m, "time_boot_ms")]
    assert all(t <= t_cut + 0.05 for t in stamped)  # nothing but what was already in flight
    await lb.vehicle.wait_until(lambda s: s.sim_time_s >= t_cut + 30.0, timeout_s=5)
    later = await listener.wait_for(lambda m: m.get_type() == "GLOBAL_POSITION_INT"
                                    and m.time_boot_ms >= (t_cut + 30.0) * 1000, 5)
    assert later is not None and lb.vehicle.link_up
    state = lb.vehicle.state
    assert state.armed and (state.mission_seq > seq_before or state.mode is Px4Mode.AUTO_RTL)


async def test_set_current_item_then_start_resumes_there(start_vehicle: Any, connect: Any, listen: Any) -> None:
    lb = await start_vehicle()
    system = await connect(lb.api_url)
    listener = await listen(lb.listener_port)
    await ready(lb)
    mission, action, tel = MissionRawAsync(system), ActionAsync(system), TelemetryAsync(system)
    async with asyncio.timeout(20):
        await mission.upload_mission(raw(square_mission(side_m=20.0)))
        await mission.set_current_mission_item(2)
        assert lb.vehicle.state.mission_seq == 2
        await poll(tel.health, lambda h: h.is_armable, 5)
        await action.arm()
        await mission.start_mission()
        first = await listener.wait_for(lambda m: m.get_type() == "MISSION_ITEM_REACHED", 10)
    assert first.seq == 2
    await wait_disarmed_on_ground(tel, 30)
