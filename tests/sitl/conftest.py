"""Helpers for the simulated-vehicle tests: mission items, a core runner, loopback fixtures."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink

from sitl.vehicle import SimVehicle, VehicleConfig
from sitl.vehicle.autopilot import Autopilot, CoreConfig
from sitl.vehicle.px4 import MissionItem
from tests.conftest import free_udp_port
from yardcore.geodesy import offset_to_latlon

HOME = (47.397742, 8.545594, 488.0)
NAN = float("nan")


def local_to_deg_e7(east_m: float, north_m: float) -> tuple[int, int]:
    lat, lon = offset_to_latlon(HOME[0], HOME[1], east_m, north_m)
    return int(round(lat * 1e7)), int(round(lon * 1e7))


def waypoint(seq: int, east_m: float, north_m: float, alt_m: float, hold_s: float = 0.0, radius_m: float = 0.0,
             frame: int = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT) -> MissionItem:
    x, y = local_to_deg_e7(east_m, north_m)
    return MissionItem(seq, frame, mavlink.MAV_CMD_NAV_WAYPOINT, int(seq == 0), 1, hold_s, radius_m, 0.0, NAN,
                       x, y, alt_m)


def command_item(seq: int, command: int, p1: float = 0.0, p2: float = 0.0, p3: float = 0.0,
                 frame: int = mavlink.MAV_FRAME_MISSION, x: int = 0, y: int = 0, z: float = 0.0) -> MissionItem:
    return MissionItem(seq, frame, command, int(seq == 0), 1, p1, p2, p3, 0.0, x, y, z)


def rtl_item(seq: int) -> MissionItem:
    return command_item(seq, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH)


def square_mission(side_m: float = 40.0, alt_m: float = 10.0, rtl: bool = True) -> list[MissionItem]:
    items = [waypoint(0, 0.0, side_m, alt_m), waypoint(1, side_m, side_m, alt_m), waypoint(2, side_m, 0.0, alt_m)]
    if rtl:
        items.append(rtl_item(3))
    return items


def core_config(**overrides: Any) -> CoreConfig:
    base: dict[str, Any] = dict(home_lat_deg=HOME[0], home_lon_deg=HOME[1], home_alt_m=HOME[2], warmup_s=1.0)
    base.update(overrides)
    return CoreConfig(**base)


def run_core(core: Autopilot, until: Callable[[Autopilot], bool], max_sim_s: float) -> float:
    """Step `core` until `until(core)`; the simulated time it took. Fails if `max_sim_s` passes."""
    start = core.time_s
    while not until(core):
        if core.time_s - start > max_sim_s:
            raise AssertionError(f"condition not met within {max_sim_s} simulated s; state {core.snapshot()}")
        core.step()
    return core.time_s - start


def ready_core(**overrides: Any) -> Autopilot:
    core = Autopilot(core_config(**overrides))
    run_core(core, lambda c: c.ready, 10.0)
    return core


@dataclass
class Loopback:
    """A running vehicle and the UDP ports its two links send to."""

    vehicle: SimVehicle
    api_port: int
    listener_port: int

    @property
    def api_url(self) -> str:
        return f"udpin://127.0.0.1:{self.api_port}"


@pytest.fixture
async def start_vehicle() -> AsyncIterator[Callable[..., Any]]:
    """Factory: ``lb = await start_vehicle(speed_factor=50, ...)`` on free ports, stopped afterwards."""
    async with contextlib.AsyncExitStack() as stack:
        async def start(**overrides: Any) -> Loopback:
            api, listener = free_udp_port(), free_udp_port()
            options: dict[str, Any] = dict(speed_factor=50.0, warmup_s=1.0, home_lat=HOME[0], home_lon=HOME[1],
                                           home_alt_m=HOME[2],
                                           outs=(f"udpout://127.0.0.1:{api}", f"udpout://127.0.0.1:{listener}"))
            options.update(overrides)
            vehicle = await stack.enter_async_context(SimVehicle(VehicleConfig(**options)))
            return Loopback(vehicle, api, listener)

        yield start


@pytest.fixture
async def connect() -> AsyncIterator[Callable[..., Any]]:
    """Factory: ``system = await connect(url)``, a MAVSDK 4 ground station's view of the autopilot."""
    from mavsdk.asyncio import Configuration, Mavsdk
    from mavsdk.component_type import ComponentType

    async with contextlib.AsyncExitStack() as stack:
        async def open_system(url: str) -> Any:
            config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
            mav = await stack.enter_async_context(Mavsdk(config))
            await mav.add_any_connection(url)
            async with asyncio.timeout(10):
                system = await mav.first_autopilot(8.0)
            assert system is not None, "no autopilot discovered"
            return system

        yield open_system


async def poll(probe: Callable[[], Any], predicate: Callable[[Any], bool], timeout_s: float,
               interval_s: float = 0.02) -> Any:
    """Call the async `probe` until `predicate(result)`; TimeoutError after `timeout_s` wall seconds."""
    async with asyncio.timeout(timeout_s):
        while True:
            value = await probe()
            if predicate(value):
                return value
            await asyncio.sleep(interval_s)


def angle_close(a_deg: float, b_deg: float, tol_deg: float) -> bool:
    return abs((a_deg - b_deg + 180.0) % 360.0 - 180.0) <= tol_deg


__all__ = ["HOME", "Loopback", "angle_close", "command_item", "core_config", "local_to_deg_e7", "poll",
           "ready_core", "rtl_item", "run_core", "square_mission", "waypoint"]


class Listener(asyncio.DatagramProtocol):
    """A pymavlink receiver bound where a vehicle link sends (the scanner daemon's view)."""

    def __init__(self) -> None:
        self.messages: list[Any] = []
        self._parser = mavlink.MAVLink(None)
        self._parser.robust_parsing = True
        self._arrived = asyncio.Event()
        self._encoder = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
        self.transport: asyncio.DatagramTransport | None = None
        self.vehicle_addr: Any = None

    def send(self, msg: Any) -> None:
        """Send `msg` back to the vehicle's link, as a ground station would."""
        assert self.transport is not None and self.vehicle_addr is not None, "nothing received yet"
        self.transport.sendto(msg.pack(self._encoder), self.vehicle_addr)

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.vehicle_addr = addr
        for msg in self._parser.parse_buffer(data) or []:
            if msg.get_type() != "BAD_DATA":
                self.messages.append(msg)
        self._arrived.set()

    def of_type(self, kind: str) -> list[Any]:
        return [m for m in self.messages if m.get_type() == kind]

    async def wait_for(self, predicate: Callable[[Any], bool], timeout_s: float) -> Any:
        """The first message (already received or arriving) with `predicate(msg)`."""
        seen = 0
        async with asyncio.timeout(timeout_s):
            while True:
                for msg in self.messages[seen:]:
                    if predicate(msg):
                        return msg
                seen = len(self.messages)
                self._arrived.clear()
                await self._arrived.wait()


@pytest.fixture
async def listen() -> AsyncIterator[Callable[[int], Any]]:
    """Factory: ``listener = await listen(port)``, closed afterwards."""
    transports: list[asyncio.DatagramTransport] = []

    async def open_listener(port: int) -> Listener:
        loop = asyncio.get_running_loop()
        transport, protocol = await loop.create_datagram_endpoint(Listener, local_addr=("127.0.0.1", port))
        protocol.transport = transport
        transports.append(transport)
        return protocol

    yield open_listener
    for transport in transports:
        transport.close()
