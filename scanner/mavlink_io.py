"""The pymavlink edge: read an autopilot's telemetry link without blocking the event loop.

`MavlinkReader.run` polls a pymavlink connection with ``recv_msg`` (non-blocking; at most
`MAX_MESSAGES_PER_POLL` messages per poll, so a flood cannot starve the event loop) and feeds
every tracked message, stamped with `time.monotonic()`, to a `MissionTracker` — but only the
messages of one autopilot (`scanner.telemetry.SenderLock`: the ``--sysid``/``--compid`` given,
else the first autopilot HEARTBEAT). Messages from any other sender are ignored and counted,
and each new such sender is logged once. Undecodable bytes (pymavlink's BAD_DATA) and messages
with malformed fields are dropped and counted, logged once per kind; neither ends telemetry.
The link is "up" while the autopilot's HEARTBEATs arrive at least every `link_timeout_s`; a
silent or failing link is logged once when it goes down and once when it comes back, never per
message, and a connection that raises is reopened with exponential backoff
(`yardcore.retry.Backoff`, 0.5 s doubling to `backoff_max_s`). Opening runs in a
worker thread under `open_timeout_s` (a TCP connect gets the same timeout), so no network wait
is unbounded.

Connection strings follow MAVSDK's URL style (``udpin://127.0.0.1:14550``, ``udpout://host:port``,
``tcp://host:port``, ``serial:///dev/ttyACM0:57600``) or pymavlink's own (``udpin:127.0.0.1:14550``).
An empty host means 127.0.0.1: listening on every interface (``udpin://0.0.0.0:14550``), where
any host on the network can send telemetry, must be asked for.
"""

from __future__ import annotations

import asyncio
import logging
import os
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from scanner.errors import BadParameter
from scanner.telemetry import Admit, BadMessage, MissionTracker, SenderLock, is_autopilot_heartbeat
from yardcore.retry import Backoff, sleep_unless_stopped

log = logging.getLogger(__name__)

WANTED_TYPES = frozenset({
    "HEARTBEAT", "EXTENDED_SYS_STATE", "MISSION_CURRENT", "MISSION_ITEM_REACHED",
    "GLOBAL_POSITION_INT", "ATTITUDE",
})
LOOPBACK = "127.0.0.1"
OPEN_TIMEOUT_S = 10.0
REOPEN_FIRST_S = 0.5  # the first pause before reopening a failed link
MAX_MESSAGES_PER_POLL = 500
MAX_SENDERS_LOGGED = 16  # a spoofer cycling through ids gets this many log lines, then one more


class MavlinkUrlError(BadParameter):
    """A `--mavlink` connection string that cannot be understood."""


def pymavlink_address(url: str) -> tuple[str, int | None]:
    """(pymavlink device string, baud or None) for a MAVSDK-style or pymavlink-style URL.

    An empty host becomes 127.0.0.1 (pymavlink would bind ``''``: every interface)."""
    if "://" not in url:
        scheme, _, rest = url.partition(":")
        if scheme not in ("udpin", "udpout", "udp", "tcp", "tcpin"):
            raise MavlinkUrlError(f"unsupported MAVLink connection {url!r} (use udpin://HOST:PORT, "
                                  "udpout://HOST:PORT, tcp://HOST:PORT or serial:///dev/X:BAUD)")
        return f"{scheme}:{_host_port(url, rest)}", None
    scheme, rest = url.split("://", 1)
    if scheme in ("udpin", "udpout", "tcp", "tcpin"):
        return f"{scheme}:{_host_port(url, rest)}", None
    if scheme == "udp":  # MAVSDK 1.x spelling of udpin
        return f"udpin:{_host_port(url, rest)}", None
    if scheme == "serial":
        device, _, baud = rest.rpartition(":")
        if not device or not baud.isdigit():
            raise MavlinkUrlError(f"serial connection {url!r} must look like serial:///dev/ttyACM0:57600")
        return device, int(baud)
    raise MavlinkUrlError(f"unsupported MAVLink scheme {scheme!r} in {url!r}")


def _host_port(url: str, rest: str) -> str:
    host, _, port = rest.rpartition(":")
    if not port.isdigit() or not 0 < int(port) < 65536:
        raise MavlinkUrlError(f"MAVLink connection {url!r} needs a port")
    return f"{host or LOOPBACK}:{port}"


@dataclass
class LinkStatus:
    """What the status line shows about the MAVLink link."""

    up: bool = False
    messages: int = 0  # taken from the autopilot
    outages: int = 0
    last_heartbeat_s: float | None = None
    locked: tuple[int, int] | None = None  # the autopilot's (system, component)
    ignored: int = 0  # messages from other senders
    malformed: int = 0  # messages dropped for their fields, plus undecodable data
    bad_data: int = 0  # of which undecodable (BAD_DATA, decoder errors)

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


