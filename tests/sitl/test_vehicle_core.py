"""The simulated vehicle's pure core: kinematics, battery, PX4 rules and the autopilot, no sockets."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
from pymavlink.dialects.v20 import common as mavlink

from sitl.vehicle import battery as bat
from sitl.vehicle.autopilot import ACCEPTED, TEMPORARILY_REJECTED, Autopilot, ItemReached, LandedState
from sitl.vehicle.physics import Kinematics, Limits, Setpoint, Wind, step
from sitl.vehicle.px4 import (
    PARAMS,
    MissionItem,
    Px4Mode,
    decode_param_value,
    encode_param_value,
    feasibility_error,
    validate_item,
)
from tests.sitl.conftest import (
    HOME,
    command_item,
    core_config,
    ready_core,
    rtl_item,
    run_core,
    square_mission,
    waypoint,
)
from yardcore.energy import EnergyModel, horizontal_energy_wh, power_w, vertical_energy_wh
from yardcore.geodesy import latlon_to_offset, offset_to_latlon

DT = 0.02

# ---------------------------------------------------------------------------- physics


def test_local_frame_round_trips_to_the_centimetre() -> None:
    for east, north in [(0.0, 0.0), (1500.0, -800.0), (-2000.0, 2000.0)]:
        lat, lon = offset_to_latlon(HOME[0], HOME[1], east, north)
        e2, n2 = latlon_to_offset(HOME[0], HOME[1], lat, lon)
        assert abs(e2 - east) < 0.01 and abs(n2 - north) < 0.01


def test_a_degree_of_latitude_is_about_111_km() -> None:
    lat, _ = offset_to_latlon(HOME[0], HOME[1], 0.0, 1000.0)
    assert (lat - HOME[0]) * 111_200 == pytest.approx(1000.0, rel=0.005)


def test_acceleration_is_bounded_and_cruise_speed_reached() -> None:
    limits = Limits()
    kin = Kinematics(up_m=10.0)
    sp = Setpoint(east_m=500.0, north_m=0.0, up_m=10.0, speed_m_s=8.0)
    speeds = []
    for _ in range(400):
        nxt = step(kin, sp, limits, Wind(), DT)
        accel = math.hypot(nxt.v_east_m_s - kin.v_east_m_s, nxt.v_north_m_s - kin.v_north_m_s) / DT
        assert accel <= limits.accel_m_s2 + 1e-6
        kin = nxt
        speeds.append(kin.ground_speed_m_s)
    assert max(speeds) == pytest.approx(8.0, abs=1e-6)
    assert kin.heading_deg == pytest.approx(90.0, abs=0.5)  # heading along the eastward track
    assert kin.pitch_deg < 0  # nose down to fly forward


def test_vehicle_stops_at_a_stop_point_and_never_overshoots_much() -> None:
    kin = Kinematics(up_m=10.0)
    sp = Setpoint(east_m=0.0, north_m=60.0, up_m=10.0, speed_m_s=10.0)
    max_north = 0.0
    for _ in range(2000):
        kin = step(kin, sp, Limits(), Wind(), DT)
        max_north = max(max_north, kin.north_m)
    assert kin.north_m == pytest.approx(60.0, abs=0.05)
    assert max_north < 60.5
    assert kin.ground_speed_m_s < 0.05


def test_climb_and_descent_rates_are_respected() -> None:
    limits = Limits(climb_rate_m_s=3.0, descent_rate_m_s=1.5)
    kin = Kinematics()
    for _ in range(300):
        kin = step(kin, Setpoint(0, 0, 50.0, 5.0), limits, Wind(), DT)
        assert kin.v_up_m_s <= 3.0 + 1e-9
    landing = [kin]
    for _ in range(3000):
        kin = step(kin, Setpoint(0, 0, 0.0, 5.0, land=True), limits, Wind(), DT)
        landing.append(kin)
    assert min(k.v_up_m_s for k in landing) >= -1.5 - 1e-9
    assert kin.up_m == 0.0


def test_wind_changes_airspeed_not_track() -> None:
    calm, windy = Kinematics(up_m=5.0), Kinematics(up_m=5.0)
    sp = Setpoint(100.0, 0.0, 5.0, 5.0)
    for _ in range(200):
        calm = step(calm, sp, Limits(), Wind(), DT)
        windy = step(windy, sp, Limits(), Wind(6.0, 90.0), DT)  # head wind from the east
    assert windy.east_m == pytest.approx(calm.east_m)
    assert windy.pitch_deg < calm.pitch_deg  # leans further into the wind


# ---------------------------------------------------------------------------- battery


def test_discharge_removes_exactly_power_times_time() -> None:
    spec = bat.BatterySpec(capacity_wh=77.0)
    state = bat.full(spec)
    for _ in range(1000):
        state = bat.discharge(spec, state, 150.0, 0.1)
    assert state.consumed_wh == pytest.approx(150.0 * 100.0 / 3600.0, rel=1e-9)
    assert state.energy_wh == pytest.approx(77.0 - state.consumed_wh, rel=1e-9)
    assert state.current_a == pytest.approx(150.0 / state.voltage_v, rel=1e-6)


def test_voltage_follows_state_of_charge() -> None:
    spec = bat.BatterySpec(cells=4)
    volts = [bat.open_circuit_voltage_v(spec, s / 20) for s in range(21)]
    assert all(a < b for a, b in zip(volts, volts[1:]))
    assert volts[-1] == pytest.approx(16.8) and 12.5 < volts[0] < 13.5


def test_charge_fills_the_pack_and_starts_a_new_cycle() -> None:
    spec = bat.BatterySpec(capacity_wh=77.0)
    state = bat.discharge(spec, bat.full(spec, 0.5), 10.0, 1.0)
    steps = 0
    while state.energy_wh < spec.capacity_wh:
        state = bat.charge(spec, state, 200.0, 1.0)
        steps += 1
    assert steps == math.ceil((77.0 - (38.5 - 10.0 / 3600)) / 200.0 * 3600)
    assert state.consumed_wh == 0.0 and not state.charging


# ---------------------------------------------------------------------------- PX4 rules


def _item(**kw: object) -> MissionItem:
    return replace(waypoint(0, 10.0, 10.0, 10.0), **kw)


@pytest.mark.parametrize(("item", "result"), [
    (_item(), mavlink.MAV_MISSION_ACCEPTED),
    (_item(frame=mavlink.MAV_FRAME_GLOBAL_INT), mavlink.MAV_MISSION_ACCEPTED),
    (_item(frame=mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT), mavlink.MAV_MISSION_UNSUPPORTED_FRAME),
    (_item(frame=mavlink.MAV_FRAME_LOCAL_NED), mavlink.MAV_MISSION_UNSUPPORTED_FRAME),
    (_item(command=mavlink.MAV_CMD_NAV_LOITER_UNLIM), mavlink.MAV_MISSION_UNSUPPORTED),
    (_item(command=mavlink.MAV_CMD_DO_JUMP, frame=mavlink.MAV_FRAME_MISSION), mavlink.MAV_MISSION_UNSUPPORTED),
    (_item(command=mavlink.MAV_CMD_NAV_TAKEOFF), mavlink.MAV_MISSION_ACCEPTED),
    (_item(command=mavlink.MAV_CMD_NAV_LAND), mavlink.MAV_MISSION_ACCEPTED),
    (rtl_item(0), mavlink.MAV_MISSION_ACCEPTED),
    (replace(rtl_item(0), frame=mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT), mavlink.MAV_MISSION_UNSUPPORTED),
    (command_item(0, mavlink.MAV_CMD_DO_CHANGE_SPEED, 1, 7.0, -1), mavlink.MAV_MISSION_ACCEPTED),
    (command_item(0, mavlink.MAV_CMD_DO_SET_CAM_TRIGG_DIST, 5.0), mavlink.MAV_MISSION_ACCEPTED),
    (_item(frame=mavlink.MAV_FRAME_MISSION), mavlink.MAV_MISSION_UNSUPPORTED_FRAME),
    (_item(z=float("nan")), mavlink.MAV_MISSION_INVALID),
])
def test_upload_validation_matches_px4(item: MissionItem, result: int) -> None:
    assert validate_item(item) == result


def test_custom_mode_encoding_is_px4s() -> None:
    assert Px4Mode.AUTO_MISSION.custom_mode == (4 << 16) | (4 << 24)
    assert Px4Mode.POSCTL.custom_mode == 3 << 16
    for mode in Px4Mode:
        assert Px4Mode.from_custom_mode(mode.custom_mode) is mode
    assert Px4Mode.AUTO_LOITER.label == "AUTO.LOITER"


def test_integer_params_are_sent_bytewise() -> None:
    raw, kind = encode_param_value("COM_LOW_BAT_ACT", 3)
    assert kind == mavlink.MAV_PARAM_TYPE_INT32
    assert decode_param_value("COM_LOW_BAT_ACT", raw, kind) == 3
    assert decode_param_value("MIS_DIST_1WP", 900.0, mavlink.MAV_PARAM_TYPE_INT32) is None
    assert PARAMS["MIS_DIST_1WP"].default == 900.0 and PARAMS["RTL_RETURN_ALT"].default == 30.0


def test_feasibility_refuses_a_far_first_waypoint() -> None:
    params = {"MIS_DIST_1WP": 900.0}
    near = [waypoint(0, 100.0, 100.0, 10.0)]
    far = [command_item(0, mavlink.MAV_CMD_DO_CHANGE_SPEED, 1, 5.0), waypoint(1, 1000.0, 0.0, 10.0)]
    assert feasibility_error(near, HOME[0], HOME[1], params) is None
    assert "too far" in (feasibility_error(far, HOME[0], HOME[1], params) or "")
    assert feasibility_error(far, HOME[0], HOME[1], {"MIS_DIST_1WP": 0.0}) is None  # 0 disables the check


# ---------------------------------------------------------------------------- autopilot


def _fly_mission(core: Autopilot, items: list[MissionItem]) -> None:
    core.store_items(mavlink.MAV_MISSION_TYPE_MISSION, tuple(items))
    assert core.set_mode(Px4Mode.AUTO_MISSION) == ACCEPTED
    assert core.arm() == ACCEPTED


def test_arming_is_rejected_during_warm_up_and_before_home() -> None:
    core = Autopilot(core_config(warmup_s=3.0))
    run_core(core, lambda c: c.time_s >= 2.5, 5.0)
    assert core.home is None
    assert core.arm() == TEMPORARILY_REJECTED and not core.armed
    run_core(core, lambda c: c.ready, 1.0)
    assert core.home is not None and core.arm() == ACCEPTED


def test_mission_takes_off_implicitly_flies_and_rtl_lands_and_disarms() -> None:
    core = ready_core()
    _fly_mission(core, square_mission(side_m=40.0, alt_m=12.0))
    run_core(core, lambda c: not c.landed, 1.0)
    assert core.landed_state() is LandedState.TAKEOFF
    run_core(core, lambda c: c.kin.up_m > 11.5, 10.0)
    assert math.hypot(core.kin.east_m, core.kin.north_m) < 0.5  # vertical implicit takeoff
    run_core(core, lambda c: c.mode is Px4Mode.AUTO_RTL, 120.0)
    reached = [e.seq for e in core.drain_events() if isinstance(e, ItemReached)]
    assert reached == [0, 1, 2, 3]
    run_core(core, lambda c: c.kin.up_m >= 29.0, 30.0)  # RTL climbs to RTL_RETURN_ALT first
    run_core(core, lambda c: c.landed, 120.0)
    landed_at = core.time_s
    assert math.hypot(core.kin.east_m, core.kin.north_m) < 1.0
    run_core(core, lambda c: not c.armed, 5.0)
    assert core.time_s - landed_at == pytest.approx(2.0, abs=0.05)  # COM_DISARM_LAND


def test_landing_slows_to_mpc_land_speed_below_mpc_land_alt1() -> None:
    core = ready_core()
    _fly_mission(core, square_mission(side_m=40.0, alt_m=12.0))
    run_core(core, lambda c: c.mode is Px4Mode.AUTO_RTL, 180.0)
    run_core(core, lambda c: c.kin.up_m >= 29.0, 30.0)
    run_core(core, lambda c: c.kin.up_m <= 20.0, 120.0)
    t20 = core.time_s
    run_core(core, lambda c: c.kin.up_m <= 12.0, 30.0)
    t12 = core.time_s
    assert (20.0 - 12.0) / (t12 - t20) == pytest.approx(core.params["MPC_Z_V_AUTO_DN"], rel=0.1)
    run_core(core, lambda c: c.kin.up_m <= 8.0, 30.0)
    t8 = core.time_s
    run_core(core, lambda c: c.kin.up_m <= 2.0, 30.0)
    assert 6.0 / (core.time_s - t8) == pytest.approx(core.params["MPC_LAND_SPEED"], rel=0.1)


def test_mission_without_rtl_or_land_holds_in_place() -> None:
    core = ready_core()
    _fly_mission(core, square_mission(side_m=30.0, rtl=False))
    run_core(core, lambda c: c.mission_finished, 120.0)
    run_core(core, lambda c: c.kin.ground_speed_m_s < 0.01, 20.0)
    hold = (core.kin.east_m, core.kin.north_m)
    for _ in range(1500):  # 30 simulated seconds
        core.step()
    assert core.mode is Px4Mode.AUTO_MISSION and core.armed and not core.landed
    assert math.hypot(core.kin.east_m - hold[0], core.kin.north_m - hold[1]) < 0.1
    assert math.hypot(core.kin.east_m - 30.0, core.kin.north_m - 0.0) < 3.0


def test_waypoint_hold_time_and_acceptance_radius() -> None:
    core = ready_core()
    items = [waypoint(0, 0.0, 50.0, 10.0, hold_s=5.0), waypoint(1, 50.0, 50.0, 10.0, radius_m=8.0), rtl_item(2)]
    _fly_mission(core, items)
    run_core(core, lambda c: c.mission_current == 0 and math.hypot(c.kin.east_m, c.kin.north_m - 50) < 2.0, 60.0)
    arrived = core.time_s
    run_core(core, lambda c: c.mission_current == 1, 30.0)
    assert core.time_s - arrived >= 5.0
    run_core(core, lambda c: c.mission_current == 2, 60.0)
    # item 1 counts as reached at its 8 m acceptance radius
    assert 7.0 <= math.hypot(core.kin.east_m - 50.0, core.kin.north_m - 50.0) <= 8.05


def test_change_speed_sets_cruise() -> None:
    core = ready_core()
    items = [command_item(0, mavlink.MAV_CMD_DO_CHANGE_SPEED, 1, 9.0, -1), waypoint(1, 0.0, 300.0, 10.0),
             rtl_item(2)]
    _fly_mission(core, items)
    top = 0.0
    while core.mission_current < 2:
        core.step()
        top = max(top, core.kin.ground_speed_m_s)
    assert top == pytest.approx(9.0, abs=0.01)


def test_camera_triggers_every_distance() -> None:
    core = ready_core()
    items = [waypoint(0, 0.0, 0.0, 10.0), command_item(1, mavlink.MAV_CMD_DO_SET_CAM_TRIGG_DIST, 10.0),
             waypoint(2, 0.0, 100.0, 10.0), command_item(3, mavlink.MAV_CMD_DO_SET_CAM_TRIGG_DIST, 0.0)]
    _fly_mission(core, items)
    run_core(core, lambda c: c.mission_finished, 120.0)
    assert core.camera_triggers in (9, 10)


def test_energy_over_a_known_path_matches_the_planner_model() -> None:
    energy = EnergyModel()
    for scale in (1.0, 1.5):
        core = ready_core(energy=energy, drain_scale=scale)
        items = [waypoint(0, 0.0, 0.0, 20.0), command_item(1, mavlink.MAV_CMD_DO_CHANGE_SPEED, 1, 5.0),
                 waypoint(2, 0.0, 400.0, 20.0), command_item(3, mavlink.MAV_CMD_NAV_LAND)]
        _fly_mission(core, items)
        run_core(core, lambda c: c.landed and c.mission_finished, 400.0)
        # As on PX4, and not in the planner's model: the take-off climbs at MPC_TKO_SPEED
        # (1.5 m/s), the landing goes at MPC_LAND_SPEED (0.7 m/s) for its last MPC_LAND_ALT1.
        planned = (power_w(energy, 0.0, 1.5) * (20.0 / 1.5) / 3600.0
                   + horizontal_energy_wh(energy, 400.0, 5.0) + vertical_energy_wh(energy, -10.0)
                   + power_w(energy, 0.0, -0.7) * (10.0 / 0.7) / 3600.0)
        assert core.battery.consumed_wh == pytest.approx(planned * scale, rel=0.03)


def test_dock_charge_completes_in_the_expected_simulated_time() -> None:
    core = ready_core(battery_start=0.5, charge_w=400.0)
    start_wh = core.battery.energy_wh
    took_s = run_core(core, lambda c: c.battery.energy_wh >= c.cfg.battery.capacity_wh, 2000.0)
    assert took_s == pytest.approx((77.0 - start_wh) / 400.0 * 3600.0, abs=0.05)
    assert not core.battery.charging


def test_no_charging_away_from_the_dock() -> None:
    core = ready_core(battery_start=0.5)
    _fly_mission(core, [waypoint(0, 0.0, 30.0, 5.0), command_item(1, mavlink.MAV_CMD_NAV_LAND)])
    run_core(core, lambda c: c.landed and not c.armed, 120.0)
    before = core.battery.energy_wh
    for _ in range(500):
        core.step()
    assert core.battery.energy_wh == before and not core.battery.charging


def test_critical_battery_triggers_rtl_and_emergency_lands() -> None:
    core = ready_core()
    _fly_mission(core, [waypoint(0, 0.0, 200.0, 10.0), rtl_item(1)])
    run_core(core, lambda c: c.kin.north_m > 50.0, 60.0)
    core.set_battery(0.069)
    core.step()
    assert core.mode is Px4Mode.AUTO_RTL
    assert core.set_mode(Px4Mode.AUTO_MISSION) != ACCEPTED  # no way back into the mission
    core.set_battery(0.049)
    core.step()
    assert core.mode is Px4Mode.AUTO_LAND
    run_core(core, lambda c: c.landed, 60.0)
    assert core.kin.north_m > 40.0  # landed in place, not at home


def test_far_first_waypoint_is_accepted_but_arming_and_starting_are_refused() -> None:
    core = ready_core()
    core.store_items(mavlink.MAV_MISSION_TYPE_MISSION, (waypoint(0, 0.0, 950.0, 10.0), rtl_item(1)))
    assert core.set_mode(Px4Mode.AUTO_MISSION) != ACCEPTED
    assert core.mode is Px4Mode.AUTO_LOITER
    core.set_param("MIS_DIST_1WP", 2000.0)
    assert core.set_mode(Px4Mode.AUTO_MISSION) == ACCEPTED
    core.set_param("MIS_DIST_1WP", 900.0)
    assert core.arm() == TEMPORARILY_REJECTED


def test_disarm_in_air_is_refused() -> None:
    core = ready_core()
    core.arm()
    core.takeoff()
    run_core(core, lambda c: c.mode is Px4Mode.AUTO_LOITER, 20.0)
    assert core.kin.up_m == pytest.approx(2.5, abs=0.8)  # MIS_TAKEOFF_ALT
    assert core.disarm() == TEMPORARILY_REJECTED and core.armed
    assert core.set_mode(Px4Mode.AUTO_LAND) == ACCEPTED
    run_core(core, lambda c: not c.armed, 20.0)


def test_armed_on_the_ground_disarms_after_the_preflight_timeout() -> None:
    core = ready_core()
    core.arm()
    took = run_core(core, lambda c: not c.armed, 15.0)
    assert took == pytest.approx(10.0, abs=0.05)  # COM_DISARM_PRFLT


def test_same_seed_same_trajectory_with_gps_noise() -> None:
    def run(seed: int) -> list[tuple[float, float, float]]:
        core = ready_core(gps_noise_m=1.0, seed=seed, wind=Wind(4.0, 30.0))
        _fly_mission(core, square_mission(side_m=20.0))
        out = []
        for _ in range(2000):
            core.step()
            out.append(core.reported_position())
        return out

    a, b, c = run(7), run(7), run(8)
    assert a == b
    assert a != c


def test_energy_accounting_uses_the_shared_power_model() -> None:
    core = ready_core(drain_scale=1.0)
    core.arm()
    core.takeoff(HOME[2] + 10.0)
    core.step()
    core.step()
    assert core.power_w == pytest.approx(power_w(core.cfg.energy, core.kin.ground_speed_m_s, core.kin.v_up_m_s))


def test_pause_resume_and_restart_of_a_finished_mission_in_the_air() -> None:
    core = ready_core()
    _fly_mission(core, [waypoint(0, 0.0, 60.0, 10.0), waypoint(1, 30.0, 60.0, 10.0)])
    run_core(core, lambda c: c.kin.north_m > 20.0, 60.0)
    assert core.set_mode(Px4Mode.AUTO_LOITER) == ACCEPTED
    run_core(core, lambda c: c.kin.ground_speed_m_s < 0.01, 20.0)
    paused_at = core.kin.north_m
    for _ in range(500):
        core.step()
    assert core.kin.north_m == pytest.approx(paused_at, abs=0.05) and core.mission_current == 0
    assert core.set_mode(Px4Mode.AUTO_MISSION) == ACCEPTED  # resumes item 0
    run_core(core, lambda c: c.mission_finished, 60.0)
    core.drain_events()
    for _ in range(250):
        core.step()
    assert not [e for e in core.drain_events() if isinstance(e, ItemReached)]  # reported once only
    assert core.set_mode(Px4Mode.AUTO_MISSION) == ACCEPTED  # a finished mission starts over
    assert core.mission_current == 0 and not core.mission_finished
    run_core(core, lambda c: c.mission_current == 1, 60.0)
    assert math.hypot(core.kin.east_m, core.kin.north_m - 60.0) < 2.5


def test_return_and_land_do_not_allow_arming_and_disarming_restores_the_user_mode() -> None:
    core = ready_core()
    assert core.mode is Px4Mode.AUTO_LOITER  # PX4 boots in Hold
    for mode in (Px4Mode.AUTO_RTL, Px4Mode.AUTO_LAND):
        assert core.set_mode(mode) == ACCEPTED
        assert core.arm() == TEMPORARILY_REJECTED
    _fly_mission(core, square_mission(side_m=10.0))
    run_core(core, lambda c: c.mode is Px4Mode.AUTO_RTL, 60.0)
    run_core(core, lambda c: not c.armed, 120.0)
    assert core.mode is Px4Mode.AUTO_MISSION and core.mission_finished


def test_manual_modes_need_rc_which_the_simulator_has_not() -> None:
    core = ready_core()
    assert core.set_mode(Px4Mode.POSCTL) == ACCEPTED  # selecting is fine while disarmed
    assert core.arm() == TEMPORARILY_REJECTED
    assert core.set_mode(Px4Mode.AUTO_LOITER) == ACCEPTED and core.arm() == ACCEPTED
    assert core.set_mode(Px4Mode.MANUAL) != ACCEPTED and core.mode is Px4Mode.AUTO_LOITER
