"""Mission state from MAVLink messages, and the pose nearest in time to a frame.

Pure: messages come in as plain dicts (pymavlink's ``msg.to_dict()``, keyed by field name
plus ``mavpackettype``), stamped with the receiver's monotonic clock. Nothing here touches a
socket; `scanner.mavlink_io` is the edge that feeds it.

What is tracked, and from which message:

* HEARTBEAT from the autopilot — ``armed`` (``base_mode`` bit MAV_MODE_FLAG_SAFETY_ARMED) and
  the PX4 flight ``mode`` decoded from ``custom_mode`` (main mode in bits 16–23, sub mode in
  bits 24–31, as in PX4's ``px4_custom_mode.h``). Each disarmed → armed edge starts a new
  sortie (1-based), unless a flight log says otherwise (see `MissionTracker.set_sortie`).
* EXTENDED_SYS_STATE — ``landed_state`` (ON_GROUND, IN_AIR, TAKEOFF, LANDING).
* MISSION_CURRENT — the item being flown to (``seq``) and the mission size (``total``).
* MISSION_ITEM_REACHED — the last item reached (PX4 repeats it about once a second; repeats are
  idempotent here).
* GLOBAL_POSITION_INT — lat/lon (1e-7 deg), altitude AMSL and above home (mm), heading
  ``hdg`` (cdeg, 65535 = unknown). The ground velocity is the displacement between positions
  (on the WGS84 ellipsoid, `yardcore.geodesy.latlon_to_offset`) over the receiver's clock.
* ATTITUDE — roll, pitch, yaw (rad); yaw gives the heading when ``hdg`` is unknown. The yaw
  rate is measured between consecutive ATTITUDE messages on the receiver's clock (not
  ``yawspeed``, which runs on vehicle time and so scales with a simulator's speed factor):
  it is what turns a camera-to-telemetry delay into a heading error.

Two clocks: every state is stamped with the receiver's monotonic time `t_s`; GLOBAL_POSITION_INT
also carries the vehicle's ``time_boot_ms``, kept as `MissionState.time_boot_ms`, so a frame
that names the vehicle time of its pose (a burnt-in timecode, `scanner.timecode`) can be
matched to that very sample (`MissionTracker.at_vehicle_time`) instead of by arrival time.

A frame's waypoint is the mission item the vehicle is flying towards when the frame was taken
(MISSION_CURRENT): the frame lies on the leg that ends at that item.

Which sender is the autopilot (`SenderLock`): a MAVLink network may carry other senders — a
second drone, a ground station, a spoofer — and their positions and mission progress must not
move this vehicle's. The lock takes the system/component given (``--sysid``/``--compid``), or
else the first sender whose HEARTBEAT says it is an autopilot (`is_autopilot_heartbeat`: a GCS
or any other non-flight component sends MAV_AUTOPILOT_INVALID); every other sender is ignored
and counted. A message whose fields are missing, of the wrong type, not finite or out of range
(`message_problem`) is refused by `MissionTracker.update` with `BadMessage`, state untouched.
"""

from __future__ import annotations

import bisect
import enum
import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

from scanner.errors import BadParameter, ScannerError
from yardcore.geodesy import latlon_to_offset

MAV_MODE_FLAG_SAFETY_ARMED = 0x80
MAV_AUTOPILOT_INVALID = 8
MAV_TYPE_GCS = 6
# Components that never fly the vehicle, even if one announced an autopilot: ground station,
# companion computer, gimbal, ADS-B receiver, camera.
NON_VEHICLE_TYPES = frozenset({MAV_TYPE_GCS, 18, 26, 27, 30})
UINT16_MAX = 0xFFFF

PX4_MAIN_MODES = {
    1: "MANUAL",
    2: "ALTCTL",
    3: "POSCTL",
    4: "AUTO",
    5: "ACRO",
    6: "OFFBOARD",
    7: "STABILIZED",
    8: "RATTITUDE",
}
PX4_AUTO_SUB_MODES = {
    1: "READY",
    2: "TAKEOFF",
    3: "LOITER",
    4: "MISSION",
    5: "RTL",
    6: "LAND",
    7: "RTGS",
    8: "FOLLOW_TARGET",
    9: "PRECLAND",
}
LANDED_STATES = {0: "UNDEFINED", 1: "ON_GROUND", 2: "IN_AIR", 3: "TAKEOFF", 4: "LANDING"}
# Below this height above home, with no EXTENDED_SYS_STATE, the vehicle counts as on the ground.
GROUND_REL_ALT_M = 0.5
MIN_YAW_RATE_DT_S = 0.05  # ATTITUDE samples closer than this are not differenced (receive jitter)


