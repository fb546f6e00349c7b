"""Storing one twin: a flight, its sightings and relations, and the yard's new state.

Everything happens in one write transaction with the yard's row locked (`warehouse.db`), so
two drones uploading to one yard at once are applied one after the other, and a server
killed mid-upload leaves either the whole flight or nothing. A twin already stored for the
yard (same canonical SHA-256) is answered with its flight id and changes nothing.
"""

from __future__ import annotations

import json
import logging
import zlib
from dataclasses import dataclass, replace
from typing import Any, Mapping

import numpy as np
import shapely
import sqlalchemy as sa
from sqlalchemy.engine import Connection

from warehouse import rules
from warehouse.db import Database, lock_yard
from warehouse.digest import FlightDigest, best_relations, digest_twin, twin_sha256
from warehouse.state import add_events, event_row, load_products, state_of, upsert, write_products
from warehouse.tables import changes, flight_relations, flights, relations, sightings, twins, verifications
from yardcore.geodesy import LocalFrame

log = logging.getLogger(__name__)

DIRECTION_BEARING = {"UP": 0.0, "UP-RIGHT": 45.0, "RIGHT": 90.0, "DOWN-RIGHT": 135.0, "DOWN": 180.0,
                     "DOWN-LEFT": 225.0, "LEFT": 270.0, "UP-LEFT": 315.0}


@dataclass(frozen=True)
class Stored:
    flight_id: int
    created: bool


def store_twin(db: Database, yard_id: str, twin: Mapping[str, Any], drone: str, now_s: float,
               body: bytes | None = None) -> Stored:
    """Store `twin` (schema-checked already) as a flight of `yard_id` uploaded by `drone`.

    `body` is the JSON as received, kept as the flight's record of the upload (without it the
    twin is serialised again)."""
    sha = twin_sha256(twin)
    with db.write() as conn:
        yard = lock_yard(conn, yard_id)
        existing = conn.execute(sa.select(flights.c.id).where(
            flights.c.yard_id == yard_id, flights.c.twin_sha256 == sha)).scalar()
        if existing is not None:
            return Stored(int(existing), False)
        frame = LocalFrame(yard.origin_lat, yard.origin_lon)
        digest = digest_twin(twin, frame, now_s, sha256=sha)
        if body is None:
            body = json.dumps(twin, separators=(",", ":"), ensure_ascii=False).encode("utf-8")
        flight_id = _insert_flight(conn, yard_id, digest, drone, now_s, body)
        counts = _apply(conn, yard_id, flight_id, digest, frame, now_s)
        conn.execute(flights.update().where(flights.c.id == flight_id).values(**counts))
        add_events(conn, [event_row(yard_id, "flight_stored", now_s, flight_id=flight_id, data={
            "drone": drone, "products": len(digest.sightings), "relations": len(digest.relations), **counts})])
    log.info("yard %r: flight %d from %r stored (%d products, %s)", yard_id, flight_id, drone,
             len(digest.sightings), ", ".join(f"{k} {v}" for k, v in counts.items()))
    return Stored(flight_id, True)


def _insert_flight(conn: Connection, yard_id: str, d: FlightDigest, drone: str, now_s: float, body: bytes) -> int:
    flight_id = conn.execute(flights.insert().values(
        yard_id=yard_id, twin_sha256=d.sha256, drone=drone, received_at=now_s, generated_at=d.generated_at,
        started_at=d.started_at, ended_at=d.ended_at, products=len(d.sightings), relations=len(d.relations),
        frames_processed=d.frames_processed,
        seen_area=json.dumps(d.seen_area) if d.seen_area is not None else None,
        seen_area_m2=d.seen_area_m2).returning(flights.c.id)).scalar_one()
    conn.execute(twins.insert().values(flight_id=flight_id, body_zlib=zlib.compress(body, 1)))
    if d.sightings:
        conn.execute(sightings.insert(), [{
            "flight_id": flight_id, "product_id": r.sighting.product_id, "yard_id": yard_id,
            "seen_at": r.sighting.seen_at, "first_seen_at": r.first_seen_at, "lat": r.lat, "lon": r.lon,
            "x_m": r.sighting.x_m, "y_m": r.sighting.y_m, "sigma_m": r.sighting.sigma_m,
            "trust": r.sighting.trust, "observations": r.observations, "flag": r.sighting.flag,
            "spread_m": r.sighting.spread_m, "first_sortie": r.first_sortie, "first_waypoint": r.first_waypoint,
            "last_sortie": r.last_sortie, "last_waypoint": r.last_waypoint} for r in d.sightings])
    if d.relations:
        conn.execute(flight_relations.insert(), [{
            "flight_id": flight_id, "from_id": r.from_id, "to_id": r.to_id, "frame": r.frame,
            "direction": r.direction, "trust": r.trust, "observations": r.observations} for r in d.relations])
    return int(flight_id)


