"""Flights, what each changed, the verification queue and the event log."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query

from warehouse import read
from warehouse.api.deps import DB, Operator
from warehouse.api.schemas import Page
from warehouse.errors import BadInput

router = APIRouter(prefix="/api/v1/yards", tags=["flights"])

Limit = Annotated[int, Query(ge=1, le=read.MAX_LIMIT)]


@router.get("/{yard_id}/flights", response_model=Page, summary="The yard's flights, newest first")
def list_flights(yard_id: str, db: DB, _: Operator, limit: Limit = read.DEFAULT_LIMIT,
                 cursor: str | None = None) -> dict[str, Any]:
    with db.read() as conn:
        return read.list_flights(conn, yard_id, limit, cursor).as_json()


@router.get("/{yard_id}/flights/{flight_id}", summary="One flight, with the area its camera saw (GeoJSON)")
def get_flight(yard_id: str, flight_id: int, db: DB, _: Operator) -> dict[str, Any]:
    with db.read() as conn:
        return read.get_flight(conn, yard_id, flight_id)


@router.get("/{yard_id}/flights/{flight_id}/changes", response_model=Page,
            summary="What the flight changed against the yard's state before it",
            description="kind: moved, appeared, missing or relation_changed. See docs/warehouse.md for the "
                        "moved threshold and when a product counts as missing.")
def flight_changes(yard_id: str, flight_id: int, db: DB, _: Operator, kind: str | None = None,
                   limit: Limit = read.DEFAULT_LIMIT, cursor: str | None = None) -> dict[str, Any]:
    with db.read() as conn:
        return read.flight_changes(conn, yard_id, flight_id, kind=kind, limit=limit, cursor=cursor).as_json()


@router.get("/{yard_id}/verifications", response_model=Page,
            summary="The queue of what a person must check, each with its reasons",
            description="Nearest first from (x_m, y_m) in yard metres when both are given; else most urgent "
                        "first (missing, two places, moved, contradicted relation, low trust).")
def verification_queue(yard_id: str, db: DB, _: Operator, x_m: float | None = None, y_m: float | None = None,
                       limit: Limit = read.DEFAULT_LIMIT, cursor: str | None = None) -> dict[str, Any]:
    near = (x_m, y_m) if x_m is not None and y_m is not None else None
    with db.read() as conn:
        return read.verification_queue(conn, yard_id, near_xy=near, limit=limit, cursor=cursor).as_json()


@router.get("/{yard_id}/events", response_model=Page,
            summary="The append-only log of changes, oldest first, after event id `after`",
            description="Kinds: flight_stored, product_appeared, product_moved, product_missing, "
                        "relation_changed, verification. Poll with after = the last id you processed.")
def list_events(yard_id: str, db: DB, _: Operator, after: Annotated[int, Query(ge=0)] = 0,
                limit: Limit = read.DEFAULT_LIMIT, cursor: str | None = None) -> dict[str, Any]:
    if cursor is not None:  # next_cursor is the id to continue after, as every list's cursor
        if not cursor.isdigit():
            raise BadInput("cursor is not one this server gave out")
        after = max(after, int(cursor))
    with db.read() as conn:
        return read.list_events(conn, yard_id, after=after, limit=limit).as_json()
