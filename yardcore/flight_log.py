"""`flight-log.jsonl`: one JSON object per line for every flight event, appended as it happens.

The scanner daemon and the report read it to map MAVLink mission sequence numbers back to plan
waypoints: every `sortie_start` line carries `seq_to_waypoint`, the list that gives, for each
mission item of the uploaded sortie, the index of the plan waypoint it flies (`null` for the
takeoff, speed, inserted transit and RTL items), and every `item_reached` line repeats the
mapping for its own item. Waypoint indices are `route_index` values, i.e. positions in the
planner's full ordered route, so they stay valid across replanned sorties.

Events (field `event`), each with `t_unix` (wall clock) and `vehicle_time_s` where known:

* `sortie_start` — `sortie` (1-based flight sortie number), `of` (sorties known so far),
  `origin` ("plan" | "replan" | "resume"), `plan_sortie` (index in plan.json or null),
  `items`, `seq_to_waypoint`, `battery`;
* `item_reached` — `sortie`, `seq`, `waypoint` (route index or null), `kind`, `swath`, `lat`,
  `lon`, `battery`;
* `rtl` — `sortie`, `reason` ("low_battery" | "operator" | "vehicle"), `last_waypoint`,
  `last_full_swath`, `need_wh`, `remaining_wh`, `energy_scale`;
* `landing` — `sortie`, `complete` (bool), `energy_used_wh`, `battery`;
* `charge` — `from`, `to` (battery fractions), `duration_s`;
* `replan` — `sorties` (how many new sorties the remainder became), `from_waypoint`;
* `link` — `up` (bool);
* `flight_end` — `complete` (bool), `reason`.

Lines are flushed and fsynced one by one, so a killed process loses at most the line being
written; readers skip a torn last line.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any

FLIGHT_LOG_NAME = "flight-log.jsonl"


class FlightLog:
    """An append-only event log. Use as a context manager, or call `close`."""

    def __init__(self, path: Path) -> None:
        self.path = path
        path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(path, "a", encoding="utf-8")  # noqa: SIM115 — closed in close()

    def write(self, event: str, **fields: Any) -> dict[str, Any]:
        record = {"event": event, "t_unix": round(time.time(), 3), **fields}
        self._file.write(json.dumps(record, separators=(",", ":"), allow_nan=False) + "\n")
        self._file.flush()
        os.fsync(self._file.fileno())
        return record

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> FlightLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_flight_log(path: Path) -> list[dict[str, Any]]:
    """Every complete event in `path`, in order; a torn final line is skipped."""
    if not path.exists():
        return []
    events = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            events.append(json.loads(line))
        except ValueError:
            continue
    return events


class FlightLogTail:
    """Follows a flight log being written: each `read_new()` returns the events appended since.

    A line still being written (no newline yet) waits for its end; a line that is not a JSON
    object is skipped. A log that does not exist yet reads as empty.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self._offset = 0
        self._pending = b""

    def read_new(self) -> list[dict[str, Any]]:
        try:
            with self.path.open("rb") as f:
                f.seek(self._offset)
                chunk = f.read()
        except FileNotFoundError:
            return []
        self._offset += len(chunk)
        lines = (self._pending + chunk).split(b"\n")
        self._pending = lines.pop()
        events = []
        for line in lines:
            try:
                event = json.loads(line)
            except ValueError:
                continue
            if isinstance(event, dict):
                events.append(event)
        return events
