"""The daemon's TaskGroup with a fake scanner core behind the `ScanCore` Protocol: mission keying
over a real pymavlink loopback link, skipping frames on the ground, corrupt frames, snapshots,
restart without loss, SIGTERM flushing, and the upload after each sortie."""

from __future__ import annotations

import asyncio
import json
import math
import os
import signal
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from scanner.daemon import Daemon, pose_for
from scanner.daemon_config import DaemonConfig, MavlinkConfig, OutputConfig, VideoConfig
from scanner.mavlink_io import import_mavutil
from scanner.model import Detection, FrameResult, Pose, Provenance, Tag
from scanner.telemetry import FlightLogIndex, MissionState
from scanner.timecode import draw_timecode
from scanner.upload import Uploader
from scanner.video_io import open_source
from tests.scanner.test_upload import Warehouse
from yardcore.atomic_io import write_bytes_atomic

PX4_AUTO_MISSION = (4 << 16) | (4 << 24)


class FakeCore:
    """Sees product ``P<v>`` in a frame whose top-left pixel is v (v = 0: nothing), and keeps,
    per product, the (sortie, waypoint) of every observation — as the real graph does."""

    def __init__(self, previous: dict[str, Any] | None = None) -> None:
        self.seen: dict[str, list[list[int | None]]] = {}
        if previous:
            for p in previous["products"]:
                self.seen[p["id"]] = [list(w) for w in p["seen_at"]]
        self.poses: list[Pose | None] = []
        self.frame_indices: list[int] = []
        self.waypoints: Counter = Counter()
        if previous:
            for w in previous["waypoints"]:
                self.waypoints[(w["sortie"], w["waypoint"])] += w["frames_processed"]

    def process(self, image: np.ndarray, pose: Pose | None, frame_index: int, t_s: float) -> FrameResult:
        self.poses.append(pose)
        self.frame_indices.append(frame_index)
        v = int(image.reshape(-1)[0])
        self.waypoints[(pose.sortie, pose.waypoint) if pose else (None, None)] += 1
        detections = ()
        if v:
            pid = f"P{v}"
            tag = Tag(pid, ((0, 0), (1, 0), (1, 1), (0, 1)), (0.5, 0.5), 1.0, 0.04)
            detections = (Detection(tag, None, (0.5, 0.5)),)
            self.seen.setdefault(pid, []).append([pose.sortie if pose else None,
                                                  pose.waypoint if pose else None])
        return FrameResult(Provenance(frame_index, t_s), image.shape[1], image.shape[0], detections,
                           (), (), "image", None, None, 15.0)

    def twin(self, extra: dict[str, Any]) -> dict[str, Any]:
        products = [{"id": k, "observations": len(v), "seen_at": v} for k, v in sorted(self.seen.items())]
        waypoints = [{"sortie": s, "waypoint": w, "frames_processed": n}
                     for (s, w), n in sorted(self.waypoints.items(), key=lambda kv: str(kv[0]))]
        return {"schema": "fake", "products": products, "relations": [], "waypoints": waypoints, **extra}

    @property
    def product_count(self) -> int:
        return len(self.seen)

    @property
    def relation_count(self) -> int:
        return 0


def write_json(path: Path, twin: dict[str, Any]) -> None:
    write_bytes_atomic(path, json.dumps(twin).encode())


def frames_folder(folder: Path, values: list[int | None]) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for i, v in enumerate(values):
        path = folder / f"f{i:04d}.png"
        if v is None:
            path.write_bytes(b"corrupt")
        else:
            cv2.imwrite(str(path), np.full((8, 8, 3), v, np.uint8))
    return folder


async def test_folder_run_counts_corrupt_frames_and_writes_the_summary(tmp_path: Path) -> None:
    src = frames_folder(tmp_path / "frames", [1, 1, None, 2, 0, 2, None])
    out = tmp_path / "twin.json"
    core = FakeCore()
    daemon = Daemon(DaemonConfig(OutputConfig(out)), open_source(str(src)), core, write_twin=write_json)
    async with asyncio.timeout(10):
        twin = await daemon.run(install_signals=False)
    assert json.loads(out.read_text()) == twin
    c = twin["daemon"]["counters"]
    assert (c["frames_processed"], c["frames_corrupt"], c["frames_with_tags"]) == (5, 2, 4)
    assert twin["daemon"]["frame_index"] == 7


