"""One simulated vehicle: its UDP socket, MAVLink codec, mission server, flight, commands and telemetry.

Runs only inside the fleet's loop thread (no locking here). Outgoing frames go through the link faults and are
signed when the fleet has a signing key; incoming frames are faulted, parsed one datagram at a time, checked for
signatures and target system, then dispatched. Nothing a peer sends can raise out of `on_datagram`. A datagram is
parsed once, when the socket reads it (`arrive`, before the inbound faults), and each delivery of it is handled
(`deliver`); the ground station's requests are stamped on arrival and their answers when written, so the vehicle
counts the needless re-sends (sitl_stub.resends).
"""

from __future__ import annotations

import math
import socket
import struct
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass

from sitl_stub.config import VehicleSettings
from sitl_stub.copter import CopterFlight
from sitl_stub.faults import FaultInjector
from sitl_stub.flight import DEFAULT_RADIUS_M, Flight, NavStep
from sitl_stub.mission_server import MissionServer, Out
from sitl_stub.params import FENCE_TYPE_ALT_MAX, FENCE_TYPE_POLYGON, MAV_PARAM_TYPE_REAL32, ParamTable
from sitl_stub.proto import (
    AUTOPILOT_ARDUPILOTMEGA,
    AUTOPILOT_PX4,
    CAP_MAVLINK2,
    CAP_MISSION_FENCE,
    CAP_MISSION_INT,
    CAP_MISSION_RALLY,
    COMPID_AUTOPILOT,
    COMPID_MISSIONPLANNER,
    MAV_TYPE_QUADROTOR,
    MODE_FLAG_AUTO_ENABLED,
    MODE_FLAG_CUSTOM_MODE_ENABLED,
    MODE_FLAG_SAFETY_ARMED,
    MODE_FLAG_STABILIZE_ENABLED,
    MSG_AUTOPILOT_VERSION,
    MSG_HEARTBEAT,
    MSG_HOME_POSITION,
    Addr,
    Cmd,
    CmdResult,
    MissionState,
    MissionType,
    enable_signing,
    mavlink2,
    new_codec,
    pack,
)
from sitl_stub.px4_motion import Px4Flight
from sitl_stub.resends import Copy, ResendTracker, message_key
from sitl_stub.signing import SignatureChecker
from sitl_stub.validation import Fence, LocalFrame, build_fence, item_enu, px4_feasibility, relative_alt_m

_M = mavlink2
_MISSION_MSGS = frozenset({_M.MAVLINK_MSG_ID_MISSION_COUNT, _M.MAVLINK_MSG_ID_MISSION_ITEM_INT,
                           _M.MAVLINK_MSG_ID_MISSION_ITEM, _M.MAVLINK_MSG_ID_MISSION_REQUEST_LIST,
                           _M.MAVLINK_MSG_ID_MISSION_REQUEST_INT, _M.MAVLINK_MSG_ID_MISSION_REQUEST,
                           _M.MAVLINK_MSG_ID_MISSION_ACK, _M.MAVLINK_MSG_ID_MISSION_CLEAR_ALL})
_AP_MODES = {"MANUAL": 0, "AUTO": 3, "GUIDED": 4, "LOITER": 5, "RTL": 6, "LAND": 9}
_AP_MODE_NAMES = {v: k for k, v in _AP_MODES.items()} | {2: "MANUAL", 16: "LOITER"}
_PX4_MODES = {"MANUAL": (1, 0), "AUTO": (4, 4), "LOITER": (4, 3), "RTL": (4, 5), "LAND": (4, 6), "GUIDED": (6, 0)}
_PX4_MODE_NAMES = {v: k for k, v in _PX4_MODES.items()}
_FORCE_DISARM = 21196
# how many leading params (param1..3) each handled command reads: NaN/inf/huge there is refused as absurd
_COMMAND_PARAMS = {Cmd.COMPONENT_ARM_DISARM: 2, Cmd.DO_SET_MODE: 3, Cmd.DO_SET_MISSION_CURRENT: 1,
                   Cmd.REQUEST_MESSAGE: 1, Cmd.MISSION_START: 0, Cmd.SET_MESSAGE_INTERVAL: 2, Cmd.DO_FENCE_ENABLE: 1,
                   Cmd.DO_CHANGE_SPEED: 2}
# messages a ground station may ask to be streamed (SET_MESSAGE_INTERVAL / REQUEST_DATA_STREAM)
_STREAMABLE = frozenset({_M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, _M.MAVLINK_MSG_ID_MISSION_CURRENT,
                         _M.MAVLINK_MSG_ID_SYS_STATUS, _M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE})
# MAV_DATA_STREAM ids -> the messages of ours they carry (ArduPilot's groups)
_DATA_STREAMS = {0: _STREAMABLE, 2: frozenset({_M.MAVLINK_MSG_ID_SYS_STATUS, _M.MAVLINK_MSG_ID_MISSION_CURRENT,
                                              _M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE}),
                 6: frozenset({_M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT})}
MIN_STREAM_INTERVAL_S = 1.0 / 50.0  # simulated seconds: the fastest a message is streamed
FLYAWAY_ALT_M = 2.0  # a vehicle with drift_mps flies away once this high in its mission
# mission DO commands that drive the camera: their execution is logged (flight.capture in the report)
CAMERA_COMMANDS = {2000: "IMAGE_START_CAPTURE", 2001: "IMAGE_STOP_CAPTURE", 2500: "VIDEO_START_CAPTURE",
                   2501: "VIDEO_STOP_CAPTURE", 206: "DO_SET_CAM_TRIGG_DIST", 214: "DO_SET_CAM_TRIGG_INTERVAL"}
_LANDED_STATE_ON_GROUND, _LANDED_STATE_IN_AIR, _LANDED_STATE_LANDING = 1, 2, 4
_PEERS_KEPT = 8
_PEER_TTL_S = 30.0
_TEXT_CHUNK = 50
FW_VERSION = {"ardupilot": (4 << 24) | (5 << 16) | (7 << 8) | 255, "px4": (1 << 24) | (15 << 16) | (0 << 8) | 255}
CEILING_PARAMS = ("FENCE_ALT_MAX", "GF_MAX_VER_DIST")

