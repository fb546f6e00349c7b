"""`yard-plan fly` flies one autopilot only, with another MAVLink system on the same link.

A second sender — its own pymavlink socket, system id 2 — claims to be a PX4 autopilot
(HEARTBEAT at 1 Hz, before and during the flight) and sends telemetry that would wreck the
flight if it got in: a GLOBAL_POSITION_INT 500 m north of the dock, MISSION_ITEM_REACHED seq 7,
MISSION_CURRENT seq 7 and a BATTERY_STATUS at 3 %, at 5 Hz, to the executor's port. Our
simulated vehicle is system 1. Loopback only, speed factor 40.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections import Counter
from collections.abc import AsyncIterator

import pytest
from pymavlink import mavutil

from planner.flight_state import load_state
from sitl.vehicle import SimVehicle
from tests.integration.conftest import (
    distance_m,
    events,
    finish,
    fly,
    kill,
    plan_dir,
    sim_config,
    start_fly,
    track_coverage,
)

pytestmark = pytest.mark.slow

INTRUDER_SYSID = 2
INTRUDER_OFFSET_M = 500.0  # north of the dock
FAR_M = 200.0  # the 80 × 60 m test yard lies well within this of its dock
WARNING = "another MAVLink system on"


@contextlib.asynccontextmanager
async def intruder(port: int, dock_lat: float, dock_lon: float) -> AsyncIterator[Counter]:
    """System 2 sending to 127.0.0.1:`port` from its own socket until the block ends; yields
    the count of messages sent by name."""
    mav = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=INTRUDER_SYSID,
                                     source_component=mavutil.mavlink.MAV_COMP_ID_AUTOPILOT1)
    lat = int((dock_lat + INTRUDER_OFFSET_M / 111_320.0) * 1e7)
    lon = int(dock_lon * 1e7)
    sent: Counter = Counter()

    def send(name: str, call, *fields) -> None:
        with contextlib.suppress(OSError):  # nothing bound to the port yet
            call(*fields)
            sent[name] += 1

    async def run() -> None:
        t0 = time.monotonic()
        for tick in range(10**9):
            if tick % 5 == 0:
                send("HEARTBEAT", mav.mav.heartbeat_send, mavutil.mavlink.MAV_TYPE_QUADROTOR,
                     mavutil.mavlink.MAV_AUTOPILOT_PX4, 0, 0, mavutil.mavlink.MAV_STATE_ACTIVE)
            boot_ms = int((time.monotonic() - t0) * 1000)
            send("GLOBAL_POSITION_INT", mav.mav.global_position_int_send, boot_ms, lat, lon,
                 530_000, 30_000, 0, 0, 0, 0)
            send("MISSION_ITEM_REACHED", mav.mav.mission_item_reached_send, 7)
            send("MISSION_CURRENT", mav.mav.mission_current_send, 7)
            send("BATTERY_STATUS", mav.mav.battery_status_send, 0, 0, 1, 2500,
                 [15000] + [65535] * 9, -1, -1, 5, 3)
            await asyncio.sleep(0.2)

    task = asyncio.create_task(run())
    try:
        yield sent
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
        mav.close()


async def read_stderr_until(proc: asyncio.subprocess.Process, text: str, lines: list[str],
                            timeout_s: float = 30.0) -> str:
    """Read the process's stderr (appending to `lines`) until a line contains `text`."""
    assert proc.stderr is not None
    async with asyncio.timeout(timeout_s):
        while True:
            raw = await proc.stderr.readline()
            if not raw:
                raise AssertionError(f"stderr ended before {text!r}:\n" + "".join(lines))
            line = raw.decode(errors="replace")
            lines.append(line)
            if text in line:
                return line


