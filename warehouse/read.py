"""Reading the warehouse: every answer the API and the pages give, as plain JSON-ready dicts.

Lists are pages: ``Page(items, next_cursor)``; a cursor is an opaque URL-safe string that
encodes the sort key of the last item (keyset pagination, so a page costs the same at the
end of a 10,000-product yard as at its start, and rows inserted meanwhile are not skipped).
"""

from __future__ import annotations

import base64
import binascii
import datetime as dt
import hashlib
import json
import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import sqlalchemy as sa
from sqlalchemy.engine import Connection

from warehouse.errors import BadInput, NotFound
from warehouse.tables import (
    changes,
    events,
    flight_relations,
    flights,
    products,
    relations,
    sightings,
    verifications,
    yards,
)

DEFAULT_LIMIT = 50
MAX_LIMIT = 1000
STATUS_FILTERS = ("new", "ok", "moved", "missing", "verified", "rejected", "verify")
CHANGE_KINDS = ("moved", "appeared", "missing", "relation_changed")


@dataclass(frozen=True)
class Page:
    items: list[dict[str, Any]]
    next_cursor: str | None

    def as_json(self) -> dict[str, Any]:
        return {"items": self.items, "next_cursor": self.next_cursor}


def iso(t_s: float | None) -> str | None:
    if t_s is None:
        return None
    return dt.datetime.fromtimestamp(t_s, dt.timezone.utc).isoformat(timespec="milliseconds").replace("+00:00", "Z")


def encode_cursor(key: Sequence[Any]) -> str:
    return base64.urlsafe_b64encode(json.dumps(list(key), separators=(",", ":")).encode()).decode().rstrip("=")


def decode_cursor(cursor: str | None, arity: int) -> list[Any] | None:
    if cursor is None or cursor == "":
        return None
    try:
        key = json.loads(base64.urlsafe_b64decode(cursor + "=" * (-len(cursor) % 4)))
    except (binascii.Error, ValueError, UnicodeDecodeError):
        raise BadInput("cursor is not one this server gave out") from None
    if not isinstance(key, list) or len(key) != arity:
        raise BadInput("cursor is not one this server gave out")
    return key


def check_limit(limit: int | None) -> int:
    if limit is None:
        return DEFAULT_LIMIT
    if not 1 <= limit <= MAX_LIMIT:
        raise BadInput(f"limit must lie in [1, {MAX_LIMIT}]")
    return limit


def _page(rows: list[Any], limit: int, item: Any, key: Any) -> Page:
    more = len(rows) > limit
    rows = rows[:limit]
    return Page([item(r) for r in rows], encode_cursor(key(rows[-1])) if more and rows else None)


# ---------------------------------------------------------------- yards

def _yard_row(conn: Connection, yard_id: str) -> Any:
    row = conn.execute(sa.select(yards).where(yards.c.id == yard_id)).first()
    if row is None:
        raise NotFound("unknown yard")
    return row


def _status_counts(conn: Connection, yard_id: str) -> dict[str, int]:
    counts = {s: 0 for s in STATUS_FILTERS}
    for status, n in conn.execute(sa.select(products.c.status, sa.func.count()).where(
            products.c.yard_id == yard_id).group_by(products.c.status)):
        counts[status] = int(n)
    counts["verify"] = int(conn.execute(sa.select(sa.func.count()).where(
        products.c.yard_id == yard_id, products.c.verify.is_(True))).scalar_one())
    counts["total"] = sum(counts[s] for s in STATUS_FILTERS if s != "verify")
    return counts


def _last_flight(conn: Connection, yard_id: str) -> dict[str, Any] | None:
    row = conn.execute(sa.select(flights).where(flights.c.yard_id == yard_id)
                       .order_by(flights.c.ended_at.desc(), flights.c.id.desc()).limit(1)).first()
    return flight_item(row) if row is not None else None


def yard_summary(conn: Connection, row: Any) -> dict[str, Any]:
    counts = _status_counts(conn, row.id)
    return {"id": row.id, "name": row.name, "created_at": iso(row.created_at),
            "dock": {"lat": row.dock_lat, "lon": row.dock_lon},
            "origin": {"lat": row.origin_lat, "lon": row.origin_lon},
            "products": counts["total"], "open_verifications": counts["verify"],
            "last_flight": _last_flight(conn, row.id)}


