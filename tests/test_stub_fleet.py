"""sitl_stub fleet behaviour over real UDP: target filtering, flights, breaches, garbage, signing, faults,
shutdown and the CLI."""

from __future__ import annotations

import json
import os
import random
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from _stub_gcs import Gcs, e7, simple_mission, square_fence, wp

from sitl_stub import FleetConfig, StubConfigError, StubFleet
from sitl_stub.px4_motion import PX4_MOTION_PARAMS

pytestmark = pytest.mark.timeout(90)
HOME_ITEM = (0, 16, 0.0, 0.0, 0.0, 0.0, e7(-35.0), e7(149.0), 0.0)


def _mission(profile: str, items: list[tuple]) -> list[tuple]:
    return [HOME_ITEM] + items if profile == "ardupilot" else items


def test_three_vehicles_on_one_link_only_the_target_answers() -> None:
    with StubFleet(FleetConfig(vehicles=3, profile="ardupilot", no_space_s=0.0)) as fleet, Gcs() as gcs:
        target = fleet.sysids[1]
        for addr in fleet.addresses:  # one socket, every vehicle hears everything (like a shared udpin link)
            gcs.send(gcs.mav.mission_count_encode(target, 1, 2, 0), addr)
        first = gcs.recv("MISSION_REQUEST", 2.0)
        assert first is not None and first.get_srcSystem() == target
        assert all(m.get_srcSystem() == target for m in gcs.drain(0.2) if m.get_type() == "MISSION_REQUEST")
        rep = fleet.report()["vehicles"]
        assert [v["counters"]["ignored_other_target"] for v in rep] == [1, 0, 1]
        assert [len(v["transfers"]) for v in rep] == [0, 1, 0]
        for k, addr in enumerate(fleet.addresses):
            ack, _ = gcs.upload(addr, fleet.sysids[k], [HOME_ITEM] + [wp(5 * k + 5, 0, 10)] * (k + 1))
            assert ack is not None and ack.type == 0
        assert [len(fleet.stored_mission(k)) for k in range(3)] == [2, 3, 4]


def test_px4_ignores_broadcast_mission_messages() -> None:
    with StubFleet(FleetConfig(vehicles=1, profile="px4")) as fleet, Gcs() as gcs:
        gcs.send(gcs.mav.mission_count_encode(0, 0, 2, 0), fleet.addresses[0])
        assert gcs.recv("MISSION_REQUEST_INT", 0.4) is None
        assert fleet.report()["vehicles"][0]["counters"]["ignored_broadcast"] == 1


def _enable_fence(gcs: Gcs, addr: tuple[str, int], sysid: int) -> None:
    """ArduPilot keeps an uploaded fence off until FENCE_ENABLE is set (measured on ArduCopter 4.7 SITL)."""
    gcs.send(gcs.mav.param_set_encode(sysid, 1, b"FENCE_ENABLE", 1.0, 9), addr)
    pv = gcs.recv("PARAM_VALUE", 2.0, src=sysid)
    assert pv is not None and pv.param_id == "FENCE_ENABLE" and pv.param_value == 1.0


def test_ardupilot_fence_is_stored_but_off_until_enabled() -> None:
    cfg = FleetConfig(vehicles=1, profile="ardupilot", no_space_s=0.0, speedup=100.0)
    with StubFleet(cfg) as fleet, Gcs() as gcs:
        addr, sysid = fleet.addresses[0], fleet.sysids[0]
        gcs.send(gcs.mav.param_request_read_encode(sysid, 1, b"FENCE_ENABLE", -1), addr)
        pv = gcs.recv("PARAM_VALUE", 2.0, src=sysid)
        assert pv is not None and pv.param_value == 0.0
        assert gcs.upload(addr, sysid, square_fence(30.0), mission_type=1)[0].type == 0
        items = simple_mission(0, land=False) + [wp(20, 0, 10), wp(60, 0, 10), wp(0, 0, 0, command=21)]
        assert gcs.upload(addr, sysid, _mission("ardupilot", items))[0].type == 0
        _fly(fleet, gcs, 0)
        assert fleet.wait_until(lambda r: r["vehicles"][0]["flight"]["completed"], 30.0)
        v = fleet.report()["vehicles"][0]
        assert v["flight"]["breaches"] == 0 and not v["flight"]["fence_enabled"]  # flew out of it unchecked
        gcs.send(gcs.mav.command_long_encode(sysid, 1, 207, 0, 1.0, 0, 0, 0, 0, 0, 0), addr)  # DO_FENCE_ENABLE
        ack = gcs.recv("COMMAND_ACK", 2.0, src=sysid)
        assert ack is not None and ack.command == 207 and ack.result == 0
        assert fleet.report()["vehicles"][0]["flight"]["fence_enabled"]


