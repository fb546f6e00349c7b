"""`yard-plan fly` against a real PX4 v1.15 SITL (SIH): every promise of the executor, each
checked from PX4's own telemetry (the recorder on PX4's GCS link), not from our logs alone."""

from __future__ import annotations

import asyncio
import signal
import time

import pytest

from planner.flight_state import load_state
from planner.geojson_io import parse_yard
from planner.model import Battery
from planner.pipeline import PlanOptions, plan_yard
from planner.plan_io import read_plan, write_plan
from sitl.px4_sitl import battery_params
from tests.integration.conftest import (
    assert_no_sortie_twice,
    distance_m,
    events,
    finish,
    plan_dir,
    sorties_started,
    track_coverage,
    wait_for_event,
)
from tests.planner.fly_fixtures import small_yard_geojson
from tests.px4.conftest import fly, start_fly, vehicle_timeout_s
from tests.px4.mavlink_tools import AUTO_LAND, AUTO_MISSION, AUTO_RTL, Recorder, Relay
from yardcore.energy import power_w

pytestmark = pytest.mark.timeout(900)


def covered(plan, record, outdir) -> float:
    """`track_coverage` of PX4's recorded track, which is kept in the outputs to look at.

    A hole in the recording would read as a hole in the coverage, so the recording is checked
    first: PX4 sends GLOBAL_POSITION_INT every few tens of milliseconds of its own time, armed
    or not."""
    record.save(outdir / "px4-track.jsonl")
    times_s = [p.t_s for p in record.track]
    gap_s = max((b - a for a, b in zip(times_s, times_s[1:])), default=0.0)
    assert gap_s <= 0.25, f"the recorder missed {gap_s:.2f} s of PX4's track"
    return track_coverage(plan, record.track)


def battery_at_arms(record) -> list[int]:
    """PX4's reported battery (%) at each arming."""
    out, was = [], False
    for m in record.modes:
        if m.armed and not was:
            before = [pct for t, pct in record.battery if t <= m.t_s]
            out.append(before[-1] if before else -1)
        was = m.armed
    return out


# Yards are as small as each promise allows: PX4 flies in vehicle time, CI waits in wall time.
# 40 × 60 m: 3 sorties on a 3 Wh pack, 2 on 5 Wh, one on 20 Wh. (A 40 × 40 m yard planned as one
# 5 Wh sortie was tried for the faster-draining battery: its first return, decided while the
# consumption estimate had seen little, landed at 8 %, below this test's 10 % margin.)
SMALL_M = (40.0, 60.0)


async def test_three_sortie_plan_covers_the_yard_with_recharges(px4_start, tmp_path):
    outdir, plan = plan_dir(tmp_path, 3.0, size_m=SMALL_M)
    assert len(plan.sorties) == 3
    lon, lat = plan.yard.dock_lonlat
    # A pack that holds what the plan expects at PX4's own pace, about 1.4× the plan's time
    # per path, with PX4's take-off and landing on top (SIH's default battery empties half
    # of itself in a minute and then stops: docs/px4.md; a tighter one is the next tests'
    # business).
    px4 = px4_start(lat, lon, **sim_battery(plan, 1 / 1.8))
    with Recorder(px4) as rec:
        result = await fly(px4, outdir)
        record = rec.snapshot()
    assert result.returncode == 0, result.stderr[-3000:]
    state = load_state(outdir / "flight-state.json")
    assert state is not None and state.finished
    coverage = covered(plan, record, outdir)
    print(f"coverage {coverage:.4f} over {len(record.track)} GLOBAL_POSITION_INT samples; "
          f"sorties {sorties_started(outdir)}; arms {record.arms()}")
    assert coverage >= 0.995
    assert_no_sortie_twice(outdir)
    assert sorties_started(outdir)[:3] == [1, 2, 3]
    # One take-off per sortie, each after the recharge wait to 95 % (PX4 refills its battery on
    # disarm; its estimate sags by a few per cent under the arming load).
    assert record.arms() == len(sorties_started(outdir))
    assert all(e["battery"] >= 0.95 for e in events(outdir, "sortie_start"))
    assert all(pct >= 90 for pct in battery_at_arms(record)), battery_at_arms(record)
    assert not record.ever_in(AUTO_LAND)


