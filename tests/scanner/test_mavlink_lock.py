"""One autopilot among other MAVLink senders, and telemetry that survives bad messages.

Real pymavlink senders on 127.0.0.1 play our autopilot (system 1), a second drone (system 2) and
a ground station (system 255, MAV_AUTOPILOT_INVALID); the daemon must follow only ours, count the
others, and keep taking good messages after garbage datagrams, truncated frames and messages
with malformed fields."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import os
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from scanner import mavlink_io
from scanner.cli import main as yard_scan
from scanner.daemon import Daemon
from scanner.daemon_config import DaemonConfig, MavlinkConfig, OutputConfig
from scanner.errors import BadParameter
from scanner.mavlink_io import MavlinkReader, import_mavutil
from scanner.status import DaemonCounters, StatusView, format_status
from scanner.telemetry import Admit, BadMessage, MissionTracker, SenderLock
from tests.scanner.test_daemon import FakeCore, LiveSource, write_json

PX4_AUTO_MISSION = (4 << 16) | (4 << 24)
PX4_AUTO_RTL = (4 << 16) | (5 << 24)
MAV_TYPE_QUADROTOR, MAV_TYPE_GCS = 2, 6
MAV_AUTOPILOT_PX4, MAV_AUTOPILOT_INVALID = 12, 8
OURS = {"lat": 47.0, "seq": 3, "hdg_cdeg": 9000}
THEIRS = {"lat": 48.0, "seq": 7, "hdg_cdeg": 27000}


def link(port: int, sysid: int, compid: int = 1) -> Any:
    return import_mavutil().mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=sysid,
                                               source_component=compid)


def send_vehicle(conn: Any, lat: float, seq: int, hdg_cdeg: int, *, armed: bool = True,
                 mode: int = PX4_AUTO_MISSION) -> None:
    """One PX4-like burst: what `MissionTracker` consumes."""
    m = conn.mav
    ms = int(time.monotonic() * 1000) % 2**31
    m.heartbeat_send(MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4, 0x81 if armed else 0x01, mode, 4)
    m.extended_sys_state_send(0, 2)  # in the air
    m.mission_current_send(seq, total=10)
    m.mission_item_reached_send(seq - 1)
    m.global_position_int_send(ms, round(lat * 1e7), round(8.0 * 1e7), 520_000, 20_000, 0, 0, 0, hdg_cdeg)
    m.attitude_send(ms, 0.0, 0.0, math.radians(hdg_cdeg / 100.0), 0.0, 0.0, 0.0)


async def keep_sending(stop: asyncio.Event, send: Callable[[int], None], period_s: float = 0.02) -> None:
    k = 0
    while not stop.is_set():
        send(k)
        k += 1
        await asyncio.sleep(period_s)


async def until(condition: Callable[[], bool], timeout_s: float = 15.0) -> None:
    async with asyncio.timeout(timeout_s):
        while not condition():
            await asyncio.sleep(0.02)


# ---- the lock, pure --------------------------------------------------------------------------

HB_PX4 = {"mavpackettype": "HEARTBEAT", "type": MAV_TYPE_QUADROTOR, "autopilot": MAV_AUTOPILOT_PX4}
HB_GCS = {"mavpackettype": "HEARTBEAT", "type": MAV_TYPE_GCS, "autopilot": MAV_AUTOPILOT_INVALID}
POS = {"mavpackettype": "GLOBAL_POSITION_INT"}


def test_the_lock_takes_the_first_autopilot_heartbeat_and_counts_every_other_sender() -> None:
    lock = SenderLock()
    assert lock.admit(HB_GCS, (255, 190)) is Admit.NEW_FOREIGN  # a GCS is never the autopilot
    assert lock.admit(POS, (1, 1)) is Admit.WAITING  # may be ours, but not known yet
    assert lock.admit(HB_PX4, (1, 1)) is Admit.LOCKED and lock.locked == (1, 1)
    assert lock.admit(POS, (1, 1)) is Admit.ACCEPT
    assert lock.admit(HB_PX4, (2, 1)) is Admit.NEW_FOREIGN
    assert lock.admit(POS, (2, 1)) is Admit.IGNORED
    assert lock.admit(POS, (1, 154)) is Admit.NEW_FOREIGN  # another component of our system
    assert lock.admit(HB_GCS, (255, 190)) is Admit.IGNORED
    assert (lock.ignored, lock.waiting) == (5, 1)


def test_a_given_sysid_and_compid_lock_at_once() -> None:
    lock = SenderLock(sysid=1)
    assert lock.admit(HB_PX4, (2, 1)) is Admit.NEW_FOREIGN and lock.locked is None
    assert lock.admit(HB_PX4, (1, 1)) is Admit.LOCKED
    both = SenderLock(sysid=3, compid=1)
    assert both.locked == (3, 1) and both.admit(POS, (3, 1)) is Admit.ACCEPT
    with pytest.raises(BadParameter):
        SenderLock(sysid=0)


@pytest.mark.parametrize("msg", [
    {"mavpackettype": "MISSION_CURRENT", "seq": 60000, "total": 10},
    {"mavpackettype": "MISSION_CURRENT", "seq": None, "total": 10},
    {"mavpackettype": "MISSION_CURRENT", "seq": "4"},
    {"mavpackettype": "MISSION_CURRENT"},
    {"mavpackettype": "MISSION_ITEM_REACHED", "seq": 4.0},
    {"mavpackettype": "MISSION_ITEM_REACHED", "seq": 11},  # past the mission's 10 items
    {"mavpackettype": "GLOBAL_POSITION_INT", "lat": 950_000_000, "lon": 80_000_000, "alt": 0, "relative_alt": 0},
    {"mavpackettype": "GLOBAL_POSITION_INT", "lat": 470_000_000, "lon": 80_000_000, "alt": 0,
     "relative_alt": 0, "hdg": 36000},
    {"mavpackettype": "GLOBAL_POSITION_INT", "lat": 470_000_000, "lon": 80_000_000, "alt": 0},
    {"mavpackettype": "ATTITUDE", "roll": 0.0, "pitch": 0.0, "yaw": float("nan")},
    {"mavpackettype": "ATTITUDE", "roll": 0.0, "pitch": 2.0, "yaw": 0.0},
    {"mavpackettype": "HEARTBEAT", "type": 2, "autopilot": 12, "base_mode": "armed", "custom_mode": 0},
    {"mavpackettype": "EXTENDED_SYS_STATE", "landed_state": -1},
])
def test_a_malformed_message_is_refused_and_leaves_the_state(msg: dict) -> None:
    tracker = MissionTracker()
    tracker.update({"mavpackettype": "MISSION_CURRENT", "seq": 3, "total": 10}, 1.0)
    tracker.update({"mavpackettype": "GLOBAL_POSITION_INT", "lat": 470_000_000, "lon": 80_000_000,
                    "alt": 520_000, "relative_alt": 20_000, "hdg": 9000}, 1.1)
    before, samples = tracker.state, len(tracker)
    with pytest.raises(BadMessage):
        tracker.update(msg, 2.0)
    assert tracker.state == before and len(tracker) == samples


def test_the_status_line_shows_what_the_link_dropped() -> None:
    view = StatusView(1.0, DaemonCounters(), 0, 0, None, None, None, "up", "up", "off",
                      mavlink_ignored=120, mavlink_malformed=2)
    assert "mavlink up (120 ignored, 2 malformed)" in format_status(view)
    assert "mavlink up, upload" in format_status(StatusView(1.0, DaemonCounters(), 0, 0, None, None, None,
                                                            "up", "up", "off"))


def test_yard_scan_run_listens_on_loopback_and_takes_sysid(capsys) -> None:
    from scanner.cli import build_parser

    args = build_parser().parse_args(["run", "--source", "x", "--sysid", "7", "--compid", "1"])
    assert args.mavlink == "udpin://127.0.0.1:14550" and (args.sysid, args.compid) == (7, 1)
    assert yard_scan(["run", "--source", "x", "--mavlink", "none", "--sysid", "0"]) == 2
    assert "sysid must lie in 1..255" in capsys.readouterr().err


# ---- the daemon among other senders, over loopback --------------------------------------------

def assert_keyed_to_ours(core: FakeCore, twin: dict) -> None:
    flown = [p for p in core.poses if p is not None and p.lat is not None]
    assert len(flown) >= 10, len(core.poses)
    assert all(p.lat == pytest.approx(47.0) and p.heading_deg == pytest.approx(90.0) for p in flown)
    assert {(p.sortie, p.waypoint) for p in core.poses if p is not None} == {(1, 3)}
    assert {tuple(w) for p in twin["products"] for w in p["seen_at"]} == {(1, 3)}
    assert twin["daemon"]["sortie"] == 1


@dataclass
class AmongSenders:
    """A daemon with a fake core listening on loopback, and the links of our autopilot (system 1)
    and of a second drone (system 2) to send to it; `senders` stops every `keep_sending`."""

    daemon: Daemon
    core: FakeCore
    ours: Any
    theirs: Any
    senders: asyncio.Event = field(default_factory=asyncio.Event)


@pytest.fixture
def among_senders(tmp_path: Path, udp_port: int):
    """`make(sysid=, status_s=, on_status=)` builds an `AmongSenders`; its links close at teardown."""
    made: list[AmongSenders] = []

    def make(*, sysid: int | None = None, status_s: float = 1.0,
             on_status: Callable[[str], None] | None = None) -> AmongSenders:
        config = DaemonConfig(OutputConfig(tmp_path / "twin.json", snapshot_s=60.0, status_s=status_s),
                              mavlink=MavlinkConfig(url=f"udpin://127.0.0.1:{udp_port}", sysid=sysid))
        core = FakeCore()
        daemon = Daemon(config, LiveSource({"product": 1}, period_s=0.02), core, write_twin=write_json,
                        on_status=on_status)
        made.append(AmongSenders(daemon, core, link(udp_port, 1), link(udp_port, 2)))
        return made[-1]

    yield make
    for scene in made:
        scene.ours.close()
        scene.theirs.close()


@pytest.mark.timeout(60)
async def test_a_second_drone_moves_neither_the_pose_nor_the_mission_keying(among_senders, caplog) -> None:
    caplog.set_level(logging.INFO, logger="scanner.mavlink_io")
    lines: list[str] = []
    scene = among_senders(status_s=0.1, on_status=lines.append)
    daemon, core = scene.daemon, scene.core
    async with asyncio.timeout(45):
        async with asyncio.TaskGroup() as tg:
            task = tg.create_task(daemon.run(install_signals=False))
            await asyncio.sleep(0.3)
            tg.create_task(keep_sending(scene.senders, lambda k: send_vehicle(scene.ours, **OURS)))
            await until(lambda: daemon.tracker.state.has_position)
            # another PX4 on the network: elsewhere, on another mission item, arming and disarming
            tg.create_task(keep_sending(scene.senders,
                                        lambda k: send_vehicle(scene.theirs, **THEIRS, armed=k % 2 == 0)))
            await until(lambda: daemon.mavlink.status.ignored > 100 and len(core.poses) > 40)
            scene.senders.set()
            daemon.request_stop()
    twin = task.result()
    assert daemon.mavlink.status.locked == (1, 1) and daemon.mavlink.status.ignored > 100
    assert_keyed_to_ours(core, twin)
    assert daemon.tracker.state.mission_seq == 3 and daemon.tracker.state.lat_deg == pytest.approx(47.0)
    assert any("ignored)" in line and "mavlink up (" in line for line in lines), lines[-1]
    foreign = [r for r in caplog.records if "ignoring system 2 component 1" in r.getMessage()]
    assert len(foreign) == 1 and foreign[0].levelno == logging.WARNING


@pytest.mark.timeout(60)
async def test_sysid_picks_our_autopilot_even_when_another_is_heard_first(among_senders) -> None:
    scene = among_senders(sysid=1)
    daemon, core = scene.daemon, scene.core
    async with asyncio.timeout(45):
        async with asyncio.TaskGroup() as tg:
            task = tg.create_task(daemon.run(install_signals=False))
            await asyncio.sleep(0.3)
            tg.create_task(keep_sending(scene.senders, lambda k: send_vehicle(scene.theirs, **THEIRS)))
            await until(lambda: daemon.mavlink.status.ignored > 30)
            assert daemon.mavlink.status.locked is None and not daemon.tracker.state.has_position
            tg.create_task(keep_sending(scene.senders, lambda k: send_vehicle(scene.ours, **OURS)))
            await until(lambda: len(core.poses) > 40)
            scene.senders.set()
            daemon.request_stop()
    assert daemon.mavlink.status.locked == (1, 1)
    assert_keyed_to_ours(core, task.result())


@pytest.mark.timeout(60)
async def test_without_sysid_the_first_autopilot_heard_is_followed(udp_port: int) -> None:
    """Why --sysid exists: the automatic lock cannot tell which PX4 is ours."""
    tracker = MissionTracker()
    reader = MavlinkReader(f"udpin://127.0.0.1:{udp_port}", tracker)
    ours, theirs = link(udp_port, 1), link(udp_port, 2)
    stop, senders = asyncio.Event(), asyncio.Event()
    async with asyncio.timeout(30):
        async with asyncio.TaskGroup() as tg:
            tg.create_task(reader.run(stop))
            await asyncio.sleep(0.2)
            tg.create_task(keep_sending(senders, lambda k: send_vehicle(theirs, **THEIRS)))
            await until(lambda: reader.status.locked is not None)
            tg.create_task(keep_sending(senders, lambda k: send_vehicle(ours, **OURS)))
            await until(lambda: reader.status.ignored > 30)
            senders.set()
            stop.set()
    ours.close()
    theirs.close()
    assert reader.status.locked == (2, 1) and tracker.state.lat_deg == pytest.approx(48.0)


@pytest.mark.timeout(60)
async def test_a_ground_station_heard_first_is_not_locked_onto(udp_port: int) -> None:
    tracker = MissionTracker()
    reader = MavlinkReader(f"udpin://127.0.0.1:{udp_port}", tracker)
    gcs, ours = link(udp_port, 255, 190), link(udp_port, 1)

    def send_gcs(k: int) -> None:  # a GCS heartbeat, and a spoofed position and mission item with it
        gcs.mav.heartbeat_send(MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, 0, 0, 0)
        gcs.mav.global_position_int_send(k, round(10.0 * 1e7), round(10.0 * 1e7), 0, 50_000, 0, 0, 0, 0)
        gcs.mav.mission_current_send(9, total=10)

    stop, senders = asyncio.Event(), asyncio.Event()
    async with asyncio.timeout(30):
        async with asyncio.TaskGroup() as tg:
            tg.create_task(reader.run(stop))
            await asyncio.sleep(0.2)
            tg.create_task(keep_sending(senders, send_gcs))
            await until(lambda: reader.status.ignored > 20)
            assert reader.status.locked is None and not reader.status.up and not tracker.state.has_position
            tg.create_task(keep_sending(senders, lambda k: send_vehicle(ours, **OURS)))
            await until(lambda: reader.status.up and tracker.state.has_position)
            gcs_ignored = reader.status.ignored
            await until(lambda: reader.status.ignored > gcs_ignored + 30)  # the GCS keeps talking
            senders.set()
            stop.set()
    gcs.close()
    ours.close()
    s = tracker.state
    assert reader.status.locked == (1, 1)
    assert (s.lat_deg, s.mission_seq, s.rel_alt_m) == (pytest.approx(47.0), 3, pytest.approx(20.0))


# ---- malformed and truncated messages -----------------------------------------------------------

@pytest.mark.timeout(60)
async def test_garbage_truncated_and_malformed_messages_do_not_stop_telemetry(udp_port: int, caplog) -> None:
    caplog.set_level(logging.INFO, logger="scanner.mavlink_io")
    mavlink = import_mavutil().mavlink
    tracker = MissionTracker()
    reader = MavlinkReader(f"udpin://127.0.0.1:{udp_port}", tracker)
    ours = link(udp_port, 1)
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    encoder = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    position = encoder.global_position_int_encode(1, 470_000_000, 80_000_000, 520_000, 20_000, 0, 0, 0, 9000)
    packet = position.pack(encoder)
    bad_crc = packet[:-2] + bytes([packet[-2] ^ 0xFF, packet[-1]])
    stop = asyncio.Event()

    async def until_sent(send: Callable[[], None], condition: Callable[[], bool]) -> None:
        async with asyncio.timeout(15):
            while not condition():
                send()
                await asyncio.sleep(0.05)

    async with asyncio.timeout(45):
        async with asyncio.TaskGroup() as tg:
            task = tg.create_task(reader.run(stop))
            await asyncio.sleep(0.2)
            await until_sent(lambda: send_vehicle(ours, **OURS), lambda: tracker.state.mission_seq == 3)
            for datagram in (os.urandom(64), b"\xfd\x09", packet[: len(packet) // 2], bad_crc,
                             b"\xfe" + os.urandom(30), b"\x00" * 300):
                raw.sendto(datagram, ("127.0.0.1", udp_port))
            # good messages after the garbage still arrive (the parser resynchronises)
            await until_sent(lambda: send_vehicle(ours, **OURS, mode=PX4_AUTO_RTL),
                             lambda: tracker.state.mode == "AUTO.RTL")
            assert reader.status.bad_data > 0
            ours.mav.mission_current_send(60000, total=10)  # an absurd mission item
            ours.mav.global_position_int_send(2, 950_000_000, 80_000_000, 520_000, 20_000, 0, 0, 0, 9000)  # lat 95°
            ours.mav.attitude_send(2, 0.0, 0.0, float("nan"), 0.0, 0.0, 0.0)
            # the same socket, so these come after the three malformed ones
            await until_sent(lambda: ours.mav.heartbeat_send(MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4, 0x81,
                                                             PX4_AUTO_MISSION, 4),
                             lambda: tracker.state.mode == "AUTO.MISSION")
            s = tracker.state
            assert (s.mission_seq, s.lat_deg, s.heading_deg) == (3, pytest.approx(47.0), pytest.approx(90.0))
            assert reader.status.malformed - reader.status.bad_data == 3
            await until_sent(lambda: send_vehicle(ours, lat=47.5, seq=4, hdg_cdeg=18000),
                             lambda: tracker.state.mission_seq == 4)
            assert not task.done()
            stop.set()
    ours.close()
    raw.close()
    s = tracker.state
    assert (s.lat_deg, s.heading_deg, s.last_reached_seq) == (pytest.approx(47.5), pytest.approx(180.0), 3)
    assert reader.status.up and reader.status.outages == 0
    dropped = [r.getMessage() for r in caplog.records if "malformed" in r.getMessage()]
    assert len(dropped) == 3 and any("MISSION_CURRENT.seq = 60000" in m for m in dropped), dropped
    assert sum("undecodable" in r.getMessage() for r in caplog.records) == 1


class FakeMessage:
    """What pymavlink hands over, with fields no decoder would produce."""

    def __init__(self, fields: dict[str, Any], sender: tuple[int, int] = (1, 1)) -> None:
        self.fields, self.sender = fields, sender

    def get_type(self) -> str:
        return self.fields["mavpackettype"]

    def get_srcSystem(self) -> int:
        return self.sender[0]

    def get_srcComponent(self) -> int:
        return self.sender[1]

    def to_dict(self) -> dict[str, Any]:
        return dict(self.fields)


class FakeConnection:
    def __init__(self, script: list[Any]) -> None:
        self.script = script

    def recv_msg(self) -> FakeMessage | None:
        if not self.script:
            return None
        item = self.script.pop(0)
        if isinstance(item, Exception):
            raise item
        return item

    def close(self) -> None:
        pass


@pytest.mark.timeout(30)
async def test_wrongly_typed_fields_and_decoder_errors_are_dropped() -> None:
    heartbeat = {"mavpackettype": "HEARTBEAT", "type": 2, "autopilot": 12, "base_mode": 0x81,
                 "custom_mode": PX4_AUTO_MISSION}
    script: list[Any] = [
        FakeMessage(heartbeat),
        FakeMessage({"mavpackettype": "MISSION_CURRENT", "seq": None, "total": 10}),
        FakeMessage({"mavpackettype": "MISSION_ITEM_REACHED", "seq": "2"}),
        FakeMessage({"mavpackettype": "GLOBAL_POSITION_INT", "lat": 1}),
        ValueError("pymavlink choked"),
        FakeMessage({"mavpackettype": "MISSION_CURRENT", "seq": 2, "total": 10}),
    ]
    tracker = MissionTracker()
    reader = MavlinkReader("udpin://127.0.0.1:9", tracker, opener=lambda url: FakeConnection(script))
    stop = asyncio.Event()
    async with asyncio.timeout(20):
        async with asyncio.TaskGroup() as tg:
            task = tg.create_task(reader.run(stop))
            await until(lambda: tracker.state.mission_seq == 2 or task.done())
            stop.set()
    assert (reader.status.malformed, reader.status.bad_data) == (4, 1)
    assert tracker.state.armed and tracker.state.lat_deg is None


async def test_a_link_that_cannot_be_opened_is_retried_after_0_5_s_doubling_to_10_s(monkeypatch) -> None:
    pauses: list[float] = []

    async def pause(stop: asyncio.Event, delay_s: float) -> bool:
        pauses.append(delay_s)
        if len(pauses) == 7:
            stop.set()
        return stop.is_set()

    def refuse(url: str) -> Any:
        raise ConnectionRefusedError("refused")

    monkeypatch.setattr(mavlink_io, "sleep_unless_stopped", pause)
    reader = MavlinkReader("tcp://127.0.0.1:9", MissionTracker(), opener=refuse)
    async with asyncio.timeout(10):
        await reader.run(asyncio.Event())
    assert pauses == [0.5, 1, 2, 4, 8, 10, 10]
    assert not reader.status.up


# ---- every wait is bounded -------------------------------------------------------------------

@pytest.mark.timeout(30)
async def test_an_opener_that_hangs_times_out_and_stop_is_prompt(caplog) -> None:
    caplog.set_level(logging.INFO, logger="scanner.mavlink_io")
    closed = threading.Event()

    class Late(FakeConnection):
        def close(self) -> None:
            closed.set()

    def hang(url: str) -> FakeConnection:
        time.sleep(0.6)
        return Late([])

    reader = MavlinkReader("tcp://127.0.0.1:9", MissionTracker(), opener=hang, open_timeout_s=0.2)
    stop = asyncio.Event()
    async with asyncio.timeout(20):
        async with asyncio.TaskGroup() as tg:
            tg.create_task(reader.run(stop))
            await until(lambda: any("no connection after 0.2 s" in r.getMessage() for r in caplog.records))
            await asyncio.sleep(0.5)  # now waiting on the next opening
            started = time.monotonic()
            stop.set()
    assert time.monotonic() - started < 0.3
    await asyncio.to_thread(closed.wait, 5)
    assert closed.is_set()  # the connection that came too late was closed


@pytest.mark.timeout(60)
async def test_a_tcp_peer_that_closes_is_reconnected_without_blocking(tcp_port: int, capsys) -> None:
    mavlink = import_mavutil().mavlink
    server = socket.create_server(("127.0.0.1", tcp_port))
    server.settimeout(20)

    def serve() -> None:
        encoder = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        for lat in (47.0, 47.5):
            conn, _ = server.accept()
            with conn, contextlib.suppress(OSError):  # the reader may be gone before the last burst
                for _ in range(5):
                    conn.sendall(encoder.heartbeat_encode(2, 12, 0x81, PX4_AUTO_MISSION, 4).pack(encoder)
                                 + encoder.global_position_int_encode(1, round(lat * 1e7), 80_000_000, 520_000,
                                                                      20_000, 0, 0, 0, 9000).pack(encoder))
                    time.sleep(0.05)
        server.close()

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    tracker = MissionTracker()
    reader = MavlinkReader(f"tcp://127.0.0.1:{tcp_port}", tracker)
    stop = asyncio.Event()
    ticks = 0

    async def tick() -> None:  # the event loop keeps turning while the link drops and comes back
        nonlocal ticks
        while not stop.is_set():
            ticks += 1
            await asyncio.sleep(0.01)

    async with asyncio.timeout(40):
        async with asyncio.TaskGroup() as tg:
            tg.create_task(reader.run(stop))
            tg.create_task(tick())
            await until(lambda: tracker.state.lat_deg == pytest.approx(47.5), timeout_s=30)
            stop.set()
    thread.join(5)
    assert reader.status.outages >= 1 and tracker.state.lat_deg == pytest.approx(47.5)
    assert ticks > 20
    assert "EOF on TCP socket" not in capsys.readouterr().out


@pytest.mark.timeout(30)
async def test_a_link_that_worked_is_retried_from_the_first_delay_when_it_drops(monkeypatch) -> None:
    heartbeat = {"mavpackettype": "HEARTBEAT", "type": 2, "autopilot": 12, "base_mode": 0x81,
                 "custom_mode": PX4_AUTO_MISSION}
    openings: list[int] = []
    pauses: list[float] = []

    def opener(url: str) -> Any:
        openings.append(1)
        if len(openings) == 4:  # the fourth opening carries the autopilot, then the link drops
            return FakeConnection([FakeMessage(heartbeat), ConnectionResetError("peer gone")])
        raise ConnectionRefusedError("refused")

    async def pause(stop: asyncio.Event, delay_s: float) -> bool:
        pauses.append(delay_s)
        if len(pauses) == 6:
            stop.set()
        return stop.is_set()

    monkeypatch.setattr(mavlink_io, "sleep_unless_stopped", pause)
    reader = MavlinkReader("tcp://127.0.0.1:9", MissionTracker(), opener=opener)
    async with asyncio.timeout(20):
        await reader.run(asyncio.Event())
    assert reader.status.messages == 1
    assert pauses == [0.5, 1, 2, 0.5, 1, 2]
