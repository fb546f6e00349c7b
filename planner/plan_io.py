"""plan.json: the planner's output and the contract with the flight executor and scanner.

Format ``yardscan.plan/1``, described by planner/plan.schema.json (package data). Coordinates
are WGS84 degrees; the local frame is rebuilt from ``frame_origin``. Key fields:

* ``route`` — the full sweep as flown (sorties' route parts concatenated, cut and resume
  points included); ``sorties[i].waypoints[j].route_index`` points into it (null on dock legs),
  ``route_start``/``route_stop`` give each sortie's slice;
* ``swath`` on every waypoint: the swath index for sweep waypoints, null for transit ones;
* ``mission.seq_offset``: sortie waypoint j is mission item seq j + seq_offset
  (see `planner.mission`);
* ``yard.boundary`` / ``yard.obstacles``: GeoJSON geometries, so the free and flyable areas
  (and shortest paths) can be rebuilt without the original yard file.

`write_plan` is atomic; `read_plan` raises `PlanFileError` on any bad file.
"""

from __future__ import annotations

import functools
import importlib.resources
import json
import os
from dataclasses import asdict, fields
from pathlib import Path
from typing import Any

import shapely
from shapely.geometry import mapping, shape

from planner.errors import PlanFileError
from planner.frame import geometry_to_local, geometry_to_wgs84
from planner.mission import MISSION_SEQ_OFFSET
from planner.model import Battery, Plan, Route, Sortie, Waypoint, Yard, area_parts
from yardcore.atomic_io import read_json, write_json_atomic
from yardcore.camera import CameraModel, TagSpec, px_per_module
from yardcore.energy import EnergyModel
from yardcore.geodesy import LocalFrame

SCHEMA_ID = "yardscan.plan/1"
PLAN_FILE = "plan.json"
# Package data, so an installed wheel checks plans as a source checkout does.
SCHEMA_RESOURCE = importlib.resources.files("planner").joinpath("plan.schema.json")


# --------------------------------------------------------------------------- writing


def _ll(frame: LocalFrame, x: float, y: float) -> dict[str, float]:
    lon, lat = frame.to_wgs84(x, y)
    return {"lat": float(lat), "lon": float(lon)}


def _geom_ll(frame: LocalFrame, geom: shapely.Geometry) -> dict[str, Any]:
    return json.loads(json.dumps(mapping(geometry_to_wgs84(frame, geom))))


def _waypoints(frame: LocalFrame, wps: tuple[Waypoint, ...], alt_m: float | None) -> list[dict[str, Any]]:
    if not wps:
        return []
    lons, lats = frame.to_wgs84([w.x_m for w in wps], [w.y_m for w in wps])
    out = []
    for w, lon, lat in zip(wps, lons, lats):
        d: dict[str, Any] = {"lat": float(lat), "lon": float(lon)}
        if alt_m is not None:
            d["alt_m"] = alt_m
        d.update({"kind": w.kind, "swath": w.swath})
        if alt_m is not None:
            d["route_index"] = w.route_index
        out.append(d)
    return out


def plan_to_dict(plan: Plan) -> dict[str, Any]:
    """The plan.json document of `plan`."""
    y, f = plan.yard, plan.yard.frame
    fw, fh = plan.footprint_m
    cam = plan.camera
    return {
        "schema": SCHEMA_ID,
        "yard": {"name": y.name, "area_m2": y.area_m2, "free_area_m2": y.free_area_m2,
                 "boundary": _geom_ll(f, y.boundary),
                 "obstacles": [_geom_ll(f, o) for o in y.obstacles]},
        "frame_origin": {"lat": f.origin_lat, "lon": f.origin_lon},
        "camera": {"hfov_deg": cam.hfov_deg, "image_px": [cam.image_w_px, cam.image_h_px], "fps": cam.fps,
                   "footprint_w_m": fw, "footprint_h_m": fh, "gsd_m_px": cam.gsd_m_px(plan.altitude_m),
                   "long_side": "across-track"},
        "tag": {"size_m": plan.tag.size_m, "modules": plan.tag.modules, "height_m": plan.tag.height_m,
                "px_per_module": px_per_module(cam, plan.altitude_m, plan.tag.size_m, plan.tag.modules,
                                               plan.tag.height_m)},
        "altitude_m": plan.altitude_m,
        "readable_altitude_m": plan.readable_altitude_m,
        "spacing_m": plan.spacing_m,
        "angle_deg": plan.angle_deg,
        "margin_m": plan.margin_m,
        "overlap_m": plan.overlap_m,
        "speed_m_s": plan.speed_m_s,
        "corner_s": plan.corner_s,
        "dock": {**_ll(f, *y.dock_xy), "given": y.dock_given},
        "battery": {"capacity_wh": plan.battery.capacity_wh, "reserve": plan.battery.reserve,
                    "usable_wh": plan.battery.usable_wh},
        "energy_model": asdict(plan.energy),
        "swath_count": plan.swath_count,
        "mission": {"seq_offset": MISSION_SEQ_OFFSET, "end": "land"},
        "route": _waypoints(f, plan.route.waypoints, None),
        "sorties": [{"index": s.index, "plan_file": sortie_file_name(s.index),
                     "route_start": s.route_start, "route_stop": s.route_stop,
                     "waypoints": _waypoints(f, s.waypoints, plan.altitude_m),
                     "length_m": s.length_m, "energy_wh": s.energy_wh, "duration_s": s.duration_s}
                    for s in plan.sorties],
        "totals": {"sorties": len(plan.sorties), "length_m": plan.length_m, "energy_wh": plan.energy_wh,
                   "duration_s": plan.duration_s, "coverage_ratio": plan.coverage_ratio},
        "warnings": list(plan.warnings),
    }


