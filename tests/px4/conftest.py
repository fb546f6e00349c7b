"""Fixtures for the tests that fly against a real PX4 SITL (SIH).

They run whenever a PX4 binary is found (`sitl.px4_sitl.find_px4_binary`: PX4_SITL_BIN, else
``../shared/px4-sitl/bin/px4``), and are skipped with the reason otherwise. Every PX4 starts in
a loopback-only network namespace of its own (`sitl.px4_sitl.Px4Sitl`), and every client of it
(`yard-plan fly`, the recorder, the relay) runs in that namespace too.

PX4_SIM_SPEED_FACTOR (default 5, which a 2-core machine keeps up with) speeds PX4 up.
"""

from __future__ import annotations

import asyncio
import os
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from sitl.px4_sitl import Px4Config, Px4Sitl, find_px4_binary
from tests.integration.conftest import REPO, SITE_PARAMS, FlyRun, finish, fly_command

PX4_BIN = find_px4_binary()
SPEED_FACTOR = float(os.environ.get("PX4_SIM_SPEED_FACTOR", "5"))


def _why_not() -> str | None:
    if PX4_BIN is None:
        return "no PX4 SITL binary: set PX4_SITL_BIN, or put a build at ../shared/px4-sitl"
    if not PX4_BIN.is_file():
        return f"PX4_SITL_BIN={PX4_BIN} is not a file"
    if os.geteuid() != 0:
        return "PX4 runs in a network namespace of its own, which needs root"
    return None


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    reason = _why_not()
    for item in items:
        if "tests/px4/" in item.nodeid.replace(os.sep, "/"):
            item.add_marker(pytest.mark.px4)
            item.add_marker(pytest.mark.slow)
            if reason:
                item.add_marker(pytest.mark.skip(reason=reason))


@pytest.fixture
def px4_start(tmp_path: Path, request: pytest.FixtureRequest
              ) -> Iterator[Callable[..., Px4Sitl]]:
    """`px4_start(lat_deg, lon_deg, **params)`: a PX4 SIH with home there, stopped (with its
    namespace) after the test, whatever happens; PX4's log tail is shown if the test failed."""
    started: list[Px4Sitl] = []

    def start(lat_deg: float, lon_deg: float, **params: float | int) -> Px4Sitl:
        assert PX4_BIN is not None
        px4 = Px4Sitl(Px4Config(PX4_BIN, tmp_path / f"px4-{len(started)}", lat_deg, lon_deg,
                                SPEED_FACTOR, {**SITE_PARAMS, **params}))
        started.append(px4)
        return px4.start()

    yield start
    for px4 in started:
        px4.stop()
        rep = getattr(request.node, "rep_call", None)
        if rep is not None and rep.failed and px4.log_path.exists():
            tail = px4.log_path.read_text(errors="replace").splitlines()[-40:]
            print(f"--- {px4.log_path} (last lines)\n" + "\n".join(tail), file=sys.stderr)


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo):
    rep = yield
    if rep.when == "call":
        item.rep_call = rep  # type: ignore[attr-defined]
    return rep


def vehicle_timeout_s(vehicle_s: float) -> float:
    """Wall seconds to allow for `vehicle_s` seconds of PX4 time, with a margin."""
    return vehicle_s / SPEED_FACTOR * 1.5 + 60.0


async def start_fly(px4: Px4Sitl, outdir: Path, port: int, *args: str
                    ) -> asyncio.subprocess.Process:
    """`yard-plan fly OUTDIR` in PX4's namespace, connected on udp `port`."""
    env = {**os.environ, "PYTHONPATH": str(REPO), "PYTHONUNBUFFERED": "1"}
    argv = [*fly_command(), str(outdir), "--connect", f"udpin://127.0.0.1:{port}",
            "--connect-timeout-s", "60", *args]
    return await asyncio.create_subprocess_exec(
        *px4.command(argv), stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE,
        cwd=REPO, env=env)


async def fly(px4: Px4Sitl, outdir: Path, *args: str, port: int | None = None,
              vehicle_s: float = 1500.0) -> FlyRun:
    proc = await start_fly(px4, outdir, px4.api_port if port is None else port, *args)
    return await finish(proc, vehicle_timeout_s(vehicle_s))