def list_yards(conn: Connection, limit: int | None = None, cursor: str | None = None) -> Page:
    limit = check_limit(limit)
    q = sa.select(yards).order_by(yards.c.id).limit(limit + 1)
    key = decode_cursor(cursor, 1)
    if key is not None:
        q = q.where(yards.c.id > key[0])
    return _page(list(conn.execute(q)), limit, lambda r: yard_summary(conn, r), lambda r: [r.id])


def get_yard(conn: Connection, yard_id: str) -> dict[str, Any]:
    row = _yard_row(conn, yard_id)
    out = yard_summary(conn, row)
    out["outline"] = json.loads(row.geojson)
    out["counts"] = _status_counts(conn, yard_id)
    return out


# ---------------------------------------------------------------- products

def product_item(r: Any) -> dict[str, Any]:
    return {
        "id": r.product_id, "status": r.status, "verify": bool(r.verify),
        "reasons": json.loads(r.reasons), "trust": r.trust,
        "lat": r.lat, "lon": r.lon, "x_m": r.x_m, "y_m": r.y_m, "sigma_m": r.sigma_m,
        "first_seen": {"at": iso(r.first_seen_at), "flight_id": r.first_flight_id, "sortie": r.first_sortie,
                       "waypoint": r.first_waypoint},
        "last_seen": {"at": iso(r.last_seen_at), "flight_id": r.last_flight_id, "sortie": r.last_sortie,
                      "waypoint": r.last_waypoint},
        "flights_seen": r.flights_seen, "agreeing_flights": r.agreeing_flights, "version": r.version,
    }


def _product_filters(q: Any, status: str | None, min_trust: float | None, max_trust: float | None,
                     text: str | None) -> Any:
    if status:
        wanted = [s for s in status.split(",") if s]
        bad = [s for s in wanted if s not in STATUS_FILTERS]
        if bad:
            raise BadInput(f"status must be one of {', '.join(STATUS_FILTERS)}")
        conds = [products.c.status.in_([s for s in wanted if s != "verify"])]
        if "verify" in wanted:
            conds.append(products.c.verify.is_(True))
        q = q.where(sa.or_(*conds))
    for name, v in (("min_trust", min_trust), ("max_trust", max_trust)):
        if v is not None and not (math.isfinite(v) and 0.0 <= v <= 5.0):
            raise BadInput(f"{name} must lie in [0, 5]")
    if min_trust is not None:
        q = q.where(products.c.trust >= min_trust)
    if max_trust is not None:
        q = q.where(products.c.trust <= max_trust)
    if text:
        q = q.where(products.c.product_id.contains(text, autoescape=True))
    return q


def list_products(conn: Connection, yard_id: str, *, status: str | None = None, min_trust: float | None = None,
                  max_trust: float | None = None, q: str | None = None, limit: int | None = None,
                  cursor: str | None = None) -> Page:
    _yard_row(conn, yard_id)
    limit = check_limit(limit)
    query = _product_filters(sa.select(products).where(products.c.yard_id == yard_id), status, min_trust,
                             max_trust, q)
    key = decode_cursor(cursor, 1)
    if key is not None:
        query = query.where(products.c.product_id > str(key[0]))
    rows = list(conn.execute(query.order_by(products.c.product_id).limit(limit + 1)))
    return _page(rows, limit, product_item, lambda r: [r.product_id])


def all_products(conn: Connection, yard_id: str, *, status: str | None = None, min_trust: float | None = None,
                 max_trust: float | None = None, q: str | None = None) -> list[dict[str, Any]]:
    """Every product matching the filters (exports and the map), ordered by id."""
    _yard_row(conn, yard_id)
    query = _product_filters(sa.select(products).where(products.c.yard_id == yard_id), status, min_trust,
                             max_trust, q)
    return [product_item(r) for r in conn.execute(query.order_by(products.c.product_id))]


def _product_row(conn: Connection, yard_id: str, product_id: str) -> Any:
    row = conn.execute(sa.select(products).where(products.c.yard_id == yard_id,
                                                 products.c.product_id == product_id)).first()
    if row is None:
        _yard_row(conn, yard_id)
        raise NotFound("unknown product")
    return row


def etag(yard_id: str, product_id: str, version: int) -> str:
    """The product's ETag: its version, bound to the product so no other one's tag matches."""
    digest = hashlib.sha256(f"{yard_id}\x00{product_id}".encode("utf-8")).hexdigest()[:10]
    return f'"{version}-{digest}"'


