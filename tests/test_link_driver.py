"""Link + driver + NativeBackend against a tiny in-test fake vehicle over real UDP on 127.0.0.1.

The fake is deliberately minimal (the real opponent is sitl_stub, see tests/test_e2e_*.py); it lets the link
layer be tested on its own: shared links told apart by sysid, legacy MISSION_REQUEST, loss, read-back mismatch.
"""

from __future__ import annotations

import os
import socket
import threading
import time
from dataclasses import replace

os.environ["MAVLINK20"] = "1"

import pytest  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mav2  # noqa: E402

from gcs_planner.errors import LinkError  # noqa: E402
from gcs_planner.link.connection import MavLink, parse_connection, read_signing_key  # noqa: E402
from gcs_planner.link.driver import VehicleSession  # noqa: E402
from gcs_planner.mission.encode import VehicleMissions  # noqa: E402
from gcs_planner.mission.items import Command, Frame, MissionItem, MissionType  # noqa: E402
from gcs_planner.protocol import Download, TransferConfig, Upload  # noqa: E402
from gcs_planner.service.backend import NativeBackend  # noqa: E402
from gcs_planner.service.results import UploadOptions, VehicleResult, VehicleTarget  # noqa: E402


class FakeVehicle:
    """Answers heartbeats, AUTOPILOT_VERSION and the mission protocol; optional faults."""

    def __init__(self, sysid: int, *, autopilot: int = 12, legacy: bool = False, drop_requests: int = 0,
                 corrupt_z: bool = False, gcs: tuple[str, int] | None = None, caps: int = 4 | 8192 | 16384 | 32768,
                 sock: socket.socket | None = None, stall_s: float = 0.0, caps_after_s: float = 0.0,
                 boot_s: float | None = None, readback_errors: int = 0) -> None:
        self.readback_errors = readback_errors  # this many read-backs ended with MISSION_ACK ERROR at their last item
        self.caps_after_s = caps_after_s  # AUTOPILOT_VERSION requests go unanswered this long after the first
        self.caps_asked_at: float | None = None
        self.boot_s = boot_s  # with positions (GLOBAL_POSITION_INT) on a clock started this long before ours
        self.started_at = time.monotonic()
        self.sysid, self.autopilot, self.legacy = sysid, autopilot, legacy
        self.stall_s = stall_s  # read-back item requests go unanswered this long after the first (a stall)
        self.stalled_from: float | None = None
        self.ignored = 0
        self.drop_requests, self.corrupt_z, self.caps = drop_requests, corrupt_z, caps
        self.sock = sock or socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        if sock is None:
            self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.02)
        self.mav = mav2.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.peer = gcs
        self.stored: dict[int, list] = {0: [], 1: [], 2: []}
        self._incoming: dict[int, list] = {}
        self._expect: dict[int, int] = {}
        self.seen_targets: list[int] = []
        self.refuse_arm = False
        self.armed = False
        self.commands: list[tuple[int, float]] = []
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._loop, daemon=True)

    @property
    def port(self) -> int:
        return self.sock.getsockname()[1]

    def __enter__(self) -> FakeVehicle:
        self._t.start()
        return self

    def __exit__(self, *a: object) -> None:
        self._stop.set()
        self._t.join(2)
        self.sock.close()

    def send(self, msg: object) -> None:
        if self.peer is not None:
            self.sock.sendto(msg.pack(self.mav), self.peer)  # type: ignore[attr-defined]
            self.mav.seq = (self.mav.seq + 1) % 256

    def _loop(self) -> None:
        last_hb = 0.0
        while not self._stop.is_set():
            if time.monotonic() - last_hb > 0.2:
                last_hb = time.monotonic()
                self.send(mav2.MAVLink_heartbeat_message(2, self.autopilot, 128 if self.armed else 0, 0, 4, 3))
                if self.boot_s is not None:
                    ms = int((self.boot_s + last_hb - self.started_at) * 1000)
                    self.send(mav2.MAVLink_global_position_int_message(ms, 525200000, 134050000, 34000, 0,
                                                                        0, 0, 0, 0))
            try:
                data, addr = self.sock.recvfrom(4096)
            except (TimeoutError, OSError):
                continue
            self.peer = addr
            for m in self.mav.parse_buffer(data) or []:
                self._handle(m)

    def _handle(self, m: object) -> None:
        t = m.get_type()  # type: ignore[attr-defined]
        target = getattr(m, "target_system", None)
        if target is not None:
            self.seen_targets.append(target)
            if target not in (0, self.sysid):
                return
        if t == "COMMAND_LONG" and m.command in (400, 300):  # type: ignore[attr-defined]
            cmd = int(m.command)  # type: ignore[attr-defined]
            self.commands.append((cmd, float(m.param1)))  # type: ignore[attr-defined]
            result = 0
            if cmd == 400:
                result = 4 if (self.refuse_arm and m.param1 == 1) else 0  # type: ignore[attr-defined]
                if result == 0:
                    self.armed = m.param1 == 1  # type: ignore[attr-defined]
            self.send(mav2.MAVLink_command_ack_message(cmd, result, 0, 0, 0, 0))
        elif t == "COMMAND_LONG" and m.command in (512, 520):  # type: ignore[attr-defined]
            self.caps_asked_at = self.caps_asked_at if self.caps_asked_at is not None else time.monotonic()
            if time.monotonic() - self.caps_asked_at < self.caps_after_s:
                return
            self.send(mav2.MAVLink_autopilot_version_message(self.caps, 0, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
                                                              0, 0, 0, [0] * 18))
        elif t == "MISSION_COUNT":
            mt = m.mission_type  # type: ignore[attr-defined]
            self._incoming[mt] = []
            self._expect[mt] = m.count  # type: ignore[attr-defined]
            self._request(0, mt) if m.count else self.send(mav2.MAVLink_mission_ack_message(0, 0, 0, mt))  # type: ignore
        elif t == "MISSION_ITEM_INT":
            mt = m.mission_type  # type: ignore[attr-defined]
            inc = self._incoming.get(mt)
            if inc is None or m.seq != len(inc):  # type: ignore[attr-defined]
                return
            inc.append(m)
            if len(inc) == self._expect[mt]:
                self.stored[mt] = inc
                self.send(mav2.MAVLink_mission_ack_message(0, 0, 0, mt))
            else:
                self._request(len(inc), mt)
        elif t == "MISSION_REQUEST_LIST":
            mt = m.mission_type  # type: ignore[attr-defined]
            self.send(mav2.MAVLink_mission_count_message(0, 0, len(self.stored[mt]), mt))
        elif t in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            if self.stall_s > 0:
                now = time.monotonic()
                self.stalled_from = now if self.stalled_from is None else self.stalled_from
                if now - self.stalled_from < self.stall_s:
                    self.ignored += 1
                    return
            mt = m.mission_type  # type: ignore[attr-defined]
            if self.readback_errors > 0 and m.seq == len(self.stored[mt]) - 1:  # type: ignore[attr-defined]
                self.readback_errors -= 1
                self.send(mav2.MAVLink_mission_ack_message(0, 0, 1, mt))  # MAV_MISSION_ERROR, mid-download
                return
            it = self.stored[mt][m.seq]  # type: ignore[attr-defined]
            z = it.z + (1.0 if self.corrupt_z and it.seq == 1 else 0.0)
            self.send(mav2.MAVLink_mission_item_int_message(0, 0, it.seq, it.frame, it.command, 0, it.autocontinue,
                                                             it.param1, it.param2, it.param3, it.param4, it.x, it.y,
                                                             z, mt))

    def _request(self, seq: int, mt: int) -> None:
        if self.drop_requests > 0:
            self.drop_requests -= 1
            return
        cls = mav2.MAVLink_mission_request_message if self.legacy else mav2.MAVLink_mission_request_int_message
        self.send(cls(0, 0, seq, mt))


