"""`yard-plan fly` end to end against the simulated PX4 over loopback (speed factor 40).

The test yard is 80 × 60 m; a 5 Wh pack (reserve 25 %) makes it a 3-sortie plan of about
100 simulated seconds per sortie, and the 200 W dock charger refills it in about a minute.
"""

from __future__ import annotations

import time

import pytest

from planner.flight_state import load_state
from sitl.px4_sitl import battery_params
from sitl.vehicle import SimVehicle
from tests.conftest import free_udp_port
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
from yardcore.energy import power_w

pytestmark = pytest.mark.slow

COVERAGE_MIN = 0.995


def _assert_complete(outdir, plan, sim) -> float:
    state = load_state(outdir / "flight-state.json")
    assert state is not None and state.finished
    coverage = track_coverage(plan, sim.track)
    assert coverage >= COVERAGE_MIN, f"track covers {coverage:.4f} of the free area"
    assert not sim.state.armed
    return coverage


async def test_three_sorties_with_recharges_cover_the_yard(tmp_path, port):
    outdir, plan = plan_dir(tmp_path, 5.0)
    assert len(plan.sorties) == 3
    async with SimVehicle(sim_config(plan, port)) as sim:
        result = await fly(outdir, port)
        assert result.returncode == 0, f"{result.stderr}\n{sim.state}"
        coverage = _assert_complete(outdir, plan, sim)
    assert "flight complete" in result.stdout
    starts = events(outdir, "sortie_start")
    landings = events(outdir, "landing")
    assert [e["sortie"] for e in starts] == [1, 2, 3]
    assert all(e["complete"] for e in landings) and len(landings) == 3
    assert len(events(outdir, "charge")) == 2  # before sorties 2 and 3
    assert not events(outdir, "rtl") and not events(outdir, "replan")
    # The map for the daemon: every reached sweep waypoint names its plan waypoint.
    reached = [e["waypoint"] for e in events(outdir, "item_reached") if e["waypoint"] is not None]
    assert reached == list(range(len(plan.route)))
    used = sum(e["energy_used_wh"] for e in landings)
    print(f"\n3-sortie flight: coverage {coverage:.4f}, energy {used:.2f} Wh used vs "
          f"{plan.energy_wh:.2f} Wh planned\n{result.stdout}")


async def test_drain_scale_1_5_returns_early_and_replans_the_rest(tmp_path, port):
    outdir, plan = plan_dir(tmp_path, 5.0)
    async with SimVehicle(sim_config(plan, port, drain_scale=1.5)) as sim:
        result = await fly(outdir, port)
        assert result.returncode == 0, f"{result.stderr}\n{sim.state}"
        coverage = _assert_complete(outdir, plan, sim)
    rtls = events(outdir, "rtl")
    assert rtls and all(e["reason"] == "low_battery" for e in rtls)
    assert events(outdir, "replan")
    flown = len(events(outdir, "sortie_start"))
    assert flown > len(plan.sorties)
    for e in events(outdir, "landing"):
        assert e["battery"] > 0.05, "a sortie landed on its last few percent"
    used = sum(e["energy_used_wh"] for e in events(outdir, "landing"))
    print(f"\ndrain ×1.5: {flown} sorties (plan {len(plan.sorties)}), coverage {coverage:.4f}, "
          f"energy {used:.2f} Wh used vs {plan.energy_wh:.2f} Wh planned, energy scale at the "
          f"first early return {rtls[0]['energy_scale']}, at landings "
          f"{[e['energy_scale'] for e in events(outdir, 'landing')]}")


