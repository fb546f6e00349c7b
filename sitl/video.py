"""Offline flight video: every camera frame of a planned flight, and the pose of each.

`render_video` samples the poses at `fps` along the plan's sorties at the planned speed
(`sitl.poses`), renders each with one `Renderer`, writes an MP4 (OpenCV's `mp4v` codec)
and `<video stem>.poses.csv` beside it: one row per video frame, in order, so row k is
the pose of frame k. Both files are written under temporary names and moved into place
only when complete; frames are rendered in segments kept in `.NAME.parts/`, so rerunning
the same command after a crash resumes where it stopped.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import logging
import os
import shutil
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2

from sitl.conditions import condition
from sitl.errors import RenderError, ScenarioError
from sitl.poses import TimedPose, load_flight_plan, pose_to_wgs84, sample_poses
from sitl.render import Renderer
from sitl.scenario import Scenario
from sitl.scenario_io import read_scenario
from yardcore.atomic_io import write_json_atomic, write_text_atomic
from yardcore.camera import CameraModel

log = logging.getLogger(__name__)

SEGMENT_FRAMES = 300
POSE_COLUMNS = ("frame", "time_s", "lat", "lon", "alt_m", "heading_deg", "roll_deg", "pitch_deg", "sortie", "waypoint")


@dataclass(frozen=True)
class VideoResult:
    video_path: Path
    poses_path: Path
    frames: int
    duration_s: float


def poses_csv_path(video_path: str | os.PathLike[str]) -> Path:
    """flight.mp4 → flight.poses.csv."""
    p = Path(video_path)
    return p.with_name(p.stem + ".poses.csv")


def poses_csv(scenario: Scenario, poses: Sequence[TimedPose]) -> str:
    """The pose table as CSV text (WGS84 degrees, metres above ground, degrees)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(POSE_COLUMNS)
    for k, tp in enumerate(poses):
        lat, lon = pose_to_wgs84(scenario, tp.pose)
        p = tp.pose
        w.writerow([k, f"{tp.time_s:.4f}", f"{lat:.9f}", f"{lon:.9f}", f"{p.alt_m:.3f}", f"{round(p.heading_deg, 3) % 360.0:.3f}",
                    f"{p.roll_deg:.3f}", f"{p.pitch_deg:.3f}", tp.sortie, tp.waypoint])
    return buf.getvalue()


def _write_mp4(path: Path, frames, fps: float, size: tuple[int, int]) -> int:
    """Write `frames` to an MP4 at `path` atomically; returns the frame count."""
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".mp4", dir=path.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), fps, size)
    n = 0
    try:
        if not writer.isOpened():
            raise RenderError(f"{path}: OpenCV cannot open an mp4v video writer")
        for frame in frames:
            writer.write(frame)
            n += 1
        writer.release()
        if tmp.stat().st_size == 0:
            raise RenderError(f"{path}: the video writer produced an empty file")
        os.replace(tmp, path)
    finally:
        writer.release()
        tmp.unlink(missing_ok=True)
    return n


def _segment_frames(path: Path):
    cap = cv2.VideoCapture(str(path))
    try:
        while True:
            ok, frame = cap.read()
            if not ok:
                return
            yield frame
    finally:
        cap.release()


def parts_dir(video_path: Path) -> Path:
    return video_path.with_name(f".{video_path.name}.parts")