async def test_restart_continues_the_snapshot_without_loss(tmp_path: Path) -> None:
    out = tmp_path / "twin.json"
    first_src = frames_folder(tmp_path / "a", [1, 2, 3])
    first = Daemon(DaemonConfig(OutputConfig(out)), open_source(str(first_src)), FakeCore(), write_twin=write_json)
    async with asyncio.timeout(10):
        await first.run(install_signals=False)
    snapshot = json.loads(out.read_text())

    second_src = frames_folder(tmp_path / "b", [3, 4])
    core = FakeCore(snapshot)
    second = Daemon(DaemonConfig(OutputConfig(out)), open_source(str(second_src)), core, write_twin=write_json,
                    previous=snapshot)
    async with asyncio.timeout(10):
        twin = await second.run(install_signals=False)
    assert [p["id"] for p in twin["products"]] == ["P1", "P2", "P3", "P4"]
    assert {p["id"]: p["observations"] for p in twin["products"]}["P3"] == 2
    assert core.frame_indices == [3, 4]  # frame numbering continues
    assert twin["daemon"]["counters"]["frames_processed"] == 5 and twin["daemon"]["runs"] == 2


class LiveSource:
    """A live camera over a scripted yard: each frame shows the product under the vehicle now."""

    live = True
    description = "scripted camera"

    def __init__(self, scene: dict[str, int], period_s: float = 0.01) -> None:
        self.scene = scene
        self.period_s = period_s
        self.corrupt_every = 0
        self._n = 0

    def open(self) -> None:
        pass

    def read(self):
        time.sleep(self.period_s)
        self._n += 1
        if self.corrupt_every and self._n % self.corrupt_every == 0:
            return None, None
        return np.full((8, 8), self.scene["product"], np.uint8), None

    def close(self) -> None:
        pass


class ScriptedVehicle(threading.Thread):
    """Sends a PX4-like telemetry script over pymavlink: on the ground, then a mission where
    waypoint k flies over product P<k>, then landed and disarmed (end of sortie)."""

    def __init__(self, port: int, scene: dict[str, int], ground_s: float = 0.6,
                 leg_s: float = 0.6, legs: int = 4) -> None:
        super().__init__(daemon=True)
        self.port, self.scene = port, scene
        self.ground_s, self.leg_s, self.legs = ground_s, leg_s, legs
        self.done = threading.Event()

    def run(self) -> None:
        mavutil = import_mavutil()
        link = mavutil.mavlink_connection(f"udpout:127.0.0.1:{self.port}", source_system=1, source_component=1)
        m = link.mav
        t0 = time.monotonic()
        total = self.ground_s + self.legs * self.leg_s
        while (t := time.monotonic() - t0) < total + self.ground_s:
            flying = self.ground_s <= t < total
            seq = 1 + int((t - self.ground_s) / self.leg_s) if flying else 0
            near_dock = t < self.ground_s - 0.2 or t > total + 0.2
            # P9 lies at the dock, never to be scanned; the camera sees nothing just around take-off
            # and landing, so the test does not depend on which side of the edge a frame falls.
            self.scene["product"] = seq if flying else (9 if near_dock else 0)
            base = 0x81 if t < total else 0x01
            m.heartbeat_send(2, 12, base, PX4_AUTO_MISSION, 4)
            m.extended_sys_state_send(0, 2 if flying else 1)
            m.mission_current_send(seq, total=self.legs + 2)
            m.global_position_int_send(int(t * 1000), int((47.0 + seq * 1e-4) * 1e7), int(8.0 * 1e7),
                                       (500 + (20 if flying else 0)) * 1000, (20 if flying else 0) * 1000,
                                       0, 0, 0, 9000)
            m.attitude_send(int(t * 1000), 0.0, 0.0, math.pi / 2, 0, 0, 0)
            time.sleep(0.02)
        link.close()
        self.done.set()


