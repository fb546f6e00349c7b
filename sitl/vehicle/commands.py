"""What the simulated PX4 does with COMMAND_LONG/COMMAND_INT, SET_MODE and the parameter protocol.

Sans-I/O, like `mission_protocol`: a decoded message in, the `Autopilot` acted on through its
command methods, and the reply out (a MAV_RESULT for COMMAND_ACK plus the messages that follow
it, or PARAM_VALUEs). No sockets and no clocks: the server (`sitl.vehicle.server`) sends the
replies on the link the request came in on, after the events the command produced, and applies
a message-interval change to its send schedule.

* Commands, as PX4 answers them: ARM_DISARM (param2 21196 forces), DO_SET_MODE, NAV_TAKEOFF
  (param7 altitude AMSL, MIS_TAKEOFF_ALT when NaN), NAV_LAND, NAV_RETURN_TO_LAUNCH,
  MISSION_START (param1 the first item), DO_SET_MISSION_CURRENT (answered with MISSION_CURRENT
  too), DO_REPOSITION, DO_CHANGE_SPEED, DO_SET_HOME, SET_MESSAGE_INTERVAL, REQUEST_MESSAGE,
  REQUEST_AUTOPILOT_CAPABILITIES and GET_HOME_POSITION; anything else is UNSUPPORTED. A
  COMMAND_INT's x and y are degrees × 1e7, its z param7. Commands for another component are
  ignored (no ACK).
* SET_MODE and DO_SET_MODE take PX4's custom main and sub mode; without CUSTOM_MODE_ENABLED, or
  for a mode PX4 does not have, UNSUPPORTED. AUTO.TAKEOFF is a takeoff to MIS_TAKEOFF_ALT.
* Parameters: PARAM_REQUEST_LIST answers every parameter in name order (that order is the
  index), PARAM_REQUEST_READ by index or name, PARAM_SET sets a value of the right type and
  answers with the value now held. PX4 stays silent about parameters it does not have, and a
  PARAM_SET of the wrong type leaves the value as it was.
"""

from __future__ import annotations

import math
from collections.abc import Collection
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from sitl.vehicle import messages
from sitl.vehicle.autopilot import ACCEPTED, DENIED, FORCE_MAGIC, UNSUPPORTED, Autopilot
from sitl.vehicle.messages import COMPONENT_ID, Airframe
from sitl.vehicle.px4 import PARAMS, Px4Mode, decode_param_value

# REQUEST_MESSAGE's older single-purpose forms: the message each one asks for.
_REQUESTS = {
    mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
    mavlink.MAV_CMD_GET_HOME_POSITION: mavlink.MAVLINK_MSG_ID_HOME_POSITION,
}


@dataclass(frozen=True)
class IntervalChange:
    """SET_MESSAGE_INTERVAL for one streamed message, as MAVLink means `interval_us`:
    < 0 stops the stream, 0 restores its default rate, > 0 is the interval in microseconds."""

    msg_id: int
    interval_us: float


@dataclass(frozen=True)
class CommandReply:
    """The answer to one command: the COMMAND_ACK result, the messages sent after the ACK, and
    the schedule change (SET_MESSAGE_INTERVAL) the server applies."""

    result: int
    messages: tuple[Any, ...] = ()
    interval: IntervalChange | None = None


def command_params(msg: Any) -> tuple[float, ...]:
    """param1..param7 of a COMMAND_LONG or COMMAND_INT; a COMMAND_INT's x and y in degrees."""
    if msg.get_type() == "COMMAND_INT":
        return msg.param1, msg.param2, msg.param3, msg.param4, msg.x * 1e-7, msg.y * 1e-7, msg.z
    return msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7


def handle_command(core: Autopilot, airframe: Airframe, msg: Any, streamed: Collection[int]) -> CommandReply | None:
    """Carry out a COMMAND_LONG or COMMAND_INT; None when it is for another component.

    `streamed` are the ids of the messages the server streams: those SET_MESSAGE_INTERVAL
    accepts and REQUEST_MESSAGE sends (built from `messages.TELEMETRY`), besides AUTOPILOT_VERSION.
    """
    if getattr(msg, "target_component", 0) not in (0, COMPONENT_ID):
        return None
    return _execute(core, airframe, msg.command, command_params(msg), streamed)


