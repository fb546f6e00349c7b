"""`yard-plan fly OUTDIR`: fly the plan in OUTDIR on a PX4 vehicle (see `planner.fly`).

`add_parser(subparsers)` registers the subcommand; `run(args)` returns the exit code. Errors
other than an operator stop propagate as `PlannerError`s for `planner.cli` to turn into one
line and an exit code (VehicleUnreachable → 3, bad plan or state file → 2, vehicle → 1).

Ctrl-C once: finish the sortie in the air, land, then stop (exit 0; run again to continue).
Ctrl-C twice: command RTL now, save the state and exit 130 (run again after the landing).
"""

from __future__ import annotations

import argparse
import asyncio
import hashlib
import signal
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from tqdm import tqdm

from planner.errors import ParameterError
from planner.flight_state import STATE_NAME, FlightStateError, load_state
from yardcore.flight_log import FLIGHT_LOG_NAME, FlightLog

if TYPE_CHECKING:
    from planner.fly import FlightSummary, FlyOptions, Progress, StopControl

# The executor and MAVSDK are imported when `fly` runs, so that `yard-plan plan` (which
# registers this subcommand) never loads the MAVSDK native library.

DEFAULT_CONNECT = "udpin://127.0.0.1:14540"  # loopback: listening on every interface must be asked for
EXIT_ABORTED = 130


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "fly", help="fly a plan's sorties on a PX4 vehicle over MAVSDK",
        description="Fly every sortie of OUTDIR/plan.json with recharges at the dock, "
                    "resuming from OUTDIR/flight-state.json if present. Ctrl-C once: finish "
                    "this sortie and stop; twice: RTL now, save the state and exit.")
    p.add_argument("outdir", type=Path, metavar="OUTDIR", help="directory holding plan.json")
    p.add_argument("--connect", default=DEFAULT_CONNECT, metavar="URL",
                   help=f"MAVSDK connection URL (default {DEFAULT_CONNECT})")
    # A string, checked in `run`, so that a bad value is one `yard-plan: error:` line (exit 2).
    p.add_argument("--sysid", default=None, metavar="N",
                   help="fly only the autopilot with MAVLink system id N (1-255); default: the "
                        "first autopilot heard. Other systems are logged and ignored")
    p.add_argument("--charge-to", type=float, default=0.95, metavar="FRACTION",
                   help="battery level to wait for before each sortie (default 0.95)")
    p.add_argument("--connect-timeout-s", type=float, default=30.0, metavar="S",
                   help="give up (exit 3) if no autopilot answers within this time (default 30)")
    p.add_argument("--state", type=Path, default=None, metavar="FILE",
                   help=f"flight state file (default OUTDIR/{STATE_NAME})")
    p.add_argument("--from-sortie", type=int, default=1, metavar="N",
                   help="start a fresh flight at plan sortie N (default 1; ignored on resume)")
    p.add_argument("--warmup-s", type=float, default=10.0, metavar="S",
                   help="vehicle seconds to wait after home, position and armable are first "
                        "reported, before arming (default 10)")
    p.add_argument("--dry-run", action="store_true",
                   help="upload, download and compare every sortie; do not arm")
    # `planner.cli` dispatches on `handler`.
    p.set_defaults(handler=run)
    return p


def run(args: argparse.Namespace) -> int:
    from planner.fly import FlightAborted, FlightStopped, FlyOptions, StopControl
    from planner.plan_io import read_plan

    if not 0.0 < args.charge_to <= 1.0:
        raise ParameterError(f"--charge-to must lie in (0, 1], got {args.charge_to}")
    if args.connect_timeout_s <= 0 or args.warmup_s < 0:
        raise ParameterError("--connect-timeout-s must be positive and --warmup-s >= 0")
    sysid = parse_sysid(args.sysid)
    outdir: Path = args.outdir
    plan_path = outdir / "plan.json"
    plan = read_plan(plan_path)
    if not 1 <= args.from_sortie <= len(plan.sorties):
        raise ParameterError(f"--from-sortie {args.from_sortie} outside 1..{len(plan.sorties)}")
    options = FlyOptions(charge_to=args.charge_to, warmup_margin_s=args.warmup_s,
                         dry_run=args.dry_run)
    state_path = args.state or outdir / STATE_NAME
    plan_id = plan_fingerprint(plan_path)
    saved = load_state(state_path)  # a bad state file fails here, before connecting
    if saved is not None and saved.plan_id != plan_id:
        raise FlightStateError(f"{state_path} belongs to another plan; remove it to start over")
    progress = TqdmProgress()
    control = StopControl()
    others: list[int] = []
    try:
        summary = asyncio.run(_fly(args, sysid, plan, plan_id, state_path, options, control,
                                   progress, others))
    except (FlightStopped, FlightAborted) as exc:
        progress.close()  # before the message, so the bar does not overwrite it
        print(f"yard-plan fly: {exc}", file=sys.stderr)
        return 0 if isinstance(exc, FlightStopped) else EXIT_ABORTED
    finally:
        progress.close()
    print(format_summary(summary, others))
    return 0


def plan_fingerprint(plan_path: Path) -> str:
    """The plan's identity in the flight state: a digest of plan.json as written."""
    return hashlib.sha256(plan_path.read_bytes()).hexdigest()[:16]


