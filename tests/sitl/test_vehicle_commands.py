"""The vehicle's command and parameter handling (`sitl.vehicle.commands`), without sockets: decoded
COMMAND_LONG/COMMAND_INT, SET_MODE and PARAM_* messages against an `Autopilot`."""

from __future__ import annotations

import struct
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink

from sitl.vehicle import commands, messages
from sitl.vehicle.autopilot import ACCEPTED, DENIED, TEMPORARILY_REJECTED, UNSUPPORTED, Autopilot
from sitl.vehicle.commands import IntervalChange
from sitl.vehicle.messages import Airframe
from sitl.vehicle.px4 import Px4Mode
from tests.sitl.conftest import HOME, core_config, ready_core

AIRFRAME = Airframe(origin_alt_m=HOME[2])
STREAMED = frozenset(messages.TELEMETRY)


def decoded(msg: Any) -> Any:
    """`msg` as the vehicle receives it from a ground station."""
    data = msg.pack(mavlink.MAVLink(None, srcSystem=245, srcComponent=190))
    return mavlink.MAVLink(None).parse_buffer(data)[0]


def command(cmd: int, *params: float, component: int = 1) -> Any:
    p = [*params, *[0.0] * (7 - len(params))]
    return decoded(mavlink.MAVLink_command_long_message(1, component, cmd, 0, *p))


def run(core: Autopilot, msg: Any) -> commands.CommandReply:
    reply = commands.handle_command(core, AIRFRAME, msg, STREAMED)
    assert reply is not None
    return reply


def test_a_command_for_another_component_is_not_answered() -> None:
    core = ready_core()
    assert commands.handle_command(core, AIRFRAME, command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1,
                                                           component=42), STREAMED) is None
    assert not core.armed


def test_arming_is_refused_during_the_warm_up_and_accepted_after_it() -> None:
    booting = Autopilot(core_config())
    assert run(booting, command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)).result == TEMPORARILY_REJECTED
    core = ready_core()
    assert run(core, command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)) == commands.CommandReply(ACCEPTED)
    assert core.armed


@pytest.mark.parametrize(("cmd", "params", "result"), [
    (12345, (), UNSUPPORTED),
    (mavlink.MAV_CMD_DO_SET_MODE, (0, 4, 4), UNSUPPORTED),  # no CUSTOM_MODE_ENABLED
    (mavlink.MAV_CMD_DO_SET_MODE, (1, 7, 0), UNSUPPORTED),  # offboard: not a mode here
    (mavlink.MAV_CMD_DO_SET_MODE, (1, 4, 5), ACCEPTED),  # RTL, while disarmed
    (mavlink.MAV_CMD_DO_SET_MODE, (1, 4, 4), DENIED),  # Mission, without a mission
    (mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, (5,), DENIED),  # no such item
    (mavlink.MAV_CMD_DO_CHANGE_SPEED, (1, -1.0), DENIED),
    (mavlink.MAV_CMD_DO_REPOSITION, (-1, 1, 0, 0, HOME[0], HOME[1], HOME[2] + 10), DENIED),  # on the ground
])
def test_command_results(cmd: int, params: tuple[float, ...], result: int) -> None:
    assert run(ready_core(), command(cmd, *params)).result == result


def test_set_mission_current_is_answered_with_mission_current_too() -> None:
    reply = run(ready_core(), command(mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, 0))
    assert reply.result == DENIED  # no mission stored
    assert [m.get_type() for m in reply.messages] == ["MISSION_CURRENT"]
    assert reply.messages[0].total == 65535


@pytest.mark.parametrize(("msg_id", "interval_us", "result", "change"), [
    (mavlink.MAVLINK_MSG_ID_ATTITUDE, 200_000.0, ACCEPTED, IntervalChange(mavlink.MAVLINK_MSG_ID_ATTITUDE, 200_000.0)),
    (mavlink.MAVLINK_MSG_ID_VFR_HUD, -1.0, ACCEPTED, IntervalChange(mavlink.MAVLINK_MSG_ID_VFR_HUD, -1.0)),
    (mavlink.MAVLINK_MSG_ID_SCALED_IMU, 0.0, UNSUPPORTED, None),  # not streamed
])
def test_set_message_interval(msg_id: int, interval_us: float, result: int, change: IntervalChange | None) -> None:
    reply = run(ready_core(), command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, interval_us))
    assert (reply.result, reply.interval, reply.messages) == (result, change, ())


