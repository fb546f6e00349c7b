"""A LiPo pack: energy bookkeeping, open-circuit voltage curve and sag under load.

Pure functions on a frozen `BatteryState`. Discharge removes exactly ``power_w · dt`` from the
stored energy, the quantity `yardcore.energy` integrates, so planned and flown energy agree; the
voltage only shapes what BATTERY_STATUS reports (terminal voltage and current).

* open-circuit cell voltage: a piecewise-linear LiPo curve over the state of charge;
* terminal voltage ``V = V_oc − I·R`` with ``P = V·I`` solved for the current;
* consumed energy and charge count since boot, and restart from zero once the dock charger
  has filled the pack (a fresh cycle, as a smart battery reports it).

PX4 SIH's pack (`SihBattery`, the vehicle's ``battery_model="px4-sih"``) is the other model: PX4
v1.15's ``battery_simulator`` ignores the energy spent. While armed its level falls linearly in
time from full to SIM_BAT_MIN_PCT over SIM_BAT_DRAIN seconds and stays there; whenever PX4 is
disarmed it is full. It has no current sensor, so PX4 reports no current and no energy
counter, only the level that its battery estimator reads from the simulated voltage, through
the estimator's filter, in whole percent. The flight executor meets exactly that on real PX4,
so a fast test against this model means what a PX4 SIH run would.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass, replace

# (state of charge, open-circuit cell voltage) for a LiPo cell at room temperature.
_CELL_OCV_CURVE: tuple[tuple[float, float], ...] = (
    (0.00, 3.27), (0.05, 3.61), (0.10, 3.69), (0.20, 3.73), (0.30, 3.77), (0.40, 3.79),
    (0.50, 3.82), (0.60, 3.87), (0.70, 3.92), (0.80, 3.98), (0.90, 4.06), (1.00, 4.20),
)


@dataclass(frozen=True)
class BatterySpec:
    capacity_wh: float = 77.0
    cells: int = 4
    internal_resistance_ohm: float = 0.025

    def __post_init__(self) -> None:
        if self.capacity_wh <= 0 or self.cells < 1 or self.internal_resistance_ohm < 0:
            raise ValueError("battery capacity, cell count and resistance must be positive")


@dataclass(frozen=True)
class BatteryState:
    energy_wh: float
    voltage_v: float
    current_a: float = 0.0
    consumed_wh: float = 0.0
    consumed_mah: float = 0.0
    charging: bool = False


def soc(spec: BatterySpec, state: BatteryState) -> float:
    """State of charge in [0, 1]."""
    return max(0.0, min(1.0, state.energy_wh / spec.capacity_wh))


def open_circuit_voltage_v(spec: BatterySpec, state_of_charge: float) -> float:
    """Pack voltage at rest for a state of charge in [0, 1]."""
    x = max(0.0, min(1.0, state_of_charge))
    socs = [p[0] for p in _CELL_OCV_CURVE]
    i = min(max(bisect_right(socs, x) - 1, 0), len(_CELL_OCV_CURVE) - 2)
    (x0, v0), (x1, v1) = _CELL_OCV_CURVE[i], _CELL_OCV_CURVE[i + 1]
    return spec.cells * (v0 + (v1 - v0) * (x - x0) / (x1 - x0))


def full(spec: BatterySpec, fraction: float = 1.0) -> BatteryState:
    """A pack at rest holding `fraction` of its capacity."""
    fraction = max(0.0, min(1.0, fraction))
    return BatteryState(energy_wh=spec.capacity_wh * fraction, voltage_v=open_circuit_voltage_v(spec, fraction))


def _load_current_a(v_oc: float, resistance_ohm: float, power_w: float) -> float:
    if resistance_ohm <= 0:
        return power_w / v_oc
    disc = v_oc * v_oc - 4.0 * resistance_ohm * power_w
    if disc <= 0:  # beyond the pack's maximum power: it collapses to half its voltage
        return v_oc / (2.0 * resistance_ohm)
    return (v_oc - math.sqrt(disc)) / (2.0 * resistance_ohm)


def discharge(spec: BatterySpec, state: BatteryState, power_w: float, dt_s: float) -> BatteryState:
    """The pack after delivering `power_w` for `dt_s` seconds."""
    energy_wh = max(0.0, state.energy_wh - power_w * dt_s / 3600.0)
    v_oc = open_circuit_voltage_v(spec, energy_wh / spec.capacity_wh)
    current = _load_current_a(v_oc, spec.internal_resistance_ohm, power_w)
    return BatteryState(
        energy_wh=energy_wh,
        voltage_v=v_oc - current * spec.internal_resistance_ohm,
        current_a=current,
        consumed_wh=state.consumed_wh + (state.energy_wh - energy_wh),
        consumed_mah=state.consumed_mah + current * dt_s / 3.6,
        charging=False,
    )


def charge(spec: BatterySpec, state: BatteryState, power_w: float, dt_s: float) -> BatteryState:
    """The pack after the dock charger pushed `power_w` into it for `dt_s` seconds."""
    if state.energy_wh >= spec.capacity_wh:
        return rest(spec, state)
    energy_wh = min(spec.capacity_wh, state.energy_wh + power_w * dt_s / 3600.0)
    v_oc = open_circuit_voltage_v(spec, energy_wh / spec.capacity_wh)
    current = power_w / v_oc
    if energy_wh >= spec.capacity_wh:  # a complete charge starts a new cycle
        return BatteryState(energy_wh=spec.capacity_wh, voltage_v=v_oc)
    return replace(state, energy_wh=energy_wh, voltage_v=v_oc + current * spec.internal_resistance_ohm,
                   current_a=-current, charging=True)


def rest(spec: BatterySpec, state: BatteryState) -> BatteryState:
    """The pack with no load (motors off, not on the charger)."""
    return replace(state, voltage_v=open_circuit_voltage_v(spec, soc(spec, state)), current_a=0.0, charging=False)


def set_level(spec: BatterySpec, state: BatteryState, fraction: float) -> BatteryState:
    """The same pack, at rest, set to `fraction` of its capacity (for tests and scenarios)."""
    return replace(full(spec, fraction), consumed_wh=state.consumed_wh, consumed_mah=state.consumed_mah)


# ---------------------------------------------------------------------------- PX4 SIH's pack

SIH_DRAIN_S = 60.0  # SIM_BAT_DRAIN's default: seconds armed from full to empty (were there no floor)
SIH_MIN_PCT = 50.0  # SIM_BAT_MIN_PCT's default: the level never falls below this, in percent
SIH_MIN_DRAIN_S = 1.0  # SIM_BAT_DRAIN's documented minimum; smaller values are taken as this
SIH_CELL_EMPTY_V = 3.6  # BAT1_V_EMPTY's default: the simulated cell voltage at level 0
SIH_CELL_FULL_V = 4.05  # BAT1_V_CHARGED's default: the simulated cell voltage at level 1
# PX4's Battery library low-passes the voltage it reads the level from (an AlphaFilter with a
# 1 s time constant); the reported level follows the simulated one through it. That is why
# `battery_remaining` climbs back over a few seconds after a disarm instead of jumping to 100.
SIH_FILTER_TAU_S = 1.0


@dataclass(frozen=True)
class SihBattery:
    """PX4 SIH's simulated pack: `fraction` is battery_simulator's level (0..1, the truth),
    `reported_fraction` what PX4's battery estimator makes of it (BATTERY_STATUS, failsafes)."""

    fraction: float = 1.0
    reported_fraction: float = 1.0


