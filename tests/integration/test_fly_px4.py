"""The 3-sortie flight against a real PX4 SITL (SIH, no external simulator).

Runs only when PX4_SITL_BIN names a PX4 SITL binary, e.g. after ``make px4_sitl_default`` in a
PX4-Autopilot v1.15 checkout::

    PX4_SITL_BIN=~/PX4-Autopilot/build/px4_sitl_default/bin/px4 \\
        .venv/bin/pytest -m px4 tests/integration/test_fly_px4.py -s

PX4 is started as instance 0 with ``PX4_SIM_MODEL=sihsim_quadx``, home at the test yard's dock
and ``PX4_SIM_SPEED_FACTOR`` (default 5, env PX4_SPEED_FACTOR). Instance 0 uses PX4's fixed
ports: the API link (udp 14540, which `yard-plan fly` binds) and the GCS link (14550, which the
test uses to set parameters and record the track), so nothing else may use them meanwhile.
PX4's simulated battery drains over SIM_BAT_DRAIN seconds, not by our energy model; the test
slows it down so that the plan's own sortie split is what is exercised, and waits for
charge-to 0.5.
"""

from __future__ import annotations

import asyncio
import os
import shutil
import signal
from pathlib import Path

import pytest

from planner.flight_state import load_state
from tests.integration.conftest import events, fly, plan_dir

PX4_BIN = os.environ.get("PX4_SITL_BIN")

pytestmark = [
    pytest.mark.px4,
    pytest.mark.slow,
    pytest.mark.skipif(not PX4_BIN, reason="PX4_SITL_BIN is not set: no PX4 SITL binary to fly"),
]


async def _start_px4(bin_path: Path, workdir: Path, lat: float, lon: float, speed: float
                     ) -> asyncio.subprocess.Process:
    build = bin_path.resolve().parent.parent  # build/px4_sitl_default
    rootfs = workdir / "rootfs"
    rootfs.mkdir(parents=True)
    env = {**os.environ, "PX4_SIM_MODEL": "sihsim_quadx", "PX4_HOME_LAT": f"{lat:.7f}",
           "PX4_HOME_LON": f"{lon:.7f}", "PX4_HOME_ALT": "488.0",
           "PX4_SIM_SPEED_FACTOR": f"{speed:g}"}
    log = open(workdir / "px4.log", "wb")  # noqa: SIM115 — closed with the process
    return await asyncio.create_subprocess_exec(
        # As PX4's Tools/simulation/sitl_multiple_run.sh starts an instance (v1.14+).
        str(bin_path), "-i", "0", "-d", str(build / "etc"),
        stdin=asyncio.subprocess.DEVNULL, stdout=log, stderr=log, cwd=rootfs, env=env,
        start_new_session=True)


async def _prepare_px4() -> None:
    """Over the GCS link: slow the simulated battery down and keep the failsafes quiet."""
    from planner.vehicle import connect_vehicle

    async with connect_vehicle("udpin://127.0.0.1:14550", 60.0) as gcs:
        await gcs.set_param_float("SIM_BAT_DRAIN", 3600.0)


async def test_three_sorties_on_px4_sitl_sih(tmp_path):
    bin_path = Path(PX4_BIN).expanduser()
    assert bin_path.is_file(), f"PX4_SITL_BIN={PX4_BIN} is not a file"
    outdir, plan = plan_dir(tmp_path, 5.0)
    assert len(plan.sorties) == 3
    lon, lat = plan.yard.dock_lonlat
    speed = float(os.environ.get("PX4_SPEED_FACTOR", "5"))
    px4 = await _start_px4(bin_path, tmp_path / "px4", lat, lon, speed)
    try:
        await _prepare_px4()
        result = await fly(outdir, 14540, "--charge-to", "0.5", "--warmup-s", "10",
                           timeout_s=1200.0 / min(speed, 10.0) + 300.0)
        assert result.returncode == 0, result.stderr[-3000:]
    finally:
        if px4.returncode is None:
            os.killpg(px4.pid, signal.SIGTERM)
            try:
                async with asyncio.timeout(10):
                    await px4.wait()
            except TimeoutError:
                os.killpg(px4.pid, signal.SIGKILL)
                await px4.wait()
    state = load_state(outdir / "flight-state.json")
    assert state is not None and state.finished
    assert [e["sortie"] for e in events(outdir, "sortie_start")][:3] == [1, 2, 3]
    reached = {e["waypoint"] for e in events(outdir, "item_reached") if e["waypoint"] is not None}
    assert reached >= set(range(len(plan.route))) - {None}
    print(result.stdout)
    shutil.rmtree(tmp_path / "px4" / "rootfs", ignore_errors=True)
