"""`yard-sitl bench-paper`: the paper's Tables 2 (indoor) and 3 (outdoor), reproduced offline.

For every preset (indoor 5, 22, 30, 43, 90 products on ``missions/hall.geojson``, or on the demo
yard with an indoor floor when the hall cannot hold them; outdoor 4, 12, 21, 67, 98 on
``missions/demo-yard.geojson``) it runs the real commands for ground truth and
plan (``yard-sitl scenario --preset … --ring-placement beside``: the paper's ring markers, 10 cm
in radius, stuck beside the tags, where they mark the products' positions; ``yard-plan plan``),
then flies the plan offline: poses
along every sortie at the planned speed (`sitl.poses.sample_poses`), `frames_per_footprint`
frames per along-track footprint (default 10: 11.6 fps at the demo yard's 5 m/s and 4.3 m,
well below a real camera's 30 fps, which gives ~26; the trust of a relation grows with the
frames that see both ends, so fewer frames understate it), each rendered at 4K from the true
pose under the preset's condition (frames with no tag in view are not rendered: they cannot
change the twin) (`sitl.render.Renderer`) and handed, with a pose, to the scanner core
(`scanner.pipeline` + `scanner.graph`, exactly what ``yard-scan frames`` and the daemon run).

The camera (`--camera`, `sitl.conditions.CAMERAS`) is ``ideal`` by default: a pinhole, and the
scanner is handed the exact pose. ``realistic`` and ``realistic-rtk`` render the same light
through a real camera (barrel distortion, a rolling shutter, motion blur at 1/500 s) and hand
the scanner the pose an autopilot would (`sitl.poses.reported_poses`: GNSS error without or
with RTK, attitude noise, 30 ± 10 ms of telemetry lag), with a `CameraModel` carrying the
lens's distortion, as a calibrated camera would be configured (the calibration is known).
It is the offline path of ``yard-sitl video`` + ``yard-scan frames``, without the lossy MP4
round trip. The twin is evaluated with `sitl.evaluate` (relative accuracy after a rigid fit,
the paper's metric, and absolute accuracy of the georeferenced positions) and the rows are
written beside the paper's numbers to ``benchmarks/results/paper_tables.md``.
"""

from __future__ import annotations

import datetime as dt
import json
import logging
import os
import platform
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sitl.errors import DemoError
from yardcore.atomic_io import read_json, write_json_atomic, write_text_atomic

log = logging.getLogger(__name__)

INDOOR_YARD = Path("missions/hall.geojson")
OUTDOOR_YARD = Path("missions/demo-yard.geojson")
RESULTS = Path("benchmarks/results/paper_tables.md")
ROW_NAME = "row.json"
DEFAULT_FRAMES_PER_FOOTPRINT = 10.0
RING_PLACEMENT = "beside"  # the paper's setting: a 7–15 cm marker near the tag, its centre the position
# The paper's Tables 2 and 3: products → (detected, accuracy %, trustability).
PAPER = {
    "indoor": {5: (5, 100, 4.0), 22: (18, 94, 4.0), 30: (25, 94, 3.8), 43: (36, 94, 3.8), 90: (78, 94, 3.8)},
    "outdoor": {4: (4, 100, 4.1), 12: (12, 90, 3.9), 21: (18, 83, 3.6), 67: (58, 82, 3.5), 98: (87, 80, 3.3)},
}


@dataclass(frozen=True)
class Row:
    environment: str
    products: int
    metrics: dict[str, Any]
    frames: int
    wall_s: float
    ms_per_frame: float
    frames_per_footprint: float = 3.0  # rows stored before the option existed used 3
    camera: str = "ideal"  # rows stored before the option existed used the ideal camera
    ring_placement: str = "around"  # rows stored before the tables placed rings beside the tags


def run_tool(argv: list[str], log_path: Path) -> None:
    from sitl.demo import command

    with log_path.open("w") as f:
        proc = subprocess.run(command(*argv), stdout=f, stderr=subprocess.STDOUT, timeout=600)
    if proc.returncode != 0:
        tail = log_path.read_text(errors="replace").strip().splitlines()[-1:]
        raise DemoError(f"{' '.join(argv[:2])} failed ({proc.returncode}): {' '.join(tail)} (log: {log_path})")


