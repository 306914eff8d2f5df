"""MISSION_ITEM_INT-shaped items and the MAVLink enums the project uses (values from common.xml).

An item is what goes on the wire: x/y are degrees * 1e7 (int32) for global frames, z is metres (relative to
home in GLOBAL_RELATIVE_ALT[_INT]). Items are frozen; a mission is a tuple of them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from enum import IntEnum

from gcs_planner.errors import EncodingError


class MissionType(IntEnum):
    MISSION = 0
    FENCE = 1
    RALLY = 2
    ALL = 255


class MissionResult(IntEnum):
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


class Frame(IntEnum):
    GLOBAL = 0
    LOCAL_NED = 1
    MISSION = 2
    GLOBAL_RELATIVE_ALT = 3
    GLOBAL_INT = 5
    GLOBAL_RELATIVE_ALT_INT = 6
    GLOBAL_TERRAIN_ALT = 10
    GLOBAL_TERRAIN_ALT_INT = 11


# Frames that mean the same thing with float or int lat/lon: read-back treats them as equal.
_FRAME_CANON = {Frame.GLOBAL_INT: Frame.GLOBAL, Frame.GLOBAL_RELATIVE_ALT_INT: Frame.GLOBAL_RELATIVE_ALT,
                Frame.GLOBAL_TERRAIN_ALT_INT: Frame.GLOBAL_TERRAIN_ALT}


def canonical_frame(frame: int) -> int:
    """6 -> 3, 5 -> 0, 11 -> 10; anything else unchanged."""
    try:
        return int(_FRAME_CANON.get(Frame(frame), frame))
    except ValueError:
        return frame


class Command(IntEnum):
    NAV_WAYPOINT = 16
    NAV_RETURN_TO_LAUNCH = 20
    NAV_LAND = 21
    NAV_TAKEOFF = 22
    DO_CHANGE_SPEED = 178
    DO_MOUNT_CONTROL = 205
    DO_GIMBAL_MANAGER_PITCHYAW = 1000
    VIDEO_START_CAPTURE = 2500
    VIDEO_STOP_CAPTURE = 2501
    FENCE_RETURN_POINT = 5000
    FENCE_POLYGON_VERTEX_INCLUSION = 5001
    FENCE_POLYGON_VERTEX_EXCLUSION = 5002
    FENCE_CIRCLE_INCLUSION = 5003
    FENCE_CIRCLE_EXCLUSION = 5004
    NAV_RALLY_POINT = 5100


# Commands whose x/y/z are a position (the others carry no position).
POSITIONAL_COMMANDS = frozenset({Command.NAV_WAYPOINT, Command.NAV_LAND, Command.NAV_TAKEOFF,
                                 Command.NAV_RETURN_TO_LAUNCH, Command.FENCE_RETURN_POINT,
                                 Command.FENCE_POLYGON_VERTEX_INCLUSION, Command.FENCE_POLYGON_VERTEX_EXCLUSION,
                                 Command.FENCE_CIRCLE_INCLUSION, Command.FENCE_CIRCLE_EXCLUSION,
                                 Command.NAV_RALLY_POINT})


class Autopilot(IntEnum):
    GENERIC = 0
    ARDUPILOTMEGA = 3
    PX4 = 12


class Firmware:
    """Firmware profiles: 'ardupilot' (seq 0 is home) and 'px4' (seq 0 is the first real item)."""

    ARDUPILOT = "ardupilot"
    PX4 = "px4"
    ALL = ("ardupilot", "px4")

    @staticmethod
    def from_autopilot(autopilot: int) -> str:
        """HEARTBEAT.autopilot -> profile: ArduPilot -> 'ardupilot', anything else -> 'px4'."""
        return Firmware.ARDUPILOT if autopilot == Autopilot.ARDUPILOTMEGA else Firmware.PX4


@dataclass(frozen=True)
class MissionItem:
    """One MISSION_ITEM_INT. `seq` is its index in its mission (set when the mission is assembled)."""

    seq: int
    frame: int
    command: int
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0  # latitude * 1e7 for global frames
    y: int = 0  # longitude * 1e7 for global frames
    z: float = 0.0  # altitude, metres
    autocontinue: int = 1
    current: int = 0
    mission_type: int = MissionType.MISSION

    @property
    def lat_deg(self) -> float:
        return self.x / 1e7

    @property
    def lon_deg(self) -> float:
        return self.y / 1e7

    def with_seq(self, seq: int) -> MissionItem:
        return replace(self, seq=seq)


INT32_MAX = 2**31 - 1


def deg_to_e7(deg: float) -> int:
    """Degrees -> int32 degrees * 1e7, rounded to nearest; EncodingError when that is not finite or does not fit
    in int32 (a far-off point, or a NaN from a conversion that overflowed)."""
    scaled = float(deg) * 1e7
    if not math.isfinite(scaled) or abs(scaled) > INT32_MAX + 0.5:
        raise EncodingError(f"coordinate {deg!r} deg cannot be sent: degrees * 1e7 must be a finite int32")
    return max(-INT32_MAX - 1, min(INT32_MAX, int(round(scaled))))


def _param_equal(a: float, b: float, tol: float) -> bool:
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    return abs(a - b) <= tol * max(1.0, abs(a), abs(b))


def items_equal(a: MissionItem, b: MissionItem, *, xy_tol: int = 0, param_tol: float = 1e-6,
                z_tol_m: float = 1e-3) -> bool:
    """Same item as far as a vehicle is concerned: frames compared canonically (6 == 3, 5 == 0), floats within
    tolerance (float32 on the wire), x/y within `xy_tol` units of 1e-7 degree. `seq` and `current` are ignored."""
    return (
        canonical_frame(a.frame) == canonical_frame(b.frame)
        and a.command == b.command
        and a.mission_type == b.mission_type
        and abs(a.x - b.x) <= xy_tol
        and abs(a.y - b.y) <= xy_tol
        and _param_equal(a.z, b.z, z_tol_m)
        and all(_param_equal(p, q, param_tol) for p, q in
                ((a.param1, b.param1), (a.param2, b.param2), (a.param3, b.param3), (a.param4, b.param4)))
        and int(a.autocontinue) == int(b.autocontinue)
    )


def describe(item: MissionItem) -> str:
    """A short human-readable name, e.g. 'seq 4 NAV_WAYPOINT'."""
    try:
        name = Command(item.command).name
    except ValueError:
        name = f"command {item.command}"
    return f"seq {item.seq} {name}"
