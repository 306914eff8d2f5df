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
* MAVSDK folds MAV_MISSION_RESULT codes into its own MissionRawResult (INVALID_PARAM7 and NO_SPACE both come back
  as ERROR / TOO_MANY_MISSION_ITEMS, ...): a refusal is reported with MAVSDK's name, prefixed ``MAVSDK_``.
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

from gcs_planner.errors import LinkError
from gcs_planner.mission.items import Firmware, MissionItem, MissionType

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


class MavsdkTransferError(Exception):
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
    """pymavlink-style 'udpout:HOST:PORT' / 'udpin:HOST:PORT' (or a MAVSDK URL already) -> MAVSDK URL.

    Raises LinkError for anything else (serial, tcp and the rest are not offered by this backend)."""
    text = connection.strip()
    if "://" in text:
        scheme, _, rest = text.partition("://")
    else:
        scheme, _, rest = text.partition(":")
    scheme = scheme.lower()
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


@dataclass(frozen=True)
class VehicleInfo:
    """What MAVSDK saw of a vehicle: system id, firmware profile, protocol capability bits (None: not told)."""

    sysid: int
    firmware: str
    capabilities: int | None

    @property
    def fence_supported(self) -> bool:
        return self.capabilities is not None and bool(self.capabilities & MAV_PROTOCOL_CAPABILITY_MISSION_FENCE)


class MavsdkSession:
    """One vehicle through its own MAVSDK ground-station instance (a context manager; closing frees it all).

    Raises LinkError when the connection cannot be opened or no autopilot heartbeat arrives in time."""

    def __init__(self, connection: str, *, connect_timeout_s: float = DEFAULT_CONNECT_TIMEOUT_S,
                 gcs_sysid: int | None = None, gcs_compid: int | None = None) -> None:
        self.connection = connection
        self._url = mavsdk_url(connection)
        self._connect_timeout_s = connect_timeout_s
        self._gcs_sysid = gcs_sysid
        self._gcs_compid = gcs_compid
        self._mavsdk: object | None = None
        self._system: object | None = None
        self._mission_raw: object | None = None
        self.info: VehicleInfo | None = None

    def __enter__(self) -> MavsdkSession:
        self.open()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def open(self) -> VehicleInfo:
        """Connect, wait for the autopilot's heartbeat, read its capabilities. Returns what was learned."""
        _route_mavsdk_log()
        from mavsdk import ComponentType, Configuration, ConnectionResult, Mavsdk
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
        system = self._mavsdk.first_autopilot(self._connect_timeout_s)  # type: ignore[attr-defined]
        if system is None:
            self.close()
            raise LinkError(f"no autopilot heartbeat on {self.connection} within {self._connect_timeout_s:g} s "
                            "(is the vehicle up, and the address right?)")
        self._system = system
        self._mission_raw = MissionRaw(system)
        firmware = (Firmware.ARDUPILOT if int(system.autopilot_type()) == _MAVSDK_AUTOPILOT_ARDUPILOT
                    else Firmware.PX4)
        self.info = VehicleInfo(sysid=int(system.get_system_id()), firmware=firmware,
                                capabilities=self._read_capabilities(DEFAULT_CAPABILITY_TIMEOUT_S))
        return self.info

    def close(self) -> None:
        """Release the plugin, the system and the MAVSDK instance (its threads and sockets). Idempotent."""
        for obj in (self._mission_raw, self._system, self._mavsdk):
            if obj is not None:
                obj.destroy()  # type: ignore[attr-defined]
        self._mission_raw = self._system = self._mavsdk = None

    def _read_capabilities(self, timeout_s: float) -> int | None:
        """AUTOPILOT_VERSION.capabilities, asked with MAV_CMD_REQUEST_MESSAGE through MavlinkDirect; None if the
        vehicle does not answer within `timeout_s`."""
        from mavsdk.plugins.mavlink_direct import MavlinkDirect, MavlinkMessage

        direct = MavlinkDirect(self._system)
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
            direct.destroy()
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
        return tuple(from_mavsdk_item(r) for r in raw)
