"""The one atomic writer: the file is synced, renamed into place, and the folder synced after."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest

from yardcore import atomic_io


def test_write_syncs_the_file_then_the_folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    synced: list[str] = []
    real_fsync = os.fsync

    def spy(fd: int) -> None:
        synced.append("dir" if stat.S_ISDIR(os.fstat(fd).st_mode) else "file")
        real_fsync(fd)

    monkeypatch.setattr(atomic_io.os, "fsync", spy)
    target = tmp_path / "sub" / "twin.json"
    atomic_io.write_json_atomic(target, {"a": 1})
    assert synced == ["file", "dir"]
    assert target.read_text() == '{\n "a": 1\n}\n'
    assert [p.name for p in target.parent.iterdir()] == ["twin.json"]  # no temp file left


def test_a_failed_write_leaves_the_old_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    target = tmp_path / "state.json"
    atomic_io.write_text_atomic(target, "old")

    def full_disk(fd: int) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(atomic_io.os, "fsync", full_disk)
    with pytest.raises(OSError):
        atomic_io.write_text_atomic(target, "new")
    assert target.read_text() == "old" and [p.name for p in tmp_path.iterdir()] == ["state.json"]
