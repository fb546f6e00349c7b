"""`yard-plan`: the planner's command line. The only place errors become messages and exit codes.

    yard-plan plan YARD.geojson -o OUTDIR [options]

Exit codes (`exit_code`): 0 ok · 1 other planner or I/O failure · 2 bad input (yard,
parameters, infeasible plan, bad plan file) · 3 vehicle unreachable · 130 interrupted.

Adding a subcommand: write ``add_<name>_command(sub)`` that calls ``sub.add_parser(...)`` and
``set_defaults(handler=run_<name>)``, where the handler takes the parsed args and returns an
exit code (raising `PlannerError` subclasses for failures), then call it in `build_parser`.
`main` handles errors for every subcommand in one place.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from planner import cli_fly
from planner.errors import InfeasiblePlan, ParameterError, PlanFileError, PlannerError, VehicleUnreachable, YardError
from planner.model import Battery, FeatureUse, Plan
from planner.pipeline import PlanOptions
from yardcore.camera import DEFAULT_HFOV_DEG, CameraModel, TagSpec
from yardcore.energy import EnergyModel

EXIT_OK, EXIT_FAILURE, EXIT_BAD_INPUT, EXIT_UNREACHABLE, EXIT_INTERRUPTED = 0, 1, 2, 3, 130

Handler = Callable[[argparse.Namespace], int]


def exit_code(exc: BaseException) -> int:
    """The exit code for an error raised by a subcommand."""
    if isinstance(exc, (YardError, ParameterError, InfeasiblePlan, PlanFileError)):
        return EXIT_BAD_INPUT
    if isinstance(exc, VehicleUnreachable):
        return EXIT_UNREACHABLE
    return EXIT_FAILURE


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="yard-plan", description="Plan and fly yard sweeps.")
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress details to stderr")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    add_plan_command(sub)
    cli_fly.add_parser(sub)
    return parser


def add_plan_command(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    d = EnergyModel()
    p = sub.add_parser("plan", help="plan a sweep of a yard GeoJSON", description=(
        "Plan a readable-altitude boustrophedon sweep of YARD.geojson, split into battery-feasible sorties, "
        "and write plan.json, sortie-NN.plan, path.geojson and preview.png into OUTDIR."))
    p.add_argument("yard", metavar="YARD.geojson", help="the yard outline (see the GeoJSON conventions)")
    p.add_argument("-o", "--outdir", required=True, metavar="OUTDIR", help="output directory (created)")
    g = p.add_argument_group("camera and altitude")
    g.add_argument("--altitude-m", type=float, help="sweep altitude above the dock; default: the highest "
                   "altitude at which tags show 4 px per module (a warning if lower resolution is forced)")
    g.add_argument("--tag-size-m", type=float, default=0.20, help="QR tag edge length (default 0.20)")
    g.add_argument("--tag-modules", type=int, default=25, help="QR modules across a tag (default 25, version 2)")
    g.add_argument("--tag-height-m", type=float, default=1.5, help="height of the stack tops (default 1.5)")
    g.add_argument("--hfov-deg", type=float, default=DEFAULT_HFOV_DEG,
                   help=f"camera horizontal field of view (default {DEFAULT_HFOV_DEG}, 4K 3840x2160 nadir)")
    g.add_argument("--side-overlap", type=float, default=0.3, help="overlap of adjacent lanes (default 0.3)")
    g = p.add_argument_group("sweep")
    g.add_argument("--angle-deg", type=float, help="force the swath bearing (deg clockwise from north); "
                   "default: the bearing that minimises the total flight length")
    g.add_argument("--margin-m", type=float, default=1.0,
                   help="safety margin kept from the yard edge and obstacles (default 1.0)")
    g.add_argument("--overlap-m", type=float, default=2.0,
                   help="distance re-flown when a sortie resumes a cut swath (default 2.0)")
    g = p.add_argument_group("battery and energy")
    g.add_argument("--battery-wh", type=float, default=77.0, help="battery capacity (default 77)")
    g.add_argument("--reserve", type=float, default=0.25, help="capacity fraction kept in reserve (default 0.25)")
    g.add_argument("--speed-m-s", type=float, default=5.0, help="ground speed (default 5)")
    g.add_argument("--hover-w", type=float, default=d.hover_w, help=f"hover power (default {d.hover_w:g})")
    g.add_argument("--corner-s", type=float, default=1.0,
                   help="time lost per corner, charged at hover power (default 1.0)")
    p.set_defaults(handler=run_plan)
    return p


def options_from_args(args: argparse.Namespace) -> PlanOptions:
    from planner.pipeline import PlanOptions

    try:
        camera = CameraModel(hfov_deg=args.hfov_deg)
        energy = replace(EnergyModel(), hover_w=args.hover_w)
    except ValueError as exc:
        raise ParameterError(str(exc)) from None
    return PlanOptions(camera=camera, tag=TagSpec(args.tag_size_m, args.tag_modules, args.tag_height_m),
                       altitude_m=args.altitude_m, angle_deg=args.angle_deg, side_overlap=args.side_overlap,
                       battery=Battery(args.battery_wh, args.reserve), energy=energy, speed_m_s=args.speed_m_s,
                       overlap_m=args.overlap_m, margin_m=args.margin_m, corner_s=args.corner_s)


def run_plan(args: argparse.Namespace) -> int:
    from planner.geojson_io import load_yard
    from planner.outputs import write_outputs
    from planner.pipeline import plan_yard

    options = options_from_args(args)
    yard = load_yard(args.yard)
    with _Progress() as progress:
        plan = plan_yard(yard, options, progress=progress)
    for w in plan.warnings:
        print(f"yard-plan: warning: {w}", file=sys.stderr)
    try:
        write_outputs(args.outdir, plan)
    except OSError as exc:
        raise PlannerError(f"cannot write {args.outdir}: {exc.strerror or exc}") from None
    print(summary(plan, Path(args.outdir)))
    return EXIT_OK


MAX_FEATURE_LINES = 40


def summary(plan: Plan, outdir: Path | None = None) -> str:
    """The human summary printed after planning: plain text, names escaped (`plain_text`)."""
    from planner.geojson_io import plain_text
    from planner.preview import format_duration

    fw, fh = plan.footprint_m
    lon, lat = plan.yard.dock_lonlat
    dock = "given" if plan.yard.dock_given else "derived: boundary point nearest the centroid"
    lines = [
        f"yard         {plain_text(plan.yard.name)}: {plan.yard.area_m2 / 1e4:.2f} ha, "
        f"free {plan.yard.free_area_m2 / 1e4:.2f} ha, {len(plan.yard.obstacles)} obstacle(s)",
        f"dock         lat {lat:.6f}, lon {lon:.6f} ({dock})",
        *feature_lines(plan.yard.features),
        f"altitude     {plan.altitude_m:.1f} m (readable up to {plan.readable_altitude_m:.1f} m), "
        f"footprint {fw:.1f} x {fh:.1f} m at the stack tops",
        f"spacing      {plan.spacing_m:.2f} m",
        f"angle        {plan.angle_deg:.1f} deg",
        f"swaths       {plan.swath_count}",
        f"sorties      {len(plan.sorties)}",
        f"length       {plan.length_m / 1000:.2f} km",
        f"flight time  {format_duration(plan.duration_s)} ({plan.energy_wh:.1f} Wh)",
        f"coverage     {100 * plan.coverage_ratio:.2f} %",
    ]
    if outdir is not None:
        lines.append(f"written      {outdir}/plan.json, sortie-01..{len(plan.sorties):02d}.plan, "
                     "path.geojson, preview.png")
    return "\n".join(lines)


def feature_lines(uses: Sequence[FeatureUse], limit: int = MAX_FEATURE_LINES) -> list[str]:
    """One summary line per input feature saying what it was taken as, e.g.
    'feature 1    "hall 3": obstacle (no role, within the yard)'; past `limit` features, one
    line counts the rest by use."""
    from planner.geojson_io import describe_feature

    lines = [f"{u.label:<12} {describe_feature(u)}" for u in uses[:limit]]
    rest = uses[limit:]
    if rest:
        counts = Counter(u.taken_as for u in rest)
        lines.append(f"{'...':<12} {len(rest)} more feature(s): "
                     + ", ".join(f"{n} {kind}" for kind, n in sorted(counts.items())))
    return lines


class _Progress:
    """One tqdm bar on stderr for the pipeline's current stage; it shows only if the stage runs long."""

    LABELS = {"scan": "angle scan", "route": "routing best angles"}

    def __init__(self) -> None:
        self._stage: str | None = None
        self._bar: Any = None

    def __enter__(self) -> _Progress:
        return self

    def __call__(self, stage: str, done: int, total: int) -> None:
        from tqdm import tqdm

        if stage != self._stage:
            self._close()
            self._stage = stage
            self._bar = tqdm(total=total, desc=self.LABELS.get(stage, stage), file=sys.stderr, delay=0.5,
                             leave=False)
        self._bar.update(done - self._bar.n)

    def _close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def __exit__(self, *exc: object) -> None:
        self._close()


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="yard-plan: %(levelname)s: %(message)s", stream=sys.stderr)
    try:
        return args.handler(args)
    except PlannerError as exc:
        print(f"yard-plan: error: {exc}", file=sys.stderr)
        return exit_code(exc)
    except KeyboardInterrupt:
        print("yard-plan: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
