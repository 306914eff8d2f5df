"""MAVLink constants, the stored-item type and codec helpers of the simulated vehicle (no I/O).

Values are from common.xml. The stub defines its own small enums on purpose: it is the other side of the wire
and shares no code with the planner's client.
"""

from __future__ import annotations

import math
import os
import struct
import time
import zlib
from dataclasses import dataclass
from enum import IntEnum

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

Addr = tuple[str, int]


class MissionType(IntEnum):
    MISSION = 0
    FENCE = 1
    RALLY = 2
    ALL = 255


class Result(IntEnum):
    """MAV_MISSION_RESULT."""

    ACCEPTED = 0
    ERROR = 1
    UNSUPPORTED_FRAME = 2
    UNSUPPORTED = 3
    NO_SPACE = 4
    INVALID = 5
    INVALID_PARAM1 = 6
    INVALID_PARAM2 = 7
    INVALID_PARAM3 = 8
    INVALID_PARAM4 = 9
    INVALID_PARAM5_X = 10
    INVALID_PARAM6_Y = 11
    INVALID_PARAM7 = 12
    INVALID_SEQUENCE = 13
    DENIED = 14
    OPERATION_CANCELLED = 15


def result_name(value: int) -> str:
    """MAV_MISSION_RESULT value -> name without prefix ("NO_SPACE"); unknown values -> "RESULT_<n>"."""
    try:
        return Result(value).name
    except ValueError:
        return f"RESULT_{value}"


class CmdResult(IntEnum):
    """MAV_RESULT for COMMAND_ACK."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4


class MissionState(IntEnum):
    UNKNOWN = 0
    NO_MISSION = 1
    NOT_STARTED = 2
    ACTIVE = 3
    PAUSED = 4
    COMPLETE = 5


class Frame(IntEnum):
    GLOBAL = 0
    LOCAL_NED = 1
    MISSION = 2
    GLOBAL_RELATIVE_ALT = 3
    GLOBAL_INT = 5
    GLOBAL_RELATIVE_ALT_INT = 6
    GLOBAL_TERRAIN_ALT = 10
    GLOBAL_TERRAIN_ALT_INT = 11


RELATIVE_FRAMES = frozenset({3, 6})
ABSOLUTE_FRAMES = frozenset({0, 5})
TERRAIN_FRAMES = frozenset({10, 11})
# ArduPilot stores the frame as a flag and hands it back in the non-INT numbering.
AP_FRAME_RENUMBER = {5: 0, 6: 3, 11: 10}


class Cmd(IntEnum):
    NAV_WAYPOINT = 16
    NAV_LOITER_UNLIM = 17
    NAV_LOITER_TURNS = 18
    NAV_LOITER_TIME = 19
    NAV_RETURN_TO_LAUNCH = 20
    NAV_LAND = 21
    NAV_TAKEOFF = 22
    DO_CHANGE_SPEED = 178
    DO_MOUNT_CONTROL = 205
    DO_GIMBAL_MANAGER_PITCHYAW = 1000
    FENCE_RETURN_POINT = 5000
    FENCE_POLYGON_VERTEX_INCLUSION = 5001
    FENCE_POLYGON_VERTEX_EXCLUSION = 5002
    FENCE_CIRCLE_INCLUSION = 5003
    FENCE_CIRCLE_EXCLUSION = 5004
    NAV_RALLY_POINT = 5100
    # commands (COMMAND_LONG / COMMAND_INT)
    DO_SET_MODE = 176
    DO_FENCE_ENABLE = 207
    DO_SET_MISSION_CURRENT = 224
    MISSION_START = 300
    COMPONENT_ARM_DISARM = 400
    SET_MESSAGE_INTERVAL = 511
    REQUEST_MESSAGE = 512
    REQUEST_AUTOPILOT_CAPABILITIES = 520


FENCE_COMMANDS = frozenset(range(5000, 5005))
RALLY_COMMANDS = frozenset({5100})
# Items whose x/y/z are a position.
POSITIONAL_COMMANDS = frozenset({16, 17, 18, 19, 21, 22, 31, 82, 84, 85}) | FENCE_COMMANDS | RALLY_COMMANDS

CAP_MISSION_INT = 4
CAP_MAVLINK2 = 8192
CAP_MISSION_FENCE = 16384
CAP_MISSION_RALLY = 32768

AUTOPILOT_ARDUPILOTMEGA = 3
AUTOPILOT_PX4 = 12
MAV_TYPE_QUADROTOR = 2
MAV_TYPE_GCS = 6
COMPID_AUTOPILOT = 1
COMPID_MISSIONPLANNER = 190
MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MODE_FLAG_AUTO_ENABLED = 4
MODE_FLAG_STABILIZE_ENABLED = 16
MODE_FLAG_SAFETY_ARMED = 128

MSG_AUTOPILOT_VERSION = 148
MSG_HOME_POSITION = 242
MSG_HEARTBEAT = 0

_SIGNING_EPOCH_S = 1420070400  # 2015-01-01, MAVLink signing timestamps count 10 us from here


@dataclass(frozen=True)
class Item:
    """One stored mission/fence/rally item as MISSION_ITEM_INT carries it (x/y = deg * 1e7, z in metres)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int

    def to_dict(self) -> dict:
        """JSON-friendly: NaN params become None (strict JSON has no NaN)."""

        def clean(value: float) -> float | None:
            return None if math.isnan(value) else value

        return {"seq": self.seq, "frame": self.frame, "command": self.command, "current": self.current,
                "autocontinue": self.autocontinue, "param1": clean(self.param1), "param2": clean(self.param2),
                "param3": clean(self.param3), "param4": clean(self.param4), "x": self.x, "y": self.y,
                "z": clean(self.z), "mission_type": self.mission_type}