def _fly(fleet: StubFleet, gcs: Gcs, k: int) -> None:
    addr, sysid = fleet.addresses[k], fleet.sysids[k]
    assert gcs.command(addr, sysid, 400, 1.0).result == 0  # arm
    assert gcs.command(addr, sysid, 300).result == 0  # mission start


@pytest.mark.parametrize("profile", ["ardupilot", "px4"])
def test_flight_completes_lands_and_reports(profile: str) -> None:
    cfg = FleetConfig(vehicles=2, profile=profile, no_space_s=0.0, speedup=100.0)
    with StubFleet(cfg) as fleet, Gcs() as gcs:
        hold = list(wp(40, 0, 12))
        hold[2] = 3.0  # hold 3 s at this waypoint
        items = simple_mission(3, alt_m=12.0, speed_mps=8.0)[:-1] + [tuple(hold), wp(0, 0, 0, command=21)]
        ack, _ = gcs.upload(fleet.addresses[0], fleet.sysids[0], _mission(profile, items))
        assert ack.type == 0
        hb = gcs.hello(fleet.addresses[0], fleet.sysids[0])
        assert hb.autopilot == (3 if profile == "ardupilot" else 12) and hb.type == 2
        _fly(fleet, gcs, 0)
        done = fleet.wait_until(lambda r: r["vehicles"][0]["flight"]["completed"], 20.0)
        rep = fleet.report()
        fl = rep["vehicles"][0]["flight"]
        assert done, fl
        assert not fl["armed"] and fl["breaches"] == 0 and fl["phase"] == "ground"
        assert fl["max_alt_m"] == pytest.approx(12.0, abs=0.3)
        first = 1 if profile == "ardupilot" else 0
        nav_seqs = [first + k for k, it in enumerate(items) if it[1] in (16, 21, 22)]
        if profile == "ardupilot":
            nav_seqs = nav_seqs[:-1]  # ArduCopter reports no MISSION_ITEM_REACHED for the final NAV_LAND
        assert fl["reached"] == nav_seqs
        legs = 12 + 20 + 2 * (20**2 + 5**2) ** 0.5 + (20**2 + 10**2) ** 0.5 + 40 + 12  # up, the legs, down
        # corners are cut: within the 0.5 m radius (px4), the blended turns of a 2 m WPNAV_RADIUS (ardupilot)
        assert fl["path_flown_m"] == pytest.approx(legs, abs=2.0 if profile == "px4" else 4.0)
        reached = [m.seq for m in gcs.drain(0.3) + gcs.log if m.get_type() == "MISSION_ITEM_REACHED"]
        assert set(reached) == set(nav_seqs)
        sep = rep["fleet"]["min_separation_m"]
        assert sep is not None and 9.0 < sep <= 10.5  # vehicle 1 stands 10 m east of vehicle 0's pad
        assert rep["fleet"]["separation_samples"] > rep["fleet"]["sim_time_s"] * 0  # sampled while flying
        assert rep["fleet"]["sim_time_s"] > 20.0


