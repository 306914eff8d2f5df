"""ArduPilot's answer to an item other than the one it asked for, as the stub imitates it, and the client's
handling of it under stale traffic.

ArduPilot (MissionItemProtocol::handle_mission_item) ACKs MAV_MISSION_INVALID_SEQUENCE for any item whose seq is
not the requested one and keeps the transfer open; it fails nothing. A lossy, duplicating link produces exactly
such items (a duplicate, or a stale item of a round the client abandoned), so the transfer must survive them.
"""

from __future__ import annotations

import time

from _stub_gcs import Gcs

INVALID_SEQUENCE, ACCEPTED, ERROR = 13, 0, 1
HOME = (-35.363262, 149.165237, 584.0)


def _item(gcs: Gcs, sysid: int, seq: int, north_m: float = 0.0) -> object:
    lat = int(round((HOME[0] + north_m / 111_111.0) * 1e7))
    return gcs.mav.mission_item_int_encode(sysid, 1, seq, 6, 16, 0, 1, 0.0, 0.0, 0.0, 0.0, lat,
                                           int(round(HOME[1] * 1e7)), 20.0, 0)


def test_ardupilot_out_of_sequence_item_is_acked_invalid_sequence_and_transfer_stays_open() -> None:
    from sitl_stub import FleetConfig, StubFleet

    with StubFleet(FleetConfig(vehicles=1, profile="ardupilot", no_space_s=0.0)) as fleet, Gcs() as gcs:
        addr, sysid = fleet.addresses[0], fleet.sysids[0]
        gcs.hello(addr, sysid)
        gcs.send(gcs.mav.mission_count_encode(sysid, 1, 3, 0), addr)
        req = gcs.recv(("MISSION_REQUEST", "MISSION_REQUEST_INT"), 2.0, src=sysid)
        assert req is not None and req.seq == 0
        gcs.send(_item(gcs, sysid, 0), addr)
        req = gcs.recv(("MISSION_REQUEST", "MISSION_REQUEST_INT"), 2.0, src=sysid)
        assert req is not None and req.seq == 1
        for stale in (2, 0):  # one ahead (a stale item of another round), one behind (a duplicate)
            gcs.send(_item(gcs, sysid, stale), addr)
            ack = gcs.recv("MISSION_ACK", 2.0, src=sysid)
            assert ack is not None and ack.type == INVALID_SEQUENCE
        transfers = fleet.report()["vehicles"][0]["transfers"]
        assert transfers[-1]["result"] == "PENDING"  # still open
        for seq in (1, 2):
            gcs.send(_item(gcs, sysid, seq, north_m=5.0 * seq), addr)
            time.sleep(0.05)
        ack = gcs.recv("MISSION_ACK", 2.0, src=sysid)
        assert ack is not None and ack.type == ACCEPTED
        stored = fleet.stored_mission(0)
    assert len(stored) == 3 and stored[2]["x"] != stored[1]["x"]


def test_ardupilot_answers_an_item_after_the_transfer_with_error() -> None:
    """ArduPilot (GCS_MAVLINK::handle_mission_item) ACKs MAV_MISSION_ERROR for any item that arrives while it
    is not receiving: also a re-sent copy of the last item whose ACCEPTED was lost. The stub does the same."""
    from sitl_stub import FleetConfig, StubFleet

    with StubFleet(FleetConfig(vehicles=1, profile="ardupilot", no_space_s=0.0)) as fleet, Gcs() as gcs:
        addr, sysid = fleet.addresses[0], fleet.sysids[0]
        gcs.hello(addr, sysid)
        gcs.send(gcs.mav.mission_count_encode(sysid, 1, 2, 0), addr)
        for seq in (0, 1):
            req = gcs.recv(("MISSION_REQUEST", "MISSION_REQUEST_INT"), 2.0, src=sysid)
            assert req is not None and req.seq == seq
            gcs.send(_item(gcs, sysid, seq), addr)
        ack = gcs.recv("MISSION_ACK", 2.0, src=sysid)
        assert ack is not None and ack.type == ACCEPTED
        gcs.send(_item(gcs, sysid, 1), addr)  # our copy of the last item, as if that ACK had been lost
        ack = gcs.recv("MISSION_ACK", 2.0, src=sysid)
        assert ack is not None and ack.type == ERROR
        assert len(fleet.stored_mission(0)) == 2  # the stored mission is untouched


def test_error_for_a_resent_last_item_is_settled_by_the_read_back() -> None:
    """The client end to end: the vehicle's first MISSION_ACK ACCEPTED of each list is lost, so the client re-sends
    the last item and ArduPilot answers ERROR. The read-back shows the vehicle holds exactly the list: accepted.
    A list the vehicle does not hold after such an ERROR is refused with the vehicle's ERROR named."""
    from gcs_planner.protocol.transfer import UNCONFIRMED
    from gcs_planner.service.backend import NativeBackend
    from gcs_planner.service.results import UploadOptions, VehicleTarget
    from gcs_planner.service.upload_bench import bench_missions
    from sitl_stub import FleetConfig, StubFleet

    with StubFleet(FleetConfig(vehicles=1, profile="ardupilot", no_space_s=0.0)) as fleet:
        v = fleet.vehicle(0)
        lost: list[int] = []
        original = v.send

        def lossy_send(msg, addr, ext=b"", now_s=0.0):  # type: ignore[no-untyped-def]
            if msg.get_type() == "MISSION_ACK" and msg.type == ACCEPTED and msg.mission_type not in lost:
                lost.append(msg.mission_type)  # the first ACCEPTED of each mission type never arrives
                return
            original(msg, addr, ext, now_s)

        v.send = lossy_send  # type: ignore[method-assign]
        host, port = fleet.addresses[0]
        target = VehicleTarget(0, f"udpout:{host}:{port}", fleet.sysids[0], HOME)
        be = NativeBackend([target], UploadOptions())
        try:
            res = be.upload(target, bench_missions(12))
        finally:
            be.close()
    assert res.accepted, res.reason
    assert sorted(lost) == [0, 1, 2]  # mission, fence, rally: each lost its ACCEPTED once
    ups = [t for t in res.transfers if t.direction == "upload"]
    assert ups and all(t.result == UNCONFIRMED for t in ups), ups
    assert all(any(d.direction == "download" and d.mission_type == t.mission_type and d.result == "ACCEPTED"
                   for d in res.transfers) for t in ups)
    assert v.server.counters["items_while_idle"] >= 3
