"""`yard-scan`: detect tags in images, or turn a folder/video of frames into twin.json.

The only module that maps `ScannerError` to a one-line message and an exit code: 2 for
bad input (image, option, twin, source), 1 for other scanner failures. The daemon's
`run` subcommand's options and runner live in `scanner/cli_run.py`.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from typing import Sequence

from scanner import cli_run
from scanner.decode import DecodeConfig, make_decoder
from scanner.direction import DEFAULT_TAU_PX
from scanner.errors import BadImage, BadParameter, BadPayload, BadTwin, ScannerError, SourceError
from scanner.graph import VERIFY_BELOW, TrustGraph
from scanner.model import Detection, FrameResult
from scanner.payload import DEFAULT_ID_PATTERN
from scanner.pipeline import DEFAULT_NEIGHBOURS, Pipeline, PipelineConfig
from scanner.rings import DETECTORS
from yardcore.camera import DEFAULT_HFOV_DEG, CameraModel

log = logging.getLogger("yard-scan")
BAD_INPUT = (BadImage, BadParameter, BadPayload, BadTwin, SourceError)
DEFAULT_TAG_SIZE_M = 0.20


def add_common_options(p: argparse.ArgumentParser) -> None:
    """Options every `yard-scan` command shares (detection, relations, camera)."""
    p.add_argument("--id-pattern", default=DEFAULT_ID_PATTERN, metavar="REGEX",
                   help=f"accept a QR payload as product ID only if it matches (default {DEFAULT_ID_PATTERN})")
    p.add_argument("--tag-size-m", type=float, default=DEFAULT_TAG_SIZE_M,
                   help=f"physical edge of the QR symbol in metres; sets the metric scale (default {DEFAULT_TAG_SIZE_M})")
    p.add_argument("--tau-px", type=float, default=DEFAULT_TAU_PX,
                   help=f"Algorithm 3 threshold in pixels (default {DEFAULT_TAU_PX:g})")
    p.add_argument("--tau-m", type=float, default=None,
                   help="Algorithm 3 threshold in metres, converted per frame through the tag size (overrides --tau-px)")
    p.add_argument("--neighbours-k", type=int, default=DEFAULT_NEIGHBOURS,
                   help=f"relate each tag to its k nearest tags in a frame, 0 = all pairs (default {DEFAULT_NEIGHBOURS})")
    p.add_argument("--hfov-deg", type=float, default=DEFAULT_HFOV_DEG,
                   help=f"camera horizontal field of view for georeferencing (default {DEFAULT_HFOV_DEG})")
    p.add_argument("--camera-width-px", type=int, default=3840, help="camera sensor width in px (default 3840)")
    p.add_argument("--camera-height-px", type=int, default=2160, help="camera sensor height in px (default 2160)")
    cli_run.add_calibration_option(p)
    p.add_argument("--decoder", choices=("zxing", "pyzbar"), default="zxing",
                   help="QR decoder backend (default zxing; pyzbar needs libzbar0)")
    p.add_argument("--no-rings", action="store_true", help="do not look for ring markers")
    p.add_argument("--ring-detector", choices=DETECTORS, default=None,
                   help="where candidate rings come from: hough (the paper's HoughCircles about each tag), contours "
                        "(round holes in dark strokes, once per frame), both (contours, then Hough where they find "
                        "nothing); default: both for detect without --fast, contours otherwise")
    cli_run.add_ring_threshold_option(p)


def config_from_args(args: argparse.Namespace, thorough: bool = False, scan_bands: int = 1) -> PipelineConfig:
    from scanner.rings import RingConfig, with_threshold

    if args.camera_calibration is not None:
        from scanner.calibration_io import read_calibration

        camera = read_calibration(args.camera_calibration)
    else:
        try:
            camera = CameraModel(args.hfov_deg, args.camera_width_px, args.camera_height_px)
        except ValueError as exc:
            raise BadParameter(f"camera options: {exc}") from None
    return PipelineConfig(tau_px=args.tau_px, tau_m=args.tau_m, tag_size_m=args.tag_size_m,
                          id_pattern=args.id_pattern, neighbours_k=args.neighbours_k,
                          decode=DecodeConfig(thorough=thorough),
                          rings=with_threshold(RingConfig(enabled=not args.no_rings,
                                                          detector=args.ring_detector or ("both" if thorough
                                                                                          else "contours")),
                                               args.ring_threshold_sides),
                          camera=camera, readout_s=args.readout_ms / 1000.0,
                          scan_bands=scan_bands)


def _detection_json(d: Detection) -> dict:
    return {"id": d.id, "center_px": [round(v, 2) for v in d.tag.center_px],
            "corners_px": [[round(x, 2), round(y, 2)] for x, y in d.tag.corners_px],
            "circle": (None if d.ring is None else {"center_px": [round(v, 2) for v in d.ring.center_px],
                                                     "radius_px": round(d.ring.radius_px, 2)}),
            "position_px": [round(v, 2) for v in d.position_px]}


def result_json(image: str, r: FrameResult) -> dict:
    return {"image": image, "width": r.width_px, "height": r.height_px, "ms": round(r.ms, 2),
            "tags": [_detection_json(d) for d in r.detections],
            "rejected": [{"reason": x.reason, "text": x.text} for x in r.rejected]}


def cmd_detect(args: argparse.Namespace) -> int:
    from scanner.frames_io import read_image

    pipeline = Pipeline(config_from_args(args, thorough=not args.fast), make_decoder(args.decoder))
    failed = 0
    for i, path in enumerate(args.images):
        try:
            img = read_image(path)
        except BadImage as exc:
            failed += 1
            print(json.dumps({"image": path, "error": str(exc)}) if args.json else f"{path}: error: {exc}",
                  flush=True)
            continue
        pipeline.module_px_hint = None  # images are independent
        r = pipeline.process_frame(img, None, i, None)
        if args.json:
            print(json.dumps(result_json(path, r)), flush=True)
        else:
            tags = ", ".join(f"{d.id}@({d.position_px[0]:.1f},{d.position_px[1]:.1f}){' ring' if d.ring else ''}"
                             for d in r.detections)
            rej = f"; rejected {len(r.rejected)}" if r.rejected else ""
            print(f"{path}: {len(r.detections)} tags in {r.ms:.1f} ms: {tags or '-'}{rej}", flush=True)
    if failed:
        print(f"yard-scan: error: {failed} of {len(args.images)} images could not be read", file=sys.stderr)
        return 2
    return 0


def cmd_frames(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from scanner.frames_io import FrameSource, read_pose_csv
    from scanner.twin import build_twin, twin_parameters
    from scanner.twin_io import write_twin

    config = config_from_args(args, scan_bands=args.scan_bands)
    pipeline = Pipeline(config, make_decoder(args.decoder))
    source = FrameSource(args.source, fps=args.fps)
    poses = read_pose_csv(args.poses, args.pose_max_gap_s) if args.poses else None
    if poses is not None and source.fps is None:
        log.warning("frames have no time stamps (give --fps); poses cannot be matched")
    graph = TrustGraph()
    failed = 0
    try:
        for frame in tqdm(source, total=source.total, unit="frame", disable=args.no_progress, file=sys.stderr):
            if frame.image is None:
                failed += 1
                log.warning("skipping %s", frame.error)
                continue
            pose = poses.at(frame.t_s) if poses is not None else None
            graph.update(pipeline.process_frame(frame.image, pose, frame.index, frame.t_s))
    finally:
        # Whatever was gathered is written, also after an interruption.
        twin = build_twin(graph, None, twin_parameters(config, args.verify_below),
                          source={"kind": source.kind, "uri": str(args.source), "frames_failed": failed})
        write_twin(args.out, twin)
    n_verify = sum(p["flag"] == "verify" for p in twin["products"])
    print(f"{args.out}: {len(twin['products'])} products ({n_verify} to verify), {len(twin['relations'])} relations "
          f"from {graph.frames_processed} frames ({failed} unreadable)", file=sys.stderr)
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The whole `yard-scan` parser; subcommands set `func`."""
    parser = argparse.ArgumentParser(prog="yard-scan", description=__doc__.splitlines()[0])
    parser.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("detect", help="find tags and rings in images; one line per image")
    p.add_argument("images", nargs="+", metavar="IMAGE")
    p.add_argument("--json", action="store_true", help="print one JSON object per image")
    p.add_argument("--fast", action="store_true",
                   help="use the real-time decode path only (by default detect also runs a full-resolution pass)")
    add_common_options(p)
    p.set_defaults(func=cmd_detect)

    p = sub.add_parser("frames", help="process a folder of images or a video offline into twin.json")
    p.add_argument("source", metavar="SOURCE", help="folder of images (sorted by name) or a video file")
    p.add_argument("--out", "-o", required=True, help="twin.json to write (atomically)")
    p.add_argument("--poses", metavar="CSV", help="pose CSV: time, lat, lon, alt, heading[, sortie, waypoint, roll, pitch]")
    p.add_argument("--fps", type=float, default=None,
                   help="frame rate that times the frames (default: the video's; folders are untimed without it)")
    p.add_argument("--pose-max-gap-s", type=float, default=1.0,
                   help="use a pose only if its time is within this many seconds of the frame (default 1.0)")
    p.add_argument("--verify-below", type=float, default=VERIFY_BELOW,
                   help=f"flag products with trust below this for a person to check (default {VERIFY_BELOW})")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    add_common_options(p)
    cli_run.add_scan_bands_option(p)
    p.set_defaults(func=cmd_frames)

    cli_run.add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING,
                        format="yard-scan: %(levelname)s: %(message)s")
    command = getattr(args, "func", None) or args.run
    try:
        return int(command(args) or 0)
    except BAD_INPUT as exc:
        print(f"yard-scan: error: {exc}", file=sys.stderr)
        return 2
    except ScannerError as exc:
        print(f"yard-scan: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("yard-scan: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into e.g. `head`
        sys.stderr.close()
        return 0


if __name__ == "__main__":
    sys.exit(main())