def decode_px4_mode(custom_mode: int) -> str:
    """PX4 flight mode name for a HEARTBEAT ``custom_mode``, e.g. ``"AUTO.MISSION"``.

    Unknown values give ``"UNKNOWN(0x…)"`` rather than an error: a newer PX4 may add modes.
    """
    main = (custom_mode >> 16) & 0xFF
    sub = (custom_mode >> 24) & 0xFF
    name = PX4_MAIN_MODES.get(main)
    if name is None:
        return f"UNKNOWN(0x{custom_mode:08x})"
    if name == "AUTO":
        sub_name = PX4_AUTO_SUB_MODES.get(sub)
        return f"AUTO.{sub_name}" if sub_name else f"AUTO.UNKNOWN({sub})"
    return name


@dataclass(frozen=True)
class MissionState:
    """Everything known about the vehicle at one instant. Unknown values are None."""

    t_s: float = 0.0
    armed: bool = False
    mode: str | None = None
    landed_state: str | None = None
    sortie: int = 0
    mission_seq: int | None = None
    mission_total: int | None = None
    last_reached_seq: int | None = None
    time_boot_ms: int | None = None  # vehicle time of the last GLOBAL_POSITION_INT
    lat_deg: float | None = None
    lon_deg: float | None = None
    alt_m: float | None = None
    rel_alt_m: float | None = None
    heading_deg: float | None = None
    roll_deg: float | None = None
    pitch_deg: float | None = None
    yaw_deg: float | None = None
    yaw_t_s: float | None = None
    yaw_rate_deg_s: float = 0.0
    ref_lat_deg: float | None = None  # the position sample velocities are measured from
    ref_lon_deg: float | None = None
    ref_t_s: float | None = None
    v_east_m_s: float = 0.0  # ground velocity on the receiver's clock
    v_north_m_s: float = 0.0

    @property
    def has_position(self) -> bool:
        return self.lat_deg is not None and self.lon_deg is not None

    @property
    def in_air(self) -> bool:
        """Armed and off the ground, by EXTENDED_SYS_STATE if known, else by height above home."""
        if not self.armed:
            return False
        if self.landed_state is not None and self.landed_state != "UNDEFINED":
            return self.landed_state != "ON_GROUND"
        if self.rel_alt_m is not None:
            return self.rel_alt_m > GROUND_REL_ALT_M
        return False


def is_autopilot_heartbeat(msg: Mapping[str, Any]) -> bool:
    """True for a HEARTBEAT sent by an autopilot (not a GCS, companion, gimbal or camera)."""
    return (
        msg.get("mavpackettype") == "HEARTBEAT"
        and msg.get("autopilot", MAV_AUTOPILOT_INVALID) != MAV_AUTOPILOT_INVALID
        and msg.get("type") not in NON_VEHICLE_TYPES
    )


class BadMessage(ScannerError):
    """A MAVLink message whose fields are missing, of the wrong type, not finite or out of range."""


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_real(v: Any) -> bool:
    return (isinstance(v, (int, float)) and not isinstance(v, bool)) and math.isfinite(v)


_TOL_RAD = 1e-3
# kind -> (field, required, integer, low, high): only the fields `apply_message` reads.
_FIELDS: dict[str, tuple[tuple[str, bool, bool, float, float], ...]] = {
    "HEARTBEAT": (("type", False, True, 0, 255), ("autopilot", False, True, 0, 255),
                  ("base_mode", False, True, 0, 255), ("custom_mode", False, True, 0, 2**32 - 1)),
    "EXTENDED_SYS_STATE": (("landed_state", False, True, 0, 255),),
    "MISSION_CURRENT": (("seq", True, True, 0, UINT16_MAX - 1), ("total", False, True, 0, UINT16_MAX)),
    "MISSION_ITEM_REACHED": (("seq", True, True, 0, UINT16_MAX - 1),),
    "GLOBAL_POSITION_INT": (("lat", True, True, -900_000_000, 900_000_000),
                            ("lon", True, True, -1_800_000_000, 1_800_000_000),
                            ("alt", True, True, -2**31, 2**31 - 1),
                            ("relative_alt", True, True, -2**31, 2**31 - 1),
                            ("hdg", False, True, 0, UINT16_MAX), ("time_boot_ms", False, True, 0, 2**32 - 1)),
    "ATTITUDE": (("roll", True, False, -math.pi - _TOL_RAD, math.pi + _TOL_RAD),
                 ("pitch", True, False, -math.pi / 2 - _TOL_RAD, math.pi / 2 + _TOL_RAD),
                 ("yaw", True, False, -math.pi - _TOL_RAD, 2 * math.pi + _TOL_RAD)),  # some send 0..2pi
}


