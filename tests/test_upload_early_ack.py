"""An early MISSION_ACK ACCEPTED (before the last item was requested) is never success, with or without
read-back (review finding 11, upload part): the transfer keeps going, restarts, or ends in TIMEOUT."""

from __future__ import annotations

from gcs_planner.mission.items import Command, Frame, MissionItem, MissionResult, MissionType
from gcs_planner.protocol import TransferConfig, Upload
from gcs_planner.protocol.messages import MissionAck, MissionCount, MissionItemMessage, MissionRequest

M = MissionType.MISSION
CFG = TransferConfig(timeout_s=1.0, retries=2, restarts=1)


def _items(n: int) -> tuple[MissionItem, ...]:
    return tuple(MissionItem(seq=k, frame=Frame.GLOBAL_RELATIVE_ALT_INT, command=Command.NAV_WAYPOINT,
                             x=525200000 + k, y=134050000, z=30.0, mission_type=M) for k in range(n))


def _poll_until_done(up: Upload, now: float, limit_s: float = 60.0) -> float:
    end = now + limit_s
    while not up.done and now < end:
        now = up.deadline_s if up.deadline_s is not None else now + 0.1
        up.poll(now)
    return now


def test_early_ack_is_not_success_and_ends_in_a_clear_timeout() -> None:
    up = Upload(_items(5), M, CFG)
    assert isinstance(up.start(0.0)[0], MissionCount)
    out = up.receive(MissionRequest(0, M), 0.1)
    assert isinstance(out[0], MissionItemMessage)
    up.receive(MissionAck(MissionResult.ACCEPTED, M), 0.2)  # after 1 of 5 items
    assert not up.done  # not taken as ACCEPTED
    _poll_until_done(up, 0.2)
    r = up.result
    assert r is not None and not r.ok and r.result == "TIMEOUT"
    assert "ACCEPTED" in r.reason and "before the last item" in r.reason


def test_early_ack_then_the_restart_completes_the_whole_list() -> None:
    up = Upload(_items(3), M, CFG)
    up.start(0.0)
    up.receive(MissionRequest(0, M), 0.1)
    up.receive(MissionAck(MissionResult.ACCEPTED, M), 0.2)
    now = 0.2
    while not up.done and now < 30.0:  # vehicle silent until our side starts over with MISSION_COUNT
        now = up.deadline_s if up.deadline_s is not None else now + 0.1
        if any(isinstance(m, MissionCount) for m in up.poll(now)):
            break
    assert not up.done
    for k in range(3):
        up.receive(MissionRequest(k, M), now + 0.1 * (k + 1))
    up.receive(MissionAck(MissionResult.ACCEPTED, M), now + 0.5)
    assert up.done and up.result is not None and up.result.ok and up.result.result == "ACCEPTED"
