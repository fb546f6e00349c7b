"""The flight's durable state: which sorties are done, which one is in the air, what is left.

`FlightState` is an immutable value. Every transition (`start_sortie`, `reach`, `set_phase`,
`finish_sortie`) is a pure function returning a new state; `save_state` writes it atomically
(temp file in the same directory, fsync, `os.replace`), which `planner.fly` does after every
reached waypoint, so a SIGKILL at any instant leaves either the previous or the new state on
disk, never a torn one.

The sweep is identified by route indices — positions in the planner's full ordered route — so
a replanned remainder (new sorties, new waypoints such as a resume point inside a swath)
still refers to the same swaths. The file format is `yardscan.flight-state/1`:

    {"schema": ..., "plan_id": sha256 of plan.json, "next_number": int, "energy_scale": float,
     "energy_scale_weight_wh": float | null, "route": [waypoint...] (what the sorties' route_index values index),
     "done": [{"number", "origin", "plan_index", "last_reached", "complete", "energy_used_wh",
               "length_m"}...],
     "pending": [sortie...], "active": {"sortie": sortie, "phase", "last_reached",
               "fingerprint", "rtl_reason", "start_consumed_wh", "start_battery"} | null,
     "totals": {"energy_used_wh", "length_m", "sorties_flown", "replans"}}

where a sortie is {"number", "origin", "plan_index", "sortie": the planner's `Sortie` with its
waypoints in the plan's local frame: [{x_m, y_m, kind, swath, route_index}...]}.

`energy_scale` and `energy_scale_weight_wh` are the consumption prior for the next sortie
(`planner.consumption`): the scale, and how many Wh of modelled flight it is worth. Files
written before the weight was kept have no `energy_scale_weight_wh`; it reads as null, which
means the initial weight.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from planner.errors import PlanFileError
from planner.model import Route, Sortie, Waypoint
from yardcore.atomic_io import write_json_atomic

SCHEMA = "yardscan.flight-state/1"
STATE_NAME = "flight-state.json"

PHASES = ("uploaded", "armed", "flying", "returning")


class FlightStateError(PlanFileError):
    """The flight-state file is unreadable, or belongs to another plan (bad input: exit 2)."""


@dataclass(frozen=True)
class SortieSpec:
    """A sortie as flown: `number` counts flights (1, 2, …) across the original plan and replans.

    `sortie` is the planner's `Sortie` (local metres; waypoints carry their `route_index` in
    the plan's full route, None for dock legs and resume points).
    """

    number: int
    sortie: Sortie
    origin: str = "plan"  # "plan" | "replan"
    plan_index: int | None = None

    @property
    def waypoints(self) -> tuple[Waypoint, ...]:
        return self.sortie.waypoints


@dataclass(frozen=True)
class ActiveSortie:
    sortie: SortieSpec
    phase: str = "uploaded"
    last_reached: int = -1  # index into sortie.waypoints
    fingerprint: str = ""  # of the uploaded mission items
    rtl_reason: str | None = None  # set when we (or the vehicle) cut the sortie short
    start_consumed_wh: float | None = None
    start_battery: float | None = None


@dataclass(frozen=True)
class DoneSortie:
    number: int
    origin: str
    plan_index: int | None
    last_reached: int
    complete: bool
    energy_used_wh: float
    length_m: float


@dataclass(frozen=True)
class FlightState:
    """`route` is the route the active and pending sorties' `route_index` values index: the
    plan's route at first, and the replanned remainder's route after a replan."""

    plan_id: str
    route: tuple[Waypoint, ...]
    pending: tuple[SortieSpec, ...]
    done: tuple[DoneSortie, ...] = ()
    active: ActiveSortie | None = None
    next_number: int = 1
    energy_scale: float = 1.0  # observed / modelled consumption, carried across sorties
    energy_scale_weight_wh: float | None = None  # its weight (None: the initial one)
    totals: dict[str, float] = field(default_factory=dict)

    @property
    def finished(self) -> bool:
        return self.active is None and not self.pending

    @property
    def sorties_known(self) -> int:
        return len(self.done) + (self.active is not None) + len(self.pending)


def initial_state(plan_id: str, route: Route, sorties: Sequence[Sortie],
                  from_sortie: int = 1) -> FlightState:
    """A fresh state flying plan sorties `from_sortie`… (1-based) of `route` in order."""
    specs = tuple(SortieSpec(number=i + 1, sortie=s, origin="plan", plan_index=i)
                  for i, s in enumerate(sorties) if i + 1 >= from_sortie)
    return FlightState(plan_id=plan_id, route=route.waypoints, pending=specs,
                       next_number=(specs[-1].number + 1) if specs else 1,
                       totals={"energy_used_wh": 0.0, "length_m": 0.0, "sorties_flown": 0,
                               "replans": 0})


def start_sortie(state: FlightState, fingerprint: str, consumed_wh: float | None,
                 battery: float | None) -> FlightState:
    """Make the first pending sortie active, with its uploaded mission's `fingerprint`."""
    if state.active is not None:
        raise ValueError("a sortie is already active")
    if not state.pending:
        raise ValueError("no sortie left to start")
    active = ActiveSortie(sortie=state.pending[0], fingerprint=fingerprint,
                          start_consumed_wh=consumed_wh, start_battery=battery)
    return dataclasses.replace(state, active=active, pending=state.pending[1:])


