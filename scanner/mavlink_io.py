"""The pymavlink edge: read an autopilot's telemetry link without blocking the event loop.

`MavlinkReader.run` polls a pymavlink connection with ``recv_match(blocking=False)`` and
feeds every message, stamped with `time.monotonic()`, to a `MissionTracker`. The link is
"up" while autopilot HEARTBEATs arrive at least every `link_timeout_s`; a silent or failing
link is logged once when it goes down and once when it comes back, never per message, and a
connection that raises is reopened with exponential backoff.

Connection strings follow MAVSDK's URL style (``udpin://0.0.0.0:14550``, ``udpout://host:port``,
``tcp://host:port``, ``serial:///dev/ttyACM0:57600``) or pymavlink's own (``udpin:0.0.0.0:14550``).
"""

from __future__ import annotations

import asyncio
import logging
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from scanner.errors import BadParameter
from scanner.telemetry import MissionTracker, is_autopilot_heartbeat

log = logging.getLogger(__name__)

WANTED_TYPES = [  # a list: recv_match ignores tuples
    "HEARTBEAT", "EXTENDED_SYS_STATE", "MISSION_CURRENT", "MISSION_ITEM_REACHED",
    "GLOBAL_POSITION_INT", "ATTITUDE",
]


class MavlinkUrlError(BadParameter):
    """A `--mavlink` connection string that cannot be understood."""


def pymavlink_address(url: str) -> tuple[str, int | None]:
    """(pymavlink device string, baud or None) for a MAVSDK-style or pymavlink-style URL."""
    if "://" not in url:
        if url.split(":", 1)[0] in ("udpin", "udpout", "udp", "tcp", "tcpin"):
            return url, None
        raise MavlinkUrlError(f"unsupported MAVLink connection {url!r} (use udpin://HOST:PORT, "
                              "udpout://HOST:PORT, tcp://HOST:PORT or serial:///dev/X:BAUD)")
    scheme, rest = url.split("://", 1)
    if scheme in ("udpin", "udpout", "tcp", "tcpin"):
        host, _, port = rest.rpartition(":")
        if not port.isdigit():
            raise MavlinkUrlError(f"MAVLink connection {url!r} needs a port")
        return f"{scheme}:{host or '0.0.0.0'}:{port}", None
    if scheme == "udp":  # MAVSDK 1.x spelling of udpin
        host, _, port = rest.rpartition(":")
        if not port.isdigit():
            raise MavlinkUrlError(f"MAVLink connection {url!r} needs a port")
        return f"udpin:{host or '0.0.0.0'}:{port}", None
    if scheme == "serial":
        device, _, baud = rest.rpartition(":")
        if not device or not baud.isdigit():
            raise MavlinkUrlError(f"serial connection {url!r} must look like serial:///dev/ttyACM0:57600")
        return device, int(baud)
    raise MavlinkUrlError(f"unsupported MAVLink scheme {scheme!r} in {url!r}")


@dataclass
class LinkStatus:
    """What the status line shows about the MAVLink link."""

    up: bool = False
    messages: int = 0
    outages: int = 0
    last_heartbeat_s: float | None = None

    @property
    def label(self) -> str:
        return "up" if self.up else "down"


def import_mavutil() -> Any:
    """pymavlink's mavutil with the MAVLink 2 dialects (PX4 sends v2 frames and v2-only fields).

    mavutil picks its dialect when first imported; if some other module imported it before
    ``MAVLINK20`` was set, switch it to the v2 build of the same dialect (it also reads v1).
    """
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    if not str(getattr(mavutil.mavlink, "WIRE_PROTOCOL_VERSION", "2")).startswith("2"):
        mavutil.set_dialect(mavutil.current_dialect)
    return mavutil


def open_connection(url: str) -> Any:
    """Open a pymavlink connection for `url` (import kept here: this module is the only pymavlink user)."""
    mavutil = import_mavutil()

    device, baud = pymavlink_address(url)
    kwargs: dict[str, Any] = {"source_system": 255, "source_component": 191, "autoreconnect": True}
    if baud is not None:
        kwargs["baud"] = baud
    return mavutil.mavlink_connection(device, **kwargs)


class MavlinkReader:
    """Feeds a `MissionTracker` from a MAVLink link until `stop` is set."""

    def __init__(
        self,
        url: str,
        tracker: MissionTracker,
        *,
        link_timeout_s: float = 3.0,
        poll_s: float = 0.01,
        backoff_max_s: float = 10.0,
        opener: Callable[[str], Any] = open_connection,
        on_message: Callable[[dict[str, Any], float], None] | None = None,
    ) -> None:
        pymavlink_address(url)  # fail fast on a bad URL
        self.url = url
        self.tracker = tracker
        self.status = LinkStatus()
        self.link_timeout_s = link_timeout_s
        self.poll_s = poll_s
        self.backoff_max_s = backoff_max_s
        self._opener = opener
        self._on_message = on_message
        self._outage_logged = False
        self._started_s = time.monotonic()

    async def run(self, stop: asyncio.Event) -> None:
        backoff_s = 0.5
        while not stop.is_set():
            try:
                conn = self._opener(self.url)
            except OSError as exc:
                self._mark_down(f"cannot open {self.url}: {exc}")
                await _sleep_or_stop(stop, backoff_s)
                backoff_s = min(backoff_s * 2, self.backoff_max_s)
                continue
            try:
                await self._poll(conn, stop)
                backoff_s = 0.5
            except (OSError, ConnectionError) as exc:
                self._mark_down(f"{self.url} failed: {exc}")
                await _sleep_or_stop(stop, backoff_s)
                backoff_s = min(backoff_s * 2, self.backoff_max_s)
            finally:
                try:
                    conn.close()
                except Exception:  # closing a broken socket must not mask the real error
                    pass

    async def _poll(self, conn: Any, stop: asyncio.Event) -> None:
        while not stop.is_set():
            for _ in range(500):
                msg = conn.recv_match(type=WANTED_TYPES, blocking=False)
                if msg is None:
                    break
                self._handle(msg.to_dict())
            self._check_timeout(time.monotonic())
            await asyncio.sleep(self.poll_s)

    def _handle(self, msg: dict[str, Any]) -> None:
        t_s = time.monotonic()
        self.status.messages += 1
        if is_autopilot_heartbeat(msg):
            self.status.last_heartbeat_s = t_s
            if not self.status.up:
                self.status.up = True
                if self._outage_logged:
                    log.warning("MAVLink link %s restored", self.url)
                else:
                    log.info("MAVLink link %s up", self.url)
                self._outage_logged = False
        self.tracker.update(msg, t_s)
        if self._on_message is not None:
            self._on_message(msg, t_s)

    def _check_timeout(self, now_s: float) -> None:
        last = self.status.last_heartbeat_s if self.status.last_heartbeat_s is not None else self._started_s
        if now_s - last > self.link_timeout_s and (self.status.up or not self._outage_logged):
            self._mark_down(f"no autopilot heartbeat on {self.url} for {self.link_timeout_s:.0f} s")

    def _mark_down(self, reason: str) -> None:
        if self.status.up:
            self.status.outages += 1
        self.status.up = False
        if not self._outage_logged:
            log.warning("MAVLink link lost: %s (retrying)", reason)
            self._outage_logged = True


async def _sleep_or_stop(stop: asyncio.Event, delay_s: float) -> None:
    try:
        async with asyncio.timeout(delay_s):
            await stop.wait()
    except TimeoutError:
        pass
