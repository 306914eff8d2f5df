"""The stub counts the ground station's needless re-sends (TCP's spurious retransmissions) per vehicle: a copy is
needless only when it reached the socket while the answer to an earlier copy was on its way to the ground.

The tracker is driven directly (pure logic, exact times), then a StubFleet over real UDP with a raw pymavlink
client: a repeat after the answer arrived, a re-send inside the latency, a re-send after a lost answer, the link's
own duplicate, and a second round of the same request.
"""

from __future__ import annotations

import time

import pytest
from _stub_gcs import Gcs

from sitl_stub import FleetConfig, StubFleet
from sitl_stub.faults import FaultInjector, FaultSpec
from sitl_stub.proto import new_codec
from sitl_stub.resends import ResendTracker, message_key

pytestmark = pytest.mark.timeout(60)
GCS = ("127.0.0.1", 14550)
OTHER_GCS = ("127.0.0.1", 14551)
SET_MESSAGE_INTERVAL = 511


# ---------------------------------------------------------------------- the tracker alone
def test_copies_between_an_arrival_and_its_answer_are_needless() -> None:
    t = ResendTracker()
    key = ("command", 511)
    first = t.arrival(GCS, key, 10.0)
    second = t.arrival(GCS, key, 10.1)
    third = t.arrival(GCS, key, 10.3)
    t.answered(first, 10.2)  # on the ground at 10.2: the copy of 10.1 was needless, the one of 10.3 was not
    assert (second.needless, third.needless) == (True, False)
    t.answered(first, 10.5)  # a later copy of the same answer (duplicated by the link) changes nothing
    assert t.stats()["needless_resends"] == 1 and t.gcs_messages == 3
    t.answered(second, 10.35)  # answers to the needless copy still mark the copies they overtook
    assert third.needless and t.needless_resends == 2
    assert t.stats()["by_kind"] == {"command": {"gcs_messages": 3, "needless_resends": 2}}


def test_an_unanswered_copy_and_other_keys_or_peers_do_not_count() -> None:
    t = ResendTracker()
    lost = t.arrival(GCS, ("count", 0, 5), 1.0)  # its answer was dropped: answered() is never called
    retry = t.arrival(GCS, ("count", 0, 5), 2.0)
    other_peer = t.arrival(OTHER_GCS, ("count", 0, 5), 2.1)
    other_key = t.arrival(GCS, ("count", 0, 6), 2.2)
    t.answered(retry, 2.5)
    assert not any(c.needless for c in (lost, retry, other_peer, other_key))
    assert (t.gcs_messages, t.needless_resends) == (4, 0)


def test_keys_name_the_request_and_telemetry_is_not_tracked() -> None:
    mav = new_codec(255, 190)
    cmd = mav.command_long_encode(1, 1, SET_MESSAGE_INTERVAL, 3, 33, -1, 0, 0, 0, 0, 0)
    item = mav.mission_item_int_encode(1, 1, 4, 6, 16, 0, 1, 0, 0, 0, 0, 1, 2, 3.0, 1)
    param = mav.param_set_encode(1, 1, b"FENCE_ENABLE", 1.0, 9)
    assert message_key(cmd) == ("command", SET_MESSAGE_INTERVAL)  # confirmation 3: still the same command
    assert message_key(item) == ("item", 1, 4)
    assert message_key(param) == ("param_set", "FENCE_ENABLE")
    assert message_key(mav.heartbeat_encode(6, 8, 0, 0, 4)) is None
    assert message_key(mav.mission_ack_encode(1, 1, 0, 0)) is None  # the GCS's final ACK expects no answer


# ---------------------------------------------------------------------- a fleet over UDP
def _stats(fleet: StubFleet) -> dict:
    return fleet.link_stats()[0]


def _command(gcs: Gcs, fleet: StubFleet, confirmation: int = 0) -> None:
    """SET_MESSAGE_INTERVAL(GLOBAL_POSITION_INT, stop): always answered with one COMMAND_ACK."""
    gcs.send(gcs.mav.command_long_encode(fleet.sysids[0], 1, SET_MESSAGE_INTERVAL, confirmation, 33, -1, 0, 0, 0,
                                         0, 0), fleet.addresses[0])


def _acks(gcs: Gcs, seconds: float) -> int:
    return sum(1 for m in gcs.drain(seconds) if m.get_type() == "COMMAND_ACK")


