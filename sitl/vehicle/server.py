"""`SimVehicle`: the simulated autopilot on its MAVLink links, run on an asyncio loop.

The clock loop advances `Autopilot` in fixed physics steps until simulated time reaches
``speed_factor × wall time``, then sends the telemetry that fell due and the events the steps
produced. Telemetry rates are set in simulated time (PX4's stream rates), then capped in wall
time (`VehicleConfig.telemetry_max_hz`) so a high speed factor does not flood the sockets.
Commands, parameters and the mission protocol are answered as soon as a datagram arrives,
between two physics steps.
"""

from __future__ import annotations

import asyncio
import contextlib
import csv
import json
import logging
import math
import os
import zlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from pymavlink.dialects.v20 import common as mavlink

from planner.energy import EnergyModel
from sitl.errors import ScenarioError, SimulationError
from sitl.vehicle import battery as bat
from sitl.vehicle.autopilot import (
    ACCEPTED, BATTERY_MODELS, DENIED, FORCE_MAGIC, UNSUPPORTED, Autopilot, BatteryModel, BatteryWarning,
    CameraTriggered, CoreConfig, HomeSet, ItemReached, MissionCurrentChanged, StatusText, VehicleState, param_specs,
)
from sitl.vehicle.link import MavlinkLink, parse_out_url
from sitl.vehicle.mission_protocol import MissionProtocol, Peer
from sitl.vehicle.physics import Wind, airspeed_m_s
from sitl.vehicle.px4 import PARAMS, Px4Mode, decode_param_value, encode_param_value

log = logging.getLogger("sitl.vehicle")

DEFAULT_OUTS = ("udpout://127.0.0.1:14540", "udpout://127.0.0.1:14550")
PX4_HOME = (47.397742, 8.545594, 488.0)  # PX4 SITL's default home (PX4_HOME_LAT/LON/ALT)
COMPONENT_ID = mavlink.MAV_COMP_ID_AUTOPILOT1
CATCH_UP_WALL_S = 0.25  # after a stall longer than this, simulated time slips instead of jumping
PX4_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | mavlink.FIRMWARE_VERSION_TYPE_OFFICIAL
CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
)
_SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mavlink.MAV_SYS_STATUS_AHRS
    | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY | mavlink.MAV_SYS_STATUS_PREARM_CHECK
)
_STATUS_SEVERITY_LOG = {mavlink.MAV_SEVERITY_CRITICAL: logging.WARNING, mavlink.MAV_SEVERITY_WARNING: logging.WARNING}


