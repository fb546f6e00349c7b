"""The live camera: follows a MAVLink vehicle and serves what it sees as MJPEG over HTTP.

    http://127.0.0.1:PORT/stream.mjpg   multipart/x-mixed-replace; boundary=yardscanframe
    http://127.0.0.1:PORT/frame.jpg     the latest frame as one JPEG

The vehicle (for example the simulated one, with an extra `udpout:127.0.0.1:14551` link)
sends GLOBAL_POSITION_INT (position, altitude above home, velocity, heading) and ATTITUDE
(roll, pitch); pymavlink reads them on `mavlink` (default `udpin:127.0.0.1:14551`). The
home altitude is taken as the yard's ground. Every 1/fps s the latest pose is rendered
(in a worker thread, so the server stays responsive), JPEG-encoded once, and handed to
each client through a one-slot queue: a slow client skips frames, it never delays the
others. Until the first position arrives, and whenever telemetry is older than
`stale_after_s`, the frame says so in text on grey.

Each part carries `Content-Type`, `Content-Length` and `X-Frame-Index`, which is what
OpenCV's FFmpeg backend (`cv2.VideoCapture(url)`) needs to read it like an IP camera.

Every rendered frame carries its capture time burnt into its top-left corner
(`scanner.timecode`): the ``time_boot_ms`` of the GLOBAL_POSITION_INT whose position it was
rendered from, so a reader can match it to that exact telemetry sample however late it arrives
(`X-Frame-Index` and HTTP headers are out of reach of `cv2.VideoCapture`). Placeholder frames
(no pose) carry no code.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import os
import socket
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import cv2
import numpy as np

from scanner.timecode import draw_timecode
from sitl.conditions import condition
from sitl.errors import StreamError
from sitl.render import Pose, Renderer
from sitl.scenario import Scenario
from yardcore.camera import CameraModel

log = logging.getLogger(__name__)

BOUNDARY = "yardscanframe"
REQUEST_TIMEOUT_S = 5.0
SEND_TIMEOUT_S = 5.0
SEND_BUFFER_BYTES = 256 * 1024


@dataclass(frozen=True)
class StreamConfig:
    scenario_path: str | os.PathLike[str]
    camera: CameraModel = field(default_factory=lambda: CameraModel(image_w_px=1920, image_h_px=1080))
    mavlink: str = "udpin:127.0.0.1:14551"
    port: int = 8554
    host: str = "127.0.0.1"
    fps: float = 15.0
    jpeg_quality: int = 85
    condition_name: str = "indoor"
    condition_seed: int = 0
    duration_s: float | None = None
    stale_after_s: float = 2.0
    render_workers: int = 1


@dataclass(frozen=True)
class Fix:
    """The pose at one GLOBAL_POSITION_INT: the attitude is the one known when it arrived, as a
    MAVLink reader keyed by `time_boot_ms` (the scanner daemon) will pair them."""

    lat: float
    lon: float
    time_boot_ms: int
    alt_m: float
    heading_deg: float
    roll_deg: float
    pitch_deg: float


@dataclass
class Telemetry:
    """The latest vehicle state, as read from MAVLink (lat/lon in degrees, metres, degrees)."""

    lat: float | None = None
    lon: float | None = None
    alt_m: float = 0.0
    heading_deg: float = 0.0
    roll_deg: float = 0.0
    pitch_deg: float = 0.0
    speed_m_s: float = 0.0
    fix: Fix | None = None  # swapped in one step: the render thread reads it whole
    updated_monotonic: float | None = None

    def apply(self, msg) -> None:
        kind = msg.get_type()
        if kind == "GLOBAL_POSITION_INT":
            self.lat, self.lon = msg.lat / 1e7, msg.lon / 1e7
            self.alt_m = msg.relative_alt / 1000.0
            self.speed_m_s = math.hypot(msg.vx, msg.vy) / 100.0
            if msg.hdg != 65535:
                self.heading_deg = msg.hdg / 100.0
            self.fix = Fix(self.lat, self.lon, int(msg.time_boot_ms), self.alt_m, self.heading_deg, self.roll_deg,
                           self.pitch_deg)
            self.updated_monotonic = time.monotonic()
        elif kind == "ATTITUDE":
            self.roll_deg, self.pitch_deg = math.degrees(msg.roll), math.degrees(msg.pitch)


def placeholder_frame(camera: CameraModel, text: str) -> np.ndarray:
    img = np.full((camera.image_h_px, camera.image_w_px, 3), 96, np.uint8)
    scale = camera.image_w_px / 1600
    cv2.putText(img, text, (int(40 * scale), camera.image_h_px // 2), cv2.FONT_HERSHEY_SIMPLEX, scale,
                (230, 230, 230), max(1, int(2 * scale)), cv2.LINE_AA)
    return img


def mjpeg_part(jpeg: bytes, index: int) -> bytes:
    head = (f"--{BOUNDARY}\r\nContent-Type: image/jpeg\r\nContent-Length: {len(jpeg)}\r\n"
            f"X-Frame-Index: {index}\r\n\r\n").encode("ascii")
    return head + jpeg + b"\r\n"


class CameraStream:
    """Renders the vehicle's view at a fixed rate and fans JPEG frames out to HTTP clients."""

    def __init__(self, scenario: Scenario, cfg: StreamConfig) -> None:
        from sitl.scenario_io import frame_of

        if not 0 < cfg.fps <= 120:
            raise StreamError(f"fps must lie in (0, 120], got {cfg.fps}")
        if not 1 <= cfg.jpeg_quality <= 100:
            raise StreamError(f"JPEG quality must lie in [1, 100], got {cfg.jpeg_quality}")
        if not 1 <= cfg.render_workers <= 16:
            raise StreamError(f"render workers must lie in [1, 16], got {cfg.render_workers}")
        self.cfg = cfg
        self.scenario = scenario
        self.frame = frame_of(scenario)
        self.renderer = Renderer(scenario, cfg.camera)
        self.cond = condition(cfg.condition_name, cfg.condition_seed)
        q = cfg.jpeg_quality if self.cond.jpeg_quality is None else min(cfg.jpeg_quality, self.cond.jpeg_quality)
        self.quality = q
        self.telemetry = Telemetry()
        self.latest: bytes | None = None
        self.index = -1
        self.clients: set[asyncio.Queue[tuple[int, bytes]]] = set()
        self.frames_rendered = 0
        self._warned_motion = False

    # ----------------------------------------------------------------- frames
    def pose(self) -> Pose | str:
        return self.pose_and_time()[0]

    def pose_and_time(self) -> tuple[Pose | str, int | None]:
        """The pose to render (or why there is none) and the time_boot_ms of its position."""
        t = self.telemetry
        fix = t.fix
        if fix is None or t.updated_monotonic is None:
            return f"waiting for MAVLink on {self.cfg.mavlink}", None
        if time.monotonic() - t.updated_monotonic > self.cfg.stale_after_s:
            return "telemetry lost", None
        x, y = self.frame.to_local(fix.lon, fix.lat)
        return Pose(float(x), float(y), fix.alt_m, fix.heading_deg, fix.roll_deg, fix.pitch_deg), fix.time_boot_ms

    def render_jpeg(self, index: int) -> bytes:
        pose, time_boot_ms = self.pose_and_time()
        if isinstance(pose, str):
            img = placeholder_frame(self.cfg.camera, pose)
        else:
            try:
                img = self.renderer.render(pose, self.cond, frame_index=index,
                                           speed_m_s=self.telemetry.speed_m_s, compress=False)
            except Exception as exc:  # a pose the camera cannot show (on the ground, tilted)
                log.debug("frame %d not rendered: %s", index, exc)
                img = placeholder_frame(self.cfg.camera, f"no image: {exc}")
            else:
                if time_boot_ms is not None:
                    draw_timecode(img, time_boot_ms & 0xFFFFFFFF)
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, self.quality])
        if not ok:
            raise StreamError("JPEG encoding failed")
        return buf.tobytes()

    def publish(self, index: int, jpeg: bytes) -> None:
        self.latest, self.index = jpeg, index
        for q in self.clients:
            if q.full():
                q.get_nowait()  # latest frame wins
            q.put_nowait((index, jpeg))

    def check_motion(self) -> None:
        """Warn once if the ground slides more than a third of the footprint between frames."""
        t = self.telemetry
        if self._warned_motion or t.updated_monotonic is None or t.alt_m <= 0.5:
            return
        along_m = self.cfg.camera.footprint_m(t.alt_m)[1]
        step_m = t.speed_m_s / self.cfg.fps
        if step_m > along_m / 3:
            self._warned_motion = True
            log.warning("the ground moves %.1f m between frames, more than a third of the %.1f m footprint: "
                        "raise --fps to at least %.0f", step_m, along_m, math.ceil(3 * t.speed_m_s / along_m))

    async def render_loop(self) -> None:
        """Start a frame every 1/fps s on one of `render_workers` threads; publish them in order.

        A frame takes longer to render and encode than a fast camera's period, so up to
        `render_workers` frames are in flight at once (OpenCV releases the GIL); each is posed
        when it starts, and its burnt-in timecode names that pose, so the extra delay costs a
        reader nothing. When every worker is busy the clock slips rather than queueing frames.
        """
        period = 1.0 / self.cfg.fps
        loop = asyncio.get_running_loop()
        slots = asyncio.Semaphore(self.cfg.render_workers)
        in_order: asyncio.Queue[tuple[int, asyncio.Future[bytes]]] = asyncio.Queue()
        with ThreadPoolExecutor(self.cfg.render_workers, thread_name_prefix="render") as pool:
            async with asyncio.TaskGroup() as tg:
                tg.create_task(self._publish_in_order(in_order, slots))
                next_t = time.monotonic()
                index = 0
                while True:
                    self.check_motion()
                    await slots.acquire()
                    in_order.put_nowait((index, loop.run_in_executor(pool, self.render_jpeg, index)))
                    index += 1
                    next_t += period
                    delay = next_t - time.monotonic()
                    if delay < -period:  # slower than the frame rate: drop, don't queue up
                        next_t = time.monotonic()
                        delay = 0.0
                    await asyncio.sleep(max(delay, 0.0))

    async def _publish_in_order(self, in_order: asyncio.Queue[tuple[int, asyncio.Future[bytes]]],
                                slots: asyncio.Semaphore) -> None:
        while True:
            index, frame = await in_order.get()
            try:
                jpeg = await frame
            finally:
                slots.release()
            self.publish(index, jpeg)
            self.frames_rendered += 1

    # ---------------------------------------------------------------- MAVLink
    async def mavlink_loop(self) -> None:
        from pymavlink import mavutil

        try:
            conn = await asyncio.to_thread(mavutil.mavlink_connection, self.cfg.mavlink, source_system=255,
                                           source_component=100)
        except Exception as exc:
            raise StreamError(f"cannot open MAVLink {self.cfg.mavlink}: {exc}") from None
        try:
            while True:
                msg = await asyncio.to_thread(conn.recv_match, type=["GLOBAL_POSITION_INT", "ATTITUDE"],
                                              blocking=True, timeout=0.2)
                if msg is not None:
                    self.telemetry.apply(msg)
        finally:
            conn.close()

    # ------------------------------------------------------------------- HTTP
    async def handle(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            async with asyncio.timeout(REQUEST_TIMEOUT_S):
                request = await reader.readline()
                while await reader.readline() not in (b"\r\n", b"\n", b""):
                    pass
            parts = request.decode("latin-1").split()
            path = parts[1].split("?")[0] if len(parts) >= 2 else ""
            if len(parts) < 2 or parts[0] != "GET":
                await self._reply(writer, "405 Method Not Allowed", "text/plain", b"GET only\n")
            elif path == "/stream.mjpg":
                await self._stream(writer)
            elif path == "/frame.jpg" and self.latest is not None:
                await self._reply(writer, "200 OK", "image/jpeg", self.latest)
            elif path == "/":
                body = (f"yardscan camera: /stream.mjpg (MJPEG), /frame.jpg; {self.cfg.camera.image_w_px}x"
                        f"{self.cfg.camera.image_h_px} at {self.cfg.fps:g} fps\n").encode()
                await self._reply(writer, "200 OK", "text/plain", body)
            else:
                await self._reply(writer, "404 Not Found", "text/plain", b"not found\n")
        except (TimeoutError, ConnectionError):
            pass
        finally:
            writer.close()
            with contextlib.suppress(Exception):
                await writer.wait_closed()

    async def _reply(self, writer: asyncio.StreamWriter, status: str, ctype: str, body: bytes) -> None:
        writer.write(f"HTTP/1.0 {status}\r\nContent-Type: {ctype}\r\nContent-Length: {len(body)}\r\n"
                     "Connection: close\r\n\r\n".encode() + body)
        async with asyncio.timeout(SEND_TIMEOUT_S):
            await writer.drain()

    async def _stream(self, writer: asyncio.StreamWriter) -> None:
        queue: asyncio.Queue[tuple[int, bytes]] = asyncio.Queue(maxsize=1)
        self.clients.add(queue)
        peer = writer.get_extra_info("peername")
        sock = writer.get_extra_info("socket")
        if sock is not None:  # a small send buffer keeps a slow reader's frames fresh, not queued
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SEND_BUFFER_BYTES)
        log.info("stream client %s connected", peer)
        try:
            writer.write((f"HTTP/1.0 200 OK\r\nContent-Type: multipart/x-mixed-replace; boundary={BOUNDARY}\r\n"
                          "Cache-Control: no-cache, no-store\r\nPragma: no-cache\r\nConnection: close\r\n\r\n")
                         .encode())
            if self.latest is not None:
                writer.write(mjpeg_part(self.latest, self.index))
            while True:
                async with asyncio.timeout(SEND_TIMEOUT_S):
                    await writer.drain()
                async with asyncio.timeout(max(10.0, 5.0 / self.cfg.fps)):
                    index, jpeg = await queue.get()
                writer.write(mjpeg_part(jpeg, index))
        finally:
            self.clients.discard(queue)
            log.info("stream client %s left", peer)


