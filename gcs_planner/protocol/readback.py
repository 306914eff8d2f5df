"""Compare what was uploaded with what the vehicle gives back (pure).

ArduPilot returns its home position as mission seq 0 (stripped here), renumbers frames (6 -> 3, 5 -> 0; equal
under items_equal) and stores positions with finite resolution (altitude in cm), hence the tolerances.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from gcs_planner.mission.items import Firmware, MissionItem, MissionType, describe, items_equal

XY_TOL_E7 = 1  # 1e-7 degree (~1 cm)
Z_TOL_M = 1e-3  # relative, as items_equal applies it
PARAM_TOL = 1e-5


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


def compare_readback(sent: Sequence[MissionItem], got: Sequence[MissionItem]) -> Mismatch | None:
    """None when `got` holds the same items as `sent` (both without home), else the first difference."""
    sent, got = tuple(sent), tuple(got)
    for k, (a, b) in enumerate(zip(sent, got, strict=False)):
        if not items_equal(a, b, xy_tol=XY_TOL_E7, param_tol=PARAM_TOL, z_tol_m=Z_TOL_M):
            return Mismatch(k, f"read-back differs at {describe(a)}: sent {_brief(a)}, vehicle has {_brief(b)}")
    if len(sent) != len(got):
        seq = min(len(sent), len(got))
        return Mismatch(seq, f"read-back has {len(got)} items, {len(sent)} were sent")
    return None


def _brief(it: MissionItem) -> str:
    return (f"(frame {it.frame}, cmd {it.command}, p {it.param1:g}/{it.param2:g}/{it.param3:g}/{it.param4:g}, "
            f"x {it.x}, y {it.y}, z {it.z:g})")