def message_problem(msg: Mapping[str, Any], state: MissionState | None = None) -> str | None:
    """Why `apply_message` must not take `msg`, or None if it may.

    A field `apply_message` reads that is missing (if required), not an integer where MAVLink
    has one, not a finite number, or outside its range: lat/lon beyond ±90°/±180°, a heading
    other than 0–359.99° or unknown, roll/pitch/yaw beyond a turn, a mission item past the
    mission's ``total`` (MISSION_CURRENT's own, or the last known one for MISSION_ITEM_REACHED).
    Kinds that are not tracked pass.
    """
    kind = msg.get("mavpackettype")
    for name, required, integer, low, high in _FIELDS.get(kind, ()):
        v = msg.get(name)
        if v is None:
            if required:
                return f"{kind}.{name} is missing"
            continue
        if not (_is_int(v) if integer else _is_real(v)):
            return f"{kind}.{name} = {v!r:.40} is not {'an integer' if integer else 'a finite number'}"
        if not low <= v <= high:
            return f"{kind}.{name} = {v!r:.40} is out of range"
    if kind == "GLOBAL_POSITION_INT" and msg.get("hdg") not in (None, UINT16_MAX) and msg["hdg"] >= 36000:
        return f"{kind}.hdg = {msg['hdg']} is out of range"
    total = msg.get("total") if kind == "MISSION_CURRENT" else (
        state.mission_total if kind == "MISSION_ITEM_REACHED" and state is not None else None)
    if total is not None and 0 < total < UINT16_MAX and msg["seq"] > total:
        return f"{kind}.seq = {msg['seq']} is past the mission's {total} items"
    return None


class Admit(enum.Enum):
    """What `SenderLock.admit` decided about one message."""

    ACCEPT = "accept"  # from the autopilot
    LOCKED = "locked"  # from the autopilot, whose HEARTBEAT this is: the lock was just taken
    WAITING = "waiting"  # dropped: no autopilot known yet, and this sender may still become it
    IGNORED = "ignored"  # dropped: another sender
    NEW_FOREIGN = "new-foreign"  # dropped: the first message of another sender


@dataclass
class SenderLock:
    """The one (system, component) whose messages are this vehicle's; the others are counted.

    Locked at once when both `sysid` and `compid` are given; otherwise onto the first sender
    matching the given one (if any) whose HEARTBEAT `is_autopilot_heartbeat`. Until then nothing
    is known to come from the autopilot, so every message is dropped (`waiting`, or `ignored`
    for a sender that cannot become the autopilot: another system or component than the one
    asked for, or a HEARTBEAT that is not an autopilot's). The lock lasts the whole run.
    """

    sysid: int | None = None
    compid: int | None = None
    locked: tuple[int, int] | None = None
    ignored: int = 0
    waiting: int = 0
    foreign: set[tuple[int, int]] = field(default_factory=set)

    def __post_init__(self) -> None:
        for name, v in (("system", self.sysid), ("component", self.compid)):
            if v is not None and not (_is_int(v) and 1 <= v <= 255):
                raise BadParameter(f"a MAVLink {name} id must lie in 1..255, got {v!r}")
        if self.locked is None and self.sysid is not None and self.compid is not None:
            self.locked = (self.sysid, self.compid)

    def admit(self, msg: Mapping[str, Any], sender: tuple[int, int]) -> Admit:
        """Whether `msg` from `sender` (its srcSystem, srcComponent) is the autopilot's."""
        if self.locked is not None:
            if sender == self.locked:
                return Admit.ACCEPT
            return self._ignore(sender)
        wanted = ((self.sysid is None or sender[0] == self.sysid)
                  and (self.compid is None or sender[1] == self.compid))
        if wanted and is_autopilot_heartbeat(msg):
            self.locked = sender
            self.foreign.discard(sender)
            return Admit.LOCKED
        if not wanted or msg.get("mavpackettype") == "HEARTBEAT" or sender in self.foreign:
            return self._ignore(sender)
        self.waiting += 1
        return Admit.WAITING

    def _ignore(self, sender: tuple[int, int]) -> Admit:
        self.ignored += 1
        if sender in self.foreign:
            return Admit.IGNORED
        self.foreign.add(sender)  # at most 256 x 256 senders
        return Admit.NEW_FOREIGN


