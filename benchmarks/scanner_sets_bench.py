"""Scanner on frames it has never seen, side by side with a bare zxing-cpp call on the same frames.

    .venv/bin/python benchmarks/scanner_sets_bench.py [--quick] [--frames 10] [--render-frames 6]
        [--video-frames 24] [--repeats 2] [--seed 0] [--results PATH]

Sets: `renders` (our own renderer, sitl's scenario + `Renderer`: the `outdoor-98` placement on
missions/demo-yard.geojson at the planner's readable altitude, one condition per frame),
`indep-easy` and `indep-hard` (benchmarks/indep_frames.py, which shares nothing with sitl).
On every frame, in the same process, interleaved frame by frame:

* bare zxing-cpp: `zxingcpp.read_barcodes(grey)` with the library's defaults, and with the
  options the scanner's decoder uses (`scanner.decode.ZxingDecoder`: QR only, no rotation,
  downscale or inversion search; valid results only);
* the scanner's real-time path, configured as `yard-scan detect --fast` configures it;
* the scanner's default offline path, as `yard-scan detect` (a whole-frame pass as well);
* video: the daemon's `Pipeline` (`CoreConfig().pipeline()`, tracking on) fed consecutive
  frames of a slow pan over one scene of each kind, whole frames and `--scan-bands 4` side by
  side, with the bare calls on the same frames.

Every method gets the same grey uint8 frame (the grey conversion is outside the timing; our
renders are BGR and converted once). OpenCV on one thread (`cv2.setNumThreads(1)`). Prints
the tables and writes them to benchmarks/results/scanner_sets_bench.md.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import math  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from dataclasses import dataclass, field  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import zxingcpp  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks import indep_frames  # noqa: E402
from benchmarks.results_io import Report, results_path  # noqa: E402
from scanner.cli import build_parser, config_from_args  # noqa: E402
from scanner.daemon_config import CoreConfig  # noqa: E402
from scanner.decode import ZxingDecoder, make_decoder  # noqa: E402
from scanner.model import Pose as ScanPose  # noqa: E402
from scanner.pipeline import Pipeline  # noqa: E402

cv2.setNumThreads(1)

TARGET_RATIO = 1.2
TARGET_VIDEO_MS = 16.7
TARGET_HARD_GAIN = 3.0
RING_MATCH_SIDES = 0.25  # a found ring is the drawn one if its centre is this close (tag sides)
RENDER_CONDITIONS = ("outdoor", "glare", "blur", "low-light", "shadows", "jpeg", "rain", "noise")
VIDEO_SPEED_M_S = 3.0
VIDEO_BANDS = 4  # the banded video mode: one band of four decoded in full per frame
FPS = 30.0


# ------------------------------------------------------------------------------- frames


@dataclass(frozen=True)
class Truth:
    payload: str
    center_px: tuple[float, float]
    side_px: float
    ring_center_px: tuple[float, float] | None
    info: str = ""


@dataclass(frozen=True)
class Sample:
    gray: np.ndarray
    tags: tuple[Truth, ...]  # fully in view
    scene_payloads: frozenset[str]  # every payload that exists (anything else read is a false id)
    note: str = ""


def from_indep(frames: list[indep_frames.Frame]) -> list[Sample]:
    return [Sample(f.image, tuple(Truth(t.payload, t.center_px, t.side_px, t.ring_center_px, _info(t)) for t in f.tags),
                   f.scene_payloads, f"seed {f.seed}, blur {f.blur_px:.1f} px, JPEG {f.jpeg_quality}")
            for f in frames]


def _info(t: indep_frames.TagTruth) -> str:
    extra = [w for w, on in (("ringed", t.ring_center_px is not None), ("strap", t.strapped), ("glare", t.glared)) if on]
    return f"v{t.version}, {t.module_px:.1f} px/module, {t.angle_deg:.0f}°" + "".join(f", {w}" for w in extra)


class RenderSource:
    """Our renderer: the `outdoor-98` placement on the demo yard at the readable altitude."""

    def __init__(self, seed: int) -> None:
        from planner.geojson_io import load_yard
        from sitl.render import Renderer
        from sitl.scenario import place_products, preset_counts
        from yardcore.camera import CameraModel, readable_altitude_m

        yard = load_yard(ROOT / "missions" / "demo-yard.geojson")
        env, n = preset_counts("outdoor-98")
        self.scenario = place_products(yard.free_area, n, seed + 1, environment=env)
        self.camera = CameraModel()
        self.renderer = Renderer(self.scenario, self.camera)
        self.alt_m = readable_altitude_m(self.camera, self.scenario.tag.size_m, self.scenario.tag.modules, 1.5)
        self.payloads = frozenset(p.id for p in self.scenario.products)
        xy = np.array([(p.x_m, p.y_m) for p in self.scenario.products])
        d = np.linalg.norm(xy[:, None] - xy[None], axis=2)
        self.dense = [self.scenario.products[i] for i in np.argsort((d < 6.0).sum(1))[::-1]]

    def truth(self, pose) -> tuple[Truth, ...]:
        from sitl.render import LABEL_LIFT_M, project_points
        from sitl.scenario import tag_corners_m

        w, h = self.camera.image_w_px, self.camera.image_h_px
        out = []
        for p in self.renderer.visible_products(pose):
            z = p.height_m + LABEL_LIFT_M
            tx, ty = getattr(p, "tag_xy_m", (p.x_m, p.y_m))  # the tag's centre; (x_m, y_m) is the ring's
            corners = np.column_stack([tag_corners_m(p, self.scenario.tag.size_m), np.full(4, z)])
            uv, depth = project_points(self.camera, pose, np.vstack([corners, [tx, ty, z], [p.x_m, p.y_m, z]]))
            if (depth <= 0).any() or not ((uv[:4].min(0) > 2).all() and (uv[:4].max(0) < (w - 3, h - 3)).all()):
                continue
            side = float(np.mean([np.linalg.norm(uv[i] - uv[(i + 1) % 4]) for i in range(4)]))
            ring = (float(uv[5, 0]), float(uv[5, 1])) if p.has_ring else None
            out.append(Truth(p.id, (float(uv[4, 0]), float(uv[4, 1])), side, ring))
        return tuple(out)

    def stills(self, count: int) -> list[Sample]:
        from sitl.conditions import condition
        from sitl.render import Pose

        out = []
        for k in range(count):
            p = self.dense[(7 * k) % len(self.dense)]
            pose = Pose(p.x_m + 0.4, p.y_m - 0.3, self.alt_m, (37.0 * k) % 360, 1.5, -1.0)
            name = RENDER_CONDITIONS[k % len(RENDER_CONDITIONS)]
            img = self.renderer.render(pose, condition(name, seed=k), frame_index=k)
            out.append(Sample(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), self.truth(pose), self.payloads, name))
        return out

    def pan(self, count: int) -> list[Sample]:
        """Consecutive frames along the heading at `VIDEO_SPEED_M_S`, 30 fps, `outdoor`."""
        from sitl.conditions import condition
        from sitl.render import Pose

        p = self.dense[0]
        heading = 30.0
        ux, uy = math.sin(math.radians(heading)), math.cos(math.radians(heading))
        step = VIDEO_SPEED_M_S / FPS
        out = []
        for k in range(count):
            s = (k - count / 2) * step
            pose = Pose(p.x_m + s * ux, p.y_m + s * uy, self.alt_m, heading, 1.5, -1.0)
            img = self.renderer.render(pose, condition("outdoor", seed=0), frame_index=k, speed_m_s=VIDEO_SPEED_M_S)
            out.append(Sample(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), self.truth(pose), self.payloads, "outdoor"))
        return out


# ------------------------------------------------------------------------------ methods


@dataclass(frozen=True)
class Read:
    text: str
    center_px: tuple[float, float]
    ring_center_px: tuple[float, float] | None = None


def _centre(position) -> tuple[float, float]:
    pts = (position.top_left, position.top_right, position.bottom_right, position.bottom_left)
    return sum(p.x for p in pts) / 4.0, sum(p.y for p in pts) / 4.0


def fast_options() -> dict:
    """The keyword arguments the scanner's zxing decoder passes to `read_barcodes`."""
    kw = getattr(ZxingDecoder(), "_kw", None)
    if not isinstance(kw, dict):  # the decoder changed shape: its documented options
        kw = dict(formats=zxingcpp.BarcodeFormat.QRCode, try_rotate=False, try_downscale=False, try_invert=False,
                  return_errors=True)
    return dict(kw)