def _apply(conn: Connection, yard_id: str, flight_id: int, d: FlightDigest, frame: LocalFrame,
           now_s: float) -> dict[str, int]:
    """Merge the flight into the yard's state; record its changes and events. Returns the counts."""
    rows = load_products(conn, yard_id)
    before = {pid: state_of(r) for pid, r in rows.items()}
    after: dict[str, rules.ProductState] = {}
    extra: dict[str, dict[str, Any]] = {}
    change_rows: list[dict[str, Any]] = []
    counts = {"moved": 0, "appeared": 0, "missing": 0, "relations_changed": 0}
    seen_ids = set()
    for row in d.sightings:
        s = replace(row.sighting, flight_id=flight_id)
        seen_ids.add(s.product_id)
        old = before.get(s.product_id)
        out = rules.merge(old, s)
        if s.product_id in d.conflicts and out.applied:
            out = rules.Outcome(_with_reason(out.state, "relation_conflict",
                                             f"flight {flight_id} saw two directions to a neighbour"),
                                out.change, out.distance_m, out.applied)
        after[s.product_id] = out.state
        extra[s.product_id] = _seen_columns(row, flight_id, out.applied)
        if out.change == "appeared" or out.change == "reappeared":
            counts["appeared"] += 1
            change_rows.append(_change(flight_id, "appeared", s.product_id,
                                       {"to": _pos(s.x_m, s.y_m, row.lat, row.lon),
                                        "reappeared": out.change == "reappeared"}))
        if out.change == "moved" or (out.change == "reappeared" and out.state.status == "moved"):
            counts["moved"] += 1
            change_rows.append(_moved(flight_id, old, out, row))
    moved_now = {c["product_id"] for c in change_rows if c["kind"] == "moved"}
    for pid in _missing(before, seen_ids, d):
        after[pid] = rules.missing_state(before[pid], flight_id)
        counts["missing"] += 1
        p = before[pid]
        change_rows.append(_change(flight_id, "missing", pid, {"from": _pos(p.x_m, p.y_m, rows[pid].lat,
                                                                              rows[pid].lon)}))
    changed_rel = _relations(conn, yard_id, flight_id, d, moved_now, after, before)
    counts["relations_changed"] = len(changed_rel)
    change_rows += changed_rel
    write_products(conn, yard_id, rows, after, extra, frame)
    _supersede_verifications(conn, yard_id, flight_id, before, after)
    if change_rows:
        conn.execute(changes.insert(), change_rows)
        add_events(conn, [event_row(yard_id, EVENT_OF_CHANGE[c["kind"]], now_s, product_id=c["product_id"],
                                    flight_id=flight_id, data_json=c["data"]) for c in change_rows])
    return counts


EVENT_OF_CHANGE = {"appeared": "product_appeared", "moved": "product_moved", "missing": "product_missing",
                   "relation_changed": "relation_changed"}


def _with_reason(state: rules.ProductState, reason: str, detail: str) -> rules.ProductState:
    if any(r == reason for r, _ in state.reasons):
        return state
    return replace(state, reasons=state.reasons + ((reason, detail),))


def _seen_columns(row: Any, flight_id: int, applied: bool) -> dict[str, Any]:
    """Columns of the product row that come from the sighting rather than from `rules`: the
    first-seen ones (used only when the product is new) and, for an applied sighting, where
    in the mission it was last seen."""
    out: dict[str, Any] = {"first_seen_at": row.first_seen_at, "first_flight_id": flight_id,
                           "first_sortie": row.first_sortie, "first_waypoint": row.first_waypoint,
                           "sighted": True}
    if applied:
        out.update(last_sortie=row.last_sortie, last_waypoint=row.last_waypoint)
    return out


def _pos(x: float | None, y: float | None, lat: float | None, lon: float | None) -> dict[str, Any]:
    return {"x_m": x, "y_m": y, "lat": lat, "lon": lon}


def _change(flight_id: int, kind: str, product_id: str, data: dict[str, Any]) -> dict[str, Any]:
    return {"flight_id": flight_id, "kind": kind, "product_id": product_id,
            "data": json.dumps(data, separators=(",", ":"))}


