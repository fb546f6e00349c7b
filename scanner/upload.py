"""Upload twins to the warehouse system through a durable outbox.

Every twin handed to `Uploader.submit` is first written atomically into the outbox folder
(``NNNNNNNN-<reason>.json``, in submission order); `Uploader.run` then POSTs the oldest file as
``application/json`` with ``Authorization: Bearer <token>`` and deletes it only once the server
answers 2xx. A refused connection, a timeout, a 5xx, 408 or 429 keeps the file and retries it
(so does a 3xx, which is never followed: the token must not go where a redirect points)
with exponential backoff (`yardcore.retry.Backoff`: `backoff_initial_s` doubling up to
`backoff_max_s`). Any other 4xx
is the server's final word on that twin (a bad token, an unknown yard, a schema violation):
the file moves to ``dead/`` in the outbox with one error line and the queue goes on, so one
refused twin never holds back the ones after it.
A restarted uploader finds the files left in the outbox and drains them first, so an accepted
twin is never lost and never reordered.

The outbox is capped (`DEFAULT_MAX_TWINS` files, `DEFAULT_MAX_BYTES` bytes, whichever is
reached first), so weeks without a reachable server cannot fill the companion computer's disk:
when a new twin takes it over the cap, the oldest queued twins are deleted, with one warning
line, until it fits again. The newest twin is always kept, even if it alone is over the byte
cap. Deleting loses little: the daemon's twin is cumulative (every snapshot holds all the
evidence of the earlier ones), so the newest queued twin carries what the deleted ones did.

The token is kept out of every log line, repr and exception message. The HTTP layer is a
`Transport` (default: `UrllibTransport`, the standard library's ``urllib.request``) so tests
and other transports can be injected.
"""

from __future__ import annotations

import asyncio
import ipaddress
import json
import logging
import os
import re
import time
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from scanner.errors import BadParameter
from yardcore.atomic_io import write_bytes_atomic
from yardcore.retry import Backoff

log = logging.getLogger(__name__)

OUTBOX_NAME = re.compile(r"^(\d{8})-[a-z0-9-]+\.json$")
TOKEN_ENV = "YARDSCAN_TOKEN"
DEAD_LETTER = "dead"
STOP_POLL_S = 0.2
# At exit the flush has seconds, not minutes: it starts retrying after at most half a second.
FLUSH_FIRST_RETRY_S = 0.5
DEFAULT_MAX_TWINS = 200
DEFAULT_MAX_BYTES = 1 << 30  # 1 GiB: ~90 twins of 1,000 products (11 MB each), 200 of anything smaller


class UploadError(BadParameter):
    """The uploader cannot be set up (bad URL, unreadable token file, unusable outbox)."""


class TransportError(UploadError):
    """One POST did not reach a server answer (refused, reset, timed out)."""


class Transport(Protocol):
    def post(self, url: str, body: bytes, headers: Mapping[str, str], timeout_s: float) -> int:
        """POST `body` and return the HTTP status; raise TransportError if no answer came back."""


class _NoRedirects(urllib.request.HTTPRedirectHandler):
    """Answer a 3xx with its status instead of following it: urllib would re-send the headers,
    bearer token included, to wherever the ``Location`` points (plain HTTP to anywhere, too), and
    turn the POST into a GET whose 200 would count as the twin accepted."""

    def redirect_request(self, req, fp, code, msg, headers, newurl):
        return None


class UrllibTransport:
    """POST with ``urllib.request``; any HTTP status (a redirect too, never followed) is
    returned, network failures raise."""

    _opener = urllib.request.build_opener(_NoRedirects)

    def post(self, url: str, body: bytes, headers: Mapping[str, str], timeout_s: float) -> int:
        request = urllib.request.Request(url, data=body, headers=dict(headers), method="POST")
        try:
            with self._opener.open(request, timeout=timeout_s) as response:
                response.read()
                return int(response.status)
        except urllib.error.HTTPError as exc:
            exc.close()
            return int(exc.code)
        except (urllib.error.URLError, OSError, TimeoutError) as exc:
            reason = getattr(exc, "reason", exc)
            raise TransportError(str(reason)) from None