def bare(options: dict) -> Callable[[np.ndarray], list[Read]]:
    def run(gray: np.ndarray) -> list[Read]:
        return [Read(b.text, _centre(b.position)) for b in zxingcpp.read_barcodes(gray, **options) if b.valid]
    return run


class DetectPath:
    """`yard-scan detect [--fast]` as `scanner.cli.cmd_detect` runs it, one image at a time."""

    def __init__(self, fast: bool, rings: bool = True) -> None:
        args = build_parser().parse_args(["detect", "frame.png", *(["--fast"] if fast else []),
                                          *([] if rings else ["--no-rings"])])
        self.pipeline = Pipeline(config_from_args(args, thorough=not args.fast), make_decoder(args.decoder))
        self.index = 0
        self.last_passes: tuple[str, ...] = ()

    def __call__(self, gray: np.ndarray) -> list[Read]:
        self.pipeline.module_px_hint = None  # images are independent (as cmd_detect)
        r = self.pipeline.process_frame(gray, None, self.index, None)
        self.index += 1
        self.last_passes = tuple(r.decode_passes)
        return [Read(d.id, d.tag.center_px, None if d.ring is None else d.ring.center_px) for d in r.detections]


# ------------------------------------------------------------------------------ scoring


@dataclass
class Score:
    wall_ms: list[float] = field(default_factory=list)
    cpu_ms: list[float] = field(default_factory=list)
    drawn: int = 0
    read: int = 0
    false_ids: list[str] = field(default_factory=list)
    ringed_drawn: int = 0
    ringed_read: int = 0
    rings_right: int = 0
    rings_wrong: int = 0  # a ring attached that is not the drawn one (or none was drawn)
    centre_err: list[float] = field(default_factory=list)
    unique_drawn: set[str] = field(default_factory=set)
    unique_read: set[str] = field(default_factory=set)
    passes: dict[str, int] = field(default_factory=dict)  # the scanner's decode passes: frames that ran each
    per_frame: list[set[str]] = field(default_factory=list)  # payloads read in each frame
    scanner: bool = False

    def count_passes(self, passes: tuple[str, ...]) -> None:
        for p in set(passes):
            self.passes[p] = self.passes.get(p, 0) + 1

    def add(self, sample: Sample, reads: list[Read]) -> None:
        truth = {t.payload: t for t in sample.tags}
        self.drawn += len(truth)
        self.ringed_drawn += sum(t.ring_center_px is not None for t in truth.values())
        self.unique_drawn |= set(truth)
        seen: set[str] = set()
        self.per_frame.append(seen)
        for r in reads:
            if r.text not in sample.scene_payloads:
                self.false_ids.append(r.text)
                continue
            t = truth.get(r.text)
            if t is None or r.text in seen:
                continue  # partly in view, or read twice
            seen.add(r.text)
            self.read += 1
            self.unique_read.add(r.text)
            self.centre_err.append(math.dist(r.center_px, t.center_px))
            if self.scanner:
                if t.ring_center_px is not None:
                    self.ringed_read += 1
                if r.ring_center_px is not None:
                    right = t.ring_center_px is not None and \
                        math.dist(r.ring_center_px, t.ring_center_px) <= RING_MATCH_SIDES * t.side_px
                    self.rings_right += right
                    self.rings_wrong += not right

    def time(self, wall_s: float, cpu_s: float) -> None:
        self.wall_ms.append(1000.0 * wall_s)
        self.cpu_ms.append(1000.0 * cpu_s)

    @property
    def recall(self) -> float:
        return self.read / self.drawn if self.drawn else float("nan")

    def ms(self, which: str = "wall", q: float = 50.0) -> float:
        xs = self.wall_ms if which == "wall" else self.cpu_ms
        return float(np.percentile(xs, q)) if xs else float("nan")