async def test_sih_default_battery_every_sortie_covers_new_swaths(px4_start, tmp_path):
    """SIH's own battery (SIM_BAT_DRAIN 60 s down to SIM_BAT_MIN_PCT 50 %): in every sortie's
    first minute it reads like a pack that will be empty long before the sortie ends, and
    then stops draining. The executor returns early on such readings, as it must (on the
    5 Wh test pack PX4's return alone takes a quarter of it), but every sortie still sweeps
    new swaths and PX4's own failsafe never acts. A Ctrl-C in the second sortie lets it land
    and stops the flight. (On the 40 × 60 m yard the second sortie once swept only 4.9 m new:
    its swaths are too short for this battery's early returns, so this test keeps the
    80 × 60 m yard.)"""
    outdir, plan = plan_dir(tmp_path, 5.0)
    lon, lat = plan.yard.dock_lonlat
    px4 = px4_start(lat, lon)
    with Recorder(px4) as rec:
        proc = await start_fly(px4, outdir, px4.api_port)
        await wait_for_event(outdir, lambda e: e["event"] == "sortie_start" and e["sortie"] == 2,
                             timeout_s=vehicle_timeout_s(600.0))
        proc.send_signal(signal.SIGINT)  # finish this sortie, then stop
        result = await finish(proc, vehicle_timeout_s(600.0))
        record = rec.snapshot()
    assert result.returncode == 0, result.stderr[-3000:]
    landings = events(outdir, "landing")
    print(f"SIH default battery: new sweep per sortie {[e['new_sweep_m'] for e in landings]} m, "
          f"estimate at landings {[e['energy_scale'] for e in landings]}")
    assert [e["sortie"] for e in landings] == [1, 2]
    assert all(e["new_sweep_m"] >= 5.0 for e in landings), landings
    assert all(e["reason"] == "low_battery" for e in events(outdir, "rtl")), events(outdir, "rtl")
    assert not record.ever_in(AUTO_LAND)
    assert record.arms() == 2


async def test_dry_run_compares_every_sortie_without_arming(px4_start, tmp_path):
    outdir, plan = plan_dir(tmp_path, 5.0)
    lon, lat = plan.yard.dock_lonlat
    px4 = px4_start(lat, lon)
    with Recorder(px4) as rec:
        result = await fly(px4, outdir, "--dry-run", "--warmup-s", "0", vehicle_s=300.0)
        record = rec.snapshot()
    assert result.returncode == 0, result.stderr[-3000:]
    assert f"dry run: {len(plan.sorties)} sorties uploaded, read back and identical" in result.stdout
    assert record.modes, "the recorder heard no HEARTBEAT from PX4"
    assert record.arms() == 0
    # Never off the ground: PX4's altitude estimate wanders by about half a metre at rest.
    assert max(p.relative_alt_m for p in record.track) < 1.5


def _reached(sortie: int, seq: int):
    return lambda e: e["event"] == "item_reached" and e["sortie"] == sortie and e["seq"] >= seq


def sim_battery(plan, faster: float = 1.0) -> dict[str, float]:
    """SIH's battery emptying `faster` times as fast as the plan expects when cruising."""
    return battery_params(plan.battery.capacity_wh, power_w(plan.energy, plan.speed_m_s), faster)


async def test_battery_draining_faster_returns_before_px4s_failsafe(px4_start, tmp_path):
    outdir, plan = plan_dir(tmp_path, 5.0, size_m=SMALL_M)
    lon, lat = plan.yard.dock_lonlat
    # 1.3×: with PX4's own pace (about 1.4× the plan's time per path) the pack then holds about
    # half of what the plan expects, and every swath still fits a full charge.
    px4 = px4_start(lat, lon, **sim_battery(plan, 1.3))
    with Recorder(px4) as rec:
        result = await fly(px4, outdir, vehicle_s=2500.0)
        record = rec.snapshot()
    assert result.returncode == 0, result.stderr[-3000:]
    rtls = events(outdir, "rtl")
    assert rtls and all(e["reason"] == "low_battery" for e in rtls), rtls
    assert events(outdir, "replan")
    # PX4's own battery failsafe (COM_LOW_BAT_ACT 3: RTL at BAT_CRIT_THR 7 %, land at
    # BAT_EMERGEN_THR 5 %) never acted: every return was the executor's, well above it. PX4's
    # mere warning at BAT_LOW_THR (15 %) may show: its percentage lags the pack.
    lowest = min(pct for _, pct in record.battery if pct >= 0)
    coverage = covered(plan, record, outdir)
    print(f"lowest battery {lowest} %, {len(rtls)} early returns, sorties "
          f"{sorties_started(outdir)}; coverage {coverage:.4f}")
    assert lowest >= 10
    assert not record.ever_in(AUTO_LAND)
    assert not [t for t in record.texts
                if "critical" in t.lower() or "emergency" in t.lower()], record.texts
    assert coverage >= 0.995
    assert_no_sortie_twice(outdir)
    assert record.arms() == len(sorties_started(outdir))


