"""The flight executor: fly every sortie of a plan on a PX4 vehicle, and never lose progress.

`Flight(plan, …, vehicle, …).run()` runs this loop until the whole route is flown:

1. **Ready.** Wait until the vehicle is connected, has home and a global position, reports
   armable, and then for a warm-up margin of vehicle time (real PX4 SITL accepted arming right
   after estimator alignment, then detected a false takeoff and sat in LAND; a margin of ~10 s
   made it reliable). Wait for the battery to reach `charge_to` at the dock.
2. **Upload.** Turn the next sortie into mission items (`planner.mission`: the same items as
   `sortie-NN.plan`, ending with NAV_LAND on the dock after the planned obstacle-free return,
   which is what the planner's energy budget counts — PX4's RTL would first climb to
   RTL_RETURN_ALT), fit them to MIS_DIST_1WP (`planner.mission_fit.fit_first_waypoint`),
   upload them with MissionRaw (`UPLOAD_ATTEMPTS` tries for a transfer that times out, none
   for a refusal), download them again and compare (`planner.mission_fit.mission_mismatch`).
3. **Fly.** Arm (`FlyOptions.arm_attempts` tries), start, and follow MISSION_ITEM_REACHED
   (de-duplicated: PX4 repeats the last one about once a second) and MISSION_CURRENT (which
   fills the gaps after a link loss), mapped back to the sortie's waypoints
   (`planner.mission_fit`). After every reached waypoint the flight state is written
   atomically (`planner.flight_state`) and a line is appended to `flight-log.jsonl`
   (`yardcore.flight_log`).
4. **Watch the battery.** At every look at the telemetry, compare the plan's own energy count
   for the progress made (`planner.return_policy.flown_energy_wh`) with what the battery
   reports (its energy counter where the autopilot has one, else the drop of its percentage):
   `planner.consumption.estimate` turns them, with the prior carried in the flight state,
   into the consumption scale (`energy_scale`). Scaled by it, PX4's RTL from where the vehicle
   is and the rest of the planned sortie are weighed against the battery and the reserve, and
   RTL is commanded when `planner.return_policy.return_due` says so.
5. **Land.** Wait for the landing and the disarm. The same estimate, with the sortie's last
   samples, becomes the prior of the next sortie (`planner.consumption.next_prior`). A sortie
   cut short (by us, by the operator or by PX4's own failsafe) gets its remainder
   (`planner.return_policy.remainder_route`: from the interrupted swath, backed off by the
   plan's overlap) replanned into new sorties with the planner's own splitter and the energy
   model scaled by that estimate (never below ×1).

Progress: no sortie is flown that cannot cover new swath, and the executor never loops. A
replan whose first swath left a full charge less the reserve cannot fly at the estimate
(with the way there and back) fails with `PackTooSmall` (exit 2), saying the numbers. A sortie
cut short before covering any new swath (`planner.return_policy.new_sweep_m`) gets one more
try; if the next one covers none either, the executor stops: with `ConsumptionUnstable`
(exit 1) when both were sent home for low battery — they were planned to fit, so the estimate
does not describe the battery — and with a `VehicleError` otherwise.

Resuming: when the state file names an active sortie, `Flight.run` first works out what the
vehicle is doing (flying that mission, returning, or landed) and continues from there.

Stopping (`StopControl`): one interrupt finishes the current sortie and stops; a second one
commands RTL at once, saves the state and stops (`FlightAborted`).

Every decision that does not touch the vehicle is a pure function in `planner.mission_fit` (the
mission items and PX4's answers about them) or `planner.return_policy` (PX4's energy, the RTL
decision, what a cut-short sortie leaves); this module holds the asyncio loop around them.
"""

from __future__ import annotations

import asyncio
import dataclasses
import functools
import logging
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from planner import consumption as cons
from planner import flight_state as fs
from planner.consumption import ConsumptionEstimate, ConsumptionPrior
from planner.errors import (
    ConsumptionUnstable,
    InfeasiblePlan,
    PackTooSmall,
    ParameterError,
    PlanFileError,
    PlannerError,
    UploadRejected,
    VehicleError,
)
from planner.flight_state import FlightState, SortieSpec
from planner.mission import MissionItem, sortie_mission_items
from planner.mission_fit import (
    fit_first_waypoint,
    fresh_reached,
    map_items_to_waypoints,
    mission_fingerprint,
    mission_mismatch,
    waypoint_seq,
)
from planner.model import XY, Area, Plan, Route, Sortie
from planner.plan_io import sortie_file_name
from planner.return_policy import (
    LAND_DETECT_S,
    RESERVE_TOLERANCE,
    Px4Profile,
    coverage_done,
    finish_energy_wh,
    flown_energy_wh,
    landing_reserve,
    last_full_swath,
    new_sweep_m,
    planned_path_m,
    remainder_route,
    remaining_sortie_m,
    return_due,
    return_energy_wh,
    scaled_model,
    sortie_overhead_wh,
    split_capacity_wh,
    swath_runs,
)
from planner.route import PathFinder, flyable_area
from planner.sorties import MIN_PROGRESS_M, FlightProfile, route_of, sortie_energy_wh, split_route
from planner.vehicle import MISSION_STATE_COMPLETE, Vehicle, VehicleStatus
from yardcore.energy import EnergyModel, power_w
from yardcore.flight_log import FlightLog
from yardcore.retry import Backoff, retry

log = logging.getLogger(__name__)

# PX4's mission transfer times out now and then right after a new MAVSDK instance connects.
UPLOAD_ATTEMPTS = 3
AIRBORNE_ALT_M = 0.3  # below this relative altitude an armed vehicle counts as on the ground


class FlightAborted(PlannerError):
    """The operator interrupted twice: RTL was commanded and the state saved."""


class FlightStopped(PlannerError):
    """The operator asked to stop after the current sortie, and it has landed."""



@dataclass(frozen=True)
class FlyOptions:
    charge_to: float = 0.95
    warmup_margin_s: float = 10.0  # vehicle seconds after home, position and armable
    dry_run: bool = False
    tick_s: float = 0.1  # wall seconds between looks at the telemetry
    stale_s: float = 3.0  # wall seconds without telemetry before the link counts as lost
    link_timeout_s: float = 120.0  # wall seconds of link loss before giving up (state is kept)
    ready_timeout_s: float = 4 * 3600.0  # wall seconds for readiness and charging
    not_ready_timeout_s: float = 600.0  # wall seconds a vehicle may stay unready (no charge)
    sortie_time_factor: float = 3.0  # a sortie may take this × its planned vehicle time + 300 s
    arm_attempts: int = 3
    retry_s: float = 1.0  # wall seconds between arming or mission upload attempts

    @property
    def retry_backoff(self) -> Backoff:
        """The pause between arming or mission upload attempts: `retry_s`, always the same."""
        return Backoff(self.retry_s, self.retry_s, factor=1.0)


