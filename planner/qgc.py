"""QGroundControl .plan files (JSON, fileType "Plan", version 1, mission version 2).

The file holds exactly the items of `planner.mission` as QGC "SimpleItem"s: ``params`` are
param1..4 then x, y, z, with lat/lon as degrees (x/1e7, y/1e7, so a reader rounding ×1e7
gets the same integers back) for position frames and raw values for MAV_FRAME_MISSION, and
NaN written as null. MAVSDK's `import_qgroundcontrol_mission` also needs the (empty)
``geoFence`` and ``rallyPoints`` sections, both version 2.
"""

from __future__ import annotations

import json
import math
import os
from typing import Any, Sequence

# The v2 dialect module directly: importing mavutil here would fix the whole process's
# pymavlink to MAVLink 1 before the scanner's reader could ask for MAVLink 2.
from pymavlink.dialects.v20 import common as mav

from planner.mission import MissionItem


def _num(v: float) -> float | None:
    return None if isinstance(v, float) and math.isnan(v) else v


def qgc_item(item: MissionItem) -> dict[str, Any]:
    if item.is_position:
        xyz: list[float | int | None] = [item.x / 1e7, item.y / 1e7, item.z]
    else:
        xyz = [item.x, item.y, item.z]
    out: dict[str, Any] = {
        "type": "SimpleItem",
        "autoContinue": bool(item.autocontinue),
        "command": int(item.command),
        "doJumpId": item.seq + 1,
        "frame": int(item.frame),
        "params": [_num(item.param1), _num(item.param2), _num(item.param3), _num(item.param4), *xyz],
    }
    if item.is_position:
        out.update({"AMSLAltAboveTerrain": None, "Altitude": item.z, "AltitudeMode": 1})
    return out


def qgc_plan(items: Sequence[MissionItem], home_lat: float, home_lon: float, speed_m_s: float,
             home_alt_amsl_m: float = 0.0) -> dict[str, Any]:
    """The .plan document for `items`, flown by a PX4 multirotor from `home` (the dock)."""
    return {
        "fileType": "Plan",
        "version": 1,
        "groundStation": "yardscan",
        "mission": {
            "version": 2,
            "firmwareType": mav.MAV_AUTOPILOT_PX4,
            "vehicleType": mav.MAV_TYPE_QUADROTOR,
            "globalPlanAltitudeMode": 1,
            "cruiseSpeed": speed_m_s,
            "hoverSpeed": speed_m_s,
            "plannedHomePosition": [home_lat, home_lon, home_alt_amsl_m],
            "items": [qgc_item(i) for i in items],
        },
        "geoFence": {"version": 2, "circles": [], "polygons": []},
        "rallyPoints": {"version": 2, "points": []},
    }


def qgc_plan_text(doc: dict[str, Any]) -> str:
    return json.dumps(doc, indent=2, allow_nan=False) + "\n"


def write_qgc_plan(path: str | os.PathLike[str], doc: dict[str, Any]) -> None:
    """Write a .plan document atomically."""
    from yardcore.atomic_io import write_text_atomic
    write_text_atomic(path, qgc_plan_text(doc))
