"""`yard-sitl demo` and `yard-sitl bench-paper`: the whole simulated system, and the paper's tables."""

from __future__ import annotations

import argparse
import asyncio
from pathlib import Path

from sitl.errors import ScenarioError


def add_parsers(sub: argparse._SubParsersAction) -> None:
    from sitl.bench_paper import DEFAULT_FRAMES_PER_FOOTPRINT
    from sitl.demo import DEFAULT_OUT, DEFAULT_YARD, DemoConfig

    d = DemoConfig()
    p = sub.add_parser(
        "demo", help="fly the whole system on loopback: vehicle + camera stream, plan, fly, scan, eval",
        description="Runs the simulated vehicle with its live camera, yard-plan plan, yard-plan fly and "
                    "yard-scan run as separate processes on 127.0.0.1, then yard-sitl eval; prints the "
                    "paper-style table. Outputs (plan, twin, eval, preview, logs) go to --out.")
    p.add_argument("--yard", type=Path, default=DEFAULT_YARD, help=f"yard GeoJSON (default {DEFAULT_YARD})")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"output folder (default {DEFAULT_OUT})")
    p.add_argument("--products", type=int, default=None, help="products to place (default: the scenario's, 30)")
    p.add_argument("--condition", default=d.condition,
                   help=f"imaging condition preset: indoor, outdoor, low-light, rain, … (default {d.condition})")
    p.add_argument("--seed", type=int, default=d.seed, help=f"scenario and condition seed (default {d.seed})")
    p.add_argument("--speed-factor", type=float, default=None,
                   help="simulated time per wall-clock second (default: the largest the camera rate allows)")
    p.add_argument("--max-fps", type=float, default=None,
                   help="camera frames per second this machine can render and scan; bounds the automatic "
                        "speed factor (default: measured before the flight, from the CPU time of rendering, "
                        "encoding, decoding and scanning a few frames of the plan)")
    p.add_argument("--battery-wh", type=float, default=None, help="battery for plan and vehicle (default: the planner's 77)")
    p.add_argument("--timeout-s", type=float, default=d.timeout_s, help=f"give up on the flight after this (default {d.timeout_s:.0f})")
    p.add_argument("--px4", nargs="?", type=Path, const=PX4_DEFAULT, default=None, metavar="PATH",
                   help="fly PX4 SITL (SIH) instead of the simulated vehicle: PATH to its bin/px4 "
                        "(default: PX4_SITL_BIN, else ../shared/px4-sitl/bin/px4); everything runs "
                        "in a loopback-only network namespace of its own (needs root)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-serve", dest="serve", action="store_false",
                   help="at the end, do not keep the warehouse serving the demo yard (it does so only in a terminal)")
    p.set_defaults(run=run_demo_cmd)

    p = sub.add_parser(
        "bench-paper", help="reproduce the paper's Tables 2 and 3 (indoor/outdoor presets) offline",
        description="For each preset: yard-sitl scenario, yard-plan plan, the planned flight rendered at 4K "
                    "and scanned by the scanner core, yard-sitl eval; writes the tables beside the paper's.")
    p.add_argument("--presets", default="all",
                   help="comma-separated presets, e.g. indoor-5,outdoor-98, or 'indoor', 'outdoor', 'all' (default)")
    p.add_argument("--out", type=Path, default=Path("out/bench-paper"), help="work folder (default out/bench-paper)")
    p.add_argument("--results", type=Path, default=Path("benchmarks/results/paper_tables.md"),
                   help="the Markdown tables (default benchmarks/results/paper_tables.md)")
    p.add_argument("--seed", type=int, default=0, help="scenario and condition seed (default 0)")
    p.add_argument("--frames-per-footprint", type=float, default=DEFAULT_FRAMES_PER_FOOTPRINT,
                   help="frames rendered while the ground moves one along-track footprint (default "
                        f"{DEFAULT_FRAMES_PER_FOOTPRINT:g}; a 30 fps camera at 5 m/s gives ~26)")
    p.add_argument("--camera", default="ideal", metavar="LIST",
                   help="comma-separated cameras to run each preset through: ideal (pinhole, exact poses; "
                        "default), realistic (lens distortion, rolling shutter, 1/500 s blur, GNSS without RTK, "
                        "attitude and timing noise), realistic-rtk (the same with RTK)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(run=run_bench_cmd)


def parse_presets(text: str) -> list[tuple[str, int]]:
    from sitl.bench_paper import PAPER

    everything = [(env, n) for env in ("indoor", "outdoor") for n in PAPER[env]]
    out: list[tuple[str, int]] = []
    for item in (t.strip() for t in text.split(",") if t.strip()):
        if item == "all":
            out += everything
        elif item in PAPER:
            out += [(item, n) for n in PAPER[item]]
        else:
            env, _, n = item.partition("-")
            if env not in PAPER or not n.isdigit() or int(n) not in PAPER[env]:
                raise ScenarioError(f"unknown preset {item!r}: use indoor-N or outdoor-N with the paper's counts "
                                    f"(indoor {sorted(PAPER['indoor'])}, outdoor {sorted(PAPER['outdoor'])})")
            out.append((env, int(n)))
    if not out:
        raise ScenarioError("--presets names no preset")
    return out


def parse_cameras(text: str) -> tuple[str, ...]:
    """The `--camera` list: names of `sitl.conditions.CAMERAS`, in the order given, once each."""
    from sitl.conditions import CAMERAS

    names = tuple(dict.fromkeys(t.strip() for t in text.split(",") if t.strip()))
    unknown = [n for n in names if n not in CAMERAS]
    if unknown or not names:
        what = f"unknown camera {unknown[0]!r}" if unknown else "no camera named"
        raise ScenarioError(f"--camera: {what}; choose from {', '.join(CAMERAS)}")
    return names


def run_bench_cmd(args: argparse.Namespace) -> int:
    import sys

    from sitl.bench_paper import run_bench

    presets = parse_presets(args.presets)
    cameras = parse_cameras(args.camera)
    if not 1.0 <= args.frames_per_footprint <= 100.0:
        raise ScenarioError("--frames-per-footprint must lie in [1, 100]")
    print(run_bench(presets, args.out, args.results, args.seed, not args.no_progress, args.frames_per_footprint,
                    cameras), end="")
    print(f"written {args.results}", file=sys.stderr)
    return 0


PX4_DEFAULT = Path("-")  # --px4 without a path: find_px4_binary()


def run_demo_cmd(args: argparse.Namespace) -> int:
    import contextlib
    import subprocess
    import sys

    from sitl.demo import DemoConfig, command, run_demo, run_demo_on_px4
    from sitl.px4_sitl import find_px4_binary

    if args.products is not None and args.products < 1:
        raise ScenarioError("--products must be at least 1")
    if args.speed_factor is not None and not 0 < args.speed_factor <= 100:
        raise ScenarioError("--speed-factor must lie in (0, 100]")
    if args.max_fps is not None and not 0 < args.max_fps <= 120:
        raise ScenarioError("--max-fps must lie in (0, 120]")
    px4 = find_px4_binary() if args.px4 == PX4_DEFAULT else args.px4
    if args.px4 is not None and (px4 is None or not px4.is_file()):
        raise ScenarioError("--px4: no PX4 SITL binary (give its path, set PX4_SITL_BIN, or put "
                            "a build at ../shared/px4-sitl)" if px4 is None else
                            f"--px4: {px4} is not a file")
    config = DemoConfig(yard=args.yard, out=args.out, products=args.products, condition=args.condition,
                        seed=args.seed, speed_factor=args.speed_factor, max_fps=args.max_fps,
                        battery_wh=args.battery_wh, timeout_s=args.timeout_s, px4=px4)
    if px4 is not None:
        result = run_demo_on_px4(config, show_progress=not args.no_progress)
    else:
        result = asyncio.run(run_demo(config, show_progress=not args.no_progress))
    print()
    print(result.table_md.strip())
    s = result.scanner_summary
    if s:
        print(f"\nscanner: {s.get('frames_processed', 0)} frames processed, {s.get('frames_dropped', 0)} dropped, "
              f"{s.get('frames_skipped_ground', 0)} on the ground, {s.get('frames_corrupt', 0)} corrupt")
    w = result.warehouse
    if w:
        y = w["yard"]
        print(f"\nwarehouse: {len(w['flights'])} flight(s) stored, {y['products']} products, "
              f"{y['open_verifications']} to verify")
        for f in reversed(w["flights"]):
            c = f["changes"]
            print(f"  flight {f['id']} from {f['drone']}: {f['products']} products, {c['appeared']} appeared, "
                  f"{c['moved']} moved, {c['missing']} missing, seen area {f['seen_area_m2'] or 0:.0f} m²")
    on = " on PX4 SITL (SIH)" if px4 is not None else ""
    print(f"demo finished in {result.wall_s:.0f} s{on} at speed factor {result.speed_factor:g} "
          f"({result.fps:.1f} fps); outputs in {result.out}/")
    if w:
        print(f"\nthe demo yard in the warehouse: {w['url']}")
        print(f"  sign in with the operator token in {w['operator_token_file']}")
        if args.serve and sys.stdin.isatty():
            print("  serving it until Ctrl-C", flush=True)
            with contextlib.suppress(KeyboardInterrupt):
                subprocess.run(command("yard-warehouse", "serve", "--db", w["db"], "--port", str(w["port"])),
                               check=False)
        else:
            print(f"  to open it later: yard-warehouse serve --db {w['db']} --port {w['port']}")
    return 0
