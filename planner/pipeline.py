"""The planning pipeline: a `Yard` and `PlanOptions` become a `Plan`. Pure (no I/O).

Stages, each in its own module::

    camera    readable altitude, footprint, lane spacing
    route     flyable area (free area − margin), shortest paths
    swaths    parallel lines clipped to the flyable area, for each candidate angle
    coverage  footprint union, repair swaths over missed slivers
    sorties   greedy boustrophedon order (nearest unvisited swath end from where the drone
              is, the dock after each recharge), split into battery-feasible sorties

The sweep angle minimises the total flight length. Every candidate bearing (1° steps plus
the directions of the area's long edges) is scored cheaply on swath length plus one lane
change per segment; the best few (plus the bearing from the dock to the area's centroid) are
then completed with repair swaths, ordered and split into sorties in full, and the one whose
sorties fly the shortest total (recharge legs included) wins.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np
import shapely

from planner.coverage import coverage_ratio, repair_swaths, sweep_legs
from planner.errors import InfeasiblePlan, ParameterError, YardError
from planner.model import Area, Battery, Plan, Route, Sortie, Swath, Yard, area_parts
from planner.route import MAX_BEND_VERTICES, PathFinder, bend_vertices, flyable_area
from planner.sorties import DEFAULT_CORNER_S, plan_sorties, route_of
from planner.swaths import (
    Edges,
    axis_bearing_deg,
    edge_directions_deg,
    generate_swaths,
    line_bearing_deg,
    sweep_stats,
)
from yardcore.camera import MIN_PX_PER_MODULE, CameraModel, TagSpec, px_per_module, readable_altitude_m
from yardcore.energy import EnergyModel

Progress = Callable[[str, int, int], None]
COVERAGE_TARGET = 0.995
EDGE_SLACK_M = 0.5  # see the lane placement in `plan_yard`


@dataclass(frozen=True)
class PlanOptions:
    """Every knob of the planner, with the CLI's defaults."""

    camera: CameraModel = field(default_factory=CameraModel)
    tag: TagSpec = field(default_factory=TagSpec)
    altitude_m: float | None = None
    angle_deg: float | None = None
    side_overlap: float = 0.3
    battery: Battery = field(default_factory=Battery)
    energy: EnergyModel = field(default_factory=EnergyModel)
    speed_m_s: float = 5.0
    overlap_m: float = 2.0
    margin_m: float = 1.0
    corner_s: float = DEFAULT_CORNER_S
    routed_angles: int | None = None  # None: 2..16, more for small yards (see _shortlist_size)


