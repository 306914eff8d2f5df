"""MAVLink connections over UDP (pymavlink), shared by any number of vehicles told apart by system id.

A `MavLink` owns one pymavlink connection: `udpout:HOST:PORT` (we send to a vehicle's port) or
`udpin:HOST:PORT` (we bind; vehicles send to us, and we answer each at the address it was heard from).
`channel(sysid)` gives a `VehicleChannel` that sends to that vehicle only (target_system set, datagram to its
address) and receives only what that vehicle sent. Reading is leader/follower: whichever channel wants
messages polls the socket and files every message under its sender, so N threads can share one socket.
"""

from __future__ import annotations

import hashlib
import os
import queue
import select
import socket
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil  # noqa: E402

from gcs_planner.errors import LinkError  # noqa: E402
from gcs_planner.link.codec import MAV, encode  # noqa: E402
from gcs_planner.protocol.identity import DEFAULT_GCS_COMPID, DEFAULT_GCS_SYSID  # noqa: E402,F401 (re-exported)
from gcs_planner.protocol.messages import ProtocolMessage  # noqa: E402

VEHICLE_COMPID = 1  # MAV_COMP_ID_AUTOPILOT1
_MAV_TYPE_GCS = 6
_MAV_AUTOPILOT_INVALID = 8


@dataclass(frozen=True)
class Endpoint:
    """A parsed connection string."""

    mode: str  # "udpout" | "udpin"
    host: str
    port: int

    def __str__(self) -> str:
        return f"{self.mode}:{self.host}:{self.port}"


def parse_connection(text: str) -> Endpoint:
    """'udpout:HOST:PORT' or 'udpin:HOST:PORT' (also 'udp:' = udpin) -> Endpoint; LinkError otherwise."""
    parts = text.strip().split(":")
    if len(parts) != 3 or parts[0] not in ("udpout", "udpin", "udp"):
        raise LinkError(f"connection {text!r} must look like udpout:HOST:PORT or udpin:HOST:PORT")
    try:
        port = int(parts[2])
    except ValueError:
        raise LinkError(f"connection {text!r}: port {parts[2]!r} is not a number") from None
    if not 0 <= port <= 65535 or (port == 0 and parts[0] == "udpout"):
        raise LinkError(f"connection {text!r}: port {port} is out of range")
    return Endpoint("udpin" if parts[0] == "udp" else parts[0], parts[1] or "127.0.0.1", port)


def read_signing_key(path: str | Path) -> bytes:
    """A MAVLink 2 signing key from a file: 64 hex characters, 32 raw bytes, or a passphrase (SHA-256 of it,
    the MAVProxy `signing setup` convention). Raises LinkError for an unreadable or empty file."""
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise LinkError(f"signing key file {path}: cannot read: {exc.strerror or exc}") from None
    text = data.strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    if len(data) == 32:
        return data
    if not text:
        raise LinkError(f"signing key file {path} is empty")
    return hashlib.sha256(text).digest()