Schedule = Callable[[float, Callable[[], None]], None]


@dataclass(frozen=True)
class Received:
    """One datagram as parsed on arrival: its messages, the arrival record of each tracked one (else None), and
    whether it ended in a partial frame or broke the parser."""

    messages: tuple[mavlink2.MAVLink_message, ...]
    copies: tuple[Copy | None, ...]
    truncated: bool
    broken: bool


def _num(value: object, default: float = 0.0) -> float:
    try:
        f = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return default
    return f if math.isfinite(f) else default


MAX_COMMANDED_SPEED_MPS = 20.0  # a DO_CHANGE_SPEED above this flies at this (the navigators cap it too)
_GEOFENCE_BIT = 1 << 20  # MAV_SYS_STATUS_GEOFENCE
_PREARM_BIT = 1 << 28  # MAV_SYS_STATUS_PREARM_CHECK: the stub's pre-arm checks always pass


class Vehicle:
    """A simulated ArduPilot- or PX4-like multicopter on its own UDP socket."""

    def __init__(self, settings: VehicleSettings, host: str, frame: LocalFrame, boot_s: float, no_space_s: float,
                 faults: FaultInjector | None, signing_key: bytes | None, gcs: Addr | None,
                 schedule: Schedule, *, navigator_delay_s: float = 0.0) -> None:
        self.settings = settings
        self.navigator_delay_s = navigator_delay_s
        self._checking_until_s = 0.0  # px4: the new mission is reported NO_MISSION until its check is done
        self._forgets_mission = settings.forgets_first_mission and settings.profile == "px4"
        self.index = settings.index
        self.sysid = settings.sysid
        self.profile = settings.profile
        self.frame = frame
        self.boot_s = boot_s
        self.gcs = gcs
        self._schedule = schedule
        self.faults = faults  # inbound (the fleet applies it when the socket reads a datagram)
        self.faults_out = faults  # outbound: the same injector unless a test gives each direction its own
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            self.sock.bind((host, settings.port))
        except OSError as exc:
            self.sock.close()
            raise OSError(exc.errno, f"cannot bind {host}:{settings.port} for vehicle {settings.index} "
                                     f"(sysid {settings.sysid}): {exc.strerror}") from exc
        self.sock.setblocking(False)
        self.address: Addr = self.sock.getsockname()[:2]
        self.parser = new_codec(self.sysid)
        self.resends = ResendTracker()
        self._answering: Copy | None = None  # the tracked GCS message being handled now
        self.packer = new_codec(self.sysid)
        self.checker = SignatureChecker(signing_key) if signing_key is not None else None
        if signing_key is not None:
            enable_signing(self.packer, signing_key, link_id=self.index)
        self.ceiling_m: float | None = settings.altitude_ceiling_m
        home = (settings.home_lat_deg, settings.home_lon_deg, settings.home_alt_amsl_m)
        self.home_enu = frame.to_enu(*home)
        self.server = MissionServer(self.profile, self.sysid, home, settings.max_items, boot_s, no_space_s,
                                    ceiling_m=lambda: self.ceiling_m,
                                    fence_supported=not settings.no_fence_support)
        self.params = ParamTable(self.profile, self.sysid, self.ceiling_m)
        # ardupilot: ArduCopter's navigator (jerk-limited legs, blended corners); px4: the same navigator with
        # PX4's parameters and the behaviour measured on PX4 SITL (px4_motion)
        self.flight: Flight = (CopterFlight(self.home_enu, self.params.values) if self.profile == "ardupilot"
                               else Px4Flight(self.home_enu, self.params.values))
        self.flight.ceiling_m = self.ceiling_m
        if isinstance(self.flight, CopterFlight):
            self.flight.speed_factor = settings.speed_factor
            self.flight.takeoff_delay_s = type(self.flight).takeoff_delay_s + settings.late_takeoff_s
        self.fence = Fence()
        self._nav: list[NavStep] = []
        self._nav_dirty = False
        self.mission_valid = True  # px4 feasibility verdict of the stored mission
        self.rejection = ""
        self.mode = "MANUAL" if self.profile == "ardupilot" else "LOITER"  # STABILIZE / AUTO.LOITER at boot
        self.peers: OrderedDict[Addr, float] = OrderedDict()
        self.statustexts: list[str] = []
        self.counters: dict[str, int] = {
            "rx_datagrams": 0, "rx_messages": 0, "tx_messages": 0, "bad_crc": 0, "bad_prefix": 0, "bad_frame": 0,
            "truncated": 0, "unknown": 0, "unhandled": 0, "ignored_other_target": 0, "ignored_own_sysid": 0,
            "unsigned_rejected": 0, "bad_signature": 0, "replayed": 0, "handler_errors": 0, "send_errors": 0,
            "gcs_heartbeats": 0, "commands": 0, "absurd_values": 0, "speed_changes": 0}
        self._next_hb_s = boot_s + (self.index % 50) * 0.02
        self._next_pos_s = self._next_hb_s
        self._next_mc_s = self._next_hb_s
        # streams asked for, in simulated seconds (ArduPilot streams nothing but HEARTBEAT until asked)
        self.intervals: dict[int, float] = {}
        self._next_due: dict[int, float] = {}
        self.sim_time_s = 0.0
        self.capture_events: list[dict] = []
        self._text_id = 0
        self.closed = False
        # real time of a start since the last clock tick: the fleet simulates the vehicle only from then on
        self.started_at_real_s: float | None = None

    # ------------------------------------------------------------------ output
    def _transmit(self, data: bytes, addr: Addr, answers: Copy | None = None) -> None:
        if self.closed:
            return
        written_s = time.monotonic() if answers is not None else 0.0
        try:
            self.sock.sendto(data, addr)
        except OSError:
            self.counters["send_errors"] += 1
            return
        if answers is not None:
            self.resends.answered(answers, written_s)

    def send(self, msg: mavlink2.MAVLink_message, addr: Addr, ext: bytes = b"", now_s: float = 0.0) -> None:
        """Pack (sign) and send one message to addr, through the outgoing link faults."""
        if self.settings.silent:
            return
        data = pack(self.packer, msg, ext)
        self.counters["tx_messages"] += 1
        answering = self._answering
        if answering is not None and (addr != answering.peer or msg.get_msgId() not in answering.answers):
            answering = None
        if self.faults_out is None:
            self._transmit(data, addr, answering)
            return
        for when in self.faults_out.deliveries(now_s):
            if when <= now_s:
                self._transmit(data, addr, answering)
            else:
                self._schedule(when, lambda d=data, a=addr, c=answering: self._transmit(d, a, c))

    def _send_outs(self, outs: list[Out], now_s: float) -> None:
        for msg, ext, addr in outs:
            self.send(msg, addr, ext, now_s)

    def broadcast(self, msg: mavlink2.MAVLink_message, now_s: float, ext: bytes = b"") -> None:
        """Send to every peer heard recently and to the configured GCS."""
        for addr in self._targets(now_s):
            self.send(msg, addr, ext, now_s)

    def _targets(self, now_s: float) -> list[Addr]:
        targets = [a for a, t in self.peers.items() if now_s - t <= _PEER_TTL_S]
        if self.gcs is not None and self.gcs not in targets:
            targets.append(self.gcs)
        return targets

    def statustext(self, text: str, now_s: float, severity: int = 4, addr: Addr | None = None) -> None:
        """STATUSTEXT (chunked over 50 characters, MAVLink 2 id/chunk_seq) to addr or everyone."""
        self.statustexts.append(text)
        if len(self.statustexts) > 50:
            del self.statustexts[:-50]
        raw = text.encode("utf-8", "replace")[:_TEXT_CHUNK * 20]
        chunks = [raw[i:i + _TEXT_CHUNK] for i in range(0, len(raw), _TEXT_CHUNK)] or [b""]
        text_id = 0
        if len(chunks) > 1:
            self._text_id = self._text_id % 65535 + 1
            text_id = self._text_id
        for k, chunk in enumerate(chunks):
            msg = self.packer.statustext_encode(severity, chunk, text_id, k)
            if addr is not None:
                self.send(msg, addr, now_s=now_s)
            else:
                self.broadcast(msg, now_s)

    # ------------------------------------------------------------------ input
    def arrive(self, data: bytes, addr: Addr, arrived_s: float) -> Received:
        """Parse a datagram the socket just read (once, before the inbound faults) and record the tracked GCS
        requests in it at arrived_s (monotonic seconds), so a re-send can be told from a duplicate the link makes;
        every delivery of the datagram hands the result to `deliver`. Never raises."""
        codec = self.parser
        codec.buf = bytearray()
        codec.buf_index = 0
        codec.expected_length = 8
        codec.have_prefix_error = False
        messages: list[mavlink2.MAVLink_message] = []
        copies: list[Copy | None] = []
        broken = False
        try:
            msg = codec.parse_char(data)
            for _ in range(256):
                if msg is None:
                    break
                messages.append(msg)
                key = message_key(msg)
                if (key is not None and msg.get_srcSystem() != self.sysid
                        and getattr(msg, "target_system", 0) in (0, self.sysid)):
                    copies.append(self.resends.arrival(addr, key, arrived_s))
                else:
                    copies.append(None)
                msg = codec.parse_char(b"")
            truncated = codec.buf_len() > 0
        except Exception:  # noqa: BLE001 - hostile input: what parsed before it is still delivered
            broken, truncated = True, False
        return Received(tuple(messages), tuple(copies), truncated, broken)

    def deliver(self, received: Received, addr: Addr, now_s: float) -> None:
        """Handle each message of one delivered datagram (a duplicated datagram is delivered twice); never raises."""
        self.counters["rx_datagrams"] += 1
        broken = received.broken
        try:
            for msg, copy in zip(received.messages, received.copies, strict=True):
                self._on_message(msg, addr, now_s, copy)
        except Exception:  # noqa: BLE001 - hostile input must never stop the loop
            broken = True
        if received.truncated:
            self.counters["truncated"] += 1
        if broken:
            self.counters["bad_frame"] += 1

    def on_datagram(self, data: bytes, addr: Addr, now_s: float) -> None:
        """Parse one datagram (possibly several frames) and handle each message at once; never raises."""
        self.deliver(self.arrive(data, addr, time.monotonic()), addr, now_s)

    def _on_message(self, msg: mavlink2.MAVLink_message, addr: Addr, now_s: float, copy: Copy | None) -> None:
        mid = msg.get_msgId()
        if mid == _M.MAVLINK_MSG_ID_BAD_DATA:
            reason = str(getattr(msg, "reason", ""))
            key = "bad_crc" if "CRC" in reason else "bad_prefix" if "prefix" in reason.lower() else "bad_frame"
            self.counters[key] += 1
            return
        if mid == _M.MAVLINK_MSG_ID_UNKNOWN:
            self.counters["unknown"] += 1
            return
        if self.checker is not None:
            verdict = self.checker.check(msg.get_msgbuf())
            if verdict is not None:
                self.counters["unsigned_rejected" if verdict == "unsigned" else verdict] += 1
                return
        self.counters["rx_messages"] += 1
        if msg.get_srcSystem() == self.sysid:
            self.counters["ignored_own_sysid"] += 1
            return
        target = getattr(msg, "target_system", None)
        if target is not None and target not in (0, self.sysid):
            self.counters["ignored_other_target"] += 1
            return
        tcomp = getattr(msg, "target_component", None)
        if target == self.sysid and tcomp not in (None, 0, COMPID_AUTOPILOT, COMPID_MISSIONPLANNER):
            self.counters["ignored_other_target"] += 1
            return
        self.peers[addr] = now_s
        self.peers.move_to_end(addr)
        while len(self.peers) > _PEERS_KEPT:
            self.peers.popitem(last=False)
        self._answering = copy
        try:
            self._dispatch(msg, mid, addr, now_s)
        except Exception:  # noqa: BLE001 - a bug or absurd value is counted, the vehicle keeps serving
            self.counters["handler_errors"] += 1
        finally:
            self._answering = None

    def _dispatch(self, msg: mavlink2.MAVLink_message, mid: int, addr: Addr, now_s: float) -> None:
        if mid in _MISSION_MSGS:
            if (mid == _M.MAVLINK_MSG_ID_MISSION_REQUEST_LIST and int(msg.mission_type) == MissionType.MISSION
                    and self._forgets_mission and self.server.stores[MissionType.MISSION]):
                self._navigator_starts(now_s)
            self._send_outs(self.server.handle(msg, addr, now_s), now_s)
            self._after_mission_change(now_s)
        elif mid == _M.MAVLINK_MSG_ID_HEARTBEAT:
            self.counters["gcs_heartbeats"] += 1
        elif mid in (_M.MAVLINK_MSG_ID_COMMAND_LONG, _M.MAVLINK_MSG_ID_COMMAND_INT):
            self.counters["commands"] += 1
            self._on_command(msg, addr, now_s)
        elif mid == _M.MAVLINK_MSG_ID_MISSION_SET_CURRENT:
            self._set_current(int(msg.seq))
            self._send_mission_current(now_s, addr)
        elif mid == _M.MAVLINK_MSG_ID_SET_MODE:
            self._set_mode_custom(int(msg.custom_mode), now_s)
        elif mid == _M.MAVLINK_MSG_ID_PARAM_SET:
            self._on_param_set(msg, addr, now_s)
        elif mid == _M.MAVLINK_MSG_ID_PARAM_REQUEST_READ:
            self._on_param_read(msg, addr, now_s)
        elif mid == _M.MAVLINK_MSG_ID_PARAM_REQUEST_LIST:
            for name in self.params.names:
                self._send_param(addr, now_s, name)
        elif mid == _M.MAVLINK_MSG_ID_REQUEST_DATA_STREAM:
            self._on_data_stream(int(msg.req_stream_id), float(msg.req_message_rate), int(msg.start_stop))
        elif mid == _M.MAVLINK_MSG_ID_TIMESYNC:
            if int(msg.tc1) == 0:  # a request: ArduPilot and PX4 echo ts1 with their own clock in tc1 (ns)
                now_ns = int(max(0.0, now_s - self.boot_s) * 1e9)
                self.send(self.packer.timesync_encode(now_ns, int(msg.ts1)), addr, now_s=now_s)
        else:
            self.counters["unhandled"] += 1

    # ------------------------------------------------------------------ mission side effects
    def _navigator_starts(self, now_s: float) -> None:
        """PX4 SITL a few seconds after boot: its navigator started after a mission was accepted and published
        the (empty) stored one over it, so the read-back right after the ACK had 0 items. Once per vehicle."""
        self._forgets_mission = False
        self.server.stores[MissionType.MISSION] = []
        self.server.opaque[MissionType.MISSION] = 0
        self.server.changed.add(MissionType.MISSION)
        self._after_mission_change(now_s)

    def _after_mission_change(self, now_s: float) -> None:
        for text in self.server.statustexts:
            self.statustext(text, now_s)
        self.server.statustexts.clear()
        if not self.server.changed:
            return
        changed = set(self.server.changed)
        self.server.changed.clear()
        if MissionType.FENCE in changed:
            self.fence = build_fence(self.server.stores[MissionType.FENCE], self.frame)
        uploading = MissionType.MISSION in self.server.uploads
        if MissionType.MISSION in changed:
            self._nav_dirty = True  # rebuilt when needed: ArduPilot changes it item by item during an upload
        if (MissionType.MISSION in changed or MissionType.FENCE in changed) and not uploading:
            self.mission_valid, self.rejection = True, ""
            items = self.server.mission_items()
            if self.profile == "px4" and items:
                reason = px4_feasibility(items, self.fence, self.ceiling_m, self.frame, self.settings.home_alt_amsl_m,
                                         self.home_enu)
                if reason is not None:
                    self.mission_valid, self.rejection = False, reason
                    for rec in reversed(self.server.transfers):
                        if rec["direction"] == "upload" and rec["mission_type"] == MissionType.MISSION:
                            rec["feasibility"] = reason
                            break
                    self.statustext(reason, now_s, severity=2)
        if MissionType.MISSION in changed and not uploading:
            if self.profile == "px4":
                self._checking_until_s = now_s + self.navigator_delay_s
            self._send_mission_current(now_s)

    @property
    def nav(self) -> list[NavStep]:
        """The stored mission as executable steps (built lazily after the mission changed)."""
        if self._nav_dirty:
            self._nav = self._build_nav()
            self._nav_dirty = False
        return self._nav

    def _build_nav(self) -> list[NavStep]:
        steps: list[NavStep] = []
        home_alt = self.settings.home_alt_amsl_m
        for it in self.server.mission_items():
            here = it.x == 0 and it.y == 0
            if it.command == Cmd.NAV_TAKEOFF:
                z = self.home_enu[2] + relative_alt_m(it, home_alt)
                steps.append(NavStep(it.seq, "takeoff", (0.0, 0.0, z)))
            elif it.command in (Cmd.NAV_WAYPOINT, Cmd.NAV_LOITER_TIME, Cmd.NAV_LOITER_UNLIM, 82):
                target = None if here else item_enu(it, self.frame, home_alt)
                radius = it.param2 if it.command == Cmd.NAV_WAYPOINT and _num(it.param2) > 0 else DEFAULT_RADIUS_M
                hold = _num(it.param1) if it.command in (Cmd.NAV_WAYPOINT, Cmd.NAV_LOITER_TIME) else 0.0
                steps.append(NavStep(it.seq, "waypoint", target, hold_s=max(0.0, hold), radius_m=radius))
            elif it.command == Cmd.NAV_LAND:
                steps.append(NavStep(it.seq, "land", None if here else item_enu(it, self.frame, home_alt)))
            elif it.command == Cmd.NAV_RETURN_TO_LAUNCH:
                steps.append(NavStep(it.seq, "rtl"))
            elif it.command == Cmd.DO_CHANGE_SPEED:
                steps.append(NavStep(it.seq, "speed", speed_mps=_num(it.param2)))
            else:
                steps.append(NavStep(it.seq, "other"))
        return steps

    def mission_state(self) -> int:
        if not self.server.mission_items() or not self.mission_valid:
            return MissionState.NO_MISSION
        f = self.flight
        if f.completed and f.started:
            return MissionState.COMPLETE
        if f.started and f.phase == "mission":
            return MissionState.ACTIVE
        if f.started and f.phase == "hover":
            return MissionState.PAUSED
        return MissionState.NOT_STARTED

    def _send_mission_current(self, now_s: float, addr: Addr | None = None) -> None:
        total = len(self.server.stores[0]) - (1 if self.profile == "ardupilot" else 0)
        seq = self.flight.current_seq if self.flight.started else (1 if self.profile == "ardupilot" else 0)
        state = self.mission_state()
        ext = b""
        if self.profile == "px4":
            o = self.server.opaque
            ext = struct.pack("<III", o[0], o[1], o[2])
        if now_s < self._checking_until_s:
            state = MissionState.NO_MISSION  # PX4: the new mission (its count, its id), not yet checked valid
        msg = self.packer.mission_current_encode(seq, max(0, total), state, 1 if self.mode == "AUTO" else 0)
        if addr is not None:
            self.send(msg, addr, ext, now_s)
        else:
            self.broadcast(msg, now_s, ext)

    def _set_current(self, seq: int) -> bool:
        f = self.flight
        if isinstance(f, CopterFlight) and f.started and f.index + 1 < len(self.nav) \
                and self.nav[f.index + 1].seq == seq and f.end_hold():
            return True  # holding at the item before it: the hold ends, the mission goes on from there
        for k, st in enumerate(self.nav):
            if st.seq == seq:
                self.flight.index = k
                self.flight.current_seq = seq
                self.flight.hold_left_s = 0.0
                return True
        return False

    # ------------------------------------------------------------------ commands
    def _ack(self, command: int, result: int, addr: Addr, msg: mavlink2.MAVLink_message, now_s: float) -> None:
        ack = self.packer.command_ack_encode(command, int(result), 0, 0, msg.get_srcSystem(), msg.get_srcComponent())
        self.send(ack, addr, now_s=now_s)

    def _on_command(self, msg: mavlink2.MAVLink_message, addr: Addr, now_s: float) -> None:
        cmd = int(msg.command)
        raw = [float(msg.param1), float(msg.param2), float(msg.param3)]
        needs = _COMMAND_PARAMS.get(cmd, 0)
        absurd = any(not math.isfinite(v) or abs(v) > 1e9 for v in raw[:needs])
        if cmd == Cmd.COMPONENT_ARM_DISARM and raw[0] not in (0.0, 1.0):
            absurd = True
        if absurd:
            self.counters["absurd_values"] += 1
            self.statustext(f"command {cmd}: parameters out of range {raw[:needs]}", now_s, addr=addr)
            self._ack(cmd, CmdResult.DENIED, addr, msg, now_s)
            return
        p1, p2, p3 = _num(raw[0]), _num(raw[1]), _num(raw[2])
        if cmd == Cmd.COMPONENT_ARM_DISARM:
            self._ack(cmd, self._arm(p1 >= 0.5, int(p2) == _FORCE_DISARM, now_s), addr, msg, now_s)
        elif cmd == Cmd.DO_SET_MODE:
            mode = self._decode_mode(int(p2), int(p3))
            if mode is None:
                self.statustext(f"mode {int(p2)}/{int(p3)} not supported", now_s, addr=addr)
                self._ack(cmd, CmdResult.DENIED, addr, msg, now_s)
            else:
                self._ack(cmd, CmdResult.ACCEPTED, addr, msg, now_s)
                self._set_mode(mode, now_s)
        elif cmd == Cmd.MISSION_START:
            if not self.flight.armed:
                self.statustext("Mission start denied: not armed", now_s, addr=addr)
                self._ack(cmd, CmdResult.DENIED, addr, msg, now_s)
            elif not self._mission_flyable():
                self.statustext("Mission start denied: no valid mission", now_s, addr=addr)
                self._ack(cmd, CmdResult.DENIED, addr, msg, now_s)
            else:
                self._ack(cmd, CmdResult.ACCEPTED, addr, msg, now_s)
                self._set_mode("AUTO", now_s)
        elif cmd == Cmd.DO_SET_MISSION_CURRENT and self.profile == "px4":
            # PX4 SITL (main of 2026-05) answers it UNSUPPORTED and holds on; it takes MISSION_SET_CURRENT
            self._ack(cmd, CmdResult.UNSUPPORTED, addr, msg, now_s)
        elif cmd == Cmd.DO_SET_MISSION_CURRENT:
            ok = self._set_current(int(p1))
            self._ack(cmd, CmdResult.ACCEPTED if ok else CmdResult.DENIED, addr, msg, now_s)
            self._send_mission_current(now_s, addr)
        elif cmd == Cmd.REQUEST_MESSAGE:
            wanted = int(p1)
            if wanted in (MSG_AUTOPILOT_VERSION, MSG_HOME_POSITION, MSG_HEARTBEAT, _M.MAVLINK_MSG_ID_MISSION_CURRENT,
                          _M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, _M.MAVLINK_MSG_ID_SYS_STATUS,
                          _M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE):
                self._ack(cmd, CmdResult.ACCEPTED, addr, msg, now_s)
                self._send_requested(wanted, addr, now_s)
            else:
                self._ack(cmd, CmdResult.UNSUPPORTED, addr, msg, now_s)
        elif cmd == Cmd.REQUEST_AUTOPILOT_CAPABILITIES:
            self._ack(cmd, CmdResult.ACCEPTED, addr, msg, now_s)
            self._send_requested(MSG_AUTOPILOT_VERSION, addr, now_s)
        elif cmd == Cmd.SET_MESSAGE_INTERVAL:
            ok = self._set_interval(int(p1), p2 / 1e6 if p2 > 0 else -1.0)
            self._ack(cmd, CmdResult.ACCEPTED if ok else CmdResult.UNSUPPORTED, addr, msg, now_s)
        elif cmd == Cmd.DO_FENCE_ENABLE:
            if self.profile != "ardupilot" or int(p1) not in (0, 1):
                self._ack(cmd, CmdResult.UNSUPPORTED if self.profile != "ardupilot" else CmdResult.DENIED, addr,
                          msg, now_s)
            else:
                self.params.set("FENCE_ENABLE", float(int(p1)))
                self._ack(cmd, CmdResult.ACCEPTED, addr, msg, now_s)
        elif cmd == Cmd.DO_CHANGE_SPEED:
            # ArduPilot and PX4 take a new cruise speed in a mission (param2 m/s; -1 or 0: unchanged); the stub
            # flies it from the next leg on (the autopilots change the current one too)
            if not self.flight.started:
                self._ack(cmd, CmdResult.DENIED, addr, msg, now_s)
            else:
                if p2 > 0:
                    self.flight.cruise_mps = min(p2, MAX_COMMANDED_SPEED_MPS)
                self.counters["speed_changes"] += 1
                self._ack(cmd, CmdResult.ACCEPTED, addr, msg, now_s)
        elif cmd == Cmd.NAV_RETURN_TO_LAUNCH:
            self._ack(cmd, CmdResult.ACCEPTED, addr, msg, now_s)
            self._set_mode("RTL", now_s)
        elif cmd == Cmd.NAV_LAND:
            self._ack(cmd, CmdResult.ACCEPTED, addr, msg, now_s)
            self._set_mode("LAND", now_s)
        else:
            self._ack(cmd, CmdResult.UNSUPPORTED, addr, msg, now_s)

    def _mission_flyable(self) -> bool:
        return bool(self.nav) and self.mission_valid and not self.server.uploads.get(MissionType.MISSION)

    def _arm(self, arm: bool, force: bool, now_s: float) -> CmdResult:
        f = self.flight
        if arm:
            if f.armed:
                return CmdResult.ACCEPTED
            if self.profile == "ardupilot" and self.mode == "AUTO":
                self.statustext("Arm: Mode not armable", now_s)  # ArduCopter: AUTO_OPTIONS bit 0 unset
                return CmdResult.FAILED
            if not self._mission_flyable():
                why = self.rejection or "no valid mission"
                self.statustext(f"Arming denied: {why}", now_s)
                return CmdResult.DENIED
            f.armed = True
            f.started = False
            f.completed = False
            f.current_seq = self.nav[0].seq
            if self.mode == "AUTO":
                self._start_mission(now_s)
            return CmdResult.ACCEPTED
        if f.airborne and not force:
            self.statustext("Disarm denied: vehicle is flying", now_s)
            return CmdResult.DENIED
        f.armed = False
        f.phase = "ground"
        f.speed_mps = 0.0
        if f.airborne:
            f.pos[2] = f.home[2]
        return CmdResult.ACCEPTED

    def _start_mission(self, now_s: float) -> None:
        f = self.flight
        f.ceiling_m = self.ceiling_m
        if f.phase == "hover" and f.started and not f.completed:
            f.phase = "mission"  # resume where it paused
            self.started_at_real_s = now_s
            self.statustext("Mission resumed", now_s, severity=6)
        elif f.phase in ("ground", "hover", "done") and f.armed:
            f.start(self.nav, 0)
            self.started_at_real_s = now_s
            self.statustext("Mission started", now_s, severity=6)
        self._send_mission_current(now_s)

    def _decode_mode(self, p2: int, p3: int) -> str | None:
        if self.profile == "ardupilot":
            return _AP_MODE_NAMES.get(p2)
        return _PX4_MODE_NAMES.get((p2, p3)) or (_PX4_MODE_NAMES.get((p2, 0)) if p2 in (1, 6) else None)

    def _set_mode_custom(self, custom_mode: int, now_s: float) -> None:
        if self.profile == "ardupilot":
            mode = _AP_MODE_NAMES.get(custom_mode)
        else:
            mode = self._decode_mode((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)
        if mode is not None:
            self._set_mode(mode, now_s)

    def _set_mode(self, mode: str, now_s: float) -> None:
        self.mode = mode
        f = self.flight
        if mode == "AUTO":
            if f.armed and self._mission_flyable():
                self._start_mission(now_s)
        elif mode == "RTL":
            if f.airborne:
                f.return_to_launch("RTL mode")
        elif mode == "LAND":
            f.land_here()
        elif f.phase in ("mission", "done"):
            f.phase = "hover"
            f.speed_mps = 0.0

    def custom_mode(self) -> int:
        if self.profile == "ardupilot":
            return _AP_MODES.get(self.mode, 0)
        main, sub = _PX4_MODES.get(self.mode, (4, 3))
        return (main << 16) | (sub << 24)

    # ------------------------------------------------------------------ params
    def _send_param(self, addr: Addr, now_s: float, name: str) -> None:
        value = self.params.get(name)
        if value is None:
            return
        msg = self.packer.param_value_encode(name.encode(), float(value), MAV_PARAM_TYPE_REAL32,
                                             len(self.params.names), self.params.index(name))
        self.send(msg, addr, now_s=now_s)

    def _on_param_set(self, msg: mavlink2.MAVLink_message, addr: Addr, now_s: float) -> None:
        name = _param_name(msg.param_id)
        if self.params.get(name) is None:
            self.statustext(f"unknown parameter {name[:16]}", now_s, addr=addr)
            return
        value = float(msg.param_value)
        if self.params.set(name, value):
            if name in CEILING_PARAMS:  # the configured ceiling: refused at upload, enforced in flight
                self.ceiling_m = value if value > 0 else None
                self.flight.ceiling_m = self.ceiling_m
        else:
            self.counters["absurd_values"] += 1
        self._send_param(addr, now_s, name)

    def _on_param_read(self, msg: mavlink2.MAVLink_message, addr: Addr, now_s: float) -> None:
        name = _param_name(msg.param_id)
        index = int(msg.param_index)
        if self.params.get(name) is None and 0 <= index < len(self.params.names):
            name = self.params.names[index]
        self._send_param(addr, now_s, name)

    @property
    def fence_enabled(self) -> bool:
        """PX4 enforces an uploaded geofence; ArduPilot only with FENCE_ENABLE set (it stays 0 after an upload)."""
        return self.profile != "ardupilot" or (self.params.get("FENCE_ENABLE") or 0.0) >= 0.5

    def _on_data_stream(self, stream_id: int, rate_hz: float, start: int) -> None:
        for mid in _DATA_STREAMS.get(stream_id, ()):
            self._set_interval(mid, 1.0 / rate_hz if start and rate_hz > 0 else -1.0)

    def _set_interval(self, mid: int, interval_s: float) -> bool:
        """Stream message mid every interval_s simulated seconds; <= 0 stops it. False for a message we lack."""
        if mid not in _STREAMABLE:
            return False
        if interval_s > 0:
            self.intervals[mid] = max(MIN_STREAM_INTERVAL_S, interval_s)
            self._next_due[mid] = self.sim_time_s
        else:
            self.intervals.pop(mid, None)
        return True

    def _stream(self, sim_time_s: float, now_s: float) -> None:
        """Send each streamed message that is due at this simulated time (at most one of each per call)."""
        self.sim_time_s = sim_time_s
        if not self.intervals or self.settings.silent or not self._targets(now_s):
            return
        for mid, every in self.intervals.items():
            due = self._next_due.get(mid, sim_time_s)
            if sim_time_s + 1e-9 < due:
                continue
            self._next_due[mid] = max(due + every, sim_time_s)
            if mid == _M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
                self.broadcast(self._position(sim_time_s), now_s)
            elif mid == _M.MAVLINK_MSG_ID_MISSION_CURRENT:
                self._send_mission_current(now_s)
            elif mid == _M.MAVLINK_MSG_ID_SYS_STATUS:
                self.broadcast(self._sys_status(), now_s)
            elif mid == _M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
                self.broadcast(self._extended_state(), now_s)

    # ------------------------------------------------------------------ telemetry and time
    def _send_requested(self, wanted: int, addr: Addr, now_s: float) -> None:
        s = self.settings
        if wanted == MSG_AUTOPILOT_VERSION:
            caps = CAP_MISSION_INT | CAP_MAVLINK2 | CAP_MISSION_RALLY | 2 | 8
            if not s.no_fence_support:
                caps |= CAP_MISSION_FENCE
            msg = self.packer.autopilot_version_encode(caps, FW_VERSION[self.profile], 0, 0, 0, [0] * 8, [0] * 8,
                                                       [0] * 8, 0, 0, 1000 + self.sysid)
            self.send(msg, addr, now_s=now_s)
        elif wanted == MSG_HOME_POSITION:
            msg = self.packer.home_position_encode(int(round(s.home_lat_deg * 1e7)), int(round(s.home_lon_deg * 1e7)),
                                                   int(round(s.home_alt_amsl_m * 1000)), 0.0, 0.0, 0.0,
                                                   [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0)
            self.send(msg, addr, now_s=now_s)
        elif wanted == MSG_HEARTBEAT:
            self.send(self._heartbeat(), addr, now_s=now_s)
        elif wanted == _M.MAVLINK_MSG_ID_MISSION_CURRENT:
            self._send_mission_current(now_s, addr)
        elif wanted == _M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            self.send(self._position(0.0), addr, now_s=now_s)
        elif wanted == _M.MAVLINK_MSG_ID_SYS_STATUS:
            self.send(self._sys_status(), addr, now_s=now_s)
        elif wanted == _M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            self.send(self._extended_state(), addr, now_s=now_s)

    def _heartbeat(self) -> mavlink2.MAVLink_message:
        base = MODE_FLAG_CUSTOM_MODE_ENABLED | MODE_FLAG_STABILIZE_ENABLED
        if self.mode == "AUTO":
            base |= MODE_FLAG_AUTO_ENABLED
        if self.flight.armed:
            base |= MODE_FLAG_SAFETY_ARMED
        autopilot = AUTOPILOT_ARDUPILOTMEGA if self.profile == "ardupilot" else AUTOPILOT_PX4
        status = 4 if self.flight.armed else 3  # MAV_STATE_ACTIVE / STANDBY
        return self.packer.heartbeat_encode(MAV_TYPE_QUADROTOR, autopilot, base, self.custom_mode(), status, 3)

    def _extended_state(self) -> mavlink2.MAVLink_message:
        f = self.flight
        landed = (_LANDED_STATE_ON_GROUND if not f.airborne else
                  _LANDED_STATE_LANDING if f.phase == "landing" or getattr(f, "_stage", "") == "descend"
                  else _LANDED_STATE_IN_AIR)
        return self.packer.extended_sys_state_encode(0, landed)

    def _sys_status(self) -> mavlink2.MAVLink_message:
        # gyro, accel, mag, baro, GPS and geofence present and enabled; the geofence is healthy until a breach
        # (ArduPilot's convention: ground stations such as MAVProxy read a clear health bit as "fence breach")
        sensors = 0x01 | 0x02 | 0x04 | 0x08 | 0x20 | _GEOFENCE_BIT | _PREARM_BIT
        health = sensors & ~_GEOFENCE_BIT if self.flight.breaches else sensors
        return self.packer.sys_status_encode(sensors, sensors, health, 100, 12600, -1, 100, 0, 0, 0, 0, 0, 0)

    def position_geodetic(self) -> tuple[float, float, float]:
        return self.frame.to_geodetic(*self.flight.pos)

    def _position(self, sim_time_s: float) -> mavlink2.MAVLink_message:
        lat, lon, alt = self.position_geodetic()
        rel = self.flight.alt_m
        return self.packer.global_position_int_encode(int(sim_time_s * 1000) & 0xFFFFFFFF, int(round(lat * 1e7)),
                                                      int(round(lon * 1e7)), int(round(alt * 1000)),
                                                      int(round(rel * 1000)), 0, 0, 0, 65535)

    def tick(self, now_s: float, sim_time_s: float) -> None:
        """Protocol timers and telemetry (heartbeat 1 Hz real; position/MISSION_CURRENT 1-5 Hz real)."""
        outs = self.server.tick(now_s)
        if outs:
            self._send_outs(outs, now_s)
        if self.server.statustexts:
            self._after_mission_change(now_s)
        if self.settings.silent:
            return
        if now_s >= self._next_hb_s:
            self._next_hb_s = max(self._next_hb_s + 1.0, now_s + 0.5)
            if self._targets(now_s):
                self.broadcast(self._heartbeat(), now_s)
                self.broadcast(self._sys_status(), now_s)
        if self._checking_until_s and now_s >= self._checking_until_s:
            self._checking_until_s = 0.0  # the check is done: PX4 reports the mission's new state at once
            if self._targets(now_s):
                self._send_mission_current(now_s)
        if self.profile == "px4" and now_s >= self._next_pos_s:  # PX4 streams these unasked; ArduPilot does not
            # PX4 SITL, measured on the ground: GLOBAL_POSITION_INT from ~3 s after boot (50 Hz), MISSION_CURRENT
            # 1 Hz; the stub sends positions at 5 Hz, and MISSION_CURRENT with each while flying
            self._next_pos_s = now_s + 0.2
            if self._targets(now_s):
                self.broadcast(self._position(sim_time_s), now_s)
                if self.flight.flying or now_s >= self._next_mc_s:
                    self._next_mc_s = now_s + 1.0
                    self._send_mission_current(now_s)
        if not self.flight.flying:
            self._stream(sim_time_s, now_s)

    def sim_step(self, dt_s: float, now_s: float, sim_time_s: float | None = None) -> None:
        """Advance the flight by dt simulated seconds (ending at sim_time_s); report reached items, landings and
        fence breaches, stream what was asked for."""
        f = self.flight
        if f.phase == "ground":
            return
        if self.settings.drift_mps and f.phase == "mission" and f.alt_m >= FLYAWAY_ALT_M:
            f.pos[0] += self.settings.drift_mps * dt_s  # a flyaway (VehicleSettings.drift_mps): east, whatever its
            events: list[tuple[str, int]] = []  # mission says, until it is told to land or return
        else:
            events = f.step(dt_s)
        for kind, seq in events:
            if kind == "do":
                self._on_do_item(seq, sim_time_s)
            elif kind == "reached":
                self.broadcast(self.packer.mission_item_reached_encode(seq), now_s)
            elif kind == "current":
                self._send_mission_current(now_s)
            elif kind == "landed":
                self.statustext("Landed and disarmed", now_s, severity=6)
                self._send_mission_current(now_s)
            elif kind == "complete":
                self.statustext("Mission complete", now_s, severity=6)
                self._send_mission_current(now_s)
        if f.phase in ("mission", "done", "hover") and f.airborne and self.fence_enabled:
            why = None
            ceiling, polygons = self._fence_limits()
            if ceiling is not None and f.alt_m > ceiling + 0.01:
                why = f"altitude {f.alt_m:.1f} m above ceiling {ceiling:.1f} m"
            elif polygons and not self.fence.empty:
                why = self.fence.violation(f.pos[0], f.pos[1])
            if why is not None:
                f.breaches += 1
                f.return_to_launch(f"fence breach: {why}")
                self.mode = "RTL"
                self.statustext(f"Fence breach: {why}; returning to launch", now_s, severity=2)
        if sim_time_s is not None:
            self._stream(sim_time_s, now_s)

    def _fence_limits(self) -> tuple[float | None, bool]:
        """(altitude ceiling m or None, polygons enforced) of the enabled fence."""
        if self.profile != "ardupilot":
            return self.ceiling_m, True
        kinds = int(self.params.get("FENCE_TYPE") or 0)
        alt = self.params.get("FENCE_ALT_MAX") or 0.0
        return (alt if kinds & FENCE_TYPE_ALT_MAX and alt > 0 else None), bool(kinds & FENCE_TYPE_POLYGON)

    def _on_do_item(self, seq: int, sim_time_s: float | None) -> None:
        """A mission DO item ran: camera commands are logged with where and when (the stub has no camera)."""
        items = self.server.stores[MissionType.MISSION]
        item = next((it for it in items if it.seq == seq), None)
        if item is None or item.command not in CAMERA_COMMANDS:
            return
        lat, lon, alt = self.position_geodetic()
        self.capture_events.append({"seq": seq, "command": item.command, "name": CAMERA_COMMANDS[item.command],
                                    "sim_time_s": None if sim_time_s is None else round(sim_time_s, 3),
                                    "position": {"lat": lat, "lon": lon, "rel_alt_m": round(self.flight.alt_m, 3)}})

    # ------------------------------------------------------------------ report
    def snapshot(self, position: tuple[float, float, float] | None = None) -> dict:
        """JSON-ready state; position (lat, lon, alt_amsl) may be given when the fleet converted it in bulk."""
        f = self.flight
        lat, lon, alt = position if position is not None else self.position_geodetic()
        counters = dict(self.counters)
        counters.update(self.server.counters)
        if self.faults is not None:
            counters.update({f"fault_{k}": v for k, v in self.faults.counters.items()})
        return {
            "index": self.index, "sysid": self.sysid, "profile": self.profile,
            "address": [self.address[0], self.address[1]],
            "home": {"lat": self.settings.home_lat_deg, "lon": self.settings.home_lon_deg,
                     "alt_amsl_m": self.settings.home_alt_amsl_m},
            "silent": self.settings.silent, "altitude_ceiling_m": self.ceiling_m,
            "transfers": [dict(t) for t in self.server.transfers],
            "mission": [it.to_dict() for it in self.server.stores[0]],
            "fence": [it.to_dict() for it in self.server.stores[1]],
            "rally": [it.to_dict() for it in self.server.stores[2]],
            "opaque_ids": {"mission": self.server.opaque[0], "fence": self.server.opaque[1],
                           "rally": self.server.opaque[2]},
            "mission_state": MissionState(self.mission_state()).name, "mission_rejected": self.rejection,
            "mode": self.mode,
            "flight": {"armed": f.armed, "started": f.started, "completed": f.completed, "breaches": f.breaches,
                       "max_alt_m": round(f.max_alt_m, 3), "path_flown_m": round(f.path_m, 3),
                       "reached": list(f.reached), "phase": f.phase, "current_seq": f.current_seq,
                       "rtl_reason": f.rtl_reason, "capture": list(self.capture_events),
                       "fence_enabled": self.fence_enabled,
                       "position": {"lat": lat, "lon": lon, "alt_amsl_m": alt, "rel_alt_m": round(f.alt_m, 3)}},
            "counters": counters,
            "link": self.resends.stats(),
            "statustext": list(self.statustexts),
        }

    def close(self) -> None:
        self.closed = True
        self.sock.close()


def _param_name(raw: object) -> str:
    if isinstance(raw, bytes | bytearray):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0].strip().upper()
