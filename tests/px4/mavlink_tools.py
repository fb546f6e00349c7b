"""What the PX4 tests use to watch PX4 and to break its link: a recorder on PX4's GCS link and
a UDP relay with an off switch, both with their sockets inside PX4's network namespace.

The recorder is the tests' witness: it keeps PX4's own GLOBAL_POSITION_INT, HEARTBEAT,
BATTERY_STATUS and STATUSTEXT, so a test checks what the vehicle did, not what the executor
says it did.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import socket
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from sitl.px4_sitl import Px4Sitl

ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
# PX4 custom_mode: main_mode << 16 | sub_mode << 24 (px4_custom_mode.h).
AUTO_MISSION = (4 << 16) | (4 << 24)
AUTO_RTL = (4 << 16) | (5 << 24)
AUTO_LAND = (4 << 16) | (6 << 24)


@dataclass(frozen=True)
class TrackPoint:
    """One GLOBAL_POSITION_INT as PX4 sent it (the shape `track_coverage` reads)."""

    t_s: float  # PX4's time since boot
    wall_s: float  # when the recorder received it (monotonic)
    lat_deg: float
    lon_deg: float
    relative_alt_m: float
    heading_deg: float


@dataclass(frozen=True)
class ModeChange:
    t_s: float  # wall time (monotonic) of the HEARTBEAT that showed it
    armed: bool
    custom_mode: int


@dataclass
class Record:
    track: list[TrackPoint] = field(default_factory=list)
    modes: list[ModeChange] = field(default_factory=list)
    battery: list[tuple[float, int]] = field(default_factory=list)  # (t_s, remaining %)
    texts: list[str] = field(default_factory=list)

    def arms(self) -> int:
        """How many times PX4 went from disarmed to armed."""
        count, was = 0, False
        for m in self.modes:
            count += m.armed and not was
            was = m.armed
        return count

    def ever_in(self, custom_mode: int) -> bool:
        return any(m.custom_mode == custom_mode for m in self.modes)

    def save(self, path: Path) -> None:
        """Keep the track beside the test's outputs, one JSON object per line, for a look at
        what PX4 flew when a coverage check fails."""
        path.write_text("".join(json.dumps(dataclasses.asdict(p)) + "\n" for p in self.track))


# PX4 SIH at 5× sends hundreds of datagrams a second. The default receive buffer (~200 kB, a
# few hundred datagrams) overflows whenever a reading thread waits a fraction of a second for
# the interpreter on a busy machine: the recorder's lost GLOBAL_POSITION_INT then read as holes
# in the coverage (seen in CI: 0.980 of the yard), the relay's as a link worse than the test's.
RECEIVE_BUFFER_BYTES = 16 << 20
SO_RCVBUFFORCE = 33  # Linux's (asm-generic/socket.h); Python's socket module does not name it


def _enlarge_receive_buffer(sock: socket.socket) -> None:
    try:  # root (CI, the namespace's owner) may exceed net.core.rmem_max
        sock.setsockopt(socket.SOL_SOCKET, SO_RCVBUFFORCE, RECEIVE_BUFFER_BYTES)
    except PermissionError:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER_BYTES)


class Recorder:
    """Listens on PX4's GCS link (udp 14550 in its namespace) on a thread of its own."""

    def __init__(self, px4: Px4Sitl) -> None:
        self.record = Record()
        self._px4 = px4
        self._stop = threading.Event()
        self._conn = px4.call(mavutil.mavlink_connection, f"udpin:127.0.0.1:{px4.gcs_port}",
                              source_system=254, dialect="common")
        _enlarge_receive_buffer(self._conn.port)
        self._thread = threading.Thread(target=self._run, name="px4-recorder", daemon=True)
        self._lock = threading.Lock()

    def __enter__(self) -> Recorder:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self._conn.close()

    def snapshot(self) -> Record:
        with self._lock:
            r = self.record
            return Record(list(r.track), list(r.modes), list(r.battery), list(r.texts))

    def wait_for(self, predicate, timeout_s: float) -> Record:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            snap = self.snapshot()
            if predicate(snap):
                return snap
            time.sleep(0.1)
        raise AssertionError(f"PX4 telemetry never showed it within {timeout_s:g} s")

    def _run(self) -> None:
        last_mode: tuple[bool, int] | None = None
        while not self._stop.is_set():
            msg = self._conn.recv_match(blocking=True, timeout=0.5)
            if msg is None or msg.get_srcSystem() != 1 or msg.get_srcComponent() != 1:
                continue  # PX4's autopilot is system 1, component 1
            kind = msg.get_type()
            with self._lock:
                if kind == "GLOBAL_POSITION_INT":
                    self.record.track.append(TrackPoint(
                        msg.time_boot_ms / 1000.0, time.monotonic(), msg.lat / 1e7, msg.lon / 1e7,
                        msg.relative_alt / 1000.0,
                        msg.hdg / 100.0 if msg.hdg != 65535 else 0.0))
                elif kind == "HEARTBEAT" and msg.autopilot == mavlink.MAV_AUTOPILOT_PX4:
                    mode = (bool(msg.base_mode & ARMED), int(msg.custom_mode))
                    if mode != last_mode:
                        self.record.modes.append(ModeChange(time.monotonic(), *mode))
                        last_mode = mode
                elif kind == "BATTERY_STATUS":
                    self.record.battery.append((time.monotonic(), int(msg.battery_remaining)))
                elif kind == "STATUSTEXT":
                    self.record.texts.append(msg.text)


class Relay:
    """A UDP relay between PX4's API link and one client, inside PX4's namespace.

    PX4 sends to `px4_side_port` (where a client would normally listen); the relay forwards
    to the client on `client_port` and the client's answers back to PX4. `cut()` drops
    everything both ways until `restore()`.
    """

    def __init__(self, px4: Px4Sitl, px4_side_port: int, client_port: int) -> None:
        self.client_port = client_port
        self.dropped = 0
        self._open = threading.Event()
        self._open.set()
        self._stop = threading.Event()
        self._px4_sock = px4.call(_udp_socket, px4_side_port)
        self._client_sock = px4.call(_udp_socket, 0)
        self._px4_addr: tuple[str, int] | None = None
        self._threads = [threading.Thread(target=self._pump, args=(True,), daemon=True),
                         threading.Thread(target=self._pump, args=(False,), daemon=True)]

    def cut(self) -> None:
        self._open.clear()

    def restore(self) -> None:
        self._open.set()

    def __enter__(self) -> Relay:
        for t in self._threads:
            t.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2)
        for s in (self._px4_sock, self._client_sock):
            s.close()

    def _pump(self, from_px4: bool) -> None:
        src = self._px4_sock if from_px4 else self._client_sock
        while not self._stop.is_set():
            try:
                data, addr = src.recvfrom(65535)
            except (TimeoutError, socket.timeout):
                continue
            except OSError:
                return
            if from_px4:
                self._px4_addr = addr
            if not self._open.is_set():
                self.dropped += 1
                continue
            with contextlib.suppress(OSError):
                if from_px4:
                    self._client_sock.sendto(data, ("127.0.0.1", self.client_port))
                elif self._px4_addr is not None:
                    self._px4_sock.sendto(data, self._px4_addr)


def _udp_socket(port: int) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    _enlarge_receive_buffer(s)
    s.bind(("127.0.0.1", port))
    s.settimeout(0.5)
    return s
