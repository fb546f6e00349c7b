"""Soak test of `yard-scan run`'s daemon: RSS must stay flat over hours of frames.

A synthetic yard of `--products` tags (default 1,000) on a 40 × 25 grid is drawn once into a
large canvas; a simulated sweep crops 1280×720 frames from it, lane by lane, stepping 64 px
per frame (each tag appears in ~15 frames per pass), so `--frames` frames (default 10,000)
fly the whole yard about ten times. A pymavlink sender on 127.0.0.1 plays the vehicle:
armed, in the air, MISSION_CURRENT = lane number, GLOBAL_POSITION_INT and ATTITUDE at 50 Hz.
The real daemon (`scanner.daemon.Daemon` with the real scanner core, snapshots every
`--snapshot-s`, the MAVLink reader, the status line) processes every frame.

RSS (VmRSS from /proc/self/status, the whole process: canvas, daemon, core, twin) is sampled
every second and printed every ~1,000 frames. Every product and relation exists after the
first pass; from then on RSS should only swing with the snapshots (a 1,000-product twin,
~17,000 relations, is ~26 MB of Python objects while it is built and written; the daemon
gives the freed heap back to the OS afterwards). Growth is therefore measured between the
floors RSS returns to between snapshots, each the minimum over a window of 1,000 frames
(~3 snapshots): the last window's floor minus the floor of the window after the first pass.
The peak holds the snapshots' transient. Targets: growth < 20 MB, peak < 400 MB
with 1,000 products. The swing (max − min after the first pass) is printed too.

    .venv/bin/python benchmarks/daemon_soak.py [--frames 10000] [--products 1000]

It prints the table and writes it to benchmarks/results/daemon_soak.md.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import socket
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from benchmarks.results_io import Report, results_path  # noqa: E402
from scanner.daemon import Daemon, make_core, write_twin  # noqa: E402
from scanner.daemon_config import CoreConfig, DaemonConfig, MavlinkConfig, OutputConfig  # noqa: E402
from scanner.mavlink_io import import_mavutil  # noqa: E402
from tests.scanner.synth import TagSpec, background, draw_tag  # noqa: E402

FRAME_W, FRAME_H = 1280, 720
PITCH_PX = 200
MODULE_PX = 4.0
STEP_PX = 64
LANE_STEP_PX = 480
PX4_AUTO_MISSION = (4 << 16) | (4 << 24)
WINDOW_FRAMES = 1000


def rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise RuntimeError("no VmRSS in /proc/self/status")


def draw_yard(products: int, seed: int = 0) -> np.ndarray:
    cols = 40
    rows = math.ceil(products / cols)
    canvas = background(cols * PITCH_PX + FRAME_W, rows * PITCH_PX + FRAME_H, seed)
    rng = np.random.default_rng(seed)
    for i in range(products):
        r, c = divmod(i, cols)
        centre = (FRAME_W / 2 + (c + 0.5) * PITCH_PX, FRAME_H / 2 + (r + 0.5) * PITCH_PX)
        draw_tag(canvas, TagSpec(f"SB-{i:06d}", centre, MODULE_PX, float(rng.uniform(0, 360)),
                                 ring=bool(rng.random() < 0.7)))
    return canvas


class SweepSource:
    """Frames cropped along a boustrophedon over the canvas; `mission["lane"]` follows it."""

    live = False
    description = "synthetic sweep"

    def __init__(self, canvas: np.ndarray, frames: int, mission: dict[str, int],
                 ready: Callable[[], bool] = lambda: True) -> None:
        self.canvas = canvas
        self.ready = ready
        self.frames = frames
        self.mission = mission
        h, w = canvas.shape
        xs = list(range(0, w - FRAME_W + 1, STEP_PX))
        ys = list(range(0, h - FRAME_H + 1, LANE_STEP_PX))
        self.path = [(lane, x, y) for lane, y in enumerate(ys) for x in (xs if lane % 2 == 0 else xs[::-1])]
        self._n = 0

    def open(self) -> None:
        """Like a camera that starts with the flight: wait (≤ 10 s) until the vehicle is in the air."""
        self._n = 0
        deadline = time.monotonic() + 10.0
        while not self.ready() and time.monotonic() < deadline:
            time.sleep(0.05)

    def read(self):
        if self._n >= self.frames:
            return None
        lane, x, y = self.path[self._n % len(self.path)]
        self._n += 1
        self.mission["lane"] = lane
        return self.canvas[y:y + FRAME_H, x:x + FRAME_W].copy(), None  # a capture hands over a new buffer

    def close(self) -> None:
        pass


def play_vehicle(port: int, mission: dict[str, int], stop: threading.Event) -> None:
    mavutil = import_mavutil()
    link = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
    m = link.mav
    t0 = time.monotonic()
    while not stop.is_set():
        ms = int((time.monotonic() - t0) * 1000)
        m.heartbeat_send(2, 12, 0x81, PX4_AUTO_MISSION, 4)
        m.extended_sys_state_send(0, 2)
        m.mission_current_send(mission["lane"] + 1, total=100)
        m.global_position_int_send(ms, int(51.43 * 1e7), int(6.76 * 1e7), 30000, 5000, 0, 0, 0, 0)
        m.attitude_send(ms, 0.0, 0.0, 0.0, 0, 0, 0)
        time.sleep(0.02)
    link.close()


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def soak(frames: int, products: int, snapshot_s: float, out: Path) -> dict[str, float]:
    canvas = draw_yard(products)
    mission = {"lane": 0}
    source = SweepSource(canvas, frames, mission, ready=lambda: daemon.tracker.state.in_air)
    port = free_udp_port()
    config = DaemonConfig(OutputConfig(out, snapshot_s=snapshot_s, status_s=1.0),
                          mavlink=MavlinkConfig(url=f"udpin://127.0.0.1:{port}"),
                          core=CoreConfig(tag_size_m=0.20, tau_px=15.0))
    core = make_core(config.core, None, source.description)
    samples: list[tuple[int, float]] = []
    first_pass = len(source.path)

    def on_status(_line: str) -> None:
        samples.append((daemon.state.counters.frames_processed, rss_mb()))

    daemon = Daemon(config, source, core, write_twin=write_twin, on_status=on_status)
    stop = threading.Event()
    sender = threading.Thread(target=play_vehicle, args=(port, mission, stop), daemon=True)
    sender.start()
    rss_start = rss_mb()
    started = time.perf_counter()
    try:
        twin = await daemon.run(install_signals=False)
    finally:
        stop.set()
        sender.join(timeout=5)
    wall_s = time.perf_counter() - started
    rss_end = rss_mb()
    after = [mb for n, mb in samples if n >= first_pass] or [rss_end]
    warm = [mb for n, mb in samples if first_pass <= n < first_pass + WINDOW_FRAMES] or after
    last = [mb for n, mb in samples if n >= max(first_pass, frames - WINDOW_FRAMES)] or after
    # The trajectory, every ~1,000 frames: flat after the first pass, or growing?
    marks, next_mark = [], 0
    for n, mb in samples:
        if n >= next_mark:
            marks.append(f"{n}:{mb:.0f}")
            next_mark = n + 1000
    c = twin["daemon"]["counters"]
    return {
        "frames_processed": c["frames_processed"], "frames_skipped_ground": c["frames_skipped_ground"],
        "products": len(twin["products"]), "relations": len(twin["relations"]),
        "wall_s": wall_s, "fps": c["frames_processed"] / wall_s,
        "rss_start_mb": rss_start, "rss_warm_mb": min(warm), "rss_last_mb": min(last),
        "rss_end_mb": rss_end, "rss_peak_mb": max([mb for _, mb in samples] + [rss_end]),
        "growth_mb": min(last) - min(warm), "first_pass_frames": first_pass,
        "swing_mb": max(after) - min(after),
        "trajectory": " ".join(marks),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=10_000)
    ap.add_argument("--products", type=int, default=1_000)
    ap.add_argument("--snapshot-s", type=float, default=5.0)
    ap.add_argument("--results", type=Path, default=results_path("daemon_soak"),
                    help="the Markdown results (default benchmarks/results/daemon_soak.md)")
    args = ap.parse_args()
    out = Report("daemon_soak", "Daemon soak (`benchmarks/daemon_soak.py`)", [
        f"The real daemon (`scanner.daemon.Daemon`, real scanner core on one OpenCV thread as `yard-scan run` sets "
        f"it, the MAVLink reader on 127.0.0.1, snapshots every {args.snapshot_s:g} s, the status line) on a "
        f"synthetic sweep over {args.products} tagged products: {FRAME_W}×{FRAME_H} frames cropped lane by lane "
        f"from one canvas, {STEP_PX} px per frame, {args.frames} frames.",
        "A pymavlink sender on 127.0.0.1 plays the vehicle (armed, in the air, MISSION_CURRENT = lane) at 50 Hz.",
        f"RSS (VmRSS of the whole process) sampled every second; growth is between the floors RSS returns to "
        f"between snapshots (minimum over {WINDOW_FRAMES} frames), the peak holds the snapshots' transient.",
    ], path=args.results)
    cv2.setNumThreads(1)  # as `yard-scan run` runs the core
    with tempfile.TemporaryDirectory() as tmp:
        r = asyncio.run(soak(args.frames, args.products, args.snapshot_s, Path(tmp) / "twin.json"))
    growth_ok = r["growth_mb"] < 20.0
    total_ok = r["rss_peak_mb"] < 400.0
    out.print("| metric | value | target |")
    out.print("|---|---|---|")
    out.print(f"| frames processed | {r['frames_processed']:.0f} (first pass {r['first_pass_frames']:.0f}) "
              "| ≥ 10,000 |")
    out.print(f"| products / relations in the twin | {r['products']:.0f} / {r['relations']:.0f} "
              f"| {args.products} products |")
    out.print(f"| throughput | {r['fps']:.1f} fps ({r['wall_s']:.0f} s, 1280×720) | |")
    out.print(f"| RSS at start / end | {r['rss_start_mb']:.0f} / {r['rss_end_mb']:.0f} MB | |")
    out.print(f"| RSS (MB) by frames processed | {r['trajectory']} | |")
    out.print(f"| RSS floor, {WINDOW_FRAMES} frames after the first pass / last {WINDOW_FRAMES} frames | "
              f"{r['rss_warm_mb']:.0f} / {r['rss_last_mb']:.0f} MB | |")
    out.print(f"| RSS growth after the first pass | {r['growth_mb']:+.1f} MB | < 20 MB {'✓' if growth_ok else '✗'} |")
    out.print(f"| RSS swing after the first pass (snapshots) | {r['swing_mb']:.0f} MB | |")
    out.print(f"| RSS peak | {r['rss_peak_mb']:.0f} MB | < 400 MB {'✓' if total_ok else '✗'} |")
    out.write()
    return 0 if growth_ok and total_ok and r["frames_processed"] >= min(args.frames, 10_000) else 1


if __name__ == "__main__":
    sys.exit(main())
