"""Tokens, passwords and web sessions.

API tokens are 256-bit random strings shown once; the database keeps only their SHA-256
(a slow hash adds nothing against guessing 256 bits, and every request checks one). Operator
passwords are hashed with Argon2id (argon2-cffi). A web session is a random cookie value,
also stored as its SHA-256, with its own CSRF token and an expiry.
"""

from __future__ import annotations

import hashlib
import hmac
import secrets
from dataclasses import dataclass

import sqlalchemy as sa
from argon2 import PasswordHasher
from argon2.exceptions import InvalidHashError, VerificationError
from sqlalchemy.engine import Connection

from warehouse.errors import BadInput, Conflict, Unauthorized
from warehouse.tables import tokens, users, web_sessions

ROLES = ("drone", "operator")
TOKEN_PREFIX = "ysw_"
SESSION_LIFETIME_S = 12 * 3600.0
MAX_NAME_CHARS = 200
_HASHER = PasswordHasher()


@dataclass(frozen=True)
class Principal:
    """Who is asking: a token's or a user's name, its role, and for web sessions the CSRF token."""

    name: str
    role: str
    csrf: str | None = None


def sha256_hex(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def check_name(name: str, what: str = "name") -> str:
    if not name or len(name) > MAX_NAME_CHARS or not name.isprintable():
        raise BadInput(f"{what} must be 1-{MAX_NAME_CHARS} printable characters")
    return name


def add_token(conn: Connection, name: str, role: str, now_s: float) -> str:
    """A new token for `name` with `role`; returns the token (its only appearance)."""
    if role not in ROLES:
        raise BadInput(f"role must be one of {', '.join(ROLES)}")
    token = TOKEN_PREFIX + secrets.token_urlsafe(32)
    conn.execute(tokens.insert().values(name=check_name(name), role=role, token_sha256=sha256_hex(token),
                                        created_at=now_s))
    return token


def token_principal(conn: Connection, token: str) -> Principal:
    row = conn.execute(sa.select(tokens.c.name, tokens.c.role).where(
        tokens.c.token_sha256 == sha256_hex(token), tokens.c.revoked_at.is_(None))).first()
    if row is None:
        raise Unauthorized("the token is not valid")
    return Principal(row.name, row.role)


def add_user(conn: Connection, name: str, password: str, now_s: float) -> None:
    if len(password) < 8:
        raise BadInput("the password must have at least 8 characters")
    check_name(name, "user name")
    if conn.execute(sa.select(users.c.name).where(users.c.name == name)).first() is not None:
        raise Conflict(f"user {name!r} exists already")
    conn.execute(users.insert().values(name=name, password_hash=_HASHER.hash(password), created_at=now_s))


def password_principal(conn: Connection, name: str, password: str) -> Principal:
    row = conn.execute(sa.select(users.c.password_hash).where(users.c.name == name)).first()
    try:
        if row is None:
            _HASHER.verify(_DUMMY_HASH, password)  # the same work for unknown names: no timing oracle
            raise Unauthorized("unknown user or wrong password")
        _HASHER.verify(row.password_hash, password)
    except (VerificationError, InvalidHashError):
        raise Unauthorized("unknown user or wrong password") from None
    return Principal(name, "operator")


_DUMMY_HASH = _HASHER.hash("not a password of anyone")


def open_session(conn: Connection, who: Principal, now_s: float) -> tuple[str, Principal]:
    """A new web session for `who`: (cookie value, principal with its CSRF token)."""
    if who.role != "operator":
        raise Unauthorized("only operators sign in to the pages")
    cookie = secrets.token_urlsafe(32)
    csrf = secrets.token_urlsafe(24)
    conn.execute(web_sessions.insert().values(id_sha256=sha256_hex(cookie), principal=who.name, role=who.role,
                                              csrf=csrf, created_at=now_s, expires_at=now_s + SESSION_LIFETIME_S))
    return cookie, Principal(who.name, who.role, csrf)


def session_principal(conn: Connection, cookie: str, now_s: float) -> Principal | None:
    row = conn.execute(sa.select(web_sessions).where(web_sessions.c.id_sha256 == sha256_hex(cookie))).first()
    if row is None or row.expires_at <= now_s:
        return None
    return Principal(row.principal, row.role, row.csrf)


def close_session(conn: Connection, cookie: str) -> None:
    conn.execute(web_sessions.delete().where(web_sessions.c.id_sha256 == sha256_hex(cookie)))


def csrf_ok(expected: str | None, given: str | None) -> bool:
    return bool(expected) and bool(given) and hmac.compare_digest(expected.encode(), given.encode())
