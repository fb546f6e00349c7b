"""PX4 v1.15 conventions: custom flight modes, parameters, mission item rules, feasibility.

Pure data and functions; the autopilot and the MAVLink edge both build on them.

PX4 packs its flight mode into HEARTBEAT.custom_mode as ``main_mode << 16 | sub_mode << 24``
(``px4_custom_mode.h``); MAVSDK decodes it that way when the heartbeat says MAV_AUTOPILOT_PX4.
"""

from __future__ import annotations

import enum
import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from yardcore.geodesy import latlon_to_offset


class Px4Mode(enum.Enum):
    """PX4 flight modes as (main_mode, sub_mode), named as PX4's commander prints them."""

    MANUAL = (1, 0)
    ALTCTL = (2, 0)
    POSCTL = (3, 0)
    AUTO_TAKEOFF = (4, 2)
    AUTO_LOITER = (4, 3)
    AUTO_MISSION = (4, 4)
    AUTO_RTL = (4, 5)
    AUTO_LAND = (4, 6)

    @property
    def custom_mode(self) -> int:
        main, sub = self.value
        return (main << 16) | (sub << 24)

    @property
    def label(self) -> str:
        return self.name.replace("_", ".", 1) if self.name.startswith("AUTO_") else self.name

    @property
    def is_auto(self) -> bool:
        return self.value[0] == 4

    @classmethod
    def from_custom(cls, main_mode: int, sub_mode: int) -> Px4Mode | None:
        """The mode for a DO_SET_MODE request, or None when it is not one PX4 offers here."""
        if main_mode != 4:
            sub_mode = 0
        for mode in cls:
            if mode.value == (main_mode, sub_mode):
                return mode
        return None

    @classmethod
    def from_custom_mode(cls, custom_mode: int) -> Px4Mode | None:
        """Decode HEARTBEAT.custom_mode (the scanner daemon's view)."""
        return cls.from_custom((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)


@dataclass(frozen=True)
class ParamSpec:
    default: float
    is_int: bool = False


# Parameters PX4 v1.15 uses for what this simulator models. COM_LOW_BAT_ACT defaults to 3
# (return at critical, land at emergency) instead of PX4's 0 (warn only): see vehicle.md.
PARAMS: dict[str, ParamSpec] = {
    "BAT_CRIT_THR": ParamSpec(0.07),
    "BAT_EMERGEN_THR": ParamSpec(0.05),
    "BAT_LOW_THR": ParamSpec(0.15),
    "BAT_N_CELLS": ParamSpec(4, is_int=True),
    "COM_DISARM_LAND": ParamSpec(2.0),
    "COM_DISARM_PRFLT": ParamSpec(10.0),
    "COM_LOW_BAT_ACT": ParamSpec(3, is_int=True),
    "MAV_SYS_ID": ParamSpec(1, is_int=True),
    "MIS_DIST_1WP": ParamSpec(900.0),
    "MIS_TAKEOFF_ALT": ParamSpec(2.5),
    "MPC_ACC_HOR": ParamSpec(3.0),
    "MPC_LAND_ALT1": ParamSpec(10.0),
    "MPC_LAND_SPEED": ParamSpec(0.7),
    "MPC_TKO_SPEED": ParamSpec(1.5),
    "MPC_XY_CRUISE": ParamSpec(5.0),
    "MPC_XY_VEL_MAX": ParamSpec(12.0),
    "MPC_YAWRAUTO_MAX": ParamSpec(45.0),
    "MPC_Z_V_AUTO_DN": ParamSpec(1.5),
    "MPC_Z_V_AUTO_UP": ParamSpec(3.0),
    "NAV_ACC_RAD": ParamSpec(2.0),
    "NAV_DLL_ACT": ParamSpec(0, is_int=True),
    "NAV_MC_ALT_RAD": ParamSpec(0.8),
    "RTL_RETURN_ALT": ParamSpec(30.0),
}


def encode_param_value(name: str, value: float) -> tuple[float, int]:
    """(PARAM_VALUE.param_value, param_type). PX4 sends integers bytewise inside the float."""
    if PARAMS[name].is_int:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0], mavlink.MAV_PARAM_TYPE_INT32
    return float(value), mavlink.MAV_PARAM_TYPE_REAL32


