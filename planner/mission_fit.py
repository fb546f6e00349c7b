"""The fit between a sortie and the mission PX4 flies: what is uploaded, and how PX4's answers map back.

A sortie becomes mission items in `planner.mission`; this module holds what the executor
(`planner.fly`) decides about those items, none of it touching the vehicle:

* **Before the upload**, `fit_first_waypoint` makes the mission pass PX4's MIS_DIST_1WP check
  from where the vehicle stands (the take-off moved to the vehicle, transit waypoints inserted
  on the straight line to the first waypoint).
* **After the upload**, `mission_mismatch` says why the mission read back differs from the one
  sent (frames that mean the same to PX4, float32 rounding allowed), and `mission_fingerprint`
  is the digest the flight state keeps, so that a restart can tell whether the mission on the
  vehicle is still the active sortie's.
* **In flight**, `map_items_to_waypoints` maps each mission item to the sortie waypoint it
  flies to (inserted transits map to none), `waypoint_seq` the other way round, and
  `fresh_reached` drops PX4's once-a-second repeats of MISSION_ITEM_REACHED and stale seqs.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
from collections.abc import Iterable, Sequence

from planner.errors import VehicleError
from planner.mission import MissionItem
from planner.model import XY, Sortie
from yardcore.geodesy import LocalFrame

MAV_CMD_NAV_WAYPOINT = 16
MAV_CMD_NAV_RETURN_TO_LAUNCH = 20
MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_TAKEOFF = 22
POSITIONAL_COMMANDS = frozenset({MAV_CMD_NAV_WAYPOINT, MAV_CMD_NAV_LAND, MAV_CMD_NAV_TAKEOFF})
# MAVLink frames that mean the same to PX4 (float vs int coordinates).
_FRAME_ALIASES = {5: 0, 6: 3, 11: 10}

MIS_DIST_1WP_FILL = 0.8  # inserted transit waypoints are spaced at 80 % of MIS_DIST_1WP
MAX_APPROACH_M = 2000.0  # a vehicle farther than this from the first waypoint is not at the dock
WAYPOINT_MATCH_M = 0.5


def fresh_reached(last_seq: int, seqs: Iterable[int]) -> list[int]:
    """The sequence numbers in `seqs` that move progress forward, in order.

    PX4 repeats MISSION_ITEM_REACHED for the last item about once a second; a repeat, or any
    seq at or below one already handled, is dropped.
    """
    out = []
    for seq in seqs:
        if seq > last_seq:
            out.append(seq)
            last_seq = seq
    return out


def map_items_to_waypoints(items: Sequence[MissionItem], sortie: Sortie, frame: LocalFrame
                           ) -> list[int | None]:
    """For each mission item, the index in `sortie.waypoints` it flies to (None: no waypoint).

    NAV_WAYPOINT items are matched to the sortie's waypoints in order by position, so items the
    executor inserted (MIS_DIST_1WP transits) map to None.
    """
    out: list[int | None] = []
    nxt = 0
    for item in items:
        idx = None
        if item.command == MAV_CMD_NAV_WAYPOINT:
            x, y = _item_xy(item, frame)
            for j in range(nxt, len(sortie.waypoints)):
                w = sortie.waypoints[j]
                if math.hypot(w.x_m - x, w.y_m - y) <= WAYPOINT_MATCH_M:
                    idx, nxt = j, j + 1
                    break
        out.append(idx)
    return out


def waypoint_seq(seq_map: Sequence[int | None], waypoint_index: int) -> int:
    """The mission seq of the sortie's waypoint `waypoint_index` in `seq_map` (as made by
    `map_items_to_waypoints`); -1 if it is negative (none reached) or not in the mission."""
    if waypoint_index < 0:
        return -1
    for seq, j in enumerate(seq_map):
        if j == waypoint_index:
            return seq
    return -1


def _item_xy(item: MissionItem, frame: LocalFrame) -> XY:
    x, y = frame.to_local(item.y / 1e7, item.x / 1e7)
    return float(x), float(y)


def _frame_key(frame: int) -> int:
    return _FRAME_ALIASES.get(frame, frame)


def _close(a: float, b: float) -> bool:
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    return math.isclose(a, b, rel_tol=1e-5, abs_tol=1e-3)


def mission_mismatch(sent: Sequence[MissionItem], stored: Sequence[MissionItem]) -> str | None:
    """Why the mission read back from the vehicle differs from the one sent (None: it matches).

    Coordinates must match exactly (they are integers); floats within float32 rounding. The
    frame and the position are compared only for items that have a position.
    """
    if len(sent) != len(stored):
        return f"{len(sent)} items sent, {len(stored)} stored"
    for a, b in zip(sent, stored, strict=True):
        if a.seq != b.seq or a.command != b.command:
            return f"item {a.seq}: command {a.command} sent, {b.command} stored at seq {b.seq}"
        if a.command in POSITIONAL_COMMANDS:
            if _frame_key(a.frame) != _frame_key(b.frame):
                return f"item {a.seq}: frame {a.frame} sent, {b.frame} stored"
            if (a.x, a.y) != (b.x, b.y) or not _close(a.z, b.z):
                return f"item {a.seq}: position differs"
        params = ((a.param1, b.param1), (a.param2, b.param2), (a.param3, b.param3),
                  (a.param4, b.param4))
        if a.command != MAV_CMD_NAV_RETURN_TO_LAUNCH and not all(_close(p, q) for p, q in params):
            return f"item {a.seq}: parameters differ"
    return None


def mission_fingerprint(items: Sequence[MissionItem]) -> str:
    """A digest of what a mission flies, stable across upload/download rounding."""
    h = hashlib.sha256()
    for i in items:
        h.update(f"{i.command}:{i.x}:{i.y}:{round(float(i.z), 1)};".encode())
    return h.hexdigest()[:16]


def fit_first_waypoint(items: Sequence[MissionItem], vehicle_xy: XY, frame: LocalFrame,
                       max_dist_m: float | None) -> tuple[list[MissionItem], int]:
    """Make the mission pass PX4's MIS_DIST_1WP check from where the vehicle stands.

    PX4 refuses to start a mission whose first waypoint lies farther than MIS_DIST_1WP from
    the vehicle. If it does, the takeoff is moved to the vehicle's position and transit
    waypoints at the first waypoint's altitude are inserted on the straight line towards it,
    spaced at 80 % of MIS_DIST_1WP. Returns the new items (renumbered) and how many were
    inserted. Raises `VehicleError` if the vehicle is farther than `MAX_APPROACH_M`.
    """
    items = list(items)
    if not max_dist_m or max_dist_m <= 0:
        return items, 0
    first = next((k for k, i in enumerate(items) if i.command == MAV_CMD_NAV_WAYPOINT), None)
    if first is None:
        return items, 0
    fx, fy = _item_xy(items[first], frame)
    dist_m = math.hypot(fx - vehicle_xy[0], fy - vehicle_xy[1])
    if dist_m <= max_dist_m:
        return items, 0
    if dist_m > MAX_APPROACH_M:
        raise VehicleError(f"the vehicle is {dist_m:.0f} m from the sortie's first waypoint "
                           f"(MIS_DIST_1WP {max_dist_m:.0f} m): is it at the dock?")
    n = math.ceil(dist_m / (max_dist_m * MIS_DIST_1WP_FILL)) - 1
    lon, lat = frame.to_wgs84(vehicle_xy[0], vehicle_xy[1])
    vx, vy = round(float(lat) * 1e7), round(float(lon) * 1e7)
    inserted = []
    for k in range(1, n + 1):
        t = k / (n + 1)
        ilon, ilat = frame.to_wgs84(vehicle_xy[0] + (fx - vehicle_xy[0]) * t,
                                    vehicle_xy[1] + (fy - vehicle_xy[1]) * t)
        inserted.append(dataclasses.replace(items[first], x=round(float(ilat) * 1e7),
                                            y=round(float(ilon) * 1e7)))
    out = []
    for k, item in enumerate(items):
        if k == first:
            out.extend(inserted)
        if item.command == MAV_CMD_NAV_TAKEOFF:
            item = dataclasses.replace(item, x=vx, y=vy)
        out.append(item)
    return [dataclasses.replace(i, seq=s) for s, i in enumerate(out)], n