def _execute(core: Autopilot, airframe: Airframe, command: int, p: tuple[float, ...],
             streamed: Collection[int]) -> CommandReply:
    if command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
        force = abs(p[1] - FORCE_MAGIC) < 0.5
        return CommandReply(core.arm(force) if p[0] > 0.5 else core.disarm(force))
    if command == mavlink.MAV_CMD_DO_SET_MODE:
        return CommandReply(set_custom_mode(core, int(p[0]), int(p[1]), int(p[2])))
    if command == mavlink.MAV_CMD_NAV_TAKEOFF:
        return CommandReply(core.takeoff(p[6]))
    if command == mavlink.MAV_CMD_NAV_LAND:
        return CommandReply(core.set_mode(Px4Mode.AUTO_LAND))
    if command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
        return CommandReply(core.set_mode(Px4Mode.AUTO_RTL))
    if command == mavlink.MAV_CMD_MISSION_START:
        if math.isfinite(p[0]) and p[0] > 0 and not core.set_current_item(int(p[0])):
            return CommandReply(DENIED)
        return CommandReply(core.set_mode(Px4Mode.AUTO_MISSION))
    if command == mavlink.MAV_CMD_DO_SET_MISSION_CURRENT:
        ok = core.set_current_item(int(p[0])) if math.isfinite(p[0]) and p[0] >= 0 else False
        return CommandReply(ACCEPTED if ok else DENIED, (messages.mission_current(core.snapshot(), airframe),))
    if command == mavlink.MAV_CMD_DO_REPOSITION:
        return CommandReply(core.reposition(p[4], p[5], p[6]))
    if command == mavlink.MAV_CMD_DO_CHANGE_SPEED:
        return CommandReply(core.set_speed(p[1]))
    if command == mavlink.MAV_CMD_DO_SET_HOME:
        return CommandReply(core.set_home_here() if p[0] > 0.5 else core.set_home(p[4], p[5], p[6]))
    if command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
        msg_id = int(p[0])
        if msg_id not in streamed:
            return CommandReply(UNSUPPORTED)
        return CommandReply(ACCEPTED, interval=IntervalChange(msg_id, p[1]))
    if command == mavlink.MAV_CMD_REQUEST_MESSAGE or command in _REQUESTS:
        msg_id = _REQUESTS.get(command, int(p[0]))
        reply = requested_message(core, airframe, msg_id, streamed)
        if reply is None:
            return CommandReply(DENIED if msg_id in streamed else UNSUPPORTED)
        return CommandReply(ACCEPTED, (reply,))
    return CommandReply(UNSUPPORTED)


def requested_message(core: Autopilot, airframe: Airframe, msg_id: int, streamed: Collection[int]) -> Any | None:
    """The message REQUEST_MESSAGE asks for, None when there is none to send (yet)."""
    if msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
        return messages.autopilot_version(airframe)
    if msg_id not in streamed:
        return None
    return messages.TELEMETRY[msg_id](core.snapshot(), airframe)


def set_custom_mode(core: Autopilot, base_mode: int, main_mode: int, sub_mode: int) -> int:
    """SET_MODE / DO_SET_MODE with PX4's custom mode; the MAV_RESULT."""
    if not base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return UNSUPPORTED
    mode = Px4Mode.from_custom(main_mode, sub_mode)
    if mode is None:
        return UNSUPPORTED
    if mode is Px4Mode.AUTO_TAKEOFF:
        return core.takeoff()
    return core.set_mode(mode)


def handle_set_mode(core: Autopilot, msg: Any) -> int:
    """SET_MODE (no ACK on the wire): custom_mode is ``main << 16 | sub << 24``."""
    return set_custom_mode(core, msg.base_mode, (msg.custom_mode >> 16) & 0xFF, (msg.custom_mode >> 24) & 0xFF)


def handle_param(core: Autopilot, msg: Any) -> list[Any]:
    """The PARAM_VALUEs answering a PARAM_REQUEST_LIST, PARAM_REQUEST_READ or PARAM_SET."""
    kind = msg.get_type()
    names = sorted(core.param_specs)
    if kind == "PARAM_REQUEST_LIST":
        return [messages.param_value(name, core.params[name], names) for name in names]
    if kind == "PARAM_REQUEST_READ":
        name = names[msg.param_index] if 0 <= msg.param_index < len(names) else msg.param_id
    elif kind == "PARAM_SET":
        name = msg.param_id
        if name in core.param_specs:
            value = decode_param(name, msg.param_value, msg.param_type)
            if value is not None:
                core.set_param(name, value)
    else:
        return []
    if name not in core.param_specs:  # PX4 stays silent about parameters it does not have
        return []
    return [messages.param_value(name, core.params[name], names)]


def decode_param(name: str, raw: float, param_type: int) -> float | None:
    """`px4.decode_param_value`, also for the SIH battery parameters beside `px4.PARAMS` (floats)."""
    if name in PARAMS:
        return decode_param_value(name, raw, param_type)
    return float(raw) if param_type == mavlink.MAV_PARAM_TYPE_REAL32 and math.isfinite(raw) else None
