"""The vehicle's outgoing MAVLink messages (`sitl.vehicle.messages`), without sockets: each one is
built from a `VehicleState`, packed with pymavlink, decoded back, and the fields clients read
(units, scaling, "unknown" values, PX4's custom modes) are checked."""

from __future__ import annotations

import math
import struct
from dataclasses import replace
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink

from sitl.vehicle import VehicleConfig, messages
from sitl.vehicle.autopilot import Autopilot, BatteryWarning, LandedState, MissionState, VehicleState
from sitl.vehicle.messages import Airframe
from sitl.vehicle.px4 import PARAMS, Px4Mode
from tests.sitl.conftest import HOME, core_config, ready_core

AIRFRAME = Airframe(system_id=1, battery_cells=4, battery_counters=True, hover_w=110.0, origin_alt_m=HOME[2])
SIH = replace(AIRFRAME, battery_counters=False)
BOOTING = Autopilot(core_config()).snapshot()  # warming up: no fix, no home
READY = ready_core().snapshot()  # on the ground at home, disarmed, in Hold


def state(base: VehicleState = READY, **changes: Any) -> VehicleState:
    return replace(base, **changes)


def roundtrip(msg: Any, system_id: int = 1) -> Any:
    """`msg` packed as MAVLink 2 by the vehicle and parsed back by a client."""
    data = msg.pack(mavlink.MAVLink(None, srcSystem=system_id, srcComponent=messages.COMPONENT_ID))
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = False
    decoded = parser.parse_buffer(data)
    assert decoded is not None and len(decoded) == 1
    out = decoded[0]
    assert out.get_type() == msg.get_type() and out.get_msgId() == msg.get_msgId()
    assert out.get_srcSystem() == system_id and out.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1
    return out


def test_the_snapshots_are_what_the_tables_assume() -> None:
    assert not BOOTING.ready and BOOTING.home is None
    assert READY.ready and READY.home_set and READY.home is not None and not READY.armed
    assert READY.mode is Px4Mode.AUTO_LOITER and READY.landed_state is LandedState.ON_GROUND


# ---------------------------------------------------------------------------- HEARTBEAT


AUTO_FLAGS = (mavlink.MAV_MODE_FLAG_AUTO_ENABLED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
              | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED)
MANUAL_FLAGS = mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED


@pytest.mark.parametrize(("mode", "custom_mode", "flags"), [
    # custom_mode = main_mode << 16 | sub_mode << 24, as px4_custom_mode.h packs it
    (Px4Mode.MANUAL, 0x0001_0000, mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED),
    (Px4Mode.ALTCTL, 0x0002_0000, MANUAL_FLAGS),
    (Px4Mode.POSCTL, 0x0003_0000, MANUAL_FLAGS),
    (Px4Mode.AUTO_TAKEOFF, 0x0204_0000, AUTO_FLAGS),
    (Px4Mode.AUTO_LOITER, 0x0304_0000, AUTO_FLAGS),
    (Px4Mode.AUTO_MISSION, 0x0404_0000, AUTO_FLAGS),
    (Px4Mode.AUTO_RTL, 0x0504_0000, AUTO_FLAGS),
    (Px4Mode.AUTO_LAND, 0x0604_0000, AUTO_FLAGS),
])
def test_heartbeat_says_px4_quadrotor_and_the_px4_custom_mode(mode: Px4Mode, custom_mode: int, flags: int) -> None:
    hb = roundtrip(messages.heartbeat(state(mode=mode), AIRFRAME))
    assert hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
    assert hb.type == mavlink.MAV_TYPE_QUADROTOR
    assert hb.mavlink_version == 3
    assert hb.custom_mode == custom_mode
    assert Px4Mode.from_custom_mode(hb.custom_mode) is mode  # what the scanner daemon decodes
    assert hb.base_mode == mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | flags