def test_fence_breach_triggers_rtl_and_is_counted() -> None:
    cfg = FleetConfig(vehicles=1, profile="ardupilot", no_space_s=0.0, speedup=100.0)
    with StubFleet(cfg) as fleet, Gcs() as gcs:
        addr, sysid = fleet.addresses[0], fleet.sysids[0]
        geofence_bit = 1 << 20
        gcs.send(gcs.mav.command_long_encode(sysid, 1, 512, 0, 1.0, 0, 0, 0, 0, 0, 0), addr)  # SYS_STATUS
        status = gcs.recv("SYS_STATUS", 3.0, src=sysid)
        assert status is not None and status.onboard_control_sensors_health & geofence_bit  # healthy: no breach
        assert gcs.upload(addr, sysid, square_fence(30.0), mission_type=1)[0].type == 0
        items = simple_mission(0, land=False) + [wp(20, 0, 10), wp(60, 0, 10), wp(60, 20, 10), wp(0, 0, 0, command=21)]
        assert gcs.upload(addr, sysid, _mission("ardupilot", items))[0].type == 0  # ardupilot accepts ...
        _enable_fence(gcs, addr, sysid)
        _fly(fleet, gcs, 0)
        assert fleet.wait_until(lambda r: r["vehicles"][0]["flight"]["phase"] == "ground"
                                and r["vehicles"][0]["flight"]["breaches"] > 0, 20.0)
        v = fleet.report()["vehicles"][0]
        assert v["flight"]["breaches"] == 1 and not v["flight"]["completed"]  # ... and enforces it in flight
        assert "fence breach" in v["flight"]["rtl_reason"] and v["mode"] == "RTL"
        pos = v["flight"]["position"]
        assert abs(pos["lat"] - v["home"]["lat"]) < 1e-6 and abs(pos["lon"] - v["home"]["lon"]) < 1e-6
        gcs.drain(0.1)
        assert any(t.startswith("Fence breach") for t in gcs.texts())
        gcs.send(gcs.mav.command_long_encode(sysid, 1, 512, 0, 1.0, 0, 0, 0, 0, 0, 0), addr)
        status = gcs.recv("SYS_STATUS", 3.0, src=sysid)
        assert status is not None and not status.onboard_control_sensors_health & geofence_bit


def test_ceiling_set_over_mavlink_breaches_in_flight() -> None:
    cfg = FleetConfig(vehicles=1, profile="ardupilot", no_space_s=0.0, speedup=100.0)
    with StubFleet(cfg) as fleet, Gcs() as gcs:
        addr, sysid = fleet.addresses[0], fleet.sysids[0]
        assert gcs.upload(addr, sysid, _mission("ardupilot", simple_mission(3, alt_m=25.0)))[0].type == 0
        gcs.send(gcs.mav.param_set_encode(sysid, 1, b"FENCE_ALT_MAX", 20.0, 9), addr)
        assert gcs.recv("PARAM_VALUE", 2.0, src=sysid).param_value == 20.0
        _enable_fence(gcs, addr, sysid)
        _fly(fleet, gcs, 0)
        assert fleet.wait_until(lambda r: r["vehicles"][0]["flight"]["breaches"] == 1, 10.0)
        assert fleet.wait_until(lambda r: r["vehicles"][0]["flight"]["phase"] == "ground", 10.0)
        assert fleet.report()["vehicles"][0]["flight"]["max_alt_m"] < 20.5


def test_commands_capabilities_and_silent_vehicle() -> None:
    cfg = FleetConfig(vehicles=3, profile="px4", overrides={1: {"silent": True}, 2: {"no_fence_support": True}})
    with StubFleet(cfg) as fleet, Gcs() as gcs:
        a0, s0 = fleet.addresses[0], fleet.sysids[0]
        ack = gcs.command(a0, s0, 512, 148.0)
        ver = gcs.recv("AUTOPILOT_VERSION", 2.0, src=s0)
        assert ack.result == 0 and ver is not None
        assert ver.capabilities & (4 | 8192 | 16384 | 32768) == 4 | 8192 | 16384 | 32768
        assert gcs.command(a0, s0, 520, 1.0).result == 0
        assert gcs.command(a0, s0, 400, 1.0).result == 2  # no mission: arming denied
        assert gcs.command(a0, s0, 12345).result == 3  # unsupported
        assert gcs.command(a0, s0, 224, 0.0) is not None
        assert gcs.command(fleet.addresses[1], fleet.sysids[1], 520, 1.0, timeout_s=0.5) is None  # silent
        a2, s2 = fleet.addresses[2], fleet.sysids[2]
        gcs.command(a2, s2, 520, 1.0)
        ver2 = gcs.recv("AUTOPILOT_VERSION", 2.0, src=s2)
        assert ver2 is not None and not ver2.capabilities & 16384
        ack, _ = gcs.upload(a2, s2, square_fence(50), mission_type=1)
        assert ack.type == 3  # UNSUPPORTED


