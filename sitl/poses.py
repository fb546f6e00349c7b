"""Camera poses along a planned flight, sampled at the camera's frame rate.

A `Track` is one sortie's horizontal path at the sweep altitude, in the scenario's local
frame. The vehicle flies each leg in a straight line at the planned speed and turns on the
spot at each waypoint (heading = the direction of the leg being flown). Sorties follow each
other without the recharge pause, so the time axis is flight time. The climb from and
descent to the dock are not rendered (the camera only matters at altitude).

`waypoint` is the index, within its sortie, of the waypoint being flown towards (the
MAVLink MISSION_CURRENT idea); `sortie` is the sortie's index in the plan.

`Timeline` gives the pose at any time of the same flight, and `reported_poses` the poses an
autopilot would hand the camera's frames: the true pose at a slightly different time, with
GNSS and attitude errors (`sitl.pose_noise`).
"""

from __future__ import annotations

import functools
import math
import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np

from sitl.errors import ScenarioError
from sitl.pose_noise import PoseError, pose_errors
from sitl.render import Pose
from sitl.scenario import Scenario


@dataclass(frozen=True)
class Track:
    sortie: int
    xy_m: np.ndarray  # (N, 2) waypoints in the scenario's local frame
    alt_m: float


@dataclass(frozen=True)
class TimedPose:
    time_s: float
    pose: Pose
    sortie: int
    waypoint: int
    speed_m_s: float


def heading_deg(dx: float, dy: float) -> float:
    """Compass bearing (clockwise from north, [0, 360)) of the local offset (dx east, dy north)."""
    return math.degrees(math.atan2(dx, dy)) % 360.0


def sample_poses(tracks: Sequence[Track], speed_m_s: float, fps: float) -> Iterator[TimedPose]:
    """Poses at t = k / fps along the tracks flown back to back at `speed_m_s`."""
    if speed_m_s <= 0 or fps <= 0:
        raise ScenarioError(f"speed and frame rate must be positive, got {speed_m_s} m/s, {fps} fps")
    t0 = 0.0
    k = 0
    last_heading = 0.0
    for track in tracks:
        xy = np.asarray(track.xy_m, float)
        if len(xy) < 2:
            continue
        seg = np.diff(xy, axis=0)
        lengths = np.hypot(seg[:, 0], seg[:, 1])
        cum = np.concatenate([[0.0], np.cumsum(lengths)])
        total_s = cum[-1] / speed_m_s
        headings = []
        for (dx, dy), length in zip(seg, lengths):
            last_heading = heading_deg(dx, dy) if length > 1e-9 else last_heading
            headings.append(last_heading)
        while k / fps <= t0 + total_s + 1e-9:
            t = k / fps
            s = min((t - t0) * speed_m_s, cum[-1])
            i = int(min(np.searchsorted(cum, s, side="right") - 1, len(lengths) - 1))
            f = 0.0 if lengths[i] <= 1e-9 else (s - cum[i]) / lengths[i]
            x, y = xy[i] + f * seg[i]
            yield TimedPose(t, Pose(float(x), float(y), track.alt_m, headings[i]), track.sortie, i + 1, speed_m_s)
            k += 1
        t0 += total_s


@dataclass(frozen=True)
class _Leg:
    sortie: int
    waypoint: int  # the index of the waypoint flown towards, as `TimedPose.waypoint`
    start_s: float
    end_s: float
    xy0: tuple[float, float]
    xy1: tuple[float, float]
    heading_deg: float
    alt_m: float