def get_product(conn: Connection, yard_id: str, product_id: str) -> dict[str, Any]:
    """The product, its history per flight, its relations and its verifications."""
    row = _product_row(conn, yard_id, product_id)
    out = product_item(row)
    hist = conn.execute(
        sa.select(sightings, flights.c.drone, flights.c.ended_at)
        .join(flights, flights.c.id == sightings.c.flight_id)
        .where(sightings.c.yard_id == yard_id, sightings.c.product_id == product_id)
        .order_by(sightings.c.seen_at, sightings.c.flight_id))
    out["history"] = [{
        "flight_id": h.flight_id, "drone": h.drone, "seen_at": iso(h.seen_at), "lat": h.lat, "lon": h.lon,
        "x_m": h.x_m, "y_m": h.y_m, "sigma_m": h.sigma_m, "trust": h.trust, "observations": h.observations,
        "flag": h.flag, "sortie": h.last_sortie, "waypoint": h.last_waypoint} for h in hist]
    out["relations"] = product_relations(conn, yard_id, product_id)
    out["verifications"] = [{
        "id": v.id, "action": v.action, "note": v.note, "lat": v.lat, "lon": v.lon, "by": v.by, "at": iso(v.at),
        "holds": v.superseded_by_flight_id is None, "superseded_by_flight_id": v.superseded_by_flight_id}
        for v in conn.execute(sa.select(verifications).where(
            verifications.c.yard_id == yard_id, verifications.c.product_id == product_id)
            .order_by(verifications.c.id))]
    out["etag"] = etag(yard_id, product_id, row.version)
    return out


def product_relations(conn: Connection, yard_id: str, product_id: str) -> list[dict[str, Any]]:
    """The yard's current relations from and to the product.

    Two queries, one per index: SQLite without statistics answers ``from_id = ? OR to_id = ?``
    by scanning the whole yard's relations (27 ms at 160,000 of them; 0.7 ms this way)."""
    rows = [*conn.execute(sa.select(relations).where(relations.c.yard_id == yard_id,
                                                     relations.c.from_id == product_id)),
            *conn.execute(sa.select(relations).where(relations.c.yard_id == yard_id,
                                                     relations.c.to_id == product_id,
                                                     relations.c.from_id != product_id))]
    rows.sort(key=lambda r: (r.from_id, r.to_id, r.frame))
    return [relation_item(r) for r in rows]


def relation_item(r: Any) -> dict[str, Any]:
    return {"from": r.from_id, "to": r.to_id, "direction": r.direction, "frame": r.frame, "trust": r.trust,
            "observations": r.observations, "flight_id": r.flight_id}


def yard_relations(conn: Connection, yard_id: str) -> list[dict[str, Any]]:
    """Every current relation of the yard (the trust graph drawn on the map)."""
    return [relation_item(r) for r in conn.execute(
        sa.select(relations).where(relations.c.yard_id == yard_id)
        .order_by(relations.c.from_id, relations.c.to_id, relations.c.frame))]


# ---------------------------------------------------------------- flights and changes

def flight_item(r: Any) -> dict[str, Any]:
    return {"id": r.id, "yard_id": r.yard_id, "drone": r.drone, "received_at": iso(r.received_at),
            "generated_at": r.generated_at, "started_at": iso(r.started_at), "ended_at": iso(r.ended_at),
            "products": r.products, "relations": r.relations, "frames_processed": r.frames_processed,
            "seen_area_m2": r.seen_area_m2,
            "changes": {"moved": r.moved, "appeared": r.appeared, "missing": r.missing,
                        "relations_changed": r.relations_changed}}


def list_flights(conn: Connection, yard_id: str, limit: int | None = None, cursor: str | None = None) -> Page:
    """Newest first."""
    _yard_row(conn, yard_id)
    limit = check_limit(limit)
    q = sa.select(flights).where(flights.c.yard_id == yard_id)
    key = decode_cursor(cursor, 1)
    if key is not None:
        q = q.where(flights.c.id < int(key[0]))
    rows = list(conn.execute(q.order_by(flights.c.id.desc()).limit(limit + 1)))
    return _page(rows, limit, flight_item, lambda r: [r.id])


def _flight_row(conn: Connection, yard_id: str, flight_id: int) -> Any:
    row = conn.execute(sa.select(flights).where(flights.c.yard_id == yard_id, flights.c.id == flight_id)).first()
    if row is None:
        _yard_row(conn, yard_id)
        raise NotFound("unknown flight")
    return row