@pytest.mark.timeout(90)
async def test_mission_keying_over_mavlink_and_upload_after_the_sortie(tmp_path: Path, udp_port: int) -> None:
    scene = {"product": 9}
    source = LiveSource(scene)
    source.corrupt_every = 17
    vehicle = ScriptedVehicle(udp_port, scene)
    out = tmp_path / "twin.json"
    core = FakeCore()
    with Warehouse(fail_first=1) as server:
        uploader = Uploader(server.url, tmp_path / "outbox", token="t", backoff_initial_s=0.05)
        lines: list[str] = []
        config = DaemonConfig(OutputConfig(out, snapshot_s=0.3, status_s=0.2),
                              mavlink=MavlinkConfig(url=f"udpin://127.0.0.1:{udp_port}"))
        daemon = Daemon(config, source, core, write_twin=write_json, uploader=uploader, on_status=lines.append)
        async with asyncio.timeout(60):
            async with asyncio.TaskGroup() as tg:
                task = tg.create_task(daemon.run(install_signals=False))
                await asyncio.sleep(0.3)
                vehicle.start()
                while not vehicle.done.is_set():
                    await asyncio.sleep(0.05)
                while not server.accepted:  # the after-sortie upload
                    await asyncio.sleep(0.05)
                daemon.request_stop()
            twin = task.result()
            while len(server.accepted) < 2:  # the exit upload is flushed before run() returns
                await asyncio.sleep(0.05)
    assert "P9" not in {p["id"] for p in twin["products"]}  # on-ground frames were skipped
    c = twin["daemon"]["counters"]
    assert c["frames_skipped_ground"] > 10 and c["frames_corrupt"] > 0 and c["frames_processed"] > 50
    for k in range(1, 5):
        product = next(p for p in twin["products"] if p["id"] == f"P{k}")
        votes = Counter(tuple(w) for w in product["seen_at"])
        (sortie, waypoint), n = votes.most_common(1)[0]
        assert (sortie, waypoint) == (1, k) and n >= 0.8 * product["observations"], votes
    flown = [p for p in core.poses if p is not None and p.lat is not None]
    assert flown and all(p.heading_deg == pytest.approx(90.0) and p.alt_m == pytest.approx(20.0) for p in flown)
    summary = {(r["sortie"], r["waypoint"]): r for r in twin["waypoints"]}
    assert all(summary[(1, k)]["frames_processed"] > 5 for k in range(1, 5))
    assert server.accepted[0]["daemon"]["sortie"] == 1
    assert json.loads(out.read_text())["daemon"]["counters"] == c
    assert any("sortie 1" in line and "mavlink up" in line for line in lines)


@pytest.mark.timeout(30)
async def test_sigterm_flushes_the_twin_and_returns(tmp_path: Path) -> None:
    scene = {"product": 3}
    out = tmp_path / "twin.json"
    daemon = Daemon(DaemonConfig(OutputConfig(out, snapshot_s=60.0)), LiveSource(scene), FakeCore(),
                    write_twin=write_json)
    async with asyncio.timeout(15):
        async with asyncio.TaskGroup() as tg:
            task = tg.create_task(daemon.run(install_signals=True))
            while daemon.state.counters.frames_processed < 20:
                await asyncio.sleep(0.02)
            assert not out.exists()  # no periodic snapshot yet: only the exit flush can write it
            os.kill(os.getpid(), signal.SIGTERM)
    twin = task.result()
    on_disk = json.loads(out.read_text())
    assert on_disk["products"][0]["id"] == "P3"
    assert on_disk["daemon"]["counters"]["frames_processed"] >= 20
    assert on_disk == twin


def test_pose_for_uses_the_flight_log_map_and_drops_stale_positions() -> None:
    state = MissionState(t_s=10.0, armed=True, sortie=1, mission_seq=3, lat_deg=47.0, lon_deg=8.0,
                         rel_alt_m=20.0, heading_deg=90.0)
    log = FlightLogIndex()
    log.apply({"event": "sortie_start", "sortie": 4, "seq_to_waypoint": [None, None, 40, 41, None]})
    log.apply({"event": "item_reached", "sortie": 4, "seq": 6, "waypoint": 45})
    assert pose_for(state, 10.1, None) == Pose(47.0, 8.0, 20.0, 90.0, None, None, 1, 3)
    assert pose_for(state, 10.1, log) == Pose(47.0, 8.0, 20.0, 90.0, None, None, 4, 41)
    assert pose_for(state, 30.0, log) == Pose(sortie=4, waypoint=41)
    assert log.waypoint(4, 6) == 45 and log.waypoint(4, 5) is None and log.waypoint(2, 1) is None
    assert pose_for(None, 0.0, log) is None