def _frame_with_msgid(msgid: int, payload: bytes) -> bytes:
    """A well-formed MAVLink 2 frame for a message id we choose (CRC over header+payload, no crc_extra)."""
    from pymavlink.generator.mavcrc import x25crc

    header = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, 0, 255, 190, msgid & 0xFFFF, msgid >> 16)
    crc = x25crc(header[1:] + payload)
    return header + payload + struct.pack("<H", crc.crc)


def test_garbage_is_counted_and_never_crashes() -> None:
    with StubFleet(FleetConfig(vehicles=1, profile="ardupilot", no_space_s=0.0)) as fleet, Gcs() as gcs:
        addr, sysid = fleet.addresses[0], fleet.sysids[0]
        rng = random.Random(7)
        good = gcs.mav.heartbeat_encode(6, 8, 0, 0, 4).pack(gcs.mav)
        bad_crc = bytearray(good)
        bad_crc[-1] ^= 0xFF
        for _ in range(300):
            gcs.send_raw(bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 300))), addr)
        gcs.send_raw(bytes(bad_crc), addr)
        gcs.send_raw(good[:7], addr)  # truncated
        gcs.send_raw(_frame_with_msgid(60123, b"\x01\x02\x03"), addr)  # unknown id
        gcs.send_raw(b"\xfd" * 50 + good, addr)
        nan = float("nan")
        gcs.send(gcs.mav.command_long_encode(sysid, 1, 400, 0, nan, nan, nan, nan, nan, nan, nan), addr)
        gcs.send(gcs.mav.command_long_encode(sysid, 1, 176, 0, 1e38, -1e38, nan, 0, 0, 0, 0), addr)
        gcs.send(gcs.mav.mission_count_encode(sysid, 1, 65535, 7), addr)
        gcs.send(gcs.mav.mission_item_int_encode(sysid, 1, 40000, 99, 65535, 9, 9, nan, nan, nan, nan,
                                                 2**31 - 1, -(2**31), nan, 250), addr)
        gcs.send(gcs.mav.param_set_encode(sysid, 1, b"\xff" * 16, nan, 200), addr)
        gcs.send(gcs.mav.param_set_encode(sysid, 1, b"FENCE_ALT_MAX", nan, 9), addr)
        gcs.send(gcs.mav.mission_request_int_encode(sysid, 1, 65535, 0), addr)
        replies = gcs.drain(0.3)
        assert any(m.get_type() == "MISSION_ACK" and m.type == 3 for m in replies)  # mission type 7: UNSUPPORTED
        ack, _ = gcs.upload(addr, sysid, [HOME_ITEM, wp(5, 5, 5)])
        assert ack is not None and ack.type == 0  # still serving
        c = fleet.report()["vehicles"][0]["counters"]
        assert c["bad_crc"] >= 1 and c["unknown"] >= 1 and c["handler_errors"] == 0
        assert c["absurd_values"] >= 3  # NaN arm, huge mode numbers, NaN parameter value
        assert c["bad_prefix"] + c["bad_frame"] + c["truncated"] > 0
        assert fleet.running and fleet.report()["fleet"]["loop_errors"] == 0


def test_signing_accepts_only_our_key_and_rejects_replays() -> None:
    key, other = bytes(range(32)), bytes(32 * [7])
    with StubFleet(FleetConfig(vehicles=1, profile="px4", signing_key=key)) as fleet:
        addr, sysid = fleet.addresses[0], fleet.sysids[0]
        with Gcs() as plain:
            assert plain.upload(addr, sysid, simple_mission(1), timeout_s=0.5)[0] is None
        with Gcs(signing_key=other) as wrong:
            assert wrong.upload(addr, sysid, simple_mission(1), timeout_s=0.5)[0] is None
        with Gcs(signing_key=key) as good:
            ack, _ = good.upload(addr, sysid, simple_mission(1))
            assert ack is not None and ack.type == 0
            assert ack._signed and bytes(ack.get_msgbuf())[2] & 1  # the vehicle signs with the key
            for frame in good.sent[:3]:
                good.send_raw(frame, addr)  # replayed
            time.sleep(0.2)
        old = int((time.time() - 1420070400 - 3600) * 100_000)  # an hour-old recording on a fresh stream
        with Gcs(sysid=250, signing_key=key, signing_timestamp=old) as stale:
            assert stale.upload(addr, sysid, simple_mission(1), timeout_s=0.5)[0] is None
        c = fleet.report()["vehicles"][0]["counters"]
        assert c["unsigned_rejected"] >= 1 and c["bad_signature"] >= 1 and c["replayed"] == 4
        assert len(fleet.report()["vehicles"][0]["transfers"]) == 1