@dataclass(frozen=True)
class Progress:
    """One look at the flight, for the display."""

    phase: str  # "connecting" | "waiting" | "charging" | "flying" | "returning" | "done"
    sortie: int = 0
    sorties: int = 0
    waypoint: int = 0
    waypoints: int = 0
    battery: float | None = None
    charge_to: float | None = None
    home_m: float | None = None
    eta_s: float | None = None
    message: str = ""


class ProgressSink(Protocol):
    def update(self, progress: Progress) -> None: ...

    def note(self, message: str) -> None: ...


class NullProgress:
    def update(self, progress: Progress) -> None:
        pass

    def note(self, message: str) -> None:
        log.info("%s", message)


class StopControl:
    """Operator interrupts: the first finishes the sortie and stops, the second RTLs now."""

    def __init__(self) -> None:
        self.requests = 0
        self.abort = asyncio.Event()

    def interrupt(self) -> None:
        self.requests += 1
        if self.requests >= 2:
            self.abort.set()

    @property
    def stop_after_sortie(self) -> bool:
        return self.requests >= 1


@dataclass(frozen=True)
class FlightSummary:
    complete: bool
    sorties_planned: int
    sorties_flown: int
    replans: int
    length_m: float
    energy_used_wh: float
    energy_planned_wh: float
    vehicle_time_s: float
    wall_time_s: float
    dry_run: bool = False
    reason: str = ""


@dataclass(frozen=True)
class FlownTrack:
    """The horizontal length of the track flown while airborne, from the vehicle's position
    samples in vehicle time; a sample no newer than the last one is ignored."""

    length_m: float = 0.0
    last: tuple[float, float, float, float] | None = None  # (t_s, x_m, y_m, alt_m)

    def extended(self, t_s: float, xy: XY, alt_m: float, airborne: bool) -> FlownTrack:
        """The track with one more sample; the way to it counts only if `airborne`."""
        sample = (t_s, xy[0], xy[1], alt_m)
        if self.last is None:
            return dataclasses.replace(self, last=sample)
        if t_s <= self.last[0]:
            return self
        if not airborne:
            return dataclasses.replace(self, last=sample)
        d_m = math.hypot(xy[0] - self.last[1], xy[1] - self.last[2])
        return FlownTrack(self.length_m + d_m, sample)


@dataclass
class _SortieRun:
    """What the follow loop learns about the active sortie (not persisted: rebuilt on resume)."""

    items: list[MissionItem]
    seq_map: list[int | None]
    last_seq: int = -1
    airborne: bool = False
    stop_xy: XY | None = None
    track: FlownTrack = FlownTrack()
    start_vehicle_time_s: float | None = None
    vehicle_step_s: float = 0.0  # vehicle time between two looks at the telemetry
    started_at_s: float = 0.0  # wall time the mission was started (0: resumed, trust all)
    seen_mission: bool = False  # mission mode seen airborne in this sortie
    pending_reached: list[int] = dataclasses.field(default_factory=list)  # not yet confirmed
    consumed_wh: float = 0.0  # what the battery counter says this sortie used
    prev_consumed_wh: float | None = None
    lowest_battery: float | None = None  # the lowest battery_remaining seen while armed
    last_modelled_wh: float = 0.0  # `flown_energy_wh` at the last position seen
    last_vehicle_time_s: float | None = None


