"""Compare what was uploaded with what the vehicle gives back, by that firmware's storage rules (pure).

A vehicle does not echo items byte for byte. ArduCopter 4.7 (measured on the SITL build in ../shared/ardupilot/,
each kind of item uploaded and read back) returns:

* mission NAV items in the non-INT frame (6 -> 3, 5 -> 0) with the altitude truncated to whole centimetres;
  NAV_WAYPOINT keeps only its hold (param1, truncated to whole seconds; params 2-4 read 0); NAV_LAND's param4
  reads 1 whatever was sent; mission seq 0 is its home (stripped here);
* mission DO and other items in frame 0, their params as sent;
* fence vertices as sent; a fence return point in frame 0 with altitude 0;
* rally points in the non-INT frame with the altitude truncated to whole metres.

PX4 keeps items as sent (frames compared canonically). `expected_readback(item, firmware)` is the stored form of a
sent item; the comparison then allows only float32 rounding (params), 1e-7 degree (x/y) and READBACK_Z_TOL_M on
altitudes, so a moved waypoint, another command, a changed hold or an altitude off by a centimetre or more fails.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass, replace

from gcs_planner.mission.items import (
    POSITIONAL_COMMANDS,
    Command,
    Firmware,
    MissionItem,
    MissionType,
    canonical_frame,
    describe,
)

XY_TOL_E7 = 1  # 1e-7 degree (~1 cm)
READBACK_Z_TOL_M = 0.005  # below ArduPilot's 1 cm storage step: any real change of altitude is seen
PARAM_TOL = 1e-5  # relative (float32 carries ~7 significant digits)
_NAV = frozenset({Command.NAV_WAYPOINT, Command.NAV_LAND, Command.NAV_TAKEOFF, Command.NAV_RETURN_TO_LAUNCH,
                  17, 18, 19, 31, 82, 84, 85})  # NAV items with a position (loiters, spline waypoints, VTOL)


@dataclass(frozen=True)
class Mismatch:
    """The first difference between sent and read back: `seq` in the sent (profile-neutral) numbering."""

    seq: int | None
    reason: str


def strip_vehicle_home(items: Sequence[MissionItem], firmware: str, mission_type: int) -> tuple[MissionItem, ...]:
    """Drop ArduPilot's home item (mission seq 0) and renumber from 0; other lists are returned as they are."""
    items = tuple(items)
    if firmware == Firmware.ARDUPILOT and mission_type == MissionType.MISSION and items:
        return tuple(it.with_seq(k) for k, it in enumerate(items[1:]))
    return items


def _f32(value: float) -> float:
    return float(struct.unpack("<f", struct.pack("<f", value))[0])


def _stored_alt(z_m: float, per_m: float) -> float:
    """ArduPilot's stored altitude: the float32 z times per_m (float32 arithmetic), truncated to an integer
    (centimetres: per_m 100; rally metres: per_m 1), back in metres."""
    if not math.isfinite(z_m) or abs(z_m) > 1e7:
        return z_m
    return math.trunc(_f32(_f32(z_m) * per_m)) / per_m


def expected_readback(item: MissionItem, firmware: str) -> MissionItem:
    """The item as `firmware` stores it (what a download should give back); see the module docstring."""
    frame = canonical_frame(item.frame)
    if firmware != Firmware.ARDUPILOT:
        return replace(item, frame=frame)
    if item.mission_type == MissionType.FENCE:
        if item.command == Command.FENCE_RETURN_POINT:
            return replace(item, frame=0, z=0.0)
        return replace(item, frame=frame)
    if item.mission_type == MissionType.RALLY:
        return replace(item, frame=frame, z=_stored_alt(item.z, 1.0))
    if item.command not in _NAV and item.command not in POSITIONAL_COMMANDS:
        return replace(item, frame=0)
    z = _stored_alt(item.z, 100.0)
    if item.command == Command.NAV_WAYPOINT:
        hold = float(min(65535, max(0, math.trunc(item.param1)))) if math.isfinite(item.param1) else 0.0
        return replace(item, frame=frame, z=z, param1=hold, param2=0.0, param3=0.0, param4=0.0)
    if item.command == Command.NAV_LAND:
        return replace(item, frame=frame, z=z, param4=1.0)
    return replace(item, frame=frame, z=z)


def _close(a: float, b: float, tol: float) -> bool:
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    return abs(a - b) <= tol * max(1.0, abs(a), abs(b))


def matches_stored(want: MissionItem, got: MissionItem) -> bool:
    """`got` is `want` (an expected_readback) within float32, 1e-7 degree and READBACK_Z_TOL_M."""
    return (want.frame == canonical_frame(got.frame) and want.command == got.command
            and want.mission_type == got.mission_type and int(want.autocontinue) == int(got.autocontinue)
            and abs(want.x - got.x) <= XY_TOL_E7 and abs(want.y - got.y) <= XY_TOL_E7
            and (abs(want.z - got.z) <= READBACK_Z_TOL_M + 1e-6 * abs(want.z)
                 or (math.isnan(want.z) and math.isnan(got.z)))
            and all(_close(p, q, PARAM_TOL) for p, q in ((want.param1, got.param1), (want.param2, got.param2),
                                                         (want.param3, got.param3), (want.param4, got.param4))))


def compare_readback(sent: Sequence[MissionItem], got: Sequence[MissionItem],
                     firmware: str = Firmware.PX4) -> Mismatch | None:
    """None when `got` holds `sent` as `firmware` stores it (both without home), else the first difference."""
    sent, got = tuple(sent), tuple(got)
    for k, (a, b) in enumerate(zip(sent, got, strict=False)):
        want = expected_readback(a, firmware)
        if not matches_stored(want, b):
            return Mismatch(k, f"read-back differs at {describe(a)}: sent {_brief(a)} (stored by {firmware} as "
                               f"{_brief(want)}), vehicle has {_brief(b)}")
    if len(sent) != len(got):
        seq = min(len(sent), len(got))
        return Mismatch(seq, f"read-back has {len(got)} items, {len(sent)} were sent")
    return None


def _brief(it: MissionItem) -> str:
    return (f"(frame {it.frame}, cmd {it.command}, p {it.param1:g}/{it.param2:g}/{it.param3:g}/{it.param4:g}, "
            f"x {it.x}, y {it.y}, z {it.z:g})")
