"""The simulated PX4: commander (arming, modes, failsafes) and navigator (missions, RTL, land).

No sockets, no clocks: `Autopilot.step()` advances simulated time by one fixed physics step,
and commands are plain method calls returning a MAV_RESULT. On the MAVLink side `commands`
and `mission_protocol` turn messages into these calls, `messages` turns `snapshot()` and the
events of `drain_events()` into messages, and `server` carries them over the links.
Everything random comes from one `random.Random(seed)`, drawn once per step, so a run is a
function of the seed and of the step at which each command arrives.
"""

from __future__ import annotations

import enum
import math
import random
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Literal

from pymavlink.dialects.v20 import common as mavlink

from sitl.vehicle import battery as bat
from sitl.vehicle.physics import (
    Kinematics,
    Limits,
    Setpoint,
    Wind,
    airspeed_m_s,
    rest,
    step,
    stopping_point,
)
from sitl.vehicle.px4 import (
    PARAMS,
    MissionItem,
    ParamSpec,
    Px4Mode,
    feasibility_error,
)
from yardcore.energy import G_M_S2, EnergyModel, power_w
from yardcore.geodesy import latlon_to_offset, offset_to_latlon

DOCK_RADIUS_M = 2.0
GPS_NOISE_CORRELATION_S = 20.0
FORCE_MAGIC = 21196.0  # PX4's "force" value for param2 of ARM_DISARM
LEVEL_DEADBAND_M_S = 0.1
ARMING_PREVENTING_MODES = frozenset({Px4Mode.AUTO_RTL, Px4Mode.AUTO_LAND})
# PX4's mode requirements: these need manual control (RC or joystick), which the simulator has not.
MANUAL_MODES = frozenset({Px4Mode.MANUAL, Px4Mode.ALTCTL, Px4Mode.POSCTL})

# How the pack is simulated: "energy" drains the energy model's power (and charges at the dock),
# "px4-sih" is PX4 SIH's battery simulator (`battery.sih_step`), which ignores the energy spent.
BatteryModel = Literal["energy", "px4-sih"]
BATTERY_MODELS: tuple[str, ...] = ("energy", "px4-sih")
# PX4 SIH's battery simulator parameters (floats on PX4, too); the vehicle has them only with
# battery_model "px4-sih", where they mean what they mean on PX4.
SIH_PARAMS: dict[str, ParamSpec] = {
    "SIM_BAT_DRAIN": ParamSpec(bat.SIH_DRAIN_S),
    "SIM_BAT_MIN_PCT": ParamSpec(bat.SIH_MIN_PCT),
}


def param_specs(battery_model: str) -> dict[str, ParamSpec]:
    """The parameters a vehicle with this battery model has: PX4's (`px4.PARAMS`), plus
    `SIH_PARAMS` for "px4-sih"."""
    return {**PARAMS, **SIH_PARAMS} if battery_model == "px4-sih" else dict(PARAMS)

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
DENIED = mavlink.MAV_RESULT_DENIED
TEMPORARILY_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED


class LandedState(enum.IntEnum):
    ON_GROUND = mavlink.MAV_LANDED_STATE_ON_GROUND
    IN_AIR = mavlink.MAV_LANDED_STATE_IN_AIR
    TAKEOFF = mavlink.MAV_LANDED_STATE_TAKEOFF
    LANDING = mavlink.MAV_LANDED_STATE_LANDING


class BatteryWarning(enum.IntEnum):
    NONE = 0
    LOW = 1
    CRITICAL = 2
    EMERGENCY = 3


class MissionState(enum.IntEnum):
    """MISSION_CURRENT.mission_state (MAVLink MISSION_STATE)."""

    NO_MISSION = 1
    NOT_STARTED = 2
    ACTIVE = 3
    PAUSED = 4
    COMPLETE = 5


@dataclass(frozen=True)
class ItemReached:
    seq: int


@dataclass(frozen=True)
class MissionCurrentChanged:
    seq: int


@dataclass(frozen=True)
class StatusText:
    severity: int
    text: str


@dataclass(frozen=True)
class CameraTriggered:
    seq: int
    time_s: float


@dataclass(frozen=True)
class HomeSet:
    pass


Event = ItemReached | MissionCurrentChanged | StatusText | CameraTriggered | HomeSet


@dataclass(frozen=True)
class CoreConfig:
    home_lat_deg: float
    home_lon_deg: float
    home_alt_m: float
    energy: EnergyModel = field(default_factory=EnergyModel)
    battery: bat.BatterySpec = field(default_factory=bat.BatterySpec)
    battery_start: float = 1.0
    drain_scale: float = 1.0
    charge_w: float = 200.0
    wind: Wind = field(default_factory=Wind)
    gps_noise_m: float = 0.0
    seed: int = 0
    warmup_s: float = 3.0
    dt_s: float = 0.02
    battery_model: BatteryModel = "energy"
    params: Mapping[str, float] = field(default_factory=dict)  # parameter values at boot


