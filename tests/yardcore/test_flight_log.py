"""Following a flight log while `yard-plan fly` appends to it."""

from __future__ import annotations

from pathlib import Path

from yardcore.flight_log import FlightLogTail


def test_tail_returns_each_event_once_and_waits_for_a_torn_line(tmp_path: Path) -> None:
    path = tmp_path / "flight-log.jsonl"
    tail = FlightLogTail(path)
    assert tail.read_new() == []  # not written yet
    path.write_bytes(b'{"event": "sortie_start", "sortie": 1}\n{"event": "item_re')
    assert tail.read_new() == [{"event": "sortie_start", "sortie": 1}]
    with path.open("ab") as f:
        f.write(b'ached", "seq": 2}\nnot json\n[1, 2]\n')
    assert tail.read_new() == [{"event": "item_reached", "seq": 2}]
    assert tail.read_new() == []