@pytest.mark.parametrize(("base", "armed", "warning", "system_status"), [
    (BOOTING, False, BatteryWarning.NONE, mavlink.MAV_STATE_BOOT),
    (READY, False, BatteryWarning.NONE, mavlink.MAV_STATE_STANDBY),
    (READY, False, BatteryWarning.CRITICAL, mavlink.MAV_STATE_STANDBY),
    (READY, True, BatteryWarning.NONE, mavlink.MAV_STATE_ACTIVE),
    (READY, True, BatteryWarning.LOW, mavlink.MAV_STATE_ACTIVE),
    (READY, True, BatteryWarning.CRITICAL, mavlink.MAV_STATE_CRITICAL),
    (READY, True, BatteryWarning.EMERGENCY, mavlink.MAV_STATE_CRITICAL),
])
def test_heartbeat_system_status_and_armed_flag(base: VehicleState, armed: bool, warning: BatteryWarning,
                                                system_status: int) -> None:
    hb = roundtrip(messages.heartbeat(state(base, armed=armed, battery_warning=warning), AIRFRAME))
    assert hb.system_status == system_status
    assert bool(hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED) is armed


# ---------------------------------------------------------------------------- position


@pytest.mark.parametrize(("changes", "expected"), [
    (dict(lat_deg=47.3977421, lon_deg=8.5455938, alt_m=498.2504, relative_alt_m=10.2504),
     dict(lat=473977421, lon=85455938, alt=498250, relative_alt=10250)),
    # southern and western hemispheres, below home: signed 1e-7 degrees and millimetres, rounded
    (dict(lat_deg=-33.86785, lon_deg=-151.20732, alt_m=3.00049, relative_alt_m=-1.9996),
     dict(lat=-338678500, lon=-1512073200, alt=3000, relative_alt=-2000)),
    (dict(lat_deg=89.99999999, lon_deg=179.99999996, alt_m=0.0, relative_alt_m=0.0),
     dict(lat=900000000, lon=1800000000, alt=0, relative_alt=0)),
    # velocities in cm/s, vz positive down; heading in cdeg, 359.996° wraps to 0
    (dict(v_north_m_s=1.234, v_east_m_s=-5.678, v_up_m_s=2.0, heading_deg=90.0),
     dict(vx=123, vy=-567, vz=-200, hdg=9000)),
    (dict(v_north_m_s=0.0, v_east_m_s=0.0, v_up_m_s=-1.5, heading_deg=359.996), dict(vx=0, vy=0, vz=150, hdg=0)),
    (dict(heading_deg=270.004, sim_time_s=12.3456), dict(hdg=27000, time_boot_ms=12345)),
])
def test_global_position_int_scaling(changes: dict[str, float], expected: dict[str, int]) -> None:
    msg = roundtrip(messages.global_position_int(state(**changes), AIRFRAME))
    assert {name: getattr(msg, name) for name in expected} == expected


def test_global_position_int_reports_the_snapshot_and_nothing_during_the_warm_up() -> None:
    assert messages.global_position_int(BOOTING, AIRFRAME) is None
    assert messages.local_position_ned(BOOTING, AIRFRAME) is None
    msg = roundtrip(messages.global_position_int(READY, AIRFRAME))
    assert msg.lat == round(HOME[0] * 1e7) and msg.lon == round(HOME[1] * 1e7)
    assert msg.alt == round(HOME[2] * 1000) and msg.relative_alt == 0


def test_time_boot_ms_wraps_as_the_uint32_field() -> None:
    assert messages.time_boot_ms(state(sim_time_s=2 ** 32 / 1000 + 1.5)) == 1500


def test_local_position_ned_is_the_truth_in_ned() -> None:
    msg = roundtrip(messages.local_position_ned(
        state(east_m=3.0, north_m=4.0, up_m=10.0, v_east_m_s=1.0, v_north_m_s=2.0, v_up_m_s=0.5), AIRFRAME))
    assert (msg.x, msg.y, msg.z) == pytest.approx((4.0, 3.0, -10.0))
    assert (msg.vx, msg.vy, msg.vz) == pytest.approx((2.0, 1.0, -0.5))