async def run(scenario: Scenario, cfg: StreamConfig, started: asyncio.Event | None = None) -> CameraStream:
    """Serve until `cfg.duration_s` elapses (or forever); returns the stream for its counters."""
    cam = CameraStream(scenario, cfg)
    try:
        server = await asyncio.start_server(cam.handle, cfg.host, cfg.port)
    except OSError as exc:
        raise StreamError(f"cannot listen on http://{cfg.host}:{cfg.port}: {exc.strerror or exc}") from None
    log.info("camera stream on http://%s:%d/stream.mjpg (%dx%d, %g fps, following %s)", cfg.host, cfg.port,
             cfg.camera.image_w_px, cfg.camera.image_h_px, cfg.fps, cfg.mavlink)
    try:
        async with server:
            if started is not None:
                started.set()
            async with asyncio.TaskGroup() as tg:
                tasks = [tg.create_task(cam.render_loop()), tg.create_task(cam.mavlink_loop()),
                         tg.create_task(server.serve_forever())]
                if cfg.duration_s is not None:
                    await asyncio.sleep(cfg.duration_s)
                    for t in tasks:
                        t.cancel()
    except* StreamError as eg:
        raise eg.exceptions[0] from None
    return cam


def serve(cfg: StreamConfig) -> None:
    """Blocking entry point for the CLI."""
    from sitl.scenario_io import read_scenario

    if cfg.host not in ("127.0.0.1", "localhost", "::1"):
        raise StreamError(f"the camera serves on loopback only, not {cfg.host}")
    scenario = read_scenario(cfg.scenario_path)
    if cfg.render_workers > 1:  # frames in parallel, each on one OpenCV thread: less hand-off overhead
        cv2.setNumThreads(1)
    asyncio.run(run(scenario, cfg))