def timed(fn: Callable[[np.ndarray], list[Read]], gray: np.ndarray) -> tuple[list[Read], float, float]:
    t0, c0 = time.perf_counter(), time.process_time()
    reads = fn(gray)
    return reads, time.perf_counter() - t0, time.process_time() - c0


METHODS = ("bare-default", "bare-fast", "realtime", "offline", "realtime-no-rings")
LABELS = {
    "bare-default": "bare zxing-cpp, default options",
    "bare-fast": "bare zxing-cpp, the fast path's options",
    "realtime": "scanner real-time path (`detect --fast`)",
    "offline": "scanner offline path (`detect`)",
    "realtime-no-rings": "for reference: real-time path without rings (`detect --fast --no-rings`)",
    "video": "scanner video mode (daemon `Pipeline`, tracking)",
    "video-banded": f"scanner video mode, `--scan-bands {VIDEO_BANDS}`",
}
VIDEO_METHODS = ("video", "video-banded")


def run_stills(samples: list[Sample], repeats: int) -> dict[str, Score]:
    fns = {"bare-default": bare({}), "bare-fast": bare(fast_options()), "realtime": DetectPath(True),
           "offline": DetectPath(False), "realtime-no-rings": DetectPath(True, rings=False)}
    scores = {m: Score(scanner=m in ("realtime", "offline")) for m in METHODS}
    for m in METHODS:  # warm-up (first calls load and allocate), untimed and unscored
        fns[m](samples[0].gray)
    for rep in range(repeats):
        for i, s in enumerate(samples):
            j = (i + rep) % len(METHODS)
            order = METHODS[j:] + METHODS[:j]  # spread load changes evenly
            for m in order:
                reads, wall, cpu = timed(fns[m], s.gray)
                scores[m].time(wall, cpu)
                if rep == 0:
                    scores[m].add(s, reads)
                    if isinstance(fns[m], DetectPath) and scores[m].scanner:
                        scores[m].count_passes(fns[m].last_passes)
    return scores