def decode_param_value(name: str, raw: float, param_type: int) -> float | None:
    """The value a PARAM_SET asks for, or None when its type does not match the parameter."""
    if PARAMS[name].is_int:
        if param_type not in (mavlink.MAV_PARAM_TYPE_INT32, mavlink.MAV_PARAM_TYPE_UINT32,
                              mavlink.MAV_PARAM_TYPE_INT8, mavlink.MAV_PARAM_TYPE_UINT8,
                              mavlink.MAV_PARAM_TYPE_INT16, mavlink.MAV_PARAM_TYPE_UINT16):
            return None
        return float(struct.unpack("<i", struct.pack("<f", raw))[0])
    if param_type != mavlink.MAV_PARAM_TYPE_REAL32 or not math.isfinite(raw):
        return None
    return float(raw)


@dataclass(frozen=True)
class MissionItem:
    """One MISSION_ITEM_INT as stored on the vehicle (x, y in degE7 for global frames)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION

    @property
    def lat_deg(self) -> float:
        return self.x * 1e-7

    @property
    def lon_deg(self) -> float:
        return self.y * 1e-7

    @property
    def has_position(self) -> bool:
        return self.frame in GLOBAL_FRAMES and (self.x != 0 or self.y != 0)

    @property
    def relative_alt(self) -> bool:
        return self.frame in RELATIVE_FRAMES


GLOBAL_FRAMES = frozenset({
    mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
})
RELATIVE_FRAMES = frozenset({mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})
NAV_POSITION_COMMANDS = frozenset({
    mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_CMD_NAV_LAND,
})
DO_COMMANDS = frozenset({mavlink.MAV_CMD_DO_CHANGE_SPEED, mavlink.MAV_CMD_DO_SET_CAM_TRIGG_DIST})
FENCE_COMMANDS = frozenset({
    mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
    mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,
})
RALLY_COMMANDS = frozenset({mavlink.MAV_CMD_NAV_RALLY_POINT})
MISSION_TYPES = (mavlink.MAV_MISSION_TYPE_MISSION, mavlink.MAV_MISSION_TYPE_FENCE, mavlink.MAV_MISSION_TYPE_RALLY)


def validate_item(item: MissionItem) -> int:
    """MAV_MISSION_ACCEPTED, or the MAV_MISSION_RESULT PX4 answers an upload of this item with."""
    if item.mission_type == mavlink.MAV_MISSION_TYPE_FENCE:
        allowed = FENCE_COMMANDS
    elif item.mission_type == mavlink.MAV_MISSION_TYPE_RALLY:
        allowed = RALLY_COMMANDS
    elif item.mission_type == mavlink.MAV_MISSION_TYPE_MISSION:
        allowed = NAV_POSITION_COMMANDS | DO_COMMANDS | {mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH}
    else:
        return mavlink.MAV_MISSION_UNSUPPORTED
    if item.frame not in GLOBAL_FRAMES and item.frame != mavlink.MAV_FRAME_MISSION:
        return mavlink.MAV_MISSION_UNSUPPORTED_FRAME  # terrain, local and body frames
    if item.command not in allowed:
        return mavlink.MAV_MISSION_UNSUPPORTED
    if item.command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH and item.frame != mavlink.MAV_FRAME_MISSION:
        return mavlink.MAV_MISSION_UNSUPPORTED
    if item.command in NAV_POSITION_COMMANDS | FENCE_COMMANDS | RALLY_COMMANDS:
        if item.frame not in GLOBAL_FRAMES:
            return mavlink.MAV_MISSION_UNSUPPORTED_FRAME
        if not math.isfinite(item.z) or abs(item.x) > 900_000_000 or abs(item.y) > 1_800_000_000:
            return mavlink.MAV_MISSION_INVALID
    return mavlink.MAV_MISSION_ACCEPTED


def first_waypoint_distance_m(items: Sequence[MissionItem], lat_deg: float, lon_deg: float) -> float | None:
    """Horizontal distance from (lat, lon) to the mission's first positioned item, if any."""
    for item in items:
        if item.command in NAV_POSITION_COMMANDS and item.has_position:
            east, north = latlon_to_offset(lat_deg, lon_deg, item.lat_deg, item.lon_deg)
            return math.hypot(east, north)
    return None


def feasibility_error(items: Sequence[MissionItem], lat_deg: float, lon_deg: float, params: dict[str, float]
                      ) -> str | None:
    """Why PX4's mission feasibility checker refuses this mission from here, or None."""
    if not items:
        return "No valid mission available"
    limit = params["MIS_DIST_1WP"]
    distance = first_waypoint_distance_m(items, lat_deg, lon_deg)
    if limit > 0 and distance is not None and distance > limit:
        return f"First waypoint too far away: {distance:.0f} m, {limit:.0f} m max"
    return None
