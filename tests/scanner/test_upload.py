"""The uploader's durable outbox against a real HTTP server on 127.0.0.1 that fails at first."""

from __future__ import annotations

import asyncio
import json
import logging
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import pytest

from scanner.upload import (
    DEFAULT_MAX_TWINS,
    TransportError,
    Uploader,
    UploadError,
    read_token,
    redact_url,
)

TOKEN = "s3cr3t-t0ken-never-logged"


class Warehouse:
    """The warehouse system: answers `fail_status` (503) to its first `fail_first` POSTs, then 201;
    the first `slow_first` answers come only after `slow_s`."""

    def __init__(self, fail_first: int = 0, port: int = 0, fail_status: int = 503, slow_first: int = 0,
                 slow_s: float = 0.0) -> None:
        self.fail_first = fail_first
        self.fail_status = fail_status
        self.slow_first, self.slow_s = slow_first, slow_s
        self.requests: list[tuple[str | None, dict]] = []
        self.accepted: list[dict] = []
        self.lock = threading.Lock()
        owner = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args) -> None:
                pass

            def do_POST(self) -> None:
                body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
                with owner.lock:
                    owner.requests.append((self.headers.get("Authorization"), body))
                    failing = len(owner.requests) <= owner.fail_first
                    slow = len(owner.requests) <= owner.slow_first
                if slow:  # the client has given up by now: this answer goes nowhere
                    time.sleep(owner.slow_s)
                    self.close_connection = True
                    return
                if not failing:
                    with owner.lock:
                        owner.accepted.append(body)
                self.send_response(owner.fail_status if failing else 201)
                self.send_header("Content-Length", "0")
                self.end_headers()

        self.httpd = ThreadingHTTPServer(("127.0.0.1", port), Handler)
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}/api/twins"
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)

    def __enter__(self) -> Warehouse:
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()


async def run_until(uploader: Uploader, condition, timeout_s: float = 10.0) -> None:
    stop = asyncio.Event()
    async with asyncio.timeout(timeout_s):
        async with asyncio.TaskGroup() as tg:
            tg.create_task(uploader.run(stop, flush_timeout_s=0.5))
            while not condition():
                await asyncio.sleep(0.02)
            stop.set()


async def test_outbox_survives_a_failing_server_and_drains_in_order(tmp_path: Path, caplog) -> None:
    caplog.set_level(logging.DEBUG)
    with Warehouse(fail_first=3) as server:
        up = Uploader(server.url, tmp_path / "outbox", token=TOKEN,
                      backoff_initial_s=0.05, backoff_max_s=0.2)
        up.submit({"sortie": 1}, "sortie-1")
        up.submit({"sortie": 2}, "sortie 2!")
        assert len(up.outbox.pending()) == 2
        await run_until(up, lambda: len(server.accepted) == 2)
    assert [b["sortie"] for b in server.accepted] == [1, 2]
    assert len(server.requests) == 5  # three refusals, then both accepted
    assert all(auth == f"Bearer {TOKEN}" for auth, _ in server.requests)
    assert up.outbox.pending() == [] and up.status.sent == 2 and up.status.failures == 3
    assert TOKEN not in caplog.text and TOKEN not in repr(up)
    assert sum("failed" in r.getMessage() for r in caplog.records) == 1  # once per outage


async def test_a_restart_drains_what_an_unreachable_server_left(tmp_path: Path) -> None:
    outbox = tmp_path / "outbox"
    with Warehouse() as probe:
        port = probe.httpd.server_address[1]
    dead_url = f"http://127.0.0.1:{port}/api/twins"  # nothing listens there now
    first = Uploader(dead_url, outbox, backoff_initial_s=0.05)
    first.submit({"n": 1}, "sortie-1")
    first.submit({"n": 2}, "exit")
    assert not await first.flush(0.3)
    assert first.status.last_status is None and len(first.outbox.pending()) == 2

    with Warehouse(port=port) as server:
        second = Uploader(server.url, outbox, backoff_initial_s=0.05)
        assert second.status.pending == 2
        await run_until(second, lambda: len(server.accepted) == 2)
    assert [b["n"] for b in server.accepted] == [1, 2]
    assert list(outbox.glob("*.json")) == []


async def test_injected_transport_sees_headers_and_exceptions_keep_the_file(tmp_path: Path) -> None:
    calls: list[dict] = []

    class Flaky:
        def post(self, url, body, headers, timeout_s):
            calls.append(dict(headers))
            if len(calls) == 1:
                raise TransportError("connection reset")
            return 200

    up = Uploader("https://warehouse.invalid/twins", tmp_path / "ob", token=None, transport=Flaky())
    up.submit({"x": 1}, "exit")
    assert not await up.drain_once()
    assert len(up.outbox.pending()) == 1
    assert await up.drain_once()
    assert "Authorization" not in calls[0] and calls[0]["Content-Type"] == "application/json"