@dataclass(frozen=True)
class Timeline:
    """The flight of `sample_poses` as a function of time: the same tracks, speed and headings."""

    legs: tuple[_Leg, ...]
    speed_m_s: float

    @classmethod
    def of(cls, tracks: Sequence[Track], speed_m_s: float) -> Timeline:
        if speed_m_s <= 0:
            raise ScenarioError(f"speed must be positive, got {speed_m_s} m/s")
        legs = []
        t0 = 0.0
        last_heading = 0.0
        for track in tracks:
            xy = np.asarray(track.xy_m, float)
            for i in range(len(xy) - 1):
                (x0, y0), (x1, y1) = xy[i], xy[i + 1]
                length = math.hypot(x1 - x0, y1 - y0)
                last_heading = heading_deg(x1 - x0, y1 - y0) if length > 1e-9 else last_heading
                legs.append(_Leg(track.sortie, i + 1, t0, t0 + length / speed_m_s, (float(x0), float(y0)),
                                 (float(x1), float(y1)), last_heading, track.alt_m))
                t0 += length / speed_m_s
        if not legs:
            raise ScenarioError("no track with two waypoints to fly")
        return cls(tuple(legs), float(speed_m_s))

    @functools.cached_property
    def _leg_of(self) -> dict[tuple[int, int], int]:
        """(sortie, waypoint) → the index of the first leg flown towards it (looked up per frame)."""
        index: dict[tuple[int, int], int] = {}
        for k, leg in enumerate(self.legs):
            index.setdefault((leg.sortie, leg.waypoint), k)
        return index

    def leg_index(self, sortie: int, waypoint: int) -> int:
        try:
            return self._leg_of[(sortie, waypoint)]
        except KeyError:
            raise ScenarioError(f"no leg towards waypoint {waypoint} in sortie {sortie}") from None

    def at(self, t_s: float, leg: int | None = None) -> Pose:
        """The pose at flight time `t_s` (clamped to the flight); with `leg`, clamped to that leg.

        The simulated vehicle turns on the spot in no time at a waypoint, which no airframe
        does; keeping a time within the leg a frame was taken on stops a few milliseconds of
        telemetry lag from turning that frame's heading by 90° or more.
        """
        if leg is None:
            starts = [lg.start_s for lg in self.legs]
            leg = max(0, min(int(np.searchsorted(starts, t_s, side="right")) - 1, len(self.legs) - 1))
        lg = self.legs[leg]
        duration = lg.end_s - lg.start_s
        f = 0.0 if duration <= 0 else min(max((t_s - lg.start_s) / duration, 0.0), 1.0)
        x = lg.xy0[0] + f * (lg.xy1[0] - lg.xy0[0])
        y = lg.xy0[1] + f * (lg.xy1[1] - lg.xy0[1])
        return Pose(float(x), float(y), lg.alt_m, lg.heading_deg)


def reported_poses(timeline: Timeline, timed: Sequence[TimedPose], error: PoseError, seed: int) -> list[Pose]:
    """The pose an autopilot hands each of the frames taken at `timed`, in the scenario's frame.

    Each is the true pose at t + latency + jitter (within the frame's own leg), offset by the
    GNSS error (east, north, up) and the attitude error (roll, pitch, heading), all drawn by
    `sitl.pose_noise.pose_errors` over the frames' times. With `error.exact` the true poses.
    """
    if error.exact:
        return [tp.pose for tp in timed]
    e = pose_errors(np.array([tp.time_s for tp in timed]), error, seed)
    out = []
    for k, tp in enumerate(timed):
        base = timeline.at(tp.time_s + float(e.dt_s[k]), timeline.leg_index(tp.sortie, tp.waypoint))
        out.append(Pose(base.x_m + float(e.east_m[k]), base.y_m + float(e.north_m[k]), base.alt_m + float(e.up_m[k]),
                        (base.heading_deg + float(e.heading_deg[k])) % 360.0,
                        tp.pose.roll_deg + float(e.roll_deg[k]), tp.pose.pitch_deg + float(e.pitch_deg[k])))
    return out


def pose_from_wgs84(scenario: Scenario, lat: float, lon: float, alt_m: float, heading_deg: float,
                    roll_deg: float = 0.0, pitch_deg: float = 0.0) -> Pose:
    """A pose given in WGS84 (deg) and above-ground altitude, in the scenario's local frame."""
    from sitl.scenario_io import frame_of

    x, y = frame_of(scenario).to_local(lon, lat)
    return Pose(float(x), float(y), float(alt_m), float(heading_deg) % 360.0, float(roll_deg), float(pitch_deg))


def pose_to_wgs84(scenario: Scenario, pose: Pose) -> tuple[float, float]:
    """(lat, lon) of a local pose."""
    from sitl.scenario_io import frame_of

    lon, lat = frame_of(scenario).to_wgs84(pose.x_m, pose.y_m)
    return float(lat), float(lon)


@dataclass(frozen=True)
class FlightPlan:
    tracks: tuple[Track, ...]
    speed_m_s: float


def load_flight_plan(path: str | os.PathLike[str], scenario: Scenario,
                     sorties: Sequence[int] | None = None) -> FlightPlan:
    """The sorties of a plan.json (read by `planner.plan_io.read_plan`) in the scenario's frame."""
    from planner.errors import PlannerError
    from planner.plan_io import read_plan
    from sitl.scenario_io import frame_of

    try:
        plan = read_plan(path)
    except PlannerError as exc:
        raise ScenarioError(str(exc)) from None
    plan_frame, frame = plan.yard.frame, frame_of(scenario)
    wanted = set(sorties) if sorties else None
    tracks = []
    for sortie in plan.sorties:
        if wanted is not None and sortie.index not in wanted:
            continue
        xy = sortie.xy
        lon, lat = plan_frame.to_wgs84(xy[:, 0], xy[:, 1])
        x, y = frame.to_local(lon, lat)
        tracks.append(Track(sortie.index, np.column_stack([x, y]), float(plan.altitude_m)))
    if not tracks:
        raise ScenarioError(f"{path}: no sortie to fly" + (f" among {sorted(wanted)}" if wanted else ""))
    return FlightPlan(tuple(tracks), float(plan.speed_m_s))
