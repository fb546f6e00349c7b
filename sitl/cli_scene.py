"""`yard-sitl scenario | render | video | stream | eval`: the synthetic yard and its camera."""

from __future__ import annotations

import argparse
import math
import os
from pathlib import Path

from sitl.conditions import PRESETS as CONDITIONS
from sitl.errors import RenderError, ScenarioError
from sitl.scenario import PRESETS as SCENARIO_PRESETS
from sitl.scenario import RING_PLACEMENTS
from yardcore.atomic_io import write_bytes_atomic
from yardcore.camera import DEFAULT_HFOV_DEG, CameraModel


def add_parsers(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("forklift", help="a twin as the next flight would see it after stacks were moved or removed",
                       description="Writes the twin a flight --days later would upload: --moved products shifted "
                                   "--distance-m north, --removed ones gone, every time shifted. The choice is "
                                   "recorded in the twin's 'forklift' block.")
    p.add_argument("twin", type=Path, help="a twin (yard-scan run's twin.json)")
    p.add_argument("--moved", type=int, default=2, help="products to move (default 2)")
    p.add_argument("--removed", type=int, default=1, help="products to take away (default 1)")
    p.add_argument("--distance-m", type=float, default=4.0, help="how far north they move (default 4)")
    p.add_argument("--days", type=float, default=1.0, help="how much later the flight is (default 1)")
    p.add_argument("--seed", type=int, default=0, help="which products (default 0)")
    p.add_argument("-o", "--output", type=Path, required=True, help="the new twin")
    p.set_defaults(run=run_forklift)

    p = sub.add_parser("scenario", help="place products in a yard: scenario.json + products.geojson")
    p.add_argument("yard", help="yard GeoJSON (the planner's conventions)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--products", type=int, help="number of products (default 30, or the preset's)")
    g.add_argument("--preset", choices=sorted(SCENARIO_PRESETS), help="the paper's product counts")
    p.add_argument("--environment", choices=("indoor", "outdoor"), help="ground texture (default: preset's or outdoor)")
    p.add_argument("--seed", type=int, default=0, help="placement seed (default 0)")
    p.add_argument("--ring-share", type=float, default=0.7, help="share of products with a ring (default 0.7)")
    p.add_argument("--ring-placement", choices=RING_PLACEMENTS, default="around",
                   help="rings printed around the tags (default), beside them (the paper's 10 cm marker on a disc "
                        "of its own, which then marks the product's position), or mixed (each at random)")
    p.add_argument("--tag-size-m", type=float, default=0.20, help="QR symbol side in metres (default 0.20)")
    p.add_argument("--tag-modules", type=int, default=25, help="QR modules across (default 25 = version 2)")
    p.add_argument("-o", "--output", default="scenario.json", help="output path (default scenario.json)")
    p.set_defaults(run=run_scenario)

    p = sub.add_parser("render", help="render one camera frame")
    p.add_argument("scenario", help="scenario.json")
    p.add_argument("--pose", required=True, metavar="LAT,LON,ALT,HEADING[,ROLL,PITCH]",
                   help="camera position (deg, deg, m above ground, deg from north) and attitude (deg)")
    _add_camera_args(p)
    p.add_argument("--speed-m-s", type=float, default=5.0, help="ground speed for motion blur (default 5)")
    p.add_argument("-o", "--output", default="frame.png", help="output image (default frame.png)")
    p.set_defaults(run=run_render)

    p = sub.add_parser("video", help="render a planned flight offline to MP4 + flight.poses.csv")
    p.add_argument("scenario", help="scenario.json")
    p.add_argument("plan", help="plan.json from yard-plan")
    _add_camera_args(p)
    p.add_argument("--fps", type=float, default=30.0, help="frame rate (default 30)")
    p.add_argument("--sortie", type=int, action="append", help="only this sortie (repeatable; default all)")
    p.add_argument("--max-frames", type=int, help="stop after this many frames")
    p.add_argument("-o", "--output", default="flight.mp4", help="output video (default flight.mp4)")
    p.set_defaults(run=run_video)

    p = sub.add_parser("stream", help="serve the live camera of a MAVLink vehicle as MJPEG over HTTP")
    p.add_argument("scenario", help="scenario.json")
    _add_camera_args(p, default_size="1920x1080")
    p.add_argument("--mavlink", default="udpin:127.0.0.1:14551",
                   help="pymavlink connection the vehicle sends to (default udpin:127.0.0.1:14551)")
    p.add_argument("--port", type=int, default=8554, help="HTTP port on 127.0.0.1 (default 8554)")
    p.add_argument("--fps", type=float, default=15.0, help="frames per second rendered (default 15)")
    p.add_argument("--quality", type=int, default=85, help="JPEG quality (default 85)")
    p.add_argument("--render-workers", type=int, default=1,
                   help="frames rendered at once, on as many threads (default 1; 2 lets a 4K camera keep a "
                        "frame rate above its single-frame render time)")
    p.add_argument("--duration-s", type=float, help="stop after this many seconds (default: run until Ctrl-C)")
    p.set_defaults(run=run_stream)

    p = sub.add_parser("eval", help="compare a twin with the ground truth (JSON + Markdown)")
    p.add_argument("twin", help="twin.json from yard-scan")
    p.add_argument("scenario", help="scenario.json")
    p.add_argument("--tau-m", type=float, help="direction threshold in metres (default: the twin's tau_m)")
    p.add_argument("--margin-m", type=float, default=0.02, help="accuracy margin (default 0.02 m, the paper's)")
    p.add_argument("--label", help="row label in the table (default: the scenario's preset or count)")
    p.add_argument("-o", "--output", help="output stem (default: beside the twin, <twin>.eval.json/.md)")
    p.set_defaults(run=run_eval)


def run_forklift(args: argparse.Namespace) -> int:
    from scanner.errors import BadTwin
    from scanner.twin_io import read_twin, write_twin
    from sitl.forklift import next_day

    if args.moved < 0 or args.removed < 0 or args.days <= 0:
        raise ScenarioError("--moved and --removed must be ≥ 0 and --days > 0")
    try:
        twin = read_twin(args.twin)
    except BadTwin as exc:
        raise ScenarioError(str(exc)) from None
    out = next_day(twin, moved=args.moved, removed=args.removed, distance_m=args.distance_m, days=args.days,
                   seed=args.seed)
    write_twin(args.output, out)
    f = out["forklift"]
    print(f"moved {', '.join(f['moved']) or 'none'} {args.distance_m:g} m north; removed "
          f"{', '.join(f['removed']) or 'none'}; {args.days:g} day(s) later -> {args.output}")
    return 0


def _add_camera_args(p: argparse.ArgumentParser, default_size: str = "3840x2160") -> None:
    p.add_argument("--condition", default="indoor", choices=sorted(CONDITIONS),
                   help="imaging condition preset (default indoor)")
    p.add_argument("--condition-seed", type=int, default=0, help="seed of the condition's randomness (default 0)")
    p.add_argument("--size", default=default_size, metavar="WxH",
                   help=f"image size; same field of view, intrinsics scaled (default {default_size})")
    p.add_argument("--hfov-deg", type=float, default=DEFAULT_HFOV_DEG,
                   help=f"horizontal field of view (default {DEFAULT_HFOV_DEG})")


def camera_from_args(args: argparse.Namespace) -> CameraModel:
    try:
        w, h = (int(v) for v in args.size.lower().split("x"))
        if w < 16 or h < 16 or w > 8192 or h > 8192:
            raise ValueError
        return CameraModel(hfov_deg=args.hfov_deg, image_w_px=w, image_h_px=h)
    except ValueError:
        raise ScenarioError(f"--size must be WxH between 16 and 8192 pixels with a valid --hfov-deg, "
                            f"got {args.size!r}") from None


def parse_pose(text: str) -> tuple[float, float, float, float, float, float]:
    """LAT,LON,ALT,HEADING[,ROLL,PITCH] → six floats."""
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        vals = []
    if len(vals) not in (4, 6) or not all(math.isfinite(v) for v in vals):
        raise ScenarioError(f"--pose must be LAT,LON,ALT,HEADING[,ROLL,PITCH] in numbers, got {text!r}")
    if not (-90 <= vals[0] <= 90 and -180 <= vals[1] <= 180):
        raise ScenarioError(f"--pose latitude/longitude out of range: {vals[0]}, {vals[1]}")
    if vals[2] <= 0:
        raise ScenarioError(f"--pose altitude must be positive, got {vals[2]}")
    return tuple(vals + [0.0, 0.0])[:6]  # type: ignore[return-value]


def run_scenario(args: argparse.Namespace) -> int:
    from sitl.scenario import LayoutSpec, RingSpec, TagSpec, place_products, preset_counts
    from sitl.scenario_io import load_free_area, write_scenario

    if args.preset:
        environment, n = preset_counts(args.preset)
    else:
        environment, n = "outdoor", args.products if args.products is not None else 30
    environment = args.environment or environment
    tag = TagSpec(args.tag_size_m, args.tag_modules)
    spec = LayoutSpec(ring_share=args.ring_share, tag=tag, ring=RingSpec.for_tag(tag),
                      ring_placement=args.ring_placement)
    free_area, frame = load_free_area(args.yard)
    scenario = place_products(free_area, n, args.seed, spec, environment, args.preset)
    scenario = scenario.with_origin(frame.origin_lat, frame.origin_lon)
    out, geo = write_scenario(args.output, scenario)
    rings = sum(p.has_ring for p in scenario.products)
    beside = sum(p.ring_beside for p in scenario.products)
    where = f"{beside} beside the tag, {rings - beside} around it" if beside else "around the tags"
    print(f"{len(scenario.products)} products ({rings} with rings {where}, {environment}) -> {out}, {geo}")
    return 0


def run_render(args: argparse.Namespace) -> int:
    from sitl.conditions import condition
    from sitl.poses import pose_from_wgs84
    from sitl.render import Renderer
    from sitl.scenario_io import read_scenario

    scenario = read_scenario(args.scenario)
    camera = camera_from_args(args)
    lat, lon, alt, heading, roll, pitch = parse_pose(args.pose)
    pose = pose_from_wgs84(scenario, lat, lon, alt, heading, roll, pitch)
    cond = condition(args.condition, args.condition_seed)
    img = Renderer(scenario, camera).render(pose, cond, speed_m_s=args.speed_m_s)
    write_image_atomic(args.output, img)
    print(f"{args.output}: {camera.image_w_px}x{camera.image_h_px} {args.condition}")
    return 0


def write_image_atomic(path: str | os.PathLike[str], img) -> None:
    import cv2

    p = Path(path)
    suffix = p.suffix.lower() or ".png"
    if suffix not in (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp"):
        raise ScenarioError(f"{p}: unsupported image type {suffix!r}")
    p.parent.mkdir(parents=True, exist_ok=True)
    ok, buf = cv2.imencode(suffix, img)
    if not ok:
        raise RenderError(f"{p}: cannot encode the image")
    write_bytes_atomic(p, buf.tobytes())


def run_video(args: argparse.Namespace) -> int:
    from sitl.video import render_video

    camera = camera_from_args(args)
    result = render_video(args.scenario, args.plan, args.output, camera=camera, fps=args.fps,
                          condition_name=args.condition, condition_seed=args.condition_seed,
                          sorties=args.sortie, max_frames=args.max_frames, progress=True)
    print(f"{result.video_path}: {result.frames} frames, {result.duration_s:.1f} s; poses -> {result.poses_path}")
    return 0


def run_stream(args: argparse.Namespace) -> int:
    from sitl.stream import StreamConfig, serve

    camera = camera_from_args(args)
    cfg = StreamConfig(scenario_path=args.scenario, camera=camera, mavlink=args.mavlink, port=args.port,
                       fps=args.fps, jpeg_quality=args.quality, condition_name=args.condition,
                       condition_seed=args.condition_seed, duration_s=args.duration_s,
                       render_workers=args.render_workers)
    serve(cfg)
    return 0


def run_eval(args: argparse.Namespace) -> int:
    from sitl.evaluate import run_eval_files

    md = run_eval_files(args.twin, args.scenario, output_stem=args.output, tau_m=args.tau_m,
                        margin_m=args.margin_m, label=args.label)
    print(md, end="")
    return 0