@dataclass(frozen=True)
class VehicleState:
    """Immutable snapshot of the simulated vehicle, and all the state `messages` builds the
    telemetry from. Positions are what GLOBAL_POSITION_INT reports (truth plus GPS noise);
    `east_m`/`north_m`/`up_m` are the truth around the origin."""

    sim_time_s: float
    lat_deg: float
    lon_deg: float
    alt_m: float
    relative_alt_m: float
    east_m: float
    north_m: float
    up_m: float
    v_east_m_s: float
    v_north_m_s: float
    v_up_m_s: float
    ground_speed_m_s: float
    heading_deg: float
    yaw_rate_deg_s: float
    roll_deg: float
    pitch_deg: float
    airspeed_m_s: float  # horizontal, relative to the air mass (VFR_HUD)
    armed: bool
    mode: Px4Mode
    landed: bool
    landed_state: LandedState
    home_set: bool
    home: tuple[float, float, float] | None  # lat_deg, lon_deg, alt_m AMSL once set (HOME_POSITION)
    ready: bool
    battery_soc: float
    battery_energy_wh: float
    battery_voltage_v: float
    battery_current_a: float
    battery_consumed_wh: float
    battery_consumed_mah: float
    battery_warning: BatteryWarning
    charging: bool
    power_w: float
    battery_remaining_pct: int  # what BATTERY_STATUS reports (PX4's estimate with "px4-sih")
    mission_seq: int
    mission_count: int
    mission_finished: bool
    mission_started: bool
    mission_state: MissionState

    @property
    def lat(self) -> float:
        return self.lat_deg

    @property
    def lon(self) -> float:
        return self.lon_deg


class _Phase(enum.Enum):
    IDLE = "idle"
    TAKEOFF = "takeoff"
    GOTO = "goto"
    HOLD = "hold"
    CLIMB = "climb"
    RETURN = "return"
    APPROACH = "approach"
    DESCEND = "descend"
    DONE = "done"