@pytest.mark.timeout(30)
async def test_frames_taken_while_yawing_fast_are_skipped(tmp_path: Path, udp_port: int) -> None:
    scene = {"product": 4}
    config = DaemonConfig(OutputConfig(tmp_path / "twin.json"),
                          video=VideoConfig(max_frames=40, max_yaw_rate_deg_s=30.0),
                          mavlink=MavlinkConfig(url=f"udpin://127.0.0.1:{udp_port}"))
    daemon = Daemon(config, LiveSource(scene, period_s=0.02), FakeCore(), write_twin=write_json)
    t0 = time.monotonic()

    async def yaw(rate_deg_s: float, seconds: float, task: asyncio.Task) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end and not task.done():
            t = time.monotonic()
            daemon.tracker.update({"mavpackettype": "HEARTBEAT", "type": 2, "autopilot": 12, "base_mode": 0x81,
                                   "custom_mode": PX4_AUTO_MISSION}, t)
            daemon.tracker.update({"mavpackettype": "EXTENDED_SYS_STATE", "landed_state": 2}, t)
            daemon.tracker.update({"mavpackettype": "ATTITUDE", "roll": 0.0, "pitch": 0.0,
                                   "yaw": math.radians((rate_deg_s * (t - t0)) % 360.0)}, t)
            await asyncio.sleep(0.01)

    async with asyncio.timeout(20):
        async with asyncio.TaskGroup() as tg:
            task = tg.create_task(daemon.run(install_signals=False))
            await yaw(90.0, 0.4, task)  # a turn at a lane end
            await yaw(0.0, 10.0, task)
    c = task.result()["daemon"]["counters"]
    assert c["frames_skipped_turning"] >= 5 and c["frames_processed"] >= 5


class TimecodedSource(LiveSource):
    """`LiveSource` whose frames carry a burnt-in timecode (`stamp_ms`, None: no code), like
    ``yard-sitl stream``'s, wide enough for one."""

    def __init__(self, scene: dict[str, int], stamp_ms: int | None, period_s: float = 0.01) -> None:
        super().__init__(scene, period_s)
        self.stamp_ms = stamp_ms

    def read(self):
        time.sleep(self.period_s)
        image = np.full((16, 400), self.scene["product"], np.uint8)
        if self.stamp_ms is not None:
            draw_timecode(image, self.stamp_ms)
        return image, None


@pytest.mark.timeout(30)
@pytest.mark.parametrize("stamp_ms, expected_lat", [(5300, 47.0003), (None, 47.0019), (5350, 47.0019)])
async def test_a_timecoded_frame_gets_the_pose_of_its_vehicle_time_however_late(
        tmp_path: Path, udp_port: int, stamp_ms: int | None, expected_lat: float) -> None:
    config = DaemonConfig(OutputConfig(tmp_path / "twin.json"), video=VideoConfig(max_frames=5),
                          mavlink=MavlinkConfig(url=f"udpin://127.0.0.1:{udp_port}"))
    daemon = Daemon(config, TimecodedSource({"product": 0}, stamp_ms), FakeCore(), write_twin=write_json)
    t0 = time.monotonic() - 3.0  # the telemetry of vehicle time 5300 ms arrived 2.1 s before any frame
    daemon.tracker.update({"mavpackettype": "HEARTBEAT", "type": 2, "autopilot": 12, "base_mode": 0x81,
                           "custom_mode": PX4_AUTO_MISSION}, t0)
    daemon.tracker.update({"mavpackettype": "EXTENDED_SYS_STATE", "landed_state": 2}, t0)
    for k in range(20):
        daemon.tracker.update({"mavpackettype": "GLOBAL_POSITION_INT", "time_boot_ms": 5000 + 100 * k,
                               "lat": int((47.0 + k * 1e-4) * 1e7), "lon": int(8.0 * 1e7), "alt": 520_000,
                               "relative_alt": 20_000, "hdg": 9000}, t0 + 0.6 + 0.1 * k)
    core = daemon.core
    async with asyncio.timeout(20):
        await daemon.run(install_signals=False)
    lats = [p.lat for p in core.poses]
    # with a valid code: exactly the pose of 5300 ms; without one (or an unknown time): the latest
    assert len(lats) >= 3 and all(lat == pytest.approx(expected_lat, abs=1e-9) for lat in lats), lats
