"""A server killed (SIGKILL) during an upload leaves no partial flight, and the daemon's outbox then
delivers exactly one copy. Real processes: `yard-warehouse serve` and the scanner's Uploader."""

from __future__ import annotations

import asyncio
import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import pytest
import sqlalchemy as sa

from scanner.upload import Uploader
from tests.conftest import free_tcp_port
from tests.warehouse.twins import Flight, grid_positions, make_twin
from warehouse.digest import twin_sha256


def start_server(url: str, port: int, cwd: Path) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-m", "warehouse.cli", "serve", "--db", url, "--port", str(port)],
                            cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 30
    while True:
        try:
            httpx.get(f"http://127.0.0.1:{port}/api/v1/openapi.json", timeout=1)
            return proc
        except httpx.TransportError:
            if time.monotonic() > deadline or proc.poll() is not None:
                proc.kill()
                raise RuntimeError("yard-warehouse serve did not come up") from None
            time.sleep(0.1)


def integrity(url: str) -> list[tuple[int, int, int, int, int]]:
    """Per flight: (id, declared products, stored sightings, declared relations, stored relations)."""
    engine = sa.create_engine(url)
    try:
        with engine.connect() as conn:
            return [tuple(r) for r in conn.execute(sa.text(
                "SELECT f.id, f.products, (SELECT count(*) FROM sightings s WHERE s.flight_id = f.id), "
                "f.relations, (SELECT count(*) FROM flight_relations r WHERE r.flight_id = f.id) "
                "FROM flights f ORDER BY f.id"))]
    finally:
        engine.dispose()


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_sigkill_mid_upload_leaves_no_partial_flight_and_the_outbox_delivers_once(wh, tmp_path: Path) -> None:
    twin = make_twin(Flight(grid_positions(3000), relations_k=2))
    body = json.dumps(twin)
    port = free_tcp_port()
    base = f"http://127.0.0.1:{port}/api/v1/yards/{wh.yard_id}/twins"
    headers = {**wh.auth("drone"), "Content-Type": "application/json"}
    interrupted = 0
    for delay_s in (0.3, 0.8, 1.4):
        proc = start_server(wh.url, port, tmp_path)
        done: list[int] = []

        def post() -> None:
            try:
                done.append(httpx.post(base, content=body, headers=headers, timeout=60).status_code)
            except httpx.TransportError:
                done.append(-1)

        t = threading.Thread(target=post)
        t.start()
        time.sleep(delay_s)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        t.join(timeout=30)
        flights = integrity(wh.url)
        assert all(f[1] == f[2] and f[3] == f[4] for f in flights), flights  # never a partial flight
        assert len(flights) <= 1
        interrupted += not flights
        if flights:
            break
    assert interrupted >= 1, "no kill landed during an upload: make the twin larger"

    # The daemon's outbox (the same twin, queued twice as a retrying daemon would) delivers one copy.
    proc = start_server(wh.url, port, tmp_path)
    try:
        up = Uploader(base, tmp_path / "outbox", token=wh.drone_token, backoff_initial_s=0.1, timeout_s=60)
        up.submit(twin, "sortie-1")
        up.submit(twin, "exit")
        assert asyncio.run(up.flush(120.0))
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=30)
    flights = integrity(wh.url)
    assert len(flights) == 1 and flights[0][1] == flights[0][2] == 3000 and flights[0][3] == flights[0][4]
    engine = sa.create_engine(wh.url)
    with engine.connect() as conn:
        assert conn.execute(sa.text("SELECT twin_sha256 FROM flights")).scalar_one() == twin_sha256(twin)
        assert conn.execute(sa.text("SELECT count(*) FROM products")).scalar_one() == 3000
    engine.dispose()
