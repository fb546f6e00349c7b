"""`yard-scan detect` and `yard-scan frames` end to end (in-process, one subprocess run)."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import cv2
import pytest

from scanner.cli import main
from scanner.twin_io import read_twin
from tests.scanner.synth import TagSpec, apply_lighting, background, draw_tag, grid_scene, sweep, yard

M_PER_PX = 0.2 / 105.0


@pytest.fixture(scope="module")
def images(tmp_path_factory):
    """Generated test images with their ground truth: scales, rotations, lighting, rings."""
    d = tmp_path_factory.mktemp("imgs")
    cases = []
    img, drawn = grid_scene(1920, 1080, 12, 4.0, seed=11)
    cases.append(("grid4.png", img, drawn))
    img, drawn = grid_scene(3840, 2160, 20, 4.0, seed=12)
    cases.append(("grid4k.png", img, drawn))
    img, drawn = grid_scene(1920, 1080, 10, 6.0, seed=13)
    cases.append(("dark.png", apply_lighting(img, 0.3, 5, 30), drawn))
    img = background(1600, 900, seed=14)
    drawn = [draw_tag(img, TagSpec(f"MIX-{i}", (200.0 + 390 * i + 0.3, 300.0 + 150 * (i % 3)), 3.0 + 1.5 * i,
                                   47.0 * i, ring=i % 2 == 1)) for i in range(4)]
    cases.append(("mixed.png", img, drawn))
    out = []
    for name, im, dr in cases:
        p = d / name
        cv2.imwrite(str(p), im)
        out.append((str(p), dr))
    return out


def _run(capsys, argv):
    rc = main(argv)
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def test_detect_finds_every_tag_within_2px(capsys, images) -> None:
    rc, out, _ = _run(capsys, ["detect", "--json"] + [p for p, _ in images])
    assert rc == 0
    lines = [json.loads(line) for line in out.splitlines()]
    assert [x["image"] for x in lines] == [p for p, _ in images]
    for line, (_, drawn) in zip(lines, images):
        found = {t["id"]: t for t in line["tags"]}
        assert sorted(found) == sorted(t.payload for t in drawn), line["image"]
        for t in drawn:
            got = found[t.payload]
            assert math.dist(got["center_px"], t.center_px) <= 2.0
            assert math.dist(got["position_px"], t.center_px) <= 2.0
            assert (got["circle"] is not None) == (t.ring_radius_px is not None)
            assert len(got["corners_px"]) == 4
        assert line["rejected"] == [] and line["ms"] > 0
        assert (line["width"], line["height"]) == cv2.imread(line["image"], cv2.IMREAD_GRAYSCALE).shape[::-1]


def test_detect_corrupt_image_is_reported_and_others_processed(capsys, images, tmp_path) -> None:
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"\x89PNG\r\n\x1a\n not really")
    rc, out, err = _run(capsys, ["detect", "--json", str(bad), images[0][0], str(tmp_path / "missing.jpg")])
    assert rc == 2
    lines = [json.loads(x) for x in out.splitlines()]
    assert "not a decodable image" in lines[0]["error"]
    assert len(lines[1]["tags"]) == 12
    assert "cannot read file" in lines[2]["error"]
    assert err.strip().count("\n") == 0 and "2 of 3" in err


def test_detect_rejects_by_id_pattern(capsys, images) -> None:
    rc, out, _ = _run(capsys, ["detect", "--json", "--id-pattern", r"^MIX-[0-3]$", images[0][0], images[3][0]])
    assert rc == 0
    a, b = (json.loads(x) for x in out.splitlines())
    assert a["tags"] == [] and len(a["rejected"]) == 12 and "id pattern" in a["rejected"][0]["reason"]
    assert len(b["tags"]) == 4


@pytest.mark.parametrize("argv,match", [
    (["detect", "--id-pattern", "(", "x.png"], "regular expression"),
    (["detect", "--tau-px", "-1", "x.png"], "tau_px"),
    (["detect", "--hfov-deg", "500", "x.png"], "hfov_deg"),
    (["frames", "/nonexistent/folder", "--out", "t.json"], "no such file or folder"),
    (["detect", "--readout-ms", "5000", "x.png"], "rolling shutter readout"),
    (["detect", "--ring-threshold-sides", "0", "x.png"], "ring threshold"),
    (["frames", "folder", "--out", "t.json", "--ring-threshold-sides", "nan"], "ring threshold"),
    (["frames", "folder", "--out", "t.json", "--scan-bands", "0"], "scan bands must be"),
])
def test_bad_options_give_one_line_and_exit_2(capsys, argv, match) -> None:
    rc, _, err = _run(capsys, argv)
    assert rc == 2
    assert err.startswith("yard-scan: error:") and match in err and err.count("\n") == 1


# (options, the ring detector, readout and association threshold they give): the offline
# `detect` tries Hough where the contours find nothing, the real-time paths take the contours
# alone, and the search for candidates reaches at least the threshold.
RING_OPTIONS = [
    (["detect", "x.png"], "both", 0.0, 3.0),
    (["detect", "--fast", "x.png"], "contours", 0.0, 3.0),
    (["detect", "--ring-detector", "hough", "--ring-threshold-sides", "1.6", "x.png"], "hough", 0.0, 1.6),
    (["frames", "folder", "--out", "t.json", "--readout-ms", "25"], "contours", 0.025, 3.0),
    (["frames", "folder", "--out", "t.json", "--ring-threshold-sides", "5"], "contours", 0.0, 5.0),
]


@pytest.mark.parametrize("argv, detector, readout_s, threshold_sides", RING_OPTIONS)
def test_ring_and_readout_options_reach_the_pipeline(argv, detector, readout_s, threshold_sides) -> None:
    from scanner.cli import build_parser, config_from_args

    args = build_parser().parse_args(argv)
    config = config_from_args(args, thorough=argv[0] == "detect" and "--fast" not in argv)
    assert config.rings.detector == detector and config.readout_s == readout_s
    assert config.rings.threshold_sides == threshold_sides
    assert config.rings.search_sides == max(4.0, threshold_sides)


def _write_sweep(folder: Path) -> tuple[list, Path]:
    img, drawn = yard(seed=3)
    frames = sweep(img, m_per_px=M_PER_PX)
    folder.mkdir()
    with open(folder.parent / "poses.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["time", "lat", "lon", "alt", "heading", "sortie", "waypoint"])
        for i, f in enumerate(frames):
            cv2.imwrite(str(folder / f"f{i:04d}.png"), f.image)
            w.writerow([f"{i / 30:.6f}", f"{f.lat:.10f}", f"{f.lon:.10f}", "10.0", f.heading_deg, 1, f.waypoint])
    return drawn, folder.parent / "poses.csv"


@pytest.mark.parametrize("bands", [[], ["--scan-bands", "3"]])
def test_frames_with_poses_writes_a_georeferenced_twin(capsys, tmp_path, bands) -> None:
    drawn, poses = _write_sweep(tmp_path / "frames")
    (tmp_path / "frames" / "zz-corrupt.png").write_bytes(b"junk")
    out = tmp_path / "twin.json"
    rc, _, err = _run(capsys, ["frames", str(tmp_path / "frames"), "--out", str(out), "--poses", str(poses),
                               "--fps", "30", "--no-progress", *bands])
    assert rc == 0, err
    twin = read_twin(out)
    assert twin["frame"] == "north-up" and twin["layout"]["georeferenced"]
    assert twin["source"]["frames_failed"] == 1
    assert {p["id"] for p in twin["products"]} == {d.payload for d in drawn}
    assert all(p["position"]["lat"] is not None for p in twin["products"])
    assert all(p["waypoints"][0]["sortie"] == 1 for p in twin["products"])
    assert twin["parameters"]["tau_px"] == 15.0 and twin["parameters"]["tag_size_m"] == 0.2


def test_frames_from_video_without_poses(capsys, tmp_path) -> None:
    img, drawn = grid_scene(1280, 720, 6, 6.0, seed=8)
    path = tmp_path / "clip.avi"
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (1280, 720))
    for k in range(4):
        vw.write(cv2.cvtColor(img, cv2.COLOR_GRAY2BGR))
    vw.release()
    out = tmp_path / "twin.json"
    rc, _, err = _run(capsys, ["frames", str(path), "-o", str(out), "--no-progress"])
    assert rc == 0, err
    twin = read_twin(out)
    assert twin["source"]["kind"] == "video" and twin["source"]["frames_processed"] == 4
    assert twin["frame"] == "image" and not twin["layout"]["georeferenced"]
    assert {p["id"] for p in twin["products"]} == {d.payload for d in drawn}
    assert all(p["observations"] == 4 for p in twin["products"])


def test_frames_bad_pose_csv(capsys, tmp_path, images) -> None:
    folder = tmp_path / "f"
    folder.mkdir()
    cv2.imwrite(str(folder / "a.png"), cv2.imread(images[0][0]))
    bad = tmp_path / "p.csv"
    bad.write_text("time,lat,lon,alt,heading\n0.0,47.0,eight,10,0\n")
    rc, _, err = _run(capsys, ["frames", str(folder), "-o", str(tmp_path / "t.json"), "--poses", str(bad)])
    assert rc == 2 and "p.csv:2" in err and "not a number" in err


def test_entry_point_runs() -> None:
    r = subprocess.run([sys.executable, "-m", "scanner.cli", "detect", "/nonexistent.png"], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2 and "Traceback" not in r.stderr