def read_token(token_file: str | os.PathLike[str] | None, env: Mapping[str, str] = os.environ) -> str | None:
    """The bearer token: the first line of `token_file` if given, else ``$YARDSCAN_TOKEN``, else None."""
    if token_file is not None:
        try:
            text = Path(token_file).read_text(encoding="utf-8")
        except OSError as exc:
            raise UploadError(f"cannot read token file {token_file}: {exc.strerror}") from None
        token = text.strip().splitlines()[0].strip() if text.strip() else ""
        if not token:
            raise UploadError(f"token file {token_file} is empty")
        return token
    token = env.get(TOKEN_ENV, "").strip()
    return token or None


def check_upload_url(url: str, token: str | None = None) -> str:
    """`url` if usable; with a `token`, only HTTPS or plain HTTP to a loopback address, so a
    bearer token never crosses a network in the clear."""
    if not re.match(r"^https?://[^/\s]+", url):
        raise UploadError(f"--upload needs an http:// or https:// URL, got {url!r}")
    if token and urllib.parse.urlsplit(url).scheme == "http" and not is_loopback_host(urllib.parse.urlsplit(url).hostname):
        raise UploadError(f"refusing to send the upload token over plain HTTP to {redact_url(url)}: "
                          "use https://, or http:// to a loopback address (127.0.0.1, ::1, localhost)")
    return url


def is_loopback_host(host: str | None) -> bool:
    """Whether `host` (a name or an address, as in a URL) is this machine's loopback."""
    if host is None:
        return False
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def redact_url(url: str) -> str:
    """The URL without user:password and without the query string, for logs."""
    scheme, _, rest = url.partition("://")
    host, slash, path = rest.partition("/")
    host = host.rsplit("@", 1)[-1]
    return f"{scheme}://{host}{slash}{path.split('?', 1)[0]}"


class Outbox:
    """A folder of payloads waiting for upload, oldest first, at most `max_twins` files and
    `max_bytes` bytes (None: no limit) once a `put` has trimmed it."""

    def __init__(self, folder: Path, *, max_twins: int | None = DEFAULT_MAX_TWINS,
                 max_bytes: int | None = DEFAULT_MAX_BYTES) -> None:
        if max_twins is not None and max_twins < 1:
            raise UploadError(f"the outbox must hold at least one twin, got max_twins = {max_twins}")
        if max_bytes is not None and max_bytes < 1:
            raise UploadError(f"the outbox byte cap must be positive, got max_bytes = {max_bytes}")
        self.folder = folder
        self.max_twins = max_twins
        self.max_bytes = max_bytes
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UploadError(f"cannot create outbox {folder}: {exc.strerror}") from None

    def pending(self) -> list[Path]:
        return sorted(p for p in self.folder.iterdir() if OUTBOX_NAME.match(p.name))

    def bury(self, path: Path) -> Path | None:
        """Move a refused payload to the ``dead/`` folder beside the queue (kept, never retried).

        An earlier dead letter of the same name (the numbering restarts once the queue is empty)
        is kept: the new one gets a suffix. None if `path` was already gone (trimmed by `put`)."""
        dead = self.folder / DEAD_LETTER
        dead.mkdir(exist_ok=True)
        target = dead / path.name
        n = 1
        while target.exists():
            n += 1
            target = dead / f"{path.stem}.{n}{path.suffix}"
        try:
            os.replace(path, target)
        except FileNotFoundError:
            return None
        return target

    def put(self, body: bytes, reason: str) -> tuple[Path, list[Path]]:
        """Queue `body` as the newest file; then trim the oldest while over the cap. Returns
        the new file and the files deleted to make room (oldest first)."""
        files = self.pending()
        seq = int(OUTBOX_NAME.match(files[-1].name).group(1)) + 1 if files else 1
        label = re.sub(r"[^a-z0-9-]+", "-", reason.lower()).strip("-") or "twin"
        path = self.folder / f"{seq:08d}-{label[:40]}.json"
        write_bytes_atomic(path, body)
        return path, self._trim(keep=path)

    def _trim(self, keep: Path) -> list[Path]:
        """Delete the oldest queued files until the queue is within both caps; never `keep`."""
        sizes: dict[Path, int] = {}
        for p in self.pending():
            try:
                sizes[p] = p.stat().st_size
            except FileNotFoundError:  # sent meanwhile
                continue
        count, total = len(sizes), sum(sizes.values())
        removed: list[Path] = []
        for p, size in sizes.items():  # oldest first
            over = ((self.max_twins is not None and count > self.max_twins)
                    or (self.max_bytes is not None and total > self.max_bytes))
            if not over or p == keep:
                break
            p.unlink(missing_ok=True)
            removed.append(p)
            count -= 1
            total -= size
        return removed


