"""The vehicle side of the MAVLink mission protocol, as PX4's ``MavlinkMissionManager`` runs it.

Sans-I/O: `handle()` takes a decoded message and the current wall-clock time, `poll()` runs the
retry timer, and both return the messages to send back to the peer. Protocol timing runs on
the wall clock on purpose: the peer is a real program whose timeouts are wall-clock ones.

* Upload (MISSION_COUNT → MISSION_REQUEST_INT … → MISSION_ACK), for the mission, fence and rally
  plans (``mission_type``). Each item is validated as it arrives, as PX4 does; the first bad
  item ends the transfer with that error, and the stored plan stays as it was: a plan is only
  replaced once every item has arrived.
* Partial upload (MISSION_WRITE_PARTIAL_LIST) replaces items start..end of the stored plan.
* Retries: a request not answered within `retry_s` is sent again; after `timeout_s` without
  progress the transfer ends with MAV_MISSION_OPERATION_CANCELLED. A repeated MISSION_COUNT
  restarts the upload (the peer lost our first request); a second peer gets MAV_MISSION_DENIED.
* Download (MISSION_REQUEST_LIST → MISSION_COUNT, MISSION_REQUEST_INT → MISSION_ITEM_INT, and
  the legacy float MISSION_REQUEST → MISSION_ITEM), clear (MISSION_CLEAR_ALL) and
  MISSION_SET_CURRENT.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

from pymavlink.dialects.v20 import common as mavlink

from sitl.vehicle.px4 import MISSION_TYPES, MissionItem, validate_item

MAX_ITEMS = 2000


@dataclass(frozen=True)
class Peer:
    """Who a message came from, and on which of the vehicle's links."""

    system_id: int
    component_id: int
    link: int


class MissionStore(Protocol):
    missions: dict[int, tuple[MissionItem, ...]]
    mission_current: int

    def store_items(self, mission_type: int, items: tuple[MissionItem, ...]) -> None: ...

    def clear_items(self, mission_type: int) -> None: ...

    def set_current_item(self, seq: int) -> bool: ...


Reply = tuple[Peer, Any]


@dataclass
class _Upload:
    peer: Peer
    mission_type: int
    first_seq: int
    end_seq: int  # exclusive
    partial: bool = False
    items: list[MissionItem] = field(default_factory=list)
    last_request_s: float = 0.0
    last_progress_s: float = 0.0

    @property
    def next_seq(self) -> int:
        return self.first_seq + len(self.items)


