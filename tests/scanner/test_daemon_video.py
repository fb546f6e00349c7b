"""The daemon's video edge: latest-frame-wins latency bound, folders with corrupt frames, and
reconnecting to a real MJPEG-over-HTTP stream read through cv2.VideoCapture."""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import cv2
import numpy as np
import pytest

from scanner import video_io
from scanner.video_io import (
    CapturedFrame,
    FrameReader,
    LatestFrameQueue,
    SourceError,
    open_source,
)


class TimedSource:
    """A live camera stand-in: one frame every `period_s`, `count` frames, then the end."""

    live = True
    description = "timed"

    def __init__(self, period_s: float, count: int, shape: tuple[int, int] = (48, 64)) -> None:
        self.period_s = period_s
        self.count = count
        self.shape = shape
        self.opened = 0
        self._sent = 0
        self._next_t = 0.0

    def open(self) -> None:
        self.opened += 1
        if self.opened > 1:
            raise SourceError("gone")
        self._next_t = time.monotonic()

    def read(self):
        if self._sent >= self.count:
            return None
        self._next_t += self.period_s
        time.sleep(max(0.0, self._next_t - time.monotonic()))
        self._sent += 1
        return np.full(self.shape, self._sent % 256, np.uint8), None

    def close(self) -> None:
        pass


async def test_a_live_source_that_cannot_be_opened_is_retried_after_0_5_s_doubling_to_5_s(monkeypatch) -> None:
    pauses: list[float] = []

    async def pause(stop: asyncio.Event, delay_s: float) -> bool:
        pauses.append(delay_s)
        if len(pauses) == 6:
            stop.set()
        return stop.is_set()

    source = TimedSource(0.01, 0)
    source.opened = 1  # every open from now on fails
    monkeypatch.setattr(video_io, "sleep_unless_stopped", pause)
    reader = FrameReader(source, LatestFrameQueue())
    async with asyncio.timeout(10):
        await reader.run(asyncio.Event())
    assert pauses == [0.5, 1, 2, 4, 5, 5] and source.opened == 7


async def test_latest_frame_wins_bounds_latency_when_processing_is_slow() -> None:
    period_s, work_s = 0.01, 0.05
    source = TimedSource(period_s, count=120)
    queue = LatestFrameQueue()
    reader = FrameReader(source, queue, backoff_max_s=0.1)
    stop = asyncio.Event()
    latencies: list[float] = []
    indices: list[int] = []

    async def slow_consumer() -> None:
        while (frame := await queue.get()) is not None:
            latencies.append(time.monotonic() - frame.t_s)
            indices.append(frame.index)
            await asyncio.to_thread(time.sleep, work_s)
            if frame.index >= 100:
                stop.set()

    async with asyncio.timeout(15):
        async with asyncio.TaskGroup() as tg:
            tg.create_task(reader.run(stop))
            tg.create_task(slow_consumer())
    # An unbounded queue would make the 20th frame wait ~20 × 40 ms; here every frame is fresh.
    assert len(latencies) >= 10
    assert max(latencies) < 2 * period_s + 0.05, latencies
    assert queue.dropped >= 50
    assert indices == sorted(indices)


async def test_latest_queue_close_drains_then_ends() -> None:
    q = LatestFrameQueue()
    q.put_latest(CapturedFrame(0, 0.0, None))
    q.put_latest(CapturedFrame(1, 0.0, None))
    q.close()
    assert (await q.get()).index == 1
    assert await q.get() is None
    assert q.dropped == 1


