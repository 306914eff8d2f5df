"""A tiny ground station for the sitl_stub tests: one UDP socket, raw pymavlink codec, bounded waits.

Written for the tests only (independent of gcs_planner's client). Items are tuples
(frame, command, p1, p2, p3, p4, x, y, z) sent as MISSION_ITEM_INT.
"""

from __future__ import annotations

import os
import socket
import struct
import time

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

Addr = tuple[str, int]
LAT0, LON0 = -35.363262, 149.165237  # the stub's default home of vehicle 0


def e7(deg: float) -> int:
    return int(round(deg * 1e7))


def wp(n_m: float, e_m: float, alt_m: float, command: int = 16, frame: int = 6, p1: float = 0.0) -> tuple:
    """An item near the default home: n_m north / e_m east (flat-earth approximation, fine for tests)."""
    import math

    lat = LAT0 + n_m / 111_320.0
    lon = LON0 + e_m / (111_320.0 * math.cos(math.radians(LAT0)))
    return (frame, command, p1, 0.0, 0.0, 0.0, e7(lat), e7(lon), alt_m)


def simple_mission(n_wp: int = 3, alt_m: float = 10.0, speed_mps: float = 8.0, land: bool = True) -> list[tuple]:
    items = [(6, 22, 0.0, 0.0, 0.0, 0.0, e7(LAT0), e7(LON0), alt_m), (2, 178, 1.0, speed_mps, -1.0, 0.0, 0, 0, 0.0)]
    items += [wp(20.0 * (k + 1), 5.0 * k, alt_m) for k in range(n_wp)]
    if land:
        items.append(wp(0.0, 0.0, 0.0, command=21))
    return items


def square_fence(half_m: float, center_n_m: float = 0.0, center_e_m: float = 0.0, inclusion: bool = True) -> list:
    cmd = 5001 if inclusion else 5002
    corners = [(-half_m, -half_m), (-half_m, half_m), (half_m, half_m), (half_m, -half_m)]
    out = []
    for n, e in corners:
        f = wp(center_n_m + n, center_e_m + e, 0.0)
        out.append((0, cmd, 4.0, 0.0, 0.0, 0.0, f[6], f[7], 0.0))
    return out