@pytest.mark.parametrize(("ready", "fix", "satellites"), [
    (False, mavlink.GPS_FIX_TYPE_NO_FIX, 0),
    (True, mavlink.GPS_FIX_TYPE_3D_FIX, 16),
])
def test_gps_raw_int(ready: bool, fix: int, satellites: int) -> None:
    s = state(ready=ready, lat_deg=47.39774219, lon_deg=8.54559399, alt_m=500.1239, sim_time_s=2.5,
              v_east_m_s=3.0, v_north_m_s=-3.0, ground_speed_m_s=math.hypot(3.0, 3.0))
    msg = roundtrip(messages.gps_raw_int(s, AIRFRAME))
    assert (msg.fix_type, msg.satellites_visible) == (fix, satellites)
    assert (msg.lat, msg.lon, msg.alt) == (473977421, 85455939, 500123)  # truncated, not rounded
    assert (msg.vel, msg.cog, msg.time_usec) == (424, 13500, 2_500_000)


@pytest.mark.parametrize(("heading_deg", "yaw_rad"), [(0.0, 0.0), (90.0, math.pi / 2), (180.0, math.pi),
                                                      (270.0, -math.pi / 2), (359.0, math.radians(-1.0))])
def test_attitude_yaw_lies_in_minus_pi_to_pi(heading_deg: float, yaw_rad: float) -> None:
    msg = roundtrip(messages.attitude(state(heading_deg=heading_deg, roll_deg=10.0, pitch_deg=-5.0,
                                            yaw_rate_deg_s=-45.0), AIRFRAME))
    assert msg.yaw == pytest.approx(yaw_rad, abs=1e-6)
    assert (msg.roll, msg.pitch, msg.yawspeed) == pytest.approx((math.radians(10), math.radians(-5),
                                                                 math.radians(-45)))


@pytest.mark.parametrize(("armed", "power_w", "throttle"), [
    (False, 500.0, 0), (True, 0.0, 0), (True, 137.5, 50), (True, 275.0, 100), (True, 1000.0, 100),
])
def test_vfr_hud(armed: bool, power_w: float, throttle: int) -> None:
    s = state(armed=armed, power_w=power_w, airspeed_m_s=7.5, ground_speed_m_s=5.0, heading_deg=359.7,
              up_m=12.0, v_up_m_s=-1.5)
    msg = roundtrip(messages.vfr_hud(s, AIRFRAME))
    assert msg.throttle == throttle
    assert (msg.airspeed, msg.groundspeed, msg.alt, msg.climb) == pytest.approx((7.5, 5.0, HOME[2] + 12.0, -1.5))
    assert msg.heading == 359


def test_home_position() -> None:
    assert messages.home_position(BOOTING, AIRFRAME) is None
    msg = roundtrip(messages.home_position(state(home=(-12.3456789, 130.9876543, 30.5), sim_time_s=4.0), AIRFRAME))
    assert (msg.latitude, msg.longitude, msg.altitude) == (-123456789, 1309876543, 30500)
    assert msg.time_usec == 4_000_000
    assert list(msg.q) == [1.0, 0.0, 0.0, 0.0]


@pytest.mark.parametrize("landed_state", list(LandedState))
def test_extended_sys_state_carries_the_landed_state(landed_state: LandedState) -> None:
    msg = roundtrip(messages.extended_sys_state(state(landed_state=landed_state), AIRFRAME))
    assert msg.landed_state == int(landed_state)
    assert msg.vtol_state == mavlink.MAV_VTOL_STATE_UNDEFINED


# ---------------------------------------------------------------------------- battery


