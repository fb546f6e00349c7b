"""The vehicle link: the only module in `planner` that imports mavsdk.

`connect_vehicle(url, timeout_s, sysid=None)` opens a MAVSDK 4 (asyncio) ground-station
instance, locks onto one autopilot — the one with MAVLink system id `sysid`, else the first
autopilot heard — and yields a `MavsdkVehicle`. Every other system heard on the link (a second
drone, a GCS, a spoofer) gets one warning per system id and is otherwise ignored. Telemetry
streams are folded into one plain, immutable `VehicleStatus` snapshot; MISSION_ITEM_REACHED
sequence numbers are queued raw (with PX4's once-a-second repeats — the executor, `planner.fly`,
de-duplicates them with `planner.mission_fit.fresh_reached`). Commands are thin wrappers with a
timeout around each call that turn MAVSDK failures into
`planner.errors.VehicleError`s.

`Vehicle` is the Protocol the executor depends on, so `planner.fly` can be tested with a fake.

Why raw MAVLink for some streams: MISSION_ITEM_REACHED, MISSION_CURRENT (with PX4's
`mission_state`), BATTERY_STATUS (`battery_remaining` in %, `energy_consumed` in hJ — units fixed
by the MAVLink spec) and GLOBAL_POSITION_INT (position together with `time_boot_ms`, the
vehicle's clock, which runs faster than the wall clock under a SITL speed factor) are read
through `MavlinkDirectAsync`.

Other systems' telemetry: MAVSDK 4.1 keeps one `System` per MAVLink system id, and every plugin
built on ours (telemetry, mission_raw, action, param, mavlink_direct) only sees messages from that
system id, but from every component of it. The raw streams are filtered by sender once more
(`SystemMessages`: `MavlinkMessage.system_id` and `component_id`, header fields of the message
that the fields JSON does not carry), down to the autopilot itself (component 1, where PX4 also
publishes what its battery drivers read), so neither another sender nor a companion computer of
ours can put a position, a MISSION_ITEM_REACHED or a battery state into `VehicleStatus` or the
track.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import json
import logging
import time
from collections import deque
from collections.abc import AsyncIterator, Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from mavsdk import logging as mavsdk_logging
from mavsdk.asyncio import Autopilot, ComponentType, Configuration, Mavsdk, MavsdkError
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
from mavsdk.asyncio.plugins.mission_raw import MissionItem as RawItem
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync, MissionRawError, MissionRawResult
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

from planner.errors import PlanFileError, UploadRejected, VehicleError, VehicleUnreachable
from planner.mission import MissionItem

log = logging.getLogger(__name__)
mavsdk_log = logging.getLogger("mavsdk")
_MAVSDK_LEVELS = {mavsdk_logging.LogLevel.DEBUG: logging.DEBUG,
                  mavsdk_logging.LogLevel.INFO: logging.DEBUG,
                  mavsdk_logging.LogLevel.WARN: logging.WARNING,
                  mavsdk_logging.LogLevel.ERROR: logging.ERROR}

COMMAND_TIMEOUT_S = 15.0
TRANSFER_TIMEOUT_S = 30.0
REACHED_QUEUE_LEN = 1024
TRACK_QUEUE_LEN = 8192
SYSTEMS_POLL_S = 1.0  # how often the list of systems MAVSDK has heard is looked at again

# MAVLink MISSION_STATE (MISSION_CURRENT.mission_state), sent by PX4 ≥ 1.14.
MISSION_STATE_COMPLETE = 5
# PX4's autopilot always speaks as component 1 of its system.
MAV_COMP_ID_AUTOPILOT1 = 1


@dataclass(frozen=True)
class VehicleStatus:
    """The latest value of every telemetry stream the executor needs (None: not received yet)."""

    connected: bool = False
    armed: bool = False
    in_air: bool = False
    landed_state: str = "unknown"  # on_ground | in_air | taking_off | landing | unknown
    flight_mode: str = "unknown"  # MAVSDK FlightMode name, lower case: mission, return_to_launch…
    lat_deg: float | None = None
    lon_deg: float | None = None
    relative_alt_m: float | None = None
    home_lat_deg: float | None = None
    home_lon_deg: float | None = None
    home_ok: bool = False
    global_position_ok: bool = False
    armable: bool = False
    battery_remaining: float | None = None  # fraction of capacity, 0..1
    battery_consumed_wh: float | None = None  # since the vehicle's battery (re)started counting
    mission_seq: int | None = None
    mission_total: int | None = None
    mission_state: int | None = None
    mission_current_at_s: float = 0.0  # wall (monotonic) time of the last MISSION_CURRENT
    vehicle_time_s: float | None = None  # the autopilot's time since boot
    received_monotonic_s: float = 0.0  # wall time of the last telemetry message

    @property
    def has_position(self) -> bool:
        return self.lat_deg is not None and self.lon_deg is not None

    @property
    def landed(self) -> bool:
        return self.landed_state == "on_ground" and not self.in_air


@dataclass(frozen=True)
class TrackSample:
    """One GLOBAL_POSITION_INT: position and the vehicle's clock from the same message."""

    vehicle_time_s: float
    lat_deg: float
    lon_deg: float
    relative_alt_m: float


