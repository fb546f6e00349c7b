"""The yard's current state in the database: product rows ↔ `rules.ProductState`, upserts, events.

Called inside a write transaction (`Database.write`) by `warehouse.ingest` and
`warehouse.verify`; nothing here commits.
"""

from __future__ import annotations

import json
from typing import Any, Mapping, Sequence

import sqlalchemy as sa
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.engine import Connection

from warehouse import rules
from warehouse.tables import events, products
from yardcore.geodesy import LocalFrame

_JSON = {"separators": (",", ":"), "ensure_ascii": False, "allow_nan": False}


def dumps(obj: Any) -> str:
    return json.dumps(obj, **_JSON)


def load_products(conn: Connection, yard_id: str, ids: Sequence[str] | None = None) -> dict[str, sa.Row[Any]]:
    """The yard's product rows by id (all of them, or those in `ids`)."""
    q = sa.select(products).where(products.c.yard_id == yard_id)
    if ids is not None:
        q = q.where(products.c.product_id.in_(list(ids)))
    return {r.product_id: r for r in conn.execute(q)}


def state_of(row: Any) -> rules.ProductState:
    return rules.ProductState(
        product_id=row.product_id, status=row.status, x_m=row.x_m, y_m=row.y_m, sigma_m=row.sigma_m,
        trust=row.trust, last_seen_at=row.last_seen_at, last_flight_id=row.last_flight_id,
        agreeing_flights=row.agreeing_flights,
        reasons=tuple((r["reason"], r["detail"]) for r in json.loads(row.reasons)))


def reasons_json(state: rules.ProductState) -> str:
    return dumps([{"reason": r, "detail": d} for r, d in state.reasons])


def write_products(conn: Connection, yard_id: str, rows: Mapping[str, Any],
                   after: Mapping[str, rules.ProductState], extra: Mapping[str, Mapping[str, Any]],
                   frame: LocalFrame) -> None:
    """Write every state in `after` that differs from its row in `rows` (or is new).

    `extra` gives per product the columns that come from the sighting (first/last seen in the
    mission); ``sighted`` in it counts the flight in ``flights_seen``.
    """
    out = []
    ids = [pid for pid in after]
    xs = [after[pid].x_m if after[pid].placed else float("nan") for pid in ids]
    ys = [after[pid].y_m if after[pid].placed else float("nan") for pid in ids]
    lons, lats = frame.to_wgs84(xs, ys) if ids else ([], [])
    for i, pid in enumerate(ids):
        s = after[pid]
        old = rows.get(pid)
        ex = extra.get(pid, {})
        placed = s.placed
        row = {
            "yard_id": yard_id, "product_id": pid, "status": s.status, "verify": bool(s.reasons),
            "reasons": reasons_json(s), "x_m": s.x_m, "y_m": s.y_m, "sigma_m": s.sigma_m,
            "lat": round(float(lats[i]), 9) if placed else None, "lon": round(float(lons[i]), 9) if placed else None,
            "trust": s.trust, "agreeing_flights": s.agreeing_flights,
            "last_seen_at": s.last_seen_at, "last_flight_id": s.last_flight_id,
        }
        if old is None:
            row.update(first_seen_at=ex["first_seen_at"], first_flight_id=ex["first_flight_id"],
                       first_sortie=ex.get("first_sortie"), first_waypoint=ex.get("first_waypoint"),
                       last_sortie=ex.get("last_sortie"), last_waypoint=ex.get("last_waypoint"),
                       flights_seen=1, version=1)
        else:
            if not ex and _same(old, row):
                continue
            row.update(first_seen_at=old.first_seen_at, first_flight_id=old.first_flight_id,
                       first_sortie=old.first_sortie, first_waypoint=old.first_waypoint,
                       last_sortie=ex.get("last_sortie", old.last_sortie),
                       last_waypoint=ex.get("last_waypoint", old.last_waypoint),
                       flights_seen=old.flights_seen + (1 if ex.get("sighted") else 0), version=old.version + 1)
        out.append(row)
    upsert(conn, products, out, keys=("yard_id", "product_id"))


_COMPARED = ("status", "reasons", "x_m", "y_m", "sigma_m", "trust", "agreeing_flights", "last_seen_at",
             "last_flight_id")


def _same(old: Any, row: Mapping[str, Any]) -> bool:
    return all(getattr(old, k) == row[k] for k in _COMPARED)


def upsert(conn: Connection, table: sa.Table, rows: Sequence[Mapping[str, Any]], keys: Sequence[str]) -> None:
    """Insert `rows`, replacing the non-key columns of rows whose `keys` already exist."""
    if not rows:
        return
    insert = sqlite.insert if conn.dialect.name == "sqlite" else postgresql.insert
    stmt = insert(table)
    cols = [k for k in rows[0] if k not in keys]
    conn.execute(stmt.on_conflict_do_update(index_elements=list(keys),
                                            set_={c: stmt.excluded[c] for c in cols}), list(rows))


def event_row(yard_id: str, kind: str, at_s: float, *, product_id: str | None = None,
              flight_id: int | None = None, data: Mapping[str, Any] | None = None,
              data_json: str | None = None) -> dict[str, Any]:
    return {"yard_id": yard_id, "kind": kind, "product_id": product_id, "flight_id": flight_id, "at": at_s,
            "data": data_json if data_json is not None else dumps(dict(data or {}))}


def add_events(conn: Connection, rows: Sequence[Mapping[str, Any]]) -> None:
    """Append to the yard's event log (ids grow in commit order per yard: writers hold its lock)."""
    if rows:
        conn.execute(events.insert(), list(rows))
