"""Does a vehicle hold the mission it just accepted as a valid one? Read from its MISSION_CURRENT reports (no I/O).

PX4 checks a mission after its MISSION_ACK ACCEPTED; MISSION_CURRENT (streamed once a second) says NO_MISSION
until the check has passed and NOT_STARTED after, and older PX4 dropped a mission that failed it (NO_MISSION, with
a STATUSTEXT "Mission rejected: ..."). Measured on PX4 SITL (main of 2026-05), fence, rally and an 86-item mission
uploaded to a freshly booted vehicle: the first report after the ACK named the new mission (its opaque id and item
count) with NO_MISSION, the next one, a second later, NOT_STARTED. A report can also still describe the vehicle
before the upload. So a NO_MISSION alone is no refusal: the verdict waits for a report that shows the new mission
valid, and refuses a mission the vehicle named as not valid until the end of the wait, or dropped after showing it.
"""

from __future__ import annotations

from collections.abc import Iterable
from enum import Enum

MISSION_STATE_NO_MISSION = 1


class MissionVerdict(Enum):
    VALID = "valid"  # a report showed the new mission in a state other than NO_MISSION
    DROPPED = "dropped"  # NO_MISSION after the new mission was shown valid
    NOT_VALID = "not valid"  # the latest report naming the new mission says NO_MISSION (refused if it stays so)
    UNKNOWN = "unknown"  # no report about the new mission yet


def mission_verdict(reports: Iterable[tuple[int, int, int]], count: int, opaque_id: int = 0) -> MissionVerdict:
    """`reports`: (mission_state, mission_id, total) of each MISSION_CURRENT since the upload began, in order.

    A report is about the new mission when it carries the ACK's opaque id (vehicles that give one), else when its
    total is the uploaded item count."""
    verdict = MissionVerdict.UNKNOWN
    for state, mission_id, total in reports:
        ours = mission_id == opaque_id if opaque_id else total == count
        if state == MISSION_STATE_NO_MISSION:
            if verdict is MissionVerdict.VALID:
                return MissionVerdict.DROPPED
            if ours:
                verdict = MissionVerdict.NOT_VALID
        elif ours:
            verdict = MissionVerdict.VALID
    return verdict