def _items(n: int, mt: int = MissionType.MISSION) -> tuple[MissionItem, ...]:
    cmd = Command.NAV_WAYPOINT if mt == MissionType.MISSION else (
        Command.FENCE_POLYGON_VERTEX_INCLUSION if mt == MissionType.FENCE else Command.NAV_RALLY_POINT)
    return tuple(MissionItem(seq=k, frame=Frame.GLOBAL_RELATIVE_ALT_INT, command=cmd, param1=4.0 if mt == 1 else 0,
                             x=525200000 + 10 * k, y=134050000 + 7 * k, z=20.0 + k, mission_type=mt)
                 for k in range(n))


def test_parse_connection_and_errors() -> None:
    assert str(parse_connection("udpout:127.0.0.1:14550")) == "udpout:127.0.0.1:14550"
    assert parse_connection("udp:0.0.0.0:0").mode == "udpin"
    for bad in ("tcp:1.2.3.4:5", "udpout:host", "udpout:h:x", "udpout:h:0", "udpin:h:70000"):
        with pytest.raises(LinkError):
            parse_connection(bad)


def test_signing_key_file_formats(tmp_path) -> None:  # noqa: ANN001
    hexkey = tmp_path / "k.hex"
    hexkey.write_text("ab" * 32 + "\n")
    assert read_signing_key(hexkey) == bytes([0xAB]) * 32
    phrase = tmp_path / "k.txt"
    phrase.write_text("secret words")
    assert len(read_signing_key(phrase)) == 32
    (tmp_path / "empty").write_text("")
    with pytest.raises(LinkError, match="empty"):
        read_signing_key(tmp_path / "empty")
    with pytest.raises(LinkError, match="cannot read"):
        read_signing_key(tmp_path / "missing")


