"""The vehicle side of the mission protocol, driven message by message (no sockets)."""

from __future__ import annotations

from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from sitl.vehicle.autopilot import Autopilot
from sitl.vehicle.mission_protocol import MissionProtocol, Peer
from sitl.vehicle.px4 import MissionItem
from tests.sitl.conftest import core_config, rtl_item, square_mission, waypoint

GCS = Peer(245, 190, 0)
OTHER = Peer(200, 1, 1)
MISSION = mavlink.MAV_MISSION_TYPE_MISSION
FENCE = mavlink.MAV_MISSION_TYPE_FENCE


def _wire(item: MissionItem, mission_type: int = MISSION) -> Any:
    return mavlink.MAVLink_mission_item_int_message(
        1, 1, item.seq, item.frame, item.command, item.current, item.autocontinue, item.param1, item.param2,
        item.param3, item.param4, item.x, item.y, item.z, mission_type)


def _only(replies: list[tuple[Peer, Any]]) -> Any:
    assert len(replies) == 1, replies
    _, msg = replies[0]
    return msg


def _upload(proto: MissionProtocol, items: list[MissionItem], peer: Peer = GCS, mission_type: int = MISSION,
            now: float = 0.0) -> Any:
    reply = _only(proto.handle(mavlink.MAVLink_mission_count_message(1, 1, len(items), mission_type), peer, now))
    for item in items:
        assert reply.get_type() == "MISSION_REQUEST_INT" and reply.seq == item.seq
        assert reply.mission_type == mission_type
        reply = _only(proto.handle(_wire(item, mission_type), peer, now))
    return reply


def _setup() -> tuple[Autopilot, MissionProtocol]:
    core = Autopilot(core_config())
    return core, MissionProtocol(core, retry_s=0.25, timeout_s=2.0)


def test_full_upload_is_stored_and_acked() -> None:
    core, proto = _setup()
    ack = _upload(proto, square_mission())
    assert ack.get_type() == "MISSION_ACK" and ack.type == mavlink.MAV_MISSION_ACCEPTED
    assert ack.target_system == GCS.system_id and ack.target_component == GCS.component_id
    assert [i.command for i in core.mission] == [16, 16, 16, 20]
    assert not proto.busy


def test_bad_item_aborts_the_upload_and_keeps_the_previous_mission() -> None:
    core, proto = _setup()
    _upload(proto, square_mission())
    before = core.mission
    bad = [waypoint(0, 0, 10, 10), MissionItem(1, mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT, 16, 0, 1, 0, 0, 0, 0,
                                               473977420, 85455940, 10.0)]
    ack = _upload(proto, bad)
    assert ack.type == mavlink.MAV_MISSION_UNSUPPORTED_FRAME
    assert core.mission == before
    unknown = [waypoint(0, 0, 10, 10), MissionItem(1, 2, mavlink.MAV_CMD_DO_JUMP, 0, 1, 0, 3, 0, 0, 0, 0, 0.0)]
    assert _upload(proto, unknown).type == mavlink.MAV_MISSION_UNSUPPORTED
    assert core.mission == before


def test_unanswered_request_is_retried_then_the_transfer_times_out() -> None:
    core, proto = _setup()
    proto.handle(mavlink.MAVLink_mission_count_message(1, 1, 2, MISSION), GCS, 0.0)
    assert proto.poll(0.1) == []
    retry = _only(proto.poll(0.3))
    assert retry.get_type() == "MISSION_REQUEST_INT" and retry.seq == 0
    proto.handle(_wire(waypoint(0, 0, 10, 10)), GCS, 1.0)  # progress postpones the timeout
    assert _only(proto.poll(2.5)).seq == 1
    ack = _only(proto.poll(3.1))
    assert ack.get_type() == "MISSION_ACK" and ack.type == mavlink.MAV_MISSION_OPERATION_CANCELLED
    assert not proto.busy and core.mission == ()


def test_duplicate_items_are_ignored_and_repeated_count_restarts() -> None:
    core, proto = _setup()
    items = square_mission()
    proto.handle(mavlink.MAVLink_mission_count_message(1, 1, len(items), MISSION), GCS, 0.0)
    proto.handle(_wire(items[0]), GCS, 0.0)
    assert proto.handle(_wire(items[0]), GCS, 0.0) == []  # duplicate: wait for the retry timer
    again = _only(proto.handle(mavlink.MAVLink_mission_count_message(1, 1, len(items), MISSION), GCS, 0.1))
    assert again.seq == 0
    assert _upload(proto, items).type == mavlink.MAV_MISSION_ACCEPTED


