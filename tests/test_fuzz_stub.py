"""Hostile traffic at the simulated vehicles: random bytes, mangled frames and random but CRC-valid MAVLink 2
messages of every message type in common.xml, with random field values (NaN, infinities, extremes) and random
source and target systems.

The vehicle must never crash (no handler error, the fleet loop keeps running), must never change state on a
message addressed to another system, and must keep serving: a normal upload + read-back works afterwards.
Cases are fed straight into `Vehicle.on_datagram` (the loop's entry point, under the fleet lock: thousands per
second, deterministic), then the same kind of traffic is blasted over real UDP before the final uploads.
`GCS_FUZZ_EXAMPLES` raises the number of cases (default 1000 per test, three tests).
"""

from __future__ import annotations

import copy
import os
import socket
import struct
import time
from collections.abc import Iterator
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from gcs_planner.service.results import UploadOptions  # noqa: E402
from gcs_planner.service.upload import upload_fleet  # noqa: E402
from gcs_planner.service.upload_bench import bench_mission, bench_targets, same_mission_upload  # noqa: E402

EXAMPLES = int(os.environ.get("GCS_FUZZ_EXAMPLES", "1000"))
FUZZ = settings(max_examples=EXAMPLES, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture,
                                       HealthCheck.data_too_large])
SYSIDS = (1, 2, 3)  # vehicle 0 (ardupilot), 1 (px4), 2 (ardupilot)
OTHER = 77  # a system id that is none of the fleet's
MESSAGE_CLASSES = sorted(mavlink2.mavlink_map.values(), key=lambda c: c.id)
# What the vehicle actually handles: drawn half of the time so the handlers see plenty of hostile values.
HANDLED_CLASSES = [mavlink2.mavlink_map[i] for i in (
    mavlink2.MAVLINK_MSG_ID_MISSION_COUNT, mavlink2.MAVLINK_MSG_ID_MISSION_ITEM_INT,
    mavlink2.MAVLINK_MSG_ID_MISSION_ITEM,
    mavlink2.MAVLINK_MSG_ID_MISSION_REQUEST_LIST, mavlink2.MAVLINK_MSG_ID_MISSION_REQUEST_INT,
    mavlink2.MAVLINK_MSG_ID_MISSION_REQUEST, mavlink2.MAVLINK_MSG_ID_MISSION_ACK,
    mavlink2.MAVLINK_MSG_ID_MISSION_CLEAR_ALL, mavlink2.MAVLINK_MSG_ID_MISSION_SET_CURRENT,
    mavlink2.MAVLINK_MSG_ID_COMMAND_LONG, mavlink2.MAVLINK_MSG_ID_COMMAND_INT, mavlink2.MAVLINK_MSG_ID_SET_MODE,
    mavlink2.MAVLINK_MSG_ID_PARAM_SET, mavlink2.MAVLINK_MSG_ID_PARAM_REQUEST_READ,
    mavlink2.MAVLINK_MSG_ID_PARAM_REQUEST_LIST, mavlink2.MAVLINK_MSG_ID_HEARTBEAT)]
_INT_RANGES = {"int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-(2**15), 2**15 - 1),
               "uint16_t": (0, 2**16 - 1), "int32_t": (-(2**31), 2**31 - 1), "uint32_t": (0, 2**32 - 1),
               "int64_t": (-(2**63), 2**63 - 1), "uint64_t": (0, 2**64 - 1)}
_FLOATS = st.one_of(st.floats(width=32, allow_nan=True, allow_infinity=True),
                    st.sampled_from([0.0, 1.0, -1.0, 3.0, 16.0, 400.0, 512.0, 148.0, float("nan"), 1e30]))


# ------------------------------------------------------------------ generators
def _int_value(ftype: str) -> st.SearchStrategy[int]:
    lo, hi = _INT_RANGES[ftype]
    return st.one_of(st.integers(lo, hi), st.sampled_from([v for v in (0, 1, 2, 3, 255, 300, 400, 511, 512, 520,
                                                                         hi, lo) if lo <= v <= hi]))


def _field_value(ftype: str, length: int) -> st.SearchStrategy[Any]:
    if ftype == "char":
        return st.binary(max_size=max(1, length)).map(lambda b: b.replace(b"\x00", b"A"))
    scalar = _FLOATS if ftype in ("float", "double") else _int_value(ftype)
    if length:
        return st.lists(scalar, min_size=length, max_size=length)
    return scalar


