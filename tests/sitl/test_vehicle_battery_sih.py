"""The vehicle's PX4 SIH battery (``battery_model="px4-sih"``): linear in armed time, a floor,
full again after a disarm, and no energy counter on the wire."""

from __future__ import annotations

import math
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink

from sitl.errors import ScenarioError
from sitl.vehicle import VehicleConfig
from sitl.vehicle import battery as bat
from sitl.vehicle.px4 import Px4Mode
from tests.sitl.conftest import ready_core, run_core, square_mission

DT = 0.02


def _armed_for(seconds: float, drain_s: float, min_pct: float, dt_s: float = DT,
               start: bat.SihBattery | None = None) -> bat.SihBattery:
    state = start or bat.sih_full()
    for _ in range(round(seconds / dt_s)):
        state = bat.sih_step(state, True, dt_s, drain_s, min_pct)
    return state


# ---------------------------------------------------------------------------- the pure model


@pytest.mark.parametrize(("drain_s", "armed_s", "dt_s", "level"), [
    (60.0, 0.0, DT, 1.0),
    (60.0, 15.0, DT, 0.75),
    (60.0, 30.0, 0.5, 0.5),  # the step size does not matter: the fall is linear
    (100.0, 25.0, DT, 0.75),
    (144.0, 72.0, DT, 0.5),
    (144.0, 108.0, 0.1, 0.25),
])
def test_armed_the_level_falls_linearly_in_time(drain_s: float, armed_s: float, dt_s: float,
                                                level: float) -> None:
    state = _armed_for(armed_s, drain_s, 0.0, dt_s)
    assert state.fraction == pytest.approx(level, abs=1e-9)
    # the estimate lags by about the filter's time constant: drain rate × τ below 1 - level
    lag = (state.reported_fraction - state.fraction) if armed_s > 0 else 0.0
    assert lag == pytest.approx(bat.SIH_FILTER_TAU_S / drain_s if armed_s > 0 else 0.0, rel=0.05, abs=1e-9)


@pytest.mark.parametrize(("drain_s", "min_pct", "armed_s", "level"), [
    (60.0, bat.SIH_MIN_PCT, 45.0, 0.5),  # PX4's defaults: half a pack after 30 s, then no more
    (60.0, bat.SIH_MIN_PCT, 600.0, 0.5),
    (60.0, 20.0, 100.0, 0.2),
    (100.0, 0.0, 150.0, 0.0),
    (60.0, 150.0, 10.0, 1.0),  # out-of-range floors are clamped to [0, 100] %
    (60.0, -5.0, 100.0, 0.0),
    (0.0, 0.0, 0.5, 0.5),  # SIM_BAT_DRAIN below its 1 s minimum counts as 1 s
])
def test_the_level_never_goes_below_sim_bat_min_pct(drain_s: float, min_pct: float, armed_s: float,
                                                    level: float) -> None:
    state = _armed_for(armed_s, drain_s, min_pct)
    assert state.fraction == pytest.approx(level, abs=1e-9)
    assert state.reported_fraction >= level - 1e-9


@pytest.mark.parametrize(("after_s", "min_pct", "max_pct"), [
    (0.0, 30, 30),
    (0.02, 30, 32),   # not at once: PX4's estimate climbs back ...
    (1.0, 70, 78),    # ... through the 1 s filter: 1 - 0.7·e^-1 ≈ 74 %
    (2.0, 88, 93),
    (5.0, 99, 100),   # ... within a few seconds
    (6.0, 100, 100),
])
def test_after_a_disarm_the_pack_is_full_and_the_reading_climbs_back(after_s: float, min_pct: int,
                                                                    max_pct: int) -> None:
    state = _armed_for(70.0, 100.0, 0.0)
    assert bat.remaining_pct(state.reported_fraction) == 31  # 30 % simulated, the estimate 1 s behind
    state = bat.sih_full(0.3)  # from a settled reading of 30 %
    for _ in range(round(after_s / DT)):
        state = bat.sih_step(state, False, DT)
    if after_s > 0:
        assert state.fraction == 1.0  # the simulated pack is full at the first disarmed step
    assert min_pct <= bat.remaining_pct(state.reported_fraction) <= max_pct


@pytest.mark.parametrize(("fraction", "pct"), [
    (1.0, 100), (0.994, 99), (0.125, 13), (0.124, 12), (0.0, 0), (-0.1, 0), (1.2, 100),
])
def test_battery_remaining_is_whole_percent_rounded_half_up(fraction: float, pct: int) -> None:
    assert bat.remaining_pct(fraction) == pct


@pytest.mark.parametrize(("fraction", "cell_v"), [(1.0, 4.05), (0.5, 3.825), (0.0, 3.6)])
def test_sih_voltage_is_linear_between_empty_and_full_cells(fraction: float, cell_v: float) -> None:
    spec = bat.BatterySpec(cells=4)
    assert bat.sih_voltage_v(spec, fraction) == pytest.approx(4 * cell_v)
    pack = bat.sih_pack(spec, bat.sih_full(fraction))
    assert (pack.current_a, pack.consumed_wh, pack.consumed_mah, pack.charging) == (0.0, 0.0, 0.0, False)


# ---------------------------------------------------------------------------- in the autopilot


def _sih_core(**params: float) -> Any:
    return ready_core(battery_model="px4-sih", params=params)


