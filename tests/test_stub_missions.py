"""sitl_stub mission protocol over real UDP: accepted uploads and downloads for every type and profile."""

from __future__ import annotations

import math

import pytest
from _stub_gcs import Gcs, e7, opaque_of, simple_mission, square_fence, wp

from sitl_stub import FleetConfig, StubFleet

pytestmark = pytest.mark.timeout(60)

RALLY = [(6, 5100, 0.0, 0.0, 0.0, 0.0, *wp(10.0, 10.0, 0.0)[6:8], 15.0)]


def _fleet(profile: str, **kw) -> StubFleet:
    kw.setdefault("no_space_s", 0.0)
    return StubFleet(FleetConfig(vehicles=1, profile=profile, **kw))


@pytest.mark.parametrize("profile", ["ardupilot", "px4"])
@pytest.mark.parametrize("mission_type", [0, 1, 2])
def test_upload_then_download_each_type(profile: str, mission_type: int) -> None:
    items = {0: simple_mission(), 1: square_fence(200.0), 2: RALLY}[mission_type]
    if profile == "ardupilot" and mission_type == 0:
        items = [(0, 16, 0, 0, 0, 0, e7(1.0), e7(2.0), 3.0)] + items  # seq 0 = home slot
    with _fleet(profile) as fleet, Gcs() as gcs:
        addr, sysid = fleet.addresses[0], fleet.sysids[0]
        ack, seen = gcs.upload(addr, sysid, items, mission_type)
        assert ack is not None and ack.type == 0, gcs.texts()
        assert ack.mission_type == mission_type
        expected_request = "MISSION_REQUEST" if profile == "ardupilot" else "MISSION_REQUEST_INT"
        assert set(seen) == {expected_request} and len(seen) == len(items)
        count, got = gcs.download(addr, sysid, mission_type)
        assert count is not None and count.count == len(items) == len(got)
        for k, (sent, item) in enumerate(zip(items, got, strict=True)):
            assert item.seq == k and item.mission_type == mission_type
            if profile == "ardupilot" and mission_type == 0 and k == 0:
                home = fleet.report()["vehicles"][0]["home"]
                assert item.x == e7(home["lat"]) and item.y == e7(home["lon"])  # seq 0 is the vehicle's home
                assert item.z == pytest.approx(home["alt_amsl_m"], abs=0.01)
                continue
            frame, cmd, p1, p2, p3, p4, x, y, z = sent
            assert (item.command, item.x, item.y) == (cmd, x, y)
            assert item.z == pytest.approx(z, abs=1e-3)
            assert item.param1 == pytest.approx(p1) and item.param2 == pytest.approx(p2)
            if profile == "ardupilot" and frame == 6:
                assert item.frame == 3  # ArduPilot hands frames back in the non-INT numbering
            elif profile == "ardupilot" and mission_type == 0 and cmd not in (16, 21, 22):
                assert item.frame == 0  # ... and DO items in frame 0 (measured on ArduCopter 4.7 SITL)
            else:
                assert item.frame == frame
        stored = fleet.stored_mission(0, mission_type)
        assert len(stored) == len(items)
        if profile == "px4":
            assert opaque_of(ack) != 0 and opaque_of(count) == opaque_of(ack)
        assert fleet.wait_until(lambda r: r["vehicles"][0]["transfers"][-1]["result"] != "PENDING", 2.0)
        rep = fleet.report()["vehicles"][0]
        directions = [(t["direction"], t["result"]) for t in rep["transfers"]]
        assert directions == [("upload", "ACCEPTED"), ("download", "ACCEPTED")]


@pytest.mark.parametrize("profile", ["ardupilot", "px4"])
def test_legacy_request_is_answered_with_item_int_and_clear_all(profile: str) -> None:
    with _fleet(profile) as fleet, Gcs() as gcs:
        addr, sysid = fleet.addresses[0], fleet.sysids[0]
        items = simple_mission(2)
        if profile == "ardupilot":
            items = [items[0]] + items
        ack, _ = gcs.upload(addr, sysid, items)
        assert ack is not None and ack.type == 0
        count, got = gcs.download(addr, sysid, 0, legacy=True)
        assert len(got) == len(items) and all(m.get_type() == "MISSION_ITEM_INT" for m in got)
        gcs.send(gcs.mav.mission_clear_all_encode(sysid, 1, 255), addr)
        ack = gcs.recv("MISSION_ACK", 2.0, src=sysid)
        assert ack is not None and ack.type == 0 and ack.mission_type == 255
        left = fleet.stored_mission(0, 0)
        assert len(left) == (1 if profile == "ardupilot" else 0)  # ArduPilot keeps home