def test_faults_duplicate_reorder_latency_upload_still_accepted() -> None:
    cfg = FleetConfig(vehicles=1, profile="px4", duplicate=0.3, reorder=0.3, latency_ms=20.0, seed=3)
    with StubFleet(cfg) as fleet, Gcs() as gcs:
        ack, _ = gcs.upload(fleet.addresses[0], fleet.sysids[0], simple_mission(8), timeout_s=10.0)
        assert ack is not None and ack.type == 0
        c = fleet.report()["vehicles"][0]["counters"]
        assert c["fault_duplicated"] > 0 and c["fault_reordered"] > 0 and c["fault_delayed"] > 0
        assert len(fleet.stored_mission(0)) == len(simple_mission(8))


def test_loss_both_ways_upload_completes_with_retries() -> None:
    cfg = FleetConfig(vehicles=1, profile="px4", loss=0.25, seed=11)
    with StubFleet(cfg) as fleet, Gcs() as gcs:
        addr, sysid = fleet.addresses[0], fleet.sysids[0]
        ack, _ = gcs.upload(addr, sysid, simple_mission(10), timeout_s=20.0, retry_s=0.3)
        assert ack is not None and ack.type == 0
        assert len(fleet.stored_mission(0)) == len(simple_mission(10))
        c = fleet.report()["vehicles"][0]["counters"]
        assert c["fault_dropped"] > 0 and c["rerequests"] + c["ignored_wrong_seq"] > 0


def _open_fds() -> int:
    return len(os.listdir("/proc/self/fd"))


def test_clean_shutdown_no_leaked_threads_or_sockets() -> None:
    before_threads = set(threading.enumerate())
    before_fds = _open_fds()
    ports = []
    for _ in range(3):
        with StubFleet(FleetConfig(vehicles=5, profile="ardupilot", loss=0.1, latency_ms=5)) as fleet, Gcs() as gcs:
            gcs.hello(fleet.addresses[0], fleet.sysids[0])
            ports = [p for _, p in fleet.addresses]
        assert not fleet.running
    assert set(threading.enumerate()) == before_threads
    assert _open_fds() == before_fds
    for port in ports:  # the ports are free again
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", port))
        s.close()


def test_homes_file_and_report_file(tmp_path: Path) -> None:
    fleet_json = {"scenario": "t", "firmware": "px4", "vehicles": [
        {"id": 0, "sysid": 11, "home": {"lat": -35.0, "lon": 149.0, "alt_amsl_m": 500.0}},
        {"id": 1, "home": {"lat": -35.0001, "lon": 149.0, "alt_amsl_m": 501.0}}]}
    path = tmp_path / "fleet.json"
    path.write_text(json.dumps(fleet_json))
    report = tmp_path / "out" / "report.json"
    with StubFleet(FleetConfig(homes_file=str(path), report_path=str(report))) as fleet:
        assert fleet.sysids == [11, 2]
        homes = [v["home"] for v in fleet.report()["vehicles"]]
        assert homes[1] == {"lat": -35.0001, "lon": 149.0, "alt_amsl_m": 501.0}
    data = json.loads(report.read_text())
    assert [v["sysid"] for v in data["vehicles"]] == [11, 2]
    with pytest.raises(StubConfigError, match="vehicles"):
        StubFleet(FleetConfig(homes_file=str(path), vehicles=3))
    with pytest.raises(StubConfigError, match="loss"):
        StubFleet(FleetConfig(loss=1.5))
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    with pytest.raises(StubConfigError, match="not JSON"):
        StubFleet(FleetConfig(homes_file=str(bad)))


def _run_cli(args: list[str], **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "sitl_stub", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)


