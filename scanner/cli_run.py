"""`yard-scan run`: the onboard daemon's options and runner, registered by `scanner.cli`.

The options become a `scanner.daemon_config.DaemonConfig` in one place,
`daemon_config_from_args`; nothing below the CLI sees the argparse namespace.

Exit codes: 0 after a clean stop (end of a finite source, SIGTERM or SIGINT — the twin is flushed
first), 2 for bad input (unknown source, bad URL, unreadable token file, a twin that is not
ours, a bad camera calibration), 1 for any other scanner failure.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
from pathlib import Path
from typing import Any

from scanner.daemon_config import CoreConfig, DaemonConfig, MavlinkConfig, OutputConfig, UploadConfig, VideoConfig
from scanner.errors import BadParameter
from scanner.rings import DEFAULT_RING_THRESHOLD_SIDES

# Loopback only: listening on every interface (udpin://0.0.0.0:14550) lets any host on the network
# send telemetry, so it must be asked for.
DEFAULT_MAVLINK = "udpin://127.0.0.1:14550"


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    output, upload = OutputConfig(twin_path=Path("twin.json")), UploadConfig()
    p = subparsers.add_parser(
        "run", help="the onboard daemon: scan a live video stream keyed to MAVLink mission progress",
        description="Scan a video stream into the digital twin, keyed to the mission read over MAVLink. "
                    "SIGTERM/SIGINT flush the twin and exit 0; a restart continues the twin in --out.")
    p.add_argument("--source", required=True, metavar="SRC",
                   help="video file, stream URL (http://, rtsp://, udp://), /dev/videoN or N, or a folder of images")
    p.add_argument("--mavlink", default=DEFAULT_MAVLINK, metavar="URL",
                   help=f"telemetry link (default {DEFAULT_MAVLINK}, this machine only; an empty host is "
                        "127.0.0.1 too, so pass udpin://0.0.0.0:14550 to listen on every interface); "
                        "'none' to scan without telemetry")
    p.add_argument("--sysid", type=int, default=None, metavar="N",
                   help="follow only the autopilot of MAVLink system N (1-255); default: the first sender "
                        "whose HEARTBEAT is an autopilot's. Every other sender is ignored and counted")
    p.add_argument("--compid", type=int, default=None, metavar="N",
                   help="and only its component N (1-255; default: the component of its first autopilot HEARTBEAT)")
    p.add_argument("--out", type=Path, default=output.twin_path,
                   help=f"the twin, written atomically (default {output.twin_path})")
    p.add_argument("--snapshot-s", type=float, default=output.snapshot_s,
                   help=f"seconds between twin snapshots (default {output.snapshot_s:g})")
    p.add_argument("--flight-log", type=Path, default=None, metavar="PATH",
                   help="yard-plan fly's flight-log.jsonl: sortie numbers and mission item -> plan waypoint")
    p.add_argument("--process-on-ground", action="store_true",
                   help="also scan frames taken while disarmed or landed (skipped by default)")
    p.add_argument("--fresh", action="store_true", help="start a new twin even if --out exists")
    p.add_argument("--upload", default=None, metavar="URL", help="POST the twin as JSON here after each sortie and at exit")
    p.add_argument("--token-file", type=Path, default=None,
                   help="file holding the upload bearer token (default: $YARDSCAN_TOKEN)")
    p.add_argument("--outbox", type=Path, default=None,
                   help="folder for twins not yet accepted by --upload (default OUT.outbox/ beside --out)")
    p.add_argument("--flush-timeout-s", type=float, default=upload.flush_timeout_s,
                   help=f"at exit, how long to keep retrying pending uploads (default {upload.flush_timeout_s:g}); "
                        "the rest stays in the outbox")
    p.add_argument("--pace-fps", type=float, default=None,
                   help="read a file or folder like a camera at this rate (latest frame wins)")
    p.add_argument("--latency-ms", default="auto", metavar="MS|auto",
                   help="camera latency: a frame was taken this long before it was read, and is matched to the "
                        "pose of that moment; 'auto' (default) learns it in flight from products seen on lanes "
                        "flown in opposite directions (0 until it can)")
    p.add_argument("--max-yaw-rate-deg-s", type=float, default=0.0,
                   help="skip frames taken while the vehicle yaws faster than this, in deg/s (default 0: keep "
                        "all); with an unknown camera latency their heading is off by rate x latency")
    p.add_argument("--max-frames", type=int, default=None, help="stop after this many frames (tests, benchmarks)")
    p.add_argument("--no-progress", action="store_true", help="print the status line every 10 s instead of a live display")
    add_core_options(p)
    p.set_defaults(run=run)
    return p


def add_core_options(p: argparse.ArgumentParser) -> None:
    """The scanner-core options of `yard-scan run`: tag size and height, τ, ids, camera."""
    d = CoreConfig()
    p.add_argument("--tag-height-m", type=float, default=d.tag_height_m,
                   help=f"height of the stack tops above the take-off point, where the seen area is drawn "
                        f"(default {d.tag_height_m:g}, as yard-plan plan)")
    p.add_argument("--tag-size-m", type=float, default=d.tag_size_m,
                   help=f"physical edge of the QR symbol (default {d.tag_size_m})")
    p.add_argument("--tau-px", type=float, default=d.tau_px, help=f"Algorithm 3 threshold in px (default {d.tau_px})")
    p.add_argument("--tau-m", type=float, default=None, help="Algorithm 3 threshold in metres (overrides --tau-px)")
    p.add_argument("--id-pattern", default=d.id_pattern, help=f"accepted product IDs (default {d.id_pattern})")
    p.add_argument("--hfov-deg", type=float, default=d.hfov_deg,
                   help=f"camera horizontal field of view (default {d.hfov_deg})")
    add_ring_threshold_option(p)
    add_calibration_option(p)
    add_scan_bands_option(p)


def add_ring_threshold_option(p: argparse.ArgumentParser) -> None:
    """`--ring-threshold-sides`, the same on `detect`, `frames` and `run`."""
    p.add_argument("--ring-threshold-sides", type=float, default=DEFAULT_RING_THRESHOLD_SIDES, metavar="SIDES",
                   help=f"Algorithm 2's threshold: a ring marker beside a tag is its own within this many tag sides "
                        f"of its centre, the nearest first (default {DEFAULT_RING_THRESHOLD_SIDES:g}); lower it to how "
                        "far the site sticks its markers, so that a tag beside an unread neighbour is not given the "
                        "neighbour's marker")


def add_scan_bands_option(p: argparse.ArgumentParser) -> None:
    """`--scan-bands`, the same on `frames` and `run` (video: frames in order, tracking on)."""
    p.add_argument("--scan-bands", type=int, default=1, metavar="N",
                   help="decode each frame in full only in one of N bands across its longer side, in turn, and "
                        "along the edges the view moves towards, and read the tags already found where their "
                        "motion puts them (default 1: the whole frame every frame). A tag put down mid-view is "
                        "found within N frames and one lost to blur or glare is read less often; 4 took about 40 %% "
                        "less time a frame on sparse tags and none on dense ones: see docs/scanner.md")


def add_calibration_option(p: argparse.ArgumentParser) -> None:
    """`--camera-calibration FILE` and `--readout-ms`, the same on `detect`, `frames` and `run`."""
    p.add_argument("--camera-calibration", type=Path, default=None, metavar="FILE",
                   help="OpenCV calibration file (YAML/XML with camera_matrix, distortion_coefficients, "
                        "image_width, image_height, as OpenCV's calibration sample writes it): measured points "
                        "are undistorted before any geometry; overrides --hfov-deg and the camera size")
    p.add_argument("--readout-ms", type=float, default=0.0, metavar="MS",
                   help="rolling shutter readout time, first row to last (default 0: a global shutter): each "
                        "measured point is moved to where it lay at the frame's middle row, with the image motion "
                        "measured between frames (needs frame times: a video, or frames with --fps)")


def daemon_config_from_args(args: argparse.Namespace) -> DaemonConfig:
    """`yard-scan run`'s options as the daemon's config: the one place they are translated.

    Raises `BadParameter` (exit 2) for a value out of its domain; the config checks them."""
    latency_s, estimate_latency = parse_latency(args.latency_ms)
    calibration = None
    if args.camera_calibration is not None:
        from scanner.calibration_io import read_calibration

        calibration = read_calibration(args.camera_calibration)
    return DaemonConfig(
        output=OutputConfig(twin_path=args.out, snapshot_s=args.snapshot_s, fresh=args.fresh),
        video=VideoConfig(source=args.source, pace_fps=args.pace_fps, latency_s=latency_s,
                          estimate_latency=estimate_latency,
                          # 0, the option's default, keeps every frame
                          max_yaw_rate_deg_s=args.max_yaw_rate_deg_s or None,
                          process_on_ground=args.process_on_ground, max_frames=args.max_frames),
        mavlink=MavlinkConfig(url=None if args.mavlink.strip().lower() == "none" else args.mavlink,
                              sysid=args.sysid, compid=args.compid),
        upload=UploadConfig(url=args.upload or None, token_file=args.token_file, outbox_dir=args.outbox,
                            flush_timeout_s=args.flush_timeout_s),
        core=CoreConfig(tag_size_m=args.tag_size_m, tag_height_m=args.tag_height_m, tau_px=args.tau_px,
                        tau_m=args.tau_m, id_pattern=args.id_pattern, hfov_deg=args.hfov_deg,
                        calibration=calibration, readout_s=args.readout_ms / 1000.0,
                        ring_threshold_sides=args.ring_threshold_sides, scan_bands=args.scan_bands),
        flight_log_path=args.flight_log,
    )


def run(args: argparse.Namespace) -> int:
    """Run the daemon until the source ends or a signal; errors propagate as ScannerError."""
    from scanner.daemon import open_daemon

    config = daemon_config_from_args(args)
    import cv2

    # The daemon's stages already run on their own threads (frame reader, core); OpenCV's pool
    # on top costs the scan ~40 % more CPU in hand-offs (14 vs 10 ms per 4K frame, measured on
    # two busy cores), and the core keeps up with 4K on one thread.
    cv2.setNumThreads(1)
    display = StatusDisplay(live=not args.no_progress and sys.stderr.isatty())
    try:
        daemon = open_daemon(config, on_status=display.show)
        twin = asyncio.run(daemon.run())
    finally:
        display.close()
    c = twin["daemon"]["counters"]
    print(json.dumps({"out": str(config.output.twin_path), "products": len(twin.get("products", [])),
                      "relations": len(twin.get("relations", [])),
                      "frames_processed": c["frames_processed"], "frames_dropped": c["frames_dropped"],
                      "frames_corrupt": c["frames_corrupt"], "frames_skipped_ground": c["frames_skipped_ground"],
                      "frames_skipped_turning": c["frames_skipped_turning"],
                      "seen_area_m2": twin.get("seen_area_m2"),
                      "pending_uploads": daemon.uploader.status.pending if daemon.uploader else 0}))
    return 0


def parse_latency(text: str) -> tuple[float, bool]:
    """(`--latency-ms` in seconds, whether to estimate it) from 'auto' or a number of ms.

    The range is the config's to check (`VideoConfig.latency_s`)."""
    if str(text).strip().lower() == "auto":
        return 0.0, True
    try:
        ms = float(text)
    except ValueError:
        raise BadParameter(f"--latency-ms must be a number of milliseconds or 'auto', got {text!r}") from None
    return ms / 1000.0, False


class StatusDisplay:
    """The status line: a live tqdm line on a terminal, else a plain line on stderr every 10 updates.

    The live line opens with the first status, so an error while the daemon is being set up
    stays the only line on the terminal."""

    def __init__(self, live: bool) -> None:
        self._live = live
        self._bar: Any = None
        self._n = 0

    def show(self, line: str) -> None:
        self._n += 1
        if self._live and self._bar is None:
            from tqdm import tqdm

            self._bar = tqdm(total=None, bar_format="{desc}", file=sys.stderr, dynamic_ncols=True)
        if self._bar is not None:
            self._bar.set_description_str(line)
        elif self._n % 10 == 1:
            print(f"yard-scan run: {line}", file=sys.stderr, flush=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
