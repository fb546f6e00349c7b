"""A sortie as MAVLink mission items: the one source for .plan files and vehicle uploads.

Item layout of every sortie mission (seq = position in the list)::

    seq 0            MAV_CMD_NAV_TAKEOFF        at the dock, to the sweep altitude
    seq 1            MAV_CMD_DO_CHANGE_SPEED    ground speed = speed_m_s
    seq 2 … 2+n−1    MAV_CMD_NAV_WAYPOINT       sortie waypoint j at seq j + MISSION_SEQ_OFFSET
    seq 2+n          MAV_CMD_NAV_LAND           at the dock   (or NAV_RETURN_TO_LAUNCH)

so plan waypoint index j (in plan.json's ``sorties[i].waypoints``) and mission seq s map by
``s = j + MISSION_SEQ_OFFSET`` (`seq_for_waypoint`, `waypoint_for_seq`). The sortie's first and
last waypoints lie above the dock, so the landing follows the planned, obstacle-free return.

Position items use MAV_FRAME_GLOBAL_RELATIVE_ALT (altitude above the dock, as QGroundControl
writes it) with x = round(lat·1e7), y = round(lon·1e7), as in MISSION_ITEM_INT; the others use
MAV_FRAME_MISSION with x = y = 0. A NaN yaw lets the autopilot face along the track, which
keeps the camera's long side across it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

# The v2 dialect module directly: importing mavutil here would fix the whole process's
# pymavlink to MAVLink 1 before the scanner's reader could ask for MAVLink 2.
from pymavlink.dialects.v20 import common as mav

from planner.model import XY, Sortie
from yardcore.geodesy import LocalFrame

MISSION_SEQ_OFFSET = 2
DEFAULT_ACCEPTANCE_RADIUS_M = 1.0
EndAction = Literal["land", "rtl"]


@dataclass(frozen=True)
class MissionItem:
    """One MAVLink MISSION_ITEM_INT, field for field (`current` is left to the uploader)."""

    seq: int
    frame: int
    command: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    autocontinue: int = 1
    mission_type: int = mav.MAV_MISSION_TYPE_MISSION

    @property
    def lat_deg(self) -> float:
        return self.x / 1e7

    @property
    def lon_deg(self) -> float:
        return self.y / 1e7

    @property
    def is_position(self) -> bool:
        return self.frame != mav.MAV_FRAME_MISSION


def seq_for_waypoint(waypoint_index: int) -> int:
    """Mission seq of plan waypoint `waypoint_index` of a sortie."""
    return waypoint_index + MISSION_SEQ_OFFSET


def waypoint_for_seq(seq: int, n_waypoints: int) -> int | None:
    """Plan waypoint index flown at mission seq `seq`; None for takeoff, speed and landing."""
    j = seq - MISSION_SEQ_OFFSET
    return j if 0 <= j < n_waypoints else None


def _int7(deg: float) -> int:
    return int(round(deg * 1e7))


def sortie_mission_items(sortie: Sortie, frame: LocalFrame, dock_xy: XY, speed_m_s: float,
                         altitude_m: float, end: EndAction = "land",
                         acceptance_radius_m: float = DEFAULT_ACCEPTANCE_RADIUS_M) -> list[MissionItem]:
    """The mission items of one sortie (see the module doc for the layout). Pure."""
    rel = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT
    dock_lon, dock_lat = (float(v) for v in frame.to_wgs84(dock_xy[0], dock_xy[1]))
    xs = [w.x_m for w in sortie.waypoints]
    ys = [w.y_m for w in sortie.waypoints]
    lons, lats = frame.to_wgs84(xs, ys)
    items = [
        MissionItem(0, rel, mav.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 0.0, math.nan,
                    _int7(dock_lat), _int7(dock_lon), float(altitude_m)),
        MissionItem(1, mav.MAV_FRAME_MISSION, mav.MAV_CMD_DO_CHANGE_SPEED,
                    float(mav.SPEED_TYPE_GROUNDSPEED), float(speed_m_s), -1.0, 0.0, 0, 0, 0.0),
    ]
    for j, (lat, lon) in enumerate(zip(lats, lons)):
        items.append(MissionItem(seq_for_waypoint(j), rel, mav.MAV_CMD_NAV_WAYPOINT, 0.0,
                                 float(acceptance_radius_m), 0.0, math.nan,
                                 _int7(float(lat)), _int7(float(lon)), float(altitude_m)))
    seq = len(items)
    if end == "land":
        items.append(MissionItem(seq, rel, mav.MAV_CMD_NAV_LAND, 0.0, 0.0, 0.0, math.nan,
                                 _int7(dock_lat), _int7(dock_lon), 0.0))
    elif end == "rtl":
        items.append(MissionItem(seq, mav.MAV_FRAME_MISSION, mav.MAV_CMD_NAV_RETURN_TO_LAUNCH,
                                 0.0, 0.0, 0.0, 0.0, 0, 0, 0.0))
    else:
        raise ValueError(f"end must be 'land' or 'rtl', got {end!r}")
    return items
