"""Durable snapshots: the one atomic writer fsyncs the file and then its folder, and a snapshot
that cannot be written (disk full through the daemon's writer seam, a folder that is not one)
or queued for upload is logged, shown on the status line and retried at the next tick while
scanning goes on; only at exit does a lost twin end the daemon with a ScannerError."""

from __future__ import annotations

import asyncio
import errno
import json
import logging
import os
import stat
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from scanner.daemon import Daemon
from scanner.daemon import write_twin as daemon_write_twin
from scanner.daemon_config import DaemonConfig, OutputConfig
from scanner.errors import ScannerError
from scanner.upload import Uploader
from tests.scanner.test_daemon import FakeCore, write_json

FRAMES = 30


def disk_full() -> OSError:
    return OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


class SlowSource:
    """`FRAMES` 8×8 frames at 50 fps; frame i shows product P(i % 5 + 1)."""

    live = False
    description = "slow source"

    def __init__(self, n: int = FRAMES, period_s: float = 0.02) -> None:
        self.n, self.period_s, self.i = n, period_s, 0

    def open(self) -> None:
        pass

    def read(self):
        if self.i >= self.n:
            return None
        time.sleep(self.period_s)
        self.i += 1
        return np.full((8, 8, 3), self.i % 5 + 1, np.uint8), None

    def close(self) -> None:
        pass


class FailingWriter:
    """The daemon's `write_twin` seam: raises ENOSPC for the first `fail_first` calls (all, if
    None), then writes."""

    def __init__(self, fail_first: int | None) -> None:
        self.fail_first = fail_first
        self.calls = 0

    def __call__(self, path: Path, twin: dict[str, Any]) -> None:
        self.calls += 1
        if self.fail_first is None or self.calls <= self.fail_first:
            raise disk_full()
        write_json(path, twin)


class Accepting:
    """An injected transport that accepts every twin (no socket)."""

    def __init__(self) -> None:
        self.bodies: list[dict] = []

    def post(self, url, body, headers, timeout_s):
        self.bodies.append(json.loads(body))
        return 201


def daemon(out: Path, writer, *, lines: list[str] | None = None, uploader: Uploader | None = None,
           frames: int = FRAMES) -> Daemon:
    config = DaemonConfig(OutputConfig(out, snapshot_s=0.05, status_s=0.01))
    return Daemon(config, SlowSource(frames), FakeCore(), write_twin=writer, uploader=uploader,
                  on_status=lines.append if lines is not None else None)


# ---- the one atomic writer ---------------------------------------------------------------------

def test_the_atomic_writer_fsyncs_the_file_then_its_folder(tmp_path: Path, monkeypatch) -> None:
    """Through the daemon's twin writer and the outbox alike (both use yardcore.atomic_io)."""
    out = tmp_path / "run" / "twin.json"
    synced: list[tuple[str, int, bytes | None]] = []
    real_fsync = os.fsync

    def spy(fd: int) -> None:
        st = os.fstat(fd)
        kind = "dir" if stat.S_ISDIR(st.st_mode) else "file"
        target = watched[0]
        synced.append((kind, st.st_ino, target.read_bytes() if target.exists() else None))
        real_fsync(fd)

    monkeypatch.setattr(os, "fsync", spy)
    watched = [out]
    daemon_write_twin(out, {"n": 1})
    up = Uploader("https://warehouse.example/twins", tmp_path / "run" / "ob", transport=Accepting())
    watched[0] = up.outbox.folder / "00000001-exit.json"
    up.submit({"n": 2}, "exit")
    for target, body in ((out, None), (watched[0], b'{"n":2}')):
        first, second = synced[:2]
        del synced[:2]
        # the data is synced in the temporary file, before the rename puts it in place ...
        assert first[0] == "file" and first[2] is None
        assert first[1] == target.stat().st_ino
        # ... then the folder, so the rename itself survives a power cut
        assert second[0] == "dir" and second[1] == target.parent.stat().st_ino
        assert second[2] is not None and (body is None or second[2] == body)
    assert json.loads(out.read_text()) == {"n": 1}


# ---- a snapshot that cannot be written -----------------------------------------------------------

async def test_a_full_disk_is_logged_once_retried_and_scanning_goes_on(tmp_path: Path, caplog) -> None:
    out = tmp_path / "twin.json"
    writer = FailingWriter(fail_first=4)
    lines: list[str] = []
    d = daemon(out, writer, lines=lines)
    with caplog.at_level(logging.DEBUG, logger="scanner.daemon"):
        async with asyncio.timeout(30):
            twin = await d.run(install_signals=False)
    assert d.state.counters.frames_processed == FRAMES  # the daemon did not end at the first failure
    assert writer.calls > 5 and d.state.snapshots_failed == 4
    assert json.loads(out.read_text()) == twin and twin["daemon"]["counters"]["frames_processed"] == FRAMES
    errors = [r for r in caplog.records if r.levelno >= logging.ERROR]
    assert len(errors) == 1 and "No space left on device" in errors[0].getMessage()
    assert "scanning goes on" in errors[0].getMessage() and str(out) in errors[0].getMessage()
    assert any("again, after 4 failed" in r.getMessage() for r in caplog.records)
    failing = [line for line in lines if "last snapshot failed: No space left on device" in line]
    assert failing and lines[-1] not in failing  # said while failing, gone once a snapshot is written
    assert d.state.snapshot_error is None


