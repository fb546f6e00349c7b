"""Camera poses along a planned flight, sampled at the camera's frame rate.

A `Track` is one sortie's horizontal path at the sweep altitude, in the scenario's local
frame. The vehicle flies each leg in a straight line at the planned speed and turns on the
spot at each waypoint (heading = the direction of the leg being flown). Sorties follow each
other without the recharge pause, so the time axis is flight time. The climb from and
descent to the dock are not rendered (the camera only matters at altitude).

`waypoint` is the index, within its sortie, of the waypoint being flown towards (the
MAVLink MISSION_CURRENT idea); `sortie` is the sortie's index in the plan.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np

from sitl.errors import ScenarioError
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
