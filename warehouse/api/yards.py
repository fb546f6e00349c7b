"""GET /api/v1/yards and /api/v1/yards/{yard_id}."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query

from warehouse import read
from warehouse.api.deps import DB, Operator
from warehouse.api.schemas import Page

router = APIRouter(prefix="/api/v1/yards", tags=["yards"])


@router.get("", response_model=Page, summary="Every yard with its last flight, product count and open checks")
def list_yards(db: DB, _: Operator, limit: Annotated[int, Query(ge=1, le=read.MAX_LIMIT)] = read.DEFAULT_LIMIT,
               cursor: str | None = None) -> dict[str, Any]:
    with db.read() as conn:
        return read.list_yards(conn, limit, cursor).as_json()


@router.get("/{yard_id}", summary="One yard: its outline (GeoJSON, WGS84), counts by status, last flight")
def get_yard(yard_id: str, db: DB, _: Operator) -> dict[str, Any]:
    with db.read() as conn:
        return read.get_yard(conn, yard_id)
