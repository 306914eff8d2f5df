"""Did a vehicle drop the mission it just accepted? Read from its MISSION_CURRENT reports (no I/O).

PX4 checks a mission after its MISSION_ACK ACCEPTED and may drop it (mission_state NO_MISSION, with a STATUSTEXT
"Mission rejected: ..."). But PX4 streams MISSION_CURRENT once a second from its navigator, which takes up a new
mission a moment after the ACK (longer on a loaded machine): a report of the state *before* the upload, NO_MISSION
when the vehicle had none, can arrive well after the ACK. Measured on PX4 SITL (main of 2026-05): the report
after the ACK still said NO_MISSION, total 65535; with five instances on two cores that read as a refusal.
So a NO_MISSION counts only once the vehicle has shown it holds the new mission, or when it names it.
"""

from __future__ import annotations

from collections.abc import Iterable

MISSION_STATE_NO_MISSION = 1


def dropped_after_upload(reports: Iterable[tuple[int, int, int]], count: int, opaque_id: int = 0) -> bool:
    """`reports`: (mission_state, mission_id, total) of each MISSION_CURRENT since the upload began, in order.

    True when a NO_MISSION follows a report showing the new mission (its opaque id when the ACK gave one, else
    its item count, in a state other than NO_MISSION), or names the new mission itself."""
    shown = False
    for state, mission_id, total in reports:
        ours = opaque_id != 0 and mission_id == opaque_id
        if state == MISSION_STATE_NO_MISSION:
            if shown or ours:
                return True
        elif ours or (opaque_id == 0 and total == count):
            shown = True
    return False