class Gcs:
    """One ground-station socket that can talk to many stub vehicles."""

    def __init__(self, sysid: int = 255, compid: int = 190, signing_key: bytes | None = None,
                 signing_timestamp: int | None = None) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        if signing_key is not None:
            self.mav.signing.secret_key = signing_key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.timestamp = signing_timestamp if signing_timestamp is not None else int(
                (time.time() - 1420070400) * 100_000)
        self.sysid, self.compid = sysid, compid
        self.log: list = []  # every message received (for statustext checks)
        self.sent: list[bytes] = []

    def close(self) -> None:
        self.sock.close()

    def __enter__(self) -> Gcs:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -------------------------------------------------------------- raw
    def send(self, msg: mavlink2.MAVLink_message, addr: Addr, force_mavlink1: bool = False) -> bytes:
        data = msg.pack(self.mav, force_mavlink1=force_mavlink1)
        self.mav.seq = (self.mav.seq + 1) % 256
        self.sock.sendto(data, addr)
        self.sent.append(data)
        return data

    def send_raw(self, data: bytes, addr: Addr) -> None:
        self.sock.sendto(data, addr)

    def _read(self, until: float) -> list:
        out = []
        while time.monotonic() < until:
            try:
                data, _ = self.sock.recvfrom(65535)
            except (TimeoutError, BlockingIOError):
                continue
            self.mav.buf = bytearray()
            self.mav.buf_index = 0
            self.mav.expected_length = 8
            msgs = self.mav.parse_buffer(data) or []
            out = [m for m in msgs if m.get_msgId() >= 0]
            self.log.extend(out)
            if out:
                return out
        return out

    def recv(self, types: str | tuple[str, ...], timeout_s: float = 2.0, src: int | None = None):
        """First message of one of `types` (from system src if given) within timeout_s, else None."""
        if isinstance(types, str):
            types = (types,)
        until = time.monotonic() + timeout_s
        while time.monotonic() < until:
            for m in self._read(until):
                if m.get_type() in types and (src is None or m.get_srcSystem() == src):
                    return m
        return None

    def drain(self, seconds: float = 0.1) -> list:
        until = time.monotonic() + seconds
        got = []
        while time.monotonic() < until:
            got.extend(self._read(until))
        return got

    def texts(self) -> list[str]:
        """STATUSTEXTs received so far, chunks joined."""
        out: list[str] = []
        pending: dict[tuple[int, int], list[str]] = {}
        for m in self.log:
            if m.get_type() != "STATUSTEXT":
                continue
            text = m.text if isinstance(m.text, str) else m.text.decode("utf-8", "replace")
            if m.id == 0:
                out.append(text)
            else:
                key = (m.get_srcSystem(), m.id)
                pending.setdefault(key, []).append(text)
                if len(text) < 50:
                    out.append("".join(pending.pop(key)))
        out.extend("".join(v) for v in pending.values())
        return out

    # -------------------------------------------------------------- protocol
    def hello(self, addr: Addr, src: int, timeout_s: float = 3.0):
        """Send a heartbeat and wait for the vehicle's heartbeat."""
        self.send(self.mav.heartbeat_encode(6, 8, 0, 0, 4), addr)
        return self.recv("HEARTBEAT", timeout_s, src=src)

    def upload(self, addr: Addr, target: int, items: list[tuple], mission_type: int = 0, timeout_s: float = 5.0,
               seq_offset: int = 0, stop_after: int | None = None, send_count: bool = True,
               retry_s: float | None = None):
        """Upload items; returns (MISSION_ACK or None, request types seen). seq_offset shifts the seq sent.
        With retry_s, a silence that long re-sends the COUNT (nothing requested yet) or the last item sent."""
        count_msg = self.mav.mission_count_encode(target, 1, len(items), mission_type)
        if send_count:
            self.send(count_msg, addr)
        seen: list[str] = []
        answered = 0
        last = None
        until = time.monotonic() + timeout_s
        while time.monotonic() < until:
            wait = until - time.monotonic() if retry_s is None else min(retry_s, until - time.monotonic())
            m = self.recv(("MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"), wait, src=target)
            if m is None:
                if retry_s is None or time.monotonic() >= until:
                    return None, seen
                self.send(last if last is not None else count_msg, addr)
                continue
            if m.get_type() == "MISSION_ACK":
                return m, seen
            seen.append(m.get_type())
            if stop_after is not None and answered >= stop_after:
                return None, seen
            if m.seq >= len(items):
                continue
            frame, cmd, p1, p2, p3, p4, x, y, z = items[m.seq]
            last = self.mav.mission_item_int_encode(target, 1, m.seq + seq_offset, frame, cmd, 0, 1, p1, p2, p3,
                                                    p4, x, y, z, mission_type)
            self.send(last, addr)
            answered += 1
        return None, seen

    def download(self, addr: Addr, target: int, mission_type: int = 0, legacy: bool = False,
                 timeout_s: float = 5.0):
        """REQUEST_LIST -> COUNT -> items; returns (count message, [MISSION_ITEM_INT])."""
        self.send(self.mav.mission_request_list_encode(target, 1, mission_type), addr)
        count = self.recv("MISSION_COUNT", timeout_s, src=target)
        if count is None:
            return None, []
        items = []
        for seq in range(count.count):
            enc = self.mav.mission_request_encode if legacy else self.mav.mission_request_int_encode
            self.send(enc(target, 1, seq, mission_type), addr)
            item = self.recv("MISSION_ITEM_INT", timeout_s, src=target)
            if item is None:
                return count, items
            items.append(item)
        self.send(self.mav.mission_ack_encode(target, 1, 0, mission_type), addr)
        return count, items

    def command(self, addr: Addr, target: int, command: int, *params: float, timeout_s: float = 2.0):
        p = list(params) + [0.0] * (7 - len(params))
        self.send(self.mav.command_long_encode(target, 1, command, 0, *p), addr)
        until = time.monotonic() + timeout_s
        while time.monotonic() < until:
            m = self.recv("COMMAND_ACK", until - time.monotonic(), src=target)
            if m is not None and m.command == command:
                return m
        return None


def opaque_of(msg) -> int:
    """The opaque_id extension pymavlink 2.4.50 does not decode: MISSION_ACK payload offset 4, MISSION_COUNT 5,
    MISSION_CURRENT (mission_id) 6."""
    buf = bytes(msg.get_msgbuf())
    payload = buf[10:10 + buf[1]]
    offset = {"MISSION_ACK": 4, "MISSION_COUNT": 5, "MISSION_CURRENT": 6}[msg.get_type()]
    payload = payload + bytes(max(0, offset + 4 - len(payload)))
    return struct.unpack_from("<I", payload, offset)[0]
