"""The executor against a fake vehicle behind the `Vehicle` Protocol: upload checks, dry run,
arming failures and the resume of a sortie that never took off; and its flown track."""

from __future__ import annotations

import dataclasses
import time

import pytest

from planner import flight_state as fs
from planner.errors import UploadRejected, VehicleError
from planner.fly import Flight, FlownTrack, FlyOptions, NullProgress, StopControl
from planner.mission import MissionItem
from planner.vehicle import TrackSample, VehicleStatus
from tests.planner.fly_fixtures import small_plan
from yardcore.flight_log import FlightLog, read_flight_log


class MissionStarted(Exception):
    pass


class FakeVehicle:
    """A vehicle on the ground at the dock, ready and charged; it records what it is asked."""

    def __init__(self, plan, corrupt_readback: bool = False, refuse_arm: bool = False,
                 upload_timeouts: int = 0, refuse_upload: bool = False,
                 start_denials: int = 0) -> None:
        lon, lat = plan.yard.dock_lonlat
        self._status = VehicleStatus(
            connected=True, landed_state="on_ground", flight_mode="hold", lat_deg=lat,
            lon_deg=lon, relative_alt_m=0.0, home_lat_deg=lat, home_lon_deg=lon, home_ok=True,
            global_position_ok=True, armable=True, battery_remaining=1.0,
            battery_consumed_wh=0.0, vehicle_time_s=100.0)
        self.mission: list[MissionItem] = []
        self.uploads = 0
        self.arm_calls = 0
        self.corrupt_readback = corrupt_readback
        self.refuse_arm = refuse_arm
        self.upload_timeouts = upload_timeouts  # the first this many uploads time out
        self.refuse_upload = refuse_upload
        self.start_denials = start_denials  # the first this many mission starts are refused
        self.start_calls = 0

    def status(self) -> VehicleStatus:
        # The vehicle clock runs on, so the warm-up margin passes.
        self._status = dataclasses.replace(self._status,
                                           vehicle_time_s=self._status.vehicle_time_s + 1.0)
        return dataclasses.replace(self._status, received_monotonic_s=time.monotonic())

    def take_reached(self) -> list[int]:
        return []

    def take_track(self) -> list[TrackSample]:
        return []

    async def wait_update(self, timeout_s: float) -> None:
        pass

    async def upload_mission(self, items) -> None:
        self.uploads += 1
        if self.uploads <= self.upload_timeouts:
            raise VehicleError("mission upload failed: TIMEOUT")
        if self.refuse_upload:
            raise UploadRejected("vehicle rejected the mission: INVALID_SEQUENCE")
        self.mission = list(items)

    async def download_mission(self) -> list[MissionItem]:
        if self.corrupt_readback and self.mission:
            bad = dataclasses.replace(self.mission[3], x=self.mission[3].x + 100)
            return self.mission[:3] + [bad] + self.mission[4:]
        return list(self.mission)

    async def import_qgc_plan(self, path: str) -> list[MissionItem]:
        raise AssertionError("no sortie-NN.plan files in these tests")

    async def get_param_float(self, name: str) -> float | None:
        return {"MIS_DIST_1WP": 900.0, "RTL_RETURN_ALT": 30.0}.get(name)

    async def arm(self) -> None:
        self.arm_calls += 1
        if self.refuse_arm:
            raise VehicleError("arm refused: COMMAND_DENIED")
        self._status = dataclasses.replace(self._status, armed=True)

    async def start_mission(self) -> None:
        self.start_calls += 1
        if self.start_calls <= self.start_denials:
            # As PX4 right after an upload; it disarms itself on the ground a while later.
            self._status = dataclasses.replace(self._status, armed=False)
            raise VehicleError("start mission refused: DENIED")
        raise MissionStarted  # what follows the take-off is not these tests' business

    async def hold(self) -> None:
        pass

    async def return_to_launch(self) -> None:
        pass


def _flight(tmp_path, vehicle, **options) -> Flight:
    plan = small_plan()
    flog = FlightLog(tmp_path / "flight-log.jsonl")
    return Flight(plan, "plan-id", vehicle, tmp_path / "flight-state.json", flog,
                  FlyOptions(tick_s=0.001, retry_s=0.01, **options), StopControl(), NullProgress())


