"""`SimVehicle`: the simulated autopilot on its MAVLink links, run on an asyncio loop.

The asyncio edge of the vehicle: the links (`link`), the clock loop, the send schedule, the
track log and the state-change log. What the messages say is `messages` (pure builders from a
`VehicleState` snapshot); what a command, SET_MODE or parameter request does is `commands`, and
the mission protocol is `mission_protocol`; this module routes datagrams to them and sends
their replies on the link the request came in on.

The clock loop advances `Autopilot` in fixed physics steps until simulated time reaches
``speed_factor × wall time``, then sends the telemetry that fell due and the events the steps
produced. Telemetry rates are set in simulated time (PX4's stream rates, changed by
SET_MESSAGE_INTERVAL), then capped in wall time (`VehicleConfig.telemetry_max_hz`; 10 Hz at
most for the slow streams) so a high speed factor does not flood the sockets. Commands,
parameters and the mission protocol are answered as soon as a datagram arrives, between two
physics steps; the events a command produced (status texts, a new home) go out before its
COMMAND_ACK.
"""

from __future__ import annotations

import asyncio
import contextlib
import csv
import json
import logging
import math
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from pymavlink.dialects.v20 import common as mavlink

from sitl.errors import ScenarioError, SimulationError
from sitl.vehicle import battery as bat
from sitl.vehicle import commands, messages
from sitl.vehicle.autopilot import (
    BATTERY_MODELS,
    Autopilot,
    BatteryModel,
    BatteryWarning,
    CameraTriggered,
    CoreConfig,
    HomeSet,
    ItemReached,
    MissionCurrentChanged,
    StatusText,
    VehicleState,
    param_specs,
)
from sitl.vehicle.link import MavlinkLink, parse_out_url
from sitl.vehicle.messages import COMPONENT_ID, Airframe
from sitl.vehicle.mission_protocol import MissionProtocol, Peer
from sitl.vehicle.physics import Wind
from yardcore.energy import EnergyModel

log = logging.getLogger("sitl.vehicle")

DEFAULT_OUTS = ("udpout://127.0.0.1:14540", "udpout://127.0.0.1:14550")
PX4_HOME = (47.397742, 8.545594, 488.0)  # PX4 SITL's default home (PX4_HOME_LAT/LON/ALT)
CATCH_UP_WALL_S = 0.25  # after a stall longer than this, simulated time slips instead of jumping
_STATUS_SEVERITY_LOG = {mavlink.MAV_SEVERITY_CRITICAL: logging.WARNING, mavlink.MAV_SEVERITY_WARNING: logging.WARNING}
# The send schedule: each streamed message's default rate in simulated Hz, and whether it keeps
# the full wall-clock cap (else at most 10 Hz wall). The builders are `messages.TELEMETRY`'s.
_STREAMS: tuple[tuple[int, float, bool], ...] = (
    (mavlink.MAVLINK_MSG_ID_HEARTBEAT, 1.0, False),
    (mavlink.MAVLINK_MSG_ID_SYS_STATUS, 1.0, False),
    (mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 2.0, False),
    (mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 10.0, True),
    (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 10.0, True),
    (mavlink.MAVLINK_MSG_ID_ATTITUDE, 20.0, True),
    (mavlink.MAVLINK_MSG_ID_VFR_HUD, 4.0, False),
    (mavlink.MAVLINK_MSG_ID_GPS_RAW_INT, 2.0, False),
    (mavlink.MAVLINK_MSG_ID_BATTERY_STATUS, 1.0, False),
    (mavlink.MAVLINK_MSG_ID_MISSION_CURRENT, 1.0, False),
    (mavlink.MAVLINK_MSG_ID_HOME_POSITION, 0.5, False),
)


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

    def airframe(self) -> Airframe:
        return Airframe.of(self.core(), self.system_id)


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
    msg_id: int
    default_hz: float
    wall_cap_hz: float
    build: messages.Builder
    interval_s: float = 0.0  # simulated; <= 0 disables
    next_sim_s: float = 0.0
    last_wall_s: float = -1e9