def run_video(samples: list[Sample], passes: int) -> dict[str, Score]:
    """The daemon's pipeline over consecutive frames (a fresh one per pass), whole-frame and
    banded interleaved frame by frame, the bare calls beside them."""
    scores = {m: Score(scanner=m in VIDEO_METHODS) for m in ("bare-default", "bare-fast", *VIDEO_METHODS)}
    fns = {"bare-default": bare({}), "bare-fast": bare(fast_options())}
    for rep in range(passes):
        pipes = {m: Pipeline(CoreConfig(tag_size_m=indep_frames.TAG_SIZE_M,
                                        scan_bands=VIDEO_BANDS if m == "video-banded" else 1).pipeline())
                 for m in VIDEO_METHODS}

        def video(m: str, gray: np.ndarray, k: int) -> list[Read]:
            r = pipes[m].process_frame(gray, ScanPose(heading_deg=0.0), k, k / FPS)
            if rep == 0:
                scores[m].count_passes(tuple(r.decode_passes))
            return [Read(d.id, d.tag.center_px, None if d.ring is None else d.ring.center_px) for d in r.detections]

        for k, s in enumerate(samples):
            for m in VIDEO_METHODS:
                reads, wall, cpu = timed(lambda g: video(m, g, k), s.gray)
                scores[m].time(wall, cpu)
                if rep == 0:
                    scores[m].add(s, reads)
            if rep == 0:  # the bare calls are stateless: one pass
                for m, fn in fns.items():
                    reads, wall, cpu = timed(fn, s.gray)
                    scores[m].time(wall, cpu)
                    scores[m].add(s, reads)
    return scores


# ------------------------------------------------------------------------------ report


def _pct(a: int, b: int) -> str:
    return f"{a}/{b} ({100.0 * a / b:.0f} %)" if b else "–"


def _ms(s: Score) -> str:
    return f"{s.ms('wall'):.1f} / {s.ms('wall', 95):.1f} ({s.ms('cpu'):.1f})"