class Flight:
    """One run of `yard-plan fly`: owns the state file, the flight log and the vehicle."""

    def __init__(self, plan: Plan, plan_id: str, vehicle: Vehicle, state_path: Path,
                 flight_log: FlightLog, options: FlyOptions, control: StopControl,
                 progress: ProgressSink, plan_dir: Path | None = None) -> None:
        self.plan = plan
        self.plan_id = plan_id
        self.plan_dir = plan_dir  # where sortie-NN.plan files live, checked by the dry run
        self.vehicle = vehicle
        self.state_path = state_path
        self.flog = flight_log
        self.options = options
        self.control = control
        self.progress = progress
        self.frame = plan.yard.frame
        self.state: FlightState | None = None
        self.px4 = Px4Profile()
        self.mis_dist_1wp_m: float | None = None
        self._finder: PathFinder | None = None
        self._plan_index = {_xy_key(w.xy): k for k, w in enumerate(plan.route.waypoints)}
        self._warm = False
        # The sorties in a row, up to the last one landed, that were cut short before covering
        # any new swath: (number, why it was cut short, its final estimate).
        self._fruitless: list[tuple[int, str | None, ConsumptionEstimate]] = []
        self._t0_wall = time.monotonic()
        self._t0_vehicle: float | None = None

    # -- entry ---------------------------------------------------------------------------

    async def run(self, from_sortie: int = 1) -> FlightSummary:
        if not 1 <= from_sortie <= len(self.plan.sorties):
            raise ParameterError(
                f"--from-sortie {from_sortie} outside 1..{len(self.plan.sorties)}")
        await self._wait_telemetry()
        st = self.vehicle.status()
        self._t0_vehicle = st.vehicle_time_s
        await self._read_params()
        self.progress.note(
            f"vehicle: {st.flight_mode}, {'armed' if st.armed else 'disarmed'}, battery "
            f"{_pct(st.battery_remaining)}, {self._distance_to_dock_m(st):.0f} m from the dock; "
            f"MIS_DIST_1WP {_num(self.mis_dist_1wp_m)} m, RTL_RETURN_ALT "
            f"{self.px4.return_alt_m:.0f} m")
        if self.options.dry_run:
            return await self._dry_run(from_sortie)
        self.state = self._load_or_start(from_sortie)
        if self.state.active is not None:
            await self._resume()
        while not self.state.finished:
            if self.control.stop_after_sortie:
                raise FlightStopped(self._stop_message())
            await self._fly_next()
        self.flog.write("flight_end", complete=True, reason="done")
        return self._summary(complete=True, reason="done")

    def _load_or_start(self, from_sortie: int) -> FlightState:
        saved = fs.load_state(self.state_path)
        if saved is not None:
            if saved.plan_id != self.plan_id:
                raise fs.FlightStateError(
                    f"{self.state_path} belongs to another plan; remove it to start over")
            if from_sortie != 1:
                log.warning("--from-sortie ignored: resuming the saved flight state")
            to_go = len(saved.pending) + (saved.active is not None)
            self.progress.note(f"resuming: {_n(len(saved.done), 'sortie')} done, {to_go} to go")
            return saved
        state = fs.initial_state(self.plan_id, self.plan.route, self.plan.sorties, from_sortie)
        self._save(state)
        return state

    def _save(self, state: FlightState) -> None:
        self.state = state
        fs.save_state(self.state_path, state)

    async def _read_params(self) -> None:
        """PX4's parameters that the return estimate and the mission fit depend on (PX4's
        defaults where the vehicle does not have one)."""
        names = ("RTL_RETURN_ALT", "MPC_LAND_SPEED", "MPC_LAND_ALT1", "MPC_TKO_SPEED",
                 "COM_DISARM_LAND")
        got = {n: await self.vehicle.get_param_float(n) for n in names}
        known = {n: v for n, v in got.items() if v is not None and math.isfinite(v) and v >= 0}
        base = Px4Profile()
        self.px4 = dataclasses.replace(
            base, return_alt_m=known.get("RTL_RETURN_ALT", base.return_alt_m),
            land_speed_m_s=known.get("MPC_LAND_SPEED", 0.0) or base.land_speed_m_s,
            slow_below_m=known.get("MPC_LAND_ALT1", base.slow_below_m),
            takeoff_speed_m_s=known.get("MPC_TKO_SPEED", 0.0) or base.takeoff_speed_m_s,
            disarm_s=LAND_DETECT_S + known.get("COM_DISARM_LAND", base.disarm_s - LAND_DETECT_S))
        self.mis_dist_1wp_m = await self.vehicle.get_param_float("MIS_DIST_1WP")

    # -- waiting -------------------------------------------------------------------------

    async def _wait_telemetry(self) -> None:
        """Until position, landed state, flight mode, battery and the vehicle clock are known."""
        async with asyncio.timeout(self.options.link_timeout_s):
            while True:
                st = self.vehicle.status()
                if st.has_position and st.vehicle_time_s is not None \
                        and st.landed_state != "unknown" and st.flight_mode != "unknown" \
                        and st.battery_remaining is not None:
                    return
                await self.vehicle.wait_update(1.0)

    async def _wait_ready(self, sortie_no: int) -> None:
        """Connected, home, global position, armable (+ warm-up), and charged to `charge_to`."""
        opts = self.options
        ready_since: float | None = None
        unready_since: float | None = None
        charge_from: float | None = None
        t_charge0: float | None = None
        async with asyncio.timeout(opts.ready_timeout_s):
            while True:
                await asyncio.sleep(opts.tick_s)
                self._check_abort_on_ground()
                st = self.vehicle.status()
                fresh = time.monotonic() - st.received_monotonic_s < opts.stale_s
                healthy = st.connected and fresh and st.home_ok and st.global_position_ok \
                    and st.armable and not st.armed and st.landed
                now = st.vehicle_time_s or 0.0
                if not healthy:
                    ready_since = None
                    unready_since = unready_since or time.monotonic()
                    if time.monotonic() - unready_since > opts.not_ready_timeout_s:
                        raise VehicleError(f"the vehicle has not been ready for "
                                           f"{opts.not_ready_timeout_s:.0f} s: "
                                           f"{self._not_ready_reason(st, fresh)}")
                else:
                    unready_since = None
                    if ready_since is None:
                        ready_since = now
                warm = self._warm or (ready_since is not None
                                      and now - ready_since >= opts.warmup_margin_s)
                battery = st.battery_remaining
                charged = battery is not None and battery >= opts.charge_to - 1e-9
                if charge_from is None and battery is not None and not charged:
                    charge_from, t_charge0 = battery, now
                phase = "charging" if (battery is not None and not charged) else "waiting"
                self.progress.update(Progress(
                    phase=phase, sortie=sortie_no, sorties=self._sorties_known(),
                    battery=battery, charge_to=opts.charge_to,
                    message="" if healthy else self._not_ready_reason(st, fresh)))
                if healthy and warm:
                    self._warm = True
                if healthy and warm and charged:
                    if charge_from is not None:
                        self.flog.write("charge", **{"from": charge_from, "to": battery},
                                        duration_s=round(now - (t_charge0 or now), 1),
                                        vehicle_time_s=now)
                    return

    @staticmethod
    def _not_ready_reason(st: VehicleStatus, fresh: bool) -> str:
        for ok, what in ((st.connected and fresh, "no link"), (st.home_ok, "no home"),
                         (st.global_position_ok, "no global position"),
                         (not st.armed, "armed"), (st.landed, "not landed"),
                         (st.armable, "not armable")):
            if not ok:
                return what
        return ""

    def _check_abort_on_ground(self) -> None:
        if self.control.abort.is_set():
            raise FlightAborted("interrupted twice on the ground: state saved")
        if self.control.stop_after_sortie:
            raise FlightStopped(self._stop_message())

    def _stop_message(self) -> str:
        left = self.state.sorties_known - len(self.state.done) if self.state else 0
        return f"stopped on request with {_n(left, 'sortie')} left; run again to continue"

    # -- one sortie ----------------------------------------------------------------------

    def _mission_for(self, spec: SortieSpec) -> tuple[list[MissionItem], list[int | None]]:
        items = sortie_mission_items(spec.sortie, self.frame, self.plan.yard.dock_xy,
                                     self.plan.speed_m_s, self.plan.altitude_m, end="land")
        st = self.vehicle.status()
        if st.has_position:
            here = self._xy(st.lat_deg, st.lon_deg)  # type: ignore[arg-type]
            items, inserted = fit_first_waypoint(items, here, self.frame, self.mis_dist_1wp_m)
            if inserted:
                self.progress.note(f"sortie {spec.number}: first waypoint beyond MIS_DIST_1WP "
                                   f"({self.mis_dist_1wp_m:.0f} m): inserted {inserted} "
                                   "transit waypoint(s)")
        return items, map_items_to_waypoints(items, spec.sortie, self.frame)

    async def _upload_verified(self, items: Sequence[MissionItem]) -> None:
        async def upload() -> UploadRejected | None:
            try:
                await self.vehicle.upload_mission(items)
            except UploadRejected as exc:  # the vehicle's answer, not a failed transfer
                return exc
            return None

        def retrying(failures: int, exc: BaseException) -> None:
            log.warning("mission upload failed (%s); attempt %d of %d", exc, failures + 1,
                        UPLOAD_ATTEMPTS)
            self.flog.write("upload_retry", attempt=failures, error=str(exc))

        # A timeout or a busy link (any other VehicleError): the transfer may go through.
        rejected = await retry(upload, attempts=UPLOAD_ATTEMPTS, backoff=self.options.retry_backoff,
                               retry_on=(VehicleError,), on_retry=retrying)
        if rejected is not None:
            raise rejected
        stored = await self.vehicle.download_mission()
        why = mission_mismatch(items, stored)
        if why is not None:
            raise UploadRejected(f"the mission read back differs from the one uploaded: {why}")

    async def _fly_next(self) -> None:
        assert self.state is not None
        spec = self.state.pending[0]
        await self._wait_ready(spec.number)
        items, seq_map = self._mission_for(spec)
        await self._upload_verified(items)
        st = self.vehicle.status()
        consumed, battery = st.battery_consumed_wh, st.battery_remaining
        self._save(fs.start_sortie(self.state, mission_fingerprint(items), consumed, battery))
        self.flog.write("sortie_start", sortie=spec.number, of=self._sorties_known(),
                        origin=spec.origin, plan_sortie=spec.plan_index, items=len(items),
                        seq_to_waypoint=[self._plan_waypoint(spec.sortie, j) for j in seq_map],
                        battery=battery, vehicle_time_s=st.vehicle_time_s)
        self.progress.note(f"sortie {spec.number}/{self._sorties_known()}: "
                           f"{len(spec.waypoints)} waypoints, battery {_pct(battery)}")
        try:
            await self._arm()
        except VehicleError:
            self._save(fs.restart_active(self.state))
            raise
        self._save(fs.set_phase(self.state, "armed"))
        self.vehicle.take_reached()  # whatever is queued belongs to an earlier mission
        try:
            await self._start_mission()
        except VehicleError:
            self._save(fs.restart_active(self.state))  # it never took off
            raise
        self._save(fs.set_phase(self.state, "flying"))
        run = _SortieRun(items=items, seq_map=seq_map, prev_consumed_wh=consumed,
                         started_at_s=time.monotonic())
        self.vehicle.take_track()  # the track before take-off is not part of this sortie
        await self._follow(run)

    async def _arm(self) -> None:
        await retry(self.vehicle.arm, attempts=self.options.arm_attempts,
                    backoff=self.options.retry_backoff, retry_on=(VehicleError,),
                    on_retry=lambda _, exc: log.warning("arming failed (%s); retrying", exc))

    async def _start_mission(self) -> None:
        """Switch the armed vehicle into its mission, re-arming first if it disarmed itself.

        PX4 refuses the mission mode ("Switching to Mission is currently not available") for a
        moment after an upload, until its navigator has checked the new mission; and it
        disarms by itself after COM_DISARM_PRFLT seconds on the ground. A refusal is therefore
        tried again, as a pilot would, before the sortie counts as not flown."""
        tries = 0

        async def attempt() -> None:
            nonlocal tries
            tries += 1
            if tries > 1 and not self.vehicle.status().armed:
                await self.vehicle.arm()
            await self.vehicle.start_mission()

        def retrying(failures: int, exc: BaseException) -> None:
            log.warning("start mission failed (%s); attempt %d of %d", exc, failures + 1,
                        self.options.arm_attempts)
            self.flog.write("start_retry", attempt=failures, error=str(exc))

        await retry(attempt, attempts=self.options.arm_attempts,
                    backoff=self.options.retry_backoff, retry_on=(VehicleError,),
                    on_retry=retrying)

    def _plan_waypoint(self, sortie: Sortie, j: int | None) -> int | None:
        """The index in the plan's route of the sortie's waypoint `j` (None: not a plan point)."""
        if j is None or sortie.waypoints[j].route_index is None:
            return None
        return self._plan_index.get(_xy_key(sortie.waypoints[j].xy))

    def _sorties_known(self) -> int:
        return self.state.sorties_known if self.state else len(self.plan.sorties)

    def _xy(self, lat: float, lon: float) -> XY:
        x, y = self.frame.to_local(lon, lat)
        return float(x), float(y)

    def _distance_to_dock_m(self, st: VehicleStatus) -> float:
        x, y = self._xy(st.lat_deg, st.lon_deg)  # type: ignore[arg-type]
        dock = self.plan.yard.dock_xy
        return math.hypot(x - dock[0], y - dock[1])

    def _home_xy(self, st: VehicleStatus) -> XY:
        if st.home_lat_deg is not None and st.home_lon_deg is not None:
            return self._xy(st.home_lat_deg, st.home_lon_deg)
        return self.plan.yard.dock_xy

    # -- following -----------------------------------------------------------------------

    async def _follow(self, run: _SortieRun) -> None:
        """Follow the active sortie until the vehicle has landed and disarmed."""
        assert self.state is not None and self.state.active is not None
        opts = self.options
        spec = self.state.active.sortie
        planned_s = spec.sortie.duration_s * opts.sortie_time_factor + 300.0
        lost_since: float | None = None
        async with asyncio.timeout(planned_s + opts.link_timeout_s * 4 + 600.0):
            while True:
                await asyncio.sleep(opts.tick_s)
                st = self.vehicle.status()
                now_wall = time.monotonic()
                if now_wall - st.received_monotonic_s > opts.stale_s or not st.connected:
                    if lost_since is None:
                        lost_since = now_wall
                        self.flog.write("link", up=False, sortie=spec.number)
                        self.progress.note("link lost: the vehicle keeps flying its mission")
                    elif now_wall - lost_since > opts.link_timeout_s:
                        raise VehicleError(
                            f"no telemetry for {opts.link_timeout_s:.0f} s; the vehicle keeps "
                            "its mission; run again to resume")
                    if self.control.abort.is_set():
                        raise FlightAborted("interrupted twice while the link is down: "
                                            "state saved, vehicle not commanded")
                    continue
                if lost_since is not None:
                    lost_since = None
                    self.flog.write("link", up=True, sortie=spec.number)
                    self.progress.note("link back")
                self._take_progress(run, st)
                if st.armed or st.in_air:
                    run.airborne = True
                xy = self._xy(st.lat_deg, st.lon_deg) if st.has_position else None
                self._account(run, st)
                if st.vehicle_time_s is not None:
                    if run.start_vehicle_time_s is None:
                        run.start_vehicle_time_s = st.vehicle_time_s
                    if run.last_vehicle_time_s is not None:
                        step = st.vehicle_time_s - run.last_vehicle_time_s
                        run.vehicle_step_s = 0.8 * run.vehicle_step_s + 0.2 * max(step, 0.0)
                    run.last_vehicle_time_s = st.vehicle_time_s
                    if st.vehicle_time_s - run.start_vehicle_time_s > planned_s:
                        raise VehicleError(
                            f"sortie {spec.number} overran its time ({planned_s:.0f} s of "
                            f"vehicle time): {st.flight_mode}, "
                            f"{'armed' if st.armed else 'disarmed'}, {st.landed_state}, "
                            f"item {st.mission_seq}/{st.mission_total}")
                if self.control.abort.is_set() and self.state.active.phase != "returning":
                    await self._command_rtl(run, st, xy, "operator")
                    raise FlightAborted("interrupted twice: RTL commanded, state saved; "
                                        "run again to continue after landing")
                if self.control.abort.is_set():
                    raise FlightAborted("interrupted twice while returning: state saved")
                self._watch_mode(run, st, xy)
                await self._watch_battery(run, st, xy)
                self._show(run, st, xy)
                if run.airborne and not st.armed and st.landed:
                    self._catch_up_finished(run, st)
                    self._land(run, st)
                    return

    def _account(self, run: _SortieRun, st: VehicleStatus) -> None:
        """Integrate the model over the new track samples; add up the battery's consumption."""
        powered = st.armed or st.in_air
        for s in self.vehicle.take_track():
            xy = self._xy(s.lat_deg, s.lon_deg)
            prev_alt = run.track.last[3] if run.track.last is not None else 0.0
            airborne = powered and max(s.relative_alt_m, prev_alt) > AIRBORNE_ALT_M
            run.track = run.track.extended(s.vehicle_time_s, xy, s.relative_alt_m, airborne)
        b = st.battery_remaining
        if powered and b is not None:
            run.lowest_battery = b if run.lowest_battery is None else min(run.lowest_battery, b)
        c = st.battery_consumed_wh
        if c is not None:
            if run.prev_consumed_wh is not None:
                # The counter restarts when the pack is swapped or fully charged.
                run.consumed_wh += c - run.prev_consumed_wh if c >= run.prev_consumed_wh else c
            run.prev_consumed_wh = c

    def _current_is_ours(self, run: _SortieRun, st: VehicleStatus) -> bool:
        """Whether MISSION_CURRENT describes this sortie's mission, not the previous one's."""
        return st.mission_seq is not None and st.mission_current_at_s > run.started_at_s \
            and st.mission_total in (None, len(run.items))

    def _take_progress(self, run: _SortieRun, st: VehicleStatus) -> None:
        """Turn MISSION_ITEM_REACHED and MISSION_CURRENT into reached waypoints."""
        assert self.state is not None and self.state.active is not None
        ours = self._current_is_ours(run, st)
        # PX4 repeats the last MISSION_ITEM_REACHED for a while, so one of the previous
        # sortie's can still arrive: a seq counts only once MISSION_CURRENT of this mission
        # has got that far. (An autopilot without MISSION_CURRENT is taken at its word.)
        run.pending_reached = [q for q in run.pending_reached + self.vehicle.take_reached()
                               if q > run.last_seq]
        if st.mission_seq is None:
            seqs, run.pending_reached = run.pending_reached, []
        elif ours:
            seqs = [q for q in run.pending_reached if q <= st.mission_seq]
            run.pending_reached = [q for q in run.pending_reached if q > st.mission_seq]
        else:
            seqs = []
        if st.flight_mode == "mission" and self.state.active.phase == "flying" and ours:
            seqs.append(st.mission_seq - 1)  # type: ignore[operator]  # all before it is done
        for seq in fresh_reached(run.last_seq, sorted(seqs)):
            if seq >= len(run.items):
                continue
            first_new = run.last_seq + 1
            run.last_seq = seq
            for s in range(first_new, seq + 1):
                self._reached_item(run, s, st, inferred=s != seq)

    def _catch_up_finished(self, run: _SortieRun, st: VehicleStatus) -> None:
        """After a landing we did not watch (link loss, restart): did the mission complete?"""
        assert self.state is not None and self.state.active is not None
        if self.state.active.rtl_reason is not None or not self._current_is_ours(run, st):
            return
        if st.mission_state == MISSION_STATE_COMPLETE or st.mission_seq >= len(run.items) - 1:  # type: ignore[operator]
            last = len(run.items) - 1
            if last > run.last_seq:
                first_new = run.last_seq + 1
                run.last_seq = last
                for s in range(first_new, last + 1):
                    self._reached_item(run, s, st, inferred=True)

    def _reached_item(self, run: _SortieRun, seq: int, st: VehicleStatus, inferred: bool) -> None:
        assert self.state is not None and self.state.active is not None
        j = run.seq_map[seq]
        spec = self.state.active.sortie
        if j is not None:
            self._save(fs.reach(self.state, j))
        w = spec.waypoints[j] if j is not None else None
        self.flog.write("item_reached", sortie=spec.number, seq=seq,
                        waypoint=self._plan_waypoint(spec.sortie, j),
                        sortie_waypoint=j, kind=w.kind if w else None,
                        swath=w.swath if w else None, lat=st.lat_deg, lon=st.lon_deg,
                        battery=st.battery_remaining, inferred=inferred,
                        vehicle_time_s=st.vehicle_time_s)

    def _watch_mode(self, run: _SortieRun, st: VehicleStatus, xy: XY | None) -> None:
        """Notice PX4 returning on its own: the mission's end, or its battery failsafe."""
        assert self.state is not None and self.state.active is not None
        active = self.state.active
        if st.flight_mode == "mission" and run.airborne:
            run.seen_mission = True
        # A mode left over from the previous sortie (PX4 keeps RTL after landing) is no news.
        if active.phase != "flying" or not run.seen_mission:
            return
        if st.flight_mode not in ("return_to_launch", "land"):
            return
        done = coverage_done(active.sortie.sortie, active.last_reached)
        reason = None if done else "vehicle"
        run.stop_xy = xy
        self._save(fs.set_phase(self.state, "returning", rtl_reason=reason))
        if reason:
            self._log_rtl(run, st, reason, None, None)
            self.progress.note(f"sortie {active.sortie.number}: the vehicle returned on its own "
                               f"({st.flight_mode}); the remainder will be replanned")

    async def _watch_battery(self, run: _SortieRun, st: VehicleStatus, xy: XY | None) -> None:
        assert self.state is not None and self.state.active is not None
        active = self.state.active
        if active.phase != "flying" or st.flight_mode != "mission" or xy is None:
            return
        if st.battery_remaining is None or coverage_done(active.sortie.sortie, active.last_reached):
            return
        scale = self._estimate(run, st).scale
        return_wh, remaining_wh, reserve_wh = self._energy_budget(run, st, xy, scale)
        need_wh = return_wh + self._lookahead_wh(run, scale)
        if remaining_wh >= need_wh + reserve_wh:
            return
        finish_wh = self._finish_wh(active, st, xy, scale)
        if not return_due(remaining_wh, need_wh, reserve_wh, finish_wh, return_wh,
                          RESERVE_TOLERANCE * self.plan.battery.capacity_wh):
            return
        self.progress.note(f"sortie {active.sortie.number}: {remaining_wh:.1f} Wh left, "
                           f"{need_wh:.1f} Wh needed to return + {reserve_wh:.1f} Wh "
                           f"reserve (finishing the sortie: {finish_wh:.1f} Wh): returning early")
        await self._command_rtl(run, st, xy, "low_battery", need_wh, remaining_wh, finish_wh)

    def _energy_budget(self, run: _SortieRun, st: VehicleStatus, xy: XY, scale: float
                       ) -> tuple[float, float, float]:
        """(the return's need, what the battery holds, what must stay in it), in Wh."""
        home = self._home_xy(st)
        model = scaled_model(self.plan.energy, scale)
        need = return_energy_wh(model, math.hypot(xy[0] - home[0], xy[1] - home[1]),
                                st.relative_alt_m or 0.0, self.plan.speed_m_s,
                                self.px4)
        capacity = self.plan.battery.capacity_wh
        return need, (st.battery_remaining or 0.0) * capacity, self._reserve(run) * capacity

    def _reserve(self, run: _SortieRun) -> float:
        """The fraction of the pack that must be left on landing (`landing_reserve`)."""
        return landing_reserve(self.plan.battery.reserve,
                               energy_counter=run.prev_consumed_wh is not None)

    def _lookahead_wh(self, run: _SortieRun, scale: float) -> float:
        """Energy spent until the next look at the telemetry, so the check is not late."""
        step_s = max(run.vehicle_step_s, 1.0)
        return 2.0 * power_w(self.plan.energy, self.plan.speed_m_s) * scale * step_s / 3600.0

    def _finish_wh(self, active: fs.ActiveSortie, st: VehicleStatus, xy: XY, scale: float
                   ) -> float:
        """Energy to fly the rest of the sortie as planned from the vehicle's altitude, then
        land (`finish_energy_wh`)."""
        model = scaled_model(self.plan.energy, scale)
        profile = FlightProfile(model, self.plan.speed_m_s, max(st.relative_alt_m or 0.0, 0.1),
                                self.plan.corner_s)
        return finish_energy_wh(active.sortie.sortie, active.last_reached, xy, profile, self.px4)

    def _observed_wh(self, run: _SortieRun, st: VehicleStatus) -> float | None:
        """Energy the battery reports spent on this sortie (counter, else its percentage)."""
        assert self.state is not None and self.state.active is not None
        lowest = run.lowest_battery if run.lowest_battery is not None else st.battery_remaining
        return cons.observed_energy_wh(
            self.plan.battery.capacity_wh, self.state.active.start_battery, lowest,
            run.consumed_wh if run.prev_consumed_wh is not None else None)

    def _prior(self) -> ConsumptionPrior:
        """What the flight state believes about the consumption before the active sortie."""
        assert self.state is not None
        return cons.saved_prior(self.state.energy_scale, self.state.energy_scale_weight_wh,
                                self.plan.battery.capacity_wh)

    def _estimate(self, run: _SortieRun, st: VehicleStatus, landed: bool = False
                  ) -> ConsumptionEstimate:
        """The consumption estimate now: the one function for the RTL decision and the replan."""
        return cons.estimate(self._prior(), self._observed_wh(run, st),
                             self._modelled_wh(run, st, landed))

    def _modelled_wh(self, run: _SortieRun, st: VehicleStatus, landed: bool) -> float:
        """What the plan's model says the sortie has spent so far (`flown_energy_wh`): nothing
        before arming; up to the vehicle, or to where it was sent home (the way home counted
        as PX4's RTL once it has landed); the whole sortie once it has landed complete."""
        assert self.state is not None and self.state.active is not None
        active = self.state.active
        sortie = active.sortie.sortie
        profile = FlightProfile(self.plan.energy, self.plan.speed_m_s, self.plan.altitude_m,
                                self.plan.corner_s)
        if landed and run.stop_xy is None and coverage_done(sortie, active.last_reached):
            return (sortie_energy_wh(np.array([w.xy for w in sortie.waypoints]), profile)
                    + sortie_overhead_wh(self.plan.energy, self.plan.altitude_m, self.px4))
        if not run.airborne:
            return 0.0
        if run.stop_xy is None:
            if not st.has_position:
                return run.last_modelled_wh
            run.last_modelled_wh = flown_energy_wh(sortie, active.last_reached,
                                                   self._xy(st.lat_deg, st.lon_deg), profile,
                                                   self.px4)
            return run.last_modelled_wh
        to_stop = flown_energy_wh(sortie, active.last_reached, run.stop_xy, profile, self.px4)
        if not landed:
            return to_stop
        home = self._home_xy(st)
        return to_stop + return_energy_wh(
            self.plan.energy, math.hypot(run.stop_xy[0] - home[0], run.stop_xy[1] - home[1]),
            self.plan.altitude_m, self.plan.speed_m_s, self.px4)

    async def _command_rtl(self, run: _SortieRun, st: VehicleStatus, xy: XY | None, reason: str,
                           need_wh: float | None = None, remaining_wh: float | None = None,
                           finish_wh: float | None = None) -> None:
        assert self.state is not None
        run.stop_xy = xy
        self._save(fs.set_phase(self.state, "returning", rtl_reason=reason))
        self._log_rtl(run, st, reason, need_wh, remaining_wh, finish_wh)
        await self.vehicle.return_to_launch()

    def _log_rtl(self, run: _SortieRun, st: VehicleStatus, reason: str,
                 need_wh: float | None, remaining_wh: float | None,
                 finish_wh: float | None = None) -> None:
        assert self.state is not None and self.state.active is not None
        active = self.state.active
        self.flog.write("rtl", sortie=active.sortie.number, reason=reason,
                        last_waypoint=self._plan_waypoint(active.sortie.sortie,
                                                          active.last_reached
                                                          if active.last_reached >= 0 else None),
                        last_full_swath=last_full_swath(active.sortie.sortie, active.last_reached),
                        need_wh=_r(need_wh), remaining_wh=_r(remaining_wh),
                        finish_wh=_r(finish_wh), **_estimate_fields(self._estimate(run, st)),
                        lat=st.lat_deg, lon=st.lon_deg, vehicle_time_s=st.vehicle_time_s)

    def _show(self, run: _SortieRun, st: VehicleStatus, xy: XY | None) -> None:
        assert self.state is not None and self.state.active is not None
        active = self.state.active
        home = self._home_xy(st)
        home_m = math.hypot(xy[0] - home[0], xy[1] - home[1]) if xy else None
        eta = None
        if xy is not None:
            if active.phase == "returning":
                left_m = home_m or 0.0
            else:
                left_m = remaining_sortie_m(active.sortie.sortie, active.last_reached, xy)
            eta = left_m / self.plan.speed_m_s + max(st.relative_alt_m or 0.0, 0.0) / \
                self.plan.energy.descent_rate_m_s
        self.progress.update(Progress(
            phase=active.phase if active.phase == "returning" else "flying",
            sortie=active.sortie.number, sorties=self._sorties_known(),
            waypoint=active.last_reached + 1, waypoints=len(active.sortie.waypoints),
            battery=st.battery_remaining, home_m=home_m, eta_s=eta))

    def _land(self, run: _SortieRun, st: VehicleStatus) -> None:
        """The vehicle is down and disarmed: close the sortie, replanning what it left."""
        assert self.state is not None and self.state.active is not None
        active = self.state.active
        sortie = active.sortie.sortie
        est = self._estimate(run, st, landed=True)  # what the RTL decision saw, landed
        used = est.observed_wh or 0.0
        prior = cons.next_prior(est, self.plan.battery.capacity_wh)
        self.state = fs.set_energy_scale(self.state, prior.scale, prior.weight_wh)
        done = coverage_done(sortie, active.last_reached)
        replanned = None
        if not done:
            replanned = self._replan(active, run, est)
        swept_m = new_sweep_m(sortie, active.last_reached, run.stop_xy, self.plan.overlap_m)
        fruitless = not done and swept_m < MIN_PROGRESS_M
        self._fruitless = self._fruitless + [(active.sortie.number, active.rtl_reason, est)] \
            if fruitless else []
        self._save(fs.finish_sortie(self.state, used, run.track.length_m, replanned))
        self.flog.write("landing", sortie=active.sortie.number, complete=done,
                        energy_used_wh=_r(used), energy_planned_wh=_r(sortie.energy_wh),
                        **_estimate_fields(est),
                        new_sweep_m=round(swept_m, 1),
                        length_m=round(run.track.length_m, 1), battery=st.battery_remaining,
                        vehicle_time_s=st.vehicle_time_s)
        self.progress.note(f"sortie {active.sortie.number} landed: "
                           f"{'complete' if done else 'cut short'}, {used:.1f} Wh used "
                           f"(planned {sortie.energy_wh:.1f}), battery "
                           f"{_pct(st.battery_remaining)}, energy ×{est.scale:.2f}")
        if len(self._fruitless) >= 2:
            raise self._no_progress_error()

    def _no_progress_error(self) -> PlannerError:
        """Two sorties in a row were cut short before covering any new swath: why."""
        (a, why_a, est_a), (b, why_b, est_b) = self._fruitless[-2:]
        if why_a == why_b == "low_battery":
            return ConsumptionUnstable(
                f"the consumption estimate is unstable: sorties {a} and {b} were both sent home "
                f"for low battery before covering any new swath, although they were planned to "
                f"fit (estimate ×{est_a.prior.scale:.2f} → ×{est_a.scale:.2f} in sortie {a}, "
                f"×{est_b.prior.scale:.2f} → ×{est_b.scale:.2f} in sortie {b}); the battery "
                f"readings do not follow the plan's energy model: check the battery telemetry "
                f"and the pack")
        return VehicleError(f"two sorties in a row made no progress (sorties {a} and {b}, cut "
                            f"short by: {why_a or 'unknown'}, {why_b or 'unknown'}); check the "
                            f"vehicle")

    def _replan(self, active: fs.ActiveSortie, run: _SortieRun, est: ConsumptionEstimate
                ) -> tuple[Route, tuple[Sortie, ...]] | None:
        assert self.state is not None
        rest = remainder_route(Route(self.state.route), active.sortie.sortie,
                               active.last_reached, run.stop_xy, self.plan.overlap_m)
        if rest is None:
            return None
        scale = max(est.scale, 1.0)  # never plan on a vehicle frugaler than its model
        model = scaled_model(self.plan.energy, scale)
        plan = self.plan
        if self._finder is None:
            self._finder = PathFinder(self._flyable)
        reserve = self._reserve(run)
        capacity_wh = self._split_capacity_wh(model, reserve)
        try:
            sorties = split_route(rest, plan.yard.dock_xy, self._flyable, model, capacity_wh,
                                  reserve, plan.speed_m_s,
                                  plan.altitude_m, plan.overlap_m, corner_s=plan.corner_s,
                                  finder=self._finder)
        except InfeasiblePlan as exc:
            raise self._pack_too_small(rest, model, scale, reserve, exc) from exc
        self.flog.write("replan", sorties=len(sorties), **_estimate_fields(est),
                        split_scale=round(scale, 3),
                        from_waypoint=rest.waypoints[0].route_index,
                        from_xy=[round(v, 2) for v in rest.waypoints[0].xy])
        self.progress.note(f"replanned the remainder ({len(rest)} waypoints) into "
                           f"{_n(len(sorties), 'sortie')}, energy ×{scale:.2f}")
        return route_of(sorties), tuple(sorties)

    @functools.cached_property
    def _flyable(self) -> Area:
        """Where replanned sorties may fly: the plan's free area shrunk by its margin."""
        return flyable_area(self.plan.yard.free_area, self.plan.margin_m)

    def _split_capacity_wh(self, model: EnergyModel, reserve: float) -> float:
        """The pack as the planner's splitter must see it (`split_capacity_wh`)."""
        return split_capacity_wh(self.plan.battery.capacity_wh, model, self.plan.altitude_m,
                                 reserve, self.px4)

    def _pack_too_small(self, rest: Route, model: EnergyModel, scale: float, reserve: float,
                        why: InfeasiblePlan) -> PackTooSmall:
        """The error for a remainder with a swath that a full charge cannot reach and sweep."""
        plan = self.plan
        dock = plan.yard.dock_xy

        def split(route: Route, capacity_wh: float, reserve: float) -> list[Sortie]:
            return split_route(route, dock, self._flyable, model, capacity_wh, reserve,
                               plan.speed_m_s, plan.altitude_m, plan.overlap_m,
                               corner_s=plan.corner_s, finder=self._finder)

        for k, swath in enumerate(swath_runs(rest)):
            try:
                split(swath, self._split_capacity_wh(model, reserve), reserve)
                continue
            except InfeasiblePlan:
                pass
            # The splitter's own count of dock → that swath → dock, on an unlimited pack,
            # with PX4's take-off and landing.
            need_wh = split(swath, math.inf, 0.0)[0].energy_wh + \
                sortie_overhead_wh(model, plan.altitude_m, self.px4)
            start = swath.waypoints[0]
            which = "the first swath left" if k == 0 else f"swath {start.swath}"
            return PackTooSmall(
                f"this pack cannot fly the rest of the plan: at the observed consumption "
                f"(×{scale:.2f} the energy model) {which} ({swath.length_m:.0f} m, "
                f"{math.hypot(start.x_m - dock[0], start.y_m - dock[1]):.0f} m from the dock) "
                f"needs {need_wh:.2f} Wh with the way there and back, and a full "
                f"{plan.battery.capacity_wh:g} Wh charge less the {reserve:.0%} "
                f"reserve gives {plan.battery.capacity_wh * (1 - reserve):.2f} Wh: not even "
                f"{plan.overlap_m + MIN_PROGRESS_M:.1f} m of it fits; plan again for a bigger "
                f"pack")
        return PackTooSmall(f"this pack cannot fly the rest of the plan at the observed "
                            f"consumption (×{scale:.2f} the energy model): {why}")

    # -- resume --------------------------------------------------------------------------

    async def _resume(self) -> None:
        """Pick up the active sortie of a previous run from what the vehicle is doing now."""
        assert self.state is not None and self.state.active is not None
        active = self.state.active
        spec = active.sortie
        st = self.vehicle.status()
        onboard = await self.vehicle.download_mission()
        matches = bool(onboard) and mission_fingerprint(onboard) == active.fingerprint
        items, seq_map = (onboard, map_items_to_waypoints(onboard, spec.sortie, self.frame)) \
            if matches else self._mission_for(spec)
        run = _SortieRun(items=list(items), seq_map=seq_map,
                         last_seq=waypoint_seq(seq_map, active.last_reached),
                         prev_consumed_wh=st.battery_consumed_wh)
        if active.start_battery is not None and st.battery_remaining is not None:
            # What was spent before the restart is known only from the percentage.
            run.consumed_wh = max(active.start_battery - st.battery_remaining, 0.0) * \
                self.plan.battery.capacity_wh
            # The track before the restart was not watched; its planned length stands in.
            run.track = FlownTrack(length_m=planned_path_m(spec.sortie, active.last_reached))
        self.vehicle.take_track()
        airborne = st.armed or st.in_air
        self.progress.note(f"resuming sortie {spec.number}: vehicle "
                           f"{'in the air' if airborne else 'on the ground'}, mode "
                           f"{st.flight_mode}, mission {'matches' if matches else 'differs'}")
        if airborne:
            run.airborne = True
            if st.flight_mode in ("return_to_launch", "land"):
                if active.phase != "returning":
                    run.stop_xy = self._xy(st.lat_deg, st.lon_deg)  # type: ignore[arg-type]
                    reason = None if coverage_done(spec.sortie, active.last_reached) else "vehicle"
                    self._save(fs.set_phase(self.state, "returning", rtl_reason=reason))
            elif matches and st.flight_mode == "mission":
                self._save(fs.set_phase(self.state, "flying"))
            elif matches and active.phase != "returning":
                await self.vehicle.start_mission()
                self._save(fs.set_phase(self.state, "flying"))
            else:
                await self._command_rtl(run, st, self._xy(st.lat_deg, st.lon_deg),  # type: ignore[arg-type]
                                        "resume")
            self.flog.write("resume", sortie=spec.number, mode=st.flight_mode,
                            mission_matches=matches, last_waypoint=active.last_reached)
            await self._follow(run)
            return
        if active.phase == "uploaded":
            # It never took off: fly it again from the start.
            self._save(fs.restart_active(self.state))
            return
        if matches:
            self._catch_up_finished(run, st)
        self.flog.write("resume", sortie=spec.number, mode=st.flight_mode,
                        mission_matches=matches, last_waypoint=self.state.active.last_reached)
        run.airborne = True
        self._land(run, st)

    # -- dry run -------------------------------------------------------------------------

    async def _dry_run(self, from_sortie: int) -> FlightSummary:
        """Upload, read back and compare every sortie; check it against its sortie-NN.plan."""
        st = self.vehicle.status()
        if st.armed or st.in_air:
            raise VehicleError("dry run refused: the vehicle is armed or in the air")
        for k, sortie in enumerate(self.plan.sorties[from_sortie - 1:], start=from_sortie):
            spec = SortieSpec(number=k, sortie=sortie, plan_index=k - 1)
            items, _ = self._mission_for(spec)
            same_as = await self._check_qgc_file(k, items)
            await self._upload_verified(items)
            self.progress.note(f"sortie {k}/{len(self.plan.sorties)}: {len(items)} items "
                               f"uploaded, read back and identical{same_as}")
        return self._summary(complete=False, reason="dry run", dry_run=True)

    async def _check_qgc_file(self, k: int, items: Sequence[MissionItem]) -> str:
        """Compare with OUTDIR/sortie-NN.plan as MAVSDK imports it ('' if there is none)."""
        if self.plan_dir is None:
            return ""
        path = self.plan_dir / sortie_file_name(k)
        if not path.exists():
            return ""
        why = mission_mismatch(items, await self.vehicle.import_qgc_plan(str(path)))
        if why is not None:
            raise PlanFileError(f"{path.name} differs from plan.json's sortie {k}: {why}")
        return f" (= {path.name})"

    # -- summary -------------------------------------------------------------------------

    def _summary(self, complete: bool, reason: str, dry_run: bool = False) -> FlightSummary:
        totals = self.state.totals if self.state else {}
        now_v = self.vehicle.status().vehicle_time_s
        return FlightSummary(
            complete=complete, sorties_planned=len(self.plan.sorties),
            sorties_flown=int(totals.get("sorties_flown", 0)),
            replans=int(totals.get("replans", 0)),
            length_m=float(totals.get("length_m", 0.0)),
            energy_used_wh=float(totals.get("energy_used_wh", 0.0)),
            energy_planned_wh=self.plan.energy_wh,
            vehicle_time_s=(now_v - self._t0_vehicle) if (now_v and self._t0_vehicle) else 0.0,
            wall_time_s=time.monotonic() - self._t0_wall, dry_run=dry_run, reason=reason)


def _xy_key(xy: XY) -> tuple[int, int]:
    return round(xy[0] * 100), round(xy[1] * 100)


def _pct(fraction: float | None) -> str:
    return f"{fraction * 100:.0f}%" if fraction is not None else "?"


def _n(count: int, noun: str) -> str:
    return f"{count} {noun}{'' if count == 1 else 's'}"


def _num(value: float | None) -> str:
    return f"{value:.0f}" if value is not None else "?"


def _r(value: float | None) -> float | None:
    return round(value, 3) if value is not None else None


def _estimate_fields(est: ConsumptionEstimate) -> dict[str, float | None]:
    """The consumption estimate as the flight log's `rtl`, `landing` and `replan` carry it."""
    return {"energy_scale": round(est.scale, 3), "energy_scale_weight_wh": _r(est.weight_wh),
            "energy_scale_prior": round(est.prior.scale, 3),
            "energy_scale_prior_weight_wh": _r(est.prior.weight_wh),
            "energy_observed_wh": _r(est.observed_wh), "energy_modelled_wh": _r(est.modelled_wh)}