def test_cli_duration_and_sigterm_write_report(tmp_path: Path) -> None:
    rep1, rep2 = tmp_path / "r1.json", tmp_path / "r2.json"
    p1 = _run_cli(["--vehicles", "2", "--base-port", "0", "--profile", "px4", "--duration-s", "0.5",
                   "--report", str(rep1)])
    p2 = _run_cli(["--vehicles", "3", "--base-port", "0", "--report", str(rep2)])
    out, err = p1.communicate(timeout=20)
    assert p1.returncode == 0, err
    assert "2 px4 vehicle(s)" in out
    assert len(json.loads(rep1.read_text())["vehicles"]) == 2
    line = p2.stdout.readline()
    assert "3 ardupilot vehicle(s)" in line
    p2.send_signal(signal.SIGTERM)
    p2.communicate(timeout=20)
    assert p2.returncode == 0
    assert len(json.loads(rep2.read_text())["vehicles"]) == 3
    p3 = _run_cli(["--vehicles", "2", "--loss", "2"])
    _, err = p3.communicate(timeout=20)
    assert p3.returncode == 2 and "loss" in err and "Traceback" not in err
    busy = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    busy.bind(("127.0.0.1", 0))
    try:
        p4 = _run_cli(["--vehicles", "1", "--base-port", str(busy.getsockname()[1])])
        _, err = p4.communicate(timeout=20)
    finally:
        busy.close()
    assert p4.returncode == 2 and "cannot bind" in err and "Traceback" not in err


def test_pause_in_loiter_then_resume_in_auto_px4() -> None:
    cfg = FleetConfig(vehicles=1, profile="px4", speedup=20.0)
    with StubFleet(cfg) as fleet, Gcs() as gcs:
        addr, sysid = fleet.addresses[0], fleet.sysids[0]
        assert gcs.upload(addr, sysid, simple_mission(4, alt_m=10.0, speed_mps=5.0))[0].type == 0
        _fly(fleet, gcs, 0)
        assert fleet.wait_until(lambda r: len(r["vehicles"][0]["flight"]["reached"]) >= 2, 10.0)
        assert gcs.command(addr, sysid, 176, 1.0, 4.0, 3.0).result == 0  # AUTO.LOITER: pause
        assert fleet.wait_until(lambda r: r["vehicles"][0]["mission_state"] == "PAUSED", 2.0)
        paused = fleet.report()["vehicles"][0]["flight"]
        time.sleep(0.3)
        assert fleet.report()["vehicles"][0]["flight"]["path_flown_m"] == paused["path_flown_m"]
        hb = gcs.recv("HEARTBEAT", 2.0, src=sysid)
        assert hb.custom_mode == (4 << 16) | (3 << 24) and hb.base_mode & 128  # armed, loiter
        assert gcs.command(addr, sysid, 176, 1.0, 4.0, 4.0).result == 0  # AUTO.MISSION: resume
        assert fleet.wait_until(lambda r: r["vehicles"][0]["flight"]["completed"], 20.0)
        assert fleet.report()["vehicles"][0]["flight"]["reached"] == [0, 2, 3, 4, 5, 6]


def test_start_between_ticks_is_simulated_from_its_own_real_time() -> None:
    speedup = 20.0
    with StubFleet(FleetConfig(vehicles=2, profile="px4", speedup=speedup)) as fleet, Gcs() as gcs:
        climb = [(6, 22, 0, 0, 0, 0, *wp(0, 10 * k, 0)[6:8], 100.0) for k in range(2)]
        for k in range(2):
            assert gcs.upload(fleet.addresses[k], fleet.sysids[k], [climb[k], wp(0, 10 * k, 100)])[0].type == 0
            assert gcs.command(fleet.addresses[k], fleet.sysids[k], 400, 1.0).result == 0
        starts = []
        for k in range(2):
            with fleet.lock:
                starts.append(time.monotonic())
                fleet.vehicle(k)._set_mode("AUTO", starts[-1])
            time.sleep(0.033)  # more than one 20 ms clock tick apart
        assert fleet.wait_until(lambda r: r["vehicles"][1]["flight"]["path_flown_m"] > 5.0, 10.0)
        with fleet.lock:
            a, b = fleet.vehicle(0).flight.path_m, fleet.vehicle(1).flight.path_m
        offset_sim_s = (starts[1] - starts[0]) * speedup
        climb = PX4_MOTION_PARAMS["MPC_TKO_SPEED"]
        assert a - b == pytest.approx(offset_sim_s * climb, abs=0.3)  # both climbing at MPC_TKO_SPEED by now
