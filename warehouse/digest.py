"""A twin, read as one flight over a yard: sightings in the yard's frame, relations, seen area.

Pure: no database, no clock (the receive time is passed in). `digest_twin` expects a twin that
already passed the schema check (`scanner.twin_io.validate_twin`).
"""

from __future__ import annotations

import datetime as dt
import hashlib
import json
import math
from collections import defaultdict
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np
import shapely
from shapely.geometry import mapping, shape

from planner.frame import geometry_to_local
from warehouse.errors import BadTwinBody
from warehouse.rules import Sighting
from yardcore.geodesy import LocalFrame

UNIX_MIN_S = 946_684_800.0  # 2000-01-01: a t_s below this is a clip-relative time, not a date
CONFLICT_MIN_OBSERVATIONS = 2
CONFLICT_MIN_SHARE = 0.25


@dataclass(frozen=True)
class SightingRow:
    """A `Sighting` plus what the history keeps of it."""

    sighting: Sighting
    lat: float | None
    lon: float | None
    first_seen_at: float
    observations: int
    first_sortie: int | None
    first_waypoint: int | None
    last_sortie: int | None
    last_waypoint: int | None


@dataclass(frozen=True)
class RelationRow:
    from_id: str
    to_id: str
    frame: str
    direction: str
    trust: float
    observations: int


@dataclass(frozen=True)
class FlightDigest:
    sha256: str
    generated_at: str | None
    started_at: float
    ended_at: float
    frames_processed: int
    sightings: tuple[SightingRow, ...]
    relations: tuple[RelationRow, ...]
    conflicts: frozenset[str]  # products with a relation contradicted inside this flight
    seen_area: dict[str, Any] | None  # GeoJSON geometry, WGS84
    seen_area_local: shapely.Geometry | None
    seen_area_m2: float | None


def twin_sha256(twin: Mapping[str, Any]) -> str:
    """The identity of a twin: SHA-256 of its canonical JSON (key order and spacing ignored)."""
    text = json.dumps(twin, sort_keys=True, separators=(",", ":"), ensure_ascii=False, allow_nan=False)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def parse_iso_s(text: Any) -> float | None:
    if not isinstance(text, str):
        return None
    try:
        t = dt.datetime.fromisoformat(text.replace("Z", "+00:00"))
    except ValueError:
        return None
    if t.tzinfo is None:
        t = t.replace(tzinfo=dt.timezone.utc)
    return t.timestamp()


def _time(seen: Mapping[str, Any] | None, fallback_s: float) -> float:
    t = (seen or {}).get("t_s")
    return float(t) if isinstance(t, (int, float)) and math.isfinite(t) and t >= UNIX_MIN_S else fallback_s


