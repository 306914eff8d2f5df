"""Read-back by each firmware's storage rules (pure): what ArduCopter 4.7 SITL was measured to hand back for each
kind of item passes; any change beyond that storage rounding fails, naming the item."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from gcs_planner.mission.items import Command, Frame, MissionItem, MissionType
from gcs_planner.protocol.readback import compare_readback, expected_readback

M, F, R = MissionType.MISSION, MissionType.FENCE, MissionType.RALLY


def _nav(cmd: int, z: float, **kw: float) -> MissionItem:
    return MissionItem(seq=0, frame=Frame.GLOBAL_RELATIVE_ALT_INT, command=cmd, x=525199551, y=134050147, z=z, **kw)


SENT = (
    _nav(Command.NAV_TAKEOFF, 19.1234),
    MissionItem(seq=1, frame=Frame.MISSION, command=Command.DO_MOUNT_CONTROL, param1=-90.0, z=2.0),
    MissionItem(seq=2, frame=Frame.MISSION, command=Command.DO_CHANGE_SPEED, param1=1.0, param2=4.5291, param3=-1.0),
    replace(_nav(Command.NAV_WAYPOINT, 20.1234, param1=2.7, param2=1.5, param3=0.5, param4=math.nan), seq=3),
    MissionItem(seq=4, frame=Frame.MISSION, command=Command.VIDEO_START_CAPTURE),
    replace(_nav(Command.NAV_WAYPOINT, 47.0787), seq=5),
    MissionItem(seq=6, frame=Frame.MISSION, command=Command.VIDEO_STOP_CAPTURE),
    replace(_nav(Command.NAV_LAND, 0.0), seq=7),
)
# What ArduCopter 4.7 SITL read back for these (measured with an upload/read-back probe, December 2026):
# NAV frames 6 -> 3, DO frames 2 -> 0, altitudes truncated to cm (19.12, 20.12, 47.07), the waypoint keeping only
# its hold in whole seconds, NAV_LAND param4 1, params as float32.
ARDUCOPTER_HAS = (
    replace(SENT[0], frame=3, z=19.119998931884766),
    replace(SENT[1], frame=0),
    replace(SENT[2], frame=0, param2=4.529099941253662),
    replace(SENT[3], frame=3, z=20.119998931884766, param1=2.0, param2=0.0, param3=0.0, param4=0.0),
    replace(SENT[4], frame=0),
    replace(SENT[5], frame=3, z=47.06999969482422),
    replace(SENT[6], frame=0),
    replace(SENT[7], frame=3, param4=1.0),
)


def test_arducopters_own_storage_passes_and_an_echo_would_not_be_expected() -> None:
    assert compare_readback(SENT, ARDUCOPTER_HAS, "ardupilot") is None
    m = compare_readback(SENT, ARDUCOPTER_HAS, "px4")  # PX4 keeps items as sent: ArduPilot's form is a change
    assert m is not None and m.seq == 1  # the DO item now in frame 0


@pytest.mark.parametrize(("seq", "change"), [
    (5, {"x": ARDUCOPTER_HAS[5].x + 100}),  # moved ~1.1 m north
    (5, {"z": 47.06999969482422 + 0.01}),  # 1 cm higher: beyond the truncation
    (3, {"param1": 3.0}),  # another hold
    (2, {"param2": 5.0}),  # another speed
    (4, {"command": int(Command.VIDEO_STOP_CAPTURE)}),  # another command
    (0, {"frame": 0}),  # altitude now above sea level, not above home
])
def test_a_change_beyond_the_storage_rounding_is_refused(seq: int, change: dict) -> None:
    got = list(ARDUCOPTER_HAS)
    got[seq] = replace(got[seq], **change)
    m = compare_readback(SENT, got, "ardupilot")
    assert m is not None and m.seq == seq and f"seq {seq}" in m.reason and "ardupilot" in m.reason


def test_fence_and_rally_rules() -> None:
    vertex = MissionItem(seq=0, frame=0, command=Command.FENCE_POLYGON_VERTEX_INCLUSION, param1=4.0, x=1, y=2,
                         autocontinue=0, mission_type=F)
    ret = MissionItem(seq=1, frame=6, command=Command.FENCE_RETURN_POINT, x=1, y=2, z=20.55, autocontinue=0,
                      mission_type=F)
    rally = MissionItem(seq=0, frame=6, command=Command.NAV_RALLY_POINT, x=1, y=2, z=20.1234, autocontinue=0,
                        mission_type=R)
    assert expected_readback(ret, "ardupilot").z == 0.0 and expected_readback(ret, "ardupilot").frame == 0
    assert expected_readback(rally, "ardupilot").z == 20.0 and expected_readback(rally, "ardupilot").frame == 3
    assert compare_readback((vertex, ret), (vertex, replace(ret, frame=0, z=0.0)), "ardupilot") is None
    assert compare_readback((rally,), (replace(rally, frame=3, z=20.0),), "ardupilot") is None
    assert compare_readback((rally,), (replace(rally, frame=3, z=21.0),), "ardupilot") is not None
    assert compare_readback((vertex,), (replace(vertex, x=2),), "ardupilot") is None  # 1e-7 degree
    assert compare_readback((vertex,), (replace(vertex, x=3),), "ardupilot") is not None


def test_centimetre_truncation_is_float32_arithmetic() -> None:
    """49.98 is 49.97999954 in float32; times 100 in float32 it is 4998.0, so ArduPilot stores 4998 cm."""
    assert expected_readback(_nav(Command.NAV_WAYPOINT, 49.98), "ardupilot").z == pytest.approx(49.98)
    assert expected_readback(_nav(Command.NAV_WAYPOINT, 47.0787), "ardupilot").z == pytest.approx(47.07)
