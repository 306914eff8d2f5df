"""Every refusal of the two stub profiles, with its MAV_MISSION_RESULT, over real UDP."""

from __future__ import annotations

import math
import time

import pytest
from _stub_gcs import Gcs, e7, opaque_of, simple_mission, square_fence, wp

import sitl_stub.mission_server as mission_server
from sitl_stub import FleetConfig, StubFleet

pytestmark = pytest.mark.timeout(60)

R = {"ACCEPTED": 0, "ERROR": 1, "UNSUPPORTED_FRAME": 2, "UNSUPPORTED": 3, "NO_SPACE": 4, "INVALID": 5,
     "INVALID_PARAM1": 6, "INVALID_PARAM2": 7, "INVALID_PARAM3": 8, "INVALID_PARAM4": 9, "INVALID_PARAM5_X": 10,
     "INVALID_PARAM6_Y": 11, "INVALID_PARAM7": 12, "INVALID_SEQUENCE": 13, "DENIED": 14, "OPERATION_CANCELLED": 15}
HOME = (0, 16, 0.0, 0.0, 0.0, 0.0, e7(-35.0), e7(149.0), 0.0)
GOOD = wp(10, 10, 10)


def _set(item: tuple, **kw) -> tuple:
    names = ["frame", "command", "p1", "p2", "p3", "p4", "x", "y", "z"]
    values = list(item)
    for k, v in kw.items():
        values[names.index(k)] = v
    return tuple(values)


AP_ITEM_CASES = [
    ("INVALID", _set(GOOD, command=0)),
    ("INVALID_PARAM1", _set(GOOD, p1=math.nan)),
    ("INVALID_PARAM2", _set(GOOD, p2=math.nan)),
    ("INVALID_PARAM3", _set(GOOD, p3=math.nan)),
    ("INVALID_PARAM4", _set(GOOD, command=20, p4=math.nan)),
    ("UNSUPPORTED", _set(GOOD, command=31999)),
    ("UNSUPPORTED_FRAME", _set(GOOD, frame=1)),
    ("INVALID_PARAM5_X", _set(GOOD, x=e7(91.0))),
    ("INVALID_PARAM6_Y", _set(GOOD, y=e7(-180.5))),
    ("INVALID_PARAM7", _set(GOOD, z=math.inf)),
    ("INVALID_PARAM7", _set(GOOD, z=1e6)),
]


@pytest.fixture(scope="module")
def ap_fleet():
    with StubFleet(FleetConfig(vehicles=1, profile="ardupilot", no_space_s=0.0, max_items=20)) as fleet:
        yield fleet


@pytest.fixture(scope="module")
def px4_fleet():
    with StubFleet(FleetConfig(vehicles=1, profile="px4", max_items=20)) as fleet:
        yield fleet


@pytest.mark.parametrize(("name", "bad"), AP_ITEM_CASES)
def test_ardupilot_item_rules(ap_fleet: StubFleet, name: str, bad: tuple) -> None:
    with Gcs() as gcs:
        addr, sysid = ap_fleet.addresses[0], ap_fleet.sysids[0]
        ack, seen = gcs.upload(addr, sysid, [HOME, GOOD, bad, GOOD])
        assert ack is not None and ack.type == R[name], (name, ack, gcs.texts())
        assert len(seen) == 3  # refused at the bad item (seq 2), the rest never requested
        rec = ap_fleet.report()["vehicles"][0]["transfers"][-1]
        assert rec["result"] == name and "item 2" in rec["reason"]
        gcs.drain(0.05)
        assert any("item 2" in t for t in gcs.texts())  # a STATUSTEXT for every refusal


def test_ardupilot_nan_param4_allowed_for_waypoint_land_takeoff(ap_fleet: StubFleet) -> None:
    with Gcs() as gcs:
        items = [HOME] + [_set(GOOD, command=c, p4=math.nan) for c in (22, 16, 21)]
        ack, _ = gcs.upload(ap_fleet.addresses[0], ap_fleet.sysids[0], items)
        assert ack is not None and ack.type == 0