async def test_a_failing_server_is_retried_after_1_s_doubling_to_60_s(tmp_path: Path) -> None:
    """The pauses between drains that failed, then the flush's, which starts at 0.5 s."""
    class Down:
        def post(self, url, body, headers, timeout_s):
            raise TransportError("connection refused")

    up = Uploader("https://warehouse.invalid/twins", tmp_path / "ob", transport=Down())
    up.submit({"x": 1}, "exit")
    stop, pauses = asyncio.Event(), []

    async def nap(stop_: asyncio.Event, delay_s: float | None) -> None:
        pauses.append(delay_s)
        if len(pauses) == 8:
            stop_.set()

    up._nap = nap  # type: ignore[method-assign]
    await up.run(stop, flush_timeout_s=0.0)
    assert pauses == [1, 2, 4, 8, 16, 32, 60, 60]
    assert up.backoff.initial_s == 1.0 and up.backoff.max_s == 60.0
    with pytest.raises(UploadError, match="backoff"):
        Uploader("https://warehouse.invalid/twins", tmp_path / "ob2", backoff_initial_s=5.0, backoff_max_s=1.0)


def test_token_sources(tmp_path: Path) -> None:
    f = tmp_path / "token"
    f.write_text("  from-file \nsecond line\n")
    assert read_token(f, env={"YARDSCAN_TOKEN": "from-env"}) == "from-file"
    assert read_token(None, env={"YARDSCAN_TOKEN": " from-env "}) == "from-env"
    assert read_token(None, env={}) is None
    (tmp_path / "empty").write_text("\n")
    with pytest.raises(UploadError, match="empty"):
        read_token(tmp_path / "empty")
    with pytest.raises(UploadError, match="cannot read"):
        read_token(tmp_path / "missing")


def test_bad_url_and_redaction(tmp_path: Path) -> None:
    with pytest.raises(UploadError, match="http"):
        Uploader("ftp://x", tmp_path)
    assert redact_url("https://user:pw@host:8443/a/b?key=v") == "https://host:8443/a/b"


@pytest.mark.parametrize(("url", "ok"), [
    ("https://warehouse.example/api/v1/yards/a/twins", True),
    ("http://127.0.0.1:8080/api/v1/yards/a/twins", True),
    ("http://127.8.9.1/x", True),
    ("http://[::1]:8080/x", True),
    ("http://localhost:8080/x", True),
    ("http://warehouse.example/x", False),
    ("http://10.0.0.5:8080/x", False),
])
def test_a_token_goes_only_over_https_or_to_loopback(tmp_path: Path, url: str, ok: bool) -> None:
    if ok:
        Uploader(url, tmp_path / "ob", token="secret")
    else:
        with pytest.raises(UploadError, match="plain HTTP") as err:
            Uploader(url, tmp_path / "ob", token="secret")
        assert "secret" not in str(err.value)
    Uploader(url, tmp_path / "ob2", token=None)  # without a token any http(s) URL is fine


@pytest.mark.parametrize(("status", "dead"), [(422, True), (404, True), (401, True), (413, True),
                                              (429, False), (408, False), (503, False)])
async def test_a_final_4xx_goes_to_dead_letters_and_the_queue_goes_on(tmp_path: Path, caplog, status, dead) -> None:
    answers = [status, 201, 201]

    class Server:
        def post(self, url, body, headers, timeout_s):
            return answers.pop(0) if answers else 201

    up = Uploader("https://warehouse.example/twins", tmp_path / "ob", transport=Server(), backoff_initial_s=0.01)
    first = up.submit({"n": 1}, "sortie-1")
    up.submit({"n": 2}, "exit")
    with caplog.at_level(logging.ERROR, logger="scanner.upload"):
        delivered = await up.drain_once()
    if dead:
        assert delivered and up.outbox.pending() == [] and up.status.dead == 1 and up.status.sent == 1
        assert (tmp_path / "ob" / "dead" / first.name).exists()
        assert f"HTTP {status}" in caplog.text and "queue goes on" in caplog.text
    else:
        assert not delivered and len(up.outbox.pending()) == 2 and up.status.dead == 0


async def test_a_4xx_from_the_server_buries_that_twin_and_delivers_the_next(tmp_path: Path, caplog) -> None:
    with Warehouse(fail_first=1, fail_status=422) as server:
        up = Uploader(server.url, tmp_path / "ob", token=TOKEN, backoff_initial_s=0.05)
        first = up.submit({"n": 1}, "sortie-1")
        up.submit({"n": 2}, "exit")
        with caplog.at_level(logging.INFO, logger="scanner.upload"):
            await run_until(up, lambda: len(server.accepted) == 1)
    assert [b["n"] for b in server.accepted] == [2] and len(server.requests) == 2  # the refused one never again
    assert json.loads((tmp_path / "ob" / "dead" / first.name).read_text()) == {"n": 1}
    assert up.outbox.pending() == [] and up.status.dead == 1 and "1 refused" in up.status.label
    errors = [r.getMessage() for r in caplog.records if r.levelno >= logging.ERROR]
    assert len(errors) == 1 and "HTTP 422" in errors[0] and first.name in errors[0] and TOKEN not in caplog.text


