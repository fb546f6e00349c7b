"""The executor's raw MAVLink streams keep to the flown system: another system's messages never
reach `VehicleStatus`, the track or the reached queue, and are counted.

MAVSDK 4.1 already hands `MavlinkDirectAsync` only our system's messages, so a real link cannot
show the filter working; here a fake `MavlinkDirectAsync` (same `subscribe_message`, real
`MavlinkMessage`s) stands in for it. No network, no MAVSDK connection.
"""

from __future__ import annotations

import json
import logging
from collections.abc import AsyncIterator
from typing import Any

import pytest
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkMessage

from planner import vehicle as vehicle_module
from planner.vehicle import MavsdkVehicle, SystemMessages

OURS = (1, 1)  # the locked autopilot: system 1, component 1
DRONE = (2, 1)  # another autopilot on the link, with the same component id as ours
GCS = (245, 190)  # a ground station


def _msg(name: str, sender: tuple[int, int], **fields: Any) -> MavlinkMessage:
    return MavlinkMessage(message_name=name, system_id=sender[0], component_id=sender[1],
                          fields_json=json.dumps(fields))


def _position(sender: tuple[int, int], t_ms: int, lat_deg: float) -> MavlinkMessage:
    return _msg("GLOBAL_POSITION_INT", sender, time_boot_ms=t_ms, lat=round(lat_deg * 1e7),
                lon=85456000, relative_alt=10000)


class FakeDirect:
    """`MavlinkDirectAsync.subscribe_message` over a fixed list of messages; each stream ends
    after the last one."""

    def __init__(self, messages: list[MavlinkMessage]) -> None:
        self.messages = messages
        self.subscribed: list[str] = []

    async def subscribe_message(self, message_name: str) -> AsyncIterator[MavlinkMessage]:
        self.subscribed.append(message_name)
        for m in self.messages:
            if m.message_name == message_name:
                yield m


class Silent:
    """A MAVSDK system or plugin whose every stream ends at once."""

    def __getattr__(self, name: str) -> Any:
        async def stream(*args: Any) -> AsyncIterator[Any]:
            return
            yield

        return stream


# Ours, then another system's, so that without the filter the foreign values would be the
# latest ones in the status.
MESSAGES = [
    _position(OURS, 1000, 47.3977),
    _position(DRONE, 1000, 47.5),
    _position(OURS, 1100, 47.3978),
    _position(GCS, 1200, 47.6),
    _msg("MISSION_ITEM_REACHED", OURS, seq=3),
    _msg("MISSION_ITEM_REACHED", DRONE, seq=7),
    _msg("MISSION_CURRENT", OURS, seq=4, total=12, mission_state=3),
    _msg("MISSION_CURRENT", DRONE, seq=9, total=30, mission_state=3),
    _msg("BATTERY_STATUS", OURS, battery_remaining=80, energy_consumed=360),
    _msg("BATTERY_STATUS", DRONE, battery_remaining=10, energy_consumed=9000),
]
FOREIGN = sum((m.system_id, m.component_id) != OURS for m in MESSAGES)


async def test_another_systems_messages_never_reach_the_status_the_track_or_the_reached_queue(
        monkeypatch, caplog):
    direct = FakeDirect(MESSAGES)
    for plugin in ("TelemetryAsync", "MissionRawAsync", "ActionAsync", "ParamAsync"):
        monkeypatch.setattr(vehicle_module, plugin, lambda system: Silent())
    monkeypatch.setattr(vehicle_module, "MavlinkDirectAsync", lambda system: direct)
    vehicle = MavsdkVehicle(Silent(), system_id=OURS[0])
    with caplog.at_level(logging.WARNING, logger="planner.vehicle"):
        await vehicle.pump()  # returns once every (fake) stream has ended
    assert sorted(direct.subscribed) == ["BATTERY_STATUS", "GLOBAL_POSITION_INT",
                                         "MISSION_CURRENT", "MISSION_ITEM_REACHED"]
    st = vehicle.status()
    assert st.lat_deg == pytest.approx(47.3978) and st.vehicle_time_s == pytest.approx(1.1)
    assert [s.lat_deg for s in vehicle.take_track()] == pytest.approx([47.3977, 47.3978])
    assert vehicle.take_reached() == [3]
    assert (st.mission_seq, st.mission_total) == (4, 12)
    assert st.battery_remaining == pytest.approx(0.8) and st.battery_consumed_wh == pytest.approx(10.0)
    assert vehicle.foreign_dropped == FOREIGN == 5
    # One warning for the lot, not one per message.
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and "from MAVLink system" in warnings[0], warnings


async def test_system_messages_hand_over_only_the_locked_systems_fields():
    raw = SystemMessages(FakeDirect(MESSAGES + [
        _msg("MISSION_ITEM_REACHED", (1, 191), seq=4),  # a companion computer of our vehicle
        MavlinkMessage(message_name="MISSION_ITEM_REACHED", system_id=1, component_id=1,
                       fields_json="{not json"),
        _msg("MISSION_ITEM_REACHED", (3, 1), seq=8),
    ]), system_id=OURS[0])
    reached: list[dict[str, Any]] = []
    await raw.follow("MISSION_ITEM_REACHED", reached.append)
    # Only the autopilot component counts: a companion computer of ours is not the autopilot.
    # A message whose fields are not JSON is skipped, not counted as foreign.
    assert reached == [{"seq": 3}]
    assert raw.foreign_dropped == 2 + 1