def open_connection(url: str, timeout_s: float = OPEN_TIMEOUT_S) -> Any:
    """Open a pymavlink connection for `url` (import kept here: this module is the only pymavlink user).

    Blocking (a TCP connect waits up to `timeout_s`): `MavlinkReader` calls it in a worker thread."""
    mavutil = import_mavutil()

    device, baud = pymavlink_address(url)
    ids = {"source_system": 255, "source_component": 191}
    if device.startswith("tcp:"):
        return _tcp_link_class(mavutil)(device[4:], timeout_s, **ids)
    kwargs: dict[str, Any] = {**ids, "autoreconnect": True}
    if baud is not None:
        kwargs["baud"] = baud
    return mavutil.mavlink_connection(device, **kwargs)


_TCP_LINK: Any = None


def _tcp_link_class(mavutil: Any) -> Any:
    """pymavlink's TCP link with a connect timeout and one attempt, and a peer that closes or
    resets raised as `ConnectionError` (the reader reopens it with backoff). pymavlink's own
    would reconnect inside ``recv``: a blocking connect without timeout, retried with
    ``time.sleep`` and ``print`` on the event loop's thread."""
    global _TCP_LINK
    if _TCP_LINK is None:
        class TcpLink(mavutil.mavtcp):  # type: ignore[name-defined,misc]
            def __init__(self, device: str, timeout_s: float, **kwargs: Any) -> None:
                self.connect_timeout_s = timeout_s
                super().__init__(device, autoreconnect=False, retries=0, **kwargs)

            def do_connect(self) -> None:
                self.port = socket.create_connection(self.destination_addr, timeout=self.connect_timeout_s)
                self.port.setblocking(False)
                self.port.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

            def handle_disconnect(self) -> None:
                raise ConnectionResetError("the peer reset the TCP connection")

            def handle_eof(self) -> None:
                raise ConnectionAbortedError("the peer closed the TCP connection")

            def reconnect(self) -> None:
                raise ConnectionError("the TCP connection is closed")

        _TCP_LINK = TcpLink
    return _TCP_LINK