async def test_px4_sih_battery_flies_the_plan_without_early_returns_after_take_off(tmp_path, port):
    # PX4 SIH's battery (linear in armed time, no energy counter, full after a disarm), with
    # SIM_BAT_DRAIN set as tests/px4 set it on PX4: a full pack lasts as long as the plan's
    # model says it does while cruising. The executor must read it from battery_remaining alone.
    outdir, plan = plan_dir(tmp_path, 5.0)
    params = battery_params(plan.battery.capacity_wh, power_w(plan.energy, plan.speed_m_s))
    async with SimVehicle(sim_config(plan, port, battery_model="px4-sih", params=params)) as sim:
        result = await fly(outdir, port)
        assert result.returncode == 0, f"{result.stderr}\n{sim.state}"
        coverage = _assert_complete(outdir, plan, sim)
    starts = {e["sortie"]: e for e in events(outdir, "sortie_start")}
    rtls = events(outdir, "rtl")
    for e in rtls:  # any early return comes after a swath flown, never right after the take-off
        assert e["reason"] == "low_battery", e
        assert e["last_full_swath"] is not None, e
        assert e["vehicle_time_s"] - starts[e["sortie"]]["vehicle_time_s"] > 15.0, e
    landings = events(outdir, "landing")
    assert all(e["new_sweep_m"] > 0 for e in landings), landings
    assert_no_sortie_twice(outdir)
    print(f"\nPX4 SIH battery (SIM_BAT_DRAIN {params['SIM_BAT_DRAIN']} s): {len(starts)} sorties "
          f"(plan {len(plan.sorties)}), {len(rtls)} early returns, coverage {coverage:.4f}, "
          f"energy scale at landings {[e['energy_scale'] for e in landings]}, battery at landings "
          f"{[e['battery'] for e in landings]}")


async def test_sigkill_mid_sortie_then_restart_completes_without_reflying(tmp_path, port):
    outdir, plan = plan_dir(tmp_path, 5.0)
    async with SimVehicle(sim_config(plan, port)) as sim:
        proc = await start_fly(outdir, port)
        await wait_for_event(outdir, lambda e: e["event"] == "item_reached" and e["sortie"] == 2
                             and e["seq"] >= 5)
        kill(proc)
        await proc.wait()
        assert sim.state.armed, "the vehicle should still be flying sortie 2"
        result = await fly(outdir, port)
        assert result.returncode == 0, f"{result.stderr}\n{sim.state}"
        coverage = _assert_complete(outdir, plan, sim)
    assert_no_sortie_twice(outdir)
    resume = events(outdir, "resume")
    assert len(resume) == 1 and resume[0]["sortie"] == 2 and resume[0]["mode"] == "mission"
    assert [e["sortie"] for e in events(outdir, "landing")] == [1, 2, 3]
    print(f"\nSIGKILL + restart: coverage {coverage:.4f}")


async def test_a_10_s_link_cut_mid_sortie_is_survived(tmp_path, port):
    # One long sortie at 15×, so the vehicle is still flying when the 10 s (wall) cut ends and
    # MAVSDK has declared the link lost (it does so after 3 s without heartbeats).
    outdir, plan = plan_dir(tmp_path, 12.0)
    assert len(plan.sorties) == 1
    async with SimVehicle(sim_config(plan, port, speed_factor=15.0)) as sim:
        proc = await start_fly(outdir, port)
        await wait_for_event(outdir, lambda e: e["event"] == "item_reached" and e["seq"] >= 4)
        sim.suspend_link(10.0, clock="wall")
        t_cut = time.monotonic()
        await wait_for_event(outdir, lambda e: e["event"] == "link" and e["up"] is False,
                             timeout_s=8.0)
        await wait_for_event(outdir, lambda e: e["event"] == "link" and e["up"] is True,
                             timeout_s=30.0)
        assert time.monotonic() - t_cut >= 9.5
        assert sim.state.armed, "the cut should end before the sortie does"
        result = await finish(proc)
        assert result.returncode == 0, f"{result.stderr}\n{sim.state}"
        coverage = _assert_complete(outdir, plan, sim)
    assert not events(outdir, "replan") and len(events(outdir, "sortie_start")) == 1
    assert any(e.get("inferred") for e in events(outdir, "item_reached")), \
        "items reached during the cut are filled in from MISSION_CURRENT"
    print(f"\nlink cut: coverage {coverage:.4f}")


