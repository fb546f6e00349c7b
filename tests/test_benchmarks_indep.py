"""benchmarks/indep_frames.py draws what its ground truth says, the same for a seed, without sitl;
benchmarks/scanner_sets_bench.py runs and writes its results file."""

from __future__ import annotations

import ast
import math
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import zxingcpp

from benchmarks.indep_frames import make_frame, pan_frames

REPO = Path(__file__).resolve().parents[1]
GENERATOR = REPO / "benchmarks" / "indep_frames.py"


def test_generator_imports_nothing_of_sitl_or_the_scanner_tests() -> None:
    tree = ast.parse(GENERATOR.read_text(encoding="utf-8"))
    names = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    names |= {n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    roots = {n.split(".")[0] for n in names}
    assert not roots & {"sitl", "tests", "scanner", "planner", "warehouse"}, roots


def test_a_seed_makes_the_same_frame_and_another_seed_another() -> None:
    a, b = make_frame("hard", 7, 960, 540), make_frame("hard", 7, 960, 540)
    assert np.array_equal(a.image, b.image) and a.tags == b.tags
    c = make_frame("hard", 8, 960, 540)
    assert not np.array_equal(a.image, c.image)
    assert a.image.shape == (540, 960) and a.image.dtype == np.uint8


def test_a_pan_moves_its_tags_by_the_frame_step() -> None:
    frames = pan_frames("easy", 1, 2, width=1280, height=720)
    step = 3.0 / 30.0 * frames[0].px_per_m
    first = {t.payload: t.center_px for t in frames[0].tags}
    moved = [(t.center_px[1] - first[t.payload][1], t.center_px[0] - first[t.payload][0])
             for t in frames[1].tags if t.payload in first]
    assert moved and all(abs(dy - step) < 1e-6 and dx == 0 for dy, dx in moved)


def test_zxing_reads_the_largest_unrotated_easy_tags_at_their_stated_centres() -> None:
    frame = make_frame("easy", 0)
    assert frame.image.shape == (2160, 3840)
    largest = [t for t in frame.tags if t.angle_deg == 0.0 and t.module_px >= 5.0]
    assert len(largest) >= 2
    found = {}
    for b in zxingcpp.read_barcodes(frame.image, formats=zxingcpp.BarcodeFormat.QRCode):
        p = b.position
        pts = (p.top_left, p.top_right, p.bottom_right, p.bottom_left)
        found[b.text] = (sum(q.x for q in pts) / 4, sum(q.y for q in pts) / 4)
    for t in largest:
        assert t.payload in found, t
        assert math.dist(found[t.payload], t.center_px) < 2.0, (t, found[t.payload])
    assert set(found) <= frame.scene_payloads


def test_rings_are_drawn_beside_their_tags_where_stated() -> None:
    frame = make_frame("easy", 1, 1920, 1080)
    gray = cv2.GaussianBlur(frame.image, (0, 0), 1.0).astype(np.float32)
    rings = [t for t in frame.tags if t.ring_center_px is not None]
    assert rings
    angles = np.linspace(0, 2 * np.pi, 64, endpoint=False)

    def mean_at(cx: float, cy: float, r: float) -> float:
        xs, ys = (cx + r * np.cos(angles)).astype(np.float32), (cy + r * np.sin(angles)).astype(np.float32)
        return float(cv2.remap(gray, xs[None], ys[None], cv2.INTER_LINEAR).mean())

    for t in rings:
        (cx, cy), r = t.ring_center_px, t.ring_radius_px
        assert math.dist((cx, cy), t.center_px) > 0.71 * t.side_px + r  # beside, not around
        stroke, inside = mean_at(cx, cy, r), mean_at(cx, cy, 0.6 * r)
        assert inside - stroke > 60, (t, inside, stroke)


@pytest.mark.slow
def test_the_quick_benchmark_runs_and_writes_its_results(tmp_path: Path) -> None:
    out = tmp_path / "sets.md"
    run = subprocess.run([sys.executable, str(REPO / "benchmarks" / "scanner_sets_bench.py"), "--quick",
                          "--results", str(out)], cwd=REPO, capture_output=True, text=True, timeout=240)
    assert run.returncode == 0, run.stderr[-2000:]
    text = out.read_text(encoding="utf-8")
    for word in ("## Conditions", "## Results", "renders", "indep-easy", "indep-hard", "bare zxing-cpp",
                 "real-time path", "video mode", "not available on this machine"):
        assert word in text, word