def test_ardupilot_capacity_no_space(ap_fleet: StubFleet) -> None:
    with Gcs() as gcs:
        ack, seen = gcs.upload(ap_fleet.addresses[0], ap_fleet.sysids[0], [GOOD] * 21)
        assert ack is not None and ack.type == R["NO_SPACE"] and seen == []


def test_ardupilot_altitude_ceiling_param_and_refusal(ap_fleet: StubFleet) -> None:
    with Gcs() as gcs:
        addr, sysid = ap_fleet.addresses[0], ap_fleet.sysids[0]
        gcs.send(gcs.mav.param_set_encode(sysid, 1, b"FENCE_ALT_MAX", 30.0, 9), addr)
        pv = gcs.recv("PARAM_VALUE", 2.0, src=sysid)
        assert pv is not None and pv.param_value == pytest.approx(30.0)
        gcs.send(gcs.mav.param_request_read_encode(sysid, 1, b"FENCE_ALT_MAX", -1), addr)
        pv = gcs.recv("PARAM_VALUE", 2.0, src=sysid)
        assert pv is not None and pv.param_id == "FENCE_ALT_MAX" and pv.param_value == pytest.approx(30.0)
        try:
            ack, _ = gcs.upload(addr, sysid, [HOME, wp(5, 5, 20), wp(10, 5, 45.5)])
            assert ack is not None and ack.type == R["INVALID_PARAM7"]
            gcs.drain(0.05)
            assert any("item 2" in t and "45.5" in t for t in gcs.texts()), gcs.texts()
        finally:
            gcs.send(gcs.mav.param_set_encode(sysid, 1, b"FENCE_ALT_MAX", 0.0, 9), addr)
            assert gcs.recv("PARAM_VALUE", 2.0, src=sysid) is not None


def test_ardupilot_seq_ahead_is_invalid_sequence(ap_fleet: StubFleet) -> None:
    with Gcs() as gcs:
        ack, _ = gcs.upload(ap_fleet.addresses[0], ap_fleet.sysids[0], [HOME, GOOD, GOOD], seq_offset=1)
        assert ack is not None and ack.type == R["INVALID_SEQUENCE"]


@pytest.mark.parametrize(("why", "fence"), [
    ("vertex count", square_fence(50.0)[:2] and [_set(v, p1=2.0) for v in square_fence(50.0)[:2]]),
    ("changes type", square_fence(50.0)[:3] + [_set(square_fence(50.0)[3], command=5002)]),
    ("radius", [(0, 5003, 0.0, 0, 0, 0, *GOOD[6:8], 0.0)]),
    ("return point", [(0, 5000, 0, 0, 0, 0, *GOOD[6:8], 0.0)] * 2),
])
def test_ardupilot_fence_validated_at_end(ap_fleet: StubFleet, why: str, fence: list) -> None:
    with Gcs() as gcs:
        addr, sysid = ap_fleet.addresses[0], ap_fleet.sysids[0]
        ok = square_fence(300.0)
        ack, _ = gcs.upload(addr, sysid, ok, mission_type=1)
        assert ack.type == 0
        ack, seen = gcs.upload(addr, sysid, fence, mission_type=1)
        assert ack is not None and ack.type == R["ERROR"] and len(seen) == len(fence)  # only at the end
        assert why in ap_fleet.report()["vehicles"][0]["transfers"][-1]["reason"]
        assert len(ap_fleet.stored_mission(0, 1)) == len(ok)  # the fence is replaced only when valid


def test_ardupilot_no_space_right_after_boot() -> None:
    with StubFleet(FleetConfig(vehicles=1, profile="ardupilot", no_space_s=0.4)) as fleet, Gcs() as gcs:
        addr, sysid = fleet.addresses[0], fleet.sysids[0]
        ack, _ = gcs.upload(addr, sysid, [HOME, GOOD])
        assert ack is not None and ack.type == R["NO_SPACE"]
        gcs.drain(0.1)
        assert any("Only 0 items" in t for t in gcs.texts())
        time.sleep(0.45)
        ack, _ = gcs.upload(addr, sysid, [HOME, GOOD])
        assert ack is not None and ack.type == 0