@pytest.mark.parametrize("legacy", [False, True])
def test_upload_and_download_over_udpout(legacy: bool) -> None:
    with FakeVehicle(9, legacy=legacy, drop_requests=1) as v, MavLink(f"udpout:127.0.0.1:{v.port}") as link:
        s = VehicleSession(link.channel(None))
        assert s.wait_heartbeat(2.0) and s.sysid == 9 and s.firmware == "px4"
        cfg = TransferConfig(timeout_s=0.2, retries=5)
        up = s.run(Upload(_items(5), MissionType.MISSION, cfg))
        assert up.ok and up.retries >= 1  # the dropped first request forced a COUNT resend
        down = s.run(Download(MissionType.MISSION, cfg))
        assert down.ok and [i.z for i in down.items] == [20.0, 21.0, 22.0, 23.0, 24.0]
        assert all(t == 9 for t in v.seen_targets if t != 0)


def test_shared_udpin_link_tells_vehicles_apart_by_sysid() -> None:
    with MavLink("udpin:127.0.0.1:0") as link:
        gcs = link.local_address
        with FakeVehicle(3, gcs=gcs) as a, FakeVehicle(4, gcs=gcs) as b:
            sa, sb = VehicleSession(link.channel(3)), VehicleSession(link.channel(4))
            assert sa.wait_heartbeat(2.0) and sb.wait_heartbeat(2.0)
            results = {}

            def go(name: str, s: VehicleSession, n: int) -> None:
                results[name] = s.run(Upload(_items(n), MissionType.MISSION, TransferConfig(timeout_s=0.5)))

            ts = [threading.Thread(target=go, args=("a", sa, 4)), threading.Thread(target=go, args=("b", sb, 7))]
            for t in ts:
                t.start()
            for t in ts:
                t.join(10)
            assert results["a"].ok and results["b"].ok
            assert len(a.stored[0]) == 4 and len(b.stored[0]) == 7


def _target(v: FakeVehicle, vid: int = 0) -> VehicleTarget:
    return VehicleTarget(vid, f"udpout:127.0.0.1:{v.port}", v.sysid, (52.52, 13.405, 34.0))


def _missions() -> VehicleMissions:
    return VehicleMissions(0, _items(4), _items(4, MissionType.FENCE), _items(1, MissionType.RALLY))


FAST = UploadOptions(timeout_s=0.3, retries=3, feasibility_wait_s=0.0, heartbeat_timeout_s=1.5,
                     capability_timeout_s=0.6)