def apply_message(state: MissionState, msg: Mapping[str, Any], t_s: float) -> MissionState:
    """The state after receiving `msg` at monotonic time `t_s`. Unknown message types are ignored.

    `msg` must be well formed (`message_problem` is None); `MissionTracker.update` checks that."""
    kind = msg.get("mavpackettype")
    if kind == "HEARTBEAT":
        if not is_autopilot_heartbeat(msg):
            return state
        armed = bool(int(msg.get("base_mode", 0)) & MAV_MODE_FLAG_SAFETY_ARMED)
        sortie = state.sortie + 1 if armed and not state.armed else state.sortie
        return replace(state, t_s=t_s, armed=armed, sortie=sortie,
                       mode=decode_px4_mode(int(msg.get("custom_mode", 0))))
    if kind == "EXTENDED_SYS_STATE":
        return replace(state, t_s=t_s,
                       landed_state=LANDED_STATES.get(int(msg.get("landed_state", 0)), "UNDEFINED"))
    if kind == "MISSION_CURRENT":
        total = msg.get("total")
        return replace(state, t_s=t_s, mission_seq=int(msg["seq"]),
                       mission_total=int(total) if total not in (None, 0xFFFF) else state.mission_total)
    if kind == "MISSION_ITEM_REACHED":
        return replace(state, t_s=t_s, last_reached_seq=int(msg["seq"]))
    if kind == "GLOBAL_POSITION_INT":
        hdg = int(msg.get("hdg", 0xFFFF))
        heading = hdg / 100.0 if hdg != 0xFFFF else state.heading_deg
        lat, lon = msg["lat"] / 1e7, msg["lon"] / 1e7
        ref = (state.ref_lat_deg, state.ref_lon_deg, state.ref_t_s)
        ve, vn = state.v_east_m_s, state.v_north_m_s
        if state.ref_t_s is None or state.ref_lat_deg is None or state.ref_lon_deg is None:
            ref = (lat, lon, t_s)
        elif t_s - state.ref_t_s >= MIN_YAW_RATE_DT_S:
            dt = t_s - state.ref_t_s
            east_m, north_m = latlon_to_offset(state.ref_lat_deg, state.ref_lon_deg, lat, lon)
            ve, vn = east_m / dt, north_m / dt
            ref = (lat, lon, t_s)
        boot = msg.get("time_boot_ms")
        return replace(state, t_s=t_s, lat_deg=lat, lon_deg=lon,
                       time_boot_ms=int(boot) if boot is not None else state.time_boot_ms,
                       alt_m=msg["alt"] / 1000.0, rel_alt_m=msg["relative_alt"] / 1000.0,
                       heading_deg=heading, ref_lat_deg=ref[0], ref_lon_deg=ref[1], ref_t_s=ref[2],
                       v_east_m_s=ve, v_north_m_s=vn)
    if kind == "ATTITUDE":
        yaw_deg = math.degrees(float(msg["yaw"])) % 360.0
        rate = state.yaw_rate_deg_s
        yaw_t = state.yaw_t_s
        if state.yaw_deg is None or state.yaw_t_s is None:
            yaw_t = t_s
        elif t_s - state.yaw_t_s >= MIN_YAW_RATE_DT_S:
            rate = ((yaw_deg - state.yaw_deg + 180.0) % 360.0 - 180.0) / (t_s - state.yaw_t_s)
            yaw_t = t_s
        else:
            yaw_deg = state.yaw_deg  # too close in time to measure a rate: keep the reference sample
        return replace(state, t_s=t_s, roll_deg=math.degrees(float(msg["roll"])),
                       pitch_deg=math.degrees(float(msg["pitch"])),
                       heading_deg=math.degrees(float(msg["yaw"])) % 360.0,
                       yaw_deg=yaw_deg, yaw_t_s=yaw_t, yaw_rate_deg_s=rate)
    return state