def fly_offline(workdir: Path, condition_name: str, seed: int, show_progress: bool,
                frames_per_footprint: float = DEFAULT_FRAMES_PER_FOOTPRINT,
                camera_preset: str = "ideal") -> tuple[dict[str, Any], int, float]:
    """Render the planned flight and scan it; returns (twin, frames, scanner ms per frame).

    Frames are rendered from the true poses under `condition_name` seen through
    `camera_preset` (`sitl.conditions.with_camera`); the scanner is handed the poses the
    condition's pose error gives (`sitl.poses.reported_poses`) and a camera model with the
    lens's distortion coefficients."""
    from tqdm import tqdm

    from scanner.graph import TrustGraph
    from scanner.model import Pose
    from scanner.pipeline import Pipeline, PipelineConfig
    from scanner.twin import build_twin, twin_parameters
    from scanner.twin_io import write_twin
    from sitl.conditions import condition, with_camera
    from sitl.frame_budget import plan_camera
    from sitl.poses import Timeline, load_flight_plan, pose_to_wgs84, reported_poses, sample_poses
    from sitl.render import Renderer, any_in_view, lens_camera
    from sitl.scenario_io import read_scenario
    from yardcore.camera import CameraModel

    scenario = read_scenario(workdir / "scenario.json")
    plan = read_json(workdir / "plan.json", DemoError)
    speed_m_s, along_m, w_px, h_px = plan_camera(plan)
    fps = speed_m_s * frames_per_footprint / along_m
    flight = load_flight_plan(workdir / "plan.json", scenario)
    poses = list(sample_poses(flight.tracks, flight.speed_m_s, fps))
    camera = CameraModel(image_w_px=w_px, image_h_px=h_px)
    renderer = Renderer(scenario, camera)
    cond = with_camera(condition(condition_name, seed), camera_preset)
    told = reported_poses(Timeline.of(flight.tracks, flight.speed_m_s), poses, cond.pose_error, seed)
    # The scanner is told what a calibration would tell it: the lens and the shutter's readout.
    config = PipelineConfig(tag_size_m=float(plan["tag"]["size_m"]), camera=lens_camera(camera, cond),
                            readout_s=cond.readout_s)
    pipeline, graph = Pipeline(config), TrustGraph()
    tags_m = np.array([[*p.tag_xy_m, p.height_m] for p in scenario.products], float)
    margin_px = 0.2 * min(w_px, h_px)  # a tag partly inside the frame still counts as in view
    scan_s = 0.0
    scanned = 0
    for i, tp in enumerate(tqdm(poses, desc=f"{workdir.name}", unit="frame", disable=not show_progress,
                                file=sys.stderr)):
        if not any_in_view(camera, tp.pose, tags_m, margin_px):
            continue  # nothing to see: the scanner would find no tag, so skip the 4K render
        scanned += 1
        image = renderer.render(tp.pose, cond, i, speed_m_s=tp.speed_m_s)
        seen = told[i]  # what the autopilot says the pose was
        lat, lon = pose_to_wgs84(scenario, seen)
        pose = Pose(lat=lat, lon=lon, alt_m=seen.alt_m, heading_deg=seen.heading_deg,
                    roll_deg=seen.roll_deg, pitch_deg=seen.pitch_deg, sortie=tp.sortie, waypoint=tp.waypoint)
        t0 = time.perf_counter()
        graph.update(pipeline.process_frame(image, pose, i, tp.time_s))
        scan_s += time.perf_counter() - t0
    twin = build_twin(graph, params=twin_parameters(config), source={"kind": "frames", "uri": f"render:{cond.name}"})
    write_twin(workdir / "twin.json", twin)
    return twin, scanned, 1000.0 * scan_s / max(1, scanned)


def preset_dir(out: Path, environment: str, products: int, camera: str = "ideal") -> Path:
    """The work folder of one preset and camera (the ideal camera keeps the name it always had)."""
    return out / (f"{environment}-{products}" if camera == "ideal" else f"{environment}-{products}-{camera}")


