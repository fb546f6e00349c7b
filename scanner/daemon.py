"""`yard-scan run`: the onboard daemon, one asyncio TaskGroup around the scanner core.

Tasks (all stop when `stop` is set, or when a finite source ends):

* **frame reader** — `scanner.video_io.FrameReader`: blocking ``read`` in a thread into a size-1
  latest-frame-wins queue (live sources), so a slow processor sees fresh frames, never a backlog;
* **telemetry** — `scanner.mavlink_io.MavlinkReader`: pymavlink, non-blocking, into a
  `MissionTracker` (armed, PX4 mode, mission item, position, attitude); optionally the flight
  executor's ``flight-log.jsonl``, tailed for sortie numbers and mission-seq → plan-waypoint maps;
* **processor** — each frame is stamped with the mission state nearest in time to its capture
  (sortie, waypoint, lat/lon/height, heading); the capture time is the read time minus the
  camera's latency (`video.latency_s`: exposure, encoding and transport, which an IP camera
  does not report). With `video.estimate_latency` the daemon learns it from the products
  themselves (`scanner.telemetry.LatencyEstimator`: fixes of one product from lanes flown in
  opposite directions disagree by 2 · speed · latency) and applies it to the frames that follow.
  A frame that carries a valid burnt-in timecode (`scanner.timecode`: the vehicle's
  ``time_boot_ms`` of the pose it shows) instead gets the state recorded at exactly that
  GLOBAL_POSITION_INT (`MissionTracker.at_vehicle_time`), however late it arrived; no latency
  is assumed, and the frame's measured delay (read time − receipt of that telemetry) feeds the
  estimator, so frames without a code still get a good one. Each frame is then handed to the
  scanner core in one dedicated worker thread (the core is stateful; the same thread also
  builds the snapshots, so the two never race). Corrupt frames are counted and skipped; so
  are frames taken while disarmed or on the ground, unless `video.process_on_ground`, and, if
  `video.max_yaw_rate_deg_s` is set, frames taken while the vehicle yaws faster than that (measured
  on the receiver's clock): with an unknown delay between the camera and the telemetry, their
  heading — and with it every north-up relation and metric offset they give — is off by
  rate × delay (30 °/s × 0.3 s = 9°). Off by default, because lane-end turns also see tags;
* **snapshot writer** — the twin, written atomically every `output.snapshot_s` and at exit; after each
  sortie (a disarm edge) and at exit it is also queued for upload. A snapshot that cannot be
  written (disk full, read-only folder: any OSError from the writer) is logged once per outage,
  shown on the status line and retried at the next tick; scanning goes on. An upload that could
  not be queued stays due and goes with the next snapshot. Only at exit is a failure fatal: the
  daemon then ends with a `ScannerError` (exit 1) after the outbox flush;
* **uploader** — `scanner.upload.Uploader`, a durable outbox drained with backoff;
* **status** — a status line every `output.status_s` through the `on_status` callback.

Everything the daemon is told comes in one `scanner.daemon_config.DaemonConfig`; `open_daemon`
builds the daemon `yard-scan run` runs from it.

A daemon started with an existing twin continues it: graph, per-waypoint summary, counters,
sortie count and frame numbering come back from the snapshot, so nothing gathered is lost.

Every frame's `Pose` carries its sortie and waypoint, so the core's graph records, for every
product and relation, the waypoints and sorties that saw it, and the twin's per-waypoint
summary (``waypoints``: frames processed, tag detections, distinct products per (sortie,
waypoint)) lets an operator spot lanes with poor reads. The waypoint is the plan waypoint
(route index) when a flight log maps mission items to plan waypoints, else the raw MAVLink
mission sequence number (``daemon.waypoint_basis`` says which).

Restart: `PipelineCore` keeps the previous twin's evidence and folds the new graph into it with
`scanner.twin.combine` (the associative merge), so the continued twin is the merge of every
session's observations.

The twin also carries ``seen_area``: the union of the footprints on the stack-top plane
(`core.tag_height_m` above the take-off point, as the planner's) of every
processed frame with a usable pose, as WGS84 GeoJSON, and its size ``seen_area_m2``
(`scanner.footprint.SeenArea`, built in the core's thread). A warehouse server declares a known
product missing only inside it, so it is conservative; a restart continues it from the old twin.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import signal
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from scanner.daemon_config import CoreConfig, DaemonConfig
from scanner.errors import BadImage, BadParameter, BadTwin, ScannerError
from scanner.mavlink_io import MavlinkReader
from scanner.model import FrameResult, Pose
from scanner.status import DaemonCounters, RateMeter, StatusView, format_status
from scanner.telemetry import FlightLogIndex, LatencyEstimator, MissionState, MissionTracker
from scanner.upload import Uploader, read_token
from scanner.video_io import CapturedFrame, FrameReader, FrameSource, LatestFrameQueue, open_source
from yardcore.flight_log import FlightLogTail
from yardcore.retry import sleep_unless_stopped

if TYPE_CHECKING:
    from scanner.pipeline import PipelineConfig

log = logging.getLogger(__name__)

STOP_POLL_S = 0.2
# A pose older than this (the link dropped) still gives sortie and waypoint, not a position.
MAX_POSE_AGE_S = 2.0
LATENCY_UPDATE_FRAMES = 5  # re-estimate the camera latency every 5 frames with tags


class ScanCore(Protocol):
    """The scanner core as the daemon drives it (`PipelineCore` below is the real one)."""

    def process(self, image: np.ndarray, pose: Pose | None, frame_index: int, t_s: float) -> FrameResult: ...

    def twin(self, extra: dict[str, Any]) -> dict[str, Any]: ...

    @property
    def product_count(self) -> int: ...

    @property
    def relation_count(self) -> int: ...


def pose_for(state: MissionState | None, frame_t_s: float, flight_log: FlightLogIndex | None) -> Pose | None:
    """The `Pose` (with mission provenance) for a frame captured at monotonic `frame_t_s`."""
    if state is None:
        return None
    sortie = state.sortie or None
    if flight_log is not None and flight_log.sortie is not None:
        sortie = flight_log.sortie
    waypoint = state.mission_seq
    if flight_log is not None:
        waypoint = flight_log.waypoint(sortie, state.mission_seq)
    if abs(state.t_s - frame_t_s) > MAX_POSE_AGE_S or not state.has_position:
        return Pose(sortie=sortie, waypoint=waypoint)
    return Pose(lat=state.lat_deg, lon=state.lon_deg, alt_m=state.rel_alt_m,
                heading_deg=state.heading_deg, roll_deg=state.roll_deg, pitch_deg=state.pitch_deg,
                sortie=sortie, waypoint=waypoint)


@dataclass
class DaemonStatus:
    counters: DaemonCounters = field(default_factory=DaemonCounters)
    frame_index: int = 0
    sortie: int = 0
    armed: bool = False
    snapshots: int = 0
    runs: int = 0
    latency_s: float | None = None
    snapshots_failed: int = 0  # since this process started
    snapshot_error: str | None = None  # why the latest snapshot could not be written; None once one is
    snapshot_streak: int = 0  # failed snapshots in a row
    upload_due: str | None = None  # the reason of an upload that could not be queued yet


class Daemon:
    """Wires the tasks together. Build one, then ``await run()``; `request_stop` ends it cleanly.

    The frame reader and the MAVLink reader are built here from `config`; the frame source, the
    scanner core, the uploader and the twin writer are handed in (`open_daemon` builds them from
    the same config), so tests can put fakes in their place.
    """

    def __init__(
        self,
        config: DaemonConfig,
        source: FrameSource,
        core: ScanCore,
        *,
        write_twin: Callable[[Path, dict[str, Any]], None],
        previous: dict[str, Any] | None = None,
        uploader: Uploader | None = None,
        on_status: Callable[[str], None] | None = None,
    ) -> None:
        self.config = config
        self.core = core
        self.uploader = uploader
        self.on_status = on_status
        self._write_twin = write_twin
        self._source_uri = source.description
        self.tracker = MissionTracker()
        self.flight_log = FlightLogIndex() if config.flight_log_path is not None else None
        self.state = DaemonStatus()
        if previous is not None:
            self._restore(previous)
        self.state.runs += 1
        self.queue = LatestFrameQueue()
        self.reader = FrameReader(source, self.queue, pace_fps=config.video.pace_fps,
                                  start_index=self.state.frame_index)
        link = config.mavlink
        self.mavlink = (MavlinkReader(link.url, self.tracker, on_message=self._on_message,
                                      sysid=link.sysid, compid=link.compid)
                        if link.url is not None else None)
        self.stop = asyncio.Event()
        self._snapshot_lock = asyncio.Lock()
        self._sortie_ended: int | None = None
        self._core_thread = ThreadPoolExecutor(max_workers=1, thread_name_prefix="scan-core")
        self._rate = RateMeter()
        self._clock_offset_s = time.time() - time.monotonic()
        self.latency = LatencyEstimator()
        self._timecode_seen = False
        self._geo_origin: tuple[float, float] | None = None
        if self.state.latency_s is None:
            self.state.latency_s = config.video.latency_s

    # ---- lifecycle -------------------------------------------------------------------

    def request_stop(self) -> None:
        if not self.stop.is_set():
            log.info("stopping: flushing the twin")
        self.stop.set()
        self.queue.close()

    async def run(self, *, install_signals: bool = True) -> dict[str, Any]:
        """Run until stopped or the source ends; returns the final twin (already written).

        Raises `ScannerError` (after the outbox flush) if the final twin could not be written to
        `out` or queued for upload: `out` then holds the last snapshot that could be written."""
        loop = asyncio.get_running_loop()
        signals = (signal.SIGTERM, signal.SIGINT) if install_signals else ()
        for sig in signals:
            loop.add_signal_handler(sig, self.request_stop)
        upload_stop = asyncio.Event()
        final: dict[str, Any] | None = None
        try:
            async with asyncio.TaskGroup() as tg:
                tg.create_task(self.reader.run(self.stop), name="frame-reader")
                if self.mavlink is not None:
                    tg.create_task(self.mavlink.run(self.stop), name="telemetry")
                if self.config.flight_log_path is not None:
                    tg.create_task(self._follow_flight_log(), name="flight-log")
                tg.create_task(self._snapshots(), name="snapshots")
                if self.uploader is not None:
                    tg.create_task(self.uploader.run(upload_stop, flush_timeout_s=self.config.upload.flush_timeout_s),
                                   name="uploader")
                if self.on_status is not None:
                    tg.create_task(self._status_loop(), name="status")
                try:
                    await self._process()
                finally:
                    self.stop.set()
                    final = await self._snapshot("exit")
                    upload_stop.set()
        except BaseExceptionGroup as group:
            raise _first_scanner_error(group) from None
        finally:
            for sig in signals:
                loop.remove_signal_handler(sig)
            if final is None:  # a task failed before the final snapshot: still keep what we have
                with contextlib.suppress(Exception):
                    final = self._write_now()
            self._core_thread.shutdown(wait=True)
        assert final is not None
        self._raise_if_final_lost()
        return final

    # ---- processing ------------------------------------------------------------------

    async def _process(self) -> None:
        loop = asyncio.get_running_loop()
        c = self.state.counters
        limit = self.config.video.max_frames
        while not self.stop.is_set():
            frame = await self.queue.get()
            if frame is None:
                return
            c.frames_read = self.reader.status.frames
            c.frames_dropped = self.queue.dropped
            c.last_latency_ms = (time.monotonic() - frame.t_s) * 1000.0
            c.max_latency_ms = max(c.max_latency_ms, c.last_latency_ms)
            self.state.frame_index = frame.index + 1
            await self._process_one(loop, frame)
            if limit is not None and c.frames_read_total >= limit:
                return

    async def _process_one(self, loop: asyncio.AbstractEventLoop, frame: CapturedFrame) -> None:
        c = self.state.counters
        if frame.image is None:
            c.frames_corrupt += 1
            return
        state, taken_s = self._match_telemetry(frame)
        latency_s = frame.t_s - taken_s
        if self.mavlink is not None and not self.config.video.process_on_ground and not (state and state.in_air):
            c.frames_skipped_ground += 1
            return
        limit = self.config.video.max_yaw_rate_deg_s
        if state is not None and limit and abs(state.yaw_rate_deg_s) > limit:
            c.frames_skipped_turning += 1  # the heading of this frame is not known well enough
            return
        pose = pose_for(state, taken_s, self.flight_log)
        t_unix = taken_s + self._clock_offset_s
        started = time.perf_counter()
        try:
            result = await loop.run_in_executor(self._core_thread, self.core.process,
                                                frame.image, pose, frame.index, t_unix)
        except BadImage as exc:
            c.frames_corrupt += 1
            log.debug("frame %d skipped: %s", frame.index, exc)
            return
        except Exception:  # one bad frame must not end a flight's worth of scanning
            c.frames_failed += 1
            if c.frames_failed == 1:
                log.exception("frame %d failed in the scanner core (further failures are only counted)",
                              frame.index)
            return
        c.last_process_ms = (time.perf_counter() - started) * 1000.0
        c.frames_processed += 1
        if result.detections:
            c.frames_with_tags += 1
            c.detections += len(result.detections)
        if self.config.video.estimate_latency and state is not None and pose is not None and pose.lat is not None:
            self._learn_latency(result, state, latency_s)
            if result.geo and c.frames_with_tags % LATENCY_UPDATE_FRAMES == 0:
                self._update_latency()

    def _match_telemetry(self, frame: CapturedFrame) -> tuple[MissionState | None, float]:
        """The mission state for `frame` and its capture time (monotonic s, receiver's clock).

        By the frame's timecode when it has one the telemetry history still holds; otherwise
        by read time minus the camera latency.
        """
        if self.mavlink is not None and frame.vehicle_time_ms is not None:
            state = self.tracker.at_vehicle_time(frame.vehicle_time_ms)
            if state is not None:
                if not self._timecode_seen:
                    self._timecode_seen = True
                    log.info("video frames carry a capture timecode: matching them to telemetry by vehicle time")
                return state, min(state.t_s, frame.t_s)
        taken_s = frame.t_s - (self.state.latency_s or 0.0)  # when the camera saw it, not when we read it
        return (self.tracker.nearest(taken_s) if self.mavlink is not None else None), taken_s

    def _learn_latency(self, result: FrameResult, state: MissionState, applied_s: float) -> None:
        from yardcore.geodesy import latlon_to_offset

        for fix in result.geo:
            if self._geo_origin is None:
                self._geo_origin = (fix.lat, fix.lon)
            east_m, north_m = latlon_to_offset(self._geo_origin[0], self._geo_origin[1], fix.lat, fix.lon)
            self.latency.add(fix.id, east_m, north_m, state.v_east_m_s, state.v_north_m_s, applied_s)

    def _update_latency(self) -> None:
        estimate = self.latency.estimate()
        if estimate is None:
            return
        old = self.state.latency_s or 0.0
        if abs(estimate - old) > 0.05:
            log.info("camera latency estimated at %.0f ms (was %.0f ms)", estimate * 1000, old * 1000)
        self.state.latency_s = estimate

    def _on_message(self, msg: dict[str, Any], t_s: float) -> None:
        s = self.tracker.state
        if msg.get("mavpackettype") == "HEARTBEAT":
            if self.state.armed and not s.armed:
                self._sortie_ended = self._current_sortie()
                log.info("sortie %s ended (disarmed)", self._sortie_ended)
            self.state.armed = s.armed
        self.state.sortie = self._current_sortie() or 0

    def _current_sortie(self) -> int | None:
        if self.flight_log is not None and self.flight_log.sortie is not None:
            return self.flight_log.sortie
        return self.tracker.state.sortie or None

    async def _follow_flight_log(self) -> None:
        path = self.config.flight_log_path
        assert path is not None and self.flight_log is not None
        tail = FlightLogTail(path)
        while not self.stop.is_set():
            for event in tail.read_new():
                self.flight_log.apply(event)
            await sleep_unless_stopped(self.stop, STOP_POLL_S)

    # ---- snapshots and upload --------------------------------------------------------

    async def _snapshots(self) -> None:
        while not self.stop.is_set():
            deadline = time.monotonic() + self.config.output.snapshot_s
            while not self.stop.is_set() and self._sortie_ended is None and time.monotonic() < deadline:
                await sleep_unless_stopped(self.stop, min(STOP_POLL_S, deadline - time.monotonic()))
            if self.stop.is_set():
                return
            ended, self._sortie_ended = self._sortie_ended, None
            await self._snapshot(f"sortie-{ended}" if ended is not None else None)

    async def _snapshot(self, upload_reason: str | None) -> dict[str, Any]:
        """Build the twin, write it to `out` and, when due, queue it for upload.

        Neither a failed write nor a failed queueing (an OSError: disk full, read-only folder)
        ends the daemon: the next tick writes a newer twin anyway, and an upload that could not
        be queued stays due and is queued with it (it holds everything this one does)."""
        # One at a time: the exit snapshot can start while a periodic one is still being written,
        # and that older twin must not land on disk, or in the outbox, after the newer one.
        async with self._snapshot_lock:
            return await self._snapshot_now(upload_reason)

    async def _snapshot_now(self, upload_reason: str | None) -> dict[str, Any]:
        loop = asyncio.get_running_loop()
        twin = await loop.run_in_executor(self._core_thread, self.core.twin, self._extra())
        try:
            await asyncio.to_thread(self._write_twin, self.config.output.twin_path, twin)
        except OSError as exc:
            self._snapshot_failed(exc)
        else:
            self._snapshot_written()
        _return_free_heap()
        reason = upload_reason or self.state.upload_due
        if reason is not None and self.uploader is not None:
            try:
                await asyncio.to_thread(self.uploader.submit, twin, reason)
            except OSError as exc:
                if self.state.upload_due is None:
                    log.error("cannot queue the twin for upload in %s: %s; it will be queued with the next "
                              "snapshot", self.uploader.outbox.folder, exc.strerror or exc)
                self.state.upload_due = reason
            else:
                if self.state.upload_due is not None:
                    log.warning("the twin due for upload (%s) is queued now", self.state.upload_due)
                self.state.upload_due = None
        return twin

    def _snapshot_failed(self, exc: OSError) -> None:
        s = self.state
        s.snapshots_failed += 1
        s.snapshot_streak += 1
        s.snapshot_error = str(exc.strerror or exc)
        if s.snapshot_streak == 1:
            log.error("cannot write the twin to %s: %s; scanning goes on, retrying at every snapshot",
                      self.config.output.twin_path, s.snapshot_error)
        else:
            log.debug("snapshot %d in a row failed: %s", s.snapshot_streak, s.snapshot_error)

    def _snapshot_written(self) -> None:
        s = self.state
        s.snapshots += 1
        if s.snapshot_streak:
            log.warning("twin written to %s again, after %d failed snapshot(s)", self.config.output.twin_path,
                        s.snapshot_streak)
        s.snapshot_streak = 0
        s.snapshot_error = None

    def _raise_if_final_lost(self) -> None:
        s = self.state
        lost = []
        if s.snapshot_error is not None:
            lost.append(f"could not be written to {self.config.output.twin_path} ({s.snapshot_error}), which holds "
                        "the last snapshot that could")
        if s.upload_due is not None and self.uploader is not None:
            lost.append(f"could not be queued for upload in {self.uploader.outbox.folder}")
        if lost:
            raise ScannerError("the final twin " + "; it also ".join(lost))

    def _write_now(self) -> dict[str, Any]:
        twin = self._core_thread.submit(self.core.twin, self._extra()).result(timeout=30)
        self._write_twin(self.config.output.twin_path, twin)
        return twin

    def _extra(self) -> dict[str, Any]:
        """The daemon's own section of the twin: what a restart needs to continue, and its counters."""
        c = self.state.counters
        return {
            "daemon": {
                "frame_index": self.state.frame_index,
                "sortie": self.state.sortie,
                "armed": self.state.armed,
                "runs": self.state.runs,
                "waypoint_basis": "route_index" if self.flight_log is not None else "mission_seq",
                "latency_s": self.state.latency_s,
                "latency_estimated": self.config.video.estimate_latency,
                "counters": asdict(c),
                "source": self._source_uri,
                "snapshots_failed": self.state.snapshots_failed,
            },
        }

    def _restore(self, twin: dict[str, Any]) -> None:
        block = twin.get("daemon")
        if not isinstance(block, dict):
            raise BadTwin("the existing twin was not written by `yard-scan run` (no 'daemon' section); "
                          "pass --fresh to start a new one or choose another --out")
        self.state.frame_index = int(block.get("frame_index", 0))
        self.state.sortie = int(block.get("sortie", 0) or 0)
        self.state.armed = bool(block.get("armed", False))
        self.state.runs = int(block.get("runs", 0))
        if self.config.video.estimate_latency and isinstance(block.get("latency_s"), (int, float)):
            self.state.latency_s = float(block["latency_s"])
        counters = block.get("counters")
        if isinstance(counters, dict):
            known = DaemonCounters.__dataclass_fields__
            self.state.counters = DaemonCounters(**{k: v for k, v in counters.items() if k in known})
        self.tracker.restore(self.state.sortie, self.state.armed)
        log.info("resuming %s: %d products, %d frames processed so far",
                 self.config.output.twin_path, len(twin.get("products", [])), self.state.counters.frames_processed)

    # ---- status ----------------------------------------------------------------------

    def status_line(self) -> str:
        c = self.state.counters
        s = self.tracker.state
        fps = self._rate.sample(time.monotonic(), c.frames_read_total)
        view = StatusView(
            fps=fps, counters=c, products=self.core.product_count, relations=self.core.relation_count,
            sortie=self._current_sortie(),
            waypoint=(self.flight_log.waypoint(self._current_sortie(), s.mission_seq)
                      if self.flight_log is not None else s.mission_seq),
            mode=s.mode,
            video=self.reader.status.label,
            mavlink=self.mavlink.status.label if self.mavlink else "off",
            upload=self.uploader.status.label if self.uploader else "off",
            mavlink_ignored=self.mavlink.status.ignored if self.mavlink else 0,
            mavlink_malformed=self.mavlink.status.malformed if self.mavlink else 0,
        )
        line = format_status(view)
        if self.state.snapshot_error is not None:
            line += f" | last snapshot failed: {self.state.snapshot_error} ({self.state.snapshot_streak} in a row)"
        return line

    async def _status_loop(self) -> None:
        assert self.on_status is not None
        while not self.stop.is_set():
            self.on_status(self.status_line())
            await sleep_unless_stopped(self.stop, self.config.output.status_s)


def _return_free_heap() -> None:
    """Give the heap freed after a snapshot back to the OS (glibc keeps it otherwise, so RSS
    would creep up to the high-water mark of twin building over hours). No-op off glibc."""
    global _MALLOC_TRIM
    if _MALLOC_TRIM is None:
        try:
            import ctypes

            _MALLOC_TRIM = ctypes.CDLL("libc.so.6").malloc_trim
        except (OSError, AttributeError):
            _MALLOC_TRIM = False
    if _MALLOC_TRIM:
        _MALLOC_TRIM(0)


_MALLOC_TRIM: Any = None


def _first_scanner_error(group: BaseExceptionGroup) -> BaseException:
    """The error to report for a failed TaskGroup: the first ScannerError, else the group itself."""
    leaves: list[BaseException] = []

    def walk(g: BaseExceptionGroup) -> None:
        for e in g.exceptions:
            if isinstance(e, BaseExceptionGroup):
                walk(e)
            else:
                leaves.append(e)

    walk(group)
    for e in leaves:
        if isinstance(e, ScannerError):
            return e
    return group


# ---- the real scanner core ---------------------------------------------------------------

class PipelineCore:
    """`scanner.pipeline.Pipeline` + `scanner.graph.TrustGraph`, continuing a previous twin.

    The previous twin's evidence is kept as is and combined with the live graph's evidence at
    every snapshot (`scanner.twin.combine`, associative), so a restart loses nothing and never
    counts an observation twice. The seen area (`scanner.footprint.SeenArea`) continues the
    previous twin's ``seen_area`` and grows by every processed frame's footprint.
    """

    def __init__(self, config: PipelineConfig, previous: dict[str, Any] | None, source_uri: str | None,
                 tag_height_m: float = 0.0) -> None:
        from scanner.footprint import SeenArea
        from scanner.graph import TrustGraph
        from scanner.pipeline import Pipeline
        from scanner.twin import evidence_of, twin_parameters

        self.pipeline = Pipeline(config)
        self.graph = TrustGraph()
        # Footprints on the stack-top plane, not the ground: a tag on a stack near a frame's edge
        # lies outside the smaller stack-top footprint, and a product the camera could not have
        # seen must not count as looked at.
        self.seen_area = SeenArea.from_evidence(previous.get("seen_area") if previous is not None else None,
                                                config.camera, plane_height_m=tag_height_m)
        self.parameters = twin_parameters(config)
        self.source_uri = source_uri
        self._base = evidence_of(previous) if previous is not None else None
        if previous is not None:
            self._check_parameters(previous.get("parameters") or {})
        self._base_products = {p["id"] for p in self._base["products"]} if self._base else set()
        self._base_relations = ({(r["from"], r["to"], r["frame"]) for r in self._base["relations"]}
                                if self._base else set())

    def _check_parameters(self, old: dict[str, Any]) -> None:
        for key in ("tau_px", "tau_m", "tag_size_m", "id_pattern", "neighbours_k"):
            if old.get(key) != self.parameters.get(key):
                raise BadTwin(f"the twin in --out was made with {key} = {old.get(key)!r}, not "
                              f"{self.parameters.get(key)!r}; pass the same options, or --fresh")

    def process(self, image: np.ndarray, pose: Pose | None, frame_index: int, t_s: float) -> FrameResult:
        result = self.pipeline.process_frame(image, pose, frame_index, t_s)
        self.graph.update(result)
        self.seen_area.add(pose, result.width_px, result.height_px)  # after the pipeline: only frames it read
        return result

    def twin(self, extra: dict[str, Any]) -> dict[str, Any]:
        from scanner.twin import combine, derive, evidence_from_graph

        evidence = evidence_from_graph(self.graph)
        if self._base is not None:
            evidence = combine(self._base, evidence)
        twin = derive(evidence, self.parameters, {"kind": "daemon", "uri": self.source_uri})
        area = self.seen_area.geojson()
        twin["seen_area"] = area
        twin["seen_area_m2"] = round(self.seen_area.area_m2, 3) if area is not None else None
        twin.update(extra)
        return twin

    @property
    def product_count(self) -> int:
        if not self._base_products:
            return len(self.graph.nodes)
        return len(self._base_products.union(self.graph.nodes))

    @property
    def relation_count(self) -> int:
        if not self._base_relations:
            return len(self.graph.edges)
        return len(self._base_relations.union(self.graph.edges))


def make_core(core: CoreConfig, previous: dict[str, Any] | None, source_uri: str | None) -> PipelineCore:
    """The real scanner core for `core`'s options, continuing `previous` if given."""
    return PipelineCore(core.pipeline(), previous, source_uri, tag_height_m=core.tag_height_m)


def make_uploader(config: DaemonConfig) -> Uploader | None:
    """The uploader `config.upload` asks for (None without an upload URL); reads the token."""
    if config.upload.url is None:
        return None
    return Uploader(config.upload.url, config.outbox_dir, token=read_token(config.upload.token_file))


def open_daemon(config: DaemonConfig, *, on_status: Callable[[str], None] | None = None) -> Daemon:
    """The daemon `config` describes, with its real parts: the video source, the twin it
    continues (unless `fresh`), the scanner core, the uploader and the atomic twin writer.

    Raises `SourceError` for a source that does not exist, `BadTwin` for a twin in the way that
    is not the daemon's, `UploadError` for an unusable token file or upload URL.
    """
    if config.video.source is None:
        raise BadParameter("the daemon needs a video source")
    source = open_source(config.video.source)
    out = config.output.twin_path
    previous = None if config.output.fresh else load_previous(out)
    # The source's description, not its spec: a stream URL's user:password stays out of the twin.
    core = make_core(config.core, previous, source.description)
    uploader = make_uploader(config)
    out.parent.mkdir(parents=True, exist_ok=True)
    return Daemon(config, source, core, write_twin=write_twin, previous=previous, uploader=uploader,
                  on_status=on_status)


def load_previous(path: Path) -> dict[str, Any] | None:
    """The twin a restarted daemon continues, or None if there is none yet."""
    from scanner.twin_io import read_twin

    if not path.exists():
        return None
    twin = read_twin(path, validate=True)
    if not isinstance(twin.get("daemon"), dict):
        raise BadTwin(f"{path} was not written by `yard-scan run` (no 'daemon' section); "
                      "pass --fresh to replace it or choose another --out")
    return twin


def write_twin(path: Path, twin: dict[str, Any]) -> None:
    from scanner.twin_io import write_twin as write_atomic_twin

    write_atomic_twin(path, twin)