class MissionTracker:
    """The current `MissionState` plus a bounded history of states for nearest-in-time lookup.

    A state is appended to the history on every pose-bearing message (GLOBAL_POSITION_INT,
    ATTITUDE) and on every mission-progress change, so `nearest(t)` gives the pose and
    mission state closest to a frame's capture time. The history keeps at most `history_s`
    seconds and `max_samples` entries, so memory stays flat over hours.
    """

    def __init__(self, history_s: float = 30.0, max_samples: int = 4096) -> None:
        self.state = MissionState()
        self.history_s = history_s
        self._times: deque[float] = deque(maxlen=max_samples)
        self._states: deque[MissionState] = deque(maxlen=max_samples)
        self._boot_ms: deque[int] = deque(maxlen=max_samples)  # GLOBAL_POSITION_INT only, by vehicle time
        self._boot_states: deque[MissionState] = deque(maxlen=max_samples)
        self.messages = 0

    def update(self, msg: Mapping[str, Any], t_s: float) -> MissionState:
        """Apply one message received at `t_s` (monotonic, non-decreasing) and return the new state.

        Raises `BadMessage` (the state unchanged) for a malformed one (`message_problem`)."""
        problem = message_problem(msg, self.state)
        if problem is not None:
            raise BadMessage(problem)
        self.messages += 1
        self.state = apply_message(self.state, msg, t_s)
        if msg.get("mavpackettype") in _HISTORY_KINDS:
            self._record(t_s)
        if msg.get("mavpackettype") == "GLOBAL_POSITION_INT" and self.state.time_boot_ms is not None:
            self._record_vehicle_time(self.state.time_boot_ms)
        return self.state

    def set_sortie(self, sortie: int) -> None:
        """Override the sortie number (from the flight executor's log, or a restored snapshot)."""
        if sortie != self.state.sortie:
            self.state = replace(self.state, sortie=sortie)
            self._record(self.state.t_s)

    def restore(self, sortie: int, armed: bool) -> None:
        """Continue from a snapshot: the sortie count and whether the vehicle was armed then,
        so a daemon restarted mid-sortie does not count the same sortie twice."""
        self.state = replace(self.state, sortie=sortie, armed=armed)

    def nearest(self, t_s: float) -> MissionState | None:
        """The recorded state nearest in time to `t_s`, or None before any telemetry."""
        if not self._times:
            return None
        i = bisect.bisect_left(self._times, t_s)
        if i == 0:
            return self._states[0]
        if i >= len(self._times):
            return self._states[-1]
        before, after = self._times[i - 1], self._times[i]
        return self._states[i - 1] if t_s - before <= after - t_s else self._states[i]

    def at_vehicle_time(self, time_boot_ms: int, tolerance_ms: int = 0) -> MissionState | None:
        """The state recorded at the GLOBAL_POSITION_INT stamped `time_boot_ms` (vehicle time), or
        the one nearest to it within `tolerance_ms`; None if none is that close (lost or too old)."""
        if not self._boot_ms:
            return None
        i = bisect.bisect_left(self._boot_ms, time_boot_ms)
        best: MissionState | None = None
        best_ms = tolerance_ms + 1
        for j in (i - 1, i):
            if 0 <= j < len(self._boot_ms) and abs(self._boot_ms[j] - time_boot_ms) < best_ms:
                best, best_ms = self._boot_states[j], abs(self._boot_ms[j] - time_boot_ms)
        return best

    def __len__(self) -> int:
        return len(self._times)

    def _record_vehicle_time(self, time_boot_ms: int) -> None:
        if self._boot_ms and time_boot_ms < self._boot_ms[-1]:  # the vehicle rebooted
            self._boot_ms.clear()
            self._boot_states.clear()
        if self._boot_ms and time_boot_ms == self._boot_ms[-1]:
            self._boot_states[-1] = self.state
        else:
            self._boot_ms.append(time_boot_ms)
            self._boot_states.append(self.state)
        horizon = self.state.t_s - self.history_s
        while len(self._boot_ms) > 1 and self._boot_states[0].t_s < horizon:
            self._boot_ms.popleft()
            self._boot_states.popleft()

    def _record(self, t_s: float) -> None:
        if self._times and t_s < self._times[-1]:
            t_s = self._times[-1]
        self._times.append(t_s)
        self._states.append(self.state)
        horizon = t_s - self.history_s
        while len(self._times) > 1 and self._times[0] < horizon:
            self._times.popleft()
            self._states.popleft()