async def test_link_loss_then_sigkill_mid_sortie_px4_flies_on_and_the_executor_follows(
        px4_start, tmp_path):
    """One long sortie, two things a companion computer meets: 10 s without any MAVLink
    between PX4 and the executor (a relay that drops everything), then a SIGKILL of
    `yard-plan fly` and a restart. PX4 keeps flying its mission through both; the executor
    picks the flight up after each and finishes it, with no extra take-off. (One flight for
    both: PX4 flies in vehicle time, CI waits in wall time.)"""
    # One sortie long enough that PX4 is still in it when the 10 s (50 s of vehicle time) end,
    # and for a kill after that.
    outdir, plan = plan_dir(tmp_path, 20.0, size_m=SMALL_M)
    lon, lat = plan.yard.dock_lonlat
    px4 = px4_start(lat, lon, **sim_battery(plan))
    client_port = px4.api_port + 1000  # only the relay sends there, inside PX4's namespace
    with Recorder(px4) as rec, Relay(px4, px4.api_port, client_port) as relay:
        proc = await start_fly(px4, outdir, client_port)
        await wait_for_event(outdir, _reached(1, 4), timeout_s=vehicle_timeout_s(600.0))
        relay.cut()
        cut_at = time.monotonic()
        await asyncio.sleep(10.0)
        relay.restore()
        restored_at = time.monotonic()
        # The executor follows waypoints again, then dies without a word.
        seen = max(e["seq"] for e in events(outdir, "item_reached"))
        await wait_for_event(outdir, _reached(1, seen + 1), timeout_s=vehicle_timeout_s(300.0))
        proc.kill()
        await proc.wait()
        followed_after_cut = [e for e in events(outdir, "item_reached") if e["t_unix"] > time.time() - (
            time.monotonic() - restored_at)]
        await asyncio.sleep(2.0)  # nobody is watching now; PX4 flies on in its mission
        last = rec.snapshot().modes[-1]
        assert last.armed and last.custom_mode == AUTO_MISSION, last
        result = await fly(px4, outdir, port=client_port)
        record = rec.snapshot()
    assert result.returncode == 0, result.stderr[-3000:]
    assert relay.dropped > 100
    # PX4 kept flying its mission while the executor heard nothing.
    during = [p for p in record.track if cut_at <= p.wall_s <= restored_at]
    moved_m = distance_m(during[0].lat_deg, during[0].lon_deg, during[-1].lat_deg,
                         during[-1].lon_deg)
    modes = [m for m in record.modes if cut_at <= m.t_s <= restored_at]
    assert moved_m > 5.0 or any(m.custom_mode == AUTO_RTL for m in modes), moved_m
    assert all(m.armed for m in modes)
    assert followed_after_cut, "no waypoint was followed after the link came back"
    # The restart followed PX4's own mission to its end.
    resume = events(outdir, "resume")
    assert len(resume) == 1 and resume[0]["sortie"] == 1 and resume[0]["mode"] == "mission"
    assert resume[0]["mission_matches"]
    assert load_state(outdir / "flight-state.json").finished
    assert_no_sortie_twice(outdir)
    assert record.arms() == len(sorties_started(outdir))
    assert covered(plan, record, outdir) >= 0.995


async def test_first_waypoint_farther_than_mis_dist_1wp_flies(px4_start, tmp_path):
    """The vehicle stands 1000 m south of the dock (the yard's far side of a site), farther
    than PX4's MIS_DIST_1WP (900 m) from the mission's first waypoint: the executor inserts
    transit waypoints, PX4 accepts the mission, flies out, sweeps and lands on the dock."""
    plan = plan_yard(parse_yard(small_yard_geojson(40.0, 30.0)),
                     PlanOptions(battery=Battery(100.0, 0.25)))
    outdir = tmp_path / "plan"
    write_plan(outdir, plan)
    plan = read_plan(outdir / "plan.json")
    dock_lon, dock_lat = plan.yard.dock_lonlat
    lat, lon = dock_lat - 1000.0 / 111_320.0, dock_lon
    px4 = px4_start(lat, lon, **sim_battery(plan))
    with Recorder(px4) as rec:
        result = await fly(px4, outdir, vehicle_s=1500.0)
        record = rec.snapshot()
    assert result.returncode == 0, result.stderr[-3000:]
    assert "beyond MIS_DIST_1WP" in result.stderr
    assert load_state(outdir / "flight-state.json").finished
    assert not [t for t in record.texts if "1st waypoint" in t or "too far" in t], record.texts
    assert covered(plan, record, outdir) >= 0.995
    far = max(distance_m(lat, lon, p.lat_deg, p.lon_deg) for p in record.track)
    assert far > 1000.0
    end = record.track[-1]
    assert distance_m(dock_lat, dock_lon, end.lat_deg, end.lon_deg) < 3.0  # landed on the dock