def run_preset(environment: str, products: int, out: Path, seed: int, show_progress: bool,
               frames_per_footprint: float = DEFAULT_FRAMES_PER_FOOTPRINT, camera: str = "ideal") -> Row:
    from sitl.evaluate import evaluate, to_json
    from sitl.scenario_io import read_scenario

    workdir = preset_dir(out, environment, products, camera)
    workdir.mkdir(parents=True, exist_ok=True)
    yards = (INDOOR_YARD, OUTDOOR_YARD) if environment == "indoor" else (OUTDOOR_YARD,)
    started = time.monotonic()
    for i, yard in enumerate(yards):  # the hall holds 34 stacks: larger indoor presets use the big yard
        try:
            run_tool(["yard-sitl", "scenario", str(yard), "--preset", f"{environment}-{products}",
                      "--ring-placement", RING_PLACEMENT, "--seed", str(seed), "-o", str(workdir / "scenario.json")],
                     workdir / "scenario.log")
            break
        except DemoError:
            if i == len(yards) - 1:
                raise
            log.info("%s cannot hold %d stacks; trying %s", yard, products, yards[i + 1])
    run_tool(["yard-plan", "plan", str(yard), "-o", str(workdir)], workdir / "plan.log")
    twin, frames, ms = fly_offline(workdir, environment, seed, show_progress, frames_per_footprint, camera)
    e = evaluate(twin, read_scenario(workdir / "scenario.json"), label=f"{environment}-{products} ({camera})")
    metrics = to_json(e)
    write_json_atomic(workdir / "eval.json", metrics)
    row = Row(environment, products, metrics, frames, time.monotonic() - started, ms, frames_per_footprint, camera,
              RING_PLACEMENT)
    write_json_atomic(workdir / ROW_NAME, asdict(row))
    return row


def stored_rows(out: Path) -> list[Row]:
    """The rows of every preset already run in `out` (so presets can be run in several goes)."""
    rows = []
    for path in sorted(out.glob(f"*/{ROW_NAME}")):
        try:
            rows.append(Row(**json.loads(path.read_text())))
        except (OSError, ValueError, TypeError):
            continue
    return rows


def _fmt(v: Any, digits: int = 1) -> str:
    return "–" if v is None else f"{v:.{digits}f}"


def _camera_order(camera: str) -> tuple[int, str]:
    from sitl.conditions import CAMERAS

    names = list(CAMERAS)
    return (names.index(camera) if camera in names else len(names), camera)


def table(rows: list[Row], environment: str) -> str:
    """One environment's rows beside the paper's: relative errors after the rigid fit (the
    paper's metric) and absolute errors of the georeferenced positions, per camera."""
    paper = PAPER[environment]
    lines = ["| Products | Camera | Paper: detected | Ours: detected | Paper: accuracy (%) | Ours: accuracy (%) | "
             "Paper: trust | Ours: trust | Relations correct (%) | Rel. median (cm) | Rel. p95 (cm) | "
             "Abs. median (cm) | Abs. within 2 cm (%) | Frames scanned |",
             "|---:|:--|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in sorted((r for r in rows if r.environment == environment),
                    key=lambda r: (r.products, _camera_order(r.camera))):
        m = r.metrics
        pd, pa, pt = paper.get(r.products, (None, None, None))
        lines.append(f"| {r.products} | {r.camera} | {pd} | {m['detected']} | {pa} | {_fmt(m['accuracy_pct'], 0)} | "
                     f"{pt} | {_fmt(m['mean_trust'])} | {_fmt(m['relation_accuracy_pct'], 0)} | "
                     f"{_fmt(m['median_error_cm'], 2)} | {_fmt(m['p95_error_cm'], 2)} | "
                     f"{_fmt(m.get('abs_median_error_cm'), 2)} | {_fmt(m.get('abs_within_margin_pct'), 0)} | "
                     f"{r.frames} |")
    return "\n".join(lines)


def command_for(rows: list[Row]) -> str:
    """The command that makes these rows:
    `yard-sitl bench-paper [--presets …] [--frames-per-footprint N] [--camera …]`."""
    names = list(dict.fromkeys(f"{r.environment}-{r.products}" for r in sorted(
        rows, key=lambda r: (r.environment != "indoor", r.products))))
    everything = sum(len(v) for v in PAPER.values())
    cmd = "yard-sitl bench-paper" + ("" if len(names) == everything else f" --presets {','.join(names)}")
    if rows and {r.frames_per_footprint for r in rows} != {DEFAULT_FRAMES_PER_FOOTPRINT}:
        cmd += " --frames-per-footprint " + _sampling(rows)
    cameras = sorted({r.camera for r in rows}, key=_camera_order)
    if cameras and cameras != ["ideal"]:
        cmd += " --camera " + ",".join(cameras)
    return cmd


