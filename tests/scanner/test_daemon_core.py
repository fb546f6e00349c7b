"""The daemon with the real scanner core: QR frames keyed to MAVLink mission progress, the
per-waypoint summary, restart without loss, and `yard-scan run` as a process (SIGTERM → exit 0)."""

from __future__ import annotations

import asyncio
import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import shapely
from shapely.geometry import shape

from scanner.daemon import Daemon, load_previous, make_core, write_twin
from scanner.daemon_config import CoreConfig, DaemonConfig, MavlinkConfig, OutputConfig
from scanner.mavlink_io import import_mavutil
from scanner.twin_io import read_twin, validate_twin
from tests.scanner.synth import TagSpec, background, draw_tag
from tests.scanner.test_daemon_video import MjpegServer
from yardcore.camera import CameraModel

FRAME_W, FRAME_H = 640, 480
ZONE_PX = 600  # waypoint k covers frame centres in [600 (k - 1), 600 k)
STEP_PX = 20
PX4_AUTO_MISSION = (4 << 16) | (4 << 24)
ROOT = Path(__file__).resolve().parents[2]


def strip_yard(zones: int) -> tuple[np.ndarray, dict[str, int]]:
    """Two tagged products at the middle of every waypoint's zone; id → its waypoint."""
    canvas = background(zones * ZONE_PX + FRAME_W, FRAME_H, seed=3)
    truth = {}
    for k in range(1, zones + 1):
        for row, y in enumerate((140, 340)):
            pid = f"SB-{k:02d}{row}"
            x = FRAME_W / 2 + (k - 1) * ZONE_PX + ZONE_PX / 2
            draw_tag(canvas, TagSpec(pid, (x, y), 4.0, 15.0 * k + 40 * row, ring=row == 0))
            truth[pid] = k
    return canvas, truth


class StripFlight:
    """A camera flying east along the strip at `fps`; `mission["seq"]` is the leg it is on."""

    live = False
    description = "strip flight"

    def __init__(self, canvas: np.ndarray, first_zone: int, last_zone: int, mission: dict, fps: float = 40.0) -> None:
        self.canvas = canvas
        self.mission = mission
        self.period_s = 1.0 / fps
        start = (first_zone - 1) * ZONE_PX
        self.xs = list(range(start, last_zone * ZONE_PX, STEP_PX))
        self._i = 0
        self._next_t = 0.0

    def open(self) -> None:
        self._next_t = time.monotonic()

    def read(self):
        if self._i >= len(self.xs):
            return None
        self._next_t += self.period_s
        time.sleep(max(0.0, self._next_t - time.monotonic()))
        x = self.xs[self._i]
        self._i += 1
        self.mission["seq"] = 1 + x // ZONE_PX  # the frame centre is at canvas x + 320
        return self.canvas[:, x:x + FRAME_W].copy(), None

    def close(self) -> None:
        pass


class Autopilot(threading.Thread):
    """Armed, in the air, heading north, MISSION_CURRENT = the leg the camera is on (50 Hz)."""

    def __init__(self, port: int, mission: dict) -> None:
        super().__init__(daemon=True)
        self.port, self.mission = port, mission
        self.stop = threading.Event()

    def run(self) -> None:
        link = import_mavutil().mavlink_connection(f"udpout:127.0.0.1:{self.port}", source_system=1,
                                                   source_component=1)
        t0 = time.monotonic()
        while not self.stop.is_set():
            ms = int((time.monotonic() - t0) * 1000)
            link.mav.heartbeat_send(2, 12, 0x81, PX4_AUTO_MISSION, 4)
            link.mav.extended_sys_state_send(0, 2)
            link.mav.mission_current_send(self.mission["seq"], total=10)
            link.mav.global_position_int_send(ms, int(51.43 * 1e7), int(6.76 * 1e7), 36000, 6600, 0, 0, 0, 0)
            link.mav.attitude_send(ms, 0.0, 0.0, 0.0, 0, 0, 0)
            time.sleep(0.01)
        link.close()


TAG_HEIGHT_M = 1.5
CORE = CoreConfig(tag_size_m=0.20, tau_px=15.0, tag_height_m=TAG_HEIGHT_M)


async def fly(out: Path, canvas: np.ndarray, zones: tuple[int, int], port: int, previous=None) -> dict:
    mission = {"seq": zones[0]}
    autopilot = Autopilot(port, mission)
    autopilot.start()
    config = DaemonConfig(OutputConfig(out, snapshot_s=0.5), mavlink=MavlinkConfig(url=f"udpin://127.0.0.1:{port}"),
                          core=CORE)
    source = StripFlight(canvas, *zones, mission)
    daemon = Daemon(config, source, make_core(config.core, previous, source.description), write_twin=write_twin,
                    previous=previous)
    try:
        await asyncio.sleep(0.3)  # the link is up before the first frame
        async with asyncio.timeout(40):
            return await daemon.run(install_signals=False)
    finally:
        autopilot.stop.set()
        autopilot.join(5)