def test_native_backend_accepts_after_readback_fence_rally_mission() -> None:
    with FakeVehicle(5) as v:
        be = NativeBackend([_target(v)], FAST)
        try:
            r = be.upload(_target(v), _missions())
        finally:
            be.close()
        assert r.accepted and r.result == "ACCEPTED" and r.firmware == "px4"
        assert [(t.mission_type, t.direction) for t in r.transfers] == [
            ("FENCE", "upload"), ("FENCE", "download"), ("RALLY", "upload"), ("RALLY", "download"),
            ("MISSION", "upload"), ("MISSION", "download")]
        assert len(v.stored[1]) == 4 and len(v.stored[2]) == 1 and len(v.stored[0]) == 4


def _upload_to(v: FakeVehicle, opts: UploadOptions) -> VehicleResult:
    be = NativeBackend([_target(v)], opts)
    try:
        return be.upload(_target(v), _missions())
    finally:
        be.close()


@pytest.mark.parametrize("stall_s", [1.5, 1000.0])
def test_a_stalled_readback_is_read_again_once(stall_s: float) -> None:
    """A vehicle that answers no read-back request for a while (a loaded PX4 SITL: 14 s) is read again; one that
    never does is TIMEOUT after two read-backs, within the bound."""
    opts = replace(FAST, stall_s=1.0)
    with FakeVehicle(5, stall_s=stall_s) as v:
        t0 = time.monotonic()
        r = _upload_to(v, opts)
        downloads = [t for t in r.transfers if t.direction == "download"]
        assert v.ignored > 1
        if stall_s < 2 * opts.stall_s:
            assert r.accepted, r.reason
            assert [(t.mission_type, t.result) for t in downloads][:2] == [("FENCE", "TIMEOUT"), ("FENCE", "ACCEPTED")]
        else:
            assert not r.accepted and r.result == "TIMEOUT" and r.mission_type == "FENCE"
            assert "read-back failed (2 read-backs)" in r.reason and len(downloads) == 2
            assert time.monotonic() - t0 < 2 * (opts.stall_s + 4 * opts.timeout_s) + 5.0


@pytest.mark.parametrize("errors", [1, 2])
def test_a_readback_ended_with_a_generic_error_is_read_again_once(errors: int) -> None:
    """A read-back the vehicle ends with MISSION_ACK ERROR (a loaded PX4 SITL, right after it ACCEPTED the list) is
    read again: one such answer costs nothing, two in a row are the vehicle's verdict."""
    with FakeVehicle(5, readback_errors=errors) as v:
        r = _upload_to(v, FAST)
    downloads = [(t.mission_type, t.result) for t in r.transfers if t.direction == "download"]
    if errors == 1:
        assert r.accepted, r.reason
        assert downloads[:2] == [("FENCE", "ERROR"), ("FENCE", "ACCEPTED")]
    else:
        assert not r.accepted and r.result == "ERROR" and r.mission_type == "FENCE"
        assert "read-back failed (2 read-backs)" in r.reason and downloads == [("FENCE", "ERROR")] * 2


@pytest.mark.parametrize("boot_s", [5.0, None])
def test_a_just_booted_vehicle_is_asked_for_its_capabilities_longer(boot_s: float | None) -> None:
    """A vehicle up for 5 s on its own clock that answers AUTOPILOT_VERSION only 4 s after it is first asked
    (capability timeout 0.6 s) is asked on and accepted; one whose clock is unknown is NO_FENCE_SUPPORT at the
    timeout."""
    with FakeVehicle(5, caps_after_s=4.0, boot_s=boot_s) as v:
        t0 = time.monotonic()
        r = _upload_to(v, FAST)
        if boot_s is not None:
            assert r.accepted, r.reason
        else:
            assert not r.accepted and r.result == "NO_FENCE_SUPPORT" and "AUTOPILOT_VERSION" in r.reason
            assert time.monotonic() - t0 < FAST.capability_timeout_s + FAST.heartbeat_timeout_s + 2.5


def test_native_backend_readback_mismatch_is_not_accepted() -> None:
    with FakeVehicle(5, corrupt_z=True) as v:
        be = NativeBackend([_target(v)], FAST)
        try:
            r = be.upload(_target(v), _missions())
        finally:
            be.close()
        assert not r.accepted and r.result == "READBACK_MISMATCH" and r.mission_type == "FENCE" and r.seq == 1