async def test_sysid_1_flies_system_1_and_ignores_a_px4_heard_first(tmp_path, port):
    outdir, plan = plan_dir(tmp_path, 12.0)
    assert len(plan.sorties) == 1
    lon, lat = plan.yard.dock_lonlat
    async with intruder(port, lat, lon) as sent:
        proc = await start_fly(outdir, port, "--sysid", "1")
        early: list[str] = []
        try:
            # System 2 is heard (and named) before our vehicle exists at all.
            line = await read_stderr_until(proc, WARNING, early)
        except BaseException:
            kill(proc)
            await proc.wait()
            raise
        assert "system 2 (an autopilot), ignored; only system 1 is flown" in line, line
        before = sent.copy()
        async with SimVehicle(sim_config(plan, port)) as sim:
            result = await finish(proc)
            during = sent - before
            stderr = "".join(early) + result.stderr
            assert result.returncode == 0, f"{stderr}\n{sim.state}"
            state = load_state(outdir / "flight-state.json")
            assert state is not None and state.finished
            coverage = track_coverage(plan, sim.track)
            assert coverage >= 0.995, f"track covers {coverage:.4f} of the free area"
        # Sent throughout the flight (about 7 s of wall time at 40×).
        assert during["GLOBAL_POSITION_INT"] >= 20 and during["HEARTBEAT"] >= 4, during
    assert f"connected on udpin://127.0.0.1:{port} to system 1" in stderr
    assert stderr.count(WARNING) == 1, stderr  # one warning per system id
    assert "others:      1 other MAVLink system heard and ignored (system id 2)" in result.stdout
    # Nothing of system 2 reached the executor: no seq 7 out of turn, no 3 % battery (no early
    # return), no position 500 m north in the flight log.
    reached = events(outdir, "item_reached")
    seqs = [e["seq"] for e in reached]
    assert seqs == sorted(set(seqs)), seqs
    assert [e["waypoint"] for e in reached if e["waypoint"] is not None] == \
        list(range(len(plan.route)))
    assert not events(outdir, "rtl")
    assert [e["complete"] for e in events(outdir, "landing")] == [True]
    far = [(e["seq"], round(distance_m(lat, lon, e["lat"], e["lon"]))) for e in reached
           if distance_m(lat, lon, e["lat"], e["lon"]) > FAR_M]
    assert not far, f"flight-log positions far from the dock (seq, m): {far}"
    assert all(e["battery"] > 0.2 for e in reached), [e["battery"] for e in reached]
    print(f"\n--sysid 1 with system 2 on the link: coverage {coverage:.4f}, "
          f"intruder sent {dict(during)} during the flight\n{result.stdout}")


async def test_connect_vehicle_sysid_keeps_other_systems_out_of_status_and_track(tmp_path, port):
    from planner.vehicle import connect_vehicle

    _, plan = plan_dir(tmp_path, 12.0)
    lon, lat = plan.yard.dock_lonlat
    async with intruder(port, lat, lon), SimVehicle(sim_config(plan, port)):
        async with connect_vehicle(f"udpin://127.0.0.1:{port}", 10.0, sysid=1) as vehicle:
            assert vehicle.system_id == 1
            track, reached, statuses = [], [], []
            t_end = time.monotonic() + 4.0
            while time.monotonic() < t_end:
                await vehicle.wait_update(0.5)
                statuses.append(vehicle.status())
                track += vehicle.take_track()
                reached += vehicle.take_reached()
            assert vehicle.other_system_ids == [INTRUDER_SYSID]
            assert vehicle.foreign_dropped == 0  # MAVSDK already filters by system id
    assert len(track) > 20 and statuses[-1].has_position
    assert max(distance_m(lat, lon, s.lat_deg, s.lon_deg) for s in track) < 5.0
    assert max(distance_m(lat, lon, s.lat_deg, s.lon_deg) for s in statuses
               if s.has_position) < 5.0
    assert 7 not in reached and all(s.mission_seq != 7 for s in statuses)
    assert all(s.battery_remaining is None or s.battery_remaining > 0.5 for s in statuses)


@pytest.mark.parametrize("bad", ["0", "256", "one"])
async def test_a_bad_sysid_exits_2_with_one_line(tmp_path, port, bad):
    outdir, _ = plan_dir(tmp_path, 12.0)
    t0 = time.monotonic()
    result = await fly(outdir, port, "--sysid", bad, timeout_s=30.0)
    assert result.returncode == 2, result.stderr
    lines = [ln for ln in result.stderr.splitlines() if ln.strip()]
    assert lines == [f"yard-plan: error: --sysid must be a MAVLink system id 1..255, "
                     f"got '{bad}'"], result.stderr
    assert time.monotonic() - t0 < 10.0  # refused before connecting (timeout 10 s)


async def test_without_sysid_the_first_autopilot_heard_is_flown_and_the_other_logged(
        tmp_path, port):
    # MAVSDK's first_autopilot is the first system whose HEARTBEAT says it is an autopilot:
    # here the intruder. The executor says which system it flies and warns about our vehicle.
    outdir, plan = plan_dir(tmp_path, 12.0)
    lon, lat = plan.yard.dock_lonlat
    async with intruder(port, lat, lon):
        proc = await start_fly(outdir, port)
        lines: list[str] = []
        try:
            await read_stderr_until(proc, f"connected on udpin://127.0.0.1:{port} to system 2",
                                    lines)
            async with SimVehicle(sim_config(plan, port)) as sim:
                line = await read_stderr_until(proc, WARNING, lines, timeout_s=15.0)
                assert not sim.state.armed
        finally:
            kill(proc)
            await proc.wait()
    assert "system 1 (an autopilot), ignored; flying system 2, the first autopilot heard " \
           "(--sysid picks another)" in line, line
    print("\nwithout --sysid:\n" + "".join(lines))
