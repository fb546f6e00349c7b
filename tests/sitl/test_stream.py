"""The live camera: a MAVLink-driven MJPEG stream that cv2.VideoCapture reads like an IP camera."""

from __future__ import annotations

import math
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import cv2
import numpy as np
import pytest
import zxingcpp
from shapely.geometry import box

from sitl.scenario import place_products
from sitl.scenario_io import frame_of, write_scenario
from sitl.stream import BOUNDARY, Telemetry, mjpeg_part

ROOT = Path(__file__).resolve().parents[2]


def test_mjpeg_part_framing() -> None:
    part = mjpeg_part(b"\xff\xd8abc\xff\xd9", 7)
    head, body = part.split(b"\r\n\r\n", 1)
    assert head.startswith(f"--{BOUNDARY}\r\n".encode())
    assert b"Content-Type: image/jpeg" in head and b"Content-Length: 7" in head and b"X-Frame-Index: 7" in head
    assert body == b"\xff\xd8abc\xff\xd9\r\n"


def test_telemetry_reads_position_and_attitude() -> None:
    from pymavlink.dialects.v20 import common as mav

    t = Telemetry()
    t.apply(mav.MAVLink_global_position_int_message(1, 514300000, 67600000, 0, 6500, 300, 400, 0, 9000))
    t.apply(mav.MAVLink_attitude_message(1, math.radians(3), math.radians(-2), 0, 0, 0, 0))
    assert (t.lat, t.lon, t.alt_m, t.heading_deg) == (51.43, 6.76, 6.5, 90.0)
    assert t.speed_m_s == pytest.approx(5.0) and t.roll_deg == pytest.approx(3) and t.pitch_deg == pytest.approx(-2)


def test_a_fix_keeps_the_attitude_known_when_its_position_arrived() -> None:
    """As the daemon pairs them by time_boot_ms: an ATTITUDE after the position is the next fix's."""
    from pymavlink.dialects.v20 import common as mav

    t = Telemetry()
    t.apply(mav.MAVLink_attitude_message(90, math.radians(1), 0, 0, 0, 0, 0))
    t.apply(mav.MAVLink_global_position_int_message(100, 514300000, 67600000, 0, 6500, 0, 0, 0, 9000))
    t.apply(mav.MAVLink_attitude_message(110, math.radians(4), 0, 0, 0, 0, 0))
    assert t.fix is not None and t.fix.time_boot_ms == 100 and t.fix.roll_deg == pytest.approx(1)
    t.apply(mav.MAVLink_global_position_int_message(200, 514300001, 67600000, 0, 6500, 0, 0, 0, 9000))
    assert t.fix.time_boot_ms == 200 and t.fix.roll_deg == pytest.approx(4)