BATTERY = dict(battery_voltage_v=15.6, battery_current_a=12.345, battery_consumed_mah=1500.7,
               battery_consumed_wh=10.0, battery_energy_wh=50.0, power_w=200.0)


@pytest.mark.parametrize(("airframe", "changes", "expected"), [
    (AIRFRAME, dict(battery_remaining_pct=87),
     dict(battery_remaining=87, current_battery=1234, current_consumed=1500, energy_consumed=360,
          time_remaining=900)),
    (AIRFRAME, dict(battery_remaining_pct=0, power_w=0.5), dict(battery_remaining=0, time_remaining=0)),
    (AIRFRAME, dict(battery_remaining_pct=100), dict(battery_remaining=100)),
    # PX4 SIH: no current sensor, no energy counter: -1 is MAVLink's "unknown", 0 "not provided"
    (SIH, dict(battery_remaining_pct=64),
     dict(battery_remaining=64, current_battery=-1, current_consumed=-1, energy_consumed=-1, time_remaining=0)),
])
def test_battery_status_remaining_and_counters(airframe: Airframe, changes: dict[str, float],
                                               expected: dict[str, int]) -> None:
    msg = roundtrip(messages.battery_status(state(**{**BATTERY, **changes}), airframe))
    assert {name: getattr(msg, name) for name in expected} == expected
    assert (msg.id, msg.battery_function, msg.type) == (0, mavlink.MAV_BATTERY_FUNCTION_ALL,
                                                        mavlink.MAV_BATTERY_TYPE_LIPO)
    assert msg.temperature == 32767  # INT16_MAX: unknown


@pytest.mark.parametrize(("cells", "voltages"), [
    (4, [3900] * 4 + [65535] * 6),  # UINT16_MAX: cell not present
    (1, [15600] + [65535] * 9),
    (10, [1560] * 10),
    (12, [1300] * 10),  # the field holds ten cells
])
def test_battery_status_cell_voltages(cells: int, voltages: list[int]) -> None:
    msg = roundtrip(messages.battery_status(state(**BATTERY), replace(AIRFRAME, battery_cells=cells)))
    assert list(msg.voltages) == voltages


def test_battery_status_cell_voltage_saturates_below_unknown() -> None:
    msg = roundtrip(messages.battery_status(state(battery_voltage_v=100.0), replace(AIRFRAME, battery_cells=1)))
    assert msg.voltages[0] == 65534


@pytest.mark.parametrize(("charging", "warning", "charge_state"), [
    (False, BatteryWarning.NONE, mavlink.MAV_BATTERY_CHARGE_STATE_OK),
    (False, BatteryWarning.LOW, mavlink.MAV_BATTERY_CHARGE_STATE_LOW),
    (False, BatteryWarning.CRITICAL, mavlink.MAV_BATTERY_CHARGE_STATE_CRITICAL),
    (False, BatteryWarning.EMERGENCY, mavlink.MAV_BATTERY_CHARGE_STATE_EMERGENCY),
    (True, BatteryWarning.LOW, mavlink.MAV_BATTERY_CHARGE_STATE_CHARGING),
])
def test_battery_status_charge_state(charging: bool, warning: BatteryWarning, charge_state: int) -> None:
    msg = roundtrip(messages.battery_status(state(charging=charging, battery_warning=warning), AIRFRAME))
    assert msg.charge_state == charge_state


# ---------------------------------------------------------------------------- SYS_STATUS


GPS = mavlink.MAV_SYS_STATUS_SENSOR_GPS
PREARM = mavlink.MAV_SYS_STATUS_PREARM_CHECK


