"""The database edge and `yard-warehouse`: migrations, SQLite settings, the commands, concurrency."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import pytest
import sqlalchemy as sa

from tests.warehouse.pages_fixtures import running_server
from tests.warehouse.twins import Flight, grid_positions, make_twin, yard_geojson

REPO = Path(__file__).resolve().parents[2]


def cli(*args: str, stdin: str | None = None, cwd: Path = REPO, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "warehouse.cli", *args], input=stdin, capture_output=True,
                          text=True, cwd=cwd, timeout=timeout)


def test_migrations_build_exactly_the_tables(db_url: str) -> None:
    from alembic.autogenerate import compare_metadata
    from alembic.migration import MigrationContext

    from warehouse.db import Database, check_migrated
    from warehouse.tables import metadata

    db = Database(db_url)
    try:
        check_migrated(db)
        with db.engine.connect() as conn:
            diff = compare_metadata(MigrationContext.configure(conn, opts={"compare_type": True}), metadata)
        assert diff == []
    finally:
        db.close()


def test_sqlite_runs_in_wal_with_foreign_keys_and_a_busy_timeout(tmp_path: Path) -> None:
    from warehouse.db import Database, migrate

    url = f"sqlite:///{tmp_path}/w.db"
    migrate(url)
    db = Database(url)
    try:
        with db.read() as conn:
            assert conn.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
            assert conn.exec_driver_sql("PRAGMA foreign_keys").scalar() == 1
            assert conn.exec_driver_sql("PRAGMA busy_timeout").scalar() == 30000
        with pytest.raises(Exception), db.write() as conn:  # a flight of an unknown yard breaks a foreign key
            conn.exec_driver_sql("INSERT INTO twins (flight_id, body_zlib) VALUES (999, x'00')")
    finally:
        db.close()


@pytest.mark.parametrize(("url", "needle"), [
    ("mysql://x@127.0.0.1/db", "not supported"),
    ("sqlite://", "SQLite file"),
    ("postgresql+asyncpg://x@127.0.0.1/db", "postgresql+psycopg"),
    ("not a url", "not a database URL"),
])
def test_bad_database_urls_get_one_line(url: str, needle: str, tmp_path: Path) -> None:
    r = cli("migrate", "--db", url, cwd=tmp_path)
    assert r.returncode in (1, 2) and needle in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_unreachable_postgres_is_one_line_and_exit_1(tmp_path: Path) -> None:
    from tests.conftest import free_tcp_port

    r = cli("migrate", "--db", f"postgresql+psycopg://nobody@127.0.0.1:{free_tcp_port()}/x", cwd=tmp_path)
    assert r.returncode == 1 and "Traceback" not in r.stderr and r.stderr.startswith("yard-warehouse: database")


def test_commands_from_a_fresh_folder(tmp_path: Path) -> None:
    serve = cli("serve", "--port", "1", cwd=tmp_path)
    assert serve.returncode == 2 and "yard-warehouse migrate" in serve.stderr
    assert len(serve.stderr.strip().splitlines()) == 1
    assert cli("migrate", cwd=tmp_path).returncode == 0
    assert (tmp_path / "var" / "warehouse.db").exists()  # the documented default
    assert "already" in cli("migrate", cwd=tmp_path).stdout
    token = cli("token", "add", "drone-7", "--role", "drone", cwd=tmp_path)
    assert token.returncode == 0
    value = token.stdout.strip()
    assert value.startswith("ysw_") and len(value) > 40 and "only its hash" in token.stderr
    bad_role = cli("token", "add", "x", "--role", "admin", cwd=tmp_path)
    assert bad_role.returncode == 2
    yard = cli("yard", "add", str(yard_geojson(tmp_path / "y.geojson")), "--id", "north", cwd=tmp_path)
    assert yard.returncode == 0 and "/api/v1/yards/north/twins" in yard.stdout and "1 obstacle" in yard.stdout
    again = cli("yard", "add", str(tmp_path / "y.geojson"), "--id", "north", cwd=tmp_path)
    assert again.returncode == 2 and "exists" in again.stderr
    bad = cli("yard", "add", str(REPO / "tests/data/bad/self-intersecting.geojson"), "--id", "x", cwd=tmp_path)
    assert bad.returncode == 2 and "Traceback" not in bad.stderr and len(bad.stderr.strip().splitlines()) == 1
    user = cli("user", "add", "alice", "--password-stdin", stdin="correct horse battery\n", cwd=tmp_path)
    assert user.returncode == 0
    short = cli("user", "add", "bob", "--password-stdin", stdin="short\n", cwd=tmp_path)
    assert short.returncode == 2 and "8 characters" in short.stderr
    no_terminal = cli("user", "add", "carol", stdin="", cwd=tmp_path)  # a script that forgot --password-stdin
    assert no_terminal.returncode == 2 and no_terminal.stderr.strip().splitlines() == [
        "yard-warehouse: no terminal to ask the password at: pipe it in with --password-stdin"]
    engine = sa.create_engine(f"sqlite:///{tmp_path}/var/warehouse.db")
    with engine.connect() as conn:
        dump = "\n".join(" ".join(map(str, row)) for t in ("tokens", "users")
                         for row in conn.exec_driver_sql(f"SELECT * FROM {t}"))
    engine.dispose()
    assert value not in dump and value[4:] not in dump  # only the hash is kept
    assert "correct horse" not in dump and "$argon2id$" in dump


def test_serve_binds_loopback_and_answers(tmp_path: Path) -> None:
    from tests.conftest import free_tcp_port

    assert cli("migrate", cwd=tmp_path).returncode == 0
    port = free_tcp_port()
    proc = subprocess.Popen([sys.executable, "-m", "warehouse.cli", "serve", "--port", str(port)], cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        assert f"http://127.0.0.1:{port}/" in line
        deadline = time.monotonic() + 20
        while True:
            try:
                r = httpx.get(f"http://127.0.0.1:{port}/api/v1/yards", timeout=2)
                break
            except httpx.TransportError:
                assert time.monotonic() < deadline, "the server did not answer"
                time.sleep(0.1)
        assert r.status_code == 401
        if shutil.which("ss"):  # the listening socket's local address is loopback only
            out = subprocess.run(["ss", "-ltnH", f"sport = :{port}"], capture_output=True, text=True).stdout
            assert [line.split()[3] for line in out.strip().splitlines()] == [f"127.0.0.1:{port}"]
    finally:
        proc.terminate()
        proc.wait(timeout=20)


def test_two_uploads_at_once_both_land(wh) -> None:
    """Two drones POST at the same moment (two threads, a real server): both stored, consistent state."""
    from warehouse.api.app import Settings, create_app

    app = create_app(Settings(db_url=wh.url), db=wh.db)
    a = make_twin(Flight(grid_positions(300, prefix="A"), t_s=1_765_000_000.0))
    b = make_twin(Flight(grid_positions(300, prefix="B", y0=0.0), t_s=1_765_000_100.0, seen_area_m=(-60, 0, 60, 40)))
    with running_server(app) as base_url:
        results: dict[str, int] = {}
        barrier = threading.Barrier(2)

        def post(name: str, twin: dict) -> None:
            barrier.wait()
            r = httpx.post(f"{base_url}/api/v1/yards/{wh.yard_id}/twins", content=json.dumps(twin),
                           headers={**wh.auth("drone"), "Content-Type": "application/json"}, timeout=60)
            results[name] = r.status_code

        threads = [threading.Thread(target=post, args=(n, t)) for n, t in (("a", a), ("b", b))]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=90)
        assert results == {"a": 201, "b": 201}
        items = httpx.get(f"{base_url}/api/v1/yards/{wh.yard_id}/products", params={"limit": 1000},
                          headers=wh.auth(), timeout=30).json()["items"]
        assert len(items) == 600 and {p["status"] for p in items} == {"new"}
        flights = httpx.get(f"{base_url}/api/v1/yards/{wh.yard_id}/flights", headers=wh.auth(),
                            timeout=30).json()["items"]
        assert sorted(f["products"] for f in flights) == [300, 300]


def test_a_stalled_upload_times_out_with_408(wh) -> None:
    import socket

    from warehouse.api.app import Settings, create_app

    app = create_app(Settings(db_url=wh.url, body_timeout_s=0.5), db=wh.db)
    with running_server(app) as base_url:
        port = int(base_url.rsplit(":", 1)[1])
        with socket.create_connection(("127.0.0.1", port), timeout=10) as s:
            s.sendall((f"POST /api/v1/yards/{wh.yard_id}/twins HTTP/1.1\r\nHost: 127.0.0.1\r\n"
                       f"Authorization: Bearer {wh.drone_token}\r\nContent-Type: application/json\r\n"
                       "Content-Length: 1000\r\n\r\n{\"schema\"").encode())
            answer = ""
            while "did not arrive" not in answer and (chunk := s.recv(4096)):
                answer += chunk.decode()
        assert answer.startswith("HTTP/1.1 408") and "did not arrive" in answer
