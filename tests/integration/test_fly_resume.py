"""Stopping and resuming `yard-plan fly`: SIGINT once and twice, and a restart after the
vehicle landed while nobody watched. Against the simulated PX4 at 40×."""

from __future__ import annotations

import asyncio
import signal

import pytest

from planner.flight_state import load_state
from sitl.vehicle import SimVehicle
from sitl.vehicle.px4 import Px4Mode
from tests.integration.conftest import (
    assert_no_sortie_twice,
    events,
    finish,
    fly,
    kill,
    plan_dir,
    sim_config,
    start_fly,
    track_coverage,
    wait_for_event,
)

pytestmark = pytest.mark.slow


def _reached(sortie: int, seq: int):
    return lambda e: e["event"] == "item_reached" and e["sortie"] == sortie and e["seq"] >= seq


async def test_sigint_once_finishes_the_sortie_twice_returns_now(tmp_path, port):
    outdir, plan = plan_dir(tmp_path, 5.0)
    state_path = outdir / "flight-state.json"
    async with SimVehicle(sim_config(plan, port)) as sim:
        proc = await start_fly(outdir, port)
        await wait_for_event(outdir, _reached(1, 4))
        proc.send_signal(signal.SIGINT)
        once = await finish(proc)
        assert once.returncode == 0, once.stderr
        assert "finishing this sortie" in once.stderr and "stopped on request" in once.stderr
        state = load_state(state_path)
        assert [d.complete for d in state.done] == [True] and state.active is None
        assert [s.number for s in state.pending] == [2, 3]
        assert not sim.state.armed and sim.state.landed

        proc = await start_fly(outdir, port)
        await wait_for_event(outdir, _reached(2, 4))
        proc.send_signal(signal.SIGINT)
        await asyncio.sleep(0.3)
        proc.send_signal(signal.SIGINT)
        twice = await finish(proc)
        assert twice.returncode == 130, twice.stderr
        assert sim.state.armed and sim.state.mode is Px4Mode.AUTO_RTL
        state = load_state(state_path)
        assert state.active.sortie.number == 2 and state.active.phase == "returning"
        assert state.active.rtl_reason == "operator"
        assert events(outdir, "rtl")[-1]["reason"] == "operator"

        rest = await fly(outdir, port)
        assert rest.returncode == 0, f"{rest.stderr}\n{sim.state}"
        assert load_state(state_path).finished
        coverage = track_coverage(plan, sim.track)
    assert coverage >= 0.995
    assert_no_sortie_twice(outdir)
    assert events(outdir, "replan"), "the remainder of the interrupted sortie 2 is replanned"


async def test_restart_after_an_unwatched_landing_does_not_refly(tmp_path, port):
    outdir, plan = plan_dir(tmp_path, 5.0)
    async with SimVehicle(sim_config(plan, port)) as sim:
        proc = await start_fly(outdir, port)
        await wait_for_event(outdir, _reached(1, 4))
        kill(proc)
        await proc.wait()
        # PX4 flies the mission to its end and lands at the dock on its own.
        await sim.wait_until(lambda s: s.mission_finished and s.landed and not s.armed,
                             timeout_s=30.0)
        result = await fly(outdir, port)
        assert result.returncode == 0, f"{result.stderr}\n{sim.state}"
        coverage = track_coverage(plan, sim.track)
    assert coverage >= 0.995
    assert_no_sortie_twice(outdir)
    resume = events(outdir, "resume")
    assert len(resume) == 1 and resume[0]["sortie"] == 1
    assert not events(outdir, "replan")
    assert [e["complete"] for e in events(outdir, "landing")] == [True, True, True]
