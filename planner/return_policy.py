"""When a sortie comes home early, the energy counts behind that decision, and what it leaves.

The executor (`planner.fly`) asks this module; nothing here touches the vehicle.

**PX4's way of flying.** The plan's energy model (`yardcore.energy`) counts the climb, the
planned path, its corners and the descent at the plan's rates. PX4 takes off, returns and lands
its own way: `Px4Profile` (from the vehicle's parameters) says how, and `takeoff_energy_wh`,
`landing_energy_wh`, `sortie_overhead_wh` and `return_energy_wh` (PX4's RTL: stop and turn,
climb to RTL_RETURN_ALT, straight line home, land) count it.

**The return decision.** `flown_energy_wh` is the plan's own count for the progress made
(PX4's take-off, the planned path up to the vehicle, its corners); the executor compares it
with what the battery reports (`planner.consumption`) to estimate the consumption scale, and
`scaled_model` scales the model by it. `return_due` then says when to command RTL: when the
remaining energy falls below the scaled RTL plus the reserve (`landing_reserve`: the plan's,
and `PERCENT_ONLY_MARGIN` more on a battery without an energy counter) — unless finishing the
planned sortie (`finish_energy_wh`) is no dearer than the RTL, or dips at most
`RESERVE_TOLERANCE` into the reserve.

**What remains.** Of a sortie cut short (by the executor, the operator or PX4's failsafe):
`coverage_done` (only dock legs left), `last_full_swath`, `new_sweep_m` (the metres of swath it
swept that its remainder will not fly again), `remainder_route` (the unflown rest of the route,
from the interrupted swath backed off by the plan's overlap), split into sorties by the
planner's own splitter on a pack of `split_capacity_wh`, or into `swath_runs` to say which swath
a full charge cannot reach; `remaining_sortie_m` and `planned_path_m` for the display and a
resumed track.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from planner.model import XY, Route, Sortie, Waypoint
from planner.sorties import FlightProfile, sortie_energy_wh
from yardcore.energy import (
    EnergyModel,
    horizontal_energy_wh,
    hover_energy_wh,
    power_w,
    vertical_energy_wh,
)

# Where the battery reports only its percentage (no energy counter), the RTL decision keeps
# this much more of the pack in hand: PX4 derives the percentage from the voltage, and on PX4
# v1.15.4 SIH it ran up to 12 points ahead of the simulated pack in mid-flight.
PERCENT_ONLY_MARGIN = 0.10
# A sortie that can still finish its planned path home may dip this far (fraction of capacity)
# into the reserve rather than be cut short just before its end.
RESERVE_TOLERANCE = 0.02
LAND_DETECT_S = 4.0  # PX4's land detector, before COM_DISARM_LAND starts counting


@dataclass(frozen=True)
class Px4Profile:
    """How PX4 takes off, comes home on RTL and lands, beyond what the plan's model counts.

    Measured on PX4 v1.15.4 SIH. Take-off: the vehicle leaves the ground about 4 s after
    arming and climbs at MPC_TKO_SPEED (6.6 m took 6 s), 10 s in all against 2.2 s at the
    model's climb rate. RTL (an 84 m return from 6.6 m, RTL_RETURN_ALT 10 m): 47 s from the
    command to the disarm, against 25 s at the model's rates: PX4 first stops and turns home
    (about 5 s before the straight line starts) and stops again over home (2 s); below
    MPC_LAND_ALT1 it descends at MPC_LAND_SPEED (10 m took 15 s); after touch-down its land
    detector needs about 4 s, then it waits COM_DISARM_LAND before disarming. A battery that
    drains in time (PX4 SIH's) pays for all of it, a real pack at least for the hovering part;
    every sortie's take-off and landing go the same way.
    """

    return_alt_m: float = 30.0  # RTL_RETURN_ALT
    land_speed_m_s: float = 0.7  # MPC_LAND_SPEED
    slow_below_m: float = 10.0  # MPC_LAND_ALT1
    takeoff_speed_m_s: float = 1.5  # MPC_TKO_SPEED
    spool_s: float = 4.0  # from arming to leaving the ground
    turn_s: float = 7.0  # stop and turn home, stop over home
    disarm_s: float = 6.0  # the land detector, then COM_DISARM_LAND (2 s by default)

    def __post_init__(self) -> None:
        if not (self.return_alt_m >= 0 and self.land_speed_m_s > 0 and self.slow_below_m >= 0
                and self.takeoff_speed_m_s > 0 and self.spool_s >= 0 and self.turn_s >= 0
                and self.disarm_s >= 0):
            raise ValueError(f"a PX4 profile needs non-negative values and speeds, got {self}")


# -- energy counts ---------------------------------------------------------------------------


def takeoff_energy_wh(model: EnergyModel, altitude_m: float, profile: Px4Profile) -> float:
    """Energy from arming to `altitude_m` as PX4 takes off: spooling up, hovering-equivalent,
    then the climb at `takeoff_speed_m_s`."""
    climb_m = max(altitude_m, 0.0)
    climb_wh = power_w(model, 0.0, profile.takeoff_speed_m_s) * climb_m / \
        profile.takeoff_speed_m_s / 3600.0
    return hover_energy_wh(model, profile.spool_s) + climb_wh


def landing_energy_wh(model: EnergyModel, altitude_m: float, profile: Px4Profile) -> float:
    """Energy to land from `altitude_m` as PX4 does: at the model's descent rate down to
    `slow_below_m`, then at `land_speed_m_s`, then hovering-equivalent until the disarm."""
    slow_m = min(max(altitude_m, 0.0), profile.slow_below_m)
    slow_wh = power_w(model, 0.0, -profile.land_speed_m_s) * slow_m / profile.land_speed_m_s / 3600.0
    return (vertical_energy_wh(model, -(max(altitude_m, 0.0) - slow_m)) + slow_wh
            + hover_energy_wh(model, profile.disarm_s))


def sortie_overhead_wh(model: EnergyModel, altitude_m: float, profile: Px4Profile) -> float:
    """What PX4's take-off and landing cost beyond the planner's climb and descent."""
    return (takeoff_energy_wh(model, altitude_m, profile) - vertical_energy_wh(model, altitude_m)
            + landing_energy_wh(model, altitude_m, profile)
            - vertical_energy_wh(model, -altitude_m))


def return_energy_wh(model: EnergyModel, distance_m: float, altitude_m: float,
                     speed_m_s: float, profile: Px4Profile = Px4Profile()) -> float:
    """Energy for PX4's RTL from here, to the disarm: stop and turn, climb to RTL_RETURN_ALT if
    lower, fly home in a straight line, land (`landing_energy_wh`)."""
    climb_m = max(profile.return_alt_m - altitude_m, 0.0)
    cruise_alt_m = max(altitude_m, profile.return_alt_m)
    return (hover_energy_wh(model, profile.turn_s) + vertical_energy_wh(model, climb_m)
            + horizontal_energy_wh(model, distance_m, speed_m_s)
            + landing_energy_wh(model, cruise_alt_m, profile))


def flown_energy_wh(sortie: Sortie, last_reached: int, xy: XY, profile: FlightProfile,
                    px4: Px4Profile = Px4Profile()) -> float:
    """The plan's own count of the energy for flying `sortie` from arming to `xy`, a point past
    waypoint `last_reached`: PX4's take-off (`takeoff_energy_wh`), then the planned path and
    its corners at the plan's speed; no landing yet.

    This, not the model integrated over the track, is what the battery's reading is compared
    with: the comparison then also measures how much slower than planned the vehicle flies
    (PX4 slows down for every turn of a boustrophedon), which is what the replanned remainder
    and the return estimate, both counted on planned paths, need to know.
    """
    wps = sortie.waypoints
    path = [wps[0].xy] + [w.xy for w in wps[1: last_reached + 1]] + [xy]
    m = profile.energy
    return (sortie_energy_wh(np.array(path, dtype=float), profile)
            - vertical_energy_wh(m, profile.altitude_m) - vertical_energy_wh(m, -profile.altitude_m)
            + takeoff_energy_wh(m, profile.altitude_m, px4))


def finish_energy_wh(sortie: Sortie, last_reached: int, xy: XY, profile: FlightProfile,
                     px4: Px4Profile = Px4Profile()) -> float:
    """Energy to fly the rest of `sortie` as planned from `xy`, a point past waypoint
    `last_reached` at `profile.altitude_m` (corners included), then land as PX4 does.

    The planner's sortie energy of that path with its take-off climb taken out (the vehicle is
    up already) and PX4's landing (`landing_energy_wh`) for its descent, as `return_energy_wh`
    counts it.
    """
    m = profile.energy
    rest = [xy] + [w.xy for w in sortie.waypoints[last_reached + 1:]]
    return sortie_energy_wh(np.array(rest, dtype=float), profile) - \
        vertical_energy_wh(m, profile.altitude_m) - \
        vertical_energy_wh(m, -profile.altitude_m) + \
        landing_energy_wh(m, profile.altitude_m, px4)


def scaled_model(model: EnergyModel, scale: float) -> EnergyModel:
    """The energy model with every power term multiplied by `scale`."""
    return dataclasses.replace(model, hover_w=model.hover_w * scale,
                               drag_w_s2_m2=model.drag_w_s2_m2 * scale,
                               mass_kg=model.mass_kg * scale)


# -- the decision ----------------------------------------------------------------------------


def landing_reserve(plan_reserve: float, energy_counter: bool) -> float:
    """The fraction of the pack that must be left on landing: the plan's reserve, and
    `PERCENT_ONLY_MARGIN` more while the battery reports no energy counter (at most 0.9).

    The same for the RTL decision and the replan, so that a replanned sortie is not cut short.
    """
    return min(plan_reserve + (0.0 if energy_counter else PERCENT_ONLY_MARGIN), 0.9)


def return_due(remaining_wh: float, need_wh: float, reserve_wh: float, finish_wh: float,
               return_wh: float, tolerance_wh: float) -> bool:
    """Whether to cut the sortie short and command RTL now.

    * `remaining_wh` — what the battery holds; `reserve_wh` — what must be left on landing;
    * `need_wh` — PX4's RTL from here (`return_energy_wh`, scaled) plus what is spent until
      the next look at the telemetry; `return_wh` — the RTL alone;
    * `finish_wh` — the rest of the sortie as planned (`finish_energy_wh`): its path ends on
      the dock;
    * `tolerance_wh` — how far finishing may dip into the reserve (`RESERVE_TOLERANCE`).

    Returning is due when the RTL no longer fits above the reserve, unless finishing the
    sortie is the cheaper way home or stays within the tolerance of the reserve: near the
    end of a sortie, or on a pack so small that PX4's RTL (which first climbs to
    RTL_RETURN_ALT) costs more than the planned path home, the RTL would leave less energy,
    not more.
    """
    if remaining_wh >= need_wh + reserve_wh:
        return False
    if finish_wh <= return_wh:
        return False
    return remaining_wh - reserve_wh + tolerance_wh < finish_wh


def split_capacity_wh(capacity_wh: float, model: EnergyModel, altitude_m: float, reserve: float,
                      px4: Px4Profile) -> float:
    """The pack as the planner's splitter must see it for `reserve` to be left on landing: less
    what PX4's take-off and landing cost beyond the splitter's climb and descent."""
    overhead_wh = sortie_overhead_wh(model, altitude_m, px4)
    return max(capacity_wh - overhead_wh / (1.0 - reserve), 1e-6)


# -- what remains ----------------------------------------------------------------------------


def coverage_done(sortie: Sortie, last_reached: int) -> bool:
    """Whether only dock legs remain after waypoint `last_reached`."""
    return all(w.route_index is None and w.kind == "transit"
               for w in sortie.waypoints[last_reached + 1:])


def last_full_swath(sortie: Sortie, last_reached: int) -> int | None:
    """The last swath whose both ends (or its end after a resume point) were reached."""
    best = None
    wps = sortie.waypoints[: last_reached + 1]
    for a, b in zip(wps, wps[1:]):
        if a.swath is not None and a.swath == b.swath:
            best = b.swath
    return best


def new_sweep_m(sortie: Sortie, last_reached: int, stop_xy: XY | None, overlap_m: float) -> float:
    """Metres of swath this sortie swept that its remainder will not fly again.

    Every sweep leg flown end to end counts whole; on the leg it was flying when it stopped
    early (at `stop_xy`), what lies beyond `overlap_m` from the leg's start, since the
    remainder resumes `overlap_m` before the stop (see `remainder_route`).
    """
    wps = sortie.waypoints
    done = wps[: last_reached + 1]
    total = sum(math.hypot(b.x_m - a.x_m, b.y_m - a.y_m) for a, b in zip(done, done[1:])
                if a.swath is not None and a.swath == b.swath)
    if stop_xy is not None and 0 <= last_reached < len(wps) - 1:
        a, b = wps[last_reached], wps[last_reached + 1]
        if a.swath is not None and a.swath == b.swath:
            start = _back_off(a.xy, b.xy, stop_xy, overlap_m)
            total += math.hypot(start[0] - a.x_m, start[1] - a.y_m)
    return total


def remainder_route(route: Route, sortie: Sortie, last_reached: int, stop_xy: XY | None,
                    overlap_m: float) -> Route | None:
    """The unflown rest of the plan's `route` after a sortie stopped early (None: nothing left).

    The rest starts at the first route waypoint the sortie did not reach. If the leg into it
    sweeps a swath, the remainder starts on that leg: where the vehicle stopped (`stop_xy`,
    projected on the leg) backed off by `overlap_m`, or, if the vehicle never flew the leg,
    at the leg's start.
    """
    wps = sortie.waypoints
    nxt = next((i for i in range(last_reached + 1, len(wps)) if wps[i].route_index is not None),
               None)
    if nxt is None:
        return None
    r = wps[nxt].route_index
    assert r is not None
    if r == 0 or not route.is_sweep_leg(r - 1):
        return route.tail(r)
    prev = wps[nxt - 1] if nxt > 0 else None
    on_leg = prev is not None and prev.swath == wps[nxt].swath and prev.kind == "sweep"
    leg_start = prev.xy if on_leg else route.waypoints[r - 1].xy
    if on_leg and nxt - 1 == last_reached and stop_xy is not None:
        start = _back_off(leg_start, wps[nxt].xy, stop_xy, overlap_m)
    elif on_leg and nxt - 1 > last_reached and prev.route_index is None:
        start = prev.xy  # an unreached resume point of an earlier replan
    else:
        start = leg_start
    if math.hypot(start[0] - route.waypoints[r - 1].xy[0],
                  start[1] - route.waypoints[r - 1].xy[1]) < 1e-6:
        return route.tail(r - 1)
    return route.tail(r, start_xy=start)


def _back_off(a: XY, b: XY, p: XY, overlap_m: float) -> XY:
    """The projection of `p` on segment a→b, moved `overlap_m` back towards a (not past it)."""
    dx, dy = b[0] - a[0], b[1] - a[1]
    length = math.hypot(dx, dy)
    if length == 0:
        return a
    along = ((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / length
    along = min(max(along, 0.0), length) - overlap_m
    t = max(along, 0.0) / length
    return (a[0] + dx * t, a[1] + dy * t)


def swath_runs(route: Route) -> list[Route]:
    """The route's sweep waypoints, one route per run of consecutive waypoints of one swath."""
    runs: list[list[Waypoint]] = []
    prev: Waypoint | None = None
    for w in route.waypoints:
        if w.swath is None:
            prev = None
            continue
        if prev is not None and prev.swath == w.swath:
            runs[-1].append(w)
        else:
            runs.append([w])
        prev = w
    return [Route(tuple(r)) for r in runs]


def remaining_sortie_m(sortie: Sortie, last_reached: int, xy: XY) -> float:
    """Horizontal distance left in the sortie from `xy`, through its unreached waypoints."""
    rest = [w.xy for w in sortie.waypoints[last_reached + 1:]]
    total, here = 0.0, xy
    for p in rest:
        total += math.hypot(p[0] - here[0], p[1] - here[1])
        here = p
    return total


def planned_path_m(sortie: Sortie, last_reached: int) -> float:
    """Planned horizontal length of the sortie up to its waypoint `last_reached`."""
    wps = sortie.waypoints[: last_reached + 1]
    return sum(math.hypot(b.x_m - a.x_m, b.y_m - a.y_m) for a, b in zip(wps, wps[1:]))