def plan_yard(yard: Yard, options: PlanOptions = PlanOptions(), progress: Progress | None = None) -> Plan:
    """Plan the sweep of `yard`. Raises YardError, ParameterError or InfeasiblePlan."""
    o = options
    _check(o)
    warnings: list[str] = []
    readable = readable_altitude_m(o.camera, o.tag.size_m, o.tag.modules, o.tag.height_m)
    altitude = readable if o.altitude_m is None else o.altitude_m
    if altitude <= o.tag.height_m:
        raise ParameterError(f"altitude {altitude:.2f} m is not above the stack tops ({o.tag.height_m} m)")
    ppm = px_per_module(o.camera, altitude, o.tag.size_m, o.tag.modules, o.tag.height_m)
    if ppm < MIN_PX_PER_MODULE - 1e-9:
        warnings.append(f"at {altitude:.1f} m tags show {ppm:.1f} px per module (< {MIN_PX_PER_MODULE:g}): "
                        f"they may be unreadable; the readable altitude is {readable:.1f} m")
    # Lanes are spaced by what the camera sees at the stack tops, where the tags are: the ground
    # footprint is wider and would leave the tags far less side overlap than asked for.
    fw, fh = o.camera.footprint_m(altitude - o.tag.height_m)
    spacing = fw * (1.0 - o.side_overlap)
    if yard.free_area_m2 < fw * fh:
        raise YardError(f"the yard's free area ({yard.free_area_m2:.1f} m²) is smaller than one camera "
                        f"footprint ({fw:.1f} × {fh:.1f} m at {altitude:.1f} m)")
    flyable = _flyable(yard, o.margin_m, fw * fh, warnings)
    if o.margin_m >= fw / 2:
        warnings.append(f"margin {o.margin_m} m is at least half the footprint width ({fw / 2:.1f} m): "
                        "the edges of the free area will not be fully covered")
    # The outermost lanes' footprints reach EDGE_SLACK_M past the free area's edge, so that an
    # autopilot's cross-track error (PX4 SIH: up to half a metre) leaves no strip unseen.
    edge_offset = float(np.clip(fw / 2 - o.margin_m - EDGE_SLACK_M, 0.05 * spacing, spacing / 2))
    if not yard.dock_given:
        warnings.append("no dock given: using the yard boundary point nearest the yard's centroid")

    finder = PathFinder(flyable)

    def fly(swaths: Sequence[Swath]) -> list[Sortie]:
        return plan_sorties(swaths, yard.dock_xy, flyable, o.energy, o.battery.capacity_wh, o.battery.reserve,
                            o.speed_m_s, altitude, o.overlap_m, corner_s=o.corner_s, finder=finder)

    def sweep(angle: float, swaths: tuple[Swath, ...]) -> tuple[Swath, ...]:
        return repair_swaths(swaths, yard.free_area, flyable, angle, fw, fh)

    angle, repaired, sorties = _best_sweep(flyable, yard.dock_xy, spacing, edge_offset, o, sweep, fly, progress)
    legs = np.concatenate([sweep_legs(Route(s.waypoints)) for s in sorties])
    cov = coverage_ratio(legs, yard.free_area, fw, fh)
    if cov < COVERAGE_TARGET:
        warnings.append(f"coverage is {100 * cov:.2f}% (< {100 * COVERAGE_TARGET:g}%): parts of the free area "
                        "cannot be seen from where the drone may fly (gaps narrower than the margin, pockets "
                        "behind obstacles); see preview.png")
    return Plan(yard=yard, camera=o.camera, tag=o.tag, energy=o.energy, battery=o.battery,
                altitude_m=float(altitude), readable_altitude_m=float(readable), spacing_m=float(spacing),
                angle_deg=float(angle), margin_m=o.margin_m, overlap_m=o.overlap_m, speed_m_s=o.speed_m_s,
                corner_s=o.corner_s, swath_count=len(repaired), route=route_of(sorties),
                sorties=tuple(sorties), coverage_ratio=cov, warnings=tuple(warnings))


def _check(o: PlanOptions) -> None:
    checks = [
        (o.altitude_m is None or (math.isfinite(o.altitude_m) and 0 < o.altitude_m <= 500),
         "altitude must lie in (0, 500] m"),
        (o.angle_deg is None or math.isfinite(o.angle_deg), "angle must be finite"),
        (0 <= o.side_overlap < 1, "side overlap must lie in [0, 1)"),
        (o.tag.size_m > 0 and o.tag.modules > 0 and o.tag.height_m >= 0,
         "tag size and modules must be positive, tag height >= 0"),
        (o.battery.capacity_wh > 0 and 0 <= o.battery.reserve < 1, "battery must be > 0 Wh, reserve in [0, 1)"),
        (0 < o.speed_m_s <= 30, "speed must lie in (0, 30] m/s"),
        (o.overlap_m >= 0 and o.margin_m >= 0 and o.corner_s >= 0, "overlap, margin and corner time must be >= 0"),
    ]
    for ok, msg in checks:
        if not ok:
            raise ParameterError(msg)


def _flyable(yard: Yard, margin_m: float, footprint_m2: float, warnings: list[str]) -> Area:
    fly = flyable_area(yard.free_area, margin_m)
    parts = sorted(area_parts(fly), key=lambda p: -p.area)
    if not parts:
        raise YardError(f"nothing is left to fly once the {margin_m} m safety margin is kept from the "
                        "yard's edge and obstacles")
    big = [p for p in parts if p.area >= footprint_m2]
    if len(big) > 1:
        lon, lat = yard.frame.to_wgs84(big[1].representative_point().x, big[1].representative_point().y)
        raise YardError(f"the free area falls into {len(big)} parts the drone cannot fly between without "
                        f"crossing an obstacle (one near lon {float(lon):.6f}, lat {float(lat):.6f}); "
                        "lower --margin-m or plan the parts as separate yards")
    if len(parts) > 1:
        warnings.append(f"{len(parts) - 1} sliver(s) of free area smaller than one footprint are cut off "
                        "by obstacles and are not flown")
    corners = len(bend_vertices(parts[0]))
    if corners > MAX_BEND_VERTICES:
        raise YardError(f"the yard's outline and obstacles have {corners} concave corners, too many to plan "
                        f"transits around (limit {MAX_BEND_VERTICES}); simplify the outline or raise --margin-m")
    return parts[0]


