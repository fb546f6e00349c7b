"""The database edge: engines for SQLite and PostgreSQL, transactions, and Alembic migrations.

SQLite (the embedded default) runs in WAL mode, with a busy timeout, foreign keys on and
``synchronous=FULL`` (a committed flight survives a power cut). Python's sqlite3 module opens
transactions lazily and cannot say ``BEGIN IMMEDIATE``; the engine therefore takes over
``BEGIN`` itself (SQLAlchemy's documented recipe), and `Database.write` begins with
``BEGIN IMMEDIATE``, so a writer holds the write lock from its first statement and two
uploads are serialised instead of failing on a lock upgrade. On PostgreSQL a writer that
changes a yard locks that yard's row (`lock_yard`), so uploads to one yard are serialised
while other yards go on in parallel.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import sqlalchemy as sa
from sqlalchemy import event
from sqlalchemy.engine import Connection, Engine

from warehouse.errors import DatabaseError, NotFound, NotMigrated
from warehouse.tables import yards

log = logging.getLogger(__name__)

DEFAULT_DB_URL = "sqlite:///var/warehouse.db"
SQLITE_BUSY_TIMEOUT_S = 30.0
PG_CONNECT_TIMEOUT_S = 10
PG_LOCK_TIMEOUT = "60s"
PG_STATEMENT_TIMEOUT = "300s"
MIGRATIONS = Path(__file__).resolve().parent / "migrations"
_WRITE = "yardscan_write"


def normalise_url(url: str) -> sa.URL:
    """`url` as an SQLAlchemy URL, with PostgreSQL pinned to the psycopg (3) driver."""
    try:
        u = sa.make_url(url)
    except sa.exc.ArgumentError:
        raise DatabaseError(f"--db {url!r} is not a database URL (try sqlite:///var/warehouse.db "
                            "or postgresql+psycopg://user@127.0.0.1/warehouse)") from None
    if u.get_backend_name() == "postgresql":
        if u.get_driver_name() not in ("psycopg", ""):
            raise DatabaseError(f"--db uses the driver {u.get_driver_name()!r}; use postgresql+psycopg://")
        return u.set(drivername="postgresql+psycopg")
    if u.get_backend_name() == "sqlite":
        if u.database in (None, "", ":memory:"):
            raise DatabaseError("--db needs an SQLite file (sqlite:///path/to/warehouse.db), not memory")
        return u
    raise DatabaseError(f"--db {u.get_backend_name()!r} is not supported: use sqlite:/// or postgresql+psycopg://")


def make_engine(url: str) -> Engine:
    """An engine for `url` (see the module docstring for the SQLite settings)."""
    u = normalise_url(url)
    if u.get_backend_name() == "sqlite":
        Path(u.database).parent.mkdir(parents=True, exist_ok=True)
        engine = sa.create_engine(u, connect_args={"timeout": SQLITE_BUSY_TIMEOUT_S})
        _sqlite_events(engine)
        return engine
    # Every wait ends: a writer queued behind another on the yard's lock gives up after
    # PG_LOCK_TIMEOUT (the API answers 503 and the daemon's outbox retries later).
    return sa.create_engine(u, pool_pre_ping=True, pool_size=5, max_overflow=10,
                            connect_args={"connect_timeout": PG_CONNECT_TIMEOUT_S,
                                          "options": f"-c lock_timeout={PG_LOCK_TIMEOUT} "
                                                     f"-c statement_timeout={PG_STATEMENT_TIMEOUT}"})


def _sqlite_events(engine: Engine) -> None:
    @event.listens_for(engine, "connect")
    def _connect(dbapi_conn: Any, _record: Any) -> None:
        dbapi_conn.isolation_level = None  # we emit BEGIN ourselves (below)
        cur = dbapi_conn.cursor()
        cur.execute("PRAGMA journal_mode=WAL")
        cur.execute(f"PRAGMA busy_timeout={int(SQLITE_BUSY_TIMEOUT_S * 1000)}")
        cur.execute("PRAGMA foreign_keys=ON")
        cur.execute("PRAGMA synchronous=FULL")
        cur.close()

    @event.listens_for(engine, "begin")
    def _begin(conn: Connection) -> None:
        conn.exec_driver_sql("BEGIN IMMEDIATE" if conn.get_execution_options().get(_WRITE) else "BEGIN")


def describe(url: str) -> str:
    """`url` without its password, for messages."""
    return normalise_url(url).render_as_string(hide_password=True)


class Database:
    """One database: `read` and `write` transactions. Owns its engine; `close` disposes it."""

    def __init__(self, url: str, *, require_migrated: bool = True) -> None:
        self.url = url
        self.engine = make_engine(url)
        self._writer = self.engine.execution_options(**{_WRITE: True})
        if require_migrated:
            check_migrated(self)

    @property
    def dialect(self) -> str:
        return self.engine.dialect.name

    @contextmanager
    def read(self) -> Iterator[Connection]:
        """A read-only transaction (rolled back at the end)."""
        try:
            with self.engine.connect() as conn:
                yield conn
        except sa.exc.OperationalError as exc:
            raise DatabaseError(f"database {describe(self.url)}: {_first_line(exc)}") from None

    @contextmanager
    def write(self) -> Iterator[Connection]:
        """A write transaction: committed when the block ends, rolled back if it raises."""
        try:
            with self._writer.begin() as conn:
                yield conn
        except sa.exc.OperationalError as exc:
            raise DatabaseError(f"database {describe(self.url)}: {_first_line(exc)}") from None

    def close(self) -> None:
        self.engine.dispose()


def lock_yard(conn: Connection, yard_id: str) -> sa.Row[Any]:
    """The yard's row, locked for the rest of the transaction (PostgreSQL: ``FOR UPDATE``;
    SQLite: the transaction already holds the database's write lock). NotFound if unknown."""
    row = conn.execute(sa.select(yards).where(yards.c.id == yard_id).with_for_update()).first()
    if row is None:
        raise NotFound("unknown yard")
    return row


