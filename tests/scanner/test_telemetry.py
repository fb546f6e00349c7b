"""Mission-state tracking from MAVLink messages, pure and over a pymavlink loopback link."""

from __future__ import annotations

import asyncio
import logging
import math

import numpy as np
import pytest

from scanner.mavlink_io import MavlinkReader, MavlinkUrlError, pymavlink_address
from scanner.telemetry import MissionState, MissionTracker, apply_message, decode_px4_mode
from yardcore.geodesy import offset_to_latlon

PX4_AUTO_MISSION = (4 << 16) | (4 << 24)
PX4_AUTO_RTL = (4 << 16) | (5 << 24)


def heartbeat(armed: bool, custom_mode: int = PX4_AUTO_MISSION) -> dict:
    return {"mavpackettype": "HEARTBEAT", "type": 2, "autopilot": 12,
            "base_mode": 0x80 | 0x01 if armed else 0x01, "custom_mode": custom_mode}


def position(lat: float, lon: float, rel_alt_m: float, hdg_cdeg: int = 9000) -> dict:
    return {"mavpackettype": "GLOBAL_POSITION_INT", "lat": round(lat * 1e7), "lon": round(lon * 1e7),
            "alt": round((100 + rel_alt_m) * 1000), "relative_alt": round(rel_alt_m * 1000),
            "hdg": hdg_cdeg}


@pytest.mark.parametrize(("custom_mode", "name"), [
    ((1 << 16), "MANUAL"),
    ((3 << 16), "POSCTL"),
    ((4 << 16) | (2 << 24), "AUTO.TAKEOFF"),
    ((4 << 16) | (3 << 24), "AUTO.LOITER"),
    (PX4_AUTO_MISSION, "AUTO.MISSION"),
    (PX4_AUTO_RTL, "AUTO.RTL"),
    ((4 << 16) | (6 << 24), "AUTO.LAND"),
    ((4 << 16) | (42 << 24), "AUTO.UNKNOWN(42)"),
    ((99 << 16), "UNKNOWN(0x00630000)"),
])
def test_px4_custom_modes_decode(custom_mode: int, name: str) -> None:
    assert decode_px4_mode(custom_mode) == name


def test_arming_edges_count_sorties_and_gcs_heartbeats_are_ignored() -> None:
    s = MissionState()
    s = apply_message(s, heartbeat(False), 0.0)
    assert (s.armed, s.sortie) == (False, 0)
    s = apply_message(s, heartbeat(True), 1.0)
    s = apply_message(s, heartbeat(True), 2.0)
    assert (s.armed, s.sortie, s.mode) == (True, 1, "AUTO.MISSION")
    gcs = {"mavpackettype": "HEARTBEAT", "type": 6, "autopilot": 8, "base_mode": 0, "custom_mode": 0}
    assert apply_message(s, gcs, 3.0) == s
    s = apply_message(s, heartbeat(False), 4.0)
    s = apply_message(s, heartbeat(True, PX4_AUTO_MISSION), 5.0)
    assert s.sortie == 2


def test_mission_progress_position_and_attitude() -> None:
    s = MissionState()
    s = apply_message(s, {"mavpackettype": "MISSION_CURRENT", "seq": 3, "total": 12}, 0.0)
    s = apply_message(s, {"mavpackettype": "MISSION_ITEM_REACHED", "seq": 2}, 0.1)
    s = apply_message(s, {"mavpackettype": "MISSION_ITEM_REACHED", "seq": 2}, 1.1)  # PX4 repeats
    s = apply_message(s, position(47.1, 8.2, 20.0, hdg_cdeg=18000), 1.2)
    assert (s.mission_seq, s.mission_total, s.last_reached_seq) == (3, 12, 2)
    assert s.lat_deg == pytest.approx(47.1) and s.lon_deg == pytest.approx(8.2)
    assert s.rel_alt_m == pytest.approx(20.0) and s.alt_m == pytest.approx(120.0)
    assert s.heading_deg == pytest.approx(180.0)
    s = apply_message(s, position(47.1, 8.2, 20.0, hdg_cdeg=65535), 1.3)
    assert s.heading_deg == pytest.approx(180.0)  # unknown hdg keeps the last heading
    s = apply_message(s, {"mavpackettype": "ATTITUDE", "roll": 0.1, "pitch": -0.05,
                          "yaw": -math.pi / 2}, 1.4)
    assert s.heading_deg == pytest.approx(270.0)
    assert s.roll_deg == pytest.approx(math.degrees(0.1))