class Vehicle(Protocol):
    """What `planner.fly` needs from a vehicle. `MavsdkVehicle` is the real one."""

    def status(self) -> VehicleStatus: ...

    def take_reached(self) -> list[int]:
        """MISSION_ITEM_REACHED sequence numbers received since the last call, repeats included."""
        ...

    def take_track(self) -> list[TrackSample]:
        """GLOBAL_POSITION_INT samples received since the last call, oldest first."""
        ...

    async def wait_update(self, timeout_s: float) -> None:
        """Return when new telemetry arrives, or after `timeout_s` (never raises on timeout)."""
        ...

    async def upload_mission(self, items: Sequence[MissionItem]) -> None: ...

    async def download_mission(self) -> list[MissionItem]: ...

    async def get_param_float(self, name: str) -> float | None: ...

    async def import_qgc_plan(self, path: str) -> list[MissionItem]:
        """The mission items of a QGroundControl .plan file, read by MAVSDK's own importer."""
        ...

    async def arm(self) -> None: ...

    async def start_mission(self) -> None: ...

    async def hold(self) -> None: ...

    async def return_to_launch(self) -> None: ...


def to_raw_item(item: MissionItem) -> RawItem:
    return RawItem(
        seq=item.seq, frame=item.frame, command=item.command, current=1 if item.seq == 0 else 0,
        autocontinue=int(item.autocontinue), param1=float(item.param1), param2=float(item.param2),
        param3=float(item.param3), param4=float(item.param4), x=int(item.x), y=int(item.y),
        z=float(item.z), mission_type=item.mission_type,
    )


def from_raw_item(raw: Any) -> MissionItem:
    return MissionItem(
        seq=raw.seq, frame=raw.frame, command=raw.command, param1=raw.param1, param2=raw.param2,
        param3=raw.param3, param4=raw.param4, x=raw.x, y=raw.y, z=raw.z,
        autocontinue=int(raw.autocontinue), mission_type=raw.mission_type,
    )


class MessageSource(Protocol):
    """Where raw MAVLink messages come from: MAVSDK's `MavlinkDirectAsync`."""

    def subscribe_message(self, message_name: str) -> AsyncIterator[Any]:
        """Every message called `message_name` as it arrives: `MavlinkMessage`s, with the
        sender's `system_id` and the fields as `fields_json`."""
        ...


