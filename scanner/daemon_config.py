"""`yard-scan run`'s settings as one typed, immutable value: all the daemon reads.

`DaemonConfig` groups them by what they shape — `output` (the twin on disk, the status line),
`video` (where frames come from, when they were taken, which are scanned), `mavlink` (the
telemetry link and the one autopilot followed), `upload` (the warehouse and the outbox) and
`core` (the scanner core's detection and georeferencing options) — and carries the unit of
every quantity in its field name. The CLI translates its options into one
(`scanner.cli_run.daemon_config_from_args`); tests and benchmarks build one directly.

Every value is checked when the config is made: anything out of its domain raises
`BadParameter` naming the field, which `yard-scan` reports as one line with exit 2, so the
running daemon never meets a negative snapshot period or a MAVLink system id of 0. Checks that
need the outside world (the video source exists, the token file is readable, the twin on disk
is ours) happen when the daemon is built (`scanner.daemon.open_daemon`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from scanner.direction import DEFAULT_TAU_PX
from scanner.errors import BadParameter
from scanner.mavlink_io import pymavlink_address
from scanner.payload import DEFAULT_ID_PATTERN
from scanner.rings import DEFAULT_RING_THRESHOLD_SIDES
from scanner.upload import check_upload_url
from yardcore.camera import DEFAULT_HFOV_DEG, CameraModel, TagSpec

if TYPE_CHECKING:
    from scanner.pipeline import PipelineConfig

DEFAULT_TAG_SIZE_M = 0.20
MAX_LATENCY_S = 10.0  # a camera later than this is broken, not slow


def _positive(name: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0):
        raise BadParameter(f"{name} must be a positive number, got {value!r}")


@dataclass(frozen=True)
class OutputConfig:
    """The twin on disk and the status line."""

    twin_path: Path
    snapshot_s: float = 5.0  # seconds between snapshots of the twin
    status_s: float = 1.0  # seconds between status lines
    fresh: bool = False  # start a new twin even if `twin_path` holds one

    def __post_init__(self) -> None:
        _positive("snapshot_s", self.snapshot_s)
        _positive("status_s", self.status_s)


@dataclass(frozen=True)
class VideoConfig:
    """The frames: where they come from, when they were taken, and which are scanned."""

    # A video file, stream URL, /dev/videoN or N, or a folder of images; None when the daemon is
    # handed a frame source of its own (tests, benchmarks). Left out of the repr: a stream URL
    # may carry a user:password.
    source: str | None = field(default=None, repr=False)
    pace_fps: float | None = None  # read a file or folder like a camera at this rate (latest frame wins)
    # How long before it was read a frame was taken (exposure, encoding, transport); with
    # `estimate_latency` the value to start from until the daemon has learnt it.
    latency_s: float = 0.0
    estimate_latency: bool = False
    # Skip frames taken while the vehicle yaws faster than this: their heading is off by
    # rate × latency. None keeps every frame.
    max_yaw_rate_deg_s: float | None = None
    process_on_ground: bool = False  # also scan frames taken while disarmed or landed
    max_frames: int | None = None  # stop after this many frames (tests, benchmarks)

    def __post_init__(self) -> None:
        if self.source is not None and not self.source.strip():
            raise BadParameter("video source must not be empty")
        if self.pace_fps is not None:
            _positive("pace_fps", self.pace_fps)
        if not (math.isfinite(self.latency_s) and 0.0 <= self.latency_s <= MAX_LATENCY_S):
            raise BadParameter(f"latency_s must lie in [0, {MAX_LATENCY_S:g}] s, got {self.latency_s!r}")
        if self.max_yaw_rate_deg_s is not None:
            _positive("max_yaw_rate_deg_s", self.max_yaw_rate_deg_s)
        if self.max_frames is not None and self.max_frames < 1:
            raise BadParameter(f"max_frames must be at least 1, got {self.max_frames}")


@dataclass(frozen=True)
class MavlinkConfig:
    """The telemetry link, and which autopilot on it is this vehicle."""

    url: str | None = None  # e.g. udpin://127.0.0.1:14550; None scans without telemetry
    sysid: int | None = None  # follow only this system (else the first autopilot heard)
    compid: int | None = None  # and only this component of it

    def __post_init__(self) -> None:
        if self.url is not None:
            pymavlink_address(self.url)  # raises MavlinkUrlError, a BadParameter
        for name, value in (("sysid", self.sysid), ("compid", self.compid)):
            if value is not None and not (isinstance(value, int) and not isinstance(value, bool)
                                          and 1 <= value <= 255):
                raise BadParameter(f"MAVLink {name} must lie in 1..255, got {value!r}")


@dataclass(frozen=True)
class UploadConfig:
    """Where the twin goes after each sortie and at exit, and the outbox that holds it until then."""

    # None keeps the twin on disk only. Left out of the repr: a URL may carry a user:password.
    url: str | None = field(default=None, repr=False)
    token_file: Path | None = None  # first line is the bearer token; None: $YARDSCAN_TOKEN
    outbox_dir: Path | None = None  # None: `<twin>.outbox/` beside the twin
    flush_timeout_s: float = 10.0  # at exit, how long to keep retrying; the rest waits in the outbox

    def __post_init__(self) -> None:
        if self.url is not None:
            check_upload_url(self.url)  # the scheme; whether a token may go there is checked with the token
        if not (math.isfinite(self.flush_timeout_s) and self.flush_timeout_s >= 0):
            raise BadParameter(f"flush_timeout_s must be a number >= 0, got {self.flush_timeout_s!r}")


@dataclass(frozen=True)
class CoreConfig:
    """The scanner core's options: tag size and height, the relation threshold, IDs, camera."""

    tag_size_m: float = DEFAULT_TAG_SIZE_M  # physical edge of the QR symbol: the metric scale
    # Height of the stack tops above the take-off point: the plane the seen area is drawn on.
    tag_height_m: float = TagSpec().height_m
    tau_px: float = DEFAULT_TAU_PX  # Algorithm 3 threshold in pixels
    tau_m: float | None = None  # the same in metres; overrides tau_px
    id_pattern: str = DEFAULT_ID_PATTERN  # accepted product IDs
    hfov_deg: float = DEFAULT_HFOV_DEG  # camera horizontal field of view
    # The calibrated camera (`scanner.calibration_io.read_calibration`): its matrix and lens
    # distortion replace `hfov_deg`, and measured points are undistorted. None: the pinhole.
    calibration: CameraModel | None = None
    readout_s: float = 0.0  # rolling shutter readout, first row to last (0: a global shutter)
    # Algorithm 2's threshold: a ring beside a tag within this many tag sides of it is its own.
    ring_threshold_sides: float = DEFAULT_RING_THRESHOLD_SIDES
    # Decode each frame in full in one of this many bands in turn, tracking the rest (1: all).
    scan_bands: int = 1

    def __post_init__(self) -> None:
        if not math.isfinite(self.tag_height_m):
            raise BadParameter(f"tag_height_m must be a finite number, got {self.tag_height_m!r}")
        self.camera()
        self.pipeline()  # PipelineConfig checks τ, the tag size and the ID pattern

    def camera(self) -> CameraModel:
        if self.calibration is not None:
            return self.calibration
        try:
            return CameraModel(hfov_deg=self.hfov_deg)
        except ValueError as exc:
            raise BadParameter(str(exc)) from None

    def pipeline(self) -> PipelineConfig:
        """The per-frame configuration of the scanner core these options give."""
        from scanner.pipeline import PipelineConfig
        from scanner.rings import RingConfig, with_threshold

        return PipelineConfig(tau_px=self.tau_px, tau_m=self.tau_m, tag_size_m=self.tag_size_m,
                              id_pattern=self.id_pattern, camera=self.camera(), readout_s=self.readout_s,
                              rings=with_threshold(RingConfig(), self.ring_threshold_sides),
                              scan_bands=self.scan_bands)


@dataclass(frozen=True)
class DaemonConfig:
    """Everything `yard-scan run` was told: built once, checked once, read by every part."""

    output: OutputConfig
    video: VideoConfig = field(default_factory=VideoConfig)
    mavlink: MavlinkConfig = field(default_factory=MavlinkConfig)
    upload: UploadConfig = field(default_factory=UploadConfig)
    core: CoreConfig = field(default_factory=CoreConfig)
    # `yard-plan fly`'s flight-log.jsonl: sortie numbers and mission item → plan waypoint.
    flight_log_path: Path | None = None

    @property
    def outbox_dir(self) -> Path:
        """The upload outbox: as configured, else `<twin>.outbox/` beside the twin."""
        twin = self.output.twin_path
        return self.upload.outbox_dir or twin.with_name(twin.name + ".outbox")
