"""Pure parts of sitl_stub without sockets: kinematics, geometry, local frame round trip, opaque ids, faults."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sitl_stub.faults import FaultInjector, FaultSpec
from sitl_stub.flight import ACCEL_MPS2, CLIMB_MPS, Flight, NavStep
from sitl_stub.proto import Item, items_crc32
from sitl_stub.validation import Fence, LocalFrame

ORIGIN = LocalFrame(-35.363262, 149.165237, 584.0)


def test_flight_speed_and_acceleration_are_bounded_and_waypoints_reached() -> None:
    f = Flight((0.0, 0.0, 0.0))
    steps = [NavStep(0, "takeoff", (0.0, 0.0, 10.0)), NavStep(1, "speed", speed_mps=7.0),
             NavStep(2, "waypoint", (100.0, 0.0, 10.0)), NavStep(3, "waypoint", (100.0, 50.0, 10.0), hold_s=2.0),
             NavStep(4, "land", (0.0, 0.0, 0.0))]
    f.armed = True
    f.start(steps)
    dt = 0.05
    last_speed, t, events = 0.0, 0.0, []
    while f.phase != "ground" and t < 200:
        before = list(f.pos)
        events += f.step(dt)
        t += dt
        moved = math.dist(before, f.pos) / dt
        assert moved <= 7.0 + 1e-6
        if f.phase != "ground":  # touchdown stops the vehicle
            assert abs(f.speed_mps - last_speed) <= ACCEL_MPS2 * dt + 1e-9
        last_speed = f.speed_mps
    assert f.completed and not f.armed and f.reached == [0, 2, 3, 4]
    assert f.max_alt_m == pytest.approx(10.0, abs=0.11)
    assert f.path_m == pytest.approx(10 + 100 + 50 + math.hypot(100, 50) + 10, abs=1.5)
    # 4 s climb + 2 s hold + ~275 m at <= 7 m/s + 10 m down at 1.5 m/s
    assert 10 / CLIMB_MPS + 2 + 275 / 7 + 10 / 1.5 < t < 70
    assert ("reached", 3) in events


def test_rtl_climbs_flies_home_and_lands_without_completing() -> None:
    f = Flight((5.0, 5.0, 0.0))
    f.armed = True
    f.start([NavStep(0, "takeoff", (0, 0, 8.0)), NavStep(1, "waypoint", (60.0, 5.0, 8.0))])
    for _ in range(100):
        f.step(0.1)
    f.return_to_launch("fence breach: test")
    t = 0.0
    while f.phase != "ground" and t < 100:
        f.step(0.1)
        t += 0.1
    assert f.phase == "ground" and not f.completed and not f.armed
    assert math.dist(f.pos, (5.0, 5.0, 0.0)) < 0.2
    assert f.max_alt_m == pytest.approx(15.0, abs=0.15)  # RTL_ALT


@settings(max_examples=200, deadline=None)
@given(e=st.floats(-5000, 5000), n=st.floats(-5000, 5000), u=st.floats(-100, 500))
def test_local_frame_round_trip(e: float, n: float, u: float) -> None:
    lat, lon, alt = ORIGIN.to_geodetic(e, n, u)
    back = ORIGIN.to_enu(lat, lon, alt)
    assert back == pytest.approx((e, n, u), abs=1e-6)


def test_fence_geometry() -> None:
    square = ((-10.0, -10.0), (10.0, -10.0), (10.0, 10.0), (-10.0, 10.0))
    fence = Fence(inclusion_polygons=(square,), exclusion_circles=((5.0, 5.0, 2.0),))
    assert fence.violation(0.0, 0.0) is None
    assert fence.violation(11.0, 0.0) == "outside the inclusion fence"
    assert fence.violation(5.5, 5.5) == "inside exclusion circle 0"
    assert Fence().empty and Fence().violation(1e6, 1e6) is None


def _item(seq: int, z: float) -> Item:
    return Item(seq, 6, 16, 0, 1, 0.0, 0.0, 0.0, math.nan, 1, 2, z, 0)


def test_opaque_id_is_a_crc_of_the_items() -> None:
    a = [_item(0, 10.0), _item(1, 20.0)]
    assert items_crc32(a) == items_crc32(list(a)) != 0
    assert items_crc32(a) != items_crc32([_item(0, 10.0), _item(1, 20.5)])
    assert items_crc32([]) == 0


def test_faults_are_seeded_and_near_their_rates() -> None:
    spec = FaultSpec(loss=0.3, duplicate=0.1, reorder=0.1, latency_ms=50.0)
    runs = []
    for _ in range(2):
        inj = FaultInjector(spec, seed=5)
        runs.append([tuple(inj.deliveries(100.0)) for _ in range(5000)])
    assert runs[0] == runs[1]
    dropped = sum(1 for d in runs[0] if not d) / 5000
    duplicated = sum(1 for d in runs[0] if len(d) == 2) / 5000
    assert dropped == pytest.approx(0.3, abs=0.03) and duplicated == pytest.approx(0.07, abs=0.02)
    assert all(100.025 <= t <= 100.0 + 0.05 + 0.031 + 0.012 for d in runs[0] for t in d)


def _msg(name: str, *args):
    from sitl_stub.proto import mavlink2

    codec = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    msg = getattr(codec, f"{name}_encode")(*args)
    msg.pack(codec)  # fills the header (source system/component)
    return msg


def test_mission_server_timeouts_are_plain_state_driven_by_time() -> None:
    from sitl_stub.mission_server import MissionServer

    srv = MissionServer("ardupilot", 1, (-35.0, 149.0, 500.0), max_items=50, boot_s=0.0, no_space_s=3.0,
                        ceiling_m=lambda: None)
    peer = ("127.0.0.1", 9)
    (ack, _, _), = srv.handle(_msg("mission_count", 1, 1, 3, 0), peer, now_s=1.0)
    assert ack.get_type() == "MISSION_ACK" and ack.type == 4  # NO_SPACE during the first 3 s
    (req, _, _), = srv.handle(_msg("mission_count", 1, 1, 3, 0), peer, now_s=3.5)
    assert req.get_type() == "MISSION_REQUEST" and req.seq == 0
    assert srv.tick(4.0) == []
    (again, _, _), = srv.tick(4.6)  # re-request after 1 s of silence
    assert again.seq == 0
    outs = []
    t = 4.6
    while not outs or outs[-1][0].get_type() != "MISSION_ACK":
        t += 1.0
        outs += srv.tick(t)
        assert t < 20
    assert outs[-1][0].type == 15 and 11.5 <= t <= 12.7  # OPERATION_CANCELLED ~8 s after the last item
    assert srv.transfers[-1]["result"] == "OPERATION_CANCELLED"