class Autopilot:
    """PX4's behaviour at the level a MAVSDK client can observe it. Not thread-safe."""

    def __init__(self, cfg: CoreConfig) -> None:
        if cfg.battery_model not in BATTERY_MODELS:
            raise ValueError(f"battery model must be one of {', '.join(BATTERY_MODELS)}, got {cfg.battery_model!r}")
        self.cfg = cfg
        self.param_specs = param_specs(cfg.battery_model)
        self.params: dict[str, float] = {name: spec.default for name, spec in self.param_specs.items()}
        self.params["BAT_N_CELLS"] = cfg.battery.cells
        self.params["MPC_Z_V_AUTO_UP"] = cfg.energy.climb_rate_m_s
        self.params["MPC_Z_V_AUTO_DN"] = cfg.energy.descent_rate_m_s
        unknown = sorted(set(cfg.params) - set(self.param_specs))
        if unknown:
            raise ValueError(f"no such parameter with battery model {cfg.battery_model!r}: {', '.join(unknown)}")
        self.params.update({name: float(value) for name, value in cfg.params.items()})
        self.time_s = 0.0
        self.kin = Kinematics()
        # With "px4-sih", `sih` is the simulated pack and `battery` only its BatteryState view.
        self.sih: bat.SihBattery | None = bat.sih_full() if cfg.battery_model == "px4-sih" else None
        self.battery = bat.full(cfg.battery, cfg.battery_start) if self.sih is None \
            else bat.sih_pack(cfg.battery, self.sih)
        self.power_w = 0.0
        self.armed = False
        self.mode = Px4Mode.AUTO_LOITER  # PX4 boots in Hold (UserModeIntention's default)
        self._mode_after_disarm = Px4Mode.AUTO_LOITER
        self.landed = True
        self.ready = False
        self.home: tuple[float, float, float] | None = None  # lat, lon, alt AMSL
        self._home_local = (0.0, 0.0)
        self.missions: dict[int, tuple[MissionItem, ...]] = {
            mavlink.MAV_MISSION_TYPE_MISSION: (), mavlink.MAV_MISSION_TYPE_FENCE: (),
            mavlink.MAV_MISSION_TYPE_RALLY: (),
        }
        self.mission_current = 0
        self.mission_finished = False
        self.mission_started = False
        self.cruise_m_s = self.params["MPC_XY_CRUISE"]
        self.cam_trigger_distance_m = 0.0
        self.camera_triggers = 0
        self.battery_warning = BatteryWarning.NONE
        self._phase = _Phase.IDLE
        self._target = (0.0, 0.0, 0.0)  # east, north, up of the current phase
        self._hold_until_s = 0.0
        self._armed_at_s = 0.0
        self._touchdown_at_s: float | None = None
        self._took_off = False
        self._cam_travel_m = 0.0
        self._rng = random.Random(cfg.seed)
        self._gps_error = (0.0, 0.0, 0.0)
        self._events: list[Event] = []

    # ------------------------------------------------------------------ observation

    @property
    def mission(self) -> tuple[MissionItem, ...]:
        return self.missions[mavlink.MAV_MISSION_TYPE_MISSION]

    def drain_events(self) -> list[Event]:
        events, self._events = self._events, []
        return events

    def landed_state(self) -> LandedState:
        if self.landed:
            return LandedState.ON_GROUND
        if self._phase is _Phase.DESCEND:
            return LandedState.LANDING
        if self._phase is _Phase.TAKEOFF:
            return LandedState.TAKEOFF
        return LandedState.IN_AIR

    def mission_state(self) -> MissionState:
        if not self.mission:
            return MissionState.NO_MISSION
        if self.mission_finished:
            return MissionState.COMPLETE
        if not self.mission_started:
            return MissionState.NOT_STARTED
        return MissionState.ACTIVE if self.mode is Px4Mode.AUTO_MISSION else MissionState.PAUSED

    def reported_position(self) -> tuple[float, float, float]:
        """(lat_deg, lon_deg, alt_m AMSL) as the estimator reports it: truth plus GPS noise."""
        err_e, err_n, err_u = self._gps_error
        lat, lon = offset_to_latlon(self.cfg.home_lat_deg, self.cfg.home_lon_deg, self.kin.east_m + err_e,
                                    self.kin.north_m + err_n)
        return lat, lon, self.cfg.home_alt_m + self.kin.up_m + err_u

    def home_alt_m(self) -> float:
        return self.home[2] if self.home else self.cfg.home_alt_m

    def battery_remaining(self) -> float:
        """The state of charge (0..1) the autopilot reports and acts on (warnings, failsafes):
        the pack's own in the energy model; with "px4-sih", PX4's filtered estimate, which lags
        the simulated level by about a second."""
        return bat.soc(self.cfg.battery, self.battery) if self.sih is None else self.sih.reported_fraction

    def snapshot(self) -> VehicleState:
        lat, lon, alt = self.reported_position()
        b = self.battery
        return VehicleState(
            sim_time_s=self.time_s, lat_deg=lat, lon_deg=lon, alt_m=alt, relative_alt_m=alt - self.home_alt_m(),
            east_m=self.kin.east_m, north_m=self.kin.north_m, up_m=self.kin.up_m,
            v_east_m_s=self.kin.v_east_m_s, v_north_m_s=self.kin.v_north_m_s, v_up_m_s=self.kin.v_up_m_s,
            ground_speed_m_s=self.kin.ground_speed_m_s, heading_deg=self.kin.heading_deg,
            yaw_rate_deg_s=self.kin.yaw_rate_deg_s, roll_deg=self.kin.roll_deg, pitch_deg=self.kin.pitch_deg,
            airspeed_m_s=airspeed_m_s(self.kin, self.cfg.wind),
            armed=self.armed, mode=self.mode, landed=self.landed, landed_state=self.landed_state(),
            home_set=self.home is not None, home=self.home, ready=self.ready,
            battery_soc=bat.soc(self.cfg.battery, b), battery_energy_wh=b.energy_wh, battery_voltage_v=b.voltage_v,
            battery_current_a=b.current_a, battery_consumed_wh=b.consumed_wh, battery_consumed_mah=b.consumed_mah,
            battery_warning=self.battery_warning, charging=b.charging, power_w=self.power_w,
            battery_remaining_pct=bat.remaining_pct(self.battery_remaining()),
            mission_seq=self.mission_current, mission_count=len(self.mission),
            mission_finished=self.mission_finished, mission_started=self.mission_started,
            mission_state=self.mission_state(),
        )

    # ------------------------------------------------------------------ commands

    def arm(self, force: bool = False) -> int:
        if self.armed:
            return ACCEPTED
        if not force:
            reason = self._arming_denial()
            if reason:
                self._say(mavlink.MAV_SEVERITY_CRITICAL, f"Arming denied: {reason}")
                return TEMPORARILY_REJECTED
        self.armed = True
        self._armed_at_s = self.time_s
        self._touchdown_at_s = None
        self._took_off = False
        self._say(mavlink.MAV_SEVERITY_INFO, "Armed by external command")
        if self.landed:
            self._enter_mode(self.mode)
        return ACCEPTED

    def disarm(self, force: bool = False) -> int:
        if not self.armed:
            return ACCEPTED
        if not self.landed and not force:
            self._say(mavlink.MAV_SEVERITY_CRITICAL, "Disarming denied: not landed")
            return TEMPORARILY_REJECTED
        self._disarm("Disarmed by external command")
        return ACCEPTED

    def set_mode(self, mode: Px4Mode) -> int:
        reason = self._mode_denial(mode)
        if reason:
            self._say(mavlink.MAV_SEVERITY_CRITICAL, reason)
            return DENIED
        if mode is Px4Mode.AUTO_MISSION and self.mission_finished:  # PX4 restarts a finished mission
            self._restart_mission()
        self._enter_mode(mode)
        self._remember_user_mode(mode)
        return ACCEPTED

    def takeoff(self, alt_amsl_m: float | None = None) -> int:
        reason = self._mode_denial(Px4Mode.AUTO_TAKEOFF)
        if reason:
            self._say(mavlink.MAV_SEVERITY_CRITICAL, reason)
            return DENIED
        if alt_amsl_m is None or not math.isfinite(alt_amsl_m):
            up = self.params["MIS_TAKEOFF_ALT"]
        else:
            up = alt_amsl_m - self.cfg.home_alt_m
        self._enter_mode(Px4Mode.AUTO_TAKEOFF, takeoff_up_m=max(up, 1.0))
        return ACCEPTED

    def reposition(self, lat_deg: float, lon_deg: float, alt_amsl_m: float) -> int:
        """DO_REPOSITION: hold at a new point (MAVSDK's goto_location)."""
        if self.landed or not self.ready:
            return DENIED
        east, north = latlon_to_offset(self.cfg.home_lat_deg, self.cfg.home_lon_deg, lat_deg, lon_deg)
        up = self.kin.up_m if not math.isfinite(alt_amsl_m) else max(alt_amsl_m - self.cfg.home_alt_m, 1.0)
        self._enter_mode(Px4Mode.AUTO_LOITER)
        self._target = (east, north, up)
        self._phase = _Phase.GOTO
        return ACCEPTED

    def set_speed(self, speed_m_s: float) -> int:
        if not math.isfinite(speed_m_s) or speed_m_s <= 0:
            return DENIED
        self.cruise_m_s = min(speed_m_s, self.params["MPC_XY_VEL_MAX"])
        return ACCEPTED

    def set_home(self, lat_deg: float, lon_deg: float, alt_amsl_m: float) -> int:
        if not self.ready:
            return TEMPORARILY_REJECTED
        self.home = (lat_deg, lon_deg, alt_amsl_m)
        self._home_local = latlon_to_offset(self.cfg.home_lat_deg, self.cfg.home_lon_deg, lat_deg, lon_deg)
        self._events.append(HomeSet())
        return ACCEPTED

    def set_home_here(self) -> int:
        lat, lon, alt = self.reported_position()
        return self.set_home(lat, lon, alt)

    def set_param(self, name: str, value: float) -> None:
        self.params[name] = value

    def set_battery(self, fraction: float) -> None:
        """Set the level at once. With "px4-sih" it holds only while armed: as on PX4, a disarmed
        SIH pack is full again at the next step."""
        if self.sih is not None:
            self.sih = bat.sih_full(fraction)
            self.battery = bat.sih_pack(self.cfg.battery, self.sih)
        else:
            self.battery = bat.set_level(self.cfg.battery, self.battery, fraction)
        self._update_battery_warning()

    # ------------------------------------------------------------------ missions

    def store_items(self, mission_type: int, items: tuple[MissionItem, ...]) -> None:
        """Replace the stored plan of one type after a complete, accepted upload."""
        self.missions[mission_type] = items
        if mission_type != mavlink.MAV_MISSION_TYPE_MISSION:
            return
        self.mission_current = 0
        self.mission_finished = False
        self.mission_started = False
        if self.mode is Px4Mode.AUTO_MISSION and not self.landed:
            if items:
                self.mission_started = True
                self._begin_item()
            else:
                self._enter_mode(Px4Mode.AUTO_LOITER)
        self._events.append(MissionCurrentChanged(0))

    def clear_items(self, mission_type: int) -> None:
        types = tuple(self.missions) if mission_type == mavlink.MAV_MISSION_TYPE_ALL else (mission_type,)
        for t in types:
            self.store_items(t, ())

    def set_current_item(self, seq: int) -> bool:
        if not 0 <= seq < len(self.mission):
            return False
        self.mission_current = seq
        self.mission_finished = False
        if self.mode is Px4Mode.AUTO_MISSION and not self.landed:
            self._begin_item()
        self._events.append(MissionCurrentChanged(seq))
        return True

    # ------------------------------------------------------------------ time

    def step(self) -> None:
        """Advance simulated time by one physics step."""
        dt = self.cfg.dt_s
        self.time_s += dt
        self._update_gps_error(dt)
        if not self.ready and self.time_s >= self.cfg.warmup_s:
            self._finish_warmup()
        if self.armed:
            self._fly(dt)
        else:
            self._idle(dt)
        if self.sih is not None:  # armed time, not energy, drains PX4 SIH's pack
            self.sih = bat.sih_step(self.sih, self.armed, dt, self.params["SIM_BAT_DRAIN"],
                                    self.params["SIM_BAT_MIN_PCT"])
            self.battery = bat.sih_pack(self.cfg.battery, self.sih)
        self._update_battery_warning()

    def _fly(self, dt: float) -> None:
        sp = self._navigate()
        if sp is None:  # armed on the ground, nothing to do
            self.kin = rest(self.kin)
            self.power_w = 0.0
            self.battery = bat.rest(self.cfg.battery, self.battery)
            self._auto_disarm_on_ground()
            return
        before = self.kin
        self.kin = step(self.kin, sp, self._limits(landing=sp.land), self.cfg.wind, dt)
        if self.landed and self.kin.up_m > 0.0:
            self.landed = False
            self._took_off = True
            self._touchdown_at_s = None
        airspeed = airspeed_m_s(self.kin, self.cfg.wind)
        # The model's descent term is a step at w = 0; altitude-hold corrections of a few cm/s
        # are level flight, as the planner counts them.
        climb = self.kin.v_up_m_s if abs(self.kin.v_up_m_s) >= LEVEL_DEADBAND_M_S else 0.0
        self.power_w = power_w(self.cfg.energy, airspeed, climb) * self.cfg.drain_scale
        if self.sih is None:
            self.battery = bat.discharge(self.cfg.battery, self.battery, self.power_w, dt)
        self._count_camera_triggers(math.hypot(self.kin.east_m - before.east_m, self.kin.north_m - before.north_m))
        if sp.land and self.kin.up_m <= 0.0 and not self.landed:
            self._touch_down()
        self._battery_failsafe()

    def _idle(self, dt: float) -> None:
        self.power_w = 0.0
        if self.kin.up_m > 0.0:  # motors cut in the air: it falls
            self.kin = replace(self.kin, v_up_m_s=self.kin.v_up_m_s - G_M_S2 * dt,
                               up_m=max(0.0, self.kin.up_m + self.kin.v_up_m_s * dt))
            if self.kin.up_m <= 0.0:
                self.kin = rest(self.kin)
                self.landed = True
            return
        self.kin = rest(self.kin)
        self.landed = True
        east, north = self._home_local
        from_dock_m = math.hypot(self.kin.east_m - east, self.kin.north_m - north)
        at_dock = self.home is not None and from_dock_m <= DOCK_RADIUS_M
        if at_dock and self.cfg.charge_w > 0 and self.sih is None:  # SIH's pack needs no charger
            was_charging = self.battery.charging
            self.battery = bat.charge(self.cfg.battery, self.battery, self.cfg.charge_w, dt)
            if was_charging and not self.battery.charging:
                self._say(mavlink.MAV_SEVERITY_INFO, "Battery fully charged")
        else:
            self.battery = bat.rest(self.cfg.battery, self.battery)

    # ------------------------------------------------------------------ commander internals

    def _limits(self, landing: bool = False) -> Limits:
        p = self.params
        descent, climb = p["MPC_Z_V_AUTO_DN"], p["MPC_Z_V_AUTO_UP"]
        if landing and self.kin.up_m <= p["MPC_LAND_ALT1"]:
            # As PX4: the last MPC_LAND_ALT1 metres of a landing go at MPC_LAND_SPEED.
            descent = min(descent, p["MPC_LAND_SPEED"])
        if self._phase is _Phase.TAKEOFF:  # as PX4: a take-off climbs at MPC_TKO_SPEED
            climb = min(climb, p["MPC_TKO_SPEED"])
        return Limits(max_speed_m_s=p["MPC_XY_VEL_MAX"], accel_m_s2=p["MPC_ACC_HOR"],
                      climb_rate_m_s=climb, descent_rate_m_s=descent,
                      yaw_rate_deg_s=p["MPC_YAWRAUTO_MAX"])

    def _finish_warmup(self) -> None:
        self.ready = True
        lat, lon, alt = self.reported_position()
        self.home = (lat, lon, alt)
        self._home_local = (self.kin.east_m, self.kin.north_m)
        self._events.append(HomeSet())
        self._say(mavlink.MAV_SEVERITY_INFO, "home set")
        self._say(mavlink.MAV_SEVERITY_INFO, "Ready for takeoff!")

    def _arming_denial(self) -> str | None:
        if not self.ready:
            return "system not ready (estimator warming up)"
        if self.home is None:
            return "home position not set"
        if self.battery_warning >= BatteryWarning.CRITICAL:
            return "battery critically low"
        if self.mode in ARMING_PREVENTING_MODES:
            return f"{self.mode.label} does not allow arming"
        if self.mode in MANUAL_MODES:
            return f"{self.mode.label} needs manual control input, none is connected"
        if self.mode is Px4Mode.AUTO_MISSION:
            lat, lon, _ = self.reported_position()
            error = feasibility_error(self.mission, lat, lon, self.params)
            if error:
                return error
        return None

    def _mode_denial(self, mode: Px4Mode) -> str | None:
        if mode in MANUAL_MODES and self.armed:
            return f"Switching to {mode.label} is currently not available: no manual control input"
        needs_position = mode not in (Px4Mode.MANUAL, Px4Mode.ALTCTL)
        if needs_position and not self.ready:
            return f"Switching to {mode.label} is currently not available: no global position"
        if mode in (Px4Mode.AUTO_MISSION, Px4Mode.AUTO_TAKEOFF) and not self.landed \
                and self.battery_warning >= BatteryWarning.CRITICAL:
            return f"Switching to {mode.label} is currently not available: battery failsafe"
        if mode is Px4Mode.AUTO_MISSION:
            lat, lon, _ = self.reported_position()
            error = feasibility_error(self.mission, lat, lon, self.params) if self.landed else (
                None if self.mission else "No valid mission available")
            if error:
                return f"Switching to Mission is currently not available: {error}"
        if mode is Px4Mode.AUTO_RTL and self.home is None:
            return "Switching to Return is currently not available: no home position"
        return None

    def _remember_user_mode(self, mode: Px4Mode) -> None:
        """PX4 returns to the last user mode that allows arming once it disarms."""
        if mode not in ARMING_PREVENTING_MODES and mode is not Px4Mode.AUTO_TAKEOFF:
            self._mode_after_disarm = mode

    def _disarm(self, text: str) -> None:
        self.armed = False
        self._phase = _Phase.IDLE
        self.mode = self._mode_after_disarm
        self._say(mavlink.MAV_SEVERITY_INFO, text)

    def _auto_disarm_on_ground(self) -> None:
        if self._touchdown_at_s is not None:
            if self.time_s - self._touchdown_at_s >= self.params["COM_DISARM_LAND"]:
                self._disarm("Disarmed by landing")
        elif self.time_s - self._armed_at_s >= self.params["COM_DISARM_PRFLT"] > 0:
            self._disarm("Disarmed by auto preflight disarming")

    def _touch_down(self) -> None:
        self.landed = True
        self._touchdown_at_s = self.time_s
        self.kin = rest(self.kin)
        self._phase = _Phase.IDLE
        self._say(mavlink.MAV_SEVERITY_INFO, "Landing detected")
        if self.mode is Px4Mode.AUTO_MISSION and self._current_item_is(mavlink.MAV_CMD_NAV_LAND):
            self._reach_item()

    def _update_battery_warning(self) -> None:
        level = self.battery_remaining()
        p = self.params
        if level <= p["BAT_EMERGEN_THR"]:
            warning = BatteryWarning.EMERGENCY
        elif level <= p["BAT_CRIT_THR"]:
            warning = BatteryWarning.CRITICAL
        elif level <= p["BAT_LOW_THR"]:
            warning = BatteryWarning.LOW
        else:
            warning = BatteryWarning.NONE
        if warning > self.battery_warning:
            texts = {BatteryWarning.LOW: "Low battery level!", BatteryWarning.CRITICAL: "Critical battery level!",
                     BatteryWarning.EMERGENCY: "Emergency battery level!"}
            self._say(mavlink.MAV_SEVERITY_WARNING if warning is BatteryWarning.LOW
                      else mavlink.MAV_SEVERITY_CRITICAL, texts[warning])
        self.battery_warning = warning

    def _battery_failsafe(self) -> None:
        action = int(self.params["COM_LOW_BAT_ACT"])
        if self.landed or action not in (2, 3):
            return
        if self.battery_warning is BatteryWarning.EMERGENCY or (
                action == 2 and self.battery_warning is BatteryWarning.CRITICAL):
            if self.mode is not Px4Mode.AUTO_LAND:
                self._say(mavlink.MAV_SEVERITY_CRITICAL, "Failsafe activated: battery, landing")
                self._enter_mode(Px4Mode.AUTO_LAND)
        elif self.battery_warning is BatteryWarning.CRITICAL and self.mode not in (
                Px4Mode.AUTO_RTL, Px4Mode.AUTO_LAND):
            self._say(mavlink.MAV_SEVERITY_CRITICAL, "Failsafe activated: battery, returning to launch")
            self._enter_mode(Px4Mode.AUTO_RTL)

    def _update_gps_error(self, dt: float) -> None:
        sigma = self.cfg.gps_noise_m
        gauss = (self._rng.gauss(0.0, 1.0), self._rng.gauss(0.0, 1.0), self._rng.gauss(0.0, 1.0))
        if sigma <= 0:
            return
        a = 1.0 - dt / GPS_NOISE_CORRELATION_S
        b = sigma * math.sqrt(2.0 * dt / GPS_NOISE_CORRELATION_S)
        e, n, u = self._gps_error
        self._gps_error = (a * e + b * gauss[0], a * n + b * gauss[1], a * u + 1.5 * b * gauss[2])

    def _say(self, severity: int, text: str) -> None:
        self._events.append(StatusText(severity, text))

    # ------------------------------------------------------------------ navigator

    def _enter_mode(self, mode: Px4Mode, takeoff_up_m: float | None = None) -> None:
        self.mode = mode
        east, north = stopping_point(self.kin, self._limits())
        up = self.kin.up_m
        if mode is Px4Mode.AUTO_TAKEOFF:
            self._phase, self._target = _Phase.TAKEOFF, (self.kin.east_m, self.kin.north_m,
                                                         takeoff_up_m or self.params["MIS_TAKEOFF_ALT"])
        elif mode is Px4Mode.AUTO_MISSION:
            if self.mission:
                self.mission_started = True
            if self.landed:
                self._phase = _Phase.IDLE  # the takeoff starts once armed (in _navigate)
            else:
                self._begin_item()
        elif mode is Px4Mode.AUTO_RTL:
            self.cruise_m_s = self.params["MPC_XY_CRUISE"]
            self._phase = _Phase.IDLE if self.landed else _Phase.CLIMB
            self._target = (east, north, max(up, self.params["RTL_RETURN_ALT"]))
        elif mode is Px4Mode.AUTO_LAND:
            self._phase = _Phase.IDLE if self.landed else _Phase.DESCEND
            self._target = (east, north, 0.0)
        else:  # hold (and the manual modes, only ever entered disarmed)
            self._phase = _Phase.IDLE if self.landed else _Phase.HOLD
            self._target = (east, north, up)

    def _navigate(self) -> Setpoint | None:
        """The setpoint for this step, advancing the current mode's phases."""
        if self.landed and self.armed and self._phase is _Phase.IDLE and self.mode is Px4Mode.AUTO_MISSION \
                and self.mission and not self.mission_finished and self._touchdown_at_s is None:
            self._start_mission_takeoff()
        if self._phase is _Phase.IDLE:
            return None
        if self.mode is Px4Mode.AUTO_MISSION:
            self._advance_mission()
        elif self.mode is Px4Mode.AUTO_RTL:
            self._advance_rtl()
        elif self.mode is Px4Mode.AUTO_TAKEOFF and self._phase is _Phase.TAKEOFF and self._altitude_reached():
            self._enter_mode(Px4Mode.AUTO_LOITER)
            self._remember_user_mode(Px4Mode.AUTO_LOITER)
            self._say(mavlink.MAV_SEVERITY_INFO, "Takeoff finished, holding")
        elif self.mode is Px4Mode.AUTO_LOITER and self._phase is _Phase.GOTO and self._position_reached(
                self.params["NAV_ACC_RAD"]):
            self._phase = _Phase.HOLD
        if self._phase in (_Phase.IDLE, _Phase.DONE) and self.landed:
            return None
        return self._setpoint()

    def _setpoint(self) -> Setpoint:
        east, north, up = self._target
        if self._phase is _Phase.DESCEND:
            return Setpoint(east, north, 0.0, self.cruise_m_s, land=True)
        if self._phase in (_Phase.TAKEOFF, _Phase.CLIMB):
            return Setpoint(east, north, up, self.cruise_m_s)
        speed = self.params["MPC_XY_CRUISE"] if self.mode is Px4Mode.AUTO_RTL else self.cruise_m_s
        pass_speed = self._pass_speed_m_s() if self._phase is _Phase.GOTO and self.mode is Px4Mode.AUTO_MISSION \
            else 0.0
        return Setpoint(east, north, up, speed, pass_speed_m_s=pass_speed)

    def _altitude_reached(self) -> bool:
        return abs(self.kin.up_m - self._target[2]) <= self.params["NAV_MC_ALT_RAD"]

    def _position_reached(self, radius_m: float) -> bool:
        east, north, _ = self._target
        return math.hypot(self.kin.east_m - east, self.kin.north_m - north) <= radius_m and self._altitude_reached()

    def _advance_rtl(self) -> None:
        if self._phase is _Phase.CLIMB and self._altitude_reached():
            east, north = self._home_local
            self._phase, self._target = _Phase.RETURN, (east, north, self._target[2])
        elif self._phase is _Phase.RETURN and self._position_reached(self.params["NAV_ACC_RAD"]) \
                and self.kin.ground_speed_m_s < 0.5:
            east, north = self._home_local
            self._phase, self._target = _Phase.DESCEND, (east, north, 0.0)

    # ------------------------------------------------------------------ mission execution

    def _restart_mission(self) -> None:
        self.mission_current = 0
        self.mission_finished = False
        self.cruise_m_s = self.params["MPC_XY_CRUISE"]
        self.cam_trigger_distance_m = 0.0
        self._events.append(MissionCurrentChanged(0))

    def _current_item(self) -> MissionItem | None:
        mission = self.mission
        return mission[self.mission_current] if 0 <= self.mission_current < len(mission) else None

    def _current_item_is(self, command: int) -> bool:
        item = self._current_item()
        return item is not None and item.command == command

    def _item_target(self, item: MissionItem) -> tuple[float, float, float]:
        if item.has_position:
            east, north = latlon_to_offset(self.cfg.home_lat_deg, self.cfg.home_lon_deg, item.lat_deg, item.lon_deg)
        else:
            east, north = self._target[0], self._target[1]
        if item.relative_alt:
            up = item.z + self.home_alt_m() - self.cfg.home_alt_m
        else:
            up = item.z - self.cfg.home_alt_m
        return east, north, max(up, 0.5)

    def _start_mission_takeoff(self) -> None:
        """PX4 takes off to the first item's altitude (at least MIS_TAKEOFF_ALT) from the ground."""
        if self.mission_current == 0:
            self.cruise_m_s = self.params["MPC_XY_CRUISE"]
        item = self._current_item()
        alt = self.params["MIS_TAKEOFF_ALT"]
        self._target = (self.kin.east_m, self.kin.north_m, 0.0)
        for candidate in self.mission[self.mission_current:]:
            if candidate.command in (mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_TAKEOFF):
                alt = max(alt, self._item_target(candidate)[2])
                break
        self._phase = _Phase.TAKEOFF
        self._target = (self.kin.east_m, self.kin.north_m, alt)
        if item is not None and item.command != mavlink.MAV_CMD_NAV_TAKEOFF:
            self._say(mavlink.MAV_SEVERITY_INFO, f"Takeoff to {alt:.1f} meters above home")

    def _begin_item(self) -> None:
        """Set up the current item; non-navigation items complete at once."""
        for _ in range(len(self.mission) + 1):
            item = self._current_item()
            if item is None:
                self._finish_mission()
                return
            cmd = item.command
            if cmd == mavlink.MAV_CMD_DO_CHANGE_SPEED:
                if item.param2 > 0:
                    self.cruise_m_s = min(item.param2, self.params["MPC_XY_VEL_MAX"])
                self._reach_item(advance_only=True)
            elif cmd == mavlink.MAV_CMD_DO_SET_CAM_TRIGG_DIST:
                self.cam_trigger_distance_m = max(item.param1, 0.0)
                self._cam_travel_m = 0.0
                if item.param3 > 0 and self.cam_trigger_distance_m > 0:
                    self._trigger_camera()
                self._reach_item(advance_only=True)
            elif cmd == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:  # PX4 hands over to its RTL mode
                self._enter_mode(Px4Mode.AUTO_RTL)
                self._reach_item(advance_only=True)
                return
            elif cmd == mavlink.MAV_CMD_NAV_LAND:  # fly over the landing point, then descend
                if item.has_position:
                    east, north, _ = self._item_target(item)
                else:
                    east, north = stopping_point(self.kin, self._limits())
                self._target = (east, north, self.kin.up_m)
                self._phase = _Phase.APPROACH
                return
            else:  # NAV_WAYPOINT, or NAV_TAKEOFF once airborne
                self._target = self._item_target(item)
                self._phase = _Phase.GOTO
                return

    def _advance_mission(self) -> None:
        item = self._current_item()
        if self._phase is _Phase.TAKEOFF:
            if self._altitude_reached():
                if item is not None and item.command == mavlink.MAV_CMD_NAV_TAKEOFF:
                    self._reach_item(advance_only=True)
                self._begin_item()
            return
        if item is None or self._phase is _Phase.DONE:
            return
        if self._phase is _Phase.GOTO:
            radius = item.param2 if item.command == mavlink.MAV_CMD_NAV_WAYPOINT and item.param2 > 0 \
                else self.params["NAV_ACC_RAD"]
            if item.command == mavlink.MAV_CMD_NAV_TAKEOFF and not item.has_position:
                reached = self._altitude_reached()
            else:
                reached = self._position_reached(radius)
            if reached:
                hold_s = item.param1 if item.command == mavlink.MAV_CMD_NAV_WAYPOINT else 0.0
                if hold_s > 0:
                    self._phase, self._hold_until_s = _Phase.HOLD, self.time_s + hold_s
                else:
                    self._reach_item()
        elif self._phase is _Phase.HOLD and self.time_s >= self._hold_until_s:
            self._reach_item()
        elif self._phase is _Phase.APPROACH and self._position_reached(self.params["NAV_ACC_RAD"]) \
                and self.kin.ground_speed_m_s < 0.5:
            self._phase = _Phase.DESCEND

    def _reach_item(self, advance_only: bool = False) -> None:
        """Report the current item reached and move to the next one."""
        self._events.append(ItemReached(self.mission_current))
        if self.mission_current + 1 >= len(self.mission):
            self._finish_mission()
            return
        self.mission_current += 1
        self._events.append(MissionCurrentChanged(self.mission_current))
        if not advance_only:
            self._begin_item()

    def _finish_mission(self) -> None:
        if self.mission_finished:
            return
        self.mission_finished = True
        loiter = not self.landed and self.mode is Px4Mode.AUTO_MISSION
        self._say(mavlink.MAV_SEVERITY_INFO, "Mission finished, loitering" if loiter else "Mission finished")
        if loiter:
            east, north = stopping_point(self.kin, self._limits())
            self._phase, self._target = _Phase.DONE, (east, north, self.kin.up_m)
        elif self.landed:
            self._phase = _Phase.DONE

    def _pass_speed_m_s(self) -> float:
        """Fly-through speed at the current waypoint: full speed straight on, 0 at right angles."""
        mission = self.mission
        item = self._current_item()
        if item is None or item.command != mavlink.MAV_CMD_NAV_WAYPOINT or item.param1 > 0:
            return 0.0
        nxt = next((c for c in mission[self.mission_current + 1:] if c.command in
                    (mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH)),
                   None)
        if nxt is None or nxt.command != mavlink.MAV_CMD_NAV_WAYPOINT or not nxt.has_position:
            return 0.0
        east, north, _ = self._target
        ne, nn, _ = self._item_target(nxt)
        in_e, in_n = east - self.kin.east_m, north - self.kin.north_m
        out_e, out_n = ne - east, nn - north
        norm = math.hypot(in_e, in_n) * math.hypot(out_e, out_n)
        if norm < 1e-9:
            return 0.0
        cos_turn = (in_e * out_e + in_n * out_n) / norm
        return self.cruise_m_s * max(0.0, cos_turn)

    def _count_camera_triggers(self, moved_m: float) -> None:
        if self.cam_trigger_distance_m <= 0 or self.mode is not Px4Mode.AUTO_MISSION or self.landed:
            return
        self._cam_travel_m += moved_m
        while self._cam_travel_m >= self.cam_trigger_distance_m:
            self._cam_travel_m -= self.cam_trigger_distance_m
            self._trigger_camera()

    def _trigger_camera(self) -> None:
        self.camera_triggers += 1
        self._events.append(CameraTriggered(self.camera_triggers, self.time_s))
