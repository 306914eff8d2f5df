"""ArduPilot's answer to an item other than the one it asked for, as the stub imitates it, and the client's
handling of it under stale traffic.

ArduPilot (MissionItemProtocol::handle_mission_item) ACKs MAV_MISSION_INVALID_SEQUENCE for any item whose seq is
not the requested one and keeps the transfer open; it fails nothing. A lossy, duplicating link produces exactly
such items (a duplicate, or a stale item of a round the client abandoned), so the transfer must survive them.
"""

from __future__ import annotations

import time

from _stub_gcs import Gcs

INVALID_SEQUENCE, ACCEPTED = 13, 0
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
