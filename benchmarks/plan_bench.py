"""Planning benchmark: seeded random yards of 1, 10 and 100 ha with 0, 5 and 20 building holes.

For each case it plans `--seeds` yards (derived dock, default options) and prints:

* plan time — wall time of `plan_yard` (loading excluded), median and worst over the seeds,
  and the worst CPU time (process time: what the run costs on an idle core; the wall time
  grows when other jobs share the machine);
* ratio — total flight length of all sorties (recharge legs included) divided by the
  lawnmower lower bound free_area / spacing; mean and worst over the seeds;
* sweep ratio — the same for the sorties' route parts alone (swaths, turns and transits
  between swaths; no dock and recharge legs);
* sorties and coverage.

Targets (issue 2): under 2 s for 100 ha with 20 holes; ratio at most 1.15 on the convex
(0-hole) cases. Run: `make bench` or `.venv/bin/python benchmarks/plan_bench.py`; it prints
the table and writes it to benchmarks/results/plan_bench.md.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.results_io import Report, results_path  # noqa: E402
from planner.geojson_io import parse_yard  # noqa: E402
from planner.pipeline import plan_yard  # noqa: E402
from planner.route import path_length_m  # noqa: E402
from tests.planner.yardgen import random_yard_geojson  # noqa: E402

CASES = [(ha, holes) for ha in (1, 10, 100) for holes in (0, 5, 20)]


def gap_for(ha: float) -> float:
    """Clearance between buildings: wide enough for a lane between them at every size."""
    return {1: 10.0, 10: 18.0}.get(int(ha), 25.0)


def run_case(ha: float, holes: int, seeds: list[int]) -> dict[str, float]:
    times, cpus, ratios, sweeps, sorties, covs, placed = [], [], [], [], [], [], []
    for seed in seeds:
        yard = parse_yard(random_yard_geojson(seed, ha * 1e4, holes, convex=True, gap_m=gap_for(ha)))
        t0, c0 = time.perf_counter(), time.process_time()
        plan = plan_yard(yard)
        times.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
        bound = yard.free_area_m2 / plan.spacing_m
        ratios.append(plan.length_m / bound)
        cores = [[w.xy for w in s.waypoints if w.route_index is not None] for s in plan.sorties]
        sweeps.append(sum(path_length_m(c) for c in cores) / bound)
        sorties.append(len(plan.sorties))
        covs.append(plan.coverage_ratio)
        placed.append(len(yard.obstacles))
    return {"ha": ha, "holes": holes, "holes_placed": statistics.mean(placed),
            "time_s": statistics.median(times), "time_max_s": max(times), "cpu_max_s": max(cpus),
            "ratio_mean": statistics.mean(ratios), "ratio_max": max(ratios),
            "sweep_ratio_mean": statistics.mean(sweeps), "sorties_mean": statistics.mean(sorties),
            "coverage_min": min(covs)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3, help="random yards per case (default 3)")
    ap.add_argument("--json", type=Path, help="also write the rows as JSON here")
    ap.add_argument("--results", type=Path, default=results_path("plan_bench"),
                    help="the Markdown results (default benchmarks/results/plan_bench.md)")
    args = ap.parse_args(argv)
    seeds = list(range(1, args.seeds + 1))
    report = Report("plan_bench", "Planning benchmark (`benchmarks/plan_bench.py`)", [
        f"Seeded random convex yards (tests/planner/yardgen.py, seeds {seeds[0]}–{seeds[-1]}: {len(seeds)} per case) "
        "with rectangular buildings, derived dock, default `PlanOptions` (4 px/module, 30 % side overlap, "
        "77 Wh pack, 5 m/s), in one process.",
        "*wall* is the elapsed time of `plan_yard` (loading excluded), median and worst over the seeds; *CPU* its "
        "process time, worst over the seeds (what the run costs on an idle core).",
        "*ratio* = total flight length of all sorties (dock and recharge legs included) / (free area / spacing), "
        "mean and worst; *sweep* = the same without the dock and recharge legs, mean.",
    ], path=args.results)
    rows = []
    report.print("| yard | holes | wall, median | wall, worst | CPU, worst | ratio mean | ratio worst | sweep "
                 "| sorties | coverage min |")
    report.print("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for ha, holes in CASES:
        r = run_case(ha, holes, seeds)
        rows.append(r)
        placed = f"{holes}" if r["holes_placed"] == holes else f"{r['holes_placed']:.3g} ({holes} asked)"
        report.print(f"| {ha:g} ha | {placed} | {r['time_s']:.2f} s | {r['time_max_s']:.2f} s | {r['cpu_max_s']:.2f} s "
                     f"| {r['ratio_mean']:.3f} | {r['ratio_max']:.3f} | {r['sweep_ratio_mean']:.3f} "
                     f"| {r['sorties_mean']:.1f} | {100 * r['coverage_min']:.2f} % |")
    big = next(r for r in rows if r["ha"] == 100 and r["holes"] == 20)
    convex = [r for r in rows if r["holes"] == 0]
    report.print()
    report.print(f"- Target: 100 ha with 20 holes under 2 s: wall {big['time_max_s']:.2f} s, CPU {big['cpu_max_s']:.2f} s "
                 f"({'met' if big['time_max_s'] < 2 else 'MISSED on wall time'}).")
    report.print("- Target: ratio ≤ 1.15 on the convex cases, worst of the seeds: "
                 + ", ".join(f"{r['ha']:g} ha {r['ratio_max']:.3f}" for r in convex)
                 + f" ({'met' if all(r['ratio_max'] <= 1.15 for r in convex) else 'MISSED'}).")
    report.write()
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