@pytest.mark.parametrize(("base", "changes", "unhealthy"), [
    (BOOTING, {}, GPS | PREARM),
    (READY, {}, 0),
    (READY, dict(home_set=False, home=None), PREARM),
    (READY, dict(battery_warning=BatteryWarning.LOW), 0),
    (READY, dict(battery_warning=BatteryWarning.CRITICAL), PREARM),
])
def test_sys_status_health_bits(base: VehicleState, changes: dict[str, Any], unhealthy: int) -> None:
    msg = roundtrip(messages.sys_status(state(base, **changes), AIRFRAME))
    assert msg.onboard_control_sensors_present == messages.SENSORS
    assert msg.onboard_control_sensors_enabled == messages.SENSORS
    assert msg.onboard_control_sensors_health == messages.SENSORS & ~unhealthy
    assert msg.onboard_control_sensors_present & mavlink.MAV_SYS_STATUS_SENSOR_BATTERY


@pytest.mark.parametrize(("airframe", "current_battery"), [(AIRFRAME, 1234), (SIH, -1)])
def test_sys_status_battery(airframe: Airframe, current_battery: int) -> None:
    msg = roundtrip(messages.sys_status(state(**BATTERY, battery_remaining_pct=42), airframe))
    assert (msg.voltage_battery, msg.current_battery, msg.battery_remaining) == (15600, current_battery, 42)
    assert msg.load == 250


# ---------------------------------------------------------------------------- MISSION_CURRENT


@pytest.mark.parametrize(("changes", "expected"), [
    (dict(mission_count=0, mission_seq=0, mission_state=MissionState.NO_MISSION, mission_started=False),
     (0, 65535, MissionState.NO_MISSION, 0)),  # total: UINT16_MAX when there is no mission
    (dict(mission_count=4, mission_seq=0, mission_state=MissionState.NOT_STARTED, mission_started=False),
     (0, 4, MissionState.NOT_STARTED, 0)),
    (dict(mission_count=4, mission_seq=2, mission_state=MissionState.ACTIVE, mission_started=True,
          mode=Px4Mode.AUTO_MISSION), (2, 4, MissionState.ACTIVE, 1)),
    (dict(mission_count=4, mission_seq=2, mission_state=MissionState.PAUSED, mission_started=True,
          mode=Px4Mode.AUTO_LOITER), (2, 4, MissionState.PAUSED, 2)),
    (dict(mission_count=4, mission_seq=3, mission_state=MissionState.COMPLETE, mission_started=True,
          mode=Px4Mode.AUTO_RTL), (3, 4, MissionState.COMPLETE, 2)),
])
def test_mission_current(changes: dict[str, Any], expected: tuple[int, int, int, int]) -> None:
    msg = roundtrip(messages.mission_current(state(**changes), AIRFRAME))
    assert (msg.seq, msg.total, msg.mission_state, msg.mission_mode) == expected


# ---------------------------------------------------------------------------- on request, events


def test_autopilot_version() -> None:
    msg = roundtrip(messages.autopilot_version(AIRFRAME))
    sw = msg.flight_sw_version
    assert (sw >> 24, (sw >> 16) & 0xFF, (sw >> 8) & 0xFF, sw & 0xFF) == (1, 15, 0,
                                                                          mavlink.FIRMWARE_VERSION_TYPE_OFFICIAL)
    for capability in (mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT, mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
                       mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE,
                       mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2, mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE,
                       mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY):
        assert msg.capabilities & capability
    assert msg.uid == roundtrip(messages.autopilot_version(AIRFRAME)).uid != 0
    assert msg.uid != roundtrip(messages.autopilot_version(replace(AIRFRAME, system_id=2))).uid


NAMES = sorted([*PARAMS, "SIM_BAT_DRAIN", "SIM_BAT_MIN_PCT"])


