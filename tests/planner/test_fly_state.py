"""Flight state transitions, atomic persistence, and the flight log."""

from __future__ import annotations

import json
import os

import pytest

from planner import flight_state as fs
from planner.model import Route
from tests.planner.fly_fixtures import small_plan
from yardcore.flight_log import FlightLog, read_flight_log


def _fresh():
    plan = small_plan()
    return plan, fs.initial_state("abc", plan.route, plan.sorties)


def test_a_sortie_runs_through_its_phases():
    plan, state = _fresh()
    assert [s.number for s in state.pending] == [1, 2, 3] and not state.finished
    state = fs.start_sortie(state, "fp", 0.0, 1.0)
    assert state.active.sortie.number == 1 and len(state.pending) == 2
    with pytest.raises(ValueError):
        fs.start_sortie(state, "fp", 0.0, 1.0)
    state = fs.set_phase(fs.set_phase(state, "armed"), "flying")
    state = fs.reach(state, 3)
    assert fs.reach(state, 2) is state  # progress never goes back
    with pytest.raises(ValueError):
        fs.reach(state, len(plan.sorties[0].waypoints))
    state = fs.reach(state, len(plan.sorties[0].waypoints) - 1)
    assert fs.active_complete(state)
    state = fs.finish_sortie(state, 3.5, 420.0)
    assert state.active is None and state.done[0].complete
    assert state.totals == {"energy_used_wh": 3.5, "length_m": 420.0, "sorties_flown": 1,
                            "replans": 0}
    assert [s.number for s in state.pending] == [2, 3]


def test_a_replan_replaces_the_pending_sorties_and_the_route():
    plan, state = _fresh()
    state = fs.start_sortie(state, "fp", 0.0, 1.0)
    state = fs.set_phase(fs.reach(state, 2), "returning", rtl_reason="low_battery")
    new = plan.sorties[1:]  # stand-ins for the replanned remainder
    rest = Route(plan.route.waypoints[5:])
    state = fs.finish_sortie(state, 3.0, 300.0, replanned=(rest, new))
    assert not state.done[0].complete
    assert [s.number for s in state.pending] == [2, 3]
    assert all(s.origin == "replan" for s in state.pending)
    assert state.route == rest.waypoints and state.next_number == 4


def test_restart_active_puts_the_sortie_back():
    _, state = _fresh()
    started = fs.start_sortie(state, "fp", 0.0, 1.0)
    back = fs.restart_active(started)
    assert back.active is None and back.pending == state.pending


def test_state_round_trips_through_its_file(tmp_path):
    plan, state = _fresh()
    state = fs.reach(fs.start_sortie(state, "fp", 1.25, 0.97), 4)
    path = tmp_path / "flight-state.json"
    fs.save_state(path, state)
    assert fs.load_state(path) == state
    assert os.listdir(tmp_path) == ["flight-state.json"]  # no temp file left behind
    assert fs.load_state(tmp_path / "missing.json") is None


@pytest.mark.parametrize("text, match", [
    ("{not json", "not JSON"),
    ('{"schema": "something/else"}', "not a yardscan.flight-state/1"),
    ('{"schema": "yardscan.flight-state/1", "plan_id": "x"}', "malformed"),
])
def test_bad_state_files_raise_one_clear_error(tmp_path, text, match):
    path = tmp_path / "s.json"
    path.write_text(text)
    with pytest.raises(fs.FlightStateError, match=match):
        fs.load_state(path)


def test_flight_log_appends_lines_and_skips_a_torn_tail(tmp_path):
    path = tmp_path / "flight-log.jsonl"
    with FlightLog(path) as log:
        log.write("sortie_start", sortie=1, seq_to_waypoint=[None, None, 0, 1])
        log.write("item_reached", sortie=1, seq=2, waypoint=0)
    with open(path, "a") as f:
        f.write('{"event": "item_rea')  # a kill mid-write
    events = read_flight_log(path)
    assert [e["event"] for e in events] == ["sortie_start", "item_reached"]
    assert events[0]["seq_to_waypoint"] == [None, None, 0, 1]
    assert all("t_unix" in e for e in events)
    json.loads(path.read_text().splitlines()[0])
