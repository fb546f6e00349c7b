"""The ASGI application: the JSON API, the operator's pages, errors as statuses, security headers."""

from __future__ import annotations

import gc
import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from dataclasses import dataclass

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.middleware.gzip import GZipMiddleware

from scanner.twin_io import compiled_twin_schema
from warehouse.db import Database
from warehouse.errors import WarehouseError

log = logging.getLogger(__name__)

DEFAULT_MAX_UPLOAD_MB = 64
CSP = ("default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data:; object-src 'none'; "
       "base-uri 'none'; frame-ancestors 'none'; form-action 'self'")


@dataclass(frozen=True)
class Settings:
    db_url: str
    max_upload_bytes: int = DEFAULT_MAX_UPLOAD_MB * 2**20
    body_timeout_s: float = 120.0  # a 2 MB twin takes seconds even over a weak link
    session_secure: bool | None = None  # None: Secure cookies exactly when the request came over HTTPS


def create_app(settings: Settings, db: Database | None = None) -> FastAPI:
    """The app for `settings`. The database is opened at start-up (and must be migrated) unless given."""

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        own = db is None
        app.state.db = db or Database(settings.db_url)
        compiled_twin_schema()  # compiled once, before the first upload waits for it
        # What is loaded by now (modules, the compiled schema) lives as long as the server:
        # out of the collector's reach, a full collection during an upload of 1,000 products
        # takes ~3 ms instead of ~50–90 ms.
        gc.freeze()
        try:
            yield
        finally:
            if own:
                app.state.db.close()

    app = FastAPI(title="yardscan warehouse", version="1", lifespan=lifespan,
                  openapi_url="/api/v1/openapi.json", docs_url=None, redoc_url=None,
                  description="Receives the drones' twins, keeps the yard's history, tells what moved, and "
                              "queues what a person must verify. Every list answers "
                              "{items, next_cursor} and takes limit (≤ 1000) and cursor.")
    app.state.settings = settings
    if db is not None:
        app.state.db = db
    app.add_middleware(GZipMiddleware, minimum_size=2048)

    @app.middleware("http")
    async def security_headers(request: Request, call_next):  # type: ignore[no-untyped-def]
        response = await call_next(request)
        response.headers.setdefault("Content-Security-Policy", CSP)
        response.headers.setdefault("X-Content-Type-Options", "nosniff")
        response.headers.setdefault("Referrer-Policy", "same-origin")
        response.headers.setdefault("X-Frame-Options", "DENY")
        if request.url.path.startswith("/api/"):
            response.headers.setdefault("Cache-Control", "no-store")
        return response

    @app.exception_handler(WarehouseError)
    async def warehouse_error(request: Request, exc: WarehouseError) -> JSONResponse:
        from warehouse.web.pages import error_page, wants_html

        if wants_html(request):
            return error_page(request, exc.http_status, exc.message)
        body = {"detail": exc.message}
        if exc.path is not None:
            body["path"] = exc.path
        headers = {"WWW-Authenticate": "Bearer"} if exc.http_status == 401 else None
        return JSONResponse(body, status_code=exc.http_status, headers=headers)

    @app.exception_handler(RequestValidationError)
    async def invalid_request(request: Request, exc: RequestValidationError) -> JSONResponse:
        first = exc.errors()[0] if exc.errors() else {"loc": (), "msg": "invalid request"}
        loc = [str(p) for p in first.get("loc", ())]
        where = ".".join(loc[1:]) if loc[:1] in (["body"], ["query"], ["path"], ["header"]) else ".".join(loc)
        return JSONResponse({"detail": f"{where or 'request'}: {first.get('msg')}",
                             "path": "/" + "/".join(loc[1:]) if loc[:1] == ["body"] else None}, status_code=422)

    @app.exception_handler(StarletteHTTPException)
    async def http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        from warehouse.web.pages import error_page, wants_html

        if wants_html(request):
            return error_page(request, exc.status_code, str(exc.detail))
        return JSONResponse({"detail": str(exc.detail)}, status_code=exc.status_code)

    from warehouse.api import flights, products, twins, yards
    from warehouse.web import pages

    for module in (yards, twins, products, flights):
        app.include_router(module.router)
    app.include_router(pages.router)
    pages.mount_static(app)
    return app
