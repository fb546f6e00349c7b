"""The camera rate this machine can sustain in the demo: CPU time of one frame, end to end.

In the demo, every frame costs CPU twice on the same machine: the simulated camera renders it
and JPEG-encodes it, and the scanner daemon decodes it and scans it. `measure_frame_cost` runs
exactly those four stages (the real `sitl.render.Renderer` with the burnt-in timecode, OpenCV's
JPEG codec, the real `scanner.pipeline.Pipeline`) on a few frames of the planned flight that
have tags in view, on one OpenCV thread as the demo's camera (frames in parallel) and daemon
(one thread per stage) run it, and reports the process CPU time of each. `sustainable_fps`
spends `UTILISATION` of the machine's cores on that: the rest stays for the vehicle, the
flight executor, MAVLink and the HTTP stream.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from scanner.pipeline import Pipeline, PipelineConfig
from scanner.timecode import draw_timecode
from sitl.conditions import Condition, condition
from sitl.errors import DemoError
from sitl.poses import load_flight_plan, sample_poses
from sitl.render import Pose, Renderer, any_in_view
from sitl.scenario_io import read_scenario
from yardcore.atomic_io import read_json
from yardcore.camera import CameraModel

UTILISATION = 0.8
SAMPLE_FRAMES = 8
WARM_UP_FRAMES = 2
JPEG_QUALITY = 85


@dataclass(frozen=True)
class FrameCost:
    """CPU seconds per frame of each stage, and the image size they were measured at."""

    render_s: float
    encode_s: float
    decode_s: float
    scan_s: float
    image_w_px: int
    image_h_px: int

    @property
    def total_s(self) -> float:
        return self.render_s + self.encode_s + self.decode_s + self.scan_s

    def describe(self) -> str:
        ms = [1000.0 * v for v in (self.total_s, self.render_s, self.encode_s, self.decode_s, self.scan_s)]
        return (f"{ms[0]:.0f} ms CPU per {self.image_w_px}x{self.image_h_px} frame (render {ms[1]:.0f}, "
                f"encode {ms[2]:.0f}, decode {ms[3]:.0f}, scan {ms[4]:.0f})")


def plan_camera(plan: dict[str, Any]) -> tuple[float, float, int, int]:
    """(speed_m_s, along-track footprint in m, image_w_px, image_h_px) from plan.json.

    plan.json gives the footprint at the stack tops (the tags' plane, where it is smallest);
    along track is the image height, since the camera's long side lies across track.
    """
    try:
        cam = plan["camera"]
        w, h = (int(v) for v in cam["image_px"])
        along_m = float(cam["footprint_h_m"] if cam.get("long_side", "across-track") == "across-track"
                        else cam["footprint_w_m"])
        return float(plan["speed_m_s"]), along_m, w, h
    except (KeyError, TypeError, ValueError) as exc:
        raise DemoError(f"plan.json lacks the camera block the demo needs ({exc})") from None


def sustainable_fps(cost: FrameCost, cores: int | None = None) -> float:
    """Frames per second that keep `UTILISATION` of `cores` (default: this machine's) busy."""
    return UTILISATION * (cores or os.cpu_count() or 1) / max(cost.total_s, 1e-6)


def measure_frame_cost(scenario_path: Path, plan_path: Path, condition_name: str, seed: int,
                       frames: int = SAMPLE_FRAMES) -> FrameCost:
    """Render, encode, decode and scan `frames` frames of the planned flight with tags in view."""
    scenario = read_scenario(scenario_path)
    plan = read_json(plan_path, DemoError)
    speed_m_s, along_m, w_px, h_px = plan_camera(plan)
    camera = CameraModel(image_w_px=w_px, image_h_px=h_px)
    tags_m = np.array([[p.x_m, p.y_m, p.height_m] for p in scenario.products], float).reshape(-1, 3)
    flight = load_flight_plan(plan_path, scenario)
    every = [tp.pose for tp in sample_poses(flight.tracks, flight.speed_m_s, speed_m_s / along_m)]
    poses = [pose for pose in every if any_in_view(camera, pose, tags_m)] or every[:1]
    renderer = Renderer(scenario, camera)
    cond = condition(condition_name, seed)
    pipeline = Pipeline(PipelineConfig(tag_size_m=float(plan["tag"]["size_m"]), camera=camera))
    totals = np.zeros(4)
    picks = np.linspace(0, len(poses) - 1, WARM_UP_FRAMES + frames).round().astype(int)
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)  # as the demo's camera (parallel frames) and daemon run OpenCV
    try:
        for n, i in enumerate(picks):
            spent = _one_frame(renderer, pipeline, poses[i], cond, n)
            if n >= WARM_UP_FRAMES:  # the first frames fill the renderer's label caches
                totals += spent
    finally:
        cv2.setNumThreads(threads)
    render_s, encode_s, decode_s, scan_s = (float(v) for v in totals / frames)
    return FrameCost(render_s, encode_s, decode_s, scan_s, w_px, h_px)


def _one_frame(renderer: Renderer, pipeline: Pipeline, pose: Pose, cond: Condition, index: int) -> np.ndarray:
    """CPU seconds of (render, encode, decode, scan) for one frame."""
    marks = [time.process_time()]
    img = renderer.render(pose, cond, frame_index=index, compress=False)
    draw_timecode(img, index)
    marks.append(time.process_time())
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:
        raise DemoError("JPEG encoding failed while measuring the frame budget")
    marks.append(time.process_time())
    decoded = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    marks.append(time.process_time())
    pipeline.process_frame(decoded, None, index, 0.0)
    marks.append(time.process_time())
    return np.diff(marks)