class SystemMessages:
    """The raw MAVLink messages of one autopilot: a message from any other system, or from
    another component of ours (a camera, a companion computer, a second GCS link), is dropped
    (the first one with a warning) and counted in `foreign_dropped`."""

    def __init__(self, source: MessageSource, system_id: int,
                 component_id: int = MAV_COMP_ID_AUTOPILOT1) -> None:
        self._source = source
        self.system_id = system_id
        self.component_id = component_id
        self.foreign_dropped = 0

    async def follow(self, name: str, handler: Callable[[dict[str, Any]], None]) -> None:
        """Hand the fields of every `name` message from our autopilot to `handler`, until
        cancelled (or the source ends). Messages whose fields are not JSON are skipped."""
        async for message in self._source.subscribe_message(name):
            if (message.system_id, message.component_id) != (self.system_id, self.component_id):
                # MAVSDK keeps other systems apart, not other components of ours: mission
                # progress and battery state are the autopilot's word alone.
                if not self.foreign_dropped:
                    log.warning("dropped %s from MAVLink system %d component %d (flying system %d "
                                "component %d)", name, message.system_id, message.component_id,
                                self.system_id, self.component_id)
                self.foreign_dropped += 1
                continue
            try:
                fields = json.loads(message.fields_json)
            except ValueError:
                log.debug("unparsable %s: %r", name, message.fields_json)
                continue
            handler(fields)