def test_ardupilot_stores_items_as_arducopter_does() -> None:
    """What ArduCopter 4.7 SITL handed back for each kind of item (../shared/ardupilot/README.md and our own
    upload/read-back of every kind): NaN yaw accepted but stored as 0, only the hold of a waypoint kept (whole
    seconds), altitudes truncated to whole centimetres (float32 arithmetic), NAV_LAND param4 read as 1, DO items
    in frame 0, rally altitudes in whole metres, a fence return point without altitude."""
    with _fleet("ardupilot") as fleet, Gcs() as gcs:
        addr, sysid = fleet.addresses[0], fleet.sysids[0]
        item = list(wp(10, 10, 47.0787))
        item[5] = math.nan  # yaw
        item[2], item[3], item[4] = 2.7, 1.5, 0.5  # hold, acceptance radius, pass-by
        land = list(wp(0, 0, 0, command=21))
        speed = (2, 178, 1.0, 4.5291, -1.0, 0.0, 0, 0, 0.0)
        ack, _ = gcs.upload(addr, sysid, [tuple(item), tuple(item), speed, tuple(land)])
        assert ack is not None and ack.type == 0
        _, got = gcs.download(addr, sysid)
        w, sp, ld = got[1], got[2], got[3]
        assert (w.frame, w.param1, w.param2, w.param3, w.param4) == (3, 2.0, 0.0, 0.0, 0.0)
        assert w.z == pytest.approx(47.07, abs=1e-4)
        assert (sp.frame, sp.param2) == (0, pytest.approx(4.5291, abs=1e-5))
        assert (ld.frame, ld.param4) == (3, 1.0)
        assert fleet.stored_mission(0)[1]["param4"] == 0.0
        rally = [(6, 5100, 0, 0, 0, 0, *wp(0, 0, 0)[6:8], 20.1234)]
        assert gcs.upload(addr, sysid, rally, mission_type=2)[0].type == 0
        assert gcs.download(addr, sysid, 2)[1][0].z == 20.0
        fence = square_fence(30.0) + [(6, 5000, 0, 0, 0, 0, *wp(0, 0, 0)[6:8], 20.55)]
        assert gcs.upload(addr, sysid, fence, mission_type=1)[0].type == 0
        ret = gcs.download(addr, sysid, 1)[1][-1]
        assert (ret.frame, ret.z) == (0, 0.0)


def test_px4_opaque_id_in_mission_current_and_changes_with_items() -> None:
    with _fleet("px4") as fleet, Gcs() as gcs:
        addr, sysid = fleet.addresses[0], fleet.sysids[0]
        ack1, _ = gcs.upload(addr, sysid, simple_mission(2))
        ack2, _ = gcs.upload(addr, sysid, simple_mission(3))
        assert ack1.type == ack2.type == 0
        assert opaque_of(ack1) != opaque_of(ack2)
        gcs.drain(0.05)
        cur = gcs.recv("MISSION_CURRENT", 3.0, src=sysid)
        assert cur is not None and opaque_of(cur) == opaque_of(ack2)
        assert cur.mission_state == 2  # NOT_STARTED: feasible


def test_ardupilot_accepts_legacy_float_mission_item_and_broadcast_target() -> None:
    with _fleet("ardupilot") as fleet, Gcs() as gcs:
        addr, sysid = fleet.addresses[0], fleet.sysids[0]
        lat, lon = -35.3631, 149.1653
        gcs.send(gcs.mav.mission_count_encode(0, 0, 2, 0), addr)  # target_system 0: ArduPilot processes it
        for seq in range(2):
            req = gcs.recv("MISSION_REQUEST", 2.0, src=sysid)
            assert req is not None and req.seq == seq
            gcs.send(gcs.mav.mission_item_encode(sysid, 1, seq, 3, 16, 0, 1, 0, 0, 0, 0, lat, lon, 12.5), addr)
        ack = gcs.recv("MISSION_ACK", 2.0, src=sysid)
        assert ack is not None and ack.type == 0
        stored = fleet.stored_mission(0)[1]
        assert (stored["z"], stored["frame"]) == (12.5, 3)
        assert abs(stored["x"] - e7(lat)) <= 40 and abs(stored["y"] - e7(lon)) <= 80  # float32 degrees on the wire