def _to_e7(value: float) -> int:
    """Float degrees -> int32 deg*1e7; NaN/inf/out of int32 become a value the range checks reject."""
    if not math.isfinite(value):
        return 2**31 - 1
    scaled = int(round(value * 1e7))
    return max(-(2**31), min(2**31 - 1, scaled))


def item_from_msg(msg: mavlink2.MAVLink_message, mission_type: int) -> Item:
    """MISSION_ITEM_INT or legacy MISSION_ITEM (float degrees) -> Item."""
    if msg.get_msgId() == mavlink2.MAVLINK_MSG_ID_MISSION_ITEM:
        x, y = _to_e7(float(msg.x)), _to_e7(float(msg.y))
    else:
        x, y = int(msg.x), int(msg.y)
    frame = int(msg.frame)
    return Item(seq=int(msg.seq), frame=frame, command=int(msg.command), current=int(msg.current),
                autocontinue=int(msg.autocontinue), param1=float(msg.param1), param2=float(msg.param2),
                param3=float(msg.param3), param4=float(msg.param4), x=x, y=y, z=float(msg.z),
                mission_type=mission_type)


def items_crc32(items: list[Item] | tuple[Item, ...]) -> int:
    """PX4-style opaque id: CRC32 over the packed items (seq, frame, command, params, x, y, z); never 0."""
    crc = 0
    packer = struct.Struct("<HBHffffiif")
    for it in items:
        crc = zlib.crc32(packer.pack(it.seq & 0xFFFF, it.frame & 0xFF, it.command & 0xFFFF, it.param1, it.param2,
                                     it.param3, it.param4, it.x, it.y, it.z), crc)
    if not items:
        return 0
    return crc or 1


def new_codec(sysid: int, compid: int = COMPID_AUTOPILOT) -> mavlink2.MAVLink:
    """A pymavlink MAVLink 2 codec with no file (we move the bytes ourselves)."""
    codec = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    codec.robust_parsing = True
    return codec


def enable_signing(codec: mavlink2.MAVLink, key: bytes, link_id: int) -> None:
    """Sign every outgoing frame with key (32 bytes); timestamps start at the current time."""
    codec.signing.secret_key = key
    codec.signing.sign_outgoing = True
    codec.signing.link_id = link_id & 0xFF
    codec.signing.timestamp = int((time.time() - _SIGNING_EPOCH_S) * 100_000)


def pack(codec: mavlink2.MAVLink, msg: mavlink2.MAVLink_message, ext: bytes = b"") -> bytes:
    """Serialise msg; ext is appended to the payload for extension fields pymavlink 2.4.50 lacks (opaque ids)."""
    if ext:
        base = msg.unpacker.pack(*[getattr(msg, name) for name in msg.ordered_fieldnames])
        data = msg._pack(codec, msg.crc_extra, base + ext)
    else:
        data = msg.pack(codec)
    codec.seq = (codec.seq + 1) % 256
    return data
