"""Scanner benchmark: the per-frame pipeline on synthetic 4K and 1080p frames vs the paper's method.

    .venv/bin/python benchmarks/scanner_bench.py [--frames 6] [--repeats 3] [--json out.json]

It prints the tables and writes them to benchmarks/results/scanner_bench.md.

Ours: the full per-frame path (grey, decode, rings, Algorithm 2, relations, trust-graph
update) on one core, in the pipeline's default mode (zxing on candidate regions, see
`scanner.decode.find_tags`); the pass column counts each frame's first decode pass. One
extra set feeds the 4 px/module 4K frames as BGR, to include the grey conversion. Baseline (the paper, Sect. 2): grey → Gaussian blur → adaptive
threshold → pyzbar on the whole frame, plus HoughCircles on the whole frame with the
paper's parameters; the 4K Hough runs on a 2× downscaled frame (at full size it takes
tens of seconds), which flatters the baseline. Needs libzbar0 for the baseline.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import resource  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import tracemalloc  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from benchmarks.results_io import Report, results_path  # noqa: E402
from scanner.graph import TrustGraph  # noqa: E402
from scanner.model import Detection, Pose, Ring, Tag  # noqa: E402
from scanner.pipeline import Pipeline, PipelineConfig, relate  # noqa: E402
from scanner.rings import RingConfig  # noqa: E402
from tests.scanner.synth import grid_scene  # noqa: E402

cv2.setNumThreads(1)

PAPER = RingConfig()  # dp 1.2, minDist 20, param1 50, param2 30, radius 15–50 px


def frames_for(width: int, height: int, module_px: float, count: int) -> list[tuple[np.ndarray, list]]:
    return [grid_scene(width, height, 20, module_px, seed=100 + i) for i in range(count)]


def run_ours(frames, repeats: int) -> dict:
    """Frames in sequence as the daemon sees them (each frame's module size hints the next)."""
    pipe = Pipeline(PipelineConfig(tag_size_m=0.2))
    graph = TrustGraph()
    times, cpu, found, rings, rings_true, pos_err = [], [], 0, 0, 0, []
    passes: dict[str, int] = {}
    for rep in range(repeats):
        for i, (img, drawn) in enumerate(frames):
            t0, c0 = time.perf_counter(), time.process_time()
            r = pipe.process_frame(img, Pose(heading_deg=0.0), i, i / 30.0)
            graph.update(r)
            times.append((time.perf_counter() - t0) * 1000.0)
            cpu.append((time.process_time() - c0) * 1000.0)
            first = r.decode_passes[0] if r.decode_passes else "none"
            passes[first] = passes.get(first, 0) + 1
            if rep == 0:
                truth = {d.payload: d for d in drawn}
                found += sum(d.id in truth for d in r.detections)
                rings += sum(d.ring is not None and truth[d.id].ring_radius_px is not None for d in r.detections)
                rings_true += sum(d.ring_radius_px is not None for d in drawn)
                pos_err += [math.dist(d.position_px, truth[d.id].center_px) for d in r.detections if d.id in truth]
    return {"median_ms": statistics.median(times), "p90_ms": float(np.percentile(times, 90)),
            "median_cpu_ms": statistics.median(cpu), "first_pass": passes, "tags_found": found, "tags_total": sum(len(d) for _, d in frames), "rings_found": rings,
            "rings_total": rings_true, "max_position_error_px": max(pos_err) if pos_err else None}


def run_baseline(frames, hough_downscale: int) -> dict:
    from pyzbar import pyzbar

    times, cpu, found = [], [], 0
    circles_total = 0
    for i, (img, drawn) in enumerate(frames):
        truth = {d.payload for d in drawn}
        t0, c0 = time.perf_counter(), time.process_time()
        gray = img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        blurred = cv2.GaussianBlur(gray, (5, 5), 0)
        binary = cv2.adaptiveThreshold(blurred, 255, cv2.ADAPTIVE_THRESH_GAUSSIAN_C, cv2.THRESH_BINARY, 31, 5)
        codes = pyzbar.decode(binary, symbols=[pyzbar.ZBarSymbol.QRCODE])
        hough_src = blurred if hough_downscale == 1 else cv2.resize(
            blurred, (gray.shape[1] // hough_downscale, gray.shape[0] // hough_downscale),
            interpolation=cv2.INTER_AREA)
        circles = cv2.HoughCircles(hough_src, cv2.HOUGH_GRADIENT, dp=PAPER.dp, minDist=PAPER.min_dist_px,
                                   param1=PAPER.param1, param2=PAPER.param2, minRadius=int(PAPER.min_radius_px),
                                   maxRadius=int(PAPER.max_radius_px))
        circles = np.zeros((0, 3)) if circles is None else circles[0] * hough_downscale
        dets = []
        for c in codes:
            text = c.data.decode("utf-8", "replace")
            pts = np.array([(p.x, p.y) for p in c.polygon], float)
            centre = tuple(pts.mean(axis=0))
            # Algorithm 2: nearest circle within a fixed threshold (the paper's px scale).
            ring = None
            if len(circles):
                d = np.hypot(circles[:, 0] - centre[0], circles[:, 1] - centre[1])
                j = int(np.argmin(d))
                if d[j] < 20:
                    ring = Ring((float(circles[j, 0]), float(circles[j, 1])), float(circles[j, 2]))
            tag = Tag(text, tuple(map(tuple, pts[:4])) if len(pts) >= 4 else ((0, 0),) * 4, centre, 1.0, 1.0)
            dets.append(Detection(tag, ring, ring.center_px if ring else centre))
        relate(dets, None, 15.0, None, 0)
        times.append((time.perf_counter() - t0) * 1000.0)
        cpu.append((time.process_time() - c0) * 1000.0)
        found += len({c.data.decode("utf-8", "replace") for c in codes} & truth)
        circles_total += len(circles)
    return {"median_ms": statistics.median(times), "median_cpu_ms": statistics.median(cpu), "tags_found": found,
            "tags_total": sum(len(d) for _, d in frames), "circles_per_frame": circles_total / len(frames),
            "hough_downscale": hough_downscale}


def graph_update_us(products: int = 100, repeats: int = 300) -> float:
    """Median µs of one `TrustGraph.update` with 20 detections into a graph of `products`."""
    pipe = Pipeline(PipelineConfig(tag_size_m=0.2))
    results = []
    for seed in range(products // 20):
        img, _ = grid_scene(1920, 1080, 20, 4.0, seed=200 + seed)
        results.append(pipe.process_frame(img, Pose(heading_deg=0.0), seed, seed / 30.0))
    graph = TrustGraph()
    for r in results:
        graph.update(r)
    assert len(graph.nodes) == products, len(graph.nodes)
    times = []
    for k in range(repeats):
        r = results[k % len(results)]
        t0 = time.perf_counter()
        graph.update(r)
        times.append((time.perf_counter() - t0) * 1e6)
    return statistics.median(times), len(results[0].relations)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=6, help="frames per resolution (default 6)")
    ap.add_argument("--repeats", type=int, default=3, help="timed passes over the frames (default 3)")
    ap.add_argument("--module-px-4k", type=float, nargs="+", default=[6.0, 5.0, 4.0],
                    help="tag module sizes (px) of the 4K sets (default 6 5 4)")
    ap.add_argument("--module-px-1080", type=float, nargs="+", default=[4.0, 3.0],
                    help="tag module sizes (px) of the 1080p sets (default 4 3)")
    ap.add_argument("--no-baseline", action="store_true")
    ap.add_argument("--json", type=Path, help="also write the numbers as JSON here")
    ap.add_argument("--results", type=Path, default=results_path("scanner_bench"),
                    help="the Markdown results (default benchmarks/results/scanner_bench.md)")
    args = ap.parse_args()
    out = Report("scanner_bench", "Scanner benchmark (`benchmarks/scanner_bench.py`)", [
        f"Composed frames (tests/scanner/synth.py `grid_scene`): 20 tags per frame at random rotations, 70 % ringed; "
        f"{args.frames} frames per set, timed over {args.repeats} passes, frames in sequence as the daemon sees them.",
        "Ours: the whole per-frame path (grey, decode, rings, Algorithm 2, relations, trust-graph update) in the "
        "pipeline's default mode, on one thread (`cv2.setNumThreads(1)`, BLAS/OpenMP threads 1). *CPU* is "
        "`time.process_time` per frame, *wall* `time.perf_counter`.",
        "Baseline (the paper's method, on the first 2 frames of each set): grey → Gaussian blur → adaptive threshold "
        "→ pyzbar on the whole frame, full-frame HoughCircles with the paper's parameters (on a 2× downscaled frame "
        "for 4K, which flatters it).",
        "Peak traced memory: a separate, untimed pass over 2 frames under tracemalloc.",
    ], path=args.results)

    sets = {f"4K @ {m:g} px/module": frames_for(3840, 2160, m, args.frames) for m in args.module_px_4k}
    sets.update({f"1080p @ {m:g} px/module": frames_for(1920, 1080, m, args.frames) for m in args.module_px_1080})
    if 4.0 in args.module_px_4k:
        sets["4K @ 4 px/module, BGR input"] = [(np.dstack([img, img, img]), drawn)
                                              for img, drawn in sets["4K @ 4 px/module"]]
    report: dict = {"cores": 1, "frames_per_set": args.frames, "repeats": args.repeats}
    for name, frames in sets.items():
        report[name] = {"ours": run_ours(frames, args.repeats)}
        # Memory in a separate, untimed pass: tracemalloc slows numpy-heavy code down.
        tracemalloc.start()
        base = tracemalloc.get_traced_memory()[0]
        run_ours(frames[:2], 1)
        report[name]["ours"]["peak_traced_mb"] = (tracemalloc.get_traced_memory()[1] - base) / 1e6
        tracemalloc.stop()
    us, rels = graph_update_us()
    report["graph_update_us_100_products"] = us
    report["relations_per_update"] = rels
    baseline_note = None
    if not args.no_baseline:
        try:
            for name, frames in sets.items():
                if "BGR" in name:
                    continue
                report[name]["baseline"] = run_baseline(frames[:2], 2 if name.startswith("4K") else 1)
        except ImportError as exc:
            baseline_note = f"baseline skipped: pyzbar/libzbar0 unavailable ({exc})"
        else:
            from importlib.metadata import version

            baseline_note = f"baseline decoder: pyzbar {version('pyzbar')} on the system's libzbar"
    report["max_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024

    out.print("| frames | method | CPU ms/frame (median) | wall ms (median, p90) | tags found | rings found "
              "| max pos. err px | speed-up (CPU) |")
    out.print("|---|---|---:|---:|---:|---:|---:|---:|")
    for name in sets:
        o = report[name]["ours"]
        b = report[name].get("baseline")
        ratio = f"{b['median_cpu_ms'] / o['median_cpu_ms']:.0f}×" if b else "–"
        out.print(f"| {name} | ours ({', '.join(f'{k}: {v}' for k, v in sorted(o['first_pass'].items()))}) | "
                  f"{o['median_cpu_ms']:.1f} | {o['median_ms']:.1f}, {o['p90_ms']:.1f} | "
                  f"{o['tags_found']}/{o['tags_total']} | {o['rings_found']}/{o['rings_total']} | "
                  f"{o['max_position_error_px']:.2f} | {ratio} |")
        if b:
            hd = f", Hough at 1/{b['hough_downscale']}" if b["hough_downscale"] > 1 else ""
            out.print(f"| {name} | paper baseline (pyzbar + full-frame Hough{hd}) | {b['median_cpu_ms']:.0f} | "
                      f"{b['median_ms']:.0f} | {b['tags_found']}/{b['tags_total']} | "
                      f"{b['circles_per_frame']:.0f} circles/frame | – | 1× |")
    out.print()
    out.print(f"- graph update, 100 products, {rels} relation observations: {us:.0f} µs (median)")
    for name in sets:
        out.print(f"- peak traced memory during {name} frames: {report[name]['ours']['peak_traced_mb']:.1f} MB")
    out.print(f"- max RSS of the benchmark process: {report['max_rss_mb']:.0f} MB")
    if baseline_note:
        out.condition(baseline_note)
    out.write()
    if args.json:
        args.json.write_text(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
