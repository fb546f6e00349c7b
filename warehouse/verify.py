"""A person's verification of one product: confirm, correct the position, mark missing, reject."""

from __future__ import annotations

import math
from typing import Any

from sqlalchemy.engine import Connection

from warehouse import rules
from warehouse.db import Database, lock_yard
from warehouse.errors import BadInput, NotFound, PreconditionFailed, PreconditionRequired
from warehouse.read import etag, get_product
from warehouse.state import add_events, event_row, load_products, state_of, write_products
from warehouse.tables import verifications
from yardcore.geodesy import LocalFrame

MAX_NOTE_CHARS = 2000


def apply_verification(db: Database, yard_id: str, product_id: str, *, action: str, note: str = "",
                       lat: float | None = None, lon: float | None = None, by: str, if_match: str | None,
                       now_s: float) -> dict[str, Any]:
    """Record the verification and update the product; returns the product as `read.get_product`.

    `if_match` must be the product's current ETag (PreconditionFailed when someone changed
    it meanwhile, PreconditionRequired without one), so no one overwrites what they have not seen.
    """
    if action not in rules.ACTIONS:
        raise BadInput(f"action must be one of {', '.join(rules.ACTIONS)}")
    if len(note) > MAX_NOTE_CHARS:
        raise BadInput(f"note is longer than {MAX_NOTE_CHARS} characters")
    if action == "correct":
        if lat is None or lon is None or not (math.isfinite(lat) and math.isfinite(lon)) \
                or not (-90 <= lat <= 90 and -180 <= lon <= 180):
            raise BadInput("correct needs the product's position as lat and lon")
    if not if_match:
        raise PreconditionRequired("send If-Match with the product's ETag")
    with db.write() as conn:
        yard = lock_yard(conn, yard_id)
        rows = load_products(conn, yard_id, [product_id])
        row = rows.get(product_id)
        if row is None:
            raise NotFound("unknown product")
        if if_match.strip() not in (etag(yard_id, product_id, row.version), "*"):
            raise PreconditionFailed("the product changed since you loaded it; reload and check again")
        frame = LocalFrame(yard.origin_lat, yard.origin_lon)
        x_m = y_m = None
        if action == "correct":
            xs, ys = frame.to_local(lon, lat)
            x_m, y_m = float(xs), float(ys)
        new = rules.verified_state(state_of(row), action, x_m, y_m)
        write_products(conn, yard_id, rows, {product_id: new}, {}, frame)
        _record(conn, yard_id, product_id, action, note, lat, lon, by, now_s, row.last_flight_id)
        return get_product(conn, yard_id, product_id)


def _record(conn: Connection, yard_id: str, product_id: str, action: str, note: str, lat: float | None,
            lon: float | None, by: str, now_s: float, flight_id: int) -> None:
    vid = conn.execute(verifications.insert().values(
        yard_id=yard_id, product_id=product_id, action=action, note=note,
        lat=lat if action == "correct" else None, lon=lon if action == "correct" else None, by=by, at=now_s,
        after_flight_id=flight_id).returning(verifications.c.id)).scalar_one()
    add_events(conn, [event_row(yard_id, "verification", now_s, product_id=product_id, data={
        "verification_id": vid, "action": action, "by": by, "note": note,
        **({"lat": lat, "lon": lon} if action == "correct" else {})})])