def _moved(flight_id: int, old: rules.ProductState | None, out: rules.Outcome, row: Any) -> dict[str, Any]:
    assert old is not None and out.distance_m is not None
    new = out.state
    bearing = rules.bearing_deg(old.x_m, old.y_m, new.x_m, new.y_m)
    return _change(flight_id, "moved", new.product_id, {
        "from": {"x_m": old.x_m, "y_m": old.y_m}, "to": _pos(new.x_m, new.y_m, row.lat, row.lon),
        "distance_m": round(out.distance_m, 3), "bearing_deg": bearing, "direction": rules.compass(bearing),
        "threshold_m": round(rules.moved_threshold_m(old.sigma_m, row.sighting.sigma_m), 3)})


def _missing(before: Mapping[str, rules.ProductState], seen: set[str], d: FlightDigest) -> list[str]:
    """Known products this flight looked at and did not see (see `warehouse.rules`)."""
    if d.seen_area_local is None:
        return []
    inner = d.seen_area_local.buffer(-rules.MISSING_MARGIN_M)
    if inner.is_empty:
        return []
    cands = [p for pid, p in before.items() if pid not in seen and rules.can_go_missing(p, d.started_at)]
    if not cands:
        return []
    xs = np.array([p.x_m for p in cands], dtype=float)
    ys = np.array([p.y_m for p in cands], dtype=float)
    inside = shapely.contains_xy(inner, xs, ys)
    return sorted(p.product_id for p, hit in zip(cands, inside) if hit)


def _relations(conn: Connection, yard_id: str, flight_id: int, d: FlightDigest, moved: set[str],
               after: dict[str, rules.ProductState], before: Mapping[str, rules.ProductState]) -> list[dict[str, Any]]:
    """Replace the yard's relations by this flight's for every pair it saw; report changed directions.

    A north-up direction that turned by 90° or more while neither product moved contradicts
    the earlier flight: both products are queued (``relation_conflict``).
    """
    best = best_relations(d.relations)
    if not best:
        return []
    current = {(r.from_id, r.to_id, r.frame): r for r in conn.execute(
        sa.select(relations).where(relations.c.yard_id == yard_id,
                                   relations.c.from_id.in_({k[0] for k in best})))}
    out = []
    for key, r in best.items():
        old = current.get(key)
        if old is None or old.direction == r.direction or r.frame != "north-up":
            continue
        data = {"to": r.to_id, "frame": r.frame, "old_direction": old.direction, "new_direction": r.direction,
                "old_flight_id": old.flight_id}
        out.append(_change(flight_id, "relation_changed", r.from_id, data))
        turned = _turn_deg(old.direction, r.direction)
        if r.from_id not in moved and r.to_id not in moved and turned >= 90.0:
            for pid in (r.from_id, r.to_id):
                state = after.get(pid) or before.get(pid)
                if state is not None:
                    after[pid] = _with_reason(state, "relation_conflict",
                                              f"{r.from_id} → {r.to_id} was {old.direction}, now {r.direction}")
    upsert(conn, relations, [{"yard_id": yard_id, "from_id": r.from_id, "to_id": r.to_id, "frame": r.frame,
                               "direction": r.direction, "trust": r.trust, "observations": r.observations,
                               "flight_id": flight_id} for r in best.values()],
           keys=("yard_id", "from_id", "to_id", "frame"))
    return out


def _turn_deg(a: str, b: str) -> float:
    if a not in DIRECTION_BEARING or b not in DIRECTION_BEARING:
        return 180.0  # SAME against a direction: as far apart as two readings can be
    diff = abs(DIRECTION_BEARING[a] - DIRECTION_BEARING[b]) % 360.0
    return min(diff, 360.0 - diff)


def _supersede_verifications(conn: Connection, yard_id: str, flight_id: int,
                             before: Mapping[str, rules.ProductState],
                             after: Mapping[str, rules.ProductState]) -> None:
    """A person's verdict holds until a flight contradicts it: mark those verdicts superseded."""
    gone = [pid for pid, new in after.items()
            if pid in before and before[pid].status in ("verified", "missing") and new.reasons]
    if gone:
        conn.execute(verifications.update().where(
            verifications.c.yard_id == yard_id, verifications.c.product_id.in_(gone),
            verifications.c.superseded_by_flight_id.is_(None)).values(superseded_by_flight_id=flight_id))