class MavsdkVehicle:
    """A connected PX4 vehicle. Create it with `connect_vehicle`; it is valid inside that block."""

    def __init__(self, system: Any, system_id: int, systems: _Systems | None = None) -> None:
        self._system = system
        self.system_id = system_id
        self._systems = systems
        self._telemetry = TelemetryAsync(system)
        self._mission = MissionRawAsync(system)
        self._action = ActionAsync(system)
        self._param = ParamAsync(system)
        self._raw = SystemMessages(MavlinkDirectAsync(system), system_id)
        self._status = VehicleStatus(connected=True, received_monotonic_s=time.monotonic())
        self._reached: deque[int] = deque(maxlen=REACHED_QUEUE_LEN)
        self._track: deque[TrackSample] = deque(maxlen=TRACK_QUEUE_LEN)
        self._changed = asyncio.Event()

    @property
    def foreign_dropped(self) -> int:
        """Raw messages from another system id, dropped (`SystemMessages`)."""
        return self._raw.foreign_dropped

    @property
    def other_system_ids(self) -> list[int]:
        """MAVLink system ids heard on the link besides ours (ignored), in the order heard."""
        return list(self._systems.others) if self._systems is not None else []

    # -- telemetry -------------------------------------------------------------------------

    def status(self) -> VehicleStatus:
        return self._status

    def take_reached(self) -> list[int]:
        seqs = list(self._reached)
        self._reached.clear()
        return seqs

    def take_track(self) -> list[TrackSample]:
        samples = list(self._track)
        self._track.clear()
        return samples

    async def wait_update(self, timeout_s: float) -> None:
        self._changed.clear()
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(timeout_s):
                await self._changed.wait()

    def _update(self, **fields: Any) -> None:
        self._status = dataclasses.replace(
            self._status, received_monotonic_s=time.monotonic(), **fields)
        self._changed.set()

    async def pump(self) -> None:
        """Follow every telemetry stream until cancelled."""
        async with asyncio.TaskGroup() as tg:
            for follow in (self._follow_connection, self._follow_home,
                           self._follow_armed, self._follow_in_air, self._follow_landed,
                           self._follow_mode, self._follow_health):
                tg.create_task(follow())
            for name, handler in (("MISSION_ITEM_REACHED", self._on_item_reached),
                                  ("MISSION_CURRENT", self._on_mission_current),
                                  ("BATTERY_STATUS", self._on_battery_status),
                                  ("GLOBAL_POSITION_INT", self._on_global_position)):
                tg.create_task(self._raw.follow(name, handler))

    async def _follow_connection(self) -> None:
        async for connected in self._system.is_connected_state():
            log.info("vehicle link %s", "up" if connected else "lost")
            self._status = dataclasses.replace(self._status, connected=bool(connected))
            self._changed.set()

    async def _follow_home(self) -> None:
        async for h in self._telemetry.subscribe_home():
            self._update(home_lat_deg=h.latitude_deg, home_lon_deg=h.longitude_deg)

    async def _follow_armed(self) -> None:
        async for armed in self._telemetry.subscribe_armed():
            self._update(armed=bool(armed))

    async def _follow_in_air(self) -> None:
        async for in_air in self._telemetry.subscribe_in_air():
            self._update(in_air=bool(in_air))

    async def _follow_landed(self) -> None:
        async for state in self._telemetry.subscribe_landed_state():
            self._update(landed_state=state.name.lower())

    async def _follow_mode(self) -> None:
        async for mode in self._telemetry.subscribe_flight_mode():
            self._update(flight_mode=mode.name.lower())

    async def _follow_health(self) -> None:
        async for h in self._telemetry.subscribe_health():
            self._update(home_ok=bool(h.is_home_position_ok),
                         global_position_ok=bool(h.is_global_position_ok),
                         armable=bool(h.is_armable))

    def _on_item_reached(self, fields: dict[str, Any]) -> None:
        self._reached.append(int(fields["seq"]))
        self._changed.set()

    def _on_mission_current(self, fields: dict[str, Any]) -> None:
        total = fields.get("total")
        state = fields.get("mission_state")
        self._update(mission_seq=int(fields["seq"]),
                     mission_total=int(total) if total not in (None, 0xFFFF) else None,
                     mission_state=int(state) if state else None,
                     mission_current_at_s=time.monotonic())

    def _on_battery_status(self, fields: dict[str, Any]) -> None:
        remaining_pct = int(fields.get("battery_remaining", -1))
        energy_hj = int(fields.get("energy_consumed", -1))
        self._update(
            battery_remaining=remaining_pct / 100.0 if remaining_pct >= 0 else None,
            battery_consumed_wh=energy_hj * 100.0 / 3600.0 if energy_hj >= 0 else None,
        )

    def _on_global_position(self, fields: dict[str, Any]) -> None:
        sample = TrackSample(vehicle_time_s=int(fields["time_boot_ms"]) / 1000.0,
                             lat_deg=int(fields["lat"]) / 1e7, lon_deg=int(fields["lon"]) / 1e7,
                             relative_alt_m=int(fields["relative_alt"]) / 1000.0)
        self._track.append(sample)
        self._update(vehicle_time_s=sample.vehicle_time_s, lat_deg=sample.lat_deg,
                     lon_deg=sample.lon_deg, relative_alt_m=sample.relative_alt_m)

    # -- commands --------------------------------------------------------------------------

    async def upload_mission(self, items: Sequence[MissionItem]) -> None:
        raw = [to_raw_item(i) for i in items]
        try:
            async with asyncio.timeout(TRANSFER_TIMEOUT_S):
                await self._mission.upload_mission(raw)
        except TimeoutError as exc:
            raise VehicleError("mission upload timed out") from exc
        except MissionRawError as exc:
            if exc.result in (MissionRawResult.TIMEOUT, MissionRawResult.NO_SYSTEM,
                              MissionRawResult.BUSY):
                raise VehicleError(f"mission upload failed: {exc.result.name}") from exc
            raise UploadRejected(f"vehicle rejected the mission: {exc.result.name}") from exc

    async def download_mission(self) -> list[MissionItem]:
        try:
            async with asyncio.timeout(TRANSFER_TIMEOUT_S):
                raw = await self._mission.download_mission()
        except TimeoutError as exc:
            raise VehicleError("mission download timed out") from exc
        except MissionRawError as exc:
            if exc.result == MissionRawResult.NO_MISSION_AVAILABLE:
                return []
            raise VehicleError(f"mission download failed: {exc.result.name}") from exc
        return [from_raw_item(r) for r in raw]

    async def import_qgc_plan(self, path: str) -> list[MissionItem]:
        try:
            async with asyncio.timeout(COMMAND_TIMEOUT_S):
                data = await self._mission.import_qgroundcontrol_mission(path)
        except (TimeoutError, MissionRawError) as exc:
            raise PlanFileError(f"{path}: MAVSDK's QGroundControl importer refused it: "
                                f"{getattr(exc, 'result', exc)}") from exc
        return [from_raw_item(r) for r in data.mission_items]

    async def get_param_float(self, name: str) -> float | None:
        try:
            async with asyncio.timeout(COMMAND_TIMEOUT_S):
                return float(await self._param.get_param_float(name))
        except (TimeoutError, MavsdkError) as exc:
            log.warning("cannot read param %s: %s", name, exc)
            return None

    async def set_param_float(self, name: str, value: float) -> None:
        await self._command(f"set {name}", lambda: self._param.set_param_float(name, value))

    async def _command(self, what: str, call: Callable[[], Any]) -> None:
        try:
            async with asyncio.timeout(COMMAND_TIMEOUT_S):
                await call()
        except TimeoutError as exc:
            raise VehicleError(f"{what}: no answer within {COMMAND_TIMEOUT_S:.0f} s") from exc
        except MavsdkError as exc:
            result = getattr(exc, "result", None)
            reason = result.name if result is not None else str(exc)
            raise VehicleError(f"{what} refused: {reason}") from exc

    async def arm(self) -> None:
        await self._command("arm", self._action.arm)

    async def start_mission(self) -> None:
        await self._command("start mission", self._mission.start_mission)

    async def hold(self) -> None:
        await self._command("hold", self._action.hold)

    async def return_to_launch(self) -> None:
        await self._command("return to launch", self._action.return_to_launch)