def parse_sysid(text: str | None) -> int | None:
    """`--sysid`: a MAVLink system id, 1..255 (0 is the broadcast address, not a system)."""
    if text is None:
        return None
    try:
        value = int(text, 10)
    except ValueError:
        value = -1
    if not 1 <= value <= 255:
        raise ParameterError(f"--sysid must be a MAVLink system id 1..255, got {text!r}")
    return value


async def _fly(args: argparse.Namespace, sysid: int | None, plan: Any, plan_id: str,
               state_path: Path, options: FlyOptions, control: StopControl,
               progress: TqdmProgress, others: list[int]) -> FlightSummary:
    """Fly; `others` gets the system ids heard on the link besides ours."""
    from planner.fly import Flight
    from planner.vehicle import connect_vehicle

    loop = asyncio.get_running_loop()

    def interrupted() -> None:
        control.interrupt()
        progress.note("Ctrl-C: RTL now, saving the state" if control.abort.is_set() else
                      "Ctrl-C: finishing this sortie, then stopping (Ctrl-C again: RTL now)")

    loop.add_signal_handler(signal.SIGINT, interrupted)
    try:
        async with connect_vehicle(args.connect, args.connect_timeout_s, sysid) as vehicle:
            progress.note(f"plan {args.outdir / 'plan.json'}: {len(plan.sorties)} sorties, "
                          f"{plan.length_m / 1000:.2f} km, {plan.energy_wh:.1f} Wh on a "
                          f"{plan.battery.capacity_wh:g} Wh pack (reserve "
                          f"{plan.battery.reserve:.0%}); connected on {args.connect} to system "
                          f"{vehicle.system_id}")
            try:
                with FlightLog(args.outdir / FLIGHT_LOG_NAME) as flog:
                    flight = Flight(plan, plan_id, vehicle, state_path, flog, options, control,
                                    progress, plan_dir=args.outdir)
                    return await flight.run(args.from_sortie)
            finally:
                others[:] = vehicle.other_system_ids
    finally:
        loop.remove_signal_handler(signal.SIGINT)


def format_summary(s: FlightSummary, other_systems: list[int] | None = None) -> str:
    others = ""
    if other_systems:
        n = len(other_systems)
        others = (f"{n} other MAVLink system{'' if n == 1 else 's'} heard and ignored (system "
                  f"id {', '.join(map(str, other_systems))})")
    if s.dry_run:
        return (f"dry run: {s.sorties_planned} sorties uploaded, read back and identical; "
                "the vehicle was not armed") + (f"\n  others:      {others}" if others else "")
    ratio = f" ({s.energy_used_wh / s.energy_planned_wh:.0%} of plan)" \
        if s.energy_planned_wh > 0 else ""
    return "\n".join([
        f"flight {'complete' if s.complete else 'stopped'}",
        f"  sorties:     {s.sorties_flown} flown, {s.sorties_planned} planned, "
        f"{s.replans} replan{'' if s.replans == 1 else 's'}",
        f"  flown:       {s.length_m / 1000:.2f} km",
        f"  energy:      {s.energy_used_wh:.1f} Wh used, {s.energy_planned_wh:.1f} Wh planned"
        + ratio,
        f"  time:        {_hms(s.vehicle_time_s)} vehicle, {_hms(s.wall_time_s)} wall",
    ] + ([f"  others:      {others}"] if others else []))


def _hms(seconds: float) -> str:
    m, sec = divmod(int(round(seconds)), 60)
    h, m = divmod(m, 60)
    return f"{h}:{m:02d}:{sec:02d}"


class TqdmProgress:
    """One tqdm bar on stderr: waypoints of the sortie in the air, or the charge."""

    REFRESH_S = 0.5

    def __init__(self) -> None:
        self._bar: tqdm | None = None
        self._key: tuple[str, int, int] | None = None
        self._shown_at = 0.0

    def update(self, p: Progress) -> None:
        charging = p.phase == "charging"
        total = 100 if charging else max(p.waypoints, 1)
        key = (p.phase if p.phase in ("charging", "waiting") else "fly", p.sortie, total)
        if key != self._key or self._bar is None:
            self.close()
            desc = f"sortie {p.sortie}/{p.sorties}"
            desc += {"charging": " charging", "waiting": " waiting"}.get(p.phase, "")
            self._bar = tqdm(total=total, desc=desc, file=sys.stderr, unit="%" if charging
                             else "wp", dynamic_ncols=True, mininterval=0.5, leave=False)
            self._key = key
        bar = self._bar
        done = round((p.battery or 0.0) * 100) if charging else p.waypoint
        bar.n = min(done, total)
        post = {"batt": f"{p.battery * 100:.0f}%" if p.battery is not None else "?"}
        if charging and p.charge_to is not None:
            post["to"] = f"{p.charge_to * 100:.0f}%"
        if p.home_m is not None:
            post["dock"] = f"{p.home_m:.0f}m"
        if p.eta_s is not None:
            post["eta"] = f"{int(p.eta_s) // 60}:{int(p.eta_s) % 60:02d}"
        if p.message:
            post["wait"] = p.message
        if p.phase == "returning":
            post["mode"] = "RTL"
        bar.set_postfix(post, refresh=False)
        now = time.monotonic()
        if now - self._shown_at >= self.REFRESH_S:
            self._shown_at = now
            bar.refresh()

    def note(self, message: str) -> None:
        tqdm.write(message, file=sys.stderr)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None
            self._key = None