def candidate_angles(area: Area) -> list[float]:
    """1° steps plus the bearings of edges at least 10% as long as the longest edge."""
    e = Edges.of(area).xyxy
    longest = float(np.hypot(e[:, 2] - e[:, 0], e[:, 3] - e[:, 1]).max()) if len(e) else 0.0
    return sorted(set(float(a) for a in range(180)) | set(edge_directions_deg(area, 0.1 * longest)))


def _best_sweep(flyable: Area, dock_xy: tuple[float, float], spacing: float, edge_offset: float, o: PlanOptions,
                repair: Callable[[float, tuple[Swath, ...]], tuple[Swath, ...]],
                fly: Callable[[Sequence[Swath]], list[Sortie]], progress: Progress | None
                ) -> tuple[float, tuple[Swath, ...], list[Sortie]]:
    """The (angle, repaired swaths, sorties) with the shortest total flight."""
    edges = Edges.of(flyable)
    if o.angle_deg is not None:
        shortlist = [line_bearing_deg(float(o.angle_deg))]
    else:
        angles = candidate_angles(flyable)
        scores = []
        for k, a in enumerate(angles):
            count, length = sweep_stats(edges, a, spacing, edge_offset)
            scores.append(length + count * spacing)
            if progress:
                progress("scan", k + 1, len(angles))
        order = np.argsort(scores, kind="stable")
        best_count, _ = sweep_stats(edges, angles[order[0]], spacing, edge_offset)
        size = o.routed_angles if o.routed_angles is not None else _shortlist_size(best_count)
        shortlist = _distinct([angles[i] for i in order], size)
        # The proxy score misses detours around holes and repair swaths, so the directions a
        # person would try first are always routed in full: towards the dock, and along the
        # sides of the yard's minimum rotated rectangle.
        for bearing in (_radial_bearing(flyable, dock_xy), *_axis_bearings(flyable)):
            if bearing is not None and all(min(abs(bearing - b), 180 - abs(bearing - b)) >= 0.5 for b in shortlist):
                shortlist.append(bearing)
    best, failure = None, None
    for k, a in enumerate(shortlist):
        swaths = generate_swaths(flyable, a, spacing, edge_offset, edges)
        if swaths:
            swaths = repair(a, swaths)
            try:
                sorties = fly(swaths)
            except InfeasiblePlan as exc:
                failure = exc
            else:
                total = sum(s.length_m for s in sorties)
                if best is None or total < best[0]:
                    best = (total, a, swaths, sorties)
        if progress:
            progress("route", k + 1, len(shortlist))
    if best is None:
        raise failure or YardError("no swath fits inside the flyable area")
    return best[1], best[2], best[3]


def _shortlist_size(swath_count: int) -> int:
    """How many angles to route in full: ~600 swaths' worth of work, between 2 and 16.

    On big yards the radial candidate (always added) nearly always wins, so two more suffice.
    """
    return int(np.clip(600 // max(swath_count, 1), 2, 16))


def _radial_bearing(area: Area, dock_xy: tuple[float, float]) -> float | None:
    """Bearing from the dock to the area's centroid: lanes that way keep recharge legs short."""
    c = area.centroid
    dx, dy = c.x - dock_xy[0], c.y - dock_xy[1]
    if math.hypot(dx, dy) < 1e-6:
        return None
    return axis_bearing_deg(dx, dy)


def _axis_bearings(area: Area) -> tuple[float, ...]:
    """Bearings in [0, 180) of the two sides of the area's minimum rotated rectangle."""
    ring = np.asarray(shapely.oriented_envelope(area).exterior.coords) if area.area > 0 else np.empty((0, 2))
    if len(ring) < 3:
        return ()
    d = np.diff(ring[:3], axis=0)
    return tuple(axis_bearing_deg(float(x), float(y)) for x, y in d)


def _distinct(angles: list[float], k: int, min_sep_deg: float = 3.0) -> list[float]:
    """The first `k` angles at least `min_sep_deg` apart (on the 180° circle)."""
    out: list[float] = []
    for a in angles:
        if all(min(abs(a - b), 180 - abs(a - b)) >= min_sep_deg for b in out):
            out.append(a)
        if len(out) == k:
            break
    return out
