"""Dependencies shared by the routers: the database, the clock, and who is asking.

The API takes ``Authorization: Bearer <token>``. For safe methods (GET, HEAD) it also takes
the operator's web-session cookie, so the pages' own scripts can read the API; anything that
changes state through a cookie goes through the pages' forms, which check a CSRF token.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Annotated

from fastapi import Depends, Request

from warehouse.auth import Principal, session_principal, token_principal
from warehouse.db import Database
from warehouse.errors import Forbidden, Unauthorized

SESSION_COOKIE = "ysw_session"


def get_db(request: Request) -> Database:
    return request.app.state.db


def now_s() -> float:
    return time.time()


DB = Annotated[Database, Depends(get_db)]


def bearer_token(request: Request) -> str | None:
    header = request.headers.get("authorization", "")
    scheme, _, token = header.partition(" ")
    if scheme.lower() != "bearer" or not token.strip():
        return None
    return token.strip()


def principal(request: Request, db: DB) -> Principal:
    """The caller: a valid bearer token, or for GET/HEAD a valid session cookie; else 401."""
    token = bearer_token(request)
    if token is not None:
        with db.read() as conn:
            return token_principal(conn, token)
    cookie = request.cookies.get(SESSION_COOKIE)
    if cookie and request.method in ("GET", "HEAD"):
        with db.read() as conn:
            who = session_principal(conn, cookie, now_s())
        if who is not None:
            return who
    raise Unauthorized("send Authorization: Bearer <token> (yard-warehouse token add NAME --role ROLE)")


def role(*allowed: str) -> Callable[..., Principal]:
    """A dependency that admits only principals with one of the `allowed` roles (403 otherwise)."""

    def check(who: Annotated[Principal, Depends(principal)]) -> Principal:
        if who.role not in allowed:
            raise Forbidden(f"this needs a token with the role {' or '.join(allowed)}, not {who.role}")
        return who

    return check


Operator = Annotated[Principal, Depends(role("operator"))]
Drone = Annotated[Principal, Depends(role("drone"))]
