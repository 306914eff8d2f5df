"""Protocol values <-> pymavlink messages (MAVLink 2, ardupilotmega dialect, which includes common).

pymavlink 2.4.50's generated dialect predates the `opaque_id` extension of MISSION_COUNT / MISSION_ACK /
MISSION_CURRENT, so those are read from the raw payload bytes when the sender includes them.
"""

from __future__ import annotations

import os
import struct
from typing import Any

os.environ["MAVLINK20"] = "1"  # before pymavlink is imported anywhere through us

from pymavlink.dialects.v20 import ardupilotmega as mavlink2  # noqa: E402

from gcs_planner.mission.items import MissionItem, canonical_frame, deg_to_e7  # noqa: E402
from gcs_planner.protocol.messages import (  # noqa: E402
    MissionAck,
    MissionClearAll,
    MissionCount,
    MissionItemMessage,
    MissionRequest,
    MissionRequestList,
    ProtocolMessage,
)

MAV = mavlink2
# Global frames whose x/y are lat/lon (MISSION_ITEM carries them as float degrees).
_GLOBAL_FRAMES = frozenset({0, 3, 10})

# Byte offset of the uint32 opaque_id / mission_id extension in each message's MAVLink 2 payload.
_OPAQUE_OFFSET = {"MISSION_COUNT": 5, "MISSION_ACK": 4, "MISSION_CURRENT": 6}


def raw_payload(msg: Any) -> bytes:
    """The payload bytes as they came off the wire (extensions included, zero-truncation undone only by us)."""
    buf = bytes(getattr(msg, "_msgbuf", b"") or b"")
    if not buf:
        return b""
    if buf[0] == 0xFD:
        sig = 13 if buf[2] & 0x01 else 0
        return buf[10:len(buf) - 2 - sig]
    return buf[6:len(buf) - 2]


def opaque_id(msg: Any) -> int:
    """opaque_id (MISSION_COUNT, MISSION_ACK) or mission_id (MISSION_CURRENT); 0 when the sender left it out."""
    value = getattr(msg, "opaque_id", None)
    if value is None:
        value = getattr(msg, "mission_id", None)
    if value is not None:
        return int(value)
    off = _OPAQUE_OFFSET.get(msg.get_type())
    if off is None:
        return 0
    payload = raw_payload(msg)[off:off + 4]
    payload = payload + b"\x00" * (4 - len(payload))
    return struct.unpack("<I", payload)[0]


def decode(msg: Any) -> ProtocolMessage | None:
    """A received pymavlink message -> protocol value, or None if it is not mission-protocol traffic."""
    kind = msg.get_type()
    mt = int(getattr(msg, "mission_type", 0))
    if kind == "MISSION_REQUEST_INT":
        return MissionRequest(int(msg.seq), mt)
    if kind == "MISSION_REQUEST":
        return MissionRequest(int(msg.seq), mt, legacy=True)
    if kind == "MISSION_ACK":
        return MissionAck(int(msg.type), mt, opaque_id(msg))
    if kind == "MISSION_COUNT":
        return MissionCount(int(msg.count), mt, opaque_id(msg))
    if kind == "MISSION_ITEM_INT":
        return MissionItemMessage(MissionItem(
            seq=int(msg.seq), frame=int(msg.frame), command=int(msg.command), param1=float(msg.param1),
            param2=float(msg.param2), param3=float(msg.param3), param4=float(msg.param4), x=int(msg.x), y=int(msg.y),
            z=float(msg.z), autocontinue=int(msg.autocontinue), current=int(msg.current), mission_type=mt))
    if kind == "MISSION_ITEM":
        is_global = canonical_frame(int(msg.frame)) in _GLOBAL_FRAMES
        x = deg_to_e7(msg.x) if is_global else int(round(msg.x))
        y = deg_to_e7(msg.y) if is_global else int(round(msg.y))
        return MissionItemMessage(MissionItem(
            seq=int(msg.seq), frame=int(msg.frame), command=int(msg.command), param1=float(msg.param1),
            param2=float(msg.param2), param3=float(msg.param3), param4=float(msg.param4), x=x, y=y,
            z=float(msg.z), autocontinue=int(msg.autocontinue), current=int(msg.current), mission_type=mt))
    return None


def encode(value: ProtocolMessage, target_system: int, target_component: int) -> Any:
    """A protocol value -> the pymavlink message addressed to one vehicle."""
    ts, tc = target_system, target_component
    if isinstance(value, MissionItemMessage):
        it = value.item
        return MAV.MAVLink_mission_item_int_message(
            ts, tc, it.seq, it.frame, it.command, it.current, it.autocontinue, it.param1, it.param2, it.param3,
            it.param4, it.x, it.y, it.z, it.mission_type)
    if isinstance(value, MissionCount):
        return MAV.MAVLink_mission_count_message(ts, tc, value.count, value.mission_type)
    if isinstance(value, MissionAck):
        return MAV.MAVLink_mission_ack_message(ts, tc, value.result, value.mission_type)
    if isinstance(value, MissionRequest):
        if value.legacy:
            return MAV.MAVLink_mission_request_message(ts, tc, value.seq, value.mission_type)
        return MAV.MAVLink_mission_request_int_message(ts, tc, value.seq, value.mission_type)
    if isinstance(value, MissionRequestList):
        return MAV.MAVLink_mission_request_list_message(ts, tc, value.mission_type)
    if isinstance(value, MissionClearAll):
        return MAV.MAVLink_mission_clear_all_message(ts, tc, value.mission_type)
    raise TypeError(f"not a protocol message: {value!r}")
