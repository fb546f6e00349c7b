"""Camera benchmark: render time per frame and condition, and tag decodability per resolution.

Scene: the `outdoor-98` preset (or `--preset`) placed on missions/demo-yard.geojson, seen
from the planner's readable altitude (4 px per module on 1.5 m stacks with the 4K camera)
above the densest spot of the yard, heading 30°, 2° roll, −1° pitch. OpenCV runs on one
thread (`cv2.setNumThreads(1)`), as on a busy airframe.

1. Render time (median wall and CPU time of `--frames` frames, each a new frame index) of one 4K
   frame for every condition, with the condition's JPEG round trip (`render`) and without
   it (`compress=False`, what the stream and the video writer use: they compress anyway).
2. zxing-cpp decoding of every tag fully in view, `indoor`, at 3840×2160, 2560×1440 and
   1920×1080 (same field of view): decoded / in view, over `--views` views.
3. The stream's encode cost: JPEG quality 85 at 1920×1080 and 3840×2160.

    .venv/bin/python benchmarks/render_bench.py [--frames 10] [--views 8] [--preset outdoor-98]

It prints the tables and writes them to benchmarks/results/render_bench.md.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import zxingcpp

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.results_io import Report, results_path  # noqa: E402
from planner.geojson_io import load_yard  # noqa: E402
from sitl.conditions import PRESETS  # noqa: E402
from sitl.render import Pose, Renderer, project_points  # noqa: E402
from sitl.scenario import place_products, preset_counts  # noqa: E402
from yardcore.camera import CameraModel, px_per_module, readable_altitude_m  # noqa: E402


def densest_products(scenario, k: int):
    xy = np.array([(p.x_m, p.y_m) for p in scenario.products])
    d = np.linalg.norm(xy[:, None] - xy[None], axis=2)
    order = np.argsort((d < 6.0).sum(1))[::-1]
    return [scenario.products[i] for i in order[:k]]


def time_ms(fn, n: int) -> tuple[float, float]:
    """(median wall ms, median CPU ms of this process) over n calls after one warm-up call.

    On a shared machine the wall time includes waiting for a core; the CPU time does not."""
    fn(0)
    wall, cpu = [], []
    for i in range(1, n + 1):
        t, c = time.perf_counter(), time.process_time()
        fn(i)
        wall.append((time.perf_counter() - t) * 1000)
        cpu.append((time.process_time() - c) * 1000)
    return statistics.median(wall), statistics.median(cpu)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--views", type=int, default=8)
    ap.add_argument("--preset", default="outdoor-98")
    ap.add_argument("--results", type=Path, default=results_path("render_bench"),
                    help="the Markdown results (default benchmarks/results/render_bench.md)")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    yard = load_yard(ROOT / "missions" / "demo-yard.geojson")
    env, n = preset_counts(args.preset)
    cam4k = CameraModel()
    alt = readable_altitude_m(cam4k, 0.20, 25, 1.5)
    out = Report("render_bench", "Camera benchmark (`benchmarks/render_bench.py`)", [
        f"Scene: the `{args.preset}` placement (seed 1) on missions/demo-yard.geojson, seen from the readable "
        f"altitude {alt:.2f} m (4 px per module on 1.5 m stacks with the 4K camera) above the densest spot of "
        "the yard, heading 30°, roll 2°, pitch −1°; OpenCV on one thread (`cv2.setNumThreads(1)`).",
        f"Render times: median wall / CPU ms (`time.perf_counter` / `time.process_time`) over {args.frames} frames "
        "(each a new frame index) after one warm-up frame; with the condition's JPEG round trip, and without it "
        "(`compress=False`, what the stream and the video writer use).",
        f"Decoding: zxing-cpp on every tag fully in view, `indoor`, {args.views} views, at three image sizes with "
        "the same field of view.",
        f"Stream: JPEG encode at quality 85 (CPU ms, median over {args.frames}) after an `indoor` render.",
    ], path=args.results)
    for environment in ("indoor", "outdoor"):
        scenario = place_products(yard.free_area, n, 1, environment=environment)
        r = Renderer(scenario, cam4k)
        centre = densest_products(scenario, 1)[0]
        pose = Pose(centre.x_m, centre.y_m, alt, 30.0, 2.0, -1.0)
        out.print(f"\n4K render, {environment} ground, {len(r.visible_products(pose))} stacks in view "
                  f"(ms per frame, median over {args.frames} frames: wall / CPU)\n")
        out.print("| condition | render (ms) | without JPEG round trip (ms) |")
        out.print("|---|---:|---:|")
        for name, cond in PRESETS.items():
            full = time_ms(lambda i: r.render(pose, cond, frame_index=i), args.frames)
            if cond.jpeg_quality is not None:
                bare = time_ms(lambda i: r.render(pose, cond, frame_index=i, compress=False), args.frames)
                bare_s = f"{bare[0]:.0f} / {bare[1]:.0f}"
            else:
                bare_s = "same"
            out.print(f"| {name} | {full[0]:.0f} / {full[1]:.0f} | {bare_s} |")

    scenario = place_products(yard.free_area, n, 1, environment="indoor")
    targets = densest_products(scenario, args.views)
    out.print(f"\nzxing-cpp decoding, indoor, tags fully in view, {args.views} views at {alt:.2f} m\n")
    out.print("| image | px/module on 1.5 m stacks | decoded / in view |")
    out.print("|---|---:|---:|")
    for w, h in ((3840, 2160), (2560, 1440), (1920, 1080)):
        cam = CameraModel(image_w_px=w, image_h_px=h)
        r = Renderer(scenario, cam)
        ok = total = 0
        for k, p in enumerate(targets):
            pose = Pose(p.x_m + 0.3, p.y_m - 0.2, alt, (37.0 * k) % 360)
            img = r.render(pose)
            texts = {b.text for b in zxingcpp.read_barcodes(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))}
            for q in r.visible_products(pose):
                uv, _ = project_points(cam, pose, r.label_corners_m(q))
                if (uv.min(0) > 2).all() and (uv.max(0) < (w - 2, h - 2)).all():
                    total += 1
                    ok += q.id in texts
        ppm = px_per_module(cam, alt, 0.20, 25, 1.5)
        out.print(f"| {w}×{h} | {ppm:.1f} | {ok} / {total} ({100 * ok / max(total, 1):.0f} %) |")

    out.print("\nstream JPEG encode (quality 85)\n")
    for w, h in ((1920, 1080), (3840, 2160)):
        r = Renderer(scenario, CameraModel(image_w_px=w, image_h_px=h))
        p = targets[0]
        img = r.render(Pose(p.x_m, p.y_m, alt, 0.0))
        enc = time_ms(lambda i: cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 85]), args.frames)
        rend = time_ms(lambda i: r.render(Pose(p.x_m, p.y_m, alt, 0.0), PRESETS["indoor"], frame_index=i),
                       args.frames)
        out.print(f"- {w}×{h}: render {rend[1]:.0f} ms + encode {enc[1]:.0f} ms CPU "
                  f"→ at most {1000 / (rend[1] + enc[1]):.0f} fps on one free core")
    out.write()
    return 0


if __name__ == "__main__":
    sys.exit(main())