def digest_twin(twin: Mapping[str, Any], frame: LocalFrame, received_at: float,
                sha256: str | None = None) -> FlightDigest:
    """The flight `twin` describes, in the yard's `frame`. BadTwinBody for an unusable area.
    `sha256` is `twin_sha256(twin)` when the caller has it already (it costs ~40 ms per MB)."""
    generated_s = parse_iso_s(twin.get("generated_at"))
    fallback_s = generated_s if generated_s is not None and generated_s <= received_at + 86400 else received_at
    products = list(twin["products"])
    lats = np.array([_num((p.get("position") or {}).get("lat")) for p in products], dtype=float)
    lons = np.array([_num((p.get("position") or {}).get("lon")) for p in products], dtype=float)
    xs, ys = frame.to_local(lons, lats) if products else (np.array([]), np.array([]))
    rows = []
    for i, p in enumerate(products):
        pos = p.get("position") or {}
        placed = math.isfinite(lats[i]) and math.isfinite(lons[i])
        sigma = pos.get("geo_sigma_m") if pos.get("geo_sigma_m") is not None else pos.get("sigma_m")
        first, last = p.get("first_seen") or {}, p.get("last_seen") or {}
        seen_at = _time(last, fallback_s)
        rows.append(SightingRow(
            sighting=Sighting(product_id=p["id"], flight_id=0, seen_at=seen_at,
                              x_m=round(float(xs[i]), 4) if placed else None,
                              y_m=round(float(ys[i]), 4) if placed else None,
                              sigma_m=None if sigma is None else float(sigma), trust=float(p["trust"]),
                              flag=p["flag"], spread_m=_num((p.get("geo") or {}).get("spread_m"), None)),
            lat=float(lats[i]) if placed else None, lon=float(lons[i]) if placed else None,
            first_seen_at=min(_time(first, seen_at), seen_at), observations=int(p["observations"]),
            first_sortie=first.get("sortie"), first_waypoint=first.get("waypoint"),
            last_sortie=last.get("sortie"), last_waypoint=last.get("waypoint")))
    times = [r.sighting.seen_at for r in rows] + [r.first_seen_at for r in rows]
    relations, conflicts = _relations(twin["relations"])
    area, area_local, area_m2 = _seen_area(twin.get("seen_area"), frame)
    src = twin.get("source") or {}
    return FlightDigest(
        sha256=sha256 or twin_sha256(twin), generated_at=twin.get("generated_at"),
        started_at=min(times) if times else fallback_s, ended_at=max(times) if times else fallback_s,
        frames_processed=int(src.get("frames_processed") or 0), sightings=tuple(rows),
        relations=relations, conflicts=conflicts, seen_area=area, seen_area_local=area_local,
        seen_area_m2=area_m2)


def _num(v: Any, default: float | None = math.nan) -> Any:
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else default


def _relations(records: list[Mapping[str, Any]]) -> tuple[tuple[RelationRow, ...], frozenset[str]]:
    """One row per (from, to, frame, direction), and the products of contradicted pairs.

    A pair is contradicted when its second direction was confirmed at least
    CONFLICT_MIN_OBSERVATIONS times and by at least CONFLICT_MIN_SHARE of the first's count.
    """
    rows = []
    by_pair: dict[tuple[str, str, str], list[int]] = defaultdict(list)
    for r in records:
        row = RelationRow(r["from"], r["to"], r["frame"], r["direction"], float(r["trust"]), int(r["observations"]))
        rows.append(row)
        by_pair[(row.from_id, row.to_id, row.frame)].append(row.observations)
    conflicts: set[str] = set()
    for (a, b, _), counts in by_pair.items():
        if len(counts) < 2:
            continue
        top, second = sorted(counts, reverse=True)[:2]
        if second >= CONFLICT_MIN_OBSERVATIONS and second >= CONFLICT_MIN_SHARE * top:
            conflicts.update((a, b))
    return tuple(rows), frozenset(conflicts)


def best_relations(rows: tuple[RelationRow, ...]) -> dict[tuple[str, str, str], RelationRow]:
    """Per (from, to, frame), the direction this flight confirmed most (then the most trusted)."""
    best: dict[tuple[str, str, str], RelationRow] = {}
    for r in rows:
        key = (r.from_id, r.to_id, r.frame)
        cur = best.get(key)
        if cur is None or (r.observations, r.trust) > (cur.observations, cur.trust):
            best[key] = r
    return best


def _seen_area(geom: Any, frame: LocalFrame) -> tuple[dict[str, Any] | None, shapely.Geometry | None, float | None]:
    if geom is None:
        return None, None, None
    try:
        area_ll = shape(geom)
        local = shapely.make_valid(geometry_to_local(frame, area_ll))
    except (shapely.errors.ShapelyError, ValueError, TypeError, KeyError, AttributeError) as exc:
        raise BadTwinBody(f"seen_area is not a usable polygon: {exc}", path="/seen_area") from None
    if local.is_empty:
        return None, None, None
    return mapping(area_ll), local, round(float(local.area), 2)