def _err(s: Score) -> str:
    return f"{statistics.median(s.centre_err):.2f} / {max(s.centre_err):.2f}" if s.centre_err else "–"


def _rings(s: Score) -> str:
    if not s.scanner:
        return "–"
    if not s.ringed_drawn:
        return f"no rings drawn ({s.rings_wrong} attached)"
    return f"{s.rings_right}/{s.ringed_read} read ringed tags, {s.rings_wrong} wrong"


def table(out: Report, names: list[str], results: dict[str, dict[str, Score]], methods: tuple[str, ...],
          targets: dict[tuple[str, str], str]) -> None:
    out.print("| method | metric | " + " | ".join(names) + " | target (issue) |")
    out.print("|---|---|" + "---:|" * len(names) + "---|")
    for m in methods:
        rows = [
            ("ms / frame: wall median / p95 (CPU median)", lambda s, r: _ms(s)),
            ("× bare zxing-cpp (CPU median): default / fast-path options",
             lambda s, r: f"{s.ms('cpu') / r['bare-default'].ms('cpu'):.2f}× / {s.ms('cpu') / r['bare-fast'].ms('cpu'):.2f}×"),
            ("recall (tags read / drawn)", lambda s, r: _pct(s.read, s.drawn)),
            ("false ids", lambda s, r: str(len(s.false_ids))),
            ("ring association (right / ringed tags read)", lambda s, r: _rings(s)),
            ("tag centre error px, median / max", lambda s, r: _err(s)),
        ]
        for k, (metric, fn) in enumerate(rows):
            if not results[names[0]][m].scanner and metric.startswith("ring"):
                continue
            cells = [fn(results[n][m], results[n]) for n in names]
            label = f"**{LABELS[m]}**" if k == 0 else ""
            out.print(f"| {label} | {metric} | " + " | ".join(cells) + f" | {targets.get((m, metric[:6]), '')} |")


def verdicts(out: Report, stills: dict[str, dict[str, Score]], video: dict[str, dict[str, Score]]) -> None:
    out.print()
    out.print("Targets (each checked per set; CPU time, one core):")
    out.print()
    for name, r in stills.items():
        rt = r["realtime"]
        for ref_name in ("bare-default", "bare-fast"):
            ref = r[ref_name]
            ratio = rt.ms("cpu") / ref.ms("cpu")
            same = rt.read >= ref.read
            ok = ratio <= TARGET_RATIO and same
            out.print(f"- {name}: real-time path ≤ {TARGET_RATIO}× {LABELS[ref_name]} with the same recall — "
                      f"{ratio:.2f}×, recall {rt.read} vs {ref.read} of {rt.drawn}: **{'met' if ok else 'not met'}**")
    for name, r in video.items():
        for m in VIDEO_METHODS:
            v = r[m]
            med, p95 = v.ms("cpu"), v.ms("cpu", 95)
            out.print(f"- {name} pan, {LABELS[m]}: ≤ {TARGET_VIDEO_MS} ms per 4K frame on one core in video — CPU "
                      f"median {med:.1f} ms (**{'met' if med <= TARGET_VIDEO_MS else 'not met'}**), p95 {p95:.1f} ms "
                      f"(**{'met' if p95 <= TARGET_VIDEO_MS else 'not met'}**); wall median {v.ms('wall'):.1f} ms; "
                      f"sightings {v.read} of {v.drawn}")
    hard_sets = [(n, r) for n, r in stills.items() if "hard" in n] + [(n + " pan", r) for n, r in video.items()
                                                                      if "hard" in n]
    for name, r in hard_sets:
        ref = r["bare-default"]
        for m in ("realtime", "offline", *VIDEO_METHODS):
            if m not in r:
                continue
            s = r[m]
            if ref.read == 0:
                verdict = "met" if s.read > 0 else "not met (neither reads a tag)"
                gain = "∞" if s.read else "–"
            else:
                g = s.read / ref.read
                gain = f"{g:.2f}×"
                verdict = "met" if g >= TARGET_HARD_GAIN else "not met"
                if ref.recall * TARGET_HARD_GAIN > 1.0:
                    verdict += f" (unreachable: bare recall {100 * ref.recall:.0f} % × 3 > 100 %)"
            out.print(f"- {name}: hard-set recall ≥ {TARGET_HARD_GAIN:g}× bare zxing-cpp's (default options) — "
                      f"{LABELS[m]} {_pct(s.read, s.drawn)} vs {_pct(ref.read, ref.drawn)} = {gain}: **{verdict}**")


