"""Battery-feasible sorties: split an ordered route so that each flight fits the battery.

Energy of one sortie whose horizontal path at altitude is ``xy`` (dock → … → dock)::

    E = vertical_energy_wh(+altitude_m)                    climb at the dock
      + horizontal_energy_wh(length(xy), speed_m_s)        level flight at constant speed
      + corners(xy) · hover_energy_wh(corner_s)            braking/turning at each corner
      + vertical_energy_wh(−altitude_m)                    descent onto the dock

built on `yardcore.energy`, the same functions the simulator's battery integrates. A
*corner* is an interior waypoint where the heading changes by more than `CORNER_MIN_DEG`;
`corner_s` (default 1 s) is the time lost there, charged at hover power.

A sortie must fit ``battery_wh · (1 − reserve)``, counting its return from its last waypoint.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from planner.errors import InfeasiblePlan, ParameterError
from planner.model import XY, Area, Route, Sortie, Swath, Waypoint
from planner.route import PathFinder, SwathEnds, entry_point, path_length_m
from yardcore.energy import EnergyModel, horizontal_energy_wh, hover_energy_wh, vertical_duration_s, vertical_energy_wh

DEFAULT_CORNER_S = 1.0
CORNER_MIN_DEG = 5.0
MIN_PROGRESS_M = 0.5
_BISECT_STEPS = 24


@dataclass(frozen=True)
class FlightProfile:
    """How a sortie is flown: what its energy and duration depend on besides its path."""

    energy: EnergyModel
    speed_m_s: float
    altitude_m: float
    corner_s: float = DEFAULT_CORNER_S


def corner_count(xy: np.ndarray) -> int:
    """Interior vertices of a polyline where the heading turns by more than CORNER_MIN_DEG."""
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    d = np.diff(xy, axis=0)
    d = d[np.hypot(d[:, 0], d[:, 1]) > 1e-9]
    if len(d) < 2:
        return 0
    h = np.arctan2(d[:, 1], d[:, 0])
    turn = np.abs((np.diff(h) + math.pi) % (2 * math.pi) - math.pi)
    return int((turn > math.radians(CORNER_MIN_DEG)).sum())


def sortie_energy_wh(xy: np.ndarray, profile: FlightProfile) -> float:
    """Energy in Wh of a sortie flying the horizontal path `xy` at altitude (see module doc)."""
    m = profile.energy
    return (vertical_energy_wh(m, profile.altitude_m)
            + horizontal_energy_wh(m, path_length_m(xy), profile.speed_m_s)
            + corner_count(xy) * hover_energy_wh(m, profile.corner_s)
            + vertical_energy_wh(m, -profile.altitude_m))


def sortie_duration_s(xy: np.ndarray, profile: FlightProfile) -> float:
    """Flight time in s of a sortie flying `xy` (climb, level flight, corners, descent)."""
    m = profile.energy
    return (vertical_duration_s(m, profile.altitude_m) + path_length_m(xy) / profile.speed_m_s
            + corner_count(xy) * profile.corner_s + vertical_duration_s(m, -profile.altitude_m))


def split_route(route: Route, dock_xy: XY, free_area: Area, energy_model: EnergyModel,
                battery_wh: float, reserve: float, speed_m_s: float, altitude_m: float,
                overlap_m: float, *, corner_s: float = DEFAULT_CORNER_S,
                finder: PathFinder | None = None) -> list[Sortie]:
    """Split `route` into battery-feasible sorties, in order. Pure.

    * `route` — the ordered sweep (`planner.model.Route`); it may start mid-swath (e.g.
      ``plan.route.tail(k, stop_xy)`` after an early return), waypoints' `route_index` are
      ignored on input.
    * `dock_xy` — the dock in local metres; each sortie climbs there, flies to the nearest
      point of `free_area`, then along shortest paths inside it, and back.
    * `free_area` — the *flyable* area (free area shrunk by the margin, `planner.route.flyable_area`);
      every transit stays inside it. `finder` may pass a prebuilt `PathFinder` for it.
    * `battery_wh`, `reserve` — each sortie spends at most ``battery_wh · (1 − reserve)``.
    * `speed_m_s`, `altitude_m`, `corner_s`, `energy_model` — see `sortie_energy_wh`.
    * `overlap_m` — when a swath must be cut, the next sortie resumes this far before the cut.

    Sorties are cut at swath ends; a swath is cut mid-way only when not even one whole swath
    fits a sortie. The output's `route_index` values (and `route_start`/`route_stop`) index
    `route_of(sorties)`: the concatenation of the sorties' route parts, which is the input
    route with cut and resume points inserted and the transits between sorties removed.

    Raises `InfeasiblePlan` when a sortie cannot make `overlap_m` + 0.5 m of progress, and
    `ParameterError` on out-of-range parameters.
    """
    profile, budget_wh, finder, dock, entry = _setup(dock_xy, free_area, energy_model, battery_wh, reserve,
                                                     speed_m_s, altitude_m, overlap_m, corner_s, finder)
    passes = _passes(route)
    finder.prefetch([w.xy for p in passes for w in p if w.swath is not None], entry)
    cores: list[list[Waypoint]] = []
    i, resume = 0, None  # resume: a shortened copy of passes[i] after a mid-swath cut
    while i < len(passes):
        first = resume if resume is not None else passes[i]
        head = _dock_leg(finder, dock, entry, _start_xy(first))
        body: list[Waypoint] = list(first)
        if _energy(head, body, dock, entry, finder, profile) > budget_wh:
            done, resume = _cut(first, head, dock, entry, finder, profile, budget_wh, overlap_m)
            cores.append(done)
            continue
        i, resume = i + 1, None
        while i < len(passes):
            trial = body + passes[i]
            if _energy(head, trial, dock, entry, finder, profile) > budget_wh:
                break
            body, i = trial, i + 1
        cores.append(body)
    return _assemble(cores, dock, entry, finder, profile)


def plan_sorties(swaths: Sequence[Swath], dock_xy: XY, free_area: Area, energy_model: EnergyModel,
                 battery_wh: float, reserve: float, speed_m_s: float, altitude_m: float, overlap_m: float,
                 *, corner_s: float = DEFAULT_CORNER_S, finder: PathFinder | None = None) -> list[Sortie]:
    """Order `swaths` greedily and split them into sorties in one pass. Pure.

    The greedy rule of `planner.route.order_swaths` ("from where the drone is, fly to the
    nearest unvisited swath end") applied to the drone's real position: after each recharge it
    is at the dock, so every sortie starts at the swath end nearest the dock instead of wherever
    the previous sortie happened to stop. Sorties close at swath ends when the next swath does
    not fit; a swath longer than a whole sortie is cut mid-way and later resumed `overlap_m`
    before the cut. Parameters and output are as for `split_route`; `route_of(result)` is the
    plan's full route.
    """
    profile, budget_wh, finder, dock, entry = _setup(dock_xy, free_area, energy_model, battery_wh, reserve,
                                                     speed_m_s, altitude_m, overlap_m, corner_s, finder)
    finder.prefetch([xy for s in swaths for xy in (s.a_xy, s.b_xy)], entry)
    ends = SwathEnds(swaths)
    cores: list[list[Waypoint]] = []
    while ends:
        end, _ = ends.nearest(entry, finder)
        first = list(ends.sweep(end))
        head = _dock_leg(finder, dock, entry, first[0].xy)
        if _energy(head, first, dock, entry, finder, profile) > budget_wh:
            done, rest = _cut(first, head, dock, entry, finder, profile, budget_wh, overlap_m)
            ends.resume(end, rest[0].xy)
            cores.append(done)
            continue
        ends.take(end)
        body = first
        while ends:
            end, path = ends.nearest(body[-1].xy, finder)
            trial = body + [Waypoint(x, y, "transit") for x, y in path[1:-1]] + list(ends.sweep(end))
            if _energy(head, trial, dock, entry, finder, profile) > budget_wh:
                break
            ends.take(end)
            body = trial
        cores.append(body)
    return _assemble(cores, dock, entry, finder, profile)


def route_of(sorties: Sequence[Sortie]) -> Route:
    """The route the sorties fly: their route parts concatenated (dock legs excluded)."""
    wps = [w for s in sorties for w in s.waypoints if w.route_index is not None]
    return Route(tuple(wps))


# --------------------------------------------------------------------------- internals


def _setup(dock_xy: XY, free_area: Area, energy_model: EnergyModel, battery_wh: float, reserve: float,
           speed_m_s: float, altitude_m: float, overlap_m: float, corner_s: float,
           finder: PathFinder | None) -> tuple[FlightProfile, float, _HomingFinder, XY, XY]:
    """What both splitters start from: (profile, energy budget, finder, dock, entry point)."""
    _check_params(battery_wh, reserve, speed_m_s, altitude_m, overlap_m, corner_s)
    profile = FlightProfile(energy_model, speed_m_s, altitude_m, corner_s)
    dock = (float(dock_xy[0]), float(dock_xy[1]))
    return (profile, battery_wh * (1.0 - reserve), _HomingFinder(finder or PathFinder(free_area)), dock,
            entry_point(free_area, dock))


def _check_params(battery_wh: float, reserve: float, speed_m_s: float, altitude_m: float,
                  overlap_m: float, corner_s: float) -> None:
    if not battery_wh > 0:
        raise ParameterError(f"battery capacity must be positive, got {battery_wh} Wh")
    if not 0 <= reserve < 1:
        raise ParameterError(f"reserve must lie in [0, 1), got {reserve}")
    if not speed_m_s > 0:
        raise ParameterError(f"speed must be positive, got {speed_m_s} m/s")
    if not altitude_m > 0:
        raise ParameterError(f"altitude must be positive, got {altitude_m} m")
    if overlap_m < 0 or corner_s < 0:
        raise ParameterError("overlap_m and corner_s must be >= 0")


class _HomingFinder:
    """A PathFinder that answers the many "back to the entry point" queries from a cache
    filled by one vectorised `paths_to` call (paths out are the same paths reversed)."""

    def __init__(self, finder: PathFinder) -> None:
        self._finder = finder
        self.area = finder.area
        self._home: dict[XY, list[XY]] = {}
        self._entry: XY | None = None

    def prefetch(self, points: list[XY], entry: XY) -> None:
        self._entry = entry
        todo = list(dict.fromkeys(p for p in points if p not in self._home))
        if todo:
            for p, path in zip(todo, self._finder.paths_to(np.array(todo), entry)):
                self._home[p] = path

    def path(self, a: XY, b: XY) -> list[XY]:
        if b == self._entry and a in self._home:
            return self._home[a]
        if a == self._entry and b in self._home:
            return self._home[b][::-1]
        return self._finder.path(a, b)


def _passes(route: Route) -> list[list[Waypoint]]:
    """Route → passes: each is [approach transit waypoints..., sweep waypoints of one swath...]."""
    out: list[list[Waypoint]] = []
    pending: list[Waypoint] = []
    for w in route.waypoints:
        if w.swath is None:
            pending.append(w)
            continue
        if out and not pending and out[-1][-1].swath == w.swath:
            out[-1].append(w)
        else:
            out.append(pending + [w])
            pending = []
    if not out:
        raise ParameterError("the route holds no sweep waypoint")
    return out


def _start_xy(p: list[Waypoint]) -> XY:
    """Where a sortie starting with pass `p` first touches the sweep (approach dropped)."""
    return next(w for w in p if w.swath is not None).xy


def _dock_leg(finder: PathFinder, dock: XY, entry: XY, to: XY) -> list[XY]:
    """dock → entry → shortest path → `to` (excluded)."""
    path = finder.path(entry, to)
    return ([dock] if entry != dock else []) + path[:-1]


def _sweep_part(body: list[Waypoint]) -> list[Waypoint]:
    """Drop the approach transit of the first pass: a sortie reaches it from the dock."""
    k = next(j for j, w in enumerate(body) if w.swath is not None)
    return body[k:]


def _polyline(head: list[XY], body: list[Waypoint], dock: XY, entry: XY, finder: PathFinder) -> np.ndarray:
    part = _sweep_part(body)
    back = finder.path(part[-1].xy, entry)
    tail = back[1:] + ([dock] if entry != dock else [])
    return np.array(head + [w.xy for w in part] + tail, dtype=float)


def _energy(head: list[XY], body: list[Waypoint], dock: XY, entry: XY, finder: PathFinder,
            profile: FlightProfile) -> float:
    return sortie_energy_wh(_polyline(head, body, dock, entry, finder), profile)


def _cut(p: list[Waypoint], head: list[XY], dock: XY, entry: XY, finder: PathFinder,
         profile: FlightProfile, budget_wh: float, overlap_m: float
         ) -> tuple[list[Waypoint], list[Waypoint]]:
    """Fly as far along pass `p` as the budget allows: (done part, remainder to resume)."""
    sweep = _sweep_part(p)
    lo, done, rest = _furthest(sweep, head, dock, entry, finder, profile, budget_wh, overlap_m)
    if lo < overlap_m + MIN_PROGRESS_M or len(done) < 2:
        away_m = path_length_m(head + [sweep[0].xy])
        raise InfeasiblePlan(
            f"a sortie cannot fit even one swath: reaching the swath {away_m:.0f} m from the dock and "
            f"coming back takes more than the usable {budget_wh:.1f} Wh (battery × (1 − reserve)); "
            "raise --battery-wh or lower --reserve")
    return done, rest


def _furthest(sweep: list[Waypoint], head: list[XY], dock: XY, entry: XY, finder: PathFinder,
              profile: FlightProfile, budget_wh: float, overlap_m: float
              ) -> tuple[float, list[Waypoint], list[Waypoint]]:
    """How far along `sweep` the budget reaches: (distance, done part, part to resume)."""
    xy = np.array([w.xy for w in sweep])
    seg = np.hypot(*np.diff(xy, axis=0).T)
    cum = np.r_[0.0, np.cumsum(seg)]
    total = float(cum[-1])

    def upto(t: float) -> list[Waypoint]:
        k = int(np.searchsorted(cum, t, side="right"))
        pts = sweep[:k]
        if k < len(sweep) and t > cum[k - 1]:
            pts = pts + [_at(sweep, xy, cum, t)]
        return pts

    lo, hi = 0.0, total
    for _ in range(_BISECT_STEPS):
        mid = (lo + hi) / 2.0
        if _energy(head, upto(mid), dock, entry, finder, profile) <= budget_wh:
            lo = mid
        else:
            hi = mid
    resume_t = max(lo - overlap_m, 0.0)
    rest = [_at(sweep, xy, cum, resume_t)] + [w for w, c in zip(sweep, cum) if c > resume_t + 1e-9]
    return lo, upto(lo), rest


def _at(sweep: list[Waypoint], xy: np.ndarray, cum: np.ndarray, t: float) -> Waypoint:
    k = min(max(int(np.searchsorted(cum, t, side="right")) - 1, 0), len(xy) - 2)
    f = (t - cum[k]) / max(cum[k + 1] - cum[k], 1e-12)
    x, y = xy[k] + f * (xy[k + 1] - xy[k])
    return Waypoint(float(x), float(y), "sweep", sweep[k + 1].swath)


def _assemble(cores: list[list[Waypoint]], dock: XY, entry: XY, finder: PathFinder,
              profile: FlightProfile) -> list[Sortie]:
    sorties: list[Sortie] = []
    r = 0
    for n, body in enumerate(cores, start=1):
        part = _sweep_part(body)
        numbered = [Waypoint(w.x_m, w.y_m, w.kind, w.swath, r + j) for j, w in enumerate(part)]
        head = _dock_leg(finder, dock, entry, part[0].xy)
        back = finder.path(part[-1].xy, entry)[1:] + ([dock] if entry != dock else [])
        wps = ([Waypoint(x, y, "transit") for x, y in head] + numbered
               + [Waypoint(x, y, "transit") for x, y in back])
        xy = np.array([w.xy for w in wps])
        sorties.append(Sortie(index=n, waypoints=tuple(wps), route_start=r, route_stop=r + len(part),
                              length_m=path_length_m(xy), energy_wh=sortie_energy_wh(xy, profile),
                              duration_s=sortie_duration_s(xy, profile)))
        r += len(part)
    return sorties