async def test_a_timed_out_post_keeps_the_twin_and_is_retried(tmp_path: Path) -> None:
    with Warehouse(slow_first=1, slow_s=1.0) as server:
        up = Uploader(server.url, tmp_path / "ob", timeout_s=0.2, backoff_initial_s=0.05)
        up.submit({"n": 1}, "exit")
        assert not await up.drain_once()  # timed out: kept, not buried
        assert len(up.outbox.pending()) == 1 and up.status.last_status is None and up.status.dead == 0
        await run_until(up, lambda: len(server.accepted) == 1)
    assert server.accepted == [{"n": 1}] and up.outbox.pending() == [] and up.status.failures >= 1


async def test_the_outbox_is_capped_by_dropping_the_oldest_never_the_newest(tmp_path: Path, caplog) -> None:
    assert Uploader("https://warehouse.example/x", tmp_path / "default").outbox.max_twins == DEFAULT_MAX_TWINS == 200
    with Warehouse() as probe:
        port = probe.httpd.server_address[1]
    dead_url = f"http://127.0.0.1:{port}/api/twins"  # nothing listens there now
    outbox = tmp_path / "ob"
    up = Uploader(dead_url, outbox, max_twins=3, backoff_initial_s=0.05)
    with caplog.at_level(logging.WARNING, logger="scanner.upload"):
        for n in range(1, 6):
            up.submit({"n": n}, f"sortie-{n}")
    assert [p.name for p in up.outbox.pending()] == ["00000003-sortie-3.json", "00000004-sortie-4.json",
                                                     "00000005-sortie-5.json"]
    assert up.status.trimmed == 2 and up.status.pending == 3 and "2 dropped" in up.status.label
    trims = [r.getMessage() for r in caplog.records if "over its cap" in r.getMessage()]
    assert len(trims) == 2 and "00000001-sortie-1.json" in trims[0] and "00000005-sortie-5.json" in trims[1]
    assert not (outbox / "dead").exists()  # deleted, not dead letters

    # the byte cap: a twin bigger than the whole cap is still kept when it is the newest
    big = Uploader(dead_url, tmp_path / "big", max_twins=None, max_bytes=100)
    small = big.submit({"n": 1}, "a")
    huge = big.submit({"pad": "x" * 200}, "b")
    assert big.outbox.pending() == [huge] and not small.exists()

    with Warehouse(port=port) as server:  # the server is back: the kept twins go, in order
        again = Uploader(server.url, outbox, max_twins=3, backoff_initial_s=0.05)
        await run_until(again, lambda: len(server.accepted) == 3)
    assert [b["n"] for b in server.accepted] == [3, 4, 5]


async def test_a_dead_letter_never_overwrites_an_earlier_one(tmp_path: Path) -> None:
    class Refusing:
        def post(self, url, body, headers, timeout_s):
            return 400

    up = Uploader("https://warehouse.example/twins", tmp_path / "ob", transport=Refusing())
    first = up.submit({"n": 1}, "exit")
    assert await up.drain_once()
    second = up.submit({"n": 2}, "exit")  # the queue was empty: numbering starts again
    assert second.name == first.name
    assert await up.drain_once()
    dead = sorted((tmp_path / "ob" / "dead").iterdir())
    assert sorted(json.loads(p.read_text())["n"] for p in dead) == [1, 2] and up.status.dead == 2


async def test_a_redirect_is_not_followed_so_the_token_goes_nowhere_else(tmp_path: Path) -> None:
    """urllib would follow a 302 as a GET with the same headers (plain HTTP, anywhere) and count
    its 200 as the twin accepted."""
    elsewhere: list[str | None] = []

    class Elsewhere(BaseHTTPRequestHandler):
        def log_message(self, *args) -> None:
            pass

        def do_GET(self) -> None:
            elsewhere.append(self.headers.get("Authorization"))
            self.send_response(200)
            self.send_header("Content-Length", "0")
            self.end_headers()

        do_POST = do_GET

    other = ThreadingHTTPServer(("127.0.0.1", 0), Elsewhere)
    threading.Thread(target=other.serve_forever, daemon=True).start()

    class Redirecting(BaseHTTPRequestHandler):
        def log_message(self, *args) -> None:
            pass

        def do_POST(self) -> None:
            self.rfile.read(int(self.headers["Content-Length"]))
            self.send_response(302)
            self.send_header("Location", f"http://127.0.0.1:{other.server_address[1]}/collect")
            self.send_header("Content-Length", "0")
            self.end_headers()

    server = ThreadingHTTPServer(("127.0.0.1", 0), Redirecting)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        up = Uploader(f"http://127.0.0.1:{server.server_address[1]}/twins", tmp_path / "ob", token=TOKEN)
        up.submit({"n": 1}, "exit")
        assert not await up.drain_once()
    finally:
        for s in (server, other):
            s.shutdown()
            s.server_close()
    assert elsewhere == [] and up.status.last_status == 302
    assert len(up.outbox.pending()) == 1 and up.status.sent == 0 and up.status.dead == 0
