"""protocol.mission_state: what a vehicle's MISSION_CURRENT reports after an upload say about the new mission."""

from __future__ import annotations

from gcs_planner.protocol.mission_state import MISSION_STATE_NO_MISSION as NO
from gcs_planner.protocol.mission_state import MissionVerdict, mission_verdict

NOT_STARTED = 2
ID = 0x5532E9F8


def test_px4_sitl_after_a_fresh_boot_names_the_new_mission_not_valid_then_valid() -> None:
    # measured: 86 items, the first report after the ACK NO_MISSION with the new id, the next NOT_STARTED
    assert mission_verdict([(NO, ID, 86)], 86, ID) is MissionVerdict.NOT_VALID
    assert mission_verdict([(NO, ID, 86), (NOT_STARTED, ID, 86)], 86, ID) is MissionVerdict.VALID


def test_a_report_of_the_state_before_the_upload_says_nothing() -> None:
    assert mission_verdict([(NO, 0, 65535)], 86, ID) is MissionVerdict.UNKNOWN
    assert mission_verdict([(NOT_STARTED, 0x1111, 86)], 86, ID) is MissionVerdict.UNKNOWN  # the old, same-size one
    assert mission_verdict([(NO, 0, 65535), (NOT_STARTED, ID, 86)], 86, ID) is MissionVerdict.VALID
    assert mission_verdict([], 86, ID) is MissionVerdict.UNKNOWN


def test_no_mission_after_the_new_mission_was_valid_is_a_drop() -> None:
    assert mission_verdict([(NOT_STARTED, ID, 86), (NO, 0, 0)], 86, ID) is MissionVerdict.DROPPED
    assert mission_verdict([(NO, 0, 65535), (NOT_STARTED, 0, 89), (NO, 0, 65535)], 89) is MissionVerdict.DROPPED


def test_without_opaque_ids_the_item_count_names_the_mission() -> None:
    assert mission_verdict([(NOT_STARTED, 0, 12)], 89) is MissionVerdict.UNKNOWN
    assert mission_verdict([(NO, 0, 89)], 89) is MissionVerdict.NOT_VALID
    assert mission_verdict([(NO, 0, 89), (NOT_STARTED, 0, 89)], 89) is MissionVerdict.VALID