def test_native_backend_without_fence_capability_rejects_unless_mission_only() -> None:
    with FakeVehicle(5, caps=4 | 8192) as v:
        be = NativeBackend([_target(v)], FAST)
        try:
            r = be.upload(_target(v), _missions())
        finally:
            be.close()
        assert not r.accepted and r.result == "NO_FENCE_SUPPORT" and "MISSION_FENCE" in r.reason
        assert v.stored[0] == [] and v.stored[1] == []  # nothing sent
        be = NativeBackend([_target(v)], replace(FAST, mission_only=True))
        try:
            r = be.upload(_target(v), _missions())
        finally:
            be.close()
        assert r.accepted and [t.mission_type for t in r.transfers] == ["MISSION", "MISSION"]


def test_native_backend_silent_vehicle_times_out_within_bound() -> None:
    quiet = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    quiet.bind(("127.0.0.1", 0))
    try:
        t = VehicleTarget(0, f"udpout:127.0.0.1:{quiet.getsockname()[1]}", 1, (52.52, 13.405, 34.0))
        be = NativeBackend([t], FAST)
        t0 = time.monotonic()
        try:
            r = be.upload(t, _missions())
        finally:
            be.close()
        assert not r.accepted and r.result == "TIMEOUT" and "HEARTBEAT" in r.reason
        assert time.monotonic() - t0 < FAST.heartbeat_timeout_s + 1.0
    finally:
        quiet.close()


class _Looping:
    """A channel whose vehicle re-requests item 0 forever; the clock advances 0.1 s per message."""

    def __init__(self) -> None:
        self.sysid, self.compid, self.now, self.sent = 7, 1, 0.0, []
        self.link = self

    def send_heartbeat(self, sysid: int | None = None) -> None:
        pass

    def send(self, value: object) -> None:
        self.sent.append(value)

    def recv(self, timeout_s: float) -> object:
        self.now += 0.1
        msg = mav2.MAVLink_mission_request_int_message(245, 190, 0, 0)
        msg._header = mav2.MAVLink_header(msg.id, srcSystem=7, srcComponent=1)  # noqa: SLF001
        return msg


def test_driver_bounds_a_vehicle_that_never_finishes() -> None:
    ch = _Looping()
    s = VehicleSession(ch, clock=lambda: ch.now)  # type: ignore[arg-type]
    r = s.run(Upload(_items(3), MissionType.MISSION), max_duration_s=2.0)
    assert not r.ok and r.result == "TIMEOUT" and "bound of 2 s" in r.reason
    assert 19 <= len(ch.sent) <= 23  # COUNT, ~20 items, the cancel ACK


def test_fleet_starts_only_as_a_whole_when_one_refuses_to_arm() -> None:
    from gcs_planner.service.flight import fly_fleet
    from gcs_planner.service.upload import PreparedUpload, upload_fleet

    with FakeVehicle(5) as a, FakeVehicle(6) as b:
        b.refuse_arm = True
        targets = [_target(a, 0), _target(b, 1)]
        be = NativeBackend(targets, FAST)
        try:
            missions = {0: _missions(), 1: replace(_missions(), vehicle_id=1)}
            prepared = PreparedUpload(None, None, missions, {0: (), 1: ()})  # type: ignore[arg-type]
            uploaded = upload_fleet(prepared, targets, FAST, backend=be)
            assert uploaded.all_accepted
            res = fly_fleet(be, targets, uploaded, missions, timeout_s=5.0)
        finally:
            be.close()
    out = {v.vehicle_id: v.flight for v in res.vehicles}
    assert out[1] is not None and not out[1].armed and "arming refused" in out[1].reason
    assert out[0] is not None and out[0].armed and not out[0].started and "disarmed" in out[0].reason
    assert (400, 0.0) in a.commands and not a.armed  # armed, then disarmed
    assert all(c != 300 for c, _ in a.commands + b.commands)  # nobody was started
