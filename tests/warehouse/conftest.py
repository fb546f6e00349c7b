"""Warehouse fixtures: every API test runs against SQLite and against a real PostgreSQL server.

The PostgreSQL server is started once per session (tests/warehouse/pg.py, loopback only);
each test gets its own database, copied from a template migrated once, so tests never see
each other's rows. Without the PostgreSQL binaries those tests skip with the reason, and fail
instead when CI=true (CI installs them with `make system-deps`).
"""

from __future__ import annotations

import itertools
import os
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from tests.warehouse.pg import reason_postgres_missing, running_postgres
from tests.warehouse.twins import yard_geojson
from yardcore.geodesy import LocalFrame

_COUNTER = itertools.count()


def require(reason: str | None) -> None:
    """Skip when `reason` says something is missing; fail instead when CI=true."""
    if reason is None:
        return
    if os.environ.get("CI") == "true":
        pytest.fail(f"{reason} (CI=true, so this must not be skipped)", pytrace=False)
    pytest.skip(reason)


def _copy_database(url: str, template: str, name: str) -> str:
    import psycopg
    from psycopg import sql
    from sqlalchemy.engine import make_url

    u = make_url(url)
    with psycopg.connect(host=u.host, port=u.port, user=u.username, dbname="postgres", autocommit=True,
                         connect_timeout=10) as conn:
        conn.execute(sql.SQL("CREATE DATABASE {} TEMPLATE {}").format(sql.Identifier(name), sql.Identifier(template)))
    return u.set(database=name).render_as_string(hide_password=False)


@pytest.fixture(scope="session")
def pg_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """The URL of a migrated template database on a session-wide PostgreSQL server."""
    require(reason_postgres_missing())
    from tests.warehouse.pg import create_database
    from warehouse.db import migrate

    with running_postgres(tmp_path_factory.mktemp("pg")) as url:
        template = create_database(url, "wh_template")
        migrate(template)
        yield template


@pytest.fixture(params=["sqlite", "postgresql"])
def db_url(request: pytest.FixtureRequest, tmp_path: Path) -> str:
    """A migrated, empty warehouse database of each kind."""
    if request.param == "sqlite":
        from warehouse.db import migrate

        url = f"sqlite:///{tmp_path}/warehouse.db"
        migrate(url)
        return url
    template = request.getfixturevalue("pg_server")
    return _copy_database(template, "wh_template", f"wh_test_{os.getpid()}_{next(_COUNTER)}")


@dataclass
class Warehouse:
    url: str
    db: object
    yard_id: str
    frame: LocalFrame
    drone_token: str
    operator_token: str
    yard_file: Path

    def auth(self, role: str = "operator") -> dict[str, str]:
        return {"Authorization": f"Bearer {self.drone_token if role == 'drone' else self.operator_token}"}


@pytest.fixture
def wh(db_url: str, tmp_path: Path) -> Iterator[Warehouse]:
    """A warehouse with one registered yard ("y1"), a drone token and an operator token."""
    from warehouse.auth import add_token
    from warehouse.db import Database
    from warehouse.yards import add_yard

    db = Database(db_url)
    path = yard_geojson(tmp_path / "yard.geojson")
    now = time.time()
    with db.write() as conn:
        yard = add_yard(conn, "y1", path, now)
        drone = add_token(conn, "drone-1", "drone", now)
        operator = add_token(conn, "op-1", "operator", now)
    try:
        yield Warehouse(db_url, db, "y1", yard.frame, drone, operator, path)
    finally:
        db.close()


@pytest.fixture
def client(wh: Warehouse) -> Iterator[object]:
    """An in-process HTTP client (Starlette's TestClient) for the app on `wh`'s database."""
    from fastapi.testclient import TestClient

    from warehouse.api.app import Settings, create_app

    app = create_app(Settings(db_url=wh.url, max_upload_bytes=8 * 2**20), db=wh.db)
    with TestClient(app, base_url="http://127.0.0.1") as c:
        yield c