async def test_folder_source_counts_corrupt_frames_and_processes_all(tmp_path: Path) -> None:
    for i in range(5):
        cv2.imwrite(str(tmp_path / f"f{i:02d}.png"), np.full((32, 32, 3), i * 40, np.uint8))
    (tmp_path / "f02.png").write_bytes(b"\x89PNG not really")
    (tmp_path / "f05.jpg").write_bytes(b"")
    (tmp_path / "notes.txt").write_text("ignored")
    source = open_source(str(tmp_path))
    queue = LatestFrameQueue()
    reader = FrameReader(source, queue)
    stop = asyncio.Event()
    got: list[CapturedFrame] = []

    async def consume() -> None:
        while (frame := await queue.get()) is not None:
            got.append(frame)
            await asyncio.sleep(0.01)  # slower than the reader: backpressure, no drops

    async with asyncio.timeout(10):
        async with asyncio.TaskGroup() as tg:
            tg.create_task(reader.run(stop))
            tg.create_task(consume())
    assert [f.name for f in got] == ["f00.png", "f01.png", "f02.png", "f03.png", "f04.png", "f05.jpg"]
    assert [f.image is None for f in got] == [False, False, True, False, False, True]
    assert reader.status.corrupt == 2 and reader.status.ended and queue.dropped == 0


def test_missing_source_is_a_source_error(tmp_path: Path) -> None:
    with pytest.raises(SourceError, match="neither a file"):
        open_source(str(tmp_path / "nope.mp4"))
    with pytest.raises(SourceError, match="no images"):
        open_source(str(tmp_path)).open()


class MjpegServer:
    """A real MJPEG-over-HTTP camera on 127.0.0.1 that can drop its stream and come back."""

    def __init__(self, fps: float = 30.0) -> None:
        self.fps = fps
        self.available = threading.Event()
        self.available.set()
        self.connections = 0
        owner = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args) -> None:
                pass

            def do_GET(self) -> None:
                if not owner.available.is_set():
                    self.send_error(503)
                    return
                owner.connections += 1
                self.send_response(200)
                self.send_header("Content-Type", "multipart/x-mixed-replace; boundary=frame")
                self.end_headers()
                n = 0
                try:
                    while owner.available.is_set():
                        img = np.zeros((120, 160, 3), np.uint8)
                        cv2.putText(img, str(n), (10, 80), cv2.FONT_HERSHEY_SIMPLEX, 2, (255, 255, 255), 3)
                        jpg = cv2.imencode(".jpg", img)[1].tobytes()
                        self.wfile.write(b"--frame\r\nContent-Type: image/jpeg\r\n"
                                         + f"Content-Length: {len(jpg)}\r\n\r\n".encode() + jpg + b"\r\n")
                        n += 1
                        time.sleep(1.0 / owner.fps)
                except (BrokenPipeError, ConnectionResetError):
                    pass

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.httpd.daemon_threads = True
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}/stream.mjpg"
        self._thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)

    def __enter__(self) -> MjpegServer:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.available.clear()
        self.httpd.shutdown()
        self.httpd.server_close()


@pytest.mark.timeout(60)
async def test_stream_reconnects_after_an_outage_and_logs_it_once(caplog) -> None:
    caplog.set_level(logging.INFO, logger="scanner.video_io")
    with MjpegServer() as server:
        source = open_source(server.url)
        assert source.live
        queue = LatestFrameQueue()
        reader = FrameReader(source, queue, backoff_max_s=0.5)
        stop = asyncio.Event()
        frames_before = frames_after = 0

        async def consume() -> None:
            nonlocal frames_before, frames_after
            while (frame := await queue.get()) is not None:
                assert frame.image is not None and frame.image.shape == (120, 160, 3)
                if reader.status.outages == 0:
                    frames_before += 1
                else:
                    frames_after += 1
                if frames_after >= 5:
                    stop.set()

        async def outage() -> None:
            while frames_before < 5:
                await asyncio.sleep(0.05)
            server.available.clear()  # the camera drops off for about 2 s
            await asyncio.sleep(2.0)
            server.available.set()

        async with asyncio.timeout(45):
            async with asyncio.TaskGroup() as tg:
                tg.create_task(reader.run(stop))
                tg.create_task(consume())
                tg.create_task(outage())
    assert frames_before >= 5 and frames_after >= 5
    assert reader.status.outages == 1
    assert server.connections >= 2
    lost = [r for r in caplog.records if "video lost" in r.getMessage()]
    assert len(lost) == 1, [r.getMessage() for r in caplog.records]
    assert any("restored" in r.getMessage() for r in caplog.records)