@st.composite
def mavlink_messages(draw: st.DrawFn, target: st.SearchStrategy[int] | None = None) -> tuple[int, bytes]:
    """(target_system or -1, one CRC-valid MAVLink 2 frame) of a random common.xml message type."""
    cls = draw(st.one_of(st.sampled_from(MESSAGE_CLASSES), st.sampled_from(HANDLED_CLASSES)))
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    values = {}
    for name, ftype in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        values[name] = draw(_field_value(ftype, lengths.get(name, 0)))
    tgt = -1
    if "target_system" in values:
        tgt = draw(target if target is not None else st.sampled_from([*SYSIDS, 0, OTHER, 255]))
        values["target_system"] = tgt
    mav = mavlink2.MAVLink(None, srcSystem=draw(st.integers(1, 255)), srcComponent=draw(st.integers(0, 255)))
    msg = cls(**values)
    return tgt, msg.pack(mav)


@st.composite
def mangled_frames(draw: st.DrawFn) -> bytes:
    """A valid frame with bytes flipped, cut or glued to another: mostly bad CRC / truncated / bad prefix."""
    _, frame = draw(mavlink_messages())
    data = bytearray(frame)
    for _ in range(draw(st.integers(1, 3))):
        action = draw(st.sampled_from(["flip", "cut", "glue", "len"]))
        if action == "flip" and data:
            k = draw(st.integers(0, len(data) - 1))
            data[k] ^= draw(st.integers(1, 255))
        elif action == "cut":
            data = data[: draw(st.integers(0, len(data)))]
        elif action == "glue":
            data += draw(st.binary(max_size=40))
        elif action == "len" and len(data) > 1:
            data[1] = draw(st.integers(0, 255))
    return bytes(data)


# ------------------------------------------------------------------ fleet and state
@pytest.fixture(scope="module")
def fleet() -> Iterator[Any]:
    from sitl_stub import FleetConfig, StubFleet

    cfg = FleetConfig(vehicles=3, profile="ardupilot", no_space_s=0.0, overrides={1: {"profile": "px4"}})
    with StubFleet(cfg) as f:
        yield f