def _sampling(rows: list[Row]) -> str:
    """The rows' frames per footprint, e.g. "10" or "3/10"."""
    return "/".join(f"{v:g}" for v in sorted({r.frames_per_footprint for r in rows})) or "–"


def placement_note(rows: list[Row]) -> str:
    """Where the rows' ring markers were: beside the tags (as in the paper) or, for rows stored
    before the tables placed them so, around the tags (those presets named)."""
    around = [f"{r.environment}-{r.products}" for r in rows if r.ring_placement != "beside"]
    text = ("Ring markers are the paper's: a 10 cm ring on a disc label of its own, "
            "stuck beside the tag (`yard-sitl scenario --ring-placement beside`); the scanner associates each "
            "tag with the nearest ring of 7–15 cm (Algorithm 2), and a product's true position is its ring's "
            "centre.")
    if around:
        text += f" Rows stored from earlier runs with the rings printed around the tags: {', '.join(around)}."
    return text


def write_results(rows: list[Row], path: Path) -> str:
    text = ["# The paper's Tables 2 and 3, reproduced", "",
            f"Made by `{command_for(rows)}` (offline: scenario and plan by the real commands, the planned flight "
            f"rendered at 4K from the true poses, {_sampling(rows)} frames per along-track footprint, and scanned "
            "by the scanner core; see `sitl/bench_paper.py`). "
            "Indoor presets above 34 products do not fit `missions/hall.geojson` and use the demo yard "
            "with an indoor floor.", "", placement_note(rows), "",
            "Camera: `ideal` is a pinhole and the scanner is handed the exact pose; `realistic` adds barrel "
            "distortion (k1 −0.10, k2 0.02, calibration known to the scanner), a 30 ms rolling shutter, "
            "motion blur at 1/500 s, and hands the scanner the pose an autopilot without RTK would (GNSS "
            "σ 1.5 m horizontal / 3 m vertical over τ 60 s, attitude σ 0.3° roll/pitch and 1° heading, "
            "telemetry 30 ± 10 ms late); `realistic-rtk` the same with 2 cm GNSS (`sitl/conditions.py`).", "",
            "Accuracy is the paper's metric: the share of detected products within 2 cm of the truth, after "
            "the best rigid alignment of the twin's metric layout; the relative errors (Rel.) are after that "
            "alignment, the absolute ones (Abs.) are those of the twin's georeferenced lat/lon.", "",
            f"Written {dt.datetime.now(dt.UTC):%Y-%m-%d %H:%M} UTC on {platform.machine()} {platform.system()}, "
            f"os.cpu_count() = {os.cpu_count()}, Python {platform.python_version()}; load average (1 min) "
            f"{os.getloadavg()[0]:.2f} at the end (other work on the machine shares its cores).", ""]
    for env, title in (("indoor", "Table 2 — indoor"), ("outdoor", "Table 3 — outdoor")):
        if any(r.environment == env for r in rows):
            text += [f"## {title}", "", table(rows, env), ""]
    total_frames = sum(r.frames for r in rows)
    if rows:
        text.append(f"{total_frames} frames in {sum(r.wall_s for r in rows):.0f} s; scanner core "
                    f"{sum(r.ms_per_frame * r.frames for r in rows) / max(1, total_frames):.1f} ms per 4K frame "
                    "(mean; pipeline and graph update, rendering excluded). Each preset is rendered under the "
                    "condition preset of its name (`indoor` or `outdoor`), through the row's camera.")
    body = "\n".join(text) + "\n"
    write_text_atomic(path, body)
    return body


def run_bench(presets: list[tuple[str, int]], out: Path, results: Path, seed: int, show_progress: bool,
              frames_per_footprint: float = DEFAULT_FRAMES_PER_FOOTPRINT,
              cameras: tuple[str, ...] = ("ideal",)) -> str:
    """Run `presets` through each of `cameras`; the tables hold them and any other preset
    already run in `out`."""
    for environment, products in presets:
        for camera in cameras:
            log.info("preset %s-%d, %s camera", environment, products, camera)
            run_preset(environment, products, out, seed, show_progress, frames_per_footprint, camera)
            write_results(stored_rows(out), results)  # progress survives an interrupted run
    return write_results(stored_rows(out), results)