def test_ardupilot_not_atomic_and_timeout_cancels(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(mission_server.TIMING, "ardupilot",
                        mission_server.Timing(retry_s=0.1, abort_s=0.5, max_retries=20, cancel_on_abort=True))
    with StubFleet(FleetConfig(vehicles=1, profile="ardupilot", no_space_s=0.0)) as fleet, Gcs() as gcs:
        addr, sysid = fleet.addresses[0], fleet.sysids[0]
        old = [HOME] + [wp(10 * k, 0, 10) for k in range(1, 6)]
        assert gcs.upload(addr, sysid, old)[0].type == 0
        new = [HOME] + [wp(0, 10 * k, 20) for k in range(1, 4)]
        ack, seen = gcs.upload(addr, sysid, new, stop_after=2)  # answer home and item 1, then go silent
        assert ack is None
        rerequested = gcs.recv("MISSION_REQUEST", 1.0, src=sysid)
        assert rerequested is not None and rerequested.seq == 2  # re-request of the expected item
        ack = gcs.recv("MISSION_ACK", 2.0, src=sysid)
        assert ack is not None and ack.type == R["OPERATION_CANCELLED"]
        stored = fleet.stored_mission(0)
        assert len(stored) == 4  # truncated at the new COUNT
        assert stored[1]["z"] == 20.0 and stored[2]["z"] == 10.0  # new item 1, then what was left of the old one


def test_second_gcs_is_denied_and_first_completes() -> None:
    with StubFleet(FleetConfig(vehicles=1, profile="ardupilot", no_space_s=0.0)) as fleet, \
            Gcs(sysid=255) as first, Gcs(sysid=254) as second:
        addr, sysid = fleet.addresses[0], fleet.sysids[0]
        items = [HOME, GOOD, GOOD]
        first.send(first.mav.mission_count_encode(sysid, 1, len(items), 0), addr)
        assert first.recv("MISSION_REQUEST", 2.0, src=sysid).seq == 0
        ack, _ = second.upload(addr, sysid, [HOME, GOOD])
        assert ack is not None and ack.type == R["DENIED"]
        ack, _ = first.upload(addr, sysid, items, send_count=False)  # answers the re-request of seq 0
        assert ack is not None and ack.type == 0
        assert len(fleet.stored_mission(0)) == 3


# ------------------------------------------------------------------------------------------------ px4
@pytest.mark.parametrize(("name", "bad"), [("UNSUPPORTED", _set(GOOD, command=31999)),
                                           ("UNSUPPORTED_FRAME", _set(GOOD, frame=10))])
def test_px4_item_rules(px4_fleet: StubFleet, name: str, bad: tuple) -> None:
    with Gcs() as gcs:
        ack, seen = gcs.upload(px4_fleet.addresses[0], px4_fleet.sysids[0], [GOOD, bad])
        assert ack is not None and ack.type == R[name]
        assert set(seen) == {"MISSION_REQUEST_INT"}


def test_px4_capacity_no_space(px4_fleet: StubFleet) -> None:
    with Gcs() as gcs:
        ack, _ = gcs.upload(px4_fleet.addresses[0], px4_fleet.sysids[0], [GOOD] * 21)
        assert ack is not None and ack.type == R["NO_SPACE"]


def test_px4_wrong_seq_ignored_then_rerequested(px4_fleet: StubFleet) -> None:
    with Gcs() as gcs:
        addr, sysid = px4_fleet.addresses[0], px4_fleet.sysids[0]
        gcs.send(gcs.mav.mission_count_encode(sysid, 1, 2, 0), addr)
        req = gcs.recv("MISSION_REQUEST_INT", 2.0, src=sysid)
        assert req.seq == 0
        gcs.send(gcs.mav.mission_item_int_encode(sysid, 1, 1, *_args(GOOD)), addr)  # wrong seq
        again = gcs.recv(("MISSION_REQUEST_INT", "MISSION_ACK"), 2.0, src=sysid)
        assert again.get_type() == "MISSION_REQUEST_INT" and again.seq == 0
        ack, _ = gcs.upload(addr, sysid, [simple_mission()[0], GOOD], send_count=False)
        assert ack is None or ack.type == 0  # may already be answered; then the transfer is complete
        assert px4_fleet.wait_until(lambda r: r["vehicles"][0]["transfers"][-1]["result"] == "ACCEPTED", 2.0)


def _args(item: tuple) -> tuple:
    frame, cmd, p1, p2, p3, p4, x, y, z = item
    return (frame, cmd, 0, 1, p1, p2, p3, p4, x, y, z, 0)


def test_px4_atomic_previous_mission_survives_aborted_upload(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(mission_server.TIMING, "px4",
                        mission_server.Timing(retry_s=0.1, abort_s=0.4, max_retries=20, cancel_on_abort=False))
    with StubFleet(FleetConfig(vehicles=1, profile="px4")) as fleet, Gcs() as gcs:
        addr, sysid = fleet.addresses[0], fleet.sysids[0]
        old = simple_mission(3)
        ack, _ = gcs.upload(addr, sysid, old)
        assert ack.type == 0
        before = fleet.stored_mission(0)
        ack, _ = gcs.upload(addr, sysid, simple_mission(5, alt_m=20.0), stop_after=3)
        assert ack is None
        assert gcs.recv("MISSION_ACK", 1.0, src=sysid) is None  # px4 gives up silently
        assert fleet.wait_until(lambda r: r["vehicles"][0]["transfers"][-1]["result"] == "TIMEOUT", 2.0)
        assert fleet.stored_mission(0) == before
        assert fleet.report()["vehicles"][0]["opaque_ids"]["mission"] == opaque_of(ack or _last_ack(gcs))


def _last_ack(gcs: Gcs):
    return [m for m in gcs.log if m.get_type() == "MISSION_ACK"][0]


@pytest.mark.parametrize(("why", "fence", "mission", "ceiling"), [
    ("takeoff must be the first", None, [wp(5, 5, 10), (6, 22, 0, 0, 0, 0, *wp(0, 0, 0)[6:8], 10.0)], None),
    ("geofence", square_fence(50.0), simple_mission(2)[:2] + [wp(80, 0, 10)], None),
    ("first waypoint too far", None, [(6, 22, 0, 0, 0, 0, *wp(1000, 0, 0)[6:8], 10.0), wp(1000, 10, 10)], None),
    ("closer than", None, simple_mission(0) + [wp(30, 30, 10), wp(30, 30, 10.01)], None),
    ("ceiling", None, simple_mission(2, alt_m=40.0), 30.0),
])
def test_px4_feasibility_rejection(why: str, fence: list | None, mission: list, ceiling: float | None) -> None:
    with StubFleet(FleetConfig(vehicles=1, profile="px4", altitude_ceiling_m=ceiling)) as fleet, Gcs() as gcs:
        addr, sysid = fleet.addresses[0], fleet.sysids[0]
        if fence is not None:
            assert gcs.upload(addr, sysid, fence, mission_type=1)[0].type == 0
        ack, _ = gcs.upload(addr, sysid, mission)
        assert ack is not None and ack.type == 0  # accepted by the protocol ...
        cur = None
        until = time.monotonic() + 2.0
        while time.monotonic() < until:
            cur = gcs.recv("MISSION_CURRENT", 0.5, src=sysid)
            if cur is not None and cur.mission_state == 1:
                break
        assert cur is not None and cur.mission_state == 1  # ... then NO_MISSION after the feasibility check
        gcs.drain(0.05)
        assert any(t.startswith("Mission rejected:") and why in t for t in gcs.texts()), gcs.texts()
        assert why in fleet.report()["vehicles"][0]["mission_rejected"]
        arm = gcs.command(addr, sysid, 400, 1.0)
        assert arm is not None and arm.result == 2  # DENIED: no valid mission


def test_px4_feasible_mission_with_fence_is_not_started() -> None:
    with StubFleet(FleetConfig(vehicles=1, profile="px4")) as fleet, Gcs() as gcs:
        addr, sysid = fleet.addresses[0], fleet.sysids[0]
        assert gcs.upload(addr, sysid, square_fence(200.0), mission_type=1)[0].type == 0
        assert gcs.upload(addr, sysid, simple_mission(3))[0].type == 0
        assert fleet.report()["vehicles"][0]["mission_state"] == "NOT_STARTED"
