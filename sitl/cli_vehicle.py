"""`yard-sitl vehicle`: run the simulated PX4 vehicle until SIGINT or SIGTERM."""

from __future__ import annotations

import argparse
import asyncio
import signal

from sitl.errors import ScenarioError
from sitl.vehicle import BATTERY_MODELS, DEFAULT_OUTS, SimVehicle, VehicleConfig
from sitl.vehicle.server import PX4_HOME
from yardcore.energy import EnergyModel


def _home(text: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected LAT,LON[,ALT], got {text!r}") from None
    if len(values) not in (2, 3):
        raise argparse.ArgumentTypeError(f"expected LAT,LON[,ALT], got {text!r}")
    return values


def _param(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    try:
        if not sep or not name:
            raise ValueError
        return name.strip(), float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {text!r}") from None


def add_parsers(sub: argparse._SubParsersAction) -> None:
    energy = EnergyModel()
    p = sub.add_parser("vehicle", help="run a simulated PX4 multirotor on MAVLink (loopback UDP)",
                       description="Run a simulated PX4 v1.15 multirotor until SIGINT/SIGTERM, "
                                   "logging one line per state change.")
    p.add_argument("--home", type=_home, default=PX4_HOME, metavar="LAT,LON[,ALT]",
                   help="home and start position, WGS84 degrees and metres AMSL (default: PX4 SITL's "
                        f"{PX4_HOME[0]},{PX4_HOME[1]},{PX4_HOME[2]:g})")
    p.add_argument("--speed-factor", type=float, default=1.0, metavar="F",
                   help="simulated seconds per wall-clock second, like PX4_SIM_SPEED_FACTOR (default 1)")
    p.add_argument("--battery-wh", type=float, default=77.0, help="pack capacity in Wh (default 77)")
    p.add_argument("--battery-cells", type=int, default=4, help="LiPo cells in series (default 4)")
    p.add_argument("--battery-start", type=float, default=1.0, help="state of charge at boot, 0..1 (default 1.0)")
    p.add_argument("--drain-scale", type=float, default=1.0,
                   help="multiplies the modelled power draw: > 1 makes reality worse than the plan (default 1.0)")
    p.add_argument("--charge-w", type=float, default=200.0,
                   help="dock charger power while landed and disarmed within 2 m of home (default 200)")
    p.add_argument("--battery-model", choices=BATTERY_MODELS, default="energy",
                   help="energy: the pack drains the energy model's power and charges at the dock; "
                        "px4-sih: PX4 SIH's battery (linear in armed time over SIM_BAT_DRAIN s down to "
                        "SIM_BAT_MIN_PCT, full when disarmed, no energy counter) (default energy)")
    p.add_argument("--param", type=_param, action="append", metavar="NAME=VALUE", dest="params",
                   help="a parameter value at boot, e.g. SIM_BAT_DRAIN=144; repeat for several")
    p.add_argument("--wind-m-s", type=float, default=0.0, help="constant wind speed (default 0)")
    p.add_argument("--wind-from-deg", type=float, default=0.0, help="direction the wind blows from (default 0, north)")
    p.add_argument("--gps-noise-m", type=float, default=0.0,
                   help="standard deviation of the correlated GPS position error (default 0)")
    p.add_argument("--seed", type=int, default=0, help="random seed (GPS noise) (default 0)")
    p.add_argument("--warmup-s", type=float, default=3.0,
                   help="estimator warm-up before home is set and arming is possible, simulated s (default 3)")
    p.add_argument("--hover-w", type=float, default=energy.hover_w,
                   help=f"energy model: hover power in W (default {energy.hover_w:g}, as the planner's)")
    p.add_argument("--drag-w-s2-m2", type=float, default=energy.drag_w_s2_m2,
                   help=f"energy model: speed term W/(m/s)^2 (default {energy.drag_w_s2_m2:g})")
    p.add_argument("--mass-kg", type=float, default=energy.mass_kg,
                   help=f"energy model: mass for the climb term (default {energy.mass_kg:g})")
    p.add_argument("--climb-rate-m-s", type=float, default=energy.climb_rate_m_s,
                   help=f"auto climb rate, MPC_Z_V_AUTO_UP (default {energy.climb_rate_m_s:g})")
    p.add_argument("--descent-rate-m-s", type=float, default=energy.descent_rate_m_s,
                   help=f"auto descent rate, MPC_Z_V_AUTO_DN (default {energy.descent_rate_m_s:g})")
    p.add_argument("--out", action="append", metavar="URL", dest="outs",
                   help="udpout://127.0.0.1:PORT link; repeat for several (default: "
                        + " and ".join(DEFAULT_OUTS) + ")")
    p.add_argument("--log-track", metavar="FILE",
                   help="write the simulated GLOBAL_POSITION_INT track (10 Hz simulated) as CSV "
                        "(.csv) or JSON lines (any other name)")
    p.set_defaults(run=run)


def config_from_args(args: argparse.Namespace) -> VehicleConfig:
    home = args.home
    try:
        energy = EnergyModel(hover_w=args.hover_w, drag_w_s2_m2=args.drag_w_s2_m2, mass_kg=args.mass_kg,
                             climb_rate_m_s=args.climb_rate_m_s, descent_rate_m_s=args.descent_rate_m_s)
    except ValueError as exc:
        raise ScenarioError(f"bad energy model: {exc}") from exc
    return VehicleConfig(
        home_lat=home[0], home_lon=home[1], home_alt_m=home[2] if len(home) > 2 else PX4_HOME[2],
        speed_factor=args.speed_factor, battery_wh=args.battery_wh, battery_cells=args.battery_cells,
        battery_start=args.battery_start, drain_scale=args.drain_scale, charge_w=args.charge_w,
        wind_m_s=args.wind_m_s, wind_from_deg=args.wind_from_deg, gps_noise_m=args.gps_noise_m, seed=args.seed,
        warmup_s=args.warmup_s, outs=tuple(args.outs) if args.outs else DEFAULT_OUTS, energy=energy,
        log_track=args.log_track, battery_model=args.battery_model, params=dict(args.params or ()),
    )


def run(args: argparse.Namespace) -> int:
    config = config_from_args(args)
    asyncio.run(_serve(config))
    return 0


async def _serve(config: VehicleConfig) -> None:
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    try:
        await SimVehicle(config).run_until(stop)
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)