def sortie_file_name(index: int) -> str:
    return f"sortie-{index:02d}.plan"


def write_plan(outdir: str | os.PathLike[str], plan: Plan) -> Path:
    """Write OUTDIR/plan.json atomically (creating OUTDIR). Returns its path."""
    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / PLAN_FILE
    write_json_atomic(path, plan_to_dict(plan))
    return path


# --------------------------------------------------------------------------- reading


def load_schema() -> dict[str, Any]:
    """The plan's JSON Schema (draft 2020-12), as shipped with the package."""
    return json.loads(SCHEMA_RESOURCE.read_text(encoding="utf-8"))


def read_plan(path: str | os.PathLike[str]) -> Plan:
    """Read and validate a plan.json. Raises `PlanFileError` (only) on a bad file."""
    p = Path(path)
    if p.is_dir():
        p = p / PLAN_FILE
    doc = read_json(p, PlanFileError)
    try:
        return plan_from_dict(doc)
    except PlanFileError as exc:
        raise PlanFileError(f"{p}: {exc}") from None


def plan_from_dict(doc: Any) -> Plan:
    """Rebuild a `Plan` from a plan.json document. Raises `PlanFileError`."""
    validate_plan_dict(doc)
    try:
        return _plan_from_dict(doc)
    except (KeyError, IndexError, TypeError, ValueError, AttributeError, shapely.errors.ShapelyError) as exc:
        raise PlanFileError(f"inconsistent plan: {exc}") from None


def validate_plan_dict(doc: Any) -> None:
    """Check `doc` against planner/plan.schema.json. Raises `PlanFileError` naming the first problem.

    The check is always on: `jsonschema` is a dependency of `yardscan[plan]` and the schema is
    package data. (`plan_from_dict` still turns structural errors into PlanFileError on its own.)
    """
    if not isinstance(doc, dict) or doc.get("schema") != SCHEMA_ID:
        found = doc.get("schema") if isinstance(doc, dict) else type(doc).__name__
        raise PlanFileError(f"not a {SCHEMA_ID} plan (schema: {found!r})")
    validator = _validator()
    if validator is None:  # only where a test takes the check away
        return
    import jsonschema

    err = jsonschema.exceptions.best_match(validator.iter_errors(doc))
    if err is not None:
        where = "/".join(str(k) for k in err.absolute_path) or "(top)"
        raise PlanFileError(f"schema violation at {where}: {err.message[:200]}")


@functools.cache
def _validator() -> Any:
    import jsonschema  # on the first read, not at every start of `yard-plan`

    return jsonschema.Draft202012Validator(load_schema())


def _plan_from_dict(d: dict[str, Any]) -> Plan:
    frame = LocalFrame(d["frame_origin"]["lat"], d["frame_origin"]["lon"])
    boundary = geometry_to_local(frame, shape(d["yard"]["boundary"]))
    obstacles = tuple(p for o in d["yard"]["obstacles"] for p in area_parts(geometry_to_local(frame, shape(o))))
    free = boundary.difference(shapely.union_all(obstacles)) if obstacles else boundary
    dx, dy = frame.to_local(d["dock"]["lon"], d["dock"]["lat"])
    yard = Yard(name=d["yard"]["name"], frame=frame, boundary=boundary, obstacles=obstacles, free_area=free,
                dock_xy=(float(dx), float(dy)), dock_given=bool(d["dock"]["given"]))
    cam = d["camera"]
    camera = CameraModel(hfov_deg=cam["hfov_deg"], image_w_px=cam["image_px"][0], image_h_px=cam["image_px"][1],
                         fps=cam["fps"])
    energy_fields = {f.name for f in fields(EnergyModel)}
    energy = EnergyModel(**{k: v for k, v in d["energy_model"].items() if k in energy_fields})

    def wps(items: list[dict[str, Any]]) -> tuple[Waypoint, ...]:
        if not items:
            return ()
        xs, ys = frame.to_local([w["lon"] for w in items], [w["lat"] for w in items])
        return tuple(Waypoint(float(x), float(y), w["kind"], w["swath"], w.get("route_index"))
                     for w, x, y in zip(items, xs, ys))

    route_wps = wps(d["route"])
    route = Route(tuple(Waypoint(w.x_m, w.y_m, w.kind, w.swath, i) for i, w in enumerate(route_wps)))
    sorties = tuple(Sortie(index=s["index"], waypoints=wps(s["waypoints"]), route_start=s["route_start"],
                           route_stop=s["route_stop"], length_m=s["length_m"], energy_wh=s["energy_wh"],
                           duration_s=s["duration_s"]) for s in d["sorties"])
    t = d["tag"]
    return Plan(yard=yard, camera=camera, tag=TagSpec(t["size_m"], t["modules"], t["height_m"]), energy=energy,
                battery=Battery(d["battery"]["capacity_wh"], d["battery"]["reserve"]),
                altitude_m=d["altitude_m"], readable_altitude_m=d["readable_altitude_m"], spacing_m=d["spacing_m"],
                angle_deg=d["angle_deg"], margin_m=d["margin_m"], overlap_m=d["overlap_m"],
                speed_m_s=d["speed_m_s"], corner_s=d["corner_s"], swath_count=d["swath_count"], route=route,
                sorties=sorties, coverage_ratio=d["totals"]["coverage_ratio"], warnings=tuple(d["warnings"]))