@pytest.fixture(scope="module")
def sink() -> Iterator[tuple[str, int]]:
    """Where the vehicles' answers to fuzz traffic go (a socket nobody reads)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    yield s.getsockname()[:2]
    s.close()


def _state(v: Any) -> Any:
    """Everything a message could change on a vehicle (counters excluded)."""
    srv = v.server
    f = v.flight
    return copy.deepcopy((
        {t: [it.to_dict() for it in items] for t, items in srv.stores.items()}, dict(srv.opaque),
        sorted(srv.uploads), sorted(srv.done), len(srv.transfers), [dict(t) for t in srv.transfers[-3:]],
        f.armed, f.started, f.completed, f.phase, f.current_seq, v.mode, v.ceiling_m, v.mission_valid,
        list(v.peers), len(v.nav)))


def _feed(fleet: Any, index: int, data: bytes, addr: tuple[str, int]) -> None:
    with fleet.lock:
        fleet.vehicle(index).on_datagram(data, addr, time.monotonic())


def _errors(fleet: Any) -> list[int]:
    return [v["counters"]["handler_errors"] for v in fleet.report()["vehicles"]]


# ------------------------------------------------------------------ tests
@FUZZ
@given(data=st.one_of(st.binary(max_size=300), mangled_frames()), index=st.sampled_from([0, 1, 2]))
def test_random_bytes_and_mangled_frames_are_counted_and_ignored(fleet: Any, sink: tuple[str, int],
                                                                 data: bytes, index: int) -> None:
    with fleet.lock:
        before = _state(fleet.vehicle(index))
    _feed(fleet, index, data, sink)
    with fleet.lock:
        after = _state(fleet.vehicle(index))
    # garbage may still contain a valid frame by chance (a glued tail): only compare when none parsed
    c = fleet.report()["vehicles"][index]["counters"]
    assert c["handler_errors"] == 0
    if c["rx_messages"] == 0:
        assert after == before


@FUZZ
@given(case=mavlink_messages(target=st.sampled_from([OTHER, 255, 2, 3, 4, 200])), index=st.sampled_from([0, 1, 2]))
def test_messages_for_another_system_change_nothing(fleet: Any, sink: tuple[str, int], case: tuple[int, bytes],
                                                    index: int) -> None:
    target, frame = case
    v = fleet.vehicle(index)
    if target in (-1, 0, v.sysid):
        return  # not "for another system" for this vehicle
    with fleet.lock:
        before = _state(v)
        ignored = _dropped(v)
        v.on_datagram(frame, sink, time.monotonic())
        after = _state(v)
        ignored_after = _dropped(v)
    assert after == before, f"message {mavlink2.mavlink_map[_msgid(frame)].msgname} for system {target} changed " \
                            f"vehicle {v.sysid}"
    assert ignored_after == ignored + 1  # counted as dropped (other target, own sysid, or undecodable)


def _msgid(frame: bytes) -> int:
    return int.from_bytes(frame[7:10], "little")


def _dropped(v: Any) -> int:
    c = v.counters
    return sum(c[k] for k in ("ignored_other_target", "ignored_own_sysid", "bad_crc", "bad_frame", "bad_prefix",
                              "unknown"))


@FUZZ
@given(case=mavlink_messages(), index=st.sampled_from([0, 1, 2]))
def test_random_messages_for_this_vehicle_never_break_it(fleet: Any, sink: tuple[str, int],
                                                         case: tuple[int, bytes], index: int) -> None:
    """Anything addressed to the vehicle (or broadcast) may change it, but must never raise in a handler."""
    _, frame = case
    _feed(fleet, index, frame, sink)
    assert _errors(fleet)[index] == 0


def test_fleet_keeps_serving_after_fuzz_and_udp_blast(fleet: Any) -> None:
    """Run after the fuzz tests above (same module fleet): blast random traffic over real UDP, then a normal
    upload + read-back to every vehicle is accepted."""
    import random

    rng = random.Random(8)
    blaster = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    mav = mavlink2.MAVLink(None, srcSystem=99, srcComponent=1)
    try:
        for n in range(3000):
            addr = fleet.addresses[n % 3]
            kind = n % 3
            if kind == 0:
                data = rng.randbytes(rng.randint(0, 280))
            elif kind == 1:  # valid mission traffic for another system
                data = mav.mission_count_encode(OTHER, 1, rng.randint(0, 65535), rng.choice([0, 1, 2])).pack(mav)
            else:
                data = mav.mission_item_int_encode(OTHER, 1, rng.randint(0, 50), 6, 16, 0, 1, 0, 0, 0, 0,
                                                   rng.randint(-(2**31), 2**31 - 1), 0, 1e30, 0).pack(mav)
            blaster.sendto(data, addr)
            if n % 200 == 0:
                time.sleep(0.01)  # let the loop drain (a real flood would just be dropped by the kernel)
    finally:
        blaster.close()
    time.sleep(0.3)
    with fleet.lock:  # fuzz traffic may have left an upload from a random "ground station" open: let the
        for k in range(3):  # vehicles' own protocol timers expire it (as if 60 s had passed)
            v = fleet.vehicle(k)
            v.server.tick(time.monotonic() + 60.0)
            v.server.statustexts.clear()
    report = fleet.report()
    assert fleet.running and report["fleet"]["loop_errors"] == 0
    assert all(v["counters"]["handler_errors"] == 0 for v in report["vehicles"])
    assert sum(v["counters"]["ignored_other_target"] for v in report["vehicles"]) >= 1000
    mission = bench_mission(20)
    targets = bench_targets(fleet.addresses, fleet.sysids)
    prepared = same_mission_upload([t.vehicle_id for t in targets], mission)
    opts = UploadOptions(mission_only=True, feasibility_wait_s=0.0, timeout_s=0.5, retries=3, heartbeat_timeout_s=3.0)
    with fleet.lock:  # a random PARAM_SET may have lowered the ceiling below 30 m: that is a legal change
        for k in range(3):
            fleet.vehicle(k).ceiling_m = None
    res = upload_fleet(prepared, targets, opts)
    assert res.all_accepted, [(v.vehicle_id, v.result, v.reason) for v in res.vehicles]
    for k in range(3):
        stored = fleet.stored_mission(k)
        stored = stored[1:] if fleet.vehicle(k).profile == "ardupilot" else stored
        assert [(s["command"], s["x"], s["y"]) for s in stored] == [(i.command, i.x, i.y) for i in mission]


def test_message_generator_makes_crc_valid_frames() -> None:
    """The fuzz really sends well-formed traffic: every generated frame parses back to its own type."""
    parser = mavlink2.MAVLink(None)
    parser.robust_parsing = True

    @settings(max_examples=300, deadline=None, derandomize=True)
    @given(case=mavlink_messages())
    def check(case: tuple[int, bytes]) -> None:
        _, frame = case
        msgs = parser.parse_buffer(frame) or []
        assert len(msgs) == 1 and msgs[0].get_msgId() == _msgid(frame), msgs

    check()
    assert struct.calcsize("<I") == 4
