"""A second upload backend: MAVSDK's MissionRaw moves the items (``gcs-planner upload --backend mavsdk``).

Why: our own protocol client and our own stub could agree with each other and both be wrong; running the same
upload through MAVSDK (mavsdk 4.1.0, the native binding, no mavsdk_server) and comparing what the vehicles end up
holding keeps our client honest. The backend does what the native one does, in the same order, with MAVSDK doing
every transfer: connect -> wait for the vehicle's HEARTBEAT -> read AUTOPILOT_VERSION capabilities (fence
support) -> upload fence, rally, mission -> download each back and compare (gcs_planner.protocol.readback).

MAVSDK specifics it hides:

* connection strings: ours are pymavlink's (``udpout:HOST:PORT``, ``udpin:HOST:PORT``), MAVSDK's are URLs
  (``udpout://HOST:PORT``); `mavsdk_url` translates.
* MissionRaw refuses a mission without exactly one item marked current (CURRENT_INVALID): seq 0 is marked.
* MissionRaw sends raw items: the ArduPilot home item at seq 0 comes from mission_for_firmware, as for the native
  backend; downloads return it and strip_vehicle_home removes it.
* MAVSDK folds MAV_MISSION_RESULT codes into its own MissionRawResult (INVALID_PARAM7 comes back as
  INVALID_ARGUMENT, NO_SPACE as TOO_MANY_MISSION_ITEMS, ...): a refusal is reported with MAVSDK's name, prefixed
  ``MAVSDK_``, and the vehicle's STATUSTEXT as the reason.
* MAVSDK logs to stdout from its own threads: its log is routed to the ``mavsdk`` Python logger instead.

One Mavsdk instance per vehicle: a System cannot be traced back to the connection it was seen on, and vehicles
on separate connections may share a system id. MAVSDK's blocking calls run in C with the GIL released, so one
thread per vehicle uploads concurrently.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from types import TracebackType

from gcs_planner.errors import LinkError, ProtocolError
from gcs_planner.mission.encode import VehicleMissions, mission_for_firmware
from gcs_planner.mission.items import Firmware, MissionItem, MissionType, describe
from gcs_planner.protocol.mission_state import MissionVerdict, mission_verdict
from gcs_planner.protocol.readback import compare_readback, strip_vehicle_home
from gcs_planner.service.results import TransferSummary, UploadOptions, VehicleResult, VehicleTarget

_log = logging.getLogger("mavsdk")
_log_lock = threading.Lock()
_log_routed = False

MAV_PROTOCOL_CAPABILITY_MISSION_FENCE = 16384
MAV_PROTOCOL_CAPABILITY_MISSION_RALLY = 32768
AUTOPILOT_VERSION_ID = 148
MAV_CMD_REQUEST_MESSAGE = 512
DEFAULT_CONNECT_TIMEOUT_S = 10.0
DEFAULT_CAPABILITY_TIMEOUT_S = 3.0

# mavsdk.Autopilot (its own enum, not MAV_AUTOPILOT): 1 PX4, 2 ArduPilot.
_MAVSDK_AUTOPILOT_ARDUPILOT = 2

_UPLOAD = {MissionType.MISSION: "upload_mission", MissionType.FENCE: "upload_geofence",
           MissionType.RALLY: "upload_rally_points"}
_DOWNLOAD = {MissionType.MISSION: "download_mission", MissionType.FENCE: "download_geofence",
             MissionType.RALLY: "download_rallypoints"}


class MavsdkTransferError(ProtocolError):
    """A MissionRaw call failed: `result` is MAVSDK's MissionRawResult name (e.g. 'TIMEOUT', 'ERROR')."""

    def __init__(self, operation: str, result: str) -> None:
        super().__init__(f"MAVSDK {operation} failed: {result}")
        self.operation = operation
        self.result = result


def _route_mavsdk_log() -> None:
    """Send MAVSDK's own log (printed from its C++ threads) to the 'mavsdk' logger, once per process."""
    global _log_routed
    with _log_lock:
        if _log_routed:
            return
        from mavsdk import LogLevel, log_subscribe

        levels = {LogLevel.DEBUG: logging.DEBUG, LogLevel.INFO: logging.INFO, LogLevel.WARN: logging.WARNING,
                  LogLevel.ERROR: logging.ERROR}

        def on_log(level: object, message: str, file: str | None, line: int) -> bool:
            _log.log(levels.get(level, logging.INFO), "%s (%s:%s)", message, file, line)  # type: ignore[arg-type]
            return True  # handled: MAVSDK prints nothing itself

        log_subscribe(on_log)
        _log_routed = True