def get_flight(conn: Connection, yard_id: str, flight_id: int) -> dict[str, Any]:
    row = _flight_row(conn, yard_id, flight_id)
    out = flight_item(row)
    out["seen_area"] = json.loads(row.seen_area) if row.seen_area else None
    return out


def flight_changes(conn: Connection, yard_id: str, flight_id: int, *, kind: str | None = None,
                   limit: int | None = None, cursor: str | None = None) -> Page:
    """What the flight changed against the yard's state before it (see docs/warehouse.md)."""
    _flight_row(conn, yard_id, flight_id)
    limit = check_limit(limit)
    q = sa.select(changes).where(changes.c.flight_id == flight_id)
    if kind:
        if kind not in CHANGE_KINDS:
            raise BadInput(f"kind must be one of {', '.join(CHANGE_KINDS)}")
        q = q.where(changes.c.kind == kind)
    key = decode_cursor(cursor, 1)
    if key is not None:
        q = q.where(changes.c.id > int(key[0]))
    rows = list(conn.execute(q.order_by(changes.c.id).limit(limit + 1)))
    return _page(rows, limit, lambda r: {"kind": r.kind, "product_id": r.product_id, **json.loads(r.data)},
                 lambda r: [r.id])


def flight_sightings(conn: Connection, flight_id: int) -> list[dict[str, Any]]:
    return [{"product_id": s.product_id, "x_m": s.x_m, "y_m": s.y_m, "trust": s.trust, "flag": s.flag}
            for s in conn.execute(sa.select(sightings).where(sightings.c.flight_id == flight_id)
                                  .order_by(sightings.c.product_id))]


def flight_relation_count(conn: Connection, flight_id: int) -> int:
    return int(conn.execute(sa.select(sa.func.count()).where(flight_relations.c.flight_id == flight_id)).scalar_one())


# ---------------------------------------------------------------- the verification queue

REASON_PRIORITY = {"missing": 0, "two_places": 1, "moved": 2, "relation_conflict": 3, "low_trust": 4}


def verification_queue(conn: Connection, yard_id: str, *, near_xy: tuple[float, float] | None = None,
                       limit: int | None = None, cursor: str | None = None) -> Page:
    """What a person must check, each with its reasons.

    Ordered by distance from `near_xy` (yard metres) when given, else by the most urgent
    reason (missing, two places, moved, contradicted relation, low trust), then by id.
    """
    _yard_row(conn, yard_id)
    limit = check_limit(limit)
    rows = list(conn.execute(sa.select(products).where(products.c.yard_id == yard_id, products.c.verify.is_(True))))
    items = [product_item(r) for r in rows]
    for it in items:
        it["distance_m"] = (round(math.hypot(it["x_m"] - near_xy[0], it["y_m"] - near_xy[1]), 2)
                            if near_xy is not None and it["x_m"] is not None else None)
        it["priority"] = min((REASON_PRIORITY.get(r["reason"], 9) for r in it["reasons"]), default=9)

    def sort_key(it: Mapping[str, Any]) -> list[Any]:
        if near_xy is not None:
            d = it["distance_m"]
            return [1 if d is None else 0, d if d is not None else 0.0, it["id"]]
        return [it["priority"], 0.0, it["id"]]

    items.sort(key=sort_key)
    key = decode_cursor(cursor, 3)
    if key is not None:
        items = [it for it in items if sort_key(it) > key]
    more = len(items) > limit
    items = items[:limit]
    return Page(items, encode_cursor(sort_key(items[-1])) if more and items else None)


# ---------------------------------------------------------------- events

def list_events(conn: Connection, yard_id: str, *, after: int = 0, limit: int | None = None) -> Page:
    """The yard's append-only change log after event id `after`, oldest first."""
    _yard_row(conn, yard_id)
    limit = check_limit(limit)
    rows = list(conn.execute(sa.select(events).where(events.c.yard_id == yard_id, events.c.id > after)
                             .order_by(events.c.id).limit(limit + 1)))
    more = len(rows) > limit
    rows = rows[:limit]
    return Page([{"id": e.id, "kind": e.kind, "yard_id": e.yard_id, "product_id": e.product_id,
                  "flight_id": e.flight_id, "at": iso(e.at), "data": json.loads(e.data)} for e in rows],
                str(rows[-1].id) if more else None)


def last_event_id(conn: Connection, yard_id: str) -> int:
    return int(conn.execute(sa.select(sa.func.coalesce(sa.func.max(events.c.id), 0))
                            .where(events.c.yard_id == yard_id)).scalar_one())
