"""Fuzz a stub vehicle with random bytes and random CRC-valid MAVLink messages (hypothesis), fed straight into its
datagram handler: it never raises, never counts a handler error, and never changes state for another system."""

from __future__ import annotations

import os
import struct
import time

os.environ.setdefault("MAVLINK20", "1")

import pytest  # noqa: E402
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402
from pymavlink.generator.mavcrc import x25crc  # noqa: E402

from sitl_stub import FleetConfig, StubFleet  # noqa: E402

pytestmark = pytest.mark.timeout(120)
PEER = ("127.0.0.1", 9)  # discard port: replies go nowhere
HANDLED = [0, 11, 20, 21, 23, 39, 40, 41, 43, 44, 45, 47, 51, 73, 75, 76]
ALL_IDS = sorted(mavlink2.mavlink_map)


def _frame(msgid: int, payload: bytes, sysid: int = 255, compid: int = 190) -> bytes:
    cls = mavlink2.mavlink_map[msgid]
    header = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, 0, sysid, compid, msgid & 0xFFFF, msgid >> 16)
    crc = x25crc(header[1:] + payload)
    crc.accumulate(struct.pack("B", cls.crc_extra))
    return header + payload + struct.pack("<H", crc.crc)


def _retarget(frame: bytes, target: int) -> bytes:
    """Decode a random frame and re-pack it with target_system = target (so it reaches the handlers)."""
    codec = mavlink2.MAVLink(None, 255, 190)
    msg = codec.decode(bytearray(frame))
    if hasattr(msg, "target_system"):
        msg.target_system = target
    return msg.pack(codec)


@pytest.fixture(scope="module")
def fleet():
    cfg = FleetConfig(vehicles=2, profile="ardupilot", no_space_s=0.0, overrides={1: {"profile": "px4"}})
    with StubFleet(cfg) as f:
        yield f


def _state(fleet: StubFleet, k: int) -> dict:
    v = fleet.report()["vehicles"][k]
    return {key: v[key] for key in ("transfers", "mission", "fence", "rally", "flight", "mode", "altitude_ceiling_m")}


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.binary(min_size=0, max_size=300))
def test_random_bytes(fleet: StubFleet, data: bytes) -> None:
    with fleet.lock:
        for k in range(2):
            fleet.vehicle(k).on_datagram(data, PEER, time.monotonic())
            assert fleet.vehicle(k).counters["handler_errors"] == 0


@settings(max_examples=1500, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(msgid=st.sampled_from(HANDLED) | st.sampled_from(ALL_IDS), payload=st.binary(min_size=1, max_size=255),
       k=st.integers(0, 1))
def test_random_valid_messages_for_this_vehicle(fleet: StubFleet, msgid: int, payload: bytes, k: int) -> None:
    cls = mavlink2.mavlink_map[msgid]
    payload = payload[: cls.unpacker.size] or b"\x00"
    frame = _retarget(_frame(msgid, payload), fleet.sysids[k])
    with fleet.lock:
        fleet.vehicle(k).on_datagram(frame, PEER, time.monotonic())
        assert fleet.vehicle(k).counters["handler_errors"] == 0
    assert fleet.running and fleet.report()["fleet"]["loop_errors"] == 0


@settings(max_examples=600, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(msgid=st.sampled_from(HANDLED), payload=st.binary(min_size=1, max_size=255), k=st.integers(0, 1))
def test_messages_for_another_system_change_nothing(fleet: StubFleet, msgid: int, payload: bytes, k: int) -> None:
    cls = mavlink2.mavlink_map[msgid]
    payload = payload[: cls.unpacker.size] or b"\x00"
    if "target_system" not in cls.fieldnames:
        return
    frame = _retarget(_frame(msgid, payload), 200)  # nobody in this fleet
    with fleet.lock:
        before = _state(fleet, k)
        ignored = fleet.vehicle(k).counters["ignored_other_target"]
        fleet.vehicle(k).on_datagram(frame, PEER, time.monotonic())
        assert _state(fleet, k) == before
        assert fleet.vehicle(k).counters["ignored_other_target"] == ignored + 1


def test_fuzz_reached_the_handlers(fleet: StubFleet) -> None:
    """Runs after the fuzz tests above (same module fleet): the random messages were dispatched, not just parsed."""
    c = fleet.report()["vehicles"]
    assert sum(v["counters"]["commands"] for v in c) > 20
    assert sum(v["counters"]["rx_messages"] for v in c) > 1000
    assert sum(len(v["transfers"]) for v in c) > 10
    assert all(v["counters"]["handler_errors"] == 0 for v in c)
