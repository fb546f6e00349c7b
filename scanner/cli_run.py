"""`yard-scan run`: the onboard daemon's options and runner, registered by `scanner.cli`.

Exit codes: 0 after a clean stop (end of a finite source, SIGTERM or SIGINT — the twin is flushed
first), 2 for bad input (unknown source, bad URL, unreadable token file, a twin that is not
ours), 1 for any other scanner failure.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
from pathlib import Path
from typing import Any

from scanner.errors import BadParameter


# Loopback only: listening on every interface (udpin://0.0.0.0:14550) lets any host on the network
# send telemetry, so it must be asked for.
DEFAULT_MAVLINK = "udpin://127.0.0.1:14550"


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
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
    p.add_argument("--out", type=Path, default=Path("twin.json"), help="the twin, written atomically (default twin.json)")
    p.add_argument("--snapshot-s", type=float, default=5.0, help="seconds between twin snapshots (default 5)")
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
    p.add_argument("--flush-timeout-s", type=float, default=10.0,
                   help="at exit, how long to keep retrying pending uploads (default 10); the rest stays in the outbox")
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
    """The scanner-core options `yard-scan run` shares with `frames`: tag size, τ, ids, camera."""
    from scanner.daemon import CORE_OPTION_DEFAULTS as d

    p.add_argument("--tag-height-m", type=float, default=d["tag_height_m"],
                   help=f"height of the stack tops above the take-off point, where the seen area is drawn "
                        f"(default {d['tag_height_m']:g}, as yard-plan plan)")
    p.add_argument("--tag-size-m", type=float, default=d["tag_size_m"],
                   help=f"physical edge of the QR symbol (default {d['tag_size_m']})")
    p.add_argument("--tau-px", type=float, default=d["tau_px"], help=f"Algorithm 3 threshold in px (default {d['tau_px']})")
    p.add_argument("--tau-m", type=float, default=None, help="Algorithm 3 threshold in metres (overrides --tau-px)")
    p.add_argument("--id-pattern", default=d["id_pattern"], help=f"accepted product IDs (default {d['id_pattern']})")
    p.add_argument("--hfov-deg", type=float, default=d["hfov_deg"],
                   help=f"camera horizontal field of view (default {d['hfov_deg']})")


def run(args: argparse.Namespace) -> int:
    """Run the daemon until the source ends or a signal; errors propagate as ScannerError."""
    from scanner.daemon import Daemon, DaemonConfig
    from scanner.daemon import load_previous, make_core, write_twin
    from scanner.upload import Uploader, read_token
    from scanner.video_io import open_source

    if args.snapshot_s <= 0:
        raise BadParameter("--snapshot-s must be positive")
    latency_s, estimate_latency = parse_latency(args.latency_ms)
    if args.max_yaw_rate_deg_s < 0:
        raise BadParameter("--max-yaw-rate-deg-s must be >= 0")
    for option, value in (("--sysid", args.sysid), ("--compid", args.compid)):
        if value is not None and not 1 <= value <= 255:
            raise BadParameter(f"{option} must lie in 1..255, got {value}")
    import cv2

    # The daemon's stages already run on their own threads (frame reader, core); OpenCV's pool
    # on top costs the scan ~40 % more CPU in hand-offs (14 vs 10 ms per 4K frame, measured on
    # two busy cores), and the core keeps up with 4K on one thread.
    cv2.setNumThreads(1)
    source = open_source(args.source)
    mavlink = None if args.mavlink.lower() == "none" else args.mavlink
    previous = None if args.fresh else load_previous(args.out)
    core = make_core(args, previous)
    uploader = None
    if args.upload:
        outbox = args.outbox or args.out.with_name(args.out.name + ".outbox")
        uploader = Uploader(args.upload, outbox, token=read_token(args.token_file))
    config = DaemonConfig(out=args.out, snapshot_s=args.snapshot_s, process_on_ground=args.process_on_ground,
                          flush_timeout_s=args.flush_timeout_s, flight_log=args.flight_log,
                          max_frames=args.max_frames, source_uri=source.description,
                          video_latency_s=latency_s, estimate_latency=estimate_latency,
                          max_yaw_rate_deg_s=args.max_yaw_rate_deg_s or None,
                          mavlink_sysid=args.sysid, mavlink_compid=args.compid)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    display = StatusDisplay(live=not args.no_progress and sys.stderr.isatty())
    daemon = Daemon(config, source, core, write_twin=write_twin, previous=previous, mavlink_url=mavlink,
                    uploader=uploader, pace_fps=args.pace_fps, on_status=display.show)
    try:
        twin = asyncio.run(daemon.run())
    finally:
        display.close()
    c = twin["daemon"]["counters"]
    print(json.dumps({"out": str(args.out), "products": len(twin.get("products", [])),
                      "relations": len(twin.get("relations", [])),
                      "frames_processed": c["frames_processed"], "frames_dropped": c["frames_dropped"],
                      "frames_corrupt": c["frames_corrupt"], "frames_skipped_ground": c["frames_skipped_ground"],
                      "frames_skipped_turning": c["frames_skipped_turning"],
                      "seen_area_m2": twin.get("seen_area_m2"),
                      "pending_uploads": uploader.status.pending if uploader else 0}))
    return 0


def parse_latency(text: str) -> tuple[float, bool]:
    """(`--latency-ms` in seconds, whether to estimate it) from 'auto' or a number of ms."""
    if str(text).strip().lower() == "auto":
        return 0.0, True
    try:
        ms = float(text)
    except ValueError:
        raise BadParameter(f"--latency-ms must be a number of milliseconds or 'auto', got {text!r}") from None
    if not 0 <= ms <= 10_000:
        raise BadParameter("--latency-ms must lie in [0, 10000]")
    return ms / 1000.0, False


class StatusDisplay:
    """The status line: a live tqdm line on a terminal, else a plain line on stderr every 10 updates."""

    def __init__(self, live: bool) -> None:
        self._bar: Any = None
        self._n = 0
        if live:
            from tqdm import tqdm

            self._bar = tqdm(total=None, bar_format="{desc}", file=sys.stderr, dynamic_ncols=True)

    def show(self, line: str) -> None:
        self._n += 1
        if self._bar is not None:
            self._bar.set_description_str(line)
        elif self._n % 10 == 1:
            print(f"yard-scan run: {line}", file=sys.stderr, flush=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
