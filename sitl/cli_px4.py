"""`yard-sitl px4`: run a command next to a real PX4 SITL (SIH), both in a loopback-only network
namespace of their own, e.g. ``yard-sitl px4 --home 51.4295,6.7590 -- yard-plan fly out/yard
--connect udpin://127.0.0.1:14540``. PX4 and the namespace end when the command does."""

from __future__ import annotations

import argparse
import subprocess
from pathlib import Path

from sitl.errors import ScenarioError, SimulationError


def add_parsers(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "px4", help="run a command beside PX4 SITL (SIH) in a network namespace of their own",
        description="Starts PX4 SITL (SIH) with home at --home in a new loopback-only network "
                    "namespace, runs COMMAND in the same namespace, and stops PX4 when COMMAND "
                    "ends (exit: COMMAND's). PX4's API link sends to udp 14540 (or 14540+N for "
                    "instance N, printed at start), its GCS link to 14550. Needs root.")
    p.add_argument("--home", required=True, metavar="LAT,LON", help="home (your dock), WGS84 degrees")
    p.add_argument("--px4", type=Path, default=None, metavar="PATH",
                   help="PX4's bin/px4 (default: PX4_SITL_BIN, else ../shared/px4-sitl/bin/px4)")
    p.add_argument("--speed-factor", type=float, default=1.0, help="PX4_SIM_SPEED_FACTOR (default 1)")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="a PX4 parameter set at start, e.g. SIM_BAT_DRAIN=600 (repeatable)")
    p.add_argument("--work", type=Path, default=Path("out/px4"),
                   help="writable folder for PX4's rootfs and px4.log (default out/px4)")
    p.add_argument("cmd", nargs=argparse.REMAINDER, metavar="-- COMMAND",
                   help="the command to run in PX4's namespace")
    p.set_defaults(run=run_px4_cmd)


def parse_home(text: str) -> tuple[float, float]:
    try:
        lat, lon = (float(v) for v in text.split(","))
    except ValueError:
        raise ScenarioError(f"--home must be LAT,LON in degrees, got {text!r}") from None
    if not (-90 <= lat <= 90 and -180 <= lon <= 180):
        raise ScenarioError(f"--home {text} is not a WGS84 position")
    return lat, lon


def parse_param(text: str) -> tuple[str, float | int]:
    name, sep, value = text.partition("=")
    try:
        number: float | int = int(value) if value.lstrip("-").isdigit() else float(value)
    except ValueError:
        number = float("nan")
    if not sep or not name or number != number:
        raise ScenarioError(f"--param must be NAME=NUMBER, got {text!r}")
    return name, number


def run_px4_cmd(args: argparse.Namespace) -> int:
    import sys

    from sitl.px4_sitl import Px4Config, find_px4_binary, params_script, px4_sitl

    lat, lon = parse_home(args.home)
    command = args.cmd[1:] if args.cmd[:1] == ["--"] else args.cmd
    if not command:
        raise ScenarioError("give the command to run after --")
    if not 0 < args.speed_factor <= 20:
        raise ScenarioError("--speed-factor must lie in (0, 20]")
    params = dict(parse_param(p) for p in args.param)
    try:
        params_script(params)
    except SimulationError as exc:  # a bad name or value is the user's input here
        raise ScenarioError(str(exc)) from None
    binary = args.px4 or find_px4_binary()
    if binary is None or not binary.is_file():
        raise ScenarioError("no PX4 SITL binary: give --px4, set PX4_SITL_BIN, or put a build at "
                            "../shared/px4-sitl" if binary is None else f"{binary} is not a file")
    with px4_sitl(Px4Config(binary, args.work, lat, lon, args.speed_factor, params)) as px4:
        print(f"PX4 SITL instance {px4.instance} up: API link udp {px4.api_port}, GCS link udp "
              f"{px4.gcs_port} (log {px4.log_path})", file=sys.stderr, flush=True)
        try:
            return subprocess.run(px4.command(command), check=False).returncode
        except KeyboardInterrupt:
            return 130