class VehicleChannel:
    """One vehicle on a link: send protocol values or raw messages to it, receive what it sent."""

    def __init__(self, link: MavLink, sysid: int | None, compid: int = VEHICLE_COMPID) -> None:
        self.link = link
        self.sysid = sysid  # None until bound to the first vehicle heard on a dedicated link
        self.compid = compid
        self._queue: queue.Queue[Any] = queue.Queue()

    # -- sending --------------------------------------------------------------------------------------------
    def send(self, value: ProtocolMessage) -> None:
        if self.sysid is None:
            raise LinkError(f"{self.link.endpoint}: no vehicle heard yet, cannot send")
        self.link.send_to(self.sysid, encode(value, self.sysid, self.compid))

    def send_raw(self, msg: Any) -> None:
        if self.sysid is None:
            raise LinkError(f"{self.link.endpoint}: no vehicle heard yet, cannot send")
        self.link.send_to(self.sysid, msg)

    def command_long(self, command: int, *params: float, confirmation: int = 0) -> None:
        self.send_raw(self.command_long_message(command, *params, confirmation=confirmation))

    def mission_set_current(self, seq: int) -> None:
        """MISSION_SET_CURRENT (the message): the mission goes on from item `seq`. Deprecated for the command
        MAV_CMD_DO_SET_MISSION_CURRENT, but the command is what PX4 (main of 2026-05) answers UNSUPPORTED."""
        self.send_raw(MAV.MAVLink_mission_set_current_message(self.sysid or 0, self.compid, int(seq)))

    def command_long_message(self, command: int, *params: float, confirmation: int = 0) -> Any:
        p = (list(params) + [0.0] * 7)[:7]
        return MAV.MAVLink_command_long_message(self.sysid or 0, self.compid, command, confirmation, *p)

    # -- receiving -------------------------------------------------------------------------------------------
    def recv(self, timeout_s: float) -> Any | None:
        """The next message from this vehicle, or None after `timeout_s` (s) without one."""
        deadline = time.monotonic() + max(0.0, timeout_s)
        while True:
            try:
                return self._queue.get_nowait()
            except queue.Empty:
                pass
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            if self.link.pump(min(remaining, 0.02), self):
                continue  # we were the reader this round
            try:  # another channel is reading the socket; it files our messages in our queue
                return self._queue.get(timeout=min(remaining, 0.005))
            except queue.Empty:
                continue

    def _put(self, msg: Any) -> None:
        self._queue.put(msg)


