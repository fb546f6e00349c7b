"""The warehouse tests' real servers work here: a throw-away PostgreSQL 15 and the system Chromium.

Locally a missing server binary skips with the reason; in CI (CI=true) it fails, because CI
installs them (`make system-deps`) and must really run these tests.
"""

from __future__ import annotations

import os
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import pytest

from tests.warehouse.browser import launch, reason_chromium_missing
from tests.warehouse.pg import create_database, reason_postgres_missing, running_postgres


def require(reason: str | None) -> None:
    """Skip when `reason` says something is missing; fail instead when CI=true."""
    if reason is None:
        return
    if os.environ.get("CI") == "true":
        pytest.fail(f"{reason} (CI=true, so this must not be skipped)", pytrace=False)
    pytest.skip(reason)


def test_postgres_starts_and_creates_databases(tmp_path: Path) -> None:
    require(reason_postgres_missing())
    import sqlalchemy as sa

    with running_postgres(tmp_path) as url:
        assert url.startswith("postgresql+psycopg://postgres@127.0.0.1:") and url.endswith("/warehouse")
        engine = sa.create_engine(url)
        try:
            with engine.connect() as conn:
                assert "PostgreSQL 15" in conn.execute(sa.text("select version()")).scalar_one()
                assert conn.execute(sa.text("select current_database()")).scalar_one() == "warehouse"
                conn.execute(sa.text("create table t (id int primary key)"))
                conn.commit()
        finally:
            engine.dispose()

        other_url = create_database(url, "second")
        assert other_url.endswith("/second") and other_url != url
        other = sa.create_engine(other_url)
        try:
            with other.begin() as conn:
                assert conn.execute(sa.text("select current_database()")).scalar_one() == "second"
                # A fresh, empty database: the table made in `warehouse` is not here.
                assert conn.execute(sa.text("select to_regclass('t')")).scalar_one() is None
                conn.execute(sa.text("create table t (id int primary key)"))
                conn.execute(sa.text("insert into t values (1), (2)"))
                assert conn.execute(sa.text("select count(*) from t")).scalar_one() == 2
        finally:
            other.dispose()


PAGE = b"<!doctype html><html><head><title>yardscan smoke</title></head><body><h1>ok</h1></body></html>"


class _PageHandler(BaseHTTPRequestHandler):
    def do_GET(self) -> None:  # noqa: N802 (http.server's naming)
        self.send_response(200)
        self.send_header("Content-Type", "text/html; charset=utf-8")
        self.send_header("Content-Length", str(len(PAGE)))
        self.end_headers()
        self.wfile.write(PAGE)

    def log_message(self, format: str, *args: object) -> None:  # noqa: A002
        pass


def test_chromium_loads_a_local_page() -> None:
    require(reason_chromium_missing())
    from playwright.sync_api import sync_playwright

    server = ThreadingHTTPServer(("127.0.0.1", 0), _PageHandler)
    thread = threading.Thread(target=server.serve_forever, name="smoke-http", daemon=True)
    thread.start()
    try:
        url = f"http://127.0.0.1:{server.server_address[1]}/"
        with sync_playwright() as playwright:
            browser = launch(playwright)
            try:
                page = browser.new_page()
                page.set_default_timeout(15_000)
                response = page.goto(url)
                assert response is not None and response.ok
                assert page.title() == "yardscan smoke"
                assert page.locator("h1").inner_text() == "ok"
            finally:
                browser.close()
    finally:
        server.shutdown()
        server.server_close()
        thread.join(timeout=5)