async def test_a_mission_read_back_differently_is_rejected_before_arming(tmp_path):
    vehicle = FakeVehicle(small_plan(), corrupt_readback=True)
    with pytest.raises(UploadRejected, match="item 3: position differs"):
        await _flight(tmp_path, vehicle).run()
    assert vehicle.arm_calls == 0
    state = fs.load_state(tmp_path / "flight-state.json")
    assert state.active is None and len(state.pending) == 3


async def test_dry_run_checks_every_sortie_and_never_arms(tmp_path):
    vehicle = FakeVehicle(small_plan())
    summary = await _flight(tmp_path, vehicle, dry_run=True).run()
    assert summary.dry_run and vehicle.uploads == 3 and vehicle.arm_calls == 0
    assert not (tmp_path / "flight-state.json").exists()


@pytest.mark.parametrize("timeouts, uploads", [(2, 5), (3, 3)])
async def test_a_mission_upload_that_times_out_is_tried_three_times(tmp_path, timeouts, uploads):
    vehicle = FakeVehicle(small_plan(), upload_timeouts=timeouts)
    flight = _flight(tmp_path, vehicle, dry_run=True)
    if timeouts < 3:
        await flight.run()
    else:
        with pytest.raises(VehicleError, match="TIMEOUT"):
            await flight.run()
    assert vehicle.uploads == uploads and vehicle.arm_calls == 0
    retries = [e for e in read_flight_log(tmp_path / "flight-log.jsonl") if e["event"] == "upload_retry"]
    assert [e["attempt"] for e in retries] == [1, 2]
    assert all("TIMEOUT" in e["error"] for e in retries)


async def test_a_refused_mission_is_not_uploaded_again(tmp_path):
    vehicle = FakeVehicle(small_plan(), upload_timeouts=1, refuse_upload=True)
    with pytest.raises(UploadRejected, match="INVALID_SEQUENCE"):
        await _flight(tmp_path, vehicle, dry_run=True).run()
    assert vehicle.uploads == 2  # one retry after the timeout, none after the refusal
    assert [e["attempt"] for e in read_flight_log(tmp_path / "flight-log.jsonl")
            if e["event"] == "upload_retry"] == [1]


async def test_dry_run_from_a_later_sortie(tmp_path):
    vehicle = FakeVehicle(small_plan())
    await _flight(tmp_path, vehicle, dry_run=True).run(from_sortie=3)
    assert vehicle.uploads == 1
    assert vehicle.mission[3].x == _first_waypoint_x(small_plan(), 2)


def _first_waypoint_x(plan, k: int) -> int:
    from planner.mission import sortie_mission_items

    s = plan.sorties[k]
    items = sortie_mission_items(s, plan.yard.frame, plan.yard.dock_xy, plan.speed_m_s,
                                 plan.altitude_m)
    return items[3].x


async def test_arming_refused_keeps_the_sortie_and_a_restart_flies_it_again(tmp_path):
    vehicle = FakeVehicle(small_plan(), refuse_arm=True)
    with pytest.raises(VehicleError, match="arm refused"):
        await _flight(tmp_path, vehicle).run()
    assert vehicle.arm_calls == 3  # retried
    state = fs.load_state(tmp_path / "flight-state.json")
    assert state.active is None and [s.number for s in state.pending] == [1, 2, 3]
    # Restarted: sortie 1 is uploaded again (arming is still refused here).
    vehicle2 = FakeVehicle(small_plan(), refuse_arm=True)
    with pytest.raises(VehicleError):
        await _flight(tmp_path, vehicle2).run()
    assert vehicle2.uploads == 1
    assert [e["sortie"] for e in read_flight_log(tmp_path / "flight-log.jsonl")
            if e["event"] == "sortie_start"] == [1, 1]