@pytest.mark.parametrize(("armed", "landed_state", "rel_alt_m", "in_air"), [
    (False, None, 20.0, False),
    (True, None, 0.2, False),
    (True, None, 20.0, True),
    (True, 1, 20.0, False),  # EXTENDED_SYS_STATE wins over the altitude
    (True, 2, 0.2, True),
    (True, 4, 3.0, True),
])
def test_in_air(armed: bool, landed_state: int | None, rel_alt_m: float, in_air: bool) -> None:
    s = apply_message(MissionState(), heartbeat(armed), 0.0)
    s = apply_message(s, position(47.0, 8.0, rel_alt_m), 0.0)
    if landed_state is not None:
        s = apply_message(s, {"mavpackettype": "EXTENDED_SYS_STATE", "landed_state": landed_state,
                              "vtol_state": 0}, 0.0)
    assert s.in_air is in_air


def test_nearest_in_time_and_bounded_history() -> None:
    tracker = MissionTracker(history_s=10.0)
    assert tracker.nearest(5.0) is None
    for i in range(100):
        tracker.update({"mavpackettype": "MISSION_CURRENT", "seq": i, "total": 100}, float(i))
    assert tracker.nearest(95.4).mission_seq == 95
    assert tracker.nearest(95.6).mission_seq == 96
    assert tracker.nearest(1e9).mission_seq == 99
    assert tracker.nearest(0.0).mission_seq == 89  # older states were dropped
    assert len(tracker) <= 12


@pytest.mark.parametrize(("url", "device"), [
    ("udpin://0.0.0.0:14550", "udpin:0.0.0.0:14550"),  # every interface only when asked for
    ("udpin://:14550", "udpin:127.0.0.1:14550"),
    ("udp://:14550", "udpin:127.0.0.1:14550"),
    ("udpin::14550", "udpin:127.0.0.1:14550"),
    ("udpout://127.0.0.1:14550", "udpout:127.0.0.1:14550"),
    ("tcp://127.0.0.1:5760", "tcp:127.0.0.1:5760"),
    ("udpin:127.0.0.1:14550", "udpin:127.0.0.1:14550"),
])
def test_connection_urls(url: str, device: str) -> None:
    assert pymavlink_address(url)[0] == device


@pytest.mark.parametrize("url", ["http://x", "udpin://host", "bogus", "serial://x", "udpin:host",
                                 "udpin://127.0.0.1:0", "udpin://127.0.0.1:70000"])
def test_bad_connection_urls(url: str) -> None:
    with pytest.raises(MavlinkUrlError):
        pymavlink_address(url)