def _first_line(exc: BaseException) -> str:
    text = str(getattr(exc, "orig", None) or exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


# ---------------------------------------------------------------- migrations

def _alembic_config(conn: Connection) -> Any:
    from alembic.config import Config

    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS))
    cfg.attributes["connection"] = conn
    return cfg


def migrate(url: str) -> tuple[str | None, str]:
    """Bring the database at `url` to the newest schema. Returns (revision before, after)."""
    from alembic import command

    db = Database(url, require_migrated=False)
    try:
        before = current_revision(db)
        with db.engine.begin() as conn:
            command.upgrade(_alembic_config(conn), "head")
        return before, head_revision()
    except sa.exc.OperationalError as exc:
        raise DatabaseError(f"database {describe(url)}: {_first_line(exc)}") from None
    finally:
        db.close()


def head_revision() -> str:
    from alembic.config import Config
    from alembic.script import ScriptDirectory

    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS))
    head = ScriptDirectory.from_config(cfg).get_current_head()
    assert head is not None
    return head


def current_revision(db: Database) -> str | None:
    from alembic.runtime.migration import MigrationContext

    try:
        with db.engine.connect() as conn:
            return MigrationContext.configure(conn).get_current_revision()
    except sa.exc.OperationalError as exc:
        raise DatabaseError(f"database {describe(db.url)}: {_first_line(exc)}") from None


def check_migrated(db: Database) -> None:
    """NotMigrated (one line) unless the database is at the migrations' head."""
    current, head = current_revision(db), head_revision()
    if current != head:
        what = "has no warehouse schema" if current is None else f"is at revision {current}, not {head}"
        raise NotMigrated(f"database {describe(db.url)} {what}: run `yard-warehouse migrate --db ...` first")