@pytest.mark.timeout(90)
async def test_observations_carry_the_waypoint_that_flew_over_them_across_a_restart(tmp_path: Path,
                                                                                  udp_port: int) -> None:
    canvas, truth = strip_yard(4)
    out = tmp_path / "twin.json"
    first = await fly(out, canvas, (1, 2), udp_port)
    assert {p["id"] for p in first["products"]} == {k for k, v in truth.items() if v <= 2}

    validate_twin(first)
    # The autopilot hovers 6.6 m above take-off, heading north, level: every frame's footprint is
    # the 640 x 480 frame (pixel centres) at the camera's scale on the stack-top plane.
    gsd_m = (6.6 - TAG_HEIGHT_M) / (CameraModel().focal_px * FRAME_W / 3840)
    footprint_m2 = (FRAME_W - 1) * gsd_m * (FRAME_H - 1) * gsd_m
    assert first["seen_area"]["type"] == "Polygon"
    assert first["seen_area_m2"] == pytest.approx(footprint_m2, rel=1e-3)

    previous = load_previous(out)  # a new process: the snapshot on disk is all it has
    twin = await fly(out, canvas, (3, 4), udp_port, previous)
    validate_twin(twin)
    seen = shape(twin["seen_area"])  # the union of both sessions' (here identical) footprints
    assert seen.buffer(1e-7).contains(shape(first["seen_area"]))
    assert twin["seen_area_m2"] == pytest.approx(footprint_m2, rel=1e-3)
    lonlat = np.array([(p["position"]["lon"], p["position"]["lat"]) for p in twin["products"]])
    assert shapely.contains_xy(seen, lonlat[:, 0], lonlat[:, 1]).all()  # what was found lies in what was seen
    assert read_twin(out) == json.loads(json.dumps(twin))
    products = {p["id"]: p for p in twin["products"]}
    assert set(products) == set(truth)  # nothing from the first session was lost
    for pid, k in truth.items():
        refs = products[pid]["waypoints"]
        seen = sum(r["observations"] for r in refs)
        at_k = sum(r["observations"] for r in refs if (r["sortie"], r["waypoint"]) == (1, k))
        assert at_k >= 0.9 * seen and seen >= 5, (pid, refs)
        assert products[pid]["observations"] == seen
        assert products[pid]["position"] is not None and products[pid]["position"]["lat"] is not None
    pairs = {(r["from"], r["to"]): r for r in twin["relations"]}
    for k in range(1, 5):
        rel = pairs[(f"SB-{k:02d}0", f"SB-{k:02d}1")]
        assert rel["direction"] == "DOWN" and rel["frame"] == "north-up"  # row 1 lies south of row 0
        assert any(w["waypoint"] == k for w in rel["waypoints"])
    rows = {(w["sortie"], w["waypoint"]): w for w in twin["waypoints"]}
    for k in range(1, 5):
        assert rows[(1, k)]["frames_processed"] >= 25 and rows[(1, k)]["products_seen"] == 2
        assert rows[(1, k)]["tags_seen"] >= 20
    d = twin["daemon"]
    assert d["runs"] == 2 and d["counters"]["frames_processed"] == twin["source"]["frames_processed"]
    assert first["daemon"]["frame_index"] == 60 and d["frame_index"] == 120


def run_cli(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "scanner.cli", "run", *args], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@pytest.mark.timeout(60)
def test_cli_flushes_on_sigterm_and_exits_zero(tmp_path: Path) -> None:
    out = tmp_path / "twin.json"
    with MjpegServer(fps=20) as camera:
        proc = run_cli("--source", camera.url, "--mavlink", "none", "--out", str(out), "--snapshot-s", "60",
                       "--no-progress")
        try:
            deadline = time.monotonic() + 30
            while camera.connections == 0:
                assert proc.poll() is None, proc.communicate()
                assert time.monotonic() < deadline
                time.sleep(0.1)
            time.sleep(1.5)
            assert not out.exists()  # only the exit flush can have written it
            proc.send_signal(signal.SIGTERM)
            stdout, stderr = proc.communicate(timeout=20)
        finally:
            if proc.poll() is None:
                proc.kill()
    assert proc.returncode == 0, stderr
    twin = read_twin(out)
    summary = json.loads(stdout.strip().splitlines()[-1])
    assert summary["frames_processed"] == twin["daemon"]["counters"]["frames_processed"] > 0
    assert "Traceback" not in stderr


@pytest.mark.parametrize(("args", "message"), [
    (["--source", "/nonexistent/video.mp4"], "neither a file"),
    (["--source", ".", "--mavlink", "http://x"], "MAVLink"),
    (["--source", ".", "--mavlink", "none", "--upload", "ftp://x"], "http"),
    (["--source", ".", "--mavlink", "none", "--upload", "http://127.0.0.1:9/x", "--token-file", "/nonexistent"],
     "token file"),
])
def test_cli_bad_input_is_one_line_and_exit_2(tmp_path: Path, args: list[str], message: str) -> None:
    proc = run_cli(*args, "--out", str(tmp_path / "twin.json"))
    stdout, stderr = proc.communicate(timeout=30)
    assert proc.returncode == 2, stderr
    assert message in stderr and "Traceback" not in stderr and len(stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("url", ["http://10.0.0.5:8080/api/v1/yards/a/twins", "http://warehouse.example/x"])
def test_cli_refuses_to_send_a_token_over_plain_http_off_loopback(tmp_path: Path, url: str) -> None:
    token = tmp_path / "drone.token"
    token.write_text("s3cr3t-never-shown\n")
    out = tmp_path / "twin.json"
    proc = run_cli("--source", str(tmp_path), "--mavlink", "none", "--out", str(out), "--upload", url,
                   "--token-file", str(token))
    _, stderr = proc.communicate(timeout=30)
    assert proc.returncode == 2, stderr
    assert "plain HTTP" in stderr and "Traceback" not in stderr and len(stderr.strip().splitlines()) == 1
    assert "s3cr3t" not in stderr and not out.exists()


def test_cli_refuses_a_twin_that_is_not_its_own(tmp_path: Path) -> None:
    out = tmp_path / "twin.json"
    out.write_text("{not json")
    proc = run_cli("--source", str(tmp_path), "--mavlink", "none", "--out", str(out))
    _, stderr = proc.communicate(timeout=30)
    assert proc.returncode == 2 and "not valid JSON" in stderr
    assert out.read_text() == "{not json"  # never overwritten