@contextlib.asynccontextmanager
async def connect_vehicle(url: str, timeout_s: float,
                          sysid: int | None = None) -> AsyncIterator[MavsdkVehicle]:
    """Connect to one autopilot on `url` within `timeout_s`, and follow its telemetry.

    With `sysid`, the autopilot with that MAVLink system id; without, MAVSDK's first autopilot
    (the first system whose heartbeat says it is an autopilot; GCS and other components are
    skipped). Raises `VehicleUnreachable` if it does not show up in time. Other systems heard on
    the link are logged (one warning per system id) and counted, never flown. MAVSDK keeps the
    system across link losses and resumes its streams when heartbeats come back, so one
    connection lasts the whole flight.
    """
    # MAVSDK prints to stdout by default, which would mix with the CLI's summary.
    mavsdk_logging.log_subscribe(_route_mavsdk_log)
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as mavsdk:
        try:
            async with asyncio.timeout(timeout_s):
                await mavsdk.add_any_connection(url)
        except (MavsdkError, TimeoutError) as exc:
            raise VehicleUnreachable(f"cannot open {url}: {exc}") from exc
        systems = _Systems(mavsdk, url, sysid)
        try:
            async with asyncio.TaskGroup() as tg:
                listener = tg.create_task(systems.listen())
                try:
                    system, system_id = await systems.lock(timeout_s)
                    autopilot = await _connect_call(
                        system.autopilot_type(), f"system {system_id} on {url}: no autopilot "
                        f"type within {COMMAND_TIMEOUT_S:.0f} s")
                    if autopilot != Autopilot.PX4:
                        # The executor relies on PX4's modes, MIS_DIST_1WP and RTL; say so, but try.
                        log.warning("the autopilot on %s reports itself as %s, not PX4", url,
                                    autopilot.name)
                    vehicle = MavsdkVehicle(system, system_id, systems)
                    pump = tg.create_task(vehicle.pump())
                    watch = tg.create_task(systems.follow())
                    try:
                        yield vehicle
                    finally:
                        pump.cancel()
                        watch.cancel()
                finally:
                    listener.cancel()
        except BaseExceptionGroup as group:
            # A TaskGroup wraps the body's own exception; callers expect it bare.
            leaves = _leaves(group)
            if len(leaves) == 1:
                raise leaves[0] from None
            raise


async def _connect_call(call: Any, what: str) -> Any:
    """Await one MAVSDK call made while connecting, within COMMAND_TIMEOUT_S."""
    try:
        async with asyncio.timeout(COMMAND_TIMEOUT_S):
            return await call
    except TimeoutError as exc:
        raise VehicleUnreachable(what) from exc
    except MavsdkError as exc:
        raise VehicleUnreachable(f"{what}: {exc}") from exc