def is_final_refusal(status: int) -> bool:
    """A 4xx the server will give again however often the same twin is sent (bad token, unknown
    yard, schema violation, too large). 408 and 429 mean "later", so they are retried."""
    return 400 <= status < 500 and status not in (408, 425, 429)


@dataclass
class UploadStatus:
    sent: int = 0
    dead: int = 0
    failures: int = 0
    pending: int = 0
    trimmed: int = 0  # deleted unsent because the outbox was over its cap
    last_status: int | None = None

    @property
    def label(self) -> str:
        refused = f", {self.dead} refused" if self.dead else ""
        if self.trimmed:
            refused += f", {self.trimmed} dropped (outbox full)"
        if self.pending == 0:
            return ("ok" if self.sent else "idle") + refused
        return f"{self.pending} queued{refused}"


class Uploader:
    """POSTs outbox files in order until each is accepted; `submit` adds one, `run` drains."""

    def __init__(
        self,
        url: str,
        outbox_dir: Path,
        *,
        token: str | None = None,
        transport: Transport | None = None,
        timeout_s: float = 10.0,
        backoff_initial_s: float = 1.0,
        backoff_max_s: float = 60.0,
        max_twins: int | None = DEFAULT_MAX_TWINS,
        max_bytes: int | None = DEFAULT_MAX_BYTES,
    ) -> None:
        self.url = check_upload_url(url, token)
        self.outbox = Outbox(outbox_dir, max_twins=max_twins, max_bytes=max_bytes)
        self._token = token
        self.transport: Transport = transport or UrllibTransport()
        self.timeout_s = timeout_s
        try:
            self.backoff = Backoff(backoff_initial_s, backoff_max_s)
        except ValueError as exc:
            raise UploadError(str(exc)) from None
        self.status = UploadStatus(pending=len(self.outbox.pending()))
        self._wake = asyncio.Event()
        self._failing = False

    def __repr__(self) -> str:
        return f"Uploader({redact_url(self.url)!r}, outbox={str(self.outbox.folder)!r})"

    def submit(self, twin: Mapping[str, Any], reason: str) -> Path:
        """Queue `twin` durably for upload; returns its outbox file. Over the outbox's cap, the
        oldest queued twins are deleted (one warning line); the new one never is. An OSError
        (disk full) propagates: nothing was queued."""
        body = json.dumps(twin, separators=(",", ":"), allow_nan=False).encode("utf-8")
        path, trimmed = self.outbox.put(body, reason)
        if trimmed:
            self.status.trimmed += len(trimmed)
            caps = " and ".join(c for c in (
                f"{self.outbox.max_twins} twins" if self.outbox.max_twins is not None else "",
                f"{self.outbox.max_bytes / 1e6:.0f} MB" if self.outbox.max_bytes is not None else "") if c)
            log.warning("upload: outbox %s over its cap of %s: deleted the %d oldest unsent twin(s) "
                        "(%s … %s); the newest, %s, holds their evidence too", self.outbox.folder, caps,
                        len(trimmed), trimmed[0].name, trimmed[-1].name, path.name)
        self.status.pending = len(self.outbox.pending())
        self._wake.set()
        return path

    async def run(self, stop: asyncio.Event, *, flush_timeout_s: float = 10.0) -> None:
        """Drain the outbox until `stop`; then keep trying for `flush_timeout_s` before returning."""
        failures = 0  # drains in a row that left the outbox non-empty
        while not stop.is_set():
            if await self.drain_once():
                failures = 0
                await self._nap(stop, None)
            else:
                failures += 1
                await self._nap(stop, self.backoff.delay_s(failures))
            self._wake.clear()
        await self.flush(flush_timeout_s)

    async def flush(self, timeout_s: float) -> bool:
        """Try to empty the outbox within `timeout_s`; True if it is empty."""
        deadline = time.monotonic() + timeout_s
        backoff = Backoff(min(self.backoff.initial_s, FLUSH_FIRST_RETRY_S), self.backoff.max_s)
        failures = 0
        while self.outbox.pending():
            if await self.drain_once():
                continue
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                log.warning("upload: %d twin(s) left in the outbox %s; a restart will send them",
                            len(self.outbox.pending()), self.outbox.folder)
                return False
            failures += 1
            await asyncio.sleep(min(backoff.delay_s(failures), remaining))
        return True

    async def drain_once(self) -> bool:
        """POST pending files oldest first; True if the outbox ended up empty."""
        for path in self.outbox.pending():
            try:
                body = path.read_bytes()
            except FileNotFoundError:
                continue
            status = await asyncio.to_thread(self._post, body)
            self.status.last_status = status
            if status is not None and 200 <= status < 300:
                path.unlink(missing_ok=True)
                self.status.sent += 1
                self.status.pending = len(self.outbox.pending())
                if self._failing:
                    log.warning("upload to %s recovered", redact_url(self.url))
                    self._failing = False
                log.info("uploaded %s to %s (HTTP %d)", path.name, redact_url(self.url), status)
                continue
            if status is not None and is_final_refusal(status):
                dead = self.outbox.bury(path)
                self.status.dead += 1
                self.status.pending = len(self.outbox.pending())
                log.error("upload of %s refused by %s with HTTP %d: moved to %s; the queue goes on",
                          path.name, redact_url(self.url), status,
                          dead if dead is not None else "nowhere (it had been dropped from the full outbox)")
                continue
            self.status.failures += 1
            self.status.pending = len(self.outbox.pending())
            return False
        return True

    async def _nap(self, stop: asyncio.Event, delay_s: float | None) -> None:
        """Sleep until `submit` wakes us, `stop` is set, or `delay_s` passes (None: no limit)."""
        deadline = None if delay_s is None else time.monotonic() + delay_s
        while not stop.is_set() and not self._wake.is_set():
            remaining = STOP_POLL_S if deadline is None else deadline - time.monotonic()
            if remaining <= 0:
                return
            try:
                async with asyncio.timeout(min(remaining, STOP_POLL_S)):
                    await self._wake.wait()
            except TimeoutError:
                pass

    def _post(self, body: bytes) -> int | None:
        headers = {"Content-Type": "application/json", "User-Agent": "yardscan-daemon/1"}
        if self._token:
            headers["Authorization"] = f"Bearer {self._token}"
        try:
            status = self.transport.post(self.url, body, headers, self.timeout_s)
        except TransportError as exc:
            self._log_failure(f"no answer ({exc})")
            return None
        if not 200 <= status < 300:
            self._log_failure(f"HTTP {status}")
        return status

    def _log_failure(self, what: str) -> None:
        if not self._failing:
            log.warning("upload to %s failed: %s; kept in %s, retrying with backoff",
                        redact_url(self.url), what, self.outbox.folder)
            self._failing = True