class MissionProtocol:
    def __init__(self, store: MissionStore, *, retry_s: float = 0.25, timeout_s: float = 5.0,
                 on_stored: Callable[[int, int], None] | None = None) -> None:
        self._store = store
        self._retry_s = retry_s
        self._timeout_s = timeout_s
        self._upload: _Upload | None = None
        self._on_stored = on_stored

    @property
    def busy(self) -> bool:
        return self._upload is not None

    def handle(self, msg: Any, peer: Peer, now_s: float) -> list[Reply]:
        kind = msg.get_type()
        handler = {
            "MISSION_COUNT": self._on_count,
            "MISSION_WRITE_PARTIAL_LIST": self._on_partial,
            "MISSION_ITEM_INT": self._on_item_int,
            "MISSION_ITEM": self._on_item_float,
            "MISSION_REQUEST_LIST": self._on_request_list,
            "MISSION_REQUEST_INT": self._on_request_int,
            "MISSION_REQUEST": self._on_request_float,
            "MISSION_CLEAR_ALL": self._on_clear,
            "MISSION_SET_CURRENT": self._on_set_current,
            "MISSION_ACK": lambda m, p, t: [],
        }.get(kind)
        return handler(msg, peer, now_s) if handler else []

    def poll(self, now_s: float) -> list[Reply]:
        up = self._upload
        if up is None:
            return []
        if now_s - up.last_progress_s >= self._timeout_s:
            self._upload = None
            return [self._ack(up.peer, mavlink.MAV_MISSION_OPERATION_CANCELLED, up.mission_type)]
        if now_s - up.last_request_s >= self._retry_s:
            return [self._request(up, now_s)]
        return []

    # ------------------------------------------------------------------ upload

    def _on_count(self, msg: Any, peer: Peer, now_s: float) -> list[Reply]:
        mission_type = getattr(msg, "mission_type", 0)
        return self._begin_upload(peer, mission_type, 0, msg.count, now_s, partial=False)

    def _on_partial(self, msg: Any, peer: Peer, now_s: float) -> list[Reply]:
        mission_type = getattr(msg, "mission_type", 0)
        if mission_type not in MISSION_TYPES:
            return [self._ack(peer, mavlink.MAV_MISSION_UNSUPPORTED, mission_type)]
        stored = len(self._store.missions[mission_type])
        start, end = msg.start_index, msg.end_index
        if end < 0:
            end = stored - 1
        if not 0 <= start <= end < stored:
            return [self._ack(peer, mavlink.MAV_MISSION_INVALID_SEQUENCE, mission_type)]
        return self._begin_upload(peer, mission_type, start, end + 1, now_s, partial=True)

    def _begin_upload(self, peer: Peer, mission_type: int, first: int, end: int, now_s: float, partial: bool
                      ) -> list[Reply]:
        if mission_type not in MISSION_TYPES:
            return [self._ack(peer, mavlink.MAV_MISSION_UNSUPPORTED, mission_type)]
        if self._upload is not None and self._upload.peer != peer:
            return [self._ack(peer, mavlink.MAV_MISSION_DENIED, mission_type)]
        if not partial and end > MAX_ITEMS:
            self._upload = None
            return [self._ack(peer, mavlink.MAV_MISSION_NO_SPACE, mission_type)]
        if not partial and end == 0:
            self._upload = None
            self._store.clear_items(mission_type)
            self._stored(mission_type, 0)
            return [self._ack(peer, mavlink.MAV_MISSION_ACCEPTED, mission_type)]
        up = _Upload(peer, mission_type, first, end, partial=partial, last_progress_s=now_s)
        self._upload = up
        return [self._request(up, now_s)]

    def _on_item_float(self, msg: Any, peer: Peer, now_s: float) -> list[Reply]:
        return self._on_item(msg, peer, now_s, int(round(msg.x * 1e7)), int(round(msg.y * 1e7)))

    def _on_item_int(self, msg: Any, peer: Peer, now_s: float) -> list[Reply]:
        return self._on_item(msg, peer, now_s, msg.x, msg.y)

    def _on_item(self, msg: Any, peer: Peer, now_s: float, x: int, y: int) -> list[Reply]:
        up = self._upload
        mission_type = getattr(msg, "mission_type", 0)
        if up is None or up.peer != peer:
            return []
        if mission_type != up.mission_type:
            self._upload = None
            return [self._ack(peer, mavlink.MAV_MISSION_INVALID, up.mission_type)]
        if msg.seq != up.next_seq:  # a duplicate or an item from ahead: the retry timer asks again
            return []
        item = MissionItem(seq=msg.seq, frame=msg.frame, command=msg.command, current=msg.current,
                           autocontinue=msg.autocontinue, param1=msg.param1, param2=msg.param2,
                           param3=msg.param3, param4=msg.param4, x=x, y=y, z=msg.z, mission_type=mission_type)
        result = validate_item(item)
        if result != mavlink.MAV_MISSION_ACCEPTED:
            self._upload = None
            return [self._ack(peer, result, mission_type)]
        up.items.append(item)
        up.last_progress_s = now_s
        if up.next_seq < up.end_seq:
            return [self._request(up, now_s)]
        self._upload = None
        items = tuple(up.items)
        if up.partial:
            stored = self._store.missions[mission_type]
            items = stored[:up.first_seq] + items + stored[up.end_seq:]
        self._store.store_items(mission_type, tuple(replace(it, seq=i) for i, it in enumerate(items)))
        self._stored(mission_type, len(items))
        return [self._ack(peer, mavlink.MAV_MISSION_ACCEPTED, mission_type)]

    def _request(self, up: _Upload, now_s: float) -> Reply:
        up.last_request_s = now_s
        return up.peer, mavlink.MAVLink_mission_request_int_message(
            up.peer.system_id, up.peer.component_id, up.next_seq, up.mission_type)

    def _stored(self, mission_type: int, count: int) -> None:
        if self._on_stored:
            self._on_stored(mission_type, count)

    # ------------------------------------------------------------------ download, clear, set current

    def _on_request_list(self, msg: Any, peer: Peer, now_s: float) -> list[Reply]:
        mission_type = getattr(msg, "mission_type", 0)
        if mission_type not in MISSION_TYPES:
            return [self._ack(peer, mavlink.MAV_MISSION_UNSUPPORTED, mission_type)]
        count = len(self._store.missions[mission_type])
        return [(peer, mavlink.MAVLink_mission_count_message(peer.system_id, peer.component_id, count,
                                                             mission_type))]

    def _stored_item(self, msg: Any, peer: Peer) -> tuple[MissionItem | None, list[Reply]]:
        mission_type = getattr(msg, "mission_type", 0)
        items = self._store.missions.get(mission_type)
        if items is None:
            return None, [self._ack(peer, mavlink.MAV_MISSION_UNSUPPORTED, mission_type)]
        if not 0 <= msg.seq < len(items):
            return None, [self._ack(peer, mavlink.MAV_MISSION_INVALID_SEQUENCE, mission_type)]
        return items[msg.seq], []

    def _current_flag(self, item: MissionItem) -> int:
        is_mission = item.mission_type == mavlink.MAV_MISSION_TYPE_MISSION
        return int(is_mission and item.seq == self._store.mission_current)

    def _on_request_int(self, msg: Any, peer: Peer, now_s: float) -> list[Reply]:
        item, error = self._stored_item(msg, peer)
        if item is None:
            return error
        return [(peer, mavlink.MAVLink_mission_item_int_message(
            peer.system_id, peer.component_id, item.seq, item.frame, item.command, self._current_flag(item),
            item.autocontinue, item.param1, item.param2, item.param3, item.param4, item.x, item.y, item.z,
            item.mission_type))]

    def _on_request_float(self, msg: Any, peer: Peer, now_s: float) -> list[Reply]:
        item, error = self._stored_item(msg, peer)
        if item is None:
            return error
        return [(peer, mavlink.MAVLink_mission_item_message(
            peer.system_id, peer.component_id, item.seq, item.frame, item.command, self._current_flag(item),
            item.autocontinue, item.param1, item.param2, item.param3, item.param4, item.x * 1e-7, item.y * 1e-7,
            item.z, item.mission_type))]

    def _on_clear(self, msg: Any, peer: Peer, now_s: float) -> list[Reply]:
        mission_type = getattr(msg, "mission_type", 0)
        if mission_type not in MISSION_TYPES and mission_type != mavlink.MAV_MISSION_TYPE_ALL:
            return [self._ack(peer, mavlink.MAV_MISSION_UNSUPPORTED, mission_type)]
        if self._upload is not None and mission_type in (self._upload.mission_type, mavlink.MAV_MISSION_TYPE_ALL):
            self._upload = None
        self._store.clear_items(mission_type)
        self._stored(mission_type, 0)
        return [self._ack(peer, mavlink.MAV_MISSION_ACCEPTED, mission_type)]

    def _on_set_current(self, msg: Any, peer: Peer, now_s: float) -> list[Reply]:
        self._store.set_current_item(msg.seq)  # MISSION_CURRENT reports the outcome
        return []

    @staticmethod
    def _ack(peer: Peer, result: int, mission_type: int) -> Reply:
        return peer, mavlink.MAVLink_mission_ack_message(peer.system_id, peer.component_id, result, mission_type)
