"""POST /api/v1/yards/{yard_id}/twins: where the drones' daemons upload their twins."""

from __future__ import annotations

import asyncio
import json

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse
from starlette.concurrency import run_in_threadpool

from scanner.errors import BadTwin
from scanner.twin_io import validate_twin
from warehouse.api.deps import DB, Drone, now_s
from warehouse.api.schemas import Error, FlightStored
from warehouse.errors import BadInput, BadTwinBody, PayloadTooLarge, RequestTimeout, UnsupportedMediaType
from warehouse.ingest import store_twin

router = APIRouter(prefix="/api/v1/yards", tags=["twins"])


@router.post(
    "/{yard_id}/twins", status_code=201, response_model=FlightStored,
    summary="Store a twin (yardscan.twin/1) as a flight of the yard",
    description="201 with the new flight's id; 200 with the same id when this twin was stored before "
                "(the daemon's outbox retries). The body is limited to the server's --max-upload-mb "
                "(default 64 MiB): 413 above it.",
    responses={200: {"model": FlightStored}, 401: {"model": Error}, 403: {"model": Error},
               404: {"model": Error}, 413: {"model": Error}, 415: {"model": Error}, 422: {"model": Error}})
async def upload_twin(yard_id: str, request: Request, db: DB, who: Drone) -> JSONResponse:
    ctype = request.headers.get("content-type", "").split(";", 1)[0].strip().lower()
    if ctype != "application/json" and not ctype.endswith("+json"):
        raise UnsupportedMediaType("send the twin as Content-Type: application/json")
    settings = request.app.state.settings
    body = await read_limited(request, settings.max_upload_bytes, settings.body_timeout_s)
    twin = await run_in_threadpool(parse_twin, body)  # off the event loop: ~0.2 s for 1,000 products
    stored = await run_in_threadpool(store_twin, db, yard_id, twin, who.name, now_s(), body)
    return JSONResponse({"flight_id": stored.flight_id}, status_code=201 if stored.created else 200)


def parse_twin(body: bytes) -> dict:
    """The uploaded twin, parsed and checked against its schema (BadInput, BadTwinBody)."""
    try:
        twin = json.loads(body)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise BadInput(f"the body is not JSON: {exc}") from None
    except RecursionError:
        raise BadInput("the body is not JSON: nested too deeply") from None
    try:
        validate_twin(twin, "the upload")
    except BadTwin as exc:
        raise BadTwinBody(str(exc), path=exc.pointer) from None
    return twin


async def read_limited(request: Request, limit_bytes: int, timeout_s: float) -> bytes:
    """The request body; PayloadTooLarge as soon as it passes `limit_bytes`, RequestTimeout when
    it is not complete within `timeout_s` (a client that stalls mid-body holds nothing forever)."""
    declared = request.headers.get("content-length")
    if declared is not None and declared.isdigit() and int(declared) > limit_bytes:
        raise PayloadTooLarge(f"the body is over the limit of {limit_bytes // 2**20} MiB")
    chunks, size = [], 0
    try:
        async with asyncio.timeout(timeout_s):
            async for chunk in request.stream():
                size += len(chunk)
                if size > limit_bytes:
                    raise PayloadTooLarge(f"the body is over the limit of {limit_bytes // 2**20} MiB")
                chunks.append(chunk)
    except TimeoutError:
        raise RequestTimeout(f"the body did not arrive within {timeout_s:g} s") from None
    return b"".join(chunks)