def test_a_second_peer_is_denied_while_a_transfer_runs() -> None:
    _, proto = _setup()
    proto.handle(mavlink.MAVLink_mission_count_message(1, 1, 3, MISSION), GCS, 0.0)
    ack = _only(proto.handle(mavlink.MAVLink_mission_count_message(1, 1, 2, MISSION), OTHER, 0.0))
    assert ack.type == mavlink.MAV_MISSION_DENIED
    assert proto.busy


def test_mission_types_are_stored_separately() -> None:
    core, proto = _setup()
    _upload(proto, square_mission())
    fence = [MissionItem(i, mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, 0, 1,
                         3, 0, 0, 0, x, y, 0.0, FENCE)
             for i, (x, y) in enumerate([(473977420, 85455940), (473987420, 85455940), (473987420, 85475940)])]
    assert _upload(proto, fence, mission_type=FENCE).type == mavlink.MAV_MISSION_ACCEPTED
    assert len(core.missions[FENCE]) == 3 and len(core.mission) == 4
    count = _only(proto.handle(mavlink.MAVLink_mission_request_list_message(1, 1, FENCE), GCS, 0.0))
    assert count.count == 3 and count.mission_type == FENCE
    # a mission item in a fence upload is refused
    assert _upload(proto, [waypoint(0, 1, 1, 5)], mission_type=FENCE).type == mavlink.MAV_MISSION_UNSUPPORTED
    _only(proto.handle(mavlink.MAVLink_mission_clear_all_message(1, 1, mavlink.MAV_MISSION_TYPE_ALL), GCS, 0.0))
    assert core.mission == () and core.missions[FENCE] == ()


def test_partial_upload_replaces_a_range() -> None:
    core, proto = _setup()
    _upload(proto, square_mission())
    new = waypoint(1, 5.0, 5.0, 25.0)
    req = _only(proto.handle(mavlink.MAVLink_mission_write_partial_list_message(1, 1, 1, 1, MISSION), GCS, 0.0))
    assert req.seq == 1
    ack = _only(proto.handle(_wire(new), GCS, 0.0))
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED
    assert len(core.mission) == 4 and core.mission[1].z == 25.0 and core.mission[3].command == 20
    bad = _only(proto.handle(mavlink.MAVLink_mission_write_partial_list_message(1, 1, 3, 9, MISSION), GCS, 0.0))
    assert bad.type == mavlink.MAV_MISSION_INVALID_SEQUENCE


def test_download_returns_what_was_uploaded() -> None:
    core, proto = _setup()
    items = square_mission()
    _upload(proto, items)
    count = _only(proto.handle(mavlink.MAVLink_mission_request_list_message(1, 1, MISSION), GCS, 0.0))
    assert count.count == len(items)
    for item in items:
        got = _only(proto.handle(mavlink.MAVLink_mission_request_int_message(1, 1, item.seq, MISSION), GCS, 0.0))
        assert (got.seq, got.command, got.x, got.y, got.z) == (item.seq, item.command, item.x, item.y, item.z)
        assert got.current == int(item.seq == 0)
    legacy = _only(proto.handle(mavlink.MAVLink_mission_request_message(1, 1, 0, MISSION), GCS, 0.0))
    assert legacy.get_type() == "MISSION_ITEM" and abs(legacy.x - items[0].x * 1e-7) < 1e-6
    out = _only(proto.handle(mavlink.MAVLink_mission_request_int_message(1, 1, 9, MISSION), GCS, 0.0))
    assert out.type == mavlink.MAV_MISSION_INVALID_SEQUENCE


def test_empty_count_clears_and_set_current_moves() -> None:
    core, proto = _setup()
    _upload(proto, square_mission())
    proto.handle(mavlink.MAVLink_mission_set_current_message(1, 1, 2), GCS, 0.0)
    assert core.mission_current == 2
    ack = _only(proto.handle(mavlink.MAVLink_mission_count_message(1, 1, 0, MISSION), GCS, 0.0))
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED and core.mission == ()


def test_float_mission_items_are_accepted() -> None:
    core, proto = _setup()
    proto.handle(mavlink.MAVLink_mission_count_message(1, 1, 2, MISSION), GCS, 0.0)
    wp = waypoint(0, 10, 10, 10)
    msg = mavlink.MAVLink_mission_item_message(1, 1, 0, wp.frame, wp.command, 1, 1, 0, 0, 0, 0, wp.x * 1e-7,
                                               wp.y * 1e-7, wp.z, MISSION)
    proto.handle(msg, GCS, 0.0)
    assert _only(proto.handle(_wire(rtl_item(1)), GCS, 0.0)).type == mavlink.MAV_MISSION_ACCEPTED
    assert abs(core.mission[0].x - wp.x) <= 1
