"""A LiPo pack: energy bookkeeping, open-circuit voltage curve and sag under load.

Pure functions on a frozen `BatteryState`. Discharge removes exactly ``power_w · dt`` from the
stored energy, the quantity `planner.energy` integrates, so planned and flown energy agree; the
voltage only shapes what BATTERY_STATUS reports (terminal voltage and current).

* open-circuit cell voltage: a piecewise-linear LiPo curve over the state of charge;
* terminal voltage ``V = V_oc − I·R`` with ``P = V·I`` solved for the current;
* consumed energy and charge count since boot, and restart from zero once the dock charger
  has filled the pack (a fresh cycle, as a smart battery reports it).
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