@pytest.mark.parametrize(("name", "value", "param_type"), [
    ("BAT_N_CELLS", 4.0, mavlink.MAV_PARAM_TYPE_INT32),  # PX4 sends int32 bytewise inside the float
    ("MAV_SYS_ID", 7.0, mavlink.MAV_PARAM_TYPE_INT32),
    ("COM_LOW_BAT_ACT", 3.0, mavlink.MAV_PARAM_TYPE_INT32),
    ("MPC_XY_CRUISE", 5.5, mavlink.MAV_PARAM_TYPE_REAL32),
    ("SIM_BAT_DRAIN", 144.0, mavlink.MAV_PARAM_TYPE_REAL32),  # SIH's, beside px4.PARAMS
])
def test_param_value(name: str, value: float, param_type: int) -> None:
    msg = roundtrip(messages.param_value(name, value, NAMES))
    assert (msg.param_id, msg.param_type) == (name, param_type)
    assert (msg.param_index, msg.param_count) == (NAMES.index(name), len(NAMES))
    if param_type == mavlink.MAV_PARAM_TYPE_INT32:
        assert struct.unpack("<i", struct.pack("<f", msg.param_value))[0] == int(value)
    else:
        assert msg.param_value == pytest.approx(value)


@pytest.mark.parametrize(("text", "last_id", "chunks", "text_id"), [
    ("Armed by external command", 7, [b"Armed by external command"], 7),  # one message, id 0, id kept
    ("x" * 50, 7, [b"x" * 50], 7),
    ("y" * 51, 7, [b"y" * 50, b"y"], 8),  # MAVLink 2 chunks under a new id
    ("z" * 100, 0, [b"z" * 50, b"z" * 50, b""], 1),  # an empty chunk ends a text of whole chunks
    ("w" * 60, 65535, [b"w" * 50, b"w" * 10], 1),  # ids wrap to 1, never 0
    ("Température élevée", 0, [b"Temp?rature ?lev?e"], 0),
])
def test_statustext(text: str, last_id: int, chunks: list[bytes], text_id: int) -> None:
    msgs, new_id = messages.statustext(mavlink.MAV_SEVERITY_WARNING, text, last_id)
    assert new_id == text_id
    decoded = [roundtrip(m) for m in msgs]
    assert [m.text.encode() for m in decoded] == chunks
    assert all(m.severity == mavlink.MAV_SEVERITY_WARNING for m in decoded)
    if len(chunks) == 1:
        assert (decoded[0].id, decoded[0].chunk_seq) == (0, 0)
    else:
        assert [(m.id, m.chunk_seq) for m in decoded] == [(text_id, seq) for seq in range(len(chunks))]


def test_replies_and_events() -> None:
    ack = roundtrip(messages.command_ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_RESULT_DENIED, 245, 190))
    assert (ack.command, ack.result, ack.target_system, ack.target_component) == (
        mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_RESULT_DENIED, 245, 190)
    ts = roundtrip(messages.timesync(1.25, 987654321))
    assert (ts.tc1, ts.ts1) == (1_250_000_000, 987654321)
    assert roundtrip(messages.mission_item_reached(3)).seq == 3
    trigger = roundtrip(messages.camera_trigger(2.5, 11))
    assert (trigger.time_usec, trigger.seq) == (2_500_000, 11)


# ---------------------------------------------------------------------------- the registry


@pytest.mark.parametrize("msg_id", list(messages.TELEMETRY))
@pytest.mark.parametrize("base", [BOOTING, READY], ids=["booting", "ready"])
def test_every_telemetry_builder_builds_its_own_message(msg_id: int, base: VehicleState) -> None:
    msg = messages.TELEMETRY[msg_id](base, AIRFRAME)
    if msg is None:
        assert base is BOOTING
        return
    assert roundtrip(msg).get_msgId() == msg_id


def test_airframe_comes_from_the_config() -> None:
    assert VehicleConfig().airframe() == Airframe(system_id=1, battery_cells=4, battery_counters=True,
                                                  hover_w=110.0, origin_alt_m=488.0)
    sih = VehicleConfig(battery_model="px4-sih", battery_cells=6, system_id=3, home_alt_m=30.0).airframe()
    assert (sih.battery_counters, sih.battery_cells, sih.system_id, sih.origin_alt_m) == (False, 6, 3, 30.0)
