"""protocol.mission_state: which MISSION_CURRENT NO_MISSION after an upload means the vehicle dropped it."""

from __future__ import annotations

from gcs_planner.protocol.mission_state import MISSION_STATE_NO_MISSION as NO
from gcs_planner.protocol.mission_state import dropped_after_upload

NOT_STARTED = 2


def test_a_report_of_the_state_before_the_upload_is_no_drop() -> None:
    # PX4 SITL after the ACK: still NO_MISSION / total 65535 for a report, then the new 89-item mission
    assert not dropped_after_upload([(NO, 0, 65535), (NO, 0, 65535), (NOT_STARTED, 0, 89)], 89)
    assert not dropped_after_upload([(NO, 0, 65535)], 89)  # nothing else yet: the read-back has the items
    assert not dropped_after_upload([(NO, 7, 65535), (NOT_STARTED, 0xBEEF, 89)], 89, opaque_id=0xBEEF)


def test_no_mission_after_the_new_mission_was_shown_or_naming_it_is_a_drop() -> None:
    assert dropped_after_upload([(NO, 0, 65535), (NOT_STARTED, 0, 89), (NO, 0, 65535)], 89)
    assert dropped_after_upload([(NOT_STARTED, 0xBEEF, 89), (NO, 0, 0)], 89, opaque_id=0xBEEF)
    assert dropped_after_upload([(NO, 0xBEEF, 0)], 89, opaque_id=0xBEEF)


def test_with_opaque_ids_only_the_new_id_shows_the_new_mission() -> None:
    # the old mission had the same count: with opaque ids, its reports do not count as showing the new one
    assert not dropped_after_upload([(NOT_STARTED, 0x1111, 89), (NO, 0, 65535)], 89, opaque_id=0xBEEF)
    # an old mission of another count, reported before the navigator took up the new one, is no drop either
    assert not dropped_after_upload([(NOT_STARTED, 0, 12), (NOT_STARTED, 0, 89)], 89)