def reach(state: FlightState, waypoint_index: int) -> FlightState:
    """Record that the active sortie reached its waypoint `waypoint_index` (never goes back)."""
    active = _active(state)
    if waypoint_index <= active.last_reached:
        return state
    if waypoint_index >= len(active.sortie.waypoints):
        raise ValueError(f"waypoint {waypoint_index} beyond the sortie's "
                         f"{len(active.sortie.waypoints)}")
    return dataclasses.replace(
        state, active=dataclasses.replace(active, last_reached=waypoint_index))


def set_phase(state: FlightState, phase: str, rtl_reason: str | None = None) -> FlightState:
    if phase not in PHASES:
        raise ValueError(f"unknown phase {phase!r}")
    active = _active(state)
    reason = rtl_reason if rtl_reason is not None else active.rtl_reason
    return dataclasses.replace(
        state, active=dataclasses.replace(active, phase=phase, rtl_reason=reason))


def set_energy_scale(state: FlightState, scale: float, weight_wh: float) -> FlightState:
    """Keep the consumption prior for the next sortie: `scale`, worth `weight_wh` Wh."""
    return dataclasses.replace(state, energy_scale=scale, energy_scale_weight_wh=weight_wh)


def active_complete(state: FlightState) -> bool:
    """Whether the active sortie has reached its last waypoint."""
    active = _active(state)
    return active.last_reached >= len(active.sortie.waypoints) - 1


def finish_sortie(state: FlightState, energy_used_wh: float, length_m: float,
                  replanned: tuple[Route, Sequence[Sortie]] | None = None) -> FlightState:
    """Close the active sortie. `replanned` — the remainder's route and its sorties — replaces
    `route` and `pending`."""
    active = _active(state)
    done = DoneSortie(number=active.sortie.number, origin=active.sortie.origin,
                      plan_index=active.sortie.plan_index, last_reached=active.last_reached,
                      complete=active_complete(state), energy_used_wh=energy_used_wh,
                      length_m=length_m)
    pending = state.pending
    next_number = state.next_number
    route = state.route
    if replanned is not None:
        first = active.sortie.number + 1
        route = replanned[0].waypoints
        pending = tuple(SortieSpec(number=first + i, sortie=s, origin="replan")
                        for i, s in enumerate(replanned[1]))
        next_number = first + len(pending)
    else:
        pending = tuple(dataclasses.replace(s, number=active.sortie.number + 1 + i)
                        for i, s in enumerate(pending))
        next_number = active.sortie.number + 1 + len(pending)
    totals = dict(state.totals)
    totals["energy_used_wh"] = totals.get("energy_used_wh", 0.0) + energy_used_wh
    totals["length_m"] = totals.get("length_m", 0.0) + length_m
    totals["sorties_flown"] = totals.get("sorties_flown", 0) + 1
    totals["replans"] = totals.get("replans", 0) + (replanned is not None)
    return dataclasses.replace(state, active=None, done=state.done + (done,), pending=pending,
                               route=route, next_number=next_number, totals=totals)


def restart_active(state: FlightState) -> FlightState:
    """Put an active sortie that never took off back at the head of `pending`."""
    active = _active(state)
    return dataclasses.replace(state, active=None, pending=(active.sortie,) + state.pending)


def _active(state: FlightState) -> ActiveSortie:
    if state.active is None:
        raise ValueError("no active sortie")
    return state.active


# -- persistence ---------------------------------------------------------------------------


def state_to_json(state: FlightState) -> dict[str, Any]:
    return {"schema": SCHEMA, **dataclasses.asdict(state)}


def state_from_json(data: Any) -> FlightState:
    if not isinstance(data, dict) or data.get("schema") != SCHEMA:
        raise FlightStateError(f"not a {SCHEMA} file")
    try:
        active = data["active"]
        return FlightState(
            plan_id=str(data["plan_id"]),
            route=tuple(Waypoint(**w) for w in data["route"]),
            pending=tuple(_sortie(s) for s in data["pending"]),
            done=tuple(DoneSortie(**d) for d in data["done"]),
            active=None if active is None else ActiveSortie(
                **{**active, "sortie": _sortie(active["sortie"])}),
            next_number=int(data["next_number"]),
            energy_scale=float(data["energy_scale"]),
            energy_scale_weight_wh=_optional_float(data.get("energy_scale_weight_wh")),
            totals={k: float(v) for k, v in data["totals"].items()},
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise FlightStateError(f"malformed flight state: {exc}") from exc


def _optional_float(value: Any) -> float | None:
    return None if value is None else float(value)


def _sortie(data: dict[str, Any]) -> SortieSpec:
    raw = data["sortie"]
    sortie = Sortie(**{**raw, "waypoints": tuple(Waypoint(**w) for w in raw["waypoints"])})
    return SortieSpec(number=int(data["number"]), origin=str(data["origin"]),
                      plan_index=data["plan_index"], sortie=sortie)


def save_state(path: Path, state: FlightState) -> None:
    """Write `state` to `path` atomically and durably."""
    write_json_atomic(path, state_to_json(state))


def load_state(path: Path) -> FlightState | None:
    """The state saved at `path`, or None if there is none."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return None
    except OSError as exc:
        raise FlightStateError(f"cannot read {path}: {exc}") from exc
    try:
        data = json.loads(text)
    except ValueError as exc:
        raise FlightStateError(f"{path} is not JSON: {exc}") from exc
    try:
        return state_from_json(data)
    except FlightStateError as exc:
        raise FlightStateError(f"{path}: {exc}") from None