async def test_reader_over_loopback_tracks_state_and_logs_outage_once(udp_port: int, caplog) -> None:
    from scanner.mavlink_io import import_mavutil

    mavutil = import_mavutil()
    tracker = MissionTracker()
    reader = MavlinkReader(f"udpin://127.0.0.1:{udp_port}", tracker, link_timeout_s=0.5)
    stop = asyncio.Event()
    sender = mavutil.mavlink_connection(f"udpout:127.0.0.1:{udp_port}", source_system=1,
                                        source_component=1)
    m = sender.mav

    def send_burst(seq: int) -> None:
        m.heartbeat_send(2, 12, 0x80 | 0x01, PX4_AUTO_MISSION, 4)
        m.mission_current_send(seq, total=10)
        m.mission_item_reached_send(seq - 1)
        m.global_position_int_send(1000, int(47.39 * 1e7), int(8.54 * 1e7), 120000, 20000,
                                   0, 0, 0, 9000)
        m.attitude_send(1000, 0.0, 0.0, math.pi / 2, 0, 0, 0)

    caplog.set_level(logging.INFO, logger="scanner.mavlink_io")
    async with asyncio.timeout(25):
        async with asyncio.TaskGroup() as tg:
            tg.create_task(reader.run(stop))
            await asyncio.sleep(0.2)
            for _ in range(5):
                send_burst(4)
                await asyncio.sleep(0.05)
            while tracker.state.mission_seq != 4 or not reader.status.up:
                await asyncio.sleep(0.02)
            await asyncio.sleep(1.5)  # silence: one outage
            assert not reader.status.up
            for _ in range(5):
                send_burst(5)
                await asyncio.sleep(0.05)
            while tracker.state.mission_seq != 5:
                await asyncio.sleep(0.02)
            stop.set()
    sender.close()
    s = tracker.state
    assert s.armed and s.mode == "AUTO.MISSION" and s.sortie == 1
    assert s.last_reached_seq == 4
    assert s.lat_deg == pytest.approx(47.39) and s.heading_deg == pytest.approx(90.0)
    lost = [r for r in caplog.records if "link lost" in r.getMessage()]
    assert len(lost) == 1
    assert any("restored" in r.getMessage() for r in caplog.records)
    assert reader.status.outages == 1


def test_yaw_rate_is_measured_on_the_receiver_clock() -> None:
    s = MissionState()
    for i, t in enumerate((0.0, 0.1, 0.2, 0.21, 0.3)):
        yaw = math.radians(350.0 + 20.0 * t)  # 20 deg/s through north
        s = apply_message(s, {"mavpackettype": "ATTITUDE", "roll": 0.0, "pitch": 0.0, "yaw": yaw,
                              "yawspeed": 99.0}, t)
        if i:
            assert s.yaw_rate_deg_s == pytest.approx(20.0, abs=0.01)
    assert s.heading_deg == pytest.approx(356.0)


def test_latency_is_learnt_from_lanes_flown_in_opposite_directions() -> None:
    from scanner.telemetry import LatencyEstimator

    rng = np.random.default_rng(1)
    true_s, applied_s = 0.42, 0.1
    est = LatencyEstimator()
    assert est.estimate() is None
    products = {f"P{i}": (rng.uniform(0, 100), rng.uniform(0, 50)) for i in range(20)}
    for pid, (e, n) in products.items():
        for v in (8.0, -8.0):  # an eastbound and a westbound lane over every product
            for _ in range(4):
                err = rng.normal(0, 0.3, 2)
                est.add(pid, e + v * (true_s - applied_s) + err[0], n + err[1], v, 0.0, applied_s)
    assert est.estimate() == pytest.approx(true_s, abs=0.02)


def test_velocity_is_measured_on_the_receiver_clock() -> None:
    s = MissionState()
    for t in (0.0, 0.1, 0.2):
        s = apply_message(s, position(*offset_to_latlon(47.0, 8.0, 10.0 * t, 0.0), 20.0), t)
    assert s.v_east_m_s == pytest.approx(10.0, rel=0.02) and abs(s.v_north_m_s) < 0.1


@pytest.mark.parametrize("lat0", [0.0, 47.0, 69.0])
def test_velocity_is_measured_on_the_wgs84_ellipsoid(lat0: float) -> None:
    """8 m/s east and 6 m/s north for 10 s, in the ellipsoid's metres: a sphere's are off by
    0.2-0.6 % at these latitudes (0.02-0.03 m/s), the 1e-7° position steps by 0.001 m/s."""
    s = MissionState()
    for t in (0.0, 10.0):
        s = apply_message(s, position(*offset_to_latlon(lat0, 8.0, 8.0 * t, 6.0 * t), 20.0), t)
    assert (s.v_east_m_s, s.v_north_m_s) == (pytest.approx(8.0, abs=0.005), pytest.approx(6.0, abs=0.005))