def test_repeat_after_the_answer_arrived_is_not_needless() -> None:
    with StubFleet(FleetConfig(vehicles=1, no_space_s=0.0)) as fleet, Gcs() as gcs:
        addr, sysid = fleet.addresses[0], fleet.sysids[0]
        count = gcs.mav.mission_count_encode(sysid, 1, 3, 0)
        gcs.send(count, addr)
        assert gcs.recv("MISSION_REQUEST", 2.0, src=sysid) is not None
        gcs.send(count, addr)  # sent after the REQUEST arrived: legitimate, and the vehicle asks again
        again = gcs.recv("MISSION_REQUEST", 2.0, src=sysid)
        assert again is not None and again.seq == 0
        assert fleet.wait_until(lambda r: r["vehicles"][0]["link"]["gcs_messages"] == 2, 2.0)
        assert _stats(fleet) == {"index": 0, "sysid": sysid, "gcs_messages": 2, "needless_resends": 0}
        rep = fleet.report()
        assert rep["vehicles"][0]["link"]["by_kind"] == {"count": {"gcs_messages": 2, "needless_resends": 0}}
        assert rep["link"] == {"gcs_messages": 2, "needless_resends": 0}


def test_resend_while_the_answer_is_on_its_way_is_needless() -> None:
    # latency 300 ms: each way 150-300 ms, so the ACK of the first copy lands >= 300 ms after it was sent
    with StubFleet(FleetConfig(vehicles=1, latency_ms=300.0, seed=3)) as fleet, Gcs() as gcs:
        _command(gcs, fleet, 0)
        time.sleep(0.02)
        _command(gcs, fleet, 1)  # a retry: confirmation + 1, the same key
        assert _acks(gcs, 1.2) == 2  # both copies were delivered and answered
        assert _stats(fleet)["gcs_messages"] == 2 and _stats(fleet)["needless_resends"] == 1
        assert fleet.report()["vehicles"][0]["counters"]["commands"] == 2


def test_resend_after_a_dropped_answer_is_not_needless() -> None:
    with StubFleet(FleetConfig(vehicles=1, latency_ms=300.0, seed=3)) as fleet, Gcs() as gcs:
        with fleet.lock:
            v = fleet.vehicle(0)
            inbound = v.faults
            v.faults_out = FaultInjector(FaultSpec(loss=1.0), 0)  # the vehicle hears everything, answers nothing
        _command(gcs, fleet, 0)
        time.sleep(0.02)
        _command(gcs, fleet, 1)  # as early as in the test above, but the first answer never reaches the ground
        assert fleet.wait_until(lambda r: r["vehicles"][0]["counters"]["commands"] == 2, 2.0)
        assert _acks(gcs, 0.2) == 0
        with fleet.lock:
            assert v.faults_out is not None and v.faults_out.counters["dropped"] >= 2
            v.faults_out = inbound
        _command(gcs, fleet, 2)
        assert _acks(gcs, 1.0) == 1
        assert _stats(fleet)["gcs_messages"] == 3 and _stats(fleet)["needless_resends"] == 0


def test_the_links_own_duplicate_is_one_message_not_a_resend() -> None:
    with StubFleet(FleetConfig(vehicles=1, duplicate=1.0, seed=1)) as fleet, Gcs() as gcs:
        _command(gcs, fleet, 0)
        assert _acks(gcs, 0.5) == 4  # delivered twice, each ACK duplicated on the way back
        assert fleet.report()["vehicles"][0]["counters"]["commands"] == 2
        assert _stats(fleet)["gcs_messages"] == 1 and _stats(fleet)["needless_resends"] == 0


def test_second_round_of_a_request_counts_its_own_needless_resends() -> None:
    """A repeat after the answer arrived starts afresh: the copy that overtakes the repeat's answer is needless."""
    with StubFleet(FleetConfig(vehicles=1, latency_ms=200.0, seed=5)) as fleet, Gcs() as gcs:
        addr, sysid = fleet.addresses[0], fleet.sysids[0]
        clear = gcs.mav.mission_clear_all_encode(sysid, 1, 0)
        gcs.send(clear, addr)
        assert gcs.recv("MISSION_ACK", 2.0, src=sysid) is not None
        gcs.send(clear, addr)  # a second clear, after the first was answered: not needless
        time.sleep(0.02)
        gcs.send(clear, addr)  # ... but its re-send 20 ms later is
        acks = [m for m in gcs.drain(1.0) if m.get_type() == "MISSION_ACK"]
        assert len(acks) == 2
        assert _stats(fleet)["gcs_messages"] == 3 and _stats(fleet)["needless_resends"] == 1
