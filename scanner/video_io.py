"""The video edge: frames from a file, a stream URL, a V4L2 device or a folder of images.

`open_source(spec)` picks the reader:

* a folder → `FolderSource` (images in name order; an unreadable one is a corrupt frame);
* ``http://``, ``https://``, ``rtsp://``, ``udp://``, ``tcp://`` URLs, ``/dev/videoN`` or an
  integer → `CaptureSource`, *live*: a failed read is an outage, retried with backoff
  (`yardcore.retry.Backoff`: 0.5 s doubling to 5 s);
* anything else → `CaptureSource` on a video file, *finite*: a failed read is the end.

`FrameReader.run` does the blocking ``read`` in a worker thread and hands frames to the
processor. Live sources go through a size-1 `LatestFrameQueue`: a new frame replaces one the
processor has not taken yet, so latency stays bounded by one frame interval plus one
processing time, however slow processing is. Finite sources use backpressure instead (every
frame is processed) unless `pace_fps` makes them behave like a camera.

Every frame read is checked for a burnt-in capture timecode (`scanner.timecode`, drawn by
``yard-sitl stream``); a valid one becomes `CapturedFrame.vehicle_time_ms`.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import time
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from scanner.errors import SourceError
from scanner.timecode import read_timecode
from yardcore.retry import Backoff, sleep_unless_stopped

log = logging.getLogger(__name__)

IMAGE_SUFFIXES = frozenset({".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".pgm", ".ppm"})
LIVE_SCHEMES = ("http://", "https://", "rtsp://", "rtsps://", "udp://", "tcp://", "rtp://", "srt://")
OPEN_TIMEOUT_MS = 5000
READ_TIMEOUT_MS = 5000
LOW_DELAY_FFMPEG_OPTIONS = "fflags;nobuffer|flags;low_delay"
REOPEN_FIRST_S = 0.5  # the first pause before reopening a live source that failed


@contextlib.contextmanager
def _ffmpeg_options(options: str | None) -> Iterator[None]:
    """Hand `options` to the FFmpeg capture opened inside the block, and to nothing else.

    OpenCV reads OPENCV_FFMPEG_CAPTURE_OPTIONS when a capture opens; left set, the low-delay
    flags meant for live streams would make every later file capture in the process drop its
    last frame. An operator's own setting wins.
    """
    key = "OPENCV_FFMPEG_CAPTURE_OPTIONS"
    if options is None or key in os.environ:
        yield
        return
    os.environ[key] = options
    try:
        yield
    finally:
        os.environ.pop(key, None)


@dataclass(frozen=True)
class CapturedFrame:
    """One frame as read: its index in the source, its read time (monotonic s) and pixels.

    `image` is None for a corrupt frame (undecodable file, empty buffer). `vehicle_time_ms` is
    the vehicle time (MAVLink ``time_boot_ms``) of the pose the frame shows, when the frame
    carries a valid timecode; None otherwise.
    """

    index: int
    t_s: float
    image: np.ndarray | None
    name: str | None = None
    vehicle_time_ms: int | None = None


class FrameSource(Protocol):
    """Something that yields frames. `read` blocks; it returns None at the end or on an outage."""

    live: bool
    description: str

    def open(self) -> None: ...

    def read(self) -> tuple[np.ndarray | None, str | None] | None: ...

    def close(self) -> None: ...


def is_live_spec(spec: str) -> bool:
    return spec.startswith(LIVE_SCHEMES) or spec.startswith("/dev/video") or spec.isdigit()


def open_source(spec: str) -> FrameSource:
    """The `FrameSource` for a `--source` value. Raises SourceError for a missing file or folder."""
    if is_live_spec(spec):
        return CaptureSource(spec, live=True)
    path = Path(spec)
    if path.is_dir():
        return FolderSource(path)
    if not path.is_file():
        raise SourceError(f"video source {spec!r} is neither a file, a folder, a device nor a stream URL")
    return CaptureSource(spec, live=False)


class CaptureSource:
    """`cv2.VideoCapture` on a file, a stream URL or a camera device."""

    def __init__(self, spec: str, *, live: bool) -> None:
        self.spec = spec
        self.live = live
        self.description = _redact(spec)
        self._cap: Any = None

    def open(self) -> None:
        import cv2

        if self.spec.isdigit() or self.spec.startswith("/dev/video"):
            index = int(self.spec) if self.spec.isdigit() else int(self.spec.removeprefix("/dev/video") or 0)
            cap = cv2.VideoCapture(index, cv2.CAP_V4L2)
        else:
            params = [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, OPEN_TIMEOUT_MS,
                      cv2.CAP_PROP_READ_TIMEOUT_MSEC, READ_TIMEOUT_MS]
            with _ffmpeg_options(LOW_DELAY_FFMPEG_OPTIONS if self.live else None):
                cap = cv2.VideoCapture(self.spec, cv2.CAP_FFMPEG, params)
        if not cap.isOpened():
            cap.release()
            raise SourceError(f"cannot open video source {self.description}")
        self._cap = cap

    def read(self) -> tuple[np.ndarray | None, str | None] | None:
        if self._cap is None:
            return None
        ok, frame = self._cap.read()
        if not ok:
            return None
        if frame is None or frame.size == 0 or frame.ndim not in (2, 3):
            return None, None
        return frame, None

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None


class FolderSource:
    """The images of a folder, in name order. An unreadable image is a corrupt frame, not the end."""

    live = False

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.description = str(folder)
        self._files: Iterator[Path] = iter(())

    def open(self) -> None:
        files = sorted(p for p in self.folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not files:
            raise SourceError(f"folder {self.folder} holds no images ({', '.join(sorted(IMAGE_SUFFIXES))})")
        self._files = iter(files)

    def read(self) -> tuple[np.ndarray | None, str | None] | None:
        import cv2

        path = next(self._files, None)
        if path is None:
            return None
        try:
            data = np.fromfile(path, dtype=np.uint8)
        except OSError:
            return None, path.name
        image = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
        return image, path.name

    def close(self) -> None:
        self._files = iter(())


class LatestFrameQueue:
    """A size-1 frame queue. `put_latest` replaces an untaken frame (counted in `dropped`);
    `put_wait` waits for room instead. After `close`, `get` drains what is left, then gives None.
    """

    def __init__(self) -> None:
        self._slot: deque[CapturedFrame] = deque()
        self._item = asyncio.Event()
        self._space = asyncio.Event()
        self._space.set()
        self._closed = False
        self.dropped = 0

    def put_latest(self, frame: CapturedFrame) -> None:
        if self._slot:
            self._slot.popleft()
            self.dropped += 1
        self._slot.append(frame)
        self._space.clear()
        self._item.set()

    async def put_wait(self, frame: CapturedFrame) -> None:
        while self._slot and not self._closed:
            await self._space.wait()
        self.put_latest(frame)

    def close(self) -> None:
        self._closed = True
        self._item.set()
        self._space.set()

    async def get(self) -> CapturedFrame | None:
        """The next frame, or None once the queue is closed and empty."""
        while not self._slot:
            if self._closed:
                return None
            self._item.clear()
            await self._item.wait()
        frame = self._slot.popleft()
        self._space.set()
        return frame

    def qsize(self) -> int:
        return len(self._slot)


@dataclass
class VideoStatus:
    up: bool = False
    frames: int = 0
    corrupt: int = 0
    outages: int = 0
    ended: bool = False

    @property
    def label(self) -> str:
        if self.ended:
            return "ended"
        return "up" if self.up else "down"


class FrameReader:
    """Reads a `FrameSource` in a worker thread into a `LatestFrameQueue` until `stop` or the end.

    Puts None on the queue once the source has ended (finite sources) or `stop` is set.
    """

    def __init__(
        self,
        source: FrameSource,
        queue: LatestFrameQueue,
        *,
        pace_fps: float | None = None,
        backoff_max_s: float = 5.0,
        start_index: int = 0,
    ) -> None:
        self.source = source
        self.queue = queue
        self.pace_fps = pace_fps
        self.backoff = Backoff(min(REOPEN_FIRST_S, backoff_max_s), backoff_max_s)
        self.status = VideoStatus()
        self._next_index = start_index
        self._outage_logged = False

    @property
    def latest_wins(self) -> bool:
        return self.source.live or self.pace_fps is not None

    async def run(self, stop: asyncio.Event) -> None:
        try:
            await self._run(stop)
        finally:
            await asyncio.to_thread(self.source.close)
            self.status.up = False
            self.queue.close()

    async def _run(self, stop: asyncio.Event) -> None:
        failures = 0  # openings in a row that failed
        while not stop.is_set():
            try:
                await asyncio.to_thread(self.source.open)
            except SourceError as exc:
                if not self.source.live:
                    raise
                self._outage(str(exc))
                failures += 1
                await sleep_unless_stopped(stop, self.backoff.delay_s(failures))
                continue
            self._restored()
            failures = 0
            await self._read_until_end(stop)
            if not self.source.live:
                self.status.ended = True
                return
            await asyncio.to_thread(self.source.close)
            if not stop.is_set():
                self._outage(f"video stream {self.source.description} stopped delivering frames")

    async def _read_until_end(self, stop: asyncio.Event) -> None:
        period_s = 1.0 / self.pace_fps if self.pace_fps else 0.0
        next_t = time.monotonic()
        while not stop.is_set():
            got = await asyncio.to_thread(_read_stamped, self.source)
            if got is None:
                return
            image, name, vehicle_time_ms = got
            frame = CapturedFrame(self._next_index, time.monotonic(), image, name, vehicle_time_ms)
            self._next_index += 1
            self.status.frames += 1
            if image is None:
                self.status.corrupt += 1
            if self.latest_wins:
                self.queue.put_latest(frame)
            else:
                await self.queue.put_wait(frame)
            if period_s:
                next_t += period_s
                await sleep_unless_stopped(stop, next_t - time.monotonic())

    def _outage(self, reason: str) -> None:
        if self.status.up:
            self.status.outages += 1
        self.status.up = False
        if not self._outage_logged:
            log.warning("video lost: %s (retrying with backoff)", reason)
            self._outage_logged = True

    def _restored(self) -> None:
        self.status.up = True
        if self._outage_logged:
            log.warning("video %s restored", self.source.description)
        else:
            log.info("video %s open", self.source.description)
        self._outage_logged = False


def _read_stamped(source: FrameSource) -> tuple[np.ndarray | None, str | None, int | None] | None:
    """`source.read()` plus the frame's timecode (a few pixel samples: cheap in the worker thread)."""
    got = source.read()
    if got is None:
        return None
    image, name = got
    return image, name, read_timecode(image) if image is not None else None


def _redact(spec: str) -> str:
    """The source spec without any user:password in a URL, for logs."""
    if "://" in spec and "@" in spec.split("://", 1)[1].split("/", 1)[0]:
        scheme, rest = spec.split("://", 1)
        return f"{scheme}://***@{rest.split('@', 1)[1]}"
    return spec