async def test_a_folder_that_cannot_hold_the_twin_heals_at_the_next_tick(tmp_path: Path, caplog) -> None:
    """The real writer: the twin's folder is a plain file (as root, a read-only folder would not
    stop the write), replaced by a folder while the daemon runs."""
    blocker = tmp_path / "state"
    blocker.write_text("not a folder")
    out = blocker / "twin.json"
    lines: list[str] = []

    def show(line: str) -> None:
        lines.append(line)
        if "last snapshot failed" in line and blocker.is_file():
            blocker.unlink()
            blocker.mkdir()

    d = Daemon(DaemonConfig(OutputConfig(out, snapshot_s=0.05, status_s=0.01)), SlowSource(), FakeCore(),
               write_twin=daemon_write_twin, on_status=show)
    with caplog.at_level(logging.WARNING, logger="scanner.daemon"):
        async with asyncio.timeout(30):
            twin = await d.run(install_signals=False)
    assert d.state.snapshots_failed >= 1 and d.state.counters.frames_processed == FRAMES
    assert json.loads(out.read_text()) == twin
    assert sum("cannot write the twin" in r.getMessage() for r in caplog.records) == 1


async def test_the_exit_snapshot_waits_for_a_periodic_one_still_being_written(tmp_path: Path) -> None:
    """The first periodic write takes longer than the rest of the run: the exit snapshot must
    land after it, so the twin on disk is the final one, not the older one written last."""
    out = tmp_path / "twin.json"
    calls: list[int] = []

    def slow_first_write(path: Path, twin: dict[str, Any]) -> None:
        calls.append(twin["daemon"]["frame_index"])
        if len(calls) == 1:
            time.sleep(0.5)  # the 10 frames (0.2 s) end meanwhile and the exit snapshot starts
        write_json(path, twin)

    d = Daemon(DaemonConfig(OutputConfig(out, snapshot_s=0.05)), SlowSource(10), FakeCore(),
               write_twin=slow_first_write)
    async with asyncio.timeout(30):
        twin = await d.run(install_signals=False)
    assert len(calls) == 2 and calls[0] < calls[1] == 10
    assert json.loads(out.read_text()) == twin


async def test_a_final_twin_that_cannot_be_written_ends_the_run_with_one_line(tmp_path: Path) -> None:
    out = tmp_path / "twin.json"
    transport = Accepting()
    up = Uploader("https://warehouse.example/twins", tmp_path / "ob", transport=transport,
                  backoff_initial_s=0.01)
    d = daemon(out, FailingWriter(fail_first=None), uploader=up, frames=5)
    with pytest.raises(ScannerError, match="could not be written to .*No space left on device") as err:
        async with asyncio.timeout(30):
            await d.run(install_signals=False)
    assert "\n" not in str(err.value) and not out.exists()
    # the outbox is on another disk here: the final twin still reached the warehouse
    assert [b["daemon"]["counters"]["frames_processed"] for b in transport.bodies] == [5]


async def test_an_upload_that_cannot_be_queued_goes_with_the_next_snapshot(tmp_path: Path, monkeypatch,
                                                                          caplog) -> None:
    import scanner.upload

    real = scanner.upload.write_bytes_atomic
    calls = []

    def outbox_writer(path, data) -> None:
        calls.append(path)
        if len(calls) <= 2:
            raise disk_full()
        real(path, data)

    monkeypatch.setattr(scanner.upload, "write_bytes_atomic", outbox_writer)
    up = Uploader("https://warehouse.example/twins", tmp_path / "ob", transport=Accepting())
    d = daemon(tmp_path / "twin.json", write_json, uploader=up)
    with caplog.at_level(logging.WARNING, logger="scanner.daemon"):
        await d._snapshot("sortie-1")  # the disarm edge's snapshot: the outbox's disk is full
        await d._snapshot(None)  # still full: the upload stays due, logged only once
        assert up.outbox.pending() == [] and d.state.upload_due == "sortie-1"
        await d._snapshot(None)
    assert [p.name for p in up.outbox.pending()] == ["00000001-sortie-1.json"]
    assert d.state.upload_due is None and (tmp_path / "twin.json").exists()
    messages = [r.getMessage() for r in caplog.records]
    assert sum("cannot queue the twin for upload" in m for m in messages) == 1
    assert any("is queued now" in m for m in messages)
    d._core_thread.shutdown(wait=True)


async def test_a_final_twin_that_cannot_be_queued_ends_the_run(tmp_path: Path, monkeypatch) -> None:
    import scanner.upload

    def outbox_writer(path, data) -> None:
        raise disk_full()

    monkeypatch.setattr(scanner.upload, "write_bytes_atomic", outbox_writer)
    up = Uploader("https://warehouse.example/twins", tmp_path / "ob", transport=Accepting())
    out = tmp_path / "twin.json"
    d = daemon(out, write_json, uploader=up, frames=5)
    with pytest.raises(ScannerError, match="could not be queued for upload"):
        async with asyncio.timeout(30):
            await d.run(install_signals=False)
    assert json.loads(out.read_text())["daemon"]["counters"]["frames_processed"] == 5  # written, not queued