def write_frames(renderer: Renderer, poses: Sequence[TimedPose], path: Path, fps: float, condition_name: str,
                 condition_seed: int, progress: bool, job_key: str = "",
                 segment_frames: int = SEGMENT_FRAMES) -> int:
    """Render `poses` into an MP4 at `path`; returns how many frames were rendered now.

    Frames go to segments of `segment_frames` in a hidden `.NAME.parts/` directory, each
    written atomically, so a run that dies is resumed by the same command: complete segments
    of the same job (`job_key`) are kept. A single segment becomes the video; several are
    joined (decoded and re-encoded once) into it.
    """
    from tqdm import tqdm

    cond = condition(condition_name, condition_seed)
    cam = renderer.camera
    size = (cam.image_w_px, cam.image_h_px)
    path.parent.mkdir(parents=True, exist_ok=True)
    parts = parts_dir(path)
    manifest = parts / "job.json"
    if parts.exists():
        try:
            same = json.loads(manifest.read_text()).get("key") == job_key
        except (OSError, ValueError):
            same = False
        if not same:
            shutil.rmtree(parts)
    parts.mkdir(exist_ok=True)
    write_json_atomic(manifest, {"key": job_key, "frames": len(poses), "segment_frames": segment_frames})
    rendered = 0
    segments = []
    with tqdm(total=len(poses), unit="frame", desc=path.name, disable=not progress, leave=False) as bar:
        for lo in range(0, len(poses), segment_frames):
            hi = min(len(poses), lo + segment_frames)
            seg = parts / f"seg-{lo // segment_frames:05d}.mp4"
            segments.append((seg, hi - lo))
            if seg.exists():
                log.info("resuming: %s already holds frames %d-%d", seg.name, lo, hi - 1)
                bar.update(hi - lo)
                continue

            def frames(lo: int = lo, hi: int = hi):
                for k in range(lo, hi):
                    tp = poses[k]
                    yield renderer.render(tp.pose, cond, frame_index=k, speed_m_s=tp.speed_m_s, compress=False)
                    bar.update(1)

            rendered += _write_mp4(seg, frames(), fps, size)
    if len(segments) == 1:
        os.replace(segments[0][0], path)
    else:
        def joined():
            for seg, expected in segments:
                n = 0
                for frame in _segment_frames(seg):
                    n += 1
                    yield frame
                if n != expected:
                    raise RenderError(f"{seg}: holds {n} frames, expected {expected}")

        _write_mp4(path, joined(), fps, size)
    shutil.rmtree(parts, ignore_errors=True)
    return rendered


def job_key(*items: object) -> str:
    """A digest of the inputs that determine the video (file contents and options)."""
    h = hashlib.sha256()
    for item in items:
        if isinstance(item, Path):
            h.update((item / "plan.json" if item.is_dir() else item).read_bytes())
        else:
            h.update(repr(item).encode())
        h.update(b"\0")
    return h.hexdigest()


def render_video(scenario_path: str | os.PathLike[str], plan_path: str | os.PathLike[str],
                 output: str | os.PathLike[str], camera: CameraModel = CameraModel(), fps: float = 30.0,
                 condition_name: str = "indoor", condition_seed: int = 0, sorties: Sequence[int] | None = None,
                 max_frames: int | None = None, progress: bool = True,
                 segment_frames: int = SEGMENT_FRAMES) -> VideoResult:
    """Render the planned flight to `output` (MP4) and its pose table beside it."""
    if fps <= 0 or fps > 240:
        raise ScenarioError(f"--fps must lie in (0, 240], got {fps}")
    if max_frames is not None and max_frames < 1:
        raise ScenarioError(f"--max-frames must be at least 1, got {max_frames}")
    out = Path(output)
    if out.suffix.lower() not in (".mp4", ".m4v", ".mov"):
        raise ScenarioError(f"{out}: the video must be an .mp4 (mp4v codec)")
    condition(condition_name)  # reject an unknown name before any work
    scenario = read_scenario(scenario_path)
    flight = load_flight_plan(plan_path, scenario, sorties)
    poses = []
    for tp in sample_poses(flight.tracks, flight.speed_m_s, fps):
        if max_frames is not None and len(poses) >= max_frames:
            break
        poses.append(tp)
    renderer = Renderer(scenario, camera)
    log.info("rendering %d frames (%.1f s of flight) at %dx%d", len(poses), len(poses) / fps,
             camera.image_w_px, camera.image_h_px)
    key = job_key(Path(scenario_path), Path(plan_path), camera, fps, condition_name, condition_seed,
                  tuple(sorties or ()), len(poses), segment_frames)
    write_frames(renderer, poses, out, fps, condition_name, condition_seed, progress, key, segment_frames)
    csv_path = poses_csv_path(out)
    write_text_atomic(csv_path, poses_csv(scenario, poses))
    return VideoResult(out, csv_path, len(poses), len(poses) / fps)