_HISTORY_KINDS = frozenset({
    "GLOBAL_POSITION_INT", "ATTITUDE", "HEARTBEAT", "MISSION_CURRENT",
    "MISSION_ITEM_REACHED", "EXTENDED_SYS_STATE",
})


class FlightLogIndex:
    """Sortie numbers and mission-seq → plan-waypoint maps from ``yard-plan fly``'s flight log.

    Fed the log's events in order (`apply`), it knows the current flight sortie and, for each
    sortie, which plan waypoint (route index) every mission item flies; None for items that
    fly no plan waypoint (takeoff, speed changes, inserted transits, RTL).
    """

    def __init__(self) -> None:
        self.sortie: int | None = None
        self._maps: dict[int, list[int | None]] = {}

    def apply(self, event: dict[str, Any]) -> None:
        kind = event.get("event")
        sortie = event.get("sortie")
        if not isinstance(sortie, int):
            return
        if kind == "sortie_start":
            self.sortie = sortie
            mapping = event.get("seq_to_waypoint")
            if isinstance(mapping, list):
                self._maps[sortie] = [w if isinstance(w, int) else None for w in mapping]
        elif kind == "item_reached":
            seq, wp = event.get("seq"), event.get("waypoint")
            if isinstance(seq, int) and seq >= 0:
                known = self._maps.setdefault(sortie, [])
                if seq >= len(known):
                    known.extend([None] * (seq + 1 - len(known)))
                if isinstance(wp, int):
                    known[seq] = wp

    def waypoint(self, sortie: int | None, seq: int | None) -> int | None:
        """The plan waypoint that mission item `seq` of `sortie` flies, or None."""
        if sortie is None or seq is None:
            return None
        mapping = self._maps.get(sortie)
        if mapping is None or not 0 <= seq < len(mapping):
            return None
        return mapping[seq]


class LatencyEstimator:
    """The delay between a frame's exposure and its arrival, learnt from the products themselves.

    A product's geodetic fix from a frame matched to the pose at (read time − L_a) is displaced
    from the product by v · (L − L_a), v being the ground velocity and L the true delay. So
    x + v · L_a = P + v · L: within each product, (fix + v · L_a) regressed on v has slope L.
    Pooled over products (sums of centred cross-products, O(1) memory per product), lanes flown
    in opposite directions make the slope observable. `estimate` is None until the velocity
    spread is large enough (`min_spread_m2_s2`), then clamped to [0, `max_s`].
    """

    def __init__(self, min_spread_m2_s2: float = 200.0, max_s: float = 2.0) -> None:
        self.min_spread_m2_s2 = min_spread_m2_s2
        self.max_s = max_s
        self._sums: dict[str, list[float]] = {}

    def add(self, product_id: str, east_m: float, north_m: float, v_east_m_s: float, v_north_m_s: float,
            applied_s: float) -> None:
        """One fix of `product_id` at local (east_m, north_m), computed with delay `applied_s`."""
        xe, xn = east_m + v_east_m_s * applied_s, north_m + v_north_m_s * applied_s
        s = self._sums.setdefault(product_id, [0.0] * 7)
        s[0] += 1.0
        s[1] += v_east_m_s
        s[2] += v_north_m_s
        s[3] += xe
        s[4] += xn
        s[5] += v_east_m_s * v_east_m_s + v_north_m_s * v_north_m_s
        s[6] += v_east_m_s * xe + v_north_m_s * xn

    def spread(self) -> tuple[float, float]:
        """(Σ centred v·x, Σ centred |v|²) over products."""
        sxv = svv = 0.0
        for n, sve, svn, sxe, sxn, sv2, svx in self._sums.values():
            if n < 2:
                continue
            sxv += svx - (sve * sxe + svn * sxn) / n
            svv += sv2 - (sve * sve + svn * svn) / n
        return sxv, svv

    def estimate(self) -> float | None:
        sxv, svv = self.spread()
        if svv < self.min_spread_m2_s2:
            return None
        return min(self.max_s, max(0.0, sxv / svv))
