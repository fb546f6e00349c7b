"""The multirotor energy model shared by the planner's estimate and the simulator's battery.

Electrical power drawn by the vehicle, in watts::

    P(v, w) = hover_w + drag_w_s2_m2 · v²  + (mass_kg · g · w / climb_efficiency  if w > 0)
                                           − (descent_recovery · hover_w             if w < 0)

where v is the horizontal ground speed (m/s) and w the climb rate (m/s, up positive).

* ``hover_w`` — power to hold position; the dominant term for a quadcopter.
* ``drag_w_s2_m2 · v²`` — the speed term: parasitic drag grows with airspeed faster than the
  induced power falls at these low (≤ 15 m/s) speeds, so one quadratic term fits well.
* climb — the potential energy m·g·Δh delivered at ``climb_efficiency`` (props + ESCs + motors).
* descent — a gentle descent needs slightly less power than hover; no energy is regained.

The defaults describe a ~1 kg 4K inspection quadcopter on a 77 Wh pack: 125 W at 5 m/s, so a
full pack lasts about 37 minutes, in line with such airframes' published 40–45 min maxima.

Every function here is pure. The planner integrates it over legs in closed form; the
simulator integrates it step by step; both give the same energy for the same path.
"""

from __future__ import annotations

from dataclasses import dataclass

G_M_S2 = 9.80665


@dataclass(frozen=True)
class EnergyModel:
    hover_w: float = 110.0
    drag_w_s2_m2: float = 0.6
    mass_kg: float = 1.0
    climb_efficiency: float = 0.5
    descent_recovery: float = 0.1
    climb_rate_m_s: float = 3.0
    descent_rate_m_s: float = 1.5

    def __post_init__(self) -> None:
        if self.hover_w <= 0 or self.mass_kg <= 0:
            raise ValueError("hover_w and mass_kg must be positive")
        if not 0 < self.climb_efficiency <= 1:
            raise ValueError("climb_efficiency must lie in (0, 1]")
        if self.climb_rate_m_s <= 0 or self.descent_rate_m_s <= 0:
            raise ValueError("climb and descent rates must be positive")


def power_w(model: EnergyModel, speed_m_s: float, climb_m_s: float = 0.0) -> float:
    """Electrical power in watts at horizontal speed `speed_m_s` and climb rate `climb_m_s`."""
    p = model.hover_w + model.drag_w_s2_m2 * speed_m_s * speed_m_s
    if climb_m_s > 0:
        p += model.mass_kg * G_M_S2 * climb_m_s / model.climb_efficiency
    elif climb_m_s < 0:
        p -= model.descent_recovery * model.hover_w
    return p


def vertical_duration_s(model: EnergyModel, climb_m: float) -> float:
    """Time for a purely vertical leg of `climb_m` metres (up positive) at the model's rates."""
    if climb_m >= 0:
        return climb_m / model.climb_rate_m_s
    return -climb_m / model.descent_rate_m_s


def vertical_energy_wh(model: EnergyModel, climb_m: float) -> float:
    """Energy in Wh for a purely vertical leg of `climb_m` metres (up positive)."""
    if climb_m == 0:
        return 0.0
    rate = model.climb_rate_m_s if climb_m > 0 else -model.descent_rate_m_s
    return power_w(model, 0.0, rate) * vertical_duration_s(model, climb_m) / 3600.0


def horizontal_energy_wh(model: EnergyModel, length_m: float, speed_m_s: float) -> float:
    """Energy in Wh to fly `length_m` metres level at a constant `speed_m_s`."""
    if length_m <= 0:
        return 0.0
    if speed_m_s <= 0:
        raise ValueError("speed_m_s must be positive")
    return power_w(model, speed_m_s) * (length_m / speed_m_s) / 3600.0


def hover_energy_wh(model: EnergyModel, duration_s: float) -> float:
    """Energy in Wh to hover for `duration_s` seconds."""
    return power_w(model, 0.0) * max(duration_s, 0.0) / 3600.0