@dataclass(frozen=True)
class VehicleConfig:
    """Everything that defines a simulated vehicle run. Times are simulated seconds."""

    home_lat: float = PX4_HOME[0]
    home_lon: float = PX4_HOME[1]
    home_alt_m: float = PX4_HOME[2]
    speed_factor: float = 1.0
    battery_wh: float = 77.0
    battery_start: float = 1.0
    battery_cells: int = 4
    drain_scale: float = 1.0
    charge_w: float = 200.0
    wind_m_s: float = 0.0
    wind_from_deg: float = 0.0
    gps_noise_m: float = 0.0
    seed: int = 0
    warmup_s: float = 3.0
    outs: tuple[str, ...] = DEFAULT_OUTS
    energy: EnergyModel = field(default_factory=EnergyModel)
    log_track: str | os.PathLike[str] | None = None
    physics_dt_s: float = 0.02
    telemetry_max_hz: float = 50.0
    system_id: int = 1
    # "energy": the pack drains the energy model's power and charges at the dock; "px4-sih": PX4
    # SIH's battery simulator (linear in armed time, full when disarmed, no energy counter).
    battery_model: BatteryModel = "energy"
    # Parameter values at boot, by PX4 name (e.g. SIM_BAT_DRAIN with "px4-sih").
    params: Mapping[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        checks = [
            (-90 <= self.home_lat <= 90 and -180 <= self.home_lon <= 180, "home must be a valid latitude,longitude"),
            (0 < self.speed_factor <= 1000, "speed factor must lie in (0, 1000]"),
            (self.battery_wh > 0, "battery capacity must be positive"),
            (0 <= self.battery_start <= 1, "battery start level must lie in [0, 1]"),
            (self.battery_cells >= 1, "battery cell count must be at least 1"),
            (self.drain_scale > 0, "drain scale must be positive"),
            (self.charge_w >= 0, "charge power must not be negative"),
            (self.wind_m_s >= 0 and self.gps_noise_m >= 0, "wind and GPS noise must not be negative"),
            (self.warmup_s >= 0, "warm-up time must not be negative"),
            (0 < self.physics_dt_s <= 0.1, "physics step must lie in (0, 0.1] s"),
            (self.telemetry_max_hz > 0, "telemetry rate cap must be positive"),
            (1 <= self.system_id <= 255, "system id must lie in 1..255"),
            (len(self.outs) >= 1, "at least one --out link is needed"),
            (self.battery_model in BATTERY_MODELS, f"battery model must be one of {', '.join(BATTERY_MODELS)}"),
            # SIH's pack is full whenever disarmed and ignores the power: its knobs are SIM_BAT_*.
            (self.battery_model == "energy" or (self.battery_start == 1.0 and self.drain_scale == 1.0),
             "battery start level and drain scale apply to the energy battery model only; "
             "with px4-sih set SIM_BAT_DRAIN and SIM_BAT_MIN_PCT"),
        ]
        for ok, message in checks:
            if not ok:
                raise ScenarioError(message)
        known = param_specs(self.battery_model)
        for name, value in self.params.items():
            if name not in known:
                raise ScenarioError(f"no parameter {name} with battery model {self.battery_model}")
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                raise ScenarioError(f"parameter {name} needs a finite number, got {value!r}")
        for url in self.outs:
            parse_out_url(url)

    def core(self) -> CoreConfig:
        return CoreConfig(
            home_lat_deg=self.home_lat, home_lon_deg=self.home_lon, home_alt_m=self.home_alt_m,
            energy=self.energy, battery=bat.BatterySpec(capacity_wh=self.battery_wh, cells=self.battery_cells),
            battery_start=self.battery_start, drain_scale=self.drain_scale, charge_w=self.charge_w,
            wind=Wind(self.wind_m_s, self.wind_from_deg), gps_noise_m=self.gps_noise_m, seed=self.seed,
            warmup_s=self.warmup_s, dt_s=self.physics_dt_s, battery_model=self.battery_model,
            params=dict(self.params),
        )


@dataclass(frozen=True)
class TrackPoint:
    """One simulated GLOBAL_POSITION_INT sample, at the stream's simulated rate."""

    time_s: float
    lat_deg: float
    lon_deg: float
    alt_m: float
    relative_alt_m: float
    heading_deg: float
    mode: str
    armed: bool
    mission_seq: int


@dataclass
class _Stream:
    name: str
    msg_id: int
    default_hz: float
    wall_cap_hz: float
    build: Callable[[], Any | None]
    interval_s: float = 0.0  # simulated; <= 0 disables
    next_sim_s: float = 0.0
    last_wall_s: float = -1e9


class SimVehicle:
    """A simulated PX4 multirotor on MAVLink. Use as ``async with SimVehicle(cfg) as vehicle``."""

    def __init__(self, config: VehicleConfig) -> None:
        self.config = config
        self.core = Autopilot(config.core())
        self._links = [MavlinkLink(i, parse_out_url(url), config.system_id, COMPONENT_ID, self._on_message)
                       for i, url in enumerate(config.outs)]
        self._missions = MissionProtocol(self.core, on_stored=self._on_plan_stored)
        self._streams = self._make_streams()
        self._track: list[TrackPoint] = []
        self._track_interval_s = 0.1
        self._next_track_s = 0.0
        self._track_file: Any = None
        self._track_writer: Any = None
        self._link_down_until: tuple[Literal["sim", "wall"], float] | None = None
        self._stop = asyncio.Event()
        self._ticked = asyncio.Event()
        self._task: asyncio.Task[None] | None = None
        self._last_logged: tuple[Any, ...] | None = None
        self._wall0 = 0.0
        self._sim0 = 0.0
        self._lag_warned = False
        self._statustext_id = 0
        self._loop: asyncio.AbstractEventLoop | None = None

    # ------------------------------------------------------------------ public API

    @property
    def sim_time_s(self) -> float:
        return self.core.time_s

    @property
    def state(self) -> VehicleState:
        return self.core.snapshot()

    @property
    def track(self) -> tuple[TrackPoint, ...]:
        return tuple(self._track)

    @property
    def link_up(self) -> bool:
        return self._link_down_until is None

    @property
    def local_ports(self) -> tuple[int, ...]:
        return tuple(link.local_port for link in self._links)

    def suspend_link(self, duration_s: float, clock: Literal["sim", "wall"] = "sim") -> None:
        """Drop every message in and out on all links for `duration_s` (simulated seconds by default)."""
        if duration_s <= 0:
            return
        now = self.core.time_s if clock == "sim" else self._wall_now()
        self._link_down_until = (clock, now + duration_s)
        for link in self._links:
            link.enabled = False
        self._log_state_change()

    def resume_link(self) -> None:
        self._link_down_until = None
        for link in self._links:
            link.enabled = True
        self._log_state_change()

    def set_battery(self, fraction: float) -> None:
        """Set the pack's state of charge (0..1) at once, e.g. to provoke a failsafe in a test."""
        if not 0.0 <= fraction <= 1.0:
            raise ValueError("battery fraction must lie in [0, 1]")
        self.core.set_battery(fraction)

    async def wait_until(self, predicate: Callable[[VehicleState], bool], timeout_s: float) -> VehicleState:
        """The first state (checked after every clock tick) satisfying `predicate`; TimeoutError after
        `timeout_s` wall-clock seconds."""
        async with asyncio.timeout(timeout_s):
            while True:
                state = self.state
                if predicate(state):
                    return state
                self._ticked.clear()
                await self._ticked.wait()

    async def wait_sim_time(self, sim_s: float, timeout_s: float) -> VehicleState:
        target = self.core.time_s + sim_s
        return await self.wait_until(lambda s: s.sim_time_s >= target, timeout_s)

    async def __aenter__(self) -> SimVehicle:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()

    async def start(self) -> None:
        self._loop = asyncio.get_running_loop()
        try:
            for link in self._links:
                await link.open()
            self._open_track_log()
        except BaseException:
            self._close()
            raise
        self._wall0, self._sim0 = self._wall_now(), self.core.time_s
        self._stop.clear()
        self._task = asyncio.create_task(self._run(), name="sim-vehicle")
        log.info("vehicle up: system %d, links %s, speed factor %g", self.config.system_id,
                 ", ".join(link.target.url for link in self._links), self.config.speed_factor)

    async def stop(self) -> None:
        self._stop.set()
        task, self._task = self._task, None
        try:
            if task is not None:
                async with asyncio.timeout(5.0):
                    await task
        except* Exception as group:
            raise SimulationError(f"vehicle loop failed: {group.exceptions[0]!r}") from group
        finally:
            self._close()
            log.info("vehicle stopped at t=%.1fs", self.core.time_s)

    async def run_until(self, stop: asyncio.Event) -> None:
        """Serve until `stop` is set (the CLI's SIGINT/SIGTERM), or the clock loop fails."""
        async with self:
            waiter = asyncio.create_task(stop.wait())
            try:
                await asyncio.wait({waiter, self._task}, return_when=asyncio.FIRST_COMPLETED)
            finally:
                waiter.cancel()

    # ------------------------------------------------------------------ clock loop

    def _wall_now(self) -> float:
        loop = self._loop or asyncio.get_running_loop()
        return loop.time()

    async def _run(self) -> None:
        dt = self.config.physics_dt_s
        factor = self.config.speed_factor
        tick_s = max(0.002, min(0.01, dt / factor))
        max_steps = max(10, int(CATCH_UP_WALL_S * factor / dt))
        async with asyncio.TaskGroup() as tg:
            tg.create_task(self._flush_track_periodically())
            while not self._stop.is_set():
                now = self._wall_now()
                target = self._sim0 + (now - self._wall0) * factor
                steps = 0
                while self.core.time_s + dt <= target + 1e-9 and steps < max_steps:
                    self.core.step()
                    self._record_track()
                    steps += 1
                if steps == max_steps and self.core.time_s + dt <= target:
                    self._rebase_clock(now)
                self._after_tick(now)
                with contextlib.suppress(TimeoutError):
                    async with asyncio.timeout(tick_s):
                        await self._stop.wait()

    def _rebase_clock(self, now: float) -> None:
        if not self._lag_warned:
            log.warning("simulation cannot keep up with speed factor %g; simulated time runs slower",
                        self.config.speed_factor)
            self._lag_warned = True
        self._wall0, self._sim0 = now, self.core.time_s

    def _after_tick(self, now: float) -> None:
        self._expire_link_suspension(now)
        self._publish_events()
        self._send_streams(now)
        for peer, msg in self._missions.poll(now):
            self._send(msg, peer.link)
        self._log_state_change()
        self._ticked.set()

    def _expire_link_suspension(self, now: float) -> None:
        if self._link_down_until is None:
            return
        clock, until = self._link_down_until
        if (self.core.time_s if clock == "sim" else now) >= until:
            self.resume_link()

    async def _flush_track_periodically(self) -> None:
        while not self._stop.is_set():
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(1.0):
                    await self._stop.wait()
            if self._track_file is not None:
                self._track_file.flush()

    # ------------------------------------------------------------------ track log

    def _open_track_log(self) -> None:
        path = self.config.log_track
        if path is None:
            return
        path = Path(path)
        try:
            self._track_file = path.open("w", newline="", encoding="utf-8")
        except OSError as exc:
            raise ScenarioError(f"cannot write track log {path}: {exc.strerror}") from exc
        if path.suffix.lower() == ".csv":
            self._track_writer = csv.writer(self._track_file)
            self._track_writer.writerow(TrackPoint.__dataclass_fields__.keys())

    def _record_track(self) -> None:
        core = self.core
        if not core.ready or core.time_s + 1e-9 < self._next_track_s:
            return
        self._next_track_s = core.time_s + self._track_interval_s
        lat, lon, alt = core.reported_position()
        point = TrackPoint(round(core.time_s, 3), lat, lon, alt, alt - core.home_alt_m(), core.kin.heading_deg,
                           core.mode.label, core.armed, core.mission_current)
        self._track.append(point)
        if self._track_file is None:
            return
        row = (point.time_s, f"{point.lat_deg:.8f}", f"{point.lon_deg:.8f}", round(point.alt_m, 3),
               round(point.relative_alt_m, 3), round(point.heading_deg, 2), point.mode, int(point.armed),
               point.mission_seq)
        if self._track_writer is not None:
            self._track_writer.writerow(row)
        else:
            self._track_file.write(json.dumps(dict(zip(TrackPoint.__dataclass_fields__, row))) + "\n")

    def _close(self) -> None:
        for link in self._links:
            link.close()
        if self._track_file is not None:
            self._track_file.close()
            self._track_file = None

    # ------------------------------------------------------------------ state-change log

    def _log_state_change(self) -> None:
        c = self.core
        key = (c.armed, c.mode, c.landed_state(), c.ready, c.mission_current, len(c.mission),
               c.mission_state(), c.battery_warning, c.battery.charging, self.link_up)
        if key == self._last_logged:
            return
        self._last_logged = key
        log.info("t=%.1fs %s %s %s seq=%d/%d mission=%s battery=%.1f%%%s%s%s%s", c.time_s,
                 "ARMED" if c.armed else "disarmed", c.mode.label, c.landed_state().name, c.mission_current,
                 len(c.mission), c.mission_state().name, 100 * c.battery_remaining(),
                 "" if c.battery_warning is BatteryWarning.NONE else f" {c.battery_warning.name}",
                 " charging" if c.battery.charging else "", "" if c.ready else " warming-up",
                 "" if self.link_up else " LINK-DOWN")

    # ------------------------------------------------------------------ sending

    def _send(self, msg: Any, link: int | None = None) -> None:
        for candidate in self._links:
            if link is None or candidate.index == link:
                candidate.send(msg)

    def _publish_events(self) -> None:
        for event in self.core.drain_events():
            if isinstance(event, ItemReached):
                self._send(mavlink.MAVLink_mission_item_reached_message(event.seq))
            elif isinstance(event, MissionCurrentChanged):
                self._send(self._mission_current())
            elif isinstance(event, StatusText):
                log.log(_STATUS_SEVERITY_LOG.get(event.severity, logging.INFO), "px4: %s", event.text)
                for msg in self._statustext(event.severity, event.text):
                    self._send(msg)
            elif isinstance(event, CameraTriggered):
                self._send(mavlink.MAVLink_camera_trigger_message(int(event.time_s * 1e6), event.seq))
            elif isinstance(event, HomeSet):
                self._send(self._home_position())

    def _statustext(self, severity: int, text: str) -> list[Any]:
        """STATUSTEXT messages for `text`: one, or MAVLink 2 chunks (id, chunk_seq) beyond 50 bytes."""
        data = text.encode("ascii", errors="replace")
        if len(data) <= 50:
            return [mavlink.MAVLink_statustext_message(severity, data)]
        self._statustext_id = self._statustext_id % 65535 + 1
        chunks = [data[i:i + 50] for i in range(0, len(data), 50)]
        if len(chunks[-1]) == 50:
            chunks.append(b"")  # a short chunk ends the text
        return [mavlink.MAVLink_statustext_message(severity, chunk, self._statustext_id, seq)
                for seq, chunk in enumerate(chunks)]

    def _send_streams(self, now: float) -> None:
        sim = self.core.time_s
        for stream in self._streams.values():
            if stream.interval_s <= 0 or sim < stream.next_sim_s or now - stream.last_wall_s < 1.0 / stream.wall_cap_hz:
                continue
            msg = stream.build()
            if msg is None:
                continue
            stream.next_sim_s = sim + stream.interval_s
            stream.last_wall_s = now
            self._send(msg)

    def _make_streams(self) -> dict[int, _Stream]:
        cap = self.config.telemetry_max_hz
        slow_cap = min(cap, 10.0)
        specs = [
            ("HEARTBEAT", mavlink.MAVLINK_MSG_ID_HEARTBEAT, 1.0, slow_cap, self._heartbeat),
            ("SYS_STATUS", mavlink.MAVLINK_MSG_ID_SYS_STATUS, 1.0, slow_cap, self._sys_status),
            ("EXTENDED_SYS_STATE", mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 2.0, slow_cap, self._extended_sys_state),
            ("GLOBAL_POSITION_INT", mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 10.0, cap, self._global_position),
            ("LOCAL_POSITION_NED", mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 10.0, cap, self._local_position),
            ("ATTITUDE", mavlink.MAVLINK_MSG_ID_ATTITUDE, 20.0, cap, self._attitude),
            ("VFR_HUD", mavlink.MAVLINK_MSG_ID_VFR_HUD, 4.0, slow_cap, self._vfr_hud),
            ("GPS_RAW_INT", mavlink.MAVLINK_MSG_ID_GPS_RAW_INT, 2.0, slow_cap, self._gps_raw),
            ("BATTERY_STATUS", mavlink.MAVLINK_MSG_ID_BATTERY_STATUS, 1.0, slow_cap, self._battery_status),
            ("MISSION_CURRENT", mavlink.MAVLINK_MSG_ID_MISSION_CURRENT, 1.0, slow_cap, self._mission_current),
            ("HOME_POSITION", mavlink.MAVLINK_MSG_ID_HOME_POSITION, 0.5, slow_cap, self._home_position),
        ]
        return {msg_id: _Stream(name, msg_id, hz, wall_cap, build, interval_s=1.0 / hz)
                for name, msg_id, hz, wall_cap, build in specs}

    # ------------------------------------------------------------------ message builders

    def _time_boot_ms(self) -> int:
        return int(self.core.time_s * 1000) & 0xFFFFFFFF

    def _heartbeat(self) -> Any:
        c = self.core
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if c.mode.is_auto:
            base |= mavlink.MAV_MODE_FLAG_AUTO_ENABLED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED \
                | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        elif c.mode is Px4Mode.MANUAL:
            base |= mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        else:
            base |= mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        if c.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        if not c.ready:
            status = mavlink.MAV_STATE_BOOT
        elif c.armed and c.battery_warning >= BatteryWarning.CRITICAL:
            status = mavlink.MAV_STATE_CRITICAL
        else:
            status = mavlink.MAV_STATE_ACTIVE if c.armed else mavlink.MAV_STATE_STANDBY
        return mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base,
                                                 c.mode.custom_mode, status, 3)

    def _sys_status(self) -> Any:
        c = self.core
        healthy = _SENSORS
        if not c.ready:
            healthy &= ~(mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_PREARM_CHECK)
        elif c.home is None or c.battery_warning >= BatteryWarning.CRITICAL:
            healthy &= ~mavlink.MAV_SYS_STATUS_PREARM_CHECK
        b = c.battery
        current_ca = -1 if c.sih is not None else int(b.current_a * 100)  # -1: not measured (SIH)
        return mavlink.MAVLink_sys_status_message(
            _SENSORS, _SENSORS, healthy, 250, int(b.voltage_v * 1000), current_ca,
            bat.remaining_pct(c.battery_remaining()), 0, 0, 0, 0, 0, 0)

    def _extended_sys_state(self) -> Any:
        return mavlink.MAVLink_extended_sys_state_message(mavlink.MAV_VTOL_STATE_UNDEFINED,
                                                          int(self.core.landed_state()))

    def _global_position(self) -> Any | None:
        c = self.core
        if not c.ready:
            return None
        lat, lon, alt = c.reported_position()
        k = c.kin
        return mavlink.MAVLink_global_position_int_message(
            self._time_boot_ms(), int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
            int(round((alt - c.home_alt_m()) * 1000)), int(k.v_north_m_s * 100), int(k.v_east_m_s * 100),
            int(-k.v_up_m_s * 100), int(round(k.heading_deg * 100)) % 36000)

    def _local_position(self) -> Any | None:
        c = self.core
        if not c.ready:
            return None
        k = c.kin
        return mavlink.MAVLink_local_position_ned_message(self._time_boot_ms(), k.north_m, k.east_m, -k.up_m,
                                                          k.v_north_m_s, k.v_east_m_s, -k.v_up_m_s)

    def _attitude(self) -> Any:
        k = self.core.kin
        yaw = math.radians(k.heading_deg)
        if yaw > math.pi:
            yaw -= 2 * math.pi
        return mavlink.MAVLink_attitude_message(self._time_boot_ms(), math.radians(k.roll_deg),
                                                math.radians(k.pitch_deg), yaw, 0.0, 0.0,
                                                math.radians(k.yaw_rate_deg_s))

    def _vfr_hud(self) -> Any:
        c = self.core
        k = c.kin
        throttle = int(min(100, 100 * c.power_w / (2.5 * c.cfg.energy.hover_w))) if c.armed else 0
        return mavlink.MAVLink_vfr_hud_message(airspeed_m_s(k, c.cfg.wind), k.ground_speed_m_s,
                                               int(k.heading_deg) % 360, throttle, c.cfg.home_alt_m + k.up_m,
                                               k.v_up_m_s)

    def _gps_raw(self) -> Any:
        c = self.core
        lat, lon, alt = c.reported_position()
        k = c.kin
        fix = mavlink.GPS_FIX_TYPE_3D_FIX if c.ready else mavlink.GPS_FIX_TYPE_NO_FIX
        cog = int(math.degrees(math.atan2(k.v_east_m_s, k.v_north_m_s)) * 100) % 36000
        return mavlink.MAVLink_gps_raw_int_message(int(c.time_s * 1e6), fix, int(lat * 1e7), int(lon * 1e7),
                                                   int(alt * 1000), 70, 100, int(k.ground_speed_m_s * 100), cog,
                                                   16 if c.ready else 0)

    def _battery_status(self) -> Any:
        c = self.core
        b = c.battery
        spec = c.cfg.battery
        cell_mv = min(int(b.voltage_v / spec.cells * 1000), 65534)
        cells = [cell_mv] * min(spec.cells, 10) + [65535] * (10 - min(spec.cells, 10))
        if b.charging:
            charge_state = mavlink.MAV_BATTERY_CHARGE_STATE_CHARGING
        else:
            charge_state = {BatteryWarning.NONE: mavlink.MAV_BATTERY_CHARGE_STATE_OK,
                            BatteryWarning.LOW: mavlink.MAV_BATTERY_CHARGE_STATE_LOW,
                            BatteryWarning.CRITICAL: mavlink.MAV_BATTERY_CHARGE_STATE_CRITICAL,
                            BatteryWarning.EMERGENCY: mavlink.MAV_BATTERY_CHARGE_STATE_EMERGENCY}[c.battery_warning]
        if c.sih is not None:
            # SIH has no current sensor and no energy counter: MAVLink's "unknown" (-1) for current,
            # consumed mAh and consumed energy, 0 ("not provided") for the time remaining, as PX4 sends.
            current_ca, consumed_mah, consumed_hj, time_remaining = -1, -1, -1, 0
        else:
            current_ca, consumed_mah, consumed_hj = int(b.current_a * 100), int(b.consumed_mah), int(b.consumed_wh * 36)
            time_remaining = int(b.energy_wh / c.power_w * 3600) if c.power_w > 1 else 0
        return mavlink.MAVLink_battery_status_message(
            0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 32767, cells,
            current_ca, consumed_mah, consumed_hj, bat.remaining_pct(c.battery_remaining()),
            time_remaining, charge_state, [0, 0, 0, 0], 0, 0)

    def _mission_current(self) -> Any:
        c = self.core
        total = len(c.mission)
        mode = 1 if c.mode is Px4Mode.AUTO_MISSION else 2 if c.mission_started else 0
        return mavlink.MAVLink_mission_current_message(c.mission_current, total if total else 65535,
                                                       int(c.mission_state()), mode)

    def _home_position(self) -> Any | None:
        c = self.core
        if c.home is None:
            return None
        lat, lon, alt = c.home
        return mavlink.MAVLink_home_position_message(
            int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)), 0.0, 0.0, 0.0,
            [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, int(c.time_s * 1e6))

    def _autopilot_version(self) -> Any:
        uid = zlib.crc32(f"yardscan-sitl-{self.config.system_id}".encode())
        return mavlink.MAVLink_autopilot_version_message(CAPABILITIES, PX4_VERSION, 0, 0, 0, [0] * 8, [0] * 8,
                                                         [0] * 8, 0, 0, uid)

    def _param_value(self, name: str) -> Any:
        names = sorted(self.core.param_specs)
        value, param_type = _encode_param(name, self.core.params[name])
        return mavlink.MAVLink_param_value_message(name.encode(), value, param_type, len(names), names.index(name))

    # ------------------------------------------------------------------ receiving

    def _on_message(self, link: MavlinkLink, msg: Any) -> None:
        try:
            self._dispatch(link, msg)
        except Exception as exc:  # one odd message must not take the vehicle down
            log.warning("ignored %s on link %d: %r", msg.get_type(), link.index, exc)
            log.debug("message handling failed", exc_info=True)

    def _dispatch(self, link: MavlinkLink, msg: Any) -> None:
        kind = msg.get_type()
        peer = Peer(msg.get_srcSystem(), msg.get_srcComponent(), link.index)
        target_system = getattr(msg, "target_system", None)
        if target_system not in (None, 0, self.config.system_id):
            return
        if kind.startswith("MISSION_"):
            for reply_peer, reply in self._missions.handle(msg, peer, self._wall_now()):
                self._send(reply, reply_peer.link)
            if kind == "MISSION_SET_CURRENT":
                self._send(self._mission_current(), link.index)
        elif kind in ("COMMAND_LONG", "COMMAND_INT"):
            self._on_command(msg, peer)
        elif kind.startswith("PARAM_"):
            self._on_param(msg, link.index)
        elif kind == "TIMESYNC" and msg.tc1 == 0:
            self._send(mavlink.MAVLink_timesync_message(int(self.core.time_s * 1e9), msg.ts1), link.index)
        elif kind == "SET_MODE":
            self._set_custom_mode(msg.base_mode, (msg.custom_mode >> 16) & 0xFF, (msg.custom_mode >> 24) & 0xFF)
        self._publish_events()

    def _on_param(self, msg: Any, link: int) -> None:
        kind = msg.get_type()
        specs = self.core.param_specs
        if kind == "PARAM_REQUEST_LIST":
            for name in sorted(specs):
                self._send(self._param_value(name), link)
            return
        if kind == "PARAM_REQUEST_READ":
            names = sorted(specs)
            name = names[msg.param_index] if 0 <= msg.param_index < len(names) else msg.param_id
        elif kind == "PARAM_SET":
            name = msg.param_id
            if name in specs:
                value = _decode_param(name, msg.param_value, msg.param_type)
                if value is not None:
                    self.core.set_param(name, value)
        else:
            return
        if name in specs:  # PX4 stays silent about parameters it does not have
            self._send(self._param_value(name), link)

    def _on_command(self, msg: Any, peer: Peer) -> None:
        if getattr(msg, "target_component", 0) not in (0, COMPONENT_ID):
            return
        is_int = msg.get_type() == "COMMAND_INT"
        params = (msg.param1, msg.param2, msg.param3, msg.param4,
                  msg.x * 1e-7 if is_int else msg.param5, msg.y * 1e-7 if is_int else msg.param6,
                  msg.z if is_int else msg.param7)
        result, extra = self._command_result(msg.command, params)
        self._publish_events()
        self._send(mavlink.MAVLink_command_ack_message(msg.command, result, 0, 0, peer.system_id, peer.component_id),
                   peer.link)
        for reply in extra:
            self._send(reply, peer.link)

    def _command_result(self, command: int, p: tuple[float, ...]) -> tuple[int, list[Any]]:
        c = self.core
        if command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            force = abs(p[1] - FORCE_MAGIC) < 0.5
            return (c.arm(force) if p[0] > 0.5 else c.disarm(force)), []
        if command == mavlink.MAV_CMD_DO_SET_MODE:
            return self._set_custom_mode(int(p[0]), int(p[1]), int(p[2])), []
        if command == mavlink.MAV_CMD_NAV_TAKEOFF:
            return c.takeoff(p[6]), []
        if command == mavlink.MAV_CMD_NAV_LAND:
            return c.set_mode(Px4Mode.AUTO_LAND), []
        if command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return c.set_mode(Px4Mode.AUTO_RTL), []
        if command == mavlink.MAV_CMD_MISSION_START:
            if math.isfinite(p[0]) and p[0] > 0 and not c.set_current_item(int(p[0])):
                return DENIED, []
            return c.set_mode(Px4Mode.AUTO_MISSION), []
        if command == mavlink.MAV_CMD_DO_SET_MISSION_CURRENT:
            ok = c.set_current_item(int(p[0])) if math.isfinite(p[0]) and p[0] >= 0 else False
            return (ACCEPTED if ok else DENIED), [self._mission_current()]
        if command == mavlink.MAV_CMD_DO_REPOSITION:
            return c.reposition(p[4], p[5], p[6]), []
        if command == mavlink.MAV_CMD_DO_CHANGE_SPEED:
            return c.set_speed(p[1]), []
        if command == mavlink.MAV_CMD_DO_SET_HOME:
            return (c.set_home_here() if p[0] > 0.5 else c.set_home(p[4], p[5], p[6])), []
        if command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_interval(int(p[0]), p[1]), []
        if command in (mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
                       mavlink.MAV_CMD_GET_HOME_POSITION):
            msg_id = {mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                      mavlink.MAV_CMD_GET_HOME_POSITION: mavlink.MAVLINK_MSG_ID_HOME_POSITION}.get(command, int(p[0]))
            reply = self._requested_message(msg_id)
            if reply is None:
                return (DENIED if msg_id in self._streams else UNSUPPORTED), []
            return ACCEPTED, [reply]
        return UNSUPPORTED, []

    def _requested_message(self, msg_id: int) -> Any | None:
        if msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return self._autopilot_version()
        stream = self._streams.get(msg_id)
        return stream.build() if stream else None

    def _set_interval(self, msg_id: int, interval_us: float) -> int:
        stream = self._streams.get(msg_id)
        if stream is None:
            return UNSUPPORTED
        if interval_us < 0:
            stream.interval_s = 0.0
        elif interval_us == 0:
            stream.interval_s = 1.0 / stream.default_hz
        else:
            stream.interval_s = interval_us * 1e-6
        stream.next_sim_s = self.core.time_s
        return ACCEPTED

    def _set_custom_mode(self, base_mode: int, main_mode: int, sub_mode: int) -> int:
        if not base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return UNSUPPORTED
        mode = Px4Mode.from_custom(main_mode, sub_mode)
        if mode is None:
            return UNSUPPORTED
        if mode is Px4Mode.AUTO_TAKEOFF:
            return self.core.takeoff()
        return self.core.set_mode(mode)

    def _on_plan_stored(self, mission_type: int, count: int) -> None:
        log.info("%s plan stored: %d items", {0: "mission", 1: "fence", 2: "rally"}.get(mission_type, "?"), count)


def _encode_param(name: str, value: float) -> tuple[float, int]:
    """`px4.encode_param_value`, also for the SIH battery parameters beside `px4.PARAMS` (floats)."""
    if name in PARAMS:
        return encode_param_value(name, value)
    return float(value), mavlink.MAV_PARAM_TYPE_REAL32


def _decode_param(name: str, raw: float, param_type: int) -> float | None:
    """`px4.decode_param_value`, also for the SIH battery parameters beside `px4.PARAMS` (floats)."""
    if name in PARAMS:
        return decode_param_value(name, raw, param_type)
    return float(raw) if param_type == mavlink.MAV_PARAM_TYPE_REAL32 and math.isfinite(raw) else None


__all__ = ["DEFAULT_OUTS", "SimVehicle", "TrackPoint", "VehicleConfig"]