def tree_state() -> str:
    """Which scanner and renderer were measured: the commit, and the files changed in the working tree."""
    import hashlib
    import subprocess

    def git(*a: str) -> str:
        try:
            return subprocess.run(["git", *a], cwd=ROOT, capture_output=True, text=True, timeout=10).stdout
        except (OSError, subprocess.SubprocessError):
            return ""

    head = git("rev-parse", "--short", "HEAD").strip() or "unknown"
    changed = [line[3:] for line in git("status", "--porcelain", "--", "scanner", "sitl").splitlines() if line[3:]]
    digest = hashlib.sha1(b"".join(p.read_bytes() for p in sorted((ROOT / "scanner").glob("*.py")))).hexdigest()[:12]
    return (f"Measured the working tree as it was during the run: commit {head}"
            + (f", with uncommitted changes to {', '.join(changed)}" if changed else ", no uncommitted changes")
            + f" (scanner/*.py content hash {digest}); the scanner is being changed by others at the same time.")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smoke run: 1 frame per set, 3-frame pans, 1 pass")
    ap.add_argument("--frames", type=int, default=10, help="frames per independent set (default 10)")
    ap.add_argument("--render-frames", type=int, default=8, help="frames of our renders (default 8)")
    ap.add_argument("--video-frames", type=int, default=24, help="frames per pan (default 24)")
    ap.add_argument("--repeats", type=int, default=2, help="timed passes over the still frames (default 2)")
    ap.add_argument("--seed", type=int, default=0, help="first seed of the independent sets (default 0)")
    ap.add_argument("--no-video", action="store_true", help="skip the video mode")
    ap.add_argument("--results", type=Path, default=results_path("scanner_sets_bench"),
                    help="the Markdown results (default benchmarks/results/scanner_sets_bench.md)")
    args = ap.parse_args()
    if args.quick:
        args.frames, args.render_frames, args.video_frames, args.repeats = 1, 1, 3, 1
    video_passes = 1 if args.quick else 2
    t_start = time.perf_counter()
    tree = tree_state()  # at the start: the scanner was imported moments ago

    out = Report("scanner_sets_bench", "Scanner on unseen frames vs bare zxing-cpp (`benchmarks/scanner_sets_bench.py`)",
                 path=args.results)
    t0 = time.perf_counter()
    source = RenderSource(args.seed)
    sets: dict[str, list[Sample]] = {"renders": source.stills(args.render_frames)}
    for kind in ("easy", "hard"):
        sets[f"indep-{kind}"] = from_indep(indep_frames.make_set(kind, args.frames, seed=args.seed))
    pans: dict[str, list[Sample]] = {}
    if not args.no_video:
        pans["renders"] = source.pan(args.video_frames)
        for kind in ("easy", "hard"):
            pans[f"indep-{kind}"] = from_indep(indep_frames.pan_frames(kind, args.seed, args.video_frames,
                                                                      VIDEO_SPEED_M_S))
    gen_s = time.perf_counter() - t0
    print(f"frames made in {gen_s:.0f} s", flush=True)

    stills = {name: run_stills(samples, args.repeats) for name, samples in sets.items()}
    video = {name: run_video(samples, video_passes) for name, samples in pans.items()}

    e, h = indep_frames.SETS["easy"], indep_frames.SETS["hard"]
    conds = [
        "All frames 3840×2160 grey uint8; every method gets the same grey frame (our renders are BGR, converted "
        "once, outside the timing). OpenCV on one thread (`cv2.setNumThreads(1)`, BLAS/OpenMP threads 1); zxing-cpp "
        "runs on the calling thread. *CPU* is `time.process_time`, *wall* `time.perf_counter`, per frame and method; "
        "ratios use the CPU medians (the wall times include waiting for a core on this shared machine).",
        f"Still sets: `renders` {args.render_frames} frames (sitl `place_products` `outdoor-98`, seed {args.seed + 1}, "
        f"on missions/demo-yard.geojson, readable altitude {source.alt_m:.2f} m = 4 px/module on 1.5 m stacks, "
        f"roll 1.5°, pitch −1°, conditions {', '.join(RENDER_CONDITIONS[:args.render_frames])}; rings concentric, as "
        f"sitl draws them); `indep-easy` and `indep-hard` {args.frames} frames each, seeds {args.seed}–"
        f"{args.seed + args.frames - 1} (benchmarks/indep_frames.py, which imports nothing of sitl). Timed over "
        f"{args.repeats} passes after one untimed warm-up call per method, methods interleaved frame by frame; "
        "recall and errors from the first pass.",
        f"indep-easy: {e.module_px[0]:g}–{e.module_px[1]:g} px/module, QR versions 2–3, {e.tags_per_frame[0]}–"
        f"{e.tags_per_frame[1]} tags a frame (fewer when they do not fit), 20 % unrotated, half with a ring marker "
        f"beside the tag, paper {e.paper_dn[0]:g}–{e.paper_dn[1]:g} / ink {e.ink_dn[0]:g}–{e.ink_dn[1]:g} DN, "
        f"noise σ {e.noise_dn[0]:g}–{e.noise_dn[1]:g} DN, JPEG {e.jpeg_quality[0]}–{e.jpeg_quality[1]}, lighting "
        f"{e.light[0]:g}–{e.light[1]:g}, 0–2 shadows, 0–2 glare blobs, no motion blur.",
        f"indep-hard: {h.module_px[0]:g}–{h.module_px[1]:g} px/module, paper {h.paper_dn[0]:g}–{h.paper_dn[1]:g} / ink "
        f"{h.ink_dn[0]:g}–{h.ink_dn[1]:g} DN, lighting {h.light[0]:g}–{h.light[1]:g}, noise σ {h.noise_dn[0]:g}–"
        f"{h.noise_dn[1]:g} DN, JPEG {h.jpeg_quality[0]}–{h.jpeg_quality[1]}, motion blur {h.speed_m_s[0]:g}–"
        f"{h.speed_m_s[1]:g} m/s × 1/250 s at the frame's GSD (per frame: "
        + ", ".join(s.note.split(", ")[1].removeprefix("blur ") for s in sets["indep-hard"])
        + "), straps across part of 20 % of the tags, glare on 20 %, 2–5 shadows, 2–4 more glare blobs.",
        "Ring markers in the independent sets: paper sheets (disc or square) with a ring of radius 0.35–0.75 tag "
        "sides (7–15 cm for a 0.20 m tag) BESIDE the tag, never concentric; in our renders as sitl's default "
        "placement draws them. A ring the scanner attaches to a tag counts as right if its centre lies within "
        f"{RING_MATCH_SIDES} tag sides of the ring drawn for that tag; ring association = right / ringed tags read.",
        "Recall: tags read / tags whose symbol lies fully in the frame; a false id is a payload read that was not "
        "drawn (for renders: not a product of the scenario; bare default options read every format). Tag centre "
        "error: the scanner's `tag.center_px`, bare zxing-cpp's mean of its four corners, against the drawn centre; "
        "zxing-cpp gives corners in its own pixel convention (pixel i covers [i, i + 1)), so its centres lie ~½ px "
        "right of and below ours (√2/2 ≈ 0.71 px), left uncorrected here as a bare call returns them.",
        (f"Video: {args.video_frames} consecutive frames per pan at {VIDEO_SPEED_M_S:g} m/s, {FPS:g} fps: our renders "
         "(`outdoor`, heading 30°) and one scene of each independent set panned (frame-fixed lighting and glare, new "
         "noise and JPEG per frame). The daemon's pipeline (`CoreConfig(tag_size_m=0.2).pipeline()`, tracking on), "
         f"fed every frame in order, and the same with `scan_bands={VIDEO_BANDS}` (`--scan-bands`: one band of the "
         "frame and the strips along the edges the view moves towards decoded in full per frame, tracking "
         "elsewhere), interleaved frame by frame, "
         f"{video_passes} pass(es) with fresh pipelines, recall from the first; the bare "
         "calls once per frame beside them. Recall counts sightings (a tag in n frames counts n times).")
        if pans else "Video mode skipped (`--no-video`).",
        "Real camera photos are not available on this machine (no internet access): every frame is synthetic.",
        tree,
        f"Frames made in {gen_s:.0f} s (not timed as part of any method)."
        + (" `--quick` smoke run: too few frames for the numbers to mean much." if args.quick else ""),
    ]
    for c in conds:
        out.condition(c)
    names = list(stills)
    targets = {("realtime", "ms / f"): f"≤ {TARGET_RATIO}× bare zxing-cpp with the same recall",
               ("realtime", "recall"): "same as bare zxing-cpp; indep-hard ≥ 3× bare's",
               ("offline", "recall"): "indep-hard ≥ 3× bare's"}
    out.print("Still frames, side by side:")
    out.print()
    table(out, names, stills, METHODS, targets)
    if video:
        out.print()
        out.print(f"Video (slow pan, {args.video_frames} frames per set):")
        out.print()
        table(out, list(video), video, ("bare-default", "bare-fast", *VIDEO_METHODS),
              {**{(m, "ms / f"): f"≤ {TARGET_VIDEO_MS} ms per 4K frame on one core" for m in VIDEO_METHODS},
               **{(m, "recall"): "indep-hard ≥ 3× bare's" for m in VIDEO_METHODS}})
    verdicts(out, stills, video)
    out.print()
    for name, r in {**stills, **{k + " pan": v for k, v in video.items()}}.items():
        for m, s in r.items():
            if s.false_ids:
                shown = ", ".join(sorted(set(s.false_ids))[:5])
                out.print(f"- false ids, {name}, {LABELS[m]}: {len(s.false_ids)} ({shown})")
    for name, r in {**stills, **{k + " pan": v for k, v in video.items()}}.items():
        for m, s in r.items():
            if s.passes:
                frames = len(sets[name]) if name in sets else len(pans[name.removesuffix(" pan")])
                shown = ", ".join(f"{k} {v}" for k, v in sorted(s.passes.items()))
                out.print(f"- decode passes, {name}, {LABELS[m]} (frames that ran each, of {frames}): {shown}")
    for name, r in stills.items():
        missed = []
        for sample, bare_ids, rt_ids in zip(sets[name], r["bare-fast"].per_frame, r["realtime"].per_frame):
            truth = {t.payload: t for t in sample.tags}
            missed += [f"{p} ({sample.note.split(',')[0] or '-'}; {truth[p].info})" for p in sorted(bare_ids - rt_ids)]
        if missed:
            out.print(f"- {name}: {len(missed)} tag(s) bare zxing-cpp read that the real-time path did not: "
                      + "; ".join(missed[:8]) + (" …" if len(missed) > 8 else ""))
    per_cond = []
    for k, sample in enumerate(sets["renders"]):
        cells = "/".join(str(len(stills["renders"][m].per_frame[k])) for m in ("bare-fast", "realtime", "offline"))
        per_cond.append(f"{sample.note} {cells} of {len(sample.tags)}")
    out.print("- renders, tags read per condition (bare zxing-cpp / real-time / offline of drawn): "
              + ", ".join(per_cond))
    for name, r in video.items():
        v, b = r["video"], r["video-banded"]
        out.print(f"- {name} pan: distinct tags read {len(v.unique_read)}/{len(v.unique_drawn)} by the video mode, "
                  f"{len(b.unique_read)} banded, {len(r['bare-default'].unique_read)} by bare zxing-cpp (default "
                  "options)")
    out.print(f"- whole run {time.perf_counter() - t_start:.0f} s")
    out.write()
    return 0


if __name__ == "__main__":
    sys.exit(main())