class MavLink:
    """One pymavlink UDP connection and the vehicles reached through it."""

    def __init__(self, connection: str, *, gcs_sysid: int = DEFAULT_GCS_SYSID, gcs_compid: int = DEFAULT_GCS_COMPID,
                 signing_key: bytes | None = None) -> None:
        self.endpoint = parse_connection(connection)
        if not (1 <= gcs_sysid <= 255 and 0 <= gcs_compid <= 255):
            raise LinkError(f"gcs identity {gcs_sysid}/{gcs_compid} out of range (sysid 1-255, compid 0-255)")
        self.gcs_sysid, self.gcs_compid = gcs_sysid, gcs_compid
        device = f"{self.endpoint.mode}:{self.endpoint.host}:{self.endpoint.port}"
        try:
            self._conn = mavutil.mavlink_connection(device, source_system=gcs_sysid, source_component=gcs_compid,
                                                    autoreconnect=False)
        except (OSError, ValueError) as exc:
            raise LinkError(f"cannot open {device}: {exc}") from None
        self._sock: socket.socket = self._conn.port
        self._mav = self._conn.mav
        self._mav.robust_parsing = True
        if signing_key is not None:
            if len(signing_key) != 32:
                raise LinkError(f"signing key must be 32 bytes, got {len(signing_key)}")
            self._conn.setup_signing(signing_key, sign_outgoing=True, allow_unsigned_callback=None)
        self._send_lock = threading.Lock()
        self._pump_lock = threading.Lock()
        self._channels: dict[int, VehicleChannel] = {}
        self._unbound: list[VehicleChannel] = []
        self._addresses: dict[int, tuple[str, int]] = {}
        self.heard: dict[int, Any] = {}  # sysid -> last HEARTBEAT of every vehicle heard (discovery)
        self.bad_packets = 0
        self._closed = False

    @property
    def local_address(self) -> tuple[str, int]:
        return self._sock.getsockname()

    def channel(self, sysid: int | None) -> VehicleChannel:
        """The channel for vehicle `sysid`; None binds to the first vehicle whose heartbeat arrives."""
        with self._pump_lock:
            if sysid is not None:
                if sysid not in self._channels:
                    self._channels[sysid] = VehicleChannel(self, sysid)
                return self._channels[sysid]
            ch = VehicleChannel(self, None)
            for s in self.heard:
                if s not in self._channels:
                    ch.sysid = s
                    self._channels[s] = ch
                    return ch
            self._unbound.append(ch)
            return ch

    def send_to(self, sysid: int, msg: Any) -> None:
        """Pack (signing if set up) and send to `sysid`'s address."""
        self.send_packed(self.pack_for(sysid, msg))

    def pack_for(self, sysid: int, msg: Any) -> tuple[bytes, tuple[str, int] | None]:
        """The datagram for `msg` to `sysid` and where it goes; send it later with send_packed (e.g. to start a
        fleet in one tight burst)."""
        if self._closed:
            raise LinkError(f"{self.endpoint}: link is closed")
        with self._send_lock:
            buf = msg.pack(self._mav)
            self._mav.seq = (self._mav.seq + 1) % 256
        return buf, self._address_of(sysid)

    def send_packed(self, packet: tuple[bytes, tuple[str, int] | None]) -> None:
        buf, addr = packet
        if addr is None:
            return
        try:
            self._sock.sendto(buf, addr)
        except OSError:
            pass  # UDP: a vehicle that is down shows up as a timeout, not a crash

    def send_heartbeat(self, sysid: int | None = None) -> None:
        """Our GCS heartbeat, to one vehicle or (sysid None) to the udpout peer / every vehicle heard."""
        hb = MAV.MAVLink_heartbeat_message(_MAV_TYPE_GCS, _MAV_AUTOPILOT_INVALID, 0, 0, 4, 3)
        targets = [sysid] if sysid is not None else (list(self._addresses) or [0])
        for s in targets:
            self.send_to(s, hb)

    def _address_of(self, sysid: int) -> tuple[str, int] | None:
        addr = self._addresses.get(sysid)
        if addr is None and self.endpoint.mode == "udpout":
            addr = (self.endpoint.host, self.endpoint.port)
        return addr

    def pump(self, timeout_s: float, want: VehicleChannel | None = None) -> bool:
        """If no other thread is reading: wait up to `timeout_s` s for datagrams, file each message under its
        sender and return True (as soon as `want` has a message: every extra syscall costs a lock hand-over
        between the per-vehicle threads). Returns False at once when another thread is the reader."""
        if not self._pump_lock.acquire(blocking=False):
            return False
        try:
            if self._closed:
                time.sleep(timeout_s)
                return True
            ready, _, _ = select.select([self._sock], [], [], timeout_s)
            if not ready:
                return True
            for _ in range(256):  # drain, bounded
                try:
                    data, addr = self._sock.recvfrom(65535)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    break  # ICMP port unreachable on udpout: the vehicle is down
                self._dispatch(data, addr)
                if want is not None and not want._queue.empty():
                    break
            return True
        finally:
            self._pump_lock.release()

    def _dispatch(self, data: bytes, addr: tuple[str, int]) -> None:
        try:
            msgs = self._mav.parse_buffer(data) or []
        except Exception:  # pymavlink raises assorted errors on garbage; never let them kill a transfer
            self.bad_packets += 1
            return
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                self.bad_packets += 1
                continue
            src = msg.get_srcSystem()
            if src == self.gcs_sysid and msg.get_srcComponent() == self.gcs_compid:
                continue
            target = getattr(msg, "target_system", None)
            if target not in (None, 0, self.gcs_sysid):
                continue  # addressed to another ground station
            if msg.get_type() == "HEARTBEAT" and msg.type != _MAV_TYPE_GCS and msg.autopilot != _MAV_AUTOPILOT_INVALID:
                self.heard[src] = msg
                self._addresses[src] = addr
                if src not in self._channels and self._unbound:
                    ch = self._unbound.pop(0)
                    ch.sysid = src
                    self._channels[src] = ch
            elif src not in self._addresses:
                self._addresses[src] = addr
            ch = self._channels.get(src)
            if ch is not None:
                ch._put(msg)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self._conn.close()
        except OSError:
            pass

    def __enter__(self) -> MavLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