async def test_a_link_cut_outlasting_the_sortie_is_survived(tmp_path, port):
    # At 40× a 10 s cut is 400 simulated seconds: PX4 finishes sortie 1 and lands unwatched.
    outdir, plan = plan_dir(tmp_path, 5.0)
    async with SimVehicle(sim_config(plan, port)) as sim:
        proc = await start_fly(outdir, port)
        await wait_for_event(outdir, lambda e: e["event"] == "item_reached" and e["seq"] >= 4)
        sim.suspend_link(10.0, clock="wall")
        await wait_for_event(outdir, lambda e: e["event"] == "link" and e["up"] is True,
                             timeout_s=30.0)
        assert not sim.state.armed and sim.state.landed, "sortie 1 ended during the cut"
        result = await finish(proc)
        assert result.returncode == 0, f"{result.stderr}\n{sim.state}"
        coverage = _assert_complete(outdir, plan, sim)
    assert any(e["sortie"] == 1 and e["inferred"] for e in events(outdir, "item_reached"))
    landings = events(outdir, "landing")
    assert [e["complete"] for e in landings] == [True, True, True]
    assert not events(outdir, "replan")
    assert_no_sortie_twice(outdir)
    print(f"\nlink cut over a whole sortie: coverage {coverage:.4f}")


async def test_unreachable_vehicle_exits_3_within_the_timeout(tmp_path):
    outdir, _ = plan_dir(tmp_path, 5.0)
    port = free_udp_port()
    t0 = time.monotonic()
    proc = await start_fly(outdir, port, "--connect-timeout-s", "2")
    result = await finish(proc, timeout_s=30.0)
    elapsed = time.monotonic() - t0
    assert result.returncode == 3, result.stderr
    lines = [ln for ln in result.stderr.splitlines() if ln.strip()]
    assert lines == [f"yard-plan: error: no autopilot answered on udpin://127.0.0.1:{port} "
                     "within 2 s"], result.stderr
    assert elapsed < 2 + 10, elapsed  # the timeout plus interpreter start-up


async def test_first_waypoint_beyond_mis_dist_1wp_gets_transit_waypoints(tmp_path, port):
    from planner.vehicle import connect_vehicle

    outdir, plan = plan_dir(tmp_path, 12.0)
    lon, lat = plan.yard.dock_lonlat
    # The vehicle stands 60 m south-west of the dock, and MIS_DIST_1WP is 25 m.
    home_lat, home_lon = lat - 42.0 / 111_320.0, lon - 42.0 / (111_320.0 * 0.6763)
    p2 = free_udp_port()
    cfg = sim_config(plan, port, home_lat=home_lat, home_lon=home_lon, battery_wh=14.0,
                     outs=(f"udpout://127.0.0.1:{port}", f"udpout://127.0.0.1:{p2}"))
    async with SimVehicle(cfg) as sim:
        async with connect_vehicle(f"udpin://127.0.0.1:{p2}", 10.0) as gcs:
            await gcs.set_param_float("MIS_DIST_1WP", 25.0)
            assert await gcs.get_param_float("MIS_DIST_1WP") == 25.0
        result = await fly(outdir, port)
        assert result.returncode == 0, f"{result.stderr}\n{sim.state}"
        coverage = _assert_complete(outdir, plan, sim)
    assert "beyond MIS_DIST_1WP" in result.stderr
    start = events(outdir, "sortie_start")[0]
    n_plan_items = len(plan.sorties[0].waypoints) + 3
    assert start["items"] > n_plan_items
    print(f"\nMIS_DIST_1WP: {start['items'] - n_plan_items} transit waypoints inserted, "
          f"coverage {coverage:.4f}")


async def test_dry_run_uploads_downloads_and_compares_without_arming(tmp_path, port):
    outdir, plan = plan_dir(tmp_path, 5.0, all_outputs=True)
    async with SimVehicle(sim_config(plan, port)) as sim:
        result = await fly(outdir, port, "--dry-run")
        assert result.returncode == 0, f"{result.stderr}\n{sim.state}"
        assert not any(p.armed for p in sim.track)
        assert sim.state.mission_count == len(plan.sorties[-1].waypoints) + 3
    assert "dry run: 3 sorties uploaded, read back and identical" in result.stdout
    for k in (1, 2, 3):  # and each is what MAVSDK's importer reads from sortie-NN.plan
        assert f"sortie {k}/3: " in result.stderr
        assert f"read back and identical (= sortie-0{k}.plan)" in result.stderr
    assert not (outdir / "flight-state.json").exists()