def wait_http(url: str, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            with urllib.request.urlopen(url, timeout=1.0) as r:
                r.read()
                return
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


def test_stream_follows_the_vehicle_and_opencv_reads_it(tmp_path: Path, tcp_port: int, udp_port: int) -> None:
    from pymavlink import mavutil

    scenario = place_products(box(0, 0, 30, 20), 6, 3, environment="indoor").with_origin(51.43, 6.76)
    spath, _ = write_scenario(tmp_path / "scenario.json", scenario)
    proc = subprocess.Popen(
        [sys.executable, "-m", "sitl.cli", "stream", str(spath), "--port", str(tcp_port),
         "--mavlink", f"udpin:127.0.0.1:{udp_port}", "--size", "1280x720", "--fps", "10", "--duration-s", "40"],
        cwd=ROOT, stderr=subprocess.PIPE, text=True)
    try:
        wait_http(f"http://127.0.0.1:{tcp_port}/", 20.0)
        out = mavutil.mavlink_connection(f"udpout:127.0.0.1:{udp_port}", source_system=1)
        frame = frame_of(scenario)
        t0 = time.monotonic()

        def send(product, heading_deg: float) -> None:
            lon, lat = frame.to_wgs84(product.x_m, product.y_m)
            ms = int((time.monotonic() - t0) * 1000)
            out.mav.global_position_int_send(ms, int(round(float(lat) * 1e7)), int(round(float(lon) * 1e7)), 0,
                                             int((product.height_m + 3.0) * 1000), 0, 0, 0, int(heading_deg * 100))
            out.mav.attitude_send(ms, 0.01, -0.01, math.radians(heading_deg), 0, 0, 0)

        cap = cv2.VideoCapture(f"http://127.0.0.1:{tcp_port}/stream.mjpg", cv2.CAP_FFMPEG)
        assert cap.isOpened()
        ok, first = cap.read()
        assert ok and first.shape == (720, 1280, 3)  # before telemetry: the grey placeholder
        seen: list[set[str]] = []
        for product in scenario.products[:2]:
            texts: set[str] = set()
            deadline = time.monotonic() + 15.0
            while product.id not in texts and time.monotonic() < deadline:
                send(product, 30.0)
                ok, img = cap.read()
                assert ok and img.shape == (720, 1280, 3)
                texts = {b.text for b in zxingcpp.read_barcodes(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))}
            seen.append(texts)
            assert product.id in texts
        cap.release()
        with urllib.request.urlopen(f"http://127.0.0.1:{tcp_port}/frame.jpg", timeout=5) as r:
            assert r.headers["Content-Type"] == "image/jpeg"
            img = cv2.imdecode(np.frombuffer(r.read(), np.uint8), cv2.IMREAD_COLOR)
            assert img.shape == (720, 1280, 3)
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def test_stream_port_in_use_is_a_clear_error(tmp_path: Path) -> None:
    import socket

    scenario = place_products(box(0, 0, 30, 20), 2, 3).with_origin(51.43, 6.76)
    spath, _ = write_scenario(tmp_path / "scenario.json", scenario)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        r = subprocess.run([sys.executable, "-m", "sitl.cli", "stream", str(spath), "--port", str(port),
                            "--size", "320x180", "--duration-s", "2"], cwd=ROOT, capture_output=True, text=True,
                           timeout=60)
    assert r.returncode == 1
    assert r.stderr.strip().splitlines()[-1].startswith("yard-sitl: error: cannot listen")


def _paced_stream(durations_s: list[float], workers: int, fps: float, run_s: float) -> tuple[list[int], int]:
    """Run a stream's render loop with a fake renderer; (published indices, most renders at once)."""
    import asyncio
    import contextlib
    import threading

    from sitl.stream import CameraStream, StreamConfig
    from yardcore.camera import CameraModel

    scenario = place_products(box(0, 0, 30, 20), 2, 3).with_origin(51.43, 6.76)
    cam = CameraStream(scenario, StreamConfig(scenario_path="unused", fps=fps, render_workers=workers,
                                              camera=CameraModel(image_w_px=320, image_h_px=180)))
    lock = threading.Lock()
    active, peak = [0], [0]

    def fake_render(index: int) -> bytes:
        with lock:
            active[0] += 1
            peak[0] = max(peak[0], active[0])
        time.sleep(durations_s[index % len(durations_s)])
        with lock:
            active[0] -= 1
        return str(index).encode()

    published: list[int] = []

    def publish(index: int, jpeg: bytes) -> None:
        assert jpeg == str(index).encode()
        published.append(index)

    cam.render_jpeg = fake_render  # type: ignore[method-assign]
    cam.publish = publish  # type: ignore[method-assign]
    with contextlib.suppress(TimeoutError):
        asyncio.run(asyncio.wait_for(cam.render_loop(), run_s))
    return published, peak[0]


def test_render_workers_publish_in_order_when_frames_finish_out_of_order() -> None:
    # Odd frames take 95 ms, even ones 30 ms: frame 2 finishes before frame 1.
    published, peak = _paced_stream([0.03, 0.095], workers=2, fps=20.0, run_s=1.0)
    assert published == list(range(len(published))) and len(published) >= 10
    assert peak == 2


@pytest.mark.parametrize(("workers", "least", "most"), [(1, 6, 12), (2, 16, 21)])
def test_render_workers_keep_a_rate_one_renderer_cannot(workers: int, least: int, most: int) -> None:
    # 90 ms per frame at 20 fps: one worker manages ~11 frames a second, two keep the 20.
    published, peak = _paced_stream([0.09], workers=workers, fps=20.0, run_s=1.0)
    assert least <= len(published) <= most and peak == workers
