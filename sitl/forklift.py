"""A forklift's day: a twin as the next flight would see it after stacks were moved or taken away.

The warehouse needs a second flight to have anything to compare; flying the demo again takes
minutes and places the same products. `next_day` takes a real twin and makes the one a flight
`days` later would upload: `moved` products shifted `distance_m` north, `removed` ones gone
(with their relations), every sighting time and the write time shifted. Pure; the products
are chosen by a seeded generator, so the same arguments give the same twin.
"""

from __future__ import annotations

import copy
import datetime as dt
import random
from typing import Any, Mapping

from sitl.errors import ScenarioError
from yardcore.geodesy import offset_to_latlon


def next_day(twin: Mapping[str, Any], *, moved: int = 2, removed: int = 1, distance_m: float = 4.0,
             days: float = 1.0, seed: int = 0) -> dict[str, Any]:
    """The twin of a flight `days` later over the same yard (see the module docstring)."""
    placed = [p["id"] for p in twin["products"] if (p.get("position") or {}).get("lat") is not None]
    if moved + removed > len(placed):
        raise ScenarioError(f"the twin has {len(placed)} placed products; cannot move {moved} and remove {removed}")
    out = copy.deepcopy(dict(twin))
    chosen = random.Random(seed).sample(sorted(placed), moved + removed)
    shift, gone = set(chosen[:moved]), set(chosen[moved:])
    dt_s = days * 86400.0
    products = []
    for p in out["products"]:
        if p["id"] in gone:
            continue
        if p["id"] in shift:
            pos = p["position"]
            pos["lat"], pos["lon"] = offset_to_latlon(pos["lat"], pos["lon"], 0.0, distance_m)
            if p.get("geo"):
                p["geo"]["lat"], p["geo"]["lon"] = offset_to_latlon(p["geo"]["lat"], p["geo"]["lon"], 0.0, distance_m)
        for key in ("first_seen", "last_seen"):  # new dicts: a twin built in memory may share them
            if isinstance(p[key].get("t_s"), (int, float)):
                p[key] = {**p[key], "t_s": p[key]["t_s"] + dt_s}
        products.append(p)
    out["products"] = products
    out["relations"] = [r for r in out["relations"] if r["from"] not in gone and r["to"] not in gone]
    written = dt.datetime.fromisoformat(out["generated_at"].replace("Z", "+00:00")) + dt.timedelta(seconds=dt_s)
    out["generated_at"] = written.astimezone(dt.timezone.utc).isoformat().replace("+00:00", "Z")
    out["forklift"] = {"moved": sorted(shift), "removed": sorted(gone), "distance_m": distance_m, "days": days}
    return out