class SimVehicle:
    """A simulated PX4 multirotor on MAVLink. Use as ``async with SimVehicle(cfg) as vehicle``."""

    def __init__(self, config: VehicleConfig) -> None:
        self.config = config
        self.core = Autopilot(config.core())
        self._airframe = config.airframe()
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
        state: VehicleState | None = None
        for event in self.core.drain_events():
            if isinstance(event, ItemReached):
                self._send(messages.mission_item_reached(event.seq))
            elif isinstance(event, StatusText):
                log.log(_STATUS_SEVERITY_LOG.get(event.severity, logging.INFO), "px4: %s", event.text)
                texts, self._statustext_id = messages.statustext(event.severity, event.text, self._statustext_id)
                for msg in texts:
                    self._send(msg)
            elif isinstance(event, CameraTriggered):
                self._send(messages.camera_trigger(event.time_s, event.seq))
            elif isinstance(event, MissionCurrentChanged | HomeSet):
                if state is None:
                    state = self.core.snapshot()
                build = messages.mission_current if isinstance(event, MissionCurrentChanged) else messages.home_position
                self._send(build(state, self._airframe))

    def _send_streams(self, now: float) -> None:
        sim = self.core.time_s
        state: VehicleState | None = None
        for stream in self._streams.values():
            if stream.interval_s <= 0 or sim < stream.next_sim_s or now - stream.last_wall_s < 1.0 / stream.wall_cap_hz:
                continue
            if state is None:  # one snapshot for all the messages due at this tick
                state = self.core.snapshot()
            msg = stream.build(state, self._airframe)
            if msg is None:
                continue
            stream.next_sim_s = sim + stream.interval_s
            stream.last_wall_s = now
            self._send(msg)

    def _make_streams(self) -> dict[int, _Stream]:
        cap = self.config.telemetry_max_hz
        slow_cap = min(cap, 10.0)
        return {msg_id: _Stream(msg_id, hz, cap if fast else slow_cap, messages.TELEMETRY[msg_id], interval_s=1.0 / hz)
                for msg_id, hz, fast in _STREAMS}

    def _set_interval(self, change: commands.IntervalChange) -> None:
        stream = self._streams[change.msg_id]
        if change.interval_us < 0:
            stream.interval_s = 0.0
        elif change.interval_us == 0:
            stream.interval_s = 1.0 / stream.default_hz
        else:
            stream.interval_s = change.interval_us * 1e-6
        stream.next_sim_s = self.core.time_s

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
                self._send(messages.mission_current(self.core.snapshot(), self._airframe), link.index)
        elif kind in ("COMMAND_LONG", "COMMAND_INT"):
            self._on_command(msg, peer)
        elif kind.startswith("PARAM_"):
            for reply in commands.handle_param(self.core, msg):
                self._send(reply, link.index)
        elif kind == "TIMESYNC" and msg.tc1 == 0:
            self._send(messages.timesync(self.core.time_s, msg.ts1), link.index)
        elif kind == "SET_MODE":
            commands.handle_set_mode(self.core, msg)
        self._publish_events()

    def _on_command(self, msg: Any, peer: Peer) -> None:
        reply = commands.handle_command(self.core, self._airframe, msg, self._streams.keys())
        if reply is None:
            return
        if reply.interval is not None:
            self._set_interval(reply.interval)
        self._publish_events()  # what the command made the autopilot say goes out before the ACK
        self._send(messages.command_ack(msg.command, reply.result, peer.system_id, peer.component_id), peer.link)
        for extra in reply.messages:
            self._send(extra, peer.link)

    def _on_plan_stored(self, mission_type: int, count: int) -> None:
        log.info("%s plan stored: %d items", {0: "mission", 1: "fence", 2: "rally"}.get(mission_type, "?"), count)


__all__ = ["DEFAULT_OUTS", "SimVehicle", "TrackPoint", "VehicleConfig"]
