"""The daemon's one-line status: rates, drops, latency, graph size, mission progress, links.

Pure: `DaemonCounters` are plain numbers the daemon keeps; `format_status` turns a snapshot of
them into the line the CLI shows (through tqdm) and logs.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass


@dataclass
class DaemonCounters:
    """Running totals. `frames_*` count frames since this daemon process started."""

    frames_read: int = 0
    frames_processed: int = 0
    frames_dropped: int = 0
    frames_corrupt: int = 0
    frames_failed: int = 0
    frames_skipped_ground: int = 0
    frames_skipped_turning: int = 0
    frames_with_tags: int = 0
    detections: int = 0
    last_latency_ms: float | None = None
    max_latency_ms: float = 0.0
    last_process_ms: float | None = None

    @property
    def frames_read_total(self) -> int:
        """Frames taken off the queue: processed, skipped or corrupt."""
        return (self.frames_processed + self.frames_skipped_ground + self.frames_skipped_turning
                + self.frames_corrupt + self.frames_failed)


@dataclass(frozen=True)
class StatusView:
    fps: float
    counters: DaemonCounters
    products: int
    relations: int
    sortie: int | None
    waypoint: int | None
    mode: str | None
    video: str
    mavlink: str
    upload: str
    mavlink_ignored: int = 0  # messages from senders other than the autopilot
    mavlink_malformed: int = 0  # messages dropped for malformed fields or undecodable bytes


class RateMeter:
    """Events per second over a sliding window of the last `window_s` seconds."""

    def __init__(self, window_s: float = 5.0) -> None:
        self.window_s = window_s
        self._samples: deque[tuple[float, int]] = deque()

    def sample(self, t_s: float, count: int) -> float:
        """Record the running total `count` at time `t_s`; return the rate over the window."""
        self._samples.append((t_s, count))
        while len(self._samples) > 2 and t_s - self._samples[0][0] > self.window_s:
            self._samples.popleft()
        t0, c0 = self._samples[0]
        return (count - c0) / (t_s - t0) if t_s > t0 else 0.0


def format_status(view: StatusView) -> str:
    """E.g. ``9.8 fps | 1200 done, 30 dropped, 0 corrupt, 50 on ground | lat 41 ms | ...``.

    The MAVLink link's state carries the messages it dropped, when there are any:
    ``mavlink up (120 ignored, 2 malformed)``."""
    c = view.counters
    latency = f"{c.last_latency_ms:.0f} ms" if c.last_latency_ms is not None else "-"
    mission = "no mission"
    if view.sortie:
        wp = "-" if view.waypoint is None else str(view.waypoint)
        mission = f"sortie {view.sortie} wp {wp}"
    if view.mode:
        mission += f" {view.mode}"
    dropped = [f"{n} {what}" for n, what in ((view.mavlink_ignored, "ignored"),
                                              (view.mavlink_malformed, "malformed")) if n]
    mavlink = f"{view.mavlink} ({', '.join(dropped)})" if dropped else view.mavlink
    return (f"{view.fps:4.1f} fps | {c.frames_processed} done, {c.frames_dropped} dropped, "
            f"{c.frames_corrupt} corrupt, {c.frames_skipped_ground} on ground, {c.frames_skipped_turning} turning | "
            f"lat {latency} | "
            f"{view.products} products, {view.relations} relations | {mission} | "
            f"video {view.video}, mavlink {mavlink}, upload {view.upload}")