def mavsdk_url(connection: str) -> str:
    """pymavlink-style 'udpout:HOST:PORT' / 'udpin:HOST:PORT' / 'udp:HOST:PORT' (= udpin), or a MAVSDK URL
    already -> MAVSDK URL.

    Raises LinkError for anything else (serial, tcp and the rest are not offered by this backend)."""
    text = connection.strip()
    if "://" in text:
        scheme, _, rest = text.partition("://")
    else:
        scheme, _, rest = text.partition(":")
    scheme = scheme.lower()
    if scheme == "udp":  # as the native link: udp:HOST:PORT listens
        scheme = "udpin"
    host, _, port = rest.rpartition(":")
    if scheme not in ("udpin", "udpout") or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise LinkError(f"connection {connection!r}: the mavsdk backend takes udpin:HOST:PORT or udpout:HOST:PORT")
    return f"{scheme}://{host}:{int(port)}"


def to_mavsdk_item(item: MissionItem) -> object:
    """Our MissionItem -> mavsdk.plugins.mission_raw.MissionItem (the same MISSION_ITEM_INT fields)."""
    from mavsdk.plugins.mission_raw import MissionItem as RawItem

    return RawItem(seq=item.seq, frame=int(item.frame), command=int(item.command), current=int(item.current),
                   autocontinue=int(item.autocontinue), param1=float(item.param1), param2=float(item.param2),
                   param3=float(item.param3), param4=float(item.param4), x=int(item.x), y=int(item.y),
                   z=float(item.z), mission_type=int(item.mission_type))


def from_mavsdk_item(raw: object) -> MissionItem:
    """mavsdk.plugins.mission_raw(_server).MissionItem -> our frozen MissionItem."""
    r = raw
    return MissionItem(seq=int(r.seq), frame=int(r.frame), command=int(r.command),  # type: ignore[attr-defined]
                       param1=float(r.param1), param2=float(r.param2), param3=float(r.param3),  # type: ignore
                       param4=float(r.param4), x=int(r.x), y=int(r.y), z=float(r.z),  # type: ignore[attr-defined]
                       autocontinue=int(r.autocontinue), current=int(r.current),  # type: ignore[attr-defined]
                       mission_type=int(r.mission_type))  # type: ignore[attr-defined]


def mark_current(items: Sequence[MissionItem]) -> tuple[MissionItem, ...]:
    """Items with exactly seq 0 marked current (MissionRaw's upload_mission insists on exactly one)."""
    return tuple(replace(it, current=int(k == 0)) for k, it in enumerate(items))