def sih_full(fraction: float = 1.0) -> SihBattery:
    """A SIH pack at `fraction`, the estimator settled on it (boot, or a test setting the level)."""
    fraction = max(0.0, min(1.0, fraction))
    return SihBattery(fraction, fraction)


def sih_step(state: SihBattery, armed: bool, dt_s: float, drain_s: float = SIH_DRAIN_S,
             min_pct: float = SIH_MIN_PCT, filter_tau_s: float = SIH_FILTER_TAU_S) -> SihBattery:
    """The SIH pack `dt_s` seconds later: armed, the level falls by ``dt_s / drain_s`` (SIM_BAT_DRAIN)
    down to `min_pct` percent (SIM_BAT_MIN_PCT); disarmed, it is full at once. The reported level
    follows through a first-order filter with time constant `filter_tau_s` (PX4's AlphaFilter
    form, ``alpha = dt / (tau + dt)``)."""
    floor = max(0.0, min(1.0, min_pct / 100.0))
    if armed:
        level = state.fraction - dt_s / max(drain_s, SIH_MIN_DRAIN_S)
    else:
        level = 1.0
    level = max(level, floor)
    alpha = dt_s / (filter_tau_s + dt_s) if filter_tau_s > 0 else 1.0
    reported = state.reported_fraction + alpha * (level - state.reported_fraction)
    return SihBattery(level, reported)


def sih_voltage_v(spec: BatterySpec, fraction: float) -> float:
    """The pack voltage SIH simulates at `fraction`: linear between the empty and full cell voltage."""
    x = max(0.0, min(1.0, fraction))
    return spec.cells * (SIH_CELL_EMPTY_V + x * (SIH_CELL_FULL_V - SIH_CELL_EMPTY_V))


def sih_pack(spec: BatterySpec, state: SihBattery) -> BatteryState:
    """The SIH pack as a `BatteryState`, for what reads one: the energy of its true level, the
    voltage of the reported one (PX4 sends its filtered voltage), and no current and no
    consumption counters, which SIH does not simulate."""
    return BatteryState(energy_wh=spec.capacity_wh * state.fraction,
                        voltage_v=sih_voltage_v(spec, state.reported_fraction))


def remaining_pct(fraction: float) -> int:
    """BATTERY_STATUS/SYS_STATUS ``battery_remaining``: whole percent, rounded half up as PX4's
    ``roundf`` does (Python's `round` would send 98.5 % as 98)."""
    return int(math.floor(100.0 * max(0.0, min(1.0, fraction)) + 0.5))
