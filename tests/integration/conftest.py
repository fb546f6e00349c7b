"""Helpers for the end-to-end flights: plans on disk, the simulated vehicle, the `fly` process,
and the coverage of the recorded track."""

from __future__ import annotations

import asyncio
import math
import os
import signal
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import shapely

from planner.model import Plan
from planner.plan_io import read_plan, write_plan
from tests.conftest import free_udp_port
from tests.planner.fly_fixtures import small_plan
from yardcore.flight_log import FLIGHT_LOG_NAME, read_flight_log

REPO = Path(__file__).resolve().parents[2]
FLY_TIMEOUT_S = 120.0


def fly_command() -> list[str]:
    """`yard-plan fly`, run with this interpreter."""
    return [sys.executable, "-m", "planner.cli", "fly"]


def plan_dir(tmp_path: Path, battery_wh: float, all_outputs: bool = False,
             size_m: tuple[float, float] = (80.0, 60.0)) -> tuple[Path, Plan]:
    """Write the plan of a small test yard (`size_m`, width × height) for a `battery_wh` pack
    (with `all_outputs`, also the sortie-NN.plan files and the rest of `yard-plan plan`'s
    outputs); return (OUTDIR, the plan as read back)."""
    from planner.outputs import write_outputs

    outdir = tmp_path / "plan"
    plan = small_plan(battery_wh, size_m)
    if all_outputs:
        write_outputs(outdir, plan)
    else:
        write_plan(outdir, plan)
    return outdir, read_plan(outdir / "plan.json")


# What a site sets up once on its autopilot: the test yards have nothing taller than the stacks,
# so RTL may come home at 10 m instead of PX4's default 30 m, whose climb and slow descent
# cost a 6.6 m sweep on the 5 Wh test pack more than half the pack (docs/px4.md). The PX4
# tests set the same.
SITE_PARAMS: dict[str, float] = {"RTL_RETURN_ALT": 10.0}


def sim_config(plan: Plan, port: int, **overrides: object):
    from sitl.vehicle import VehicleConfig

    lon, lat = plan.yard.dock_lonlat
    base = dict(home_lat=lat, home_lon=lon, speed_factor=40.0, battery_wh=plan.battery.capacity_wh,
                warmup_s=2.0, seed=1, outs=(f"udpout://127.0.0.1:{port}",), params=SITE_PARAMS)
    base.update(overrides)
    return VehicleConfig(**base)


@dataclass
class FlyRun:
    returncode: int
    stdout: str
    stderr: str


async def start_fly(outdir: Path, port: int, *args: str) -> asyncio.subprocess.Process:
    env = {**os.environ, "PYTHONPATH": str(REPO), "PYTHONUNBUFFERED": "1"}
    return await asyncio.create_subprocess_exec(
        *fly_command(), str(outdir), "--connect", f"udpin://127.0.0.1:{port}",
        "--connect-timeout-s", "10", "--warmup-s", "5", *args,
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE, cwd=REPO, env=env)


async def finish(proc: asyncio.subprocess.Process, timeout_s: float = FLY_TIMEOUT_S) -> FlyRun:
    try:
        async with asyncio.timeout(timeout_s):
            out, err = await proc.communicate()
    except TimeoutError:
        proc.kill()
        out, err = await proc.communicate()
        raise AssertionError(f"yard-plan fly did not finish in {timeout_s} s:\n"
                             f"{err.decode(errors='replace')[-3000:]}") from None
    return FlyRun(proc.returncode if proc.returncode is not None else -1,
                  out.decode(errors="replace"), err.decode(errors="replace"))


async def fly(outdir: Path, port: int, *args: str, timeout_s: float = FLY_TIMEOUT_S) -> FlyRun:
    return await finish(await start_fly(outdir, port, *args), timeout_s)


async def wait_for_event(outdir: Path, predicate, timeout_s: float = 60.0) -> dict:
    """Poll the flight log until an event satisfies `predicate`."""
    async with asyncio.timeout(timeout_s):
        while True:
            for event in read_flight_log(outdir / FLIGHT_LOG_NAME):
                if predicate(event):
                    return event
            await asyncio.sleep(0.05)


def events(outdir: Path, kind: str | None = None) -> list[dict]:
    evs = read_flight_log(outdir / FLIGHT_LOG_NAME)
    return [e for e in evs if kind is None or e["event"] == kind]


def kill(proc: asyncio.subprocess.Process) -> None:
    proc.send_signal(signal.SIGKILL)


def track_coverage(plan: Plan, track: Sequence) -> float:
    """Covered fraction of the free area: the union of the camera footprints at every recorded
    GLOBAL_POSITION_INT sample flown at the sweep altitude (the long image side across the
    heading, sized for the sample's own altitude)."""
    alt = plan.altitude_m
    pts = [p for p in track if p.relative_alt_m >= alt - 1.0]
    if not pts:
        return 0.0
    x, y = plan.yard.frame.to_local([p.lon_deg for p in pts], [p.lat_deg for p in pts])
    w0, h0 = plan.footprint_m
    scale = np.array([p.relative_alt_m / alt for p in pts])
    hw, hh = w0 * scale / 2, h0 * scale / 2
    hd = np.radians([p.heading_deg for p in pts])
    along = np.stack([np.sin(hd), np.cos(hd)], axis=1)  # heading: clockwise from north
    across = np.stack([along[:, 1], -along[:, 0]], axis=1)
    c = np.stack([x, y], axis=1)
    corners = np.stack([c + across * hw[:, None] + along * hh[:, None],
                        c - across * hw[:, None] + along * hh[:, None],
                        c - across * hw[:, None] - along * hh[:, None],
                        c + across * hw[:, None] - along * hh[:, None]], axis=1)
    seen = shapely.union_all(shapely.polygons(corners))
    free = plan.yard.free_area
    return float(shapely.intersection(seen, free).area / free.area)


def sorties_started(outdir: Path) -> list[int]:
    return [e["sortie"] for e in events(outdir, "sortie_start")]


def assert_no_sortie_twice(outdir: Path) -> None:
    started = sorties_started(outdir)
    assert len(started) == len(set(started)), f"a sortie was started twice: {started}"


@pytest.fixture
def port() -> int:
    return free_udp_port()


def distance_m(a_lat: float, a_lon: float, b_lat: float, b_lon: float) -> float:
    dy = (b_lat - a_lat) * 111_320.0
    dx = (b_lon - a_lon) * 111_320.0 * math.cos(math.radians(a_lat))
    return math.hypot(dx, dy)
