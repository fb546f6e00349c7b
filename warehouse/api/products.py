"""Products: the current state, one product's history, verifications, and the exports."""

from __future__ import annotations

import csv
import io
import json
from typing import Annotated, Any

from fastapi import APIRouter, Header, Query, Request, Response
from fastapi.responses import JSONResponse
from starlette.concurrency import run_in_threadpool

from warehouse import read
from warehouse.api.deps import DB, Operator, now_s
from warehouse.api.schemas import Error, ProductPage, VerificationIn
from warehouse.verify import apply_verification

router = APIRouter(prefix="/api/v1/yards", tags=["products"])

Limit = Annotated[int, Query(ge=1, le=read.MAX_LIMIT)]
Trust = Annotated[float | None, Query(ge=0, le=5)]


@router.get("/{yard_id}/products", response_model=ProductPage,
            summary="The current state of every product, by id, paged",
            description="status: one or more of new, ok, moved, missing, verified, rejected, verify (in the "
                        "queue), comma-separated; q: part of the id.")
def list_products(yard_id: str, db: DB, _: Operator, status: str | None = None, min_trust: Trust = None,
                  max_trust: Trust = None, q: str | None = None, limit: Limit = read.DEFAULT_LIMIT,
                  cursor: str | None = None) -> dict[str, Any]:
    with db.read() as conn:
        return read.list_products(conn, yard_id, status=status, min_trust=min_trust, max_trust=max_trust, q=q,
                                  limit=limit, cursor=cursor).as_json()


@router.get("/{yard_id}/products.geojson", summary="Every product (with the list's filters) as GeoJSON points")
def products_geojson(yard_id: str, db: DB, _: Operator, status: str | None = None, min_trust: Trust = None,
                     max_trust: Trust = None, q: str | None = None) -> Response:
    with db.read() as conn:
        items = read.all_products(conn, yard_id, status=status, min_trust=min_trust, max_trust=max_trust, q=q)
    features = [{"type": "Feature", "id": p["id"],
                 "geometry": None if p["lat"] is None else {"type": "Point", "coordinates": [p["lon"], p["lat"]]},
                 "properties": {k: v for k, v in p.items() if k not in ("lat", "lon")}} for p in items]
    body = json.dumps({"type": "FeatureCollection", "features": features}, ensure_ascii=False)
    return Response(body, media_type="application/geo+json")


CSV_COLUMNS = ("id", "status", "verify", "trust", "lat", "lon", "x_m", "y_m", "sigma_m", "first_seen_at",
               "last_seen_at", "last_flight_id", "reasons")


def csv_cell(v: Any) -> Any:
    """A cell a spreadsheet shows as text: formulas from hostile ids are defused (OWASP CSV injection)."""
    if isinstance(v, str) and v[:1] in ("=", "+", "-", "@", "\t", "\r"):
        return "'" + v
    return v


@router.get("/{yard_id}/products.csv", summary="Every product (with the list's filters) as CSV")
def products_csv(yard_id: str, db: DB, _: Operator, status: str | None = None, min_trust: Trust = None,
                 max_trust: Trust = None, q: str | None = None) -> Response:
    with db.read() as conn:
        items = read.all_products(conn, yard_id, status=status, min_trust=min_trust, max_trust=max_trust, q=q)
    out = io.StringIO()
    w = csv.writer(out)
    w.writerow(CSV_COLUMNS)
    for p in items:
        w.writerow([csv_cell(v) for v in (
            p["id"], p["status"], p["verify"], p["trust"], p["lat"], p["lon"], p["x_m"], p["y_m"], p["sigma_m"],
            p["first_seen"]["at"], p["last_seen"]["at"], p["last_seen"]["flight_id"],
            ";".join(r["reason"] for r in p["reasons"]))])
    return Response(out.getvalue(), media_type="text/csv; charset=utf-8",
                    headers={"Content-Disposition": 'attachment; filename="products.csv"'})


@router.get("/{yard_id}/products/{product_id:path}",
            summary="One product with its history per flight, relations and verifications",
            description="Answers with an ETag; send it back in If-Match when you verify the product.")
def get_product(yard_id: str, product_id: str, request: Request, db: DB, _: Operator) -> Response:
    with db.read() as conn:
        product = read.get_product(conn, yard_id, product_id)
    tag = product["etag"]
    if request.headers.get("if-none-match") == tag:
        return Response(status_code=304, headers={"ETag": tag})
    return JSONResponse(product, headers={"ETag": tag})


@router.post("/{yard_id}/products/{product_id:path}/verification",
             summary="Record a person's verdict: confirm, correct (with lat/lon), missing or reject",
             responses={412: {"model": Error}, 428: {"model": Error}})
async def verify_product(yard_id: str, product_id: str, body: VerificationIn, db: DB, who: Operator,
                         if_match: Annotated[str | None, Header()] = None) -> JSONResponse:
    product = await run_in_threadpool(
        lambda: apply_verification(db, yard_id, product_id, action=body.action, note=body.note, lat=body.lat,
                                   lon=body.lon, by=who.name, if_match=if_match, now_s=now_s()))
    return JSONResponse(product, headers={"ETag": product["etag"]})
