"""Everything `yard-plan plan` writes into OUTDIR, each file atomically.

    plan.json          the plan (docs/plan.schema.json)
    sortie-NN.plan     one QGroundControl plan per sortie (NN from 01)
    path.geojson       yard, obstacles, dock and one LineString per sortie
    preview.png        the picture

plan.json is written last, so a directory holding it is complete.
"""

from __future__ import annotations

import os
from pathlib import Path

from planner.geojson_io import write_path_geojson
from planner.mission import sortie_mission_items
from planner.model import Plan
from planner.plan_io import sortie_file_name, write_plan
from planner.preview import write_preview
from planner.qgc import qgc_plan, write_qgc_plan


def write_outputs(outdir: str | os.PathLike[str], plan: Plan) -> list[Path]:
    """Write all outputs of `plan` into `outdir` (created if needed). Returns the paths."""
    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    lon, lat = plan.yard.dock_lonlat
    for s in plan.sorties:
        items = sortie_mission_items(s, plan.yard.frame, plan.yard.dock_xy, plan.speed_m_s, plan.altitude_m)
        path = out / sortie_file_name(s.index)
        write_qgc_plan(path, qgc_plan(items, lat, lon, plan.speed_m_s))
        written.append(path)
    write_path_geojson(out / "path.geojson", plan)
    written.append(out / "path.geojson")
    write_preview(out / "preview.png", plan)
    written.append(out / "preview.png")
    written.append(write_plan(out, plan))
    for stale in set(out.glob("sortie-*.plan")) - set(written):
        stale.unlink()  # left by an earlier plan with more sorties
    return written
