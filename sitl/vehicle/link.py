"""MAVLink over UDP the way PX4 SITL does it: one socket per link, sending to a fixed address.

``udpout://127.0.0.1:14540`` binds an ephemeral local port on 127.0.0.1, sends every message
to 14540 and accepts replies on the local port, which is where a MAVSDK client bound with
``udpin://…:14540`` answers. Each link has its own MAVLink 2 encoder (its own sequence numbers)
and its own parser. Only loopback addresses are accepted: the simulator never talks to the LAN.
"""

from __future__ import annotations

import asyncio
import ipaddress
import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any
from urllib.parse import urlsplit

from pymavlink.dialects.v20 import common as mavlink

from sitl.errors import ScenarioError, SimulationError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class UdpOut:
    host: str
    port: int

    @property
    def url(self) -> str:
        return f"udpout://{self.host}:{self.port}"


def parse_out_url(url: str) -> UdpOut:
    """A ``udpout://HOST:PORT`` URL with a loopback HOST; ScenarioError otherwise."""
    parts = urlsplit(url)
    if parts.scheme != "udpout":
        raise ScenarioError(f"unsupported link {url!r}: expected udpout://127.0.0.1:PORT")
    try:
        host, port = parts.hostname, parts.port
    except ValueError as exc:
        raise ScenarioError(f"bad port in link {url!r}") from exc
    if host is None or port is None or not 0 < port < 65536:
        raise ScenarioError(f"bad link {url!r}: expected udpout://127.0.0.1:PORT")
    if host == "localhost":
        host = "127.0.0.1"
    try:
        loopback = ipaddress.ip_address(host).is_loopback
    except ValueError:
        loopback = False
    if not loopback:
        raise ScenarioError(f"link {url!r} is not on loopback; the simulator only talks to 127.0.0.1")
    return UdpOut(host, port)


class _Datagrams(asyncio.DatagramProtocol):
    def __init__(self, on_bytes: Callable[[bytes], None]) -> None:
        self._on_bytes = on_bytes

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self._on_bytes(data)

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable while nobody listens yet: PX4 keeps sending too.
        log.debug("link error: %s", exc)


class MavlinkLink:
    """One UDP link: encode and send messages, decode what arrives and hand it on."""

    def __init__(self, index: int, target: UdpOut, system_id: int, component_id: int,
                 on_message: Callable[[MavlinkLink, Any], None]) -> None:
        self.index = index
        self.target = target
        self._encoder = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._parser = mavlink.MAVLink(None)
        self._parser.robust_parsing = True
        self._on_message = on_message
        self._transport: asyncio.DatagramTransport | None = None
        self.enabled = True
        self.sent = 0
        self.received = 0

    async def open(self) -> None:
        loop = asyncio.get_running_loop()
        family_host = "::1" if ":" in self.target.host else "127.0.0.1"
        try:
            transport, _ = await loop.create_datagram_endpoint(
                lambda: _Datagrams(self._on_bytes), local_addr=(family_host, 0))
        except OSError as exc:
            raise SimulationError(f"cannot open link {self.target.url}: {exc}") from exc
        self._transport = transport

    @property
    def local_port(self) -> int:
        if self._transport is None:
            raise SimulationError("link is not open")
        return self._transport.get_extra_info("sockname")[1]

    def send(self, msg: Any) -> None:
        if self._transport is None or not self.enabled:
            return
        try:
            self._transport.sendto(msg.pack(self._encoder), (self.target.host, self.target.port))
            self.sent += 1
        except OSError as exc:
            log.debug("send on %s failed: %s", self.target.url, exc)

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()
            self._transport = None

    def _on_bytes(self, data: bytes) -> None:
        if not self.enabled:
            return
        try:
            messages = self._parser.parse_buffer(data) or []
        except mavlink.MAVError as exc:
            log.debug("bad MAVLink on %s: %s", self.target.url, exc)
            return
        for msg in messages:
            if msg.get_type() == "BAD_DATA":
                continue
            self.received += 1
            self._on_message(self, msg)