def test_the_pack_drains_while_armed_on_the_ground_before_the_take_off() -> None:
    core = _sih_core(SIM_BAT_DRAIN=100.0, SIM_BAT_MIN_PCT=0.0, COM_DISARM_PRFLT=0.0)
    assert core.set_mode(Px4Mode.AUTO_LOITER) == 0 and core.arm() == 0
    t0 = core.time_s
    run_core(core, lambda c: c.time_s - t0 >= 20.0 - 1e-9, 30.0)
    s = core.snapshot()
    assert s.armed and s.landed and s.power_w == 0.0  # motors idle, still draining
    assert s.battery_soc == pytest.approx(0.8, abs=1e-6)
    assert s.battery_remaining_pct == 81  # the estimate, a second behind
    assert s.battery_consumed_wh == 0.0


def test_a_sortie_drains_by_time_and_the_pack_is_full_after_the_landing() -> None:
    core = _sih_core(SIM_BAT_DRAIN=200.0, SIM_BAT_MIN_PCT=0.0)
    core.store_items(mavlink.MAV_MISSION_TYPE_MISSION, tuple(square_mission(side_m=15.0)))
    assert core.set_mode(Px4Mode.AUTO_MISSION) == 0 and core.arm() == 0
    t0 = core.time_s
    lowest = 1.0
    while core.armed:
        core.step()
        lowest = min(lowest, core.battery_remaining())
        assert core.time_s - t0 < 200.0
    armed_s = core.time_s - t0
    assert 1.0 - lowest == pytest.approx(armed_s / 200.0, abs=0.01)
    run_core(core, lambda c: c.snapshot().battery_remaining_pct == 100, 10.0)
    assert core.snapshot().battery_soc == 1.0 and not core.battery.charging  # no charger needed


def test_the_warning_and_failsafe_act_on_the_reported_level() -> None:
    core = _sih_core(SIM_BAT_DRAIN=10.0, SIM_BAT_MIN_PCT=0.0)
    core.store_items(mavlink.MAV_MISSION_TYPE_MISSION, tuple(square_mission(side_m=200.0)))
    assert core.set_mode(Px4Mode.AUTO_MISSION) == 0 and core.arm() == 0
    run_core(core, lambda c: c.mode is Px4Mode.AUTO_RTL or c.mode is Px4Mode.AUTO_LAND, 20.0)
    assert core.battery_remaining() <= core.params["BAT_CRIT_THR"] + 1e-9


def test_set_battery_holds_only_while_armed() -> None:
    core = _sih_core()
    core.set_battery(0.4)
    assert core.snapshot().battery_remaining_pct == 40
    core.step()
    assert core.snapshot().battery_soc == 1.0  # disarmed: SIH's pack is full again


@pytest.mark.parametrize(("overrides", "message"), [
    (dict(battery_model="lead-acid"), "battery model must be one of"),
    (dict(battery_model="px4-sih", battery_start=0.5), "apply to the energy battery model only"),
    (dict(battery_model="px4-sih", drain_scale=1.5), "apply to the energy battery model only"),
    (dict(params={"SIM_BAT_DRAIN": 100.0}), "no parameter SIM_BAT_DRAIN with battery model energy"),
    (dict(battery_model="px4-sih", params={"SIM_BAT_DRAIN": math.nan}), "needs a finite number"),
])
def test_bad_battery_configs_are_refused(overrides: dict[str, Any], message: str) -> None:
    with pytest.raises(ScenarioError, match=message):
        VehicleConfig(**overrides)


# ---------------------------------------------------------------------------- on the wire


def _param_set(name: str, value: float) -> Any:
    return mavlink.MAVLink_param_set_message(1, 1, name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32)


@pytest.mark.parametrize(("battery_model", "counter_known"), [("energy", True), ("px4-sih", False)])
async def test_battery_status_sends_no_counter_with_px4_sih(start_vehicle: Any, listen: Any, battery_model: str,
                                                            counter_known: bool) -> None:
    lb = await start_vehicle(battery_model=battery_model)
    listener = await listen(lb.listener_port)
    status = await listener.wait_for(lambda m: m.get_type() == "BATTERY_STATUS", timeout_s=5)
    assert status.battery_remaining == 100
    if counter_known:
        assert status.energy_consumed >= 0 and status.current_consumed >= 0 and status.current_battery >= 0
    else:  # MAVLink's "unknown": PX4 SIH has no current sensor and no energy counter
        assert (status.energy_consumed, status.current_consumed, status.current_battery) == (-1, -1, -1)
        assert status.time_remaining == 0
        sys_status = await listener.wait_for(lambda m: m.get_type() == "SYS_STATUS", timeout_s=5)
        assert sys_status.current_battery == -1 and sys_status.battery_remaining == 100
    # PARAM_SET reaches the SIH battery's parameters only where the vehicle has them
    listener.send(_param_set("SIM_BAT_DRAIN", 321.0))
    listener.send(mavlink.MAVLink_param_request_read_message(1, 1, b"MIS_TAKEOFF_ALT", -1))
    await listener.wait_for(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "MIS_TAKEOFF_ALT", 5)
    echoed = [m for m in listener.of_type("PARAM_VALUE") if m.param_id == "SIM_BAT_DRAIN"]
    if counter_known:
        assert not echoed and "SIM_BAT_DRAIN" not in lb.vehicle.core.params  # PX4 stays silent
    else:
        assert echoed and echoed[0].param_value == 321.0
        assert lb.vehicle.core.params["SIM_BAT_DRAIN"] == 321.0
        assert echoed[0].param_count == len(lb.vehicle.core.param_specs)
