"""Point-mass multirotor kinematics in a local East-North-Up frame around home.

Pure functions on frozen values, advanced with a fixed step so a run is reproducible:

* horizontal: the velocity is steered toward a target position with a bounded acceleration;
  the commanded speed is the cruise speed, reduced so the vehicle can still reach the target's
  *pass speed* (0 for a stop, > 0 to fly through a waypoint) by braking at ``accel_m_s2``;
* vertical: independent, limited by the climb and descent rates and a vertical acceleration;
* heading turns toward the track (or a commanded yaw) at a bounded yaw rate;
* roll and pitch are the tilt that produces the horizontal acceleration plus the tilt that
  balances drag in the relative wind, so ATTITUDE looks like a real multirotor's.

Wind does not push the vehicle off track (PX4's position controller compensates for it); it
changes the *airspeed*, which is what the energy model's drag term depends on.

Positions are metres east and north of home; the vehicle turns them into WGS84 with
`yardcore.geodesy`, the geodesy every package shares.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from yardcore.energy import G_M_S2

_DRAG_TILT_PER_M2_S2 = 0.0035  # tan(tilt) per (m/s)²: ~5° of lean at 12 m/s of airspeed
_SPEED_FOR_TRACK_HEADING_M_S = 1.0
_POSITION_GAIN_PER_S = 1.0  # final approach: commanded speed = gain · distance


@dataclass(frozen=True)
class Limits:
    """Kinematic limits, PX4 multicopter defaults (MPC_ACC_HOR, MPC_Z_V_AUTO_UP/DN, ...)."""

    max_speed_m_s: float = 12.0
    accel_m_s2: float = 3.0
    climb_rate_m_s: float = 3.0
    descent_rate_m_s: float = 1.5
    vertical_accel_m_s2: float = 3.0
    yaw_rate_deg_s: float = 45.0


@dataclass(frozen=True)
class Setpoint:
    """Where the position controller goes next, in metres from home (ENU, up from the ground).

    `pass_speed_m_s` is the speed still allowed when arriving at the target (fly-through).
    `land` makes the vertical axis descend at the descent rate until touchdown.
    `heading_deg` None means: face along the track.
    """

    east_m: float
    north_m: float
    up_m: float
    speed_m_s: float
    pass_speed_m_s: float = 0.0
    land: bool = False
    heading_deg: float | None = None


@dataclass(frozen=True)
class Kinematics:
    """Truth state of the point mass. `up_m` is height above the (flat) ground at home."""

    east_m: float = 0.0
    north_m: float = 0.0
    up_m: float = 0.0
    v_east_m_s: float = 0.0
    v_north_m_s: float = 0.0
    v_up_m_s: float = 0.0
    heading_deg: float = 0.0
    roll_deg: float = 0.0
    pitch_deg: float = 0.0
    yaw_rate_deg_s: float = 0.0

    @property
    def ground_speed_m_s(self) -> float:
        return math.hypot(self.v_east_m_s, self.v_north_m_s)

    @property
    def on_ground(self) -> bool:
        return self.up_m <= 0.0


@dataclass(frozen=True)
class Wind:
    """Constant wind. `from_deg` is the direction it blows from (meteorological convention)."""

    speed_m_s: float = 0.0
    from_deg: float = 0.0

    @property
    def east_m_s(self) -> float:
        return -self.speed_m_s * math.sin(math.radians(self.from_deg))

    @property
    def north_m_s(self) -> float:
        return -self.speed_m_s * math.cos(math.radians(self.from_deg))


def airspeed_m_s(kin: Kinematics, wind: Wind) -> float:
    """Horizontal speed relative to the air mass."""
    return math.hypot(kin.v_east_m_s - wind.east_m_s, kin.v_north_m_s - wind.north_m_s)


def stopping_point(kin: Kinematics, limits: Limits) -> tuple[float, float]:
    """(east_m, north_m) where the vehicle comes to rest braking at the acceleration limit."""
    speed = kin.ground_speed_m_s
    if speed < 1e-6:
        return kin.east_m, kin.north_m
    brake_m = speed * speed / (2.0 * limits.accel_m_s2)
    return kin.east_m + kin.v_east_m_s / speed * brake_m, kin.north_m + kin.v_north_m_s / speed * brake_m


def _approach_speed_m_s(distance_m: float, cruise_m_s: float, pass_m_s: float, accel_m_s2: float) -> float:
    """Speed that still allows braking to `pass_m_s` over `distance_m`."""
    braking = math.sqrt(pass_m_s * pass_m_s + 2.0 * accel_m_s2 * distance_m)
    if pass_m_s <= 0.0:
        braking = min(braking, _POSITION_GAIN_PER_S * distance_m)
    return min(cruise_m_s, braking)


def _limit_vector(dx: float, dy: float, max_norm: float) -> tuple[float, float]:
    norm = math.hypot(dx, dy)
    if norm <= max_norm or norm < 1e-12:
        return dx, dy
    return dx * max_norm / norm, dy * max_norm / norm


def _wrap_deg(angle_deg: float) -> float:
    return (angle_deg + 180.0) % 360.0 - 180.0


def _vertical_velocity_m_s(kin: Kinematics, sp: Setpoint, limits: Limits) -> float:
    if sp.land:
        return -limits.descent_rate_m_s
    dz = sp.up_m - kin.up_m
    speed = min(math.sqrt(2.0 * limits.vertical_accel_m_s2 * abs(dz)), _POSITION_GAIN_PER_S * 2.0 * abs(dz))
    rate = limits.climb_rate_m_s if dz > 0 else limits.descent_rate_m_s
    return math.copysign(min(speed, rate), dz)


def step(kin: Kinematics, sp: Setpoint, limits: Limits, wind: Wind, dt_s: float) -> Kinematics:
    """Advance the point mass by `dt_s` toward `sp`. The ground (up = 0) stops the descent."""
    de, dn = sp.east_m - kin.east_m, sp.north_m - kin.north_m
    distance = math.hypot(de, dn)
    cruise = min(max(sp.speed_m_s, 0.0), limits.max_speed_m_s)
    if distance > 1e-9:
        speed = _approach_speed_m_s(distance, cruise, min(sp.pass_speed_m_s, cruise), limits.accel_m_s2)
        want_e, want_n = de / distance * speed, dn / distance * speed
    else:
        want_e = want_n = 0.0
    acc_e, acc_n = _limit_vector(
        (want_e - kin.v_east_m_s) / dt_s, (want_n - kin.v_north_m_s) / dt_s, limits.accel_m_s2
    )
    ve, vn = kin.v_east_m_s + acc_e * dt_s, kin.v_north_m_s + acc_n * dt_s

    want_up = _vertical_velocity_m_s(kin, sp, limits)
    acc_up = max(-limits.vertical_accel_m_s2, min(limits.vertical_accel_m_s2, (want_up - kin.v_up_m_s) / dt_s))
    vu = kin.v_up_m_s + acc_up * dt_s
    up = kin.up_m + vu * dt_s
    if up <= 0.0:
        up, vu = 0.0, max(vu, 0.0)

    heading = _next_heading_deg(kin, sp, ve, vn, limits, dt_s)
    roll, pitch = _tilt_deg(heading, acc_e, acc_n, ve - wind.east_m_s, vn - wind.north_m_s, up > 0.0)
    return Kinematics(
        east_m=kin.east_m + ve * dt_s,
        north_m=kin.north_m + vn * dt_s,
        up_m=up,
        v_east_m_s=ve,
        v_north_m_s=vn,
        v_up_m_s=vu,
        heading_deg=heading,
        roll_deg=roll,
        pitch_deg=pitch,
        yaw_rate_deg_s=_wrap_deg(heading - kin.heading_deg) / dt_s,
    )


def rest(kin: Kinematics) -> Kinematics:
    """The same pose at rest on the ground (motors off)."""
    return replace(kin, up_m=0.0, v_east_m_s=0.0, v_north_m_s=0.0, v_up_m_s=0.0, roll_deg=0.0, pitch_deg=0.0,
                   yaw_rate_deg_s=0.0)


def _next_heading_deg(kin: Kinematics, sp: Setpoint, ve: float, vn: float, limits: Limits, dt_s: float) -> float:
    if sp.heading_deg is not None:
        target = sp.heading_deg
    elif math.hypot(ve, vn) >= _SPEED_FOR_TRACK_HEADING_M_S:
        target = math.degrees(math.atan2(ve, vn))
    else:
        return kin.heading_deg
    turn = _wrap_deg(target - kin.heading_deg)
    max_turn = limits.yaw_rate_deg_s * dt_s
    return (kin.heading_deg + max(-max_turn, min(max_turn, turn))) % 360.0


def _tilt_deg(heading_deg: float, acc_e: float, acc_n: float, air_e: float, air_n: float, airborne: bool
              ) -> tuple[float, float]:
    if not airborne:
        return 0.0, 0.0
    airspeed = math.hypot(air_e, air_n)
    # Lean into the relative wind to balance drag, plus the lean that accelerates the mass.
    tilt_e = acc_e / G_M_S2 + _DRAG_TILT_PER_M2_S2 * air_e * airspeed
    tilt_n = acc_n / G_M_S2 + _DRAG_TILT_PER_M2_S2 * air_n * airspeed
    h = math.radians(heading_deg)
    forward = tilt_e * math.sin(h) + tilt_n * math.cos(h)
    right = tilt_e * math.cos(h) - tilt_n * math.sin(h)
    return math.degrees(math.atan(right)), -math.degrees(math.atan(forward))
