"""The MAVLink messages the simulated PX4 sends, built from immutable state.

Pure functions: a `VehicleState` snapshot (what changes in flight) and an `Airframe` (what is
fixed for a run) in, a pymavlink message out. No sockets, no clocks, no asyncio: the server
(`sitl.vehicle.server`) decides when and where each message goes, `commands` builds the replies
to requests with the same functions. Timestamps are simulated time (``time_boot_ms`` and
``time_usec`` count from boot, wrapping as MAVLink's fields do).

* Identity. HEARTBEAT as PX4 sends it: `MAV_TYPE_QUADROTOR`, `MAV_AUTOPILOT_PX4`, ``base_mode``
  with CUSTOM_MODE_ENABLED, SAFETY_ARMED when armed and the AUTO/GUIDED/STABILIZE/MANUAL_INPUT
  flags of the mode, ``custom_mode = main << 16 | sub << 24`` (`Px4Mode.custom_mode`), system
  status BOOT during the warm-up, CRITICAL when armed at the critical battery level, else
  ACTIVE/STANDBY. AUTOPILOT_VERSION says PX4 1.15.0 with MISSION_INT, COMMAND_INT, bytewise
  parameters, fence and rally (`CAPABILITIES`).
* Telemetry (`TELEMETRY`, by message id; the server streams them at PX4's rates): SYS_STATUS
  (the pre-arm-check bit cleared while not armable), EXTENDED_SYS_STATE (landed state),
  GLOBAL_POSITION_INT (lat/lon in 1e-7°, alt and relative_alt in mm, velocities in cm/s, heading in
  cdeg) and GPS_RAW_INT (no fix during the warm-up) from the reported position, LOCAL_POSITION_NED
  and VFR_HUD from the truth, ATTITUDE, BATTERY_STATUS, MISSION_CURRENT and HOME_POSITION. The
  position messages and HOME_POSITION return None while there is nothing to report (warm-up,
  no home), and nothing is sent then.
* Battery. ``battery_remaining`` is `VehicleState.battery_remaining_pct` (whole percent rounded
  half up, PX4's estimate with "px4-sih"). With PX4 SIH's battery (`Airframe.battery_counters`
  false) there is no current sensor and no energy counter: current, consumed mAh and consumed
  energy are -1 (MAVLink's "unknown"), the time remaining 0 ("not provided"), as PX4 sends them.
* Events and replies: MISSION_ITEM_REACHED, CAMERA_TRIGGER, STATUSTEXT (MAVLink 2 chunks beyond 50
  bytes), COMMAND_ACK, TIMESYNC and PARAM_VALUE (PX4's integers sent bytewise inside the float).
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from sitl.vehicle.autopilot import BatteryWarning, CoreConfig, VehicleState
from sitl.vehicle.px4 import PARAMS, Px4Mode, encode_param_value

COMPONENT_ID = mavlink.MAV_COMP_ID_AUTOPILOT1
PX4_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | mavlink.FIRMWARE_VERSION_TYPE_OFFICIAL
CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
)
SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mavlink.MAV_SYS_STATUS_AHRS
    | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY | mavlink.MAV_SYS_STATUS_PREARM_CHECK
)
STATUSTEXT_CHUNK = 50  # bytes of text in one STATUSTEXT
_CHARGE_STATE = {
    BatteryWarning.NONE: mavlink.MAV_BATTERY_CHARGE_STATE_OK,
    BatteryWarning.LOW: mavlink.MAV_BATTERY_CHARGE_STATE_LOW,
    BatteryWarning.CRITICAL: mavlink.MAV_BATTERY_CHARGE_STATE_CRITICAL,
    BatteryWarning.EMERGENCY: mavlink.MAV_BATTERY_CHARGE_STATE_EMERGENCY,
}


@dataclass(frozen=True)
class Airframe:
    """What the messages report that is fixed for a run (`Airframe.of` takes it from the config)."""

    system_id: int = 1
    battery_cells: int = 4
    # False with PX4 SIH's battery: no current sensor, no consumption counters (sent as -1).
    battery_counters: bool = True
    hover_w: float = 110.0  # VFR_HUD throttle: 100 % at 2.5 × hover power
    origin_alt_m: float = 488.0  # VFR_HUD alt: the truth `up_m` above the boot position's altitude

    @classmethod
    def of(cls, core: CoreConfig, system_id: int) -> Airframe:
        return cls(system_id=system_id, battery_cells=core.battery.cells,
                   battery_counters=core.battery_model != "px4-sih", hover_w=core.energy.hover_w,
                   origin_alt_m=core.home_alt_m)


# A telemetry builder: None when the message has nothing to report yet.
Builder = Callable[[VehicleState, Airframe], Any | None]


def time_boot_ms(state: VehicleState) -> int:
    return int(state.sim_time_s * 1000) & 0xFFFFFFFF


# ---------------------------------------------------------------------- telemetry


def heartbeat(state: VehicleState, airframe: Airframe) -> Any:
    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if state.mode.is_auto:
        base |= mavlink.MAV_MODE_FLAG_AUTO_ENABLED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED \
            | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
    elif state.mode is Px4Mode.MANUAL:
        base |= mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    else:
        base |= mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
    if state.armed:
        base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    if not state.ready:
        status = mavlink.MAV_STATE_BOOT
    elif state.armed and state.battery_warning >= BatteryWarning.CRITICAL:
        status = mavlink.MAV_STATE_CRITICAL
    else:
        status = mavlink.MAV_STATE_ACTIVE if state.armed else mavlink.MAV_STATE_STANDBY
    return mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base,
                                             state.mode.custom_mode, status, 3)


def sys_status(state: VehicleState, airframe: Airframe) -> Any:
    healthy = SENSORS
    if not state.ready:
        healthy &= ~(mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_PREARM_CHECK)
    elif not state.home_set or state.battery_warning >= BatteryWarning.CRITICAL:
        healthy &= ~mavlink.MAV_SYS_STATUS_PREARM_CHECK
    current_ca = int(state.battery_current_a * 100) if airframe.battery_counters else -1  # -1: not measured
    return mavlink.MAVLink_sys_status_message(
        SENSORS, SENSORS, healthy, 250, int(state.battery_voltage_v * 1000), current_ca,
        state.battery_remaining_pct, 0, 0, 0, 0, 0, 0)


def extended_sys_state(state: VehicleState, airframe: Airframe) -> Any:
    return mavlink.MAVLink_extended_sys_state_message(mavlink.MAV_VTOL_STATE_UNDEFINED, int(state.landed_state))


def global_position_int(state: VehicleState, airframe: Airframe) -> Any | None:
    if not state.ready:
        return None
    return mavlink.MAVLink_global_position_int_message(
        time_boot_ms(state), int(round(state.lat_deg * 1e7)), int(round(state.lon_deg * 1e7)),
        int(round(state.alt_m * 1000)), int(round(state.relative_alt_m * 1000)), int(state.v_north_m_s * 100),
        int(state.v_east_m_s * 100), int(-state.v_up_m_s * 100), int(round(state.heading_deg * 100)) % 36000)


def local_position_ned(state: VehicleState, airframe: Airframe) -> Any | None:
    if not state.ready:
        return None
    return mavlink.MAVLink_local_position_ned_message(time_boot_ms(state), state.north_m, state.east_m, -state.up_m,
                                                      state.v_north_m_s, state.v_east_m_s, -state.v_up_m_s)


def attitude(state: VehicleState, airframe: Airframe) -> Any:
    yaw = math.radians(state.heading_deg)
    if yaw > math.pi:
        yaw -= 2 * math.pi
    return mavlink.MAVLink_attitude_message(time_boot_ms(state), math.radians(state.roll_deg),
                                            math.radians(state.pitch_deg), yaw, 0.0, 0.0,
                                            math.radians(state.yaw_rate_deg_s))


def vfr_hud(state: VehicleState, airframe: Airframe) -> Any:
    throttle = int(min(100, 100 * state.power_w / (2.5 * airframe.hover_w))) if state.armed else 0
    return mavlink.MAVLink_vfr_hud_message(state.airspeed_m_s, state.ground_speed_m_s, int(state.heading_deg) % 360,
                                           throttle, airframe.origin_alt_m + state.up_m, state.v_up_m_s)


def gps_raw_int(state: VehicleState, airframe: Airframe) -> Any:
    fix = mavlink.GPS_FIX_TYPE_3D_FIX if state.ready else mavlink.GPS_FIX_TYPE_NO_FIX
    cog = int(math.degrees(math.atan2(state.v_east_m_s, state.v_north_m_s)) * 100) % 36000
    return mavlink.MAVLink_gps_raw_int_message(int(state.sim_time_s * 1e6), fix, int(state.lat_deg * 1e7),
                                               int(state.lon_deg * 1e7), int(state.alt_m * 1000), 70, 100,
                                               int(state.ground_speed_m_s * 100), cog, 16 if state.ready else 0)


def battery_status(state: VehicleState, airframe: Airframe) -> Any:
    cells = min(airframe.battery_cells, 10)
    cell_mv = min(int(state.battery_voltage_v / airframe.battery_cells * 1000), 65534)
    voltages = [cell_mv] * cells + [65535] * (10 - cells)
    if state.charging:
        charge_state = mavlink.MAV_BATTERY_CHARGE_STATE_CHARGING
    else:
        charge_state = _CHARGE_STATE[state.battery_warning]
    if airframe.battery_counters:
        current_ca = int(state.battery_current_a * 100)
        consumed_mah, consumed_hj = int(state.battery_consumed_mah), int(state.battery_consumed_wh * 36)
        time_remaining = int(state.battery_energy_wh / state.power_w * 3600) if state.power_w > 1 else 0
    else:
        current_ca, consumed_mah, consumed_hj, time_remaining = -1, -1, -1, 0
    return mavlink.MAVLink_battery_status_message(
        0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 32767, voltages,
        current_ca, consumed_mah, consumed_hj, state.battery_remaining_pct,
        time_remaining, charge_state, [0, 0, 0, 0], 0, 0)


def mission_current(state: VehicleState, airframe: Airframe) -> Any:
    """MISSION_CURRENT: total 65535 when no mission is stored; mission_mode 1 in Mission mode,
    2 (suspended) once a mission was started, else 0."""
    mode = 1 if state.mode is Px4Mode.AUTO_MISSION else 2 if state.mission_started else 0
    return mavlink.MAVLink_mission_current_message(state.mission_seq, state.mission_count or 65535,
                                                   int(state.mission_state), mode)


def home_position(state: VehicleState, airframe: Airframe) -> Any | None:
    if state.home is None:
        return None
    lat, lon, alt = state.home
    return mavlink.MAVLink_home_position_message(
        int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)), 0.0, 0.0, 0.0,
        [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, int(state.sim_time_s * 1e6))


TELEMETRY: Mapping[int, Builder] = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: heartbeat,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: sys_status,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: extended_sys_state,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: global_position_int,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: local_position_ned,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: attitude,
    mavlink.MAVLINK_MSG_ID_VFR_HUD: vfr_hud,
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: gps_raw_int,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: battery_status,
    mavlink.MAVLINK_MSG_ID_MISSION_CURRENT: mission_current,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: home_position,
}


# ---------------------------------------------------------------------- on request


def autopilot_version(airframe: Airframe) -> Any:
    """AUTOPILOT_VERSION: PX4 1.15.0 and `CAPABILITIES`, a UID fixed by the system id."""
    uid = zlib.crc32(f"yardscan-sitl-{airframe.system_id}".encode())
    return mavlink.MAVLink_autopilot_version_message(CAPABILITIES, PX4_VERSION, 0, 0, 0, [0] * 8, [0] * 8,
                                                     [0] * 8, 0, 0, uid)


def param_value(name: str, value: float, names: Sequence[str]) -> Any:
    """PARAM_VALUE of `name` among `names` (the vehicle's parameters, sorted: that order is the
    index). PX4's integer parameters go bytewise inside the float; the others, including the SIH
    battery parameters beside `px4.PARAMS`, as REAL32."""
    if name in PARAMS:
        raw, param_type = encode_param_value(name, value)
    else:
        raw, param_type = float(value), mavlink.MAV_PARAM_TYPE_REAL32
    return mavlink.MAVLink_param_value_message(name.encode(), raw, param_type, len(names), names.index(name))


def command_ack(command: int, result: int, target_system: int, target_component: int) -> Any:
    return mavlink.MAVLink_command_ack_message(command, result, 0, 0, target_system, target_component)


def timesync(time_s: float, ts1: int) -> Any:
    """The answer to a TIMESYNC request (tc1 == 0): our simulated time in ns, their ts1 echoed."""
    return mavlink.MAVLink_timesync_message(int(time_s * 1e9), ts1)


# ---------------------------------------------------------------------- events


def mission_item_reached(seq: int) -> Any:
    return mavlink.MAVLink_mission_item_reached_message(seq)


def camera_trigger(time_s: float, seq: int) -> Any:
    return mavlink.MAVLink_camera_trigger_message(int(time_s * 1e6), seq)


def statustext(severity: int, text: str, last_id: int) -> tuple[list[Any], int]:
    """STATUSTEXT messages for `text` and the chunk id now last used.

    Up to 50 bytes: one message, id 0, and `last_id` stays. Longer: MAVLink 2 chunks of 50
    bytes under the next id (1..65535, wrapping), ``chunk_seq`` counting from 0, ended by a short
    (if need be empty) chunk. Non-ASCII characters become ``?``.
    """
    data = text.encode("ascii", errors="replace")
    if len(data) <= STATUSTEXT_CHUNK:
        return [mavlink.MAVLink_statustext_message(severity, data)], last_id
    text_id = last_id % 65535 + 1
    chunks = [data[i:i + STATUSTEXT_CHUNK] for i in range(0, len(data), STATUSTEXT_CHUNK)]
    if len(chunks[-1]) == STATUSTEXT_CHUNK:
        chunks.append(b"")  # a short chunk ends the text
    return [mavlink.MAVLink_statustext_message(severity, chunk, text_id, seq)
            for seq, chunk in enumerate(chunks)], text_id