class _Systems:
    """The MAVLink systems MAVSDK has heard on one connection: picks ours, warns about the rest.

    MAVSDK makes a `System` for every system id it hears a message from (except QGroundControl's
    usual 255/190, which it drops), but `on_new_system` fires only once a system's heartbeats
    make it connected — so the list is also polled every SYSTEMS_POLL_S.
    """

    def __init__(self, mavsdk: Mavsdk, url: str, sysid: int | None) -> None:
        self._mavsdk = mavsdk
        self._url = url
        self._sysid = sysid  # asked for with --sysid
        self.own_id: int | None = sysid
        self.others: dict[int, None] = {}  # ordered set: system ids warned about
        self._new = asyncio.Event()

    async def listen(self) -> None:
        async for _ in self._mavsdk.on_new_system():
            self._new.set()

    async def lock(self, timeout_s: float) -> tuple[Any, int]:
        """Our system and its id: the `sysid` one, else MAVSDK's first autopilot."""
        if self._sysid is None:
            # first_autopilot has its own timeout; the outer one only guards against a hang.
            try:
                async with asyncio.timeout(timeout_s + COMMAND_TIMEOUT_S):
                    system = await self._mavsdk.first_autopilot(timeout_s=timeout_s)
            except TimeoutError:
                system = None
            if system is None:
                raise VehicleUnreachable(
                    f"no autopilot answered on {self._url} within {timeout_s:g} s")
            self.own_id = await _connect_call(
                system.get_system_id(), f"no system id from the autopilot on {self._url}")
            log.info("flying system %d, the first autopilot heard on %s", self.own_id, self._url)
            return system, self.own_id
        try:
            async with asyncio.timeout(timeout_s):
                while True:
                    self._new.clear()
                    found = await self._scan()
                    system = found.get(self._sysid)
                    if system is not None and await system.has_autopilot() \
                            and await system.is_connected():
                        log.info("flying system %d on %s", self._sysid, self._url)
                        return system, self._sysid
                    await self._wait_new(SYSTEMS_POLL_S)
        except TimeoutError:
            heard = f" (heard: system {', '.join(map(str, self.others))})" if self.others else ""
            raise VehicleUnreachable(f"no autopilot with system id {self._sysid} answered on "
                                     f"{self._url} within {timeout_s:g} s{heard}") from None

    async def follow(self) -> None:
        """Warn about systems that show up later, until cancelled."""
        while True:
            self._new.clear()
            try:
                await self._scan()
            except VehicleError as exc:
                log.debug("listing the systems: %s", exc)
            await self._wait_new(SYSTEMS_POLL_S)

    async def _scan(self) -> dict[int, Any]:
        """Every system heard so far by id; one warning for each new one that is not ours."""
        listed = await _connect_call(self._mavsdk.get_systems(),
                                     f"MAVSDK did not list the systems on {self._url}")
        found: dict[int, Any] = {}
        for system in listed:
            found[int(await system.get_system_id())] = system
        for sid, system in found.items():
            if self.own_id is None or sid == self.own_id or sid in self.others:
                continue
            self.others[sid] = None
            kind = "an autopilot" if await system.has_autopilot() else "not an autopilot"
            if not await system.is_connected():
                kind += ", no heartbeat"
            flown = f"only system {self.own_id} is flown" if self._sysid is not None else \
                f"flying system {self.own_id}, the first autopilot heard (--sysid picks another)"
            log.warning("another MAVLink system on %s: system %d (%s), ignored; %s",
                        self._url, sid, kind, flown)
        return found

    async def _wait_new(self, timeout_s: float) -> None:
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(timeout_s):
                await self._new.wait()


def _route_mavsdk_log(level: Any, message: str, file: str | None, line: int) -> bool:
    mavsdk_log.log(_MAVSDK_LEVELS.get(level, logging.INFO), "%s", message)
    return True


def _leaves(group: BaseExceptionGroup) -> list[BaseException]:
    out: list[BaseException] = []
    for exc in group.exceptions:
        out.extend(_leaves(exc) if isinstance(exc, BaseExceptionGroup) else [exc])
    return out