async def test_a_refused_mission_start_is_tried_again_and_rearms_a_disarmed_vehicle(tmp_path):
    vehicle = FakeVehicle(small_plan(), start_denials=2)
    with pytest.raises(MissionStarted):
        await _flight(tmp_path, vehicle).run()
    assert vehicle.start_calls == 3 and vehicle.arm_calls == 3
    retries = [e for e in read_flight_log(tmp_path / "flight-log.jsonl")
               if e["event"] == "start_retry"]
    assert [e["attempt"] for e in retries] == [1, 2] and "DENIED" in retries[0]["error"]


async def test_a_mission_start_refused_every_time_keeps_the_sortie(tmp_path):
    vehicle = FakeVehicle(small_plan(), start_denials=3)
    with pytest.raises(VehicleError, match="start mission refused"):
        await _flight(tmp_path, vehicle).run()
    assert vehicle.start_calls == 3
    state = fs.load_state(tmp_path / "flight-state.json")
    assert state.active is None and [s.number for s in state.pending] == [1, 2, 3]


async def test_a_state_file_from_another_plan_is_refused(tmp_path):
    plan = small_plan()
    fs.save_state(tmp_path / "flight-state.json",
                  fs.initial_state("other-plan", plan.route, plan.sorties))
    with pytest.raises(fs.FlightStateError, match="another plan"):
        await _flight(tmp_path, FakeVehicle(plan)).run()


async def test_a_sortie_killed_before_take_off_is_flown_from_its_start(tmp_path):
    plan = small_plan()
    started = fs.start_sortie(fs.initial_state("plan-id", plan.route, plan.sorties), "fp",
                              0.0, 1.0)
    fs.save_state(tmp_path / "flight-state.json", started)
    vehicle = FakeVehicle(plan, refuse_arm=True)  # landed, disarmed: it never took off
    with pytest.raises(VehicleError):
        await _flight(tmp_path, vehicle).run()
    assert vehicle.uploads == 1
    starts = [e for e in read_flight_log(tmp_path / "flight-log.jsonl")
              if e["event"] == "sortie_start"]
    assert [e["sortie"] for e in starts] == [1]


async def test_a_vehicle_that_never_gets_ready_ends_the_wait_with_its_reason(tmp_path):
    vehicle = FakeVehicle(small_plan())
    vehicle._status = dataclasses.replace(vehicle._status, global_position_ok=False)
    with pytest.raises(VehicleError, match="not been ready .*no global position"):
        await _flight(tmp_path, vehicle, not_ready_timeout_s=0.05).run()
    assert vehicle.uploads == 0


def test_a_stale_item_reached_from_the_previous_sortie_does_not_count(tmp_path):
    from planner.fly import _SortieRun

    plan = small_plan()
    vehicle = FakeVehicle(plan)
    flight = _flight(tmp_path, vehicle)
    flight.state = fs.set_phase(fs.start_sortie(
        fs.initial_state("plan-id", plan.route, plan.sorties), "fp", 0.0, 1.0), "flying")
    items, seq_map = flight._mission_for(flight.state.active.sortie)
    run = _SortieRun(items=items, seq_map=seq_map, started_at_s=1.0)
    queued = [16, 16]  # PX4 repeating the last item of the sortie before
    vehicle.take_reached = lambda: [queued.pop()] if queued else []
    st = dataclasses.replace(vehicle.status(), flight_mode="mission", mission_seq=4,
                             mission_total=len(items), mission_current_at_s=time.monotonic())
    flight._take_progress(run, st)
    assert run.last_seq == 3  # from MISSION_CURRENT = 4, not from the stale 16
    assert run.pending_reached == [16]
    assert flight.state.active.last_reached == 1


def test_the_flown_track_counts_only_airborne_metres_in_vehicle_time():
    track = FlownTrack()
    for k in range(101):  # 100 s at 5 m/s
        track = track.extended(float(k), (5.0 * k, 0.0), 10.0, True)
    assert track.length_m == pytest.approx(500.0)
    assert track.extended(50.0, (0.0, 0.0), 10.0, True) is track  # older than the last sample
    grounded = track.extended(200.0, (0.0, 0.0), 0.0, False)
    assert grounded.length_m == track.length_m and grounded.last == (200.0, 0.0, 0.0, 0.0)
