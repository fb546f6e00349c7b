"""Offline flight video: the MP4 and flight.poses.csv stay in sync, frame for frame."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from shapely.geometry import box, mapping

from planner.frame import geometry_to_wgs84
from sitl.cli import main
from sitl.conditions import condition
from sitl.errors import ScenarioError
from sitl.poses import Track, pose_from_wgs84, sample_poses
from sitl.render import Renderer
from sitl.scenario_io import read_scenario
from yardcore.camera import CameraModel
from yardcore.geodesy import LocalFrame

FPS = 10.0


def test_sample_poses_fly_the_legs_at_speed() -> None:
    tracks = [Track(1, np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 5.0]]), 6.0), Track(2, np.array([[0, 0], [0, 4.0]]), 6.0)]
    poses = list(sample_poses(tracks, 5.0, 10.0))
    assert len(poses) == 1 + 30 + 8  # 15 m at 5 m/s = 3 s of sortie 1 plus 0.8 s of sortie 2
    assert [p.time_s for p in poses[:3]] == [0.0, 0.1, 0.2]
    first, corner = poses[0], poses[20]
    assert first.pose.heading_deg == 90.0 and first.waypoint == 1 and first.sortie == 1
    assert math.isclose(corner.pose.x_m, 10.0) and corner.pose.heading_deg == 0.0 and corner.waypoint == 2
    assert poses[31].sortie == 2 and math.isclose(poses[31].pose.y_m, 0.0 + 5.0 * (3.1 - 3.0), abs_tol=1e-9)
    with pytest.raises(ScenarioError):
        list(sample_poses(tracks, 0.0, 10.0))


@pytest.fixture(scope="module")
def flight(tmp_path_factory) -> Path:
    from planner.geojson_io import load_yard
    from planner.pipeline import plan_yard
    from planner.plan_io import write_plan

    d = tmp_path_factory.mktemp("flight")
    frame = LocalFrame(51.43, 6.76)
    yard = {"type": "FeatureCollection", "features": [{"type": "Feature", "properties": {"role": "yard"},
            "geometry": mapping(geometry_to_wgs84(frame, box(-15, -10, 15, 10)))}]}
    (d / "yard.geojson").write_text(json.dumps(yard))
    write_plan(d / "plan", plan_yard(load_yard(d / "yard.geojson")))
    assert main(["scenario", str(d / "yard.geojson"), "--products", "6", "--seed", "2", "--environment", "indoor",
                 "-o", str(d / "scenario.json")]) == 0
    assert main(["video", str(d / "scenario.json"), str(d / "plan" / "plan.json"), "--size", "320x180",
                 "--fps", str(FPS), "-o", str(d / "flight.mp4")]) == 0
    return d


def read_frames(path: Path) -> list[np.ndarray]:
    cap = cv2.VideoCapture(str(path))
    assert cap.isOpened()
    assert math.isclose(cap.get(cv2.CAP_PROP_FPS), FPS, rel_tol=1e-3)
    frames = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        frames.append(f)
    cap.release()
    return frames


def test_video_and_pose_csv_are_in_sync(flight: Path) -> None:
    frames = read_frames(flight / "flight.mp4")
    with open(flight / "flight.poses.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(frames) == len(rows) > 100
    assert list(rows[0]) == ["frame", "time_s", "lat", "lon", "alt_m", "heading_deg", "roll_deg", "pitch_deg",
                             "sortie", "waypoint"]
    assert all(int(r["frame"]) == k and math.isclose(float(r["time_s"]), k / FPS, abs_tol=1e-4)
               for k, r in enumerate(rows))
    scenario = read_scenario(flight / "scenario.json")
    renderer = Renderer(scenario, CameraModel(image_w_px=320, image_h_px=180))
    poses = [pose_from_wgs84(scenario, float(r["lat"]), float(r["lon"]), float(r["alt_m"]), float(r["heading_deg"]))
             for r in rows]
    steps = [math.hypot(b.x_m - a.x_m, b.y_m - a.y_m) for a, b in zip(poses, poses[1:])]
    assert np.median(steps) == pytest.approx(5.0 / FPS, rel=1e-3)  # the planned 5 m/s
    waypoints = [(int(r["sortie"]), int(r["waypoint"])) for r in rows]
    assert waypoints == sorted(waypoints)
    cond = condition("indoor")
    for k in (0, len(rows) // 2, len(rows) - 1):
        own = renderer.render(poses[k], cond, frame_index=k, compress=False).astype(int)
        other = renderer.render(poses[(k + 15) % len(rows)], cond, frame_index=k, compress=False).astype(int)
        err_own = np.abs(frames[k].astype(int) - own).mean()
        err_other = np.abs(frames[k].astype(int) - other).mean()
        assert err_own < 6.0 and err_own < 0.5 * err_other, (k, err_own, err_other)


def test_video_rejects_bad_input(flight: Path, capsys) -> None:
    assert main(["video", str(flight / "scenario.json"), str(flight / "missing.json"), "-o",
                 str(flight / "x.mp4")]) == 2
    assert main(["video", str(flight / "scenario.json"), str(flight / "plan" / "plan.json"), "--fps", "0",
                 "-o", str(flight / "x.mp4")]) == 2
    assert not (flight / "x.mp4").exists()
    err = capsys.readouterr().err.strip().splitlines()
    assert all(line.startswith("yard-sitl: error:") for line in err)


def test_a_crashed_render_resumes_from_its_segments(flight: Path, monkeypatch) -> None:
    from sitl import video

    calls = {"n": 0}
    real = video.Renderer.render

    def crashing(self, *a, **k):
        calls["n"] += 1
        if calls["n"] == 75:
            raise RuntimeError("power cut")
        return real(self, *a, **k)

    out = flight / "resume.mp4"
    args = dict(camera=CameraModel(image_w_px=160, image_h_px=90), fps=FPS, max_frames=100, progress=False,
                segment_frames=30)
    monkeypatch.setattr(video.Renderer, "render", crashing)
    with pytest.raises(RuntimeError, match="power cut"):
        video.render_video(flight / "scenario.json", flight / "plan", out, **args)
    assert not out.exists()
    assert sorted(p.name for p in video.parts_dir(out).glob("seg-*.mp4")) == ["seg-00000.mp4", "seg-00001.mp4"]
    calls["n"] = -10_000
    result = video.render_video(flight / "scenario.json", flight / "plan", out, **args)
    assert calls["n"] == -10_000 + 40  # only the 40 frames of segments 2 and 3 were rendered again
    assert result.frames == 100 and len(read_frames(out)) == 100
    assert not video.parts_dir(out).exists()