class MessageLog:
    """Messages a vehicle sent, by name, as (monotonic time s, fields dict); filled from MAVSDK's threads."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._messages: list[tuple[float, str, dict]] = []

    def on_message(self, message: object, _user_data: object = None) -> None:
        try:
            fields = json.loads(message.fields_json)  # type: ignore[attr-defined]
        except (ValueError, TypeError):
            return
        with self._lock:
            self._messages.append((time.monotonic(), str(message.message_name), fields))  # type: ignore

    def since(self, t0_s: float, name: str) -> list[dict]:
        with self._lock:
            return [f for t, n, f in self._messages if t >= t0_s and n == name]

    def texts_since(self, t0_s: float) -> tuple[str, ...]:
        """STATUSTEXTs received since `t0_s`, long ones reassembled (MAVLink 2 sends them in 50-character
        chunks sharing a non-zero `id`, numbered by `chunk_seq`)."""
        order: list[int | str] = []  # a chunk group's id, or a one-part text, in order of first arrival
        chunks: dict[int, list[tuple[int, str]]] = {}
        for f in self.since(t0_s, "STATUSTEXT"):
            text = str(f.get("text", "")).rstrip("\x00")
            text_id = int(f.get("id", 0) or 0)
            if text_id == 0:
                order.append(text)
            else:
                if text_id not in chunks:
                    chunks[text_id] = []
                    order.append(text_id)
                chunks[text_id].append((int(f.get("chunk_seq", 0) or 0), text))
        return tuple(x if isinstance(x, str) else "".join(s for _, s in sorted(chunks[x])) for x in order)


@dataclass(frozen=True)
class VehicleInfo:
    """What MAVSDK saw of a vehicle: system id, firmware profile, protocol capability bits (None: not told)."""

    sysid: int
    firmware: str
    capabilities: int | None

    @property
    def fence_supported(self) -> bool:
        return self.capabilities is not None and bool(self.capabilities & MAV_PROTOCOL_CAPABILITY_MISSION_FENCE)

    @property
    def rally_supported(self) -> bool:
        return self.capabilities is not None and bool(self.capabilities & MAV_PROTOCOL_CAPABILITY_MISSION_RALLY)


class MavsdkSession:
    """One vehicle through its own MAVSDK ground-station instance (a context manager; closing frees it all).

    Raises LinkError when the connection cannot be opened or no autopilot heartbeat arrives in time."""

    def __init__(self, connection: str, *, connect_timeout_s: float = DEFAULT_CONNECT_TIMEOUT_S,
                 gcs_sysid: int | None = None, gcs_compid: int | None = None,
                 capability_timeout_s: float = DEFAULT_CAPABILITY_TIMEOUT_S) -> None:
        self.connection = connection
        self._url = mavsdk_url(connection)
        self._connect_timeout_s = connect_timeout_s
        self._gcs_sysid = gcs_sysid
        self._gcs_compid = gcs_compid
        self._mavsdk: object | None = None
        self._system: object | None = None
        self._mission_raw: object | None = None
        self._direct: object | None = None
        self._watch_handles: list[object] = []
        self._capability_timeout_s = capability_timeout_s
        self.info: VehicleInfo | None = None

    def __enter__(self) -> MavsdkSession:
        if self._mavsdk is None:
            self.open()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def open(self, sysid: int | None = None) -> VehicleInfo:
        """Connect, wait for the autopilot's heartbeat (of system `sysid`, if given), read its capabilities.

        Raises LinkError when nothing (or only other systems) answers within the connect timeout."""
        _route_mavsdk_log()
        from mavsdk import ComponentType, Configuration, ConnectionResult, Mavsdk
        from mavsdk.plugins.mavlink_direct import MavlinkDirect
        from mavsdk.plugins.mission_raw import MissionRaw

        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        if self._gcs_sysid is not None:
            config.system_id = self._gcs_sysid
        if self._gcs_compid is not None:
            config.component_id = self._gcs_compid
        self._mavsdk = Mavsdk(config)
        config.destroy()
        result = self._mavsdk.add_any_connection(self._url)  # type: ignore[attr-defined]
        if result != ConnectionResult.SUCCESS:
            self.close()
            raise LinkError(f"MAVSDK could not open {self._url}: {ConnectionResult(result).name}")
        system = self._wait_system(sysid)
        self._system = system
        self._mission_raw = MissionRaw(system)
        self._direct = MavlinkDirect(system)
        firmware = (Firmware.ARDUPILOT if int(system.autopilot_type()) == _MAVSDK_AUTOPILOT_ARDUPILOT
                    else Firmware.PX4)
        self.info = VehicleInfo(sysid=int(system.get_system_id()), firmware=firmware,
                                capabilities=self._read_capabilities(self._capability_timeout_s))
        return self.info

    def _wait_system(self, sysid: int | None) -> object:
        deadline = time.monotonic() + self._connect_timeout_s
        seen: set[int] = set()
        while True:
            for system in self._mavsdk.get_systems():  # type: ignore[attr-defined]
                if system.has_autopilot() and system.is_connected():
                    sid = int(system.get_system_id())
                    if sysid is None or sid == sysid:
                        return system
                    seen.add(sid)
                system.destroy()
            if time.monotonic() >= deadline:
                self.close()
                heard = f" (heard only system {', '.join(map(str, sorted(seen)))})" if seen else ""
                want = f"system {sysid}" if sysid is not None else "an autopilot"
                raise LinkError(f"no heartbeat from {want} on {self.connection} within "
                                f"{self._connect_timeout_s:g} s{heard}: is the vehicle up, and the address right?")
            time.sleep(0.05)

    def watch(self, *message_names: str) -> MessageLog:
        """Start collecting the vehicle's messages of these names (e.g. MISSION_CURRENT, STATUSTEXT)."""
        log = MessageLog()
        for name in message_names:
            self._watch_handles.append(self._direct.subscribe_message(name, log.on_message))  # type: ignore
        return log

    def close(self) -> None:
        """Release the plugin, the system and the MAVSDK instance (its threads and sockets). Idempotent."""
        for handle in self._watch_handles:
            self._direct.unsubscribe_message(handle)  # type: ignore[attr-defined]
        self._watch_handles.clear()
        for obj in (self._direct, self._mission_raw, self._system, self._mavsdk):
            if obj is not None:
                obj.destroy()  # type: ignore[attr-defined]
        self._direct = self._mission_raw = self._system = self._mavsdk = None

    def _read_capabilities(self, timeout_s: float) -> int | None:
        """AUTOPILOT_VERSION.capabilities, asked with MAV_CMD_REQUEST_MESSAGE through MavlinkDirect; None if the
        vehicle does not answer within `timeout_s`."""
        from mavsdk.plugins.mavlink_direct import MavlinkMessage

        direct = self._direct
        got = threading.Event()
        caps: list[int] = []

        def on_message(message: object, _user_data: object) -> None:
            try:
                caps.append(int(json.loads(message.fields_json)["capabilities"]))  # type: ignore[attr-defined]
                got.set()
            except (ValueError, KeyError, TypeError):
                pass

        handle = direct.subscribe_message("AUTOPILOT_VERSION", on_message)
        try:
            sysid = int(self._system.get_system_id())  # type: ignore[attr-defined]
            request = MavlinkMessage(message_name="COMMAND_LONG", system_id=0, component_id=0,
                                     target_system_id=sysid, target_component_id=1, fields_json=json.dumps({
                                         "target_system": sysid, "target_component": 1,
                                         "command": MAV_CMD_REQUEST_MESSAGE, "confirmation": 0,
                                         "param1": AUTOPILOT_VERSION_ID, "param2": 0, "param3": 0, "param4": 0,
                                         "param5": 0, "param6": 0, "param7": 0}))
            deadline = time.monotonic() + timeout_s
            while not got.is_set() and time.monotonic() < deadline:
                direct.send_message(request)
                got.wait(min(0.5, max(0.0, deadline - time.monotonic())))
        finally:
            direct.unsubscribe_message(handle)
        return caps[0] if caps else None

    def upload(self, items: Sequence[MissionItem], mission_type: int) -> None:
        """Upload `items` (as sent on the wire: with ArduPilot's home for a mission) as `mission_type`.

        Raises MavsdkTransferError with MAVSDK's result name when the vehicle refuses or times out."""
        from mavsdk.plugins.mission_raw import MissionRawError

        raw = [to_mavsdk_item(it) for it in (mark_current(items) if mission_type == MissionType.MISSION
                                             else items)]
        try:
            getattr(self._mission_raw, _UPLOAD[MissionType(mission_type)])(raw)
        except MissionRawError as exc:
            raise MavsdkTransferError(_UPLOAD[MissionType(mission_type)], exc.result.name) from exc

    def download(self, mission_type: int) -> tuple[MissionItem, ...]:
        """The vehicle's items of `mission_type`, as it gives them (ArduPilot: home at mission seq 0)."""
        from mavsdk.plugins.mission_raw import MissionRawError

        try:
            raw = getattr(self._mission_raw, _DOWNLOAD[MissionType(mission_type)])()
        except MissionRawError as exc:
            if exc.result.name == "NO_MISSION_AVAILABLE":
                return ()
            raise MavsdkTransferError(_DOWNLOAD[MissionType(mission_type)], exc.result.name) from exc
        return drop_repeated_items(tuple(from_mavsdk_item(r) for r in raw))