class MavlinkReader:
    """Feeds a `MissionTracker` from one autopilot on a MAVLink link until `stop` is set."""

    def __init__(
        self,
        url: str,
        tracker: MissionTracker,
        *,
        sysid: int | None = None,
        compid: int | None = None,
        link_timeout_s: float = 3.0,
        poll_s: float = 0.01,
        backoff_max_s: float = 10.0,
        open_timeout_s: float = OPEN_TIMEOUT_S,
        opener: Callable[[str], Any] = open_connection,
        on_message: Callable[[dict[str, Any], float], None] | None = None,
    ) -> None:
        pymavlink_address(url)  # fail fast on a bad URL
        self.url = url
        self.tracker = tracker
        self.lock = SenderLock(sysid, compid)
        self.status = LinkStatus(locked=self.lock.locked)
        self.link_timeout_s = link_timeout_s
        self.poll_s = poll_s
        self.backoff = Backoff(min(REOPEN_FIRST_S, backoff_max_s), backoff_max_s)
        self.open_timeout_s = open_timeout_s
        self._opener = opener
        self._on_message = on_message
        self._outage_logged = False
        self._malformed_logged: set[str] = set()
        self._started_s = time.monotonic()

    async def run(self, stop: asyncio.Event) -> None:
        self._warn_if_open_to_the_network()
        failures = 0  # openings or links in a row that failed
        while not stop.is_set():
            try:
                conn = await self._open(stop)
            except OSError as exc:
                self._mark_down(f"cannot open {self.url}: {exc}")
                failures += 1
                await sleep_unless_stopped(stop, self.backoff.delay_s(failures))
                continue
            if conn is None:
                return
            heard_before = self.status.messages
            try:
                await self._poll(conn, stop)
                failures = 0
            except OSError as exc:  # ConnectionError included
                self._mark_down(f"{self.url} failed: {exc}")
                # A link that carried the autopilot's messages worked: its loss starts the
                # schedule afresh, so a drop after hours of flight is retried at once.
                failures = 1 if self.status.messages > heard_before else failures + 1
                await sleep_unless_stopped(stop, self.backoff.delay_s(failures))
            finally:
                try:
                    conn.close()
                except Exception:  # closing a broken socket must not mask the real error
                    pass

    async def _open(self, stop: asyncio.Event) -> Any:
        """The opener's connection, opened in a worker thread; None if `stop` came first, OSError
        after `open_timeout_s` (a connection that still arrives later is closed)."""
        future = asyncio.get_running_loop().run_in_executor(None, self._opener, self.url)
        stopped = asyncio.ensure_future(stop.wait())
        try:
            async with asyncio.timeout(self.open_timeout_s):
                await asyncio.wait((future, stopped), return_when=asyncio.FIRST_COMPLETED)
        except TimeoutError:
            pass
        except asyncio.CancelledError:
            future.add_done_callback(_close_late)
            raise
        finally:
            stopped.cancel()
        if future.done():
            return future.result()
        future.add_done_callback(_close_late)
        if stop.is_set():
            return None
        raise TimeoutError(f"no connection after {self.open_timeout_s:g} s")

    async def _poll(self, conn: Any, stop: asyncio.Event) -> None:
        while not stop.is_set():
            for _ in range(MAX_MESSAGES_PER_POLL):
                try:
                    msg = conn.recv_msg()
                except OSError:
                    raise
                except Exception as exc:  # pymavlink choking on hostile bytes must not end telemetry
                    self._bad_data(f"{type(exc).__name__}: {exc}")
                    break
                if msg is None:
                    break
                self._receive(msg)
            self._check_timeout(time.monotonic())
            await asyncio.sleep(self.poll_s)

    def _receive(self, msg: Any) -> None:
        """One pymavlink message: BAD_DATA counted, other senders' ignored, the autopilot's handled."""
        kind = msg.get_type()
        if kind == "BAD_DATA":
            self._bad_data("undecodable bytes (BAD_DATA)")
            return
        fields = msg.to_dict() if kind in WANTED_TYPES else {"mavpackettype": kind}
        sender = (msg.get_srcSystem(), msg.get_srcComponent())
        verdict = self.lock.admit(fields, sender)
        self.status.ignored = self.lock.ignored
        if verdict is Admit.NEW_FOREIGN:
            self._log_foreign(sender, kind)
        elif verdict is Admit.LOCKED:
            self.status.locked = self.lock.locked
            log.info("MAVLink: following the autopilot system %d component %d on %s", *sender, self.url)
        if verdict in (Admit.ACCEPT, Admit.LOCKED) and kind in WANTED_TYPES:
            self._handle(fields)

    def _handle(self, msg: dict[str, Any]) -> None:
        t_s = time.monotonic()
        try:
            self.tracker.update(msg, t_s)
        except Exception as exc:  # BadMessage; anything else is a bug, but one message must not end telemetry
            self.status.malformed += 1
            kind = str(msg.get("mavpackettype"))
            if kind not in self._malformed_logged:
                self._malformed_logged.add(kind)
                log.warning("MAVLink: dropped a malformed %s from the autopilot: %s "
                            "(further malformed %s messages are only counted)", kind, exc, kind,
                            exc_info=not isinstance(exc, BadMessage))
            return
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
        if self._on_message is not None:
            self._on_message(msg, t_s)

    def _bad_data(self, what: str) -> None:
        self.status.bad_data += 1
        self.status.malformed += 1
        if self.status.bad_data == 1:
            log.warning("MAVLink: %s on %s dropped (further undecodable data is only counted)", what, self.url)

    def _log_foreign(self, sender: tuple[int, int], kind: str) -> None:
        n = len(self.lock.foreign)
        if n > MAX_SENDERS_LOGGED + 1:
            return
        if n == MAX_SENDERS_LOGGED + 1:
            log.warning("MAVLink: more than %d other senders on %s; further ones are only counted",
                        MAX_SENDERS_LOGGED, self.url)
            return
        locked = ("system %d component %d" % self.lock.locked if self.lock.locked is not None
                  else "none yet")
        log.warning("MAVLink: ignoring system %d component %d (first message %s) on %s: not the autopilot "
                    "(following %s); its messages are only counted", *sender, kind, self.url, locked)

    def _warn_if_open_to_the_network(self) -> None:
        device, _ = pymavlink_address(self.url)
        scheme, _, rest = device.partition(":")
        host = rest.rpartition(":")[0]
        if scheme in ("udpin", "udp", "tcpin") and not (host.startswith("127.") or host == "localhost"):
            log.warning("MAVLink: listening on %s, reachable from the network; %s", self.url,
                        f"only system {self.lock.sysid} is followed" if self.lock.sysid is not None
                        else "the first autopilot heard is followed (pass --sysid to choose it)")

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


def _close_late(future: asyncio.Future) -> None:
    """Close a connection whose opening outlived its timeout."""
    if future.cancelled() or future.exception() is not None:
        return
    try:
        future.result().close()
    except Exception:
        pass

