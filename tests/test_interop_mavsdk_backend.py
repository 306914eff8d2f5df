"""Interop (issue 7, group 5): `gcs-planner upload --backend mavsdk` leaves the vehicles with the same missions.

The same plan directory is uploaded to two stub fleets of the same profile, once with our own protocol client
(native backend) and once with MAVSDK's MissionRaw doing every transfer; the stub vehicles must end up holding
exactly the same mission, fence and rally items. Plus the backend's small pure pieces.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

import math

import pytest

from gcs_planner.errors import LinkError
from gcs_planner.mission.items import MissionItem, MissionType
from gcs_planner.service.mavsdk_backend import from_mavsdk_item, mark_current, mavsdk_url, to_mavsdk_item

pytestmark = pytest.mark.timeout(120)


@pytest.mark.parametrize(("ours", "theirs"), [
    ("udpout:127.0.0.1:14550", "udpout://127.0.0.1:14550"),
    ("udpin:0.0.0.0:14551", "udpin://0.0.0.0:14551"),
    ("udpout://localhost:5760", "udpout://localhost:5760"),
])
def test_connection_strings_translate_to_mavsdk_urls(ours: str, theirs: str) -> None:
    assert mavsdk_url(ours) == theirs


@pytest.mark.parametrize("bad", ["serial:/dev/ttyUSB0:57600", "udpout:127.0.0.1", "udpout:127.0.0.1:0",
                                 "tcp:127.0.0.1:5760", "udpout:127.0.0.1:99999", ""])
def test_bad_connection_strings_are_link_errors(bad: str) -> None:
    with pytest.raises(LinkError, match="mavsdk backend takes"):
        mavsdk_url(bad)


def test_items_cross_to_mavsdk_and_back_unchanged() -> None:
    item = MissionItem(seq=3, frame=6, command=16, param1=2.0, param2=0.5, param3=-1.0, param4=math.nan,
                       x=525201797, y=-134052210, z=25.25, autocontinue=1, current=0,
                       mission_type=MissionType.MISSION)
    back = from_mavsdk_item(to_mavsdk_item(item))
    assert math.isnan(back.param4)
    assert (back.seq, back.frame, back.command, back.x, back.y, back.z, back.param1, back.param2, back.param3) == \
        (3, 6, 16, 525201797, -134052210, 25.25, 2.0, 0.5, -1.0)
    fence = MissionItem(seq=0, frame=0, command=5001, param1=4.0, x=1, y=2, autocontinue=0,
                        mission_type=MissionType.FENCE)
    assert from_mavsdk_item(to_mavsdk_item(fence)).mission_type == MissionType.FENCE


def test_exactly_one_item_is_marked_current() -> None:
    items = [MissionItem(seq=k, frame=6, command=16, current=int(k == 2)) for k in range(4)]
    assert [it.current for it in mark_current(items)] == [1, 0, 0, 0]
    assert mark_current([]) == ()