def drop_repeated_items(items: Sequence[MissionItem]) -> tuple[MissionItem, ...]:
    """Items with exact repeats of an earlier seq removed. mavsdk 4.1.0's download keeps an item the link
    duplicated (seen with the stub's --duplicate/--reorder faults: seq 0, 1, 0, 1, 2, ...); a repeat that differs
    from the first copy is kept, so the read-back comparison still refuses it."""
    first: dict[int, MissionItem] = {}
    out: list[MissionItem] = []
    for it in items:
        seen = first.get(it.seq)
        if seen is not None and seen == it:
            continue
        first.setdefault(it.seq, it)
        out.append(it)
    return tuple(out)


_TYPE_NAME = {MissionType.MISSION: "MISSION", MissionType.FENCE: "FENCE", MissionType.RALLY: "RALLY"}


class MavsdkBackend:
    """The upload backend behind ``--backend mavsdk``: `upload(vehicle, missions) -> VehicleResult`, like the
    native one. Timeouts and retries of each transfer are MAVSDK's own (options.timeout_s / retries do not reach
    it); the NO_SPACE wait after boot, the heartbeat, capability and feasibility waits are taken from options."""

    name = "mavsdk"

    def __init__(self, targets: Sequence[VehicleTarget] = (), options: UploadOptions | None = None) -> None:
        self.options = options or UploadOptions()
        self._targets = tuple(targets)  # unused: every upload opens (and closes) its own MAVSDK instance

    def close(self) -> None:
        """Nothing stays open between uploads (each vehicle's MAVSDK instance is closed when its upload ends)."""

    def upload(self, vehicle: VehicleTarget, missions: VehicleMissions) -> VehicleResult:
        """Fence, rally, mission (fence and rally skipped with options.mission_only), each read back.
        Never raises for a vehicle's failure: the result says what failed (result, mission_type, seq, reason)."""
        t0 = time.monotonic()
        opts = self.options
        transfers: list[TransferSummary] = []
        base = dict(vehicle_id=vehicle.vehicle_id, connection=vehicle.connection)

        def failed(result: str, reason: str, *, sysid: int | None = vehicle.sysid, firmware: str | None = None,
                   mission_type: int | None = None, seq: int | None = None, item: str = "",
                   statustext: tuple[str, ...] = ()) -> VehicleResult:
            return VehicleResult(**base, sysid=sysid, accepted=False, result=result, firmware=firmware,
                                 mission_type=None if mission_type is None else _TYPE_NAME[MissionType(mission_type)],
                                 seq=seq, item=item, reason=reason, statustext=statustext,
                                 transfers=tuple(transfers), elapsed_s=time.monotonic() - t0)

        try:
            session = MavsdkSession(vehicle.connection, connect_timeout_s=opts.heartbeat_timeout_s,
                                    gcs_sysid=opts.gcs_sysid, gcs_compid=opts.gcs_compid,
                                    capability_timeout_s=opts.capability_timeout_s)
        except LinkError as exc:
            return failed("BAD_CONNECTION", str(exc))
        try:
            info = session.open(vehicle.sysid)
        except LinkError as exc:
            return failed("TIMEOUT", str(exc))
        with session:
            fw = info.firmware
            if not opts.mission_only and not info.fence_supported:
                why = ("does not advertise MISSION_FENCE in AUTOPILOT_VERSION" if info.capabilities is not None
                       else f"sent no AUTOPILOT_VERSION within {opts.capability_timeout_s:g} s")
                return failed("NO_FENCE_SUPPORT", f"vehicle {why}; refusing to fly it without a fence "
                              "(use --mission-only for a vehicle that cannot take one)", sysid=info.sysid,
                              firmware=fw, mission_type=MissionType.FENCE)
            lists: list[tuple[int, tuple[MissionItem, ...]]] = []
            if not opts.mission_only:
                lists.append((MissionType.FENCE, missions.fence))
                if info.rally_supported:  # as the native backend: rally only where advertised
                    lists.append((MissionType.RALLY, missions.rally))
            lists.append((MissionType.MISSION, mission_for_firmware(missions, fw, vehicle.home)))
            watch = session.watch("MISSION_CURRENT", "STATUSTEXT")
            sent_total = 0
            for mission_type, items in lists:
                if mission_type != MissionType.MISSION and not items:
                    continue
                started = time.monotonic()
                try:
                    self._upload_waiting_no_space(session, items, mission_type, t0)
                except MavsdkTransferError as exc:
                    transfers.append(TransferSummary(_TYPE_NAME[mission_type], "upload", len(items),
                                                     f"MAVSDK_{exc.result}", time.monotonic() - started))
                    texts = self._wait_texts(watch, started)
                    return failed(f"MAVSDK_{exc.result}", f"{_TYPE_NAME[mission_type].lower()} upload failed: "
                                  f"MAVSDK {exc.operation} returned {exc.result}" +
                                  (f" ({texts[-1]})" if texts else ""), sysid=info.sysid, firmware=fw,
                                  mission_type=mission_type, statustext=texts)
                acked = time.monotonic()
                transfers.append(TransferSummary(_TYPE_NAME[mission_type], "upload", len(items), "ACCEPTED",
                                                 acked - started))
                sent_total += len(items)
                if opts.readback:
                    try:
                        got = session.download(mission_type)
                    except MavsdkTransferError as exc:
                        transfers.append(TransferSummary(_TYPE_NAME[mission_type], "download", 0,
                                                         f"MAVSDK_{exc.result}", time.monotonic() - acked))
                        return failed(f"MAVSDK_{exc.result}", f"read-back of the {_TYPE_NAME[mission_type].lower()}"
                                      f" failed: MAVSDK {exc.operation} returned {exc.result}", sysid=info.sysid,
                                      firmware=fw, mission_type=mission_type)
                    transfers.append(TransferSummary(_TYPE_NAME[mission_type], "download", len(got), "ACCEPTED",
                                                     time.monotonic() - acked))
                    sent_body = strip_vehicle_home(items, fw, mission_type)
                    mismatch = compare_readback(sent_body, strip_vehicle_home(got, fw, mission_type), fw)
                    if mismatch is not None:
                        home_offset = 1 if fw == Firmware.ARDUPILOT and mission_type == MissionType.MISSION else 0
                        seq = None if mismatch.seq is None else mismatch.seq + home_offset
                        item = describe(items[seq]) if seq is not None and seq < len(items) else ""
                        return failed("READBACK_MISMATCH", mismatch.reason, sysid=info.sysid, firmware=fw,
                                      mission_type=mission_type, seq=seq, item=item)
                if mission_type == MissionType.MISSION and fw != Firmware.ARDUPILOT:
                    rejected = self._feasibility_rejection(watch, started, acked, len(items))
                    if rejected is not None:
                        return failed("FEASIBILITY", rejected[0], sysid=info.sysid, firmware=fw,
                                      mission_type=mission_type, statustext=rejected[1])
        return VehicleResult(**base, sysid=info.sysid, accepted=True, result="ACCEPTED", firmware=fw,
                             transfers=tuple(transfers), items_sent=sent_total, elapsed_s=time.monotonic() - t0)

    def _upload_waiting_no_space(self, session: MavsdkSession, items: Sequence[MissionItem], mission_type: int,
                                 t0_s: float) -> None:
        """ArduPilot answers NO_SPACE (MAVSDK: TOO_MANY_MISSION_ITEMS) for ~3 s after boot: retry within
        options.no_space_wait_s of the start of this vehicle's upload."""
        while True:
            try:
                session.upload(items, mission_type)
                return
            except MavsdkTransferError as exc:
                if exc.result != "TOO_MANY_MISSION_ITEMS" or time.monotonic() - t0_s > self.options.no_space_wait_s:
                    raise
                time.sleep(0.25)

    @staticmethod
    def _wait_texts(watch: MessageLog, t0_s: float, wait_s: float = 0.3) -> tuple[str, ...]:
        """The vehicle usually explains a refusal in a STATUSTEXT, which may trail the ACK: wait briefly."""
        deadline = time.monotonic() + wait_s
        while not watch.texts_since(t0_s) and time.monotonic() < deadline:
            time.sleep(0.02)
        time.sleep(0.1)  # the rest of a chunked STATUSTEXT
        return watch.texts_since(t0_s)

    def _feasibility_rejection(self, watch: MessageLog, started_s: float, acked_s: float,
                               count: int) -> tuple[str, tuple[str, ...]] | None:
        """A PX4-like vehicle drops a mission that fails its feasibility check after the ACK: a STATUSTEXT
        'Mission rejected: ...' since the upload started (it can beat MAVSDK's return to us), or MISSION_CURRENT
        reports (protocol.mission_state) of the `count`-item mission dropped, or still not valid at the end of
        options.feasibility_wait_s after the ACK; a report showing it valid ends the wait early. Returns (reason,
        statustexts) when refused."""
        deadline = acked_s + self.options.feasibility_wait_s
        while True:
            reports = [(int(f.get("mission_state", 0)), 0, int(f.get("total", -1)))
                       for f in watch.since(started_s, "MISSION_CURRENT")]
            verdict = mission_verdict(reports, count)  # by item count: MAVSDK does not give the ACK's opaque id
            said_rejected = any("mission rejected" in x.lower() for x in watch.texts_since(started_s))
            over = time.monotonic() >= deadline
            if said_rejected or verdict is MissionVerdict.DROPPED or (over and verdict is MissionVerdict.NOT_VALID):
                texts = self._wait_texts(watch, started_s)
                said = [t for t in texts if "reject" in t.lower()] or list(texts)
                reason = said[-1] if said else (
                    "vehicle dropped the mission after accepting it (NO_MISSION)" if verdict is MissionVerdict.DROPPED
                    else f"the vehicle reports the mission not valid (NO_MISSION) "
                         f"{self.options.feasibility_wait_s:g} s after accepting it")
                return reason, texts
            if over or verdict is MissionVerdict.VALID:
                return None
            time.sleep(0.05)