@pytest.mark.parametrize(("core", "cmd", "params", "result", "reply_type"), [
    ("ready", mavlink.MAV_CMD_REQUEST_MESSAGE, (mavlink.MAVLINK_MSG_ID_HOME_POSITION,), ACCEPTED, "HOME_POSITION"),
    ("booting", mavlink.MAV_CMD_REQUEST_MESSAGE, (mavlink.MAVLINK_MSG_ID_HOME_POSITION,), DENIED, None),  # no home
    ("booting", mavlink.MAV_CMD_GET_HOME_POSITION, (), DENIED, None),
    ("ready", mavlink.MAV_CMD_GET_HOME_POSITION, (), ACCEPTED, "HOME_POSITION"),
    ("booting", mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, (1,), ACCEPTED, "AUTOPILOT_VERSION"),
    ("ready", mavlink.MAV_CMD_REQUEST_MESSAGE, (mavlink.MAVLINK_MSG_ID_BATTERY_STATUS,), ACCEPTED, "BATTERY_STATUS"),
    ("ready", mavlink.MAV_CMD_REQUEST_MESSAGE, (mavlink.MAVLINK_MSG_ID_SCALED_IMU,), UNSUPPORTED, None),
])
def test_request_message(core: str, cmd: int, params: tuple[float, ...], result: int, reply_type: str | None) -> None:
    autopilot = ready_core() if core == "ready" else Autopilot(core_config())
    reply = run(autopilot, command(cmd, *params))
    assert reply.result == result
    assert [m.get_type() for m in reply.messages] == ([reply_type] if reply_type else [])


def test_command_int_coordinates_are_degrees_e7() -> None:
    core = ready_core()
    assert run(core, command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, HOME[2] + 5)).result == ACCEPTED
    msg = decoded(mavlink.MAVLink_command_int_message(1, 1, 0, mavlink.MAV_CMD_DO_SET_HOME, 0, 0, 0, 0, 0, 0,
                                                      -338678500, 1512073200, 12.5))
    assert commands.command_params(msg)[4:] == pytest.approx((-33.86785, 151.20732, 12.5))
    assert run(core, msg).result == ACCEPTED
    assert core.home == pytest.approx((-33.86785, 151.20732, 12.5))


def test_set_mode_decodes_px4_custom_mode() -> None:
    core = ready_core()
    msg = decoded(mavlink.MAVLink_set_mode_message(1, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                                   Px4Mode.AUTO_RTL.custom_mode))
    assert commands.handle_set_mode(core, msg) == ACCEPTED
    assert core.mode is Px4Mode.AUTO_RTL


# ---------------------------------------------------------------------------- parameters


def _int_bytes(value: int) -> float:
    return struct.unpack("<f", struct.pack("<i", value))[0]


def test_param_request_list_answers_every_parameter_in_name_order() -> None:
    core = ready_core()
    replies = commands.handle_param(core, decoded(mavlink.MAVLink_param_request_list_message(1, 1)))
    names = sorted(core.param_specs)
    assert [m.param_id for m in replies] == names
    assert [m.param_index for m in replies] == list(range(len(names)))


@pytest.mark.parametrize(("msg", "answer"), [
    (mavlink.MAVLink_param_request_read_message(1, 1, b"", 0), "BAT_CRIT_THR"),  # by index
    (mavlink.MAVLink_param_request_read_message(1, 1, b"NAV_ACC_RAD", -1), "NAV_ACC_RAD"),
    (mavlink.MAVLink_param_request_read_message(1, 1, b"NO_SUCH", -1), None),  # PX4 stays silent
    (mavlink.MAVLink_param_set_message(1, 1, b"NO_SUCH", 1.0, mavlink.MAV_PARAM_TYPE_REAL32), None),
    (mavlink.MAVLink_param_value_message(b"NAV_ACC_RAD", 1.0, mavlink.MAV_PARAM_TYPE_REAL32, 1, 0), None),
])
def test_param_read(msg: Any, answer: str | None) -> None:
    replies = commands.handle_param(ready_core(), decoded(msg))
    assert [m.param_id for m in replies] == ([answer] if answer else [])


@pytest.mark.parametrize(("name", "raw", "param_type", "value"), [
    ("MPC_XY_CRUISE", 8.0, mavlink.MAV_PARAM_TYPE_REAL32, 8.0),
    ("MPC_XY_CRUISE", 8.0, mavlink.MAV_PARAM_TYPE_INT32, 5.0),  # wrong type: unchanged, answered
    ("COM_LOW_BAT_ACT", _int_bytes(2), mavlink.MAV_PARAM_TYPE_INT32, 2.0),  # bytewise int32
    ("COM_LOW_BAT_ACT", 2.0, mavlink.MAV_PARAM_TYPE_REAL32, 3.0),
])
def test_param_set(name: str, raw: float, param_type: int, value: float) -> None:
    core = ready_core()
    msg = decoded(mavlink.MAVLink_param_set_message(1, 1, name.encode(), raw, param_type))
    [reply] = commands.handle_param(core, msg)
    assert core.params[name] == value
    assert reply.param_id == name


def test_sih_parameters_are_floats_beside_px4s() -> None:
    core = ready_core(battery_model="px4-sih")
    msg = decoded(mavlink.MAVLink_param_set_message(1, 1, b"SIM_BAT_DRAIN", 144.0, mavlink.MAV_PARAM_TYPE_REAL32))
    [reply] = commands.handle_param(core, msg)
    assert core.params["SIM_BAT_DRAIN"] == 144.0
    assert (reply.param_value, reply.param_type) == (144.0, mavlink.MAV_PARAM_TYPE_REAL32)
    assert commands.decode_param("SIM_BAT_DRAIN", float("nan"), mavlink.MAV_PARAM_TYPE_REAL32) is None
