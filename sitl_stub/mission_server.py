"""Vehicle side of the MAVLink mission protocol for MISSION, FENCE and RALLY, one per vehicle (no sockets).

`handle(msg, addr, now_s)` and `tick(now_s)` return what to send: (message, extension bytes, address). Timeouts
and retries are plain state driven by `now_s` (real seconds, monotonic), so every branch is testable.

Profiles:
- ardupilot: seq 0 is home (the uploaded seq 0 is replaced by the vehicle's home), items stored and read back the
  way ArduCopter stores them (validation.ardupilot_stored: frames, centimetre altitudes, whole-second holds, the
  params each command keeps), items requested with legacy
  MISSION_REQUEST, NO_SPACE for `no_space_s` after boot, per-item validation, mission and rally uploads are not
  atomic (the stored list is truncated at MISSION_COUNT and overwritten item by item), the fence is validated at
  the end and stored only if valid, mission messages with target_system 0 are processed (ArduPilot's routing treats
  them as broadcast), re-request after 1 s, OPERATION_CANCELLED after 8 s of silence.
- px4: MISSION_REQUEST_INT, atomic (the new list replaces the old one only on success), wrong seq silently
  ignored, opaque_id = CRC32 of the items in ACK/COUNT/MISSION_CURRENT, re-request after 0.25 s, silent abort after
  4.7 s (both measured on PX4 SITL, ../shared/px4/README.md), mission messages must name this system
  (target_system 0 is ignored, like PX4's CHECK_SYSID_COMPID_MISSION).
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import dataclass, field

from sitl_stub.proto import (
    Addr,
    Item,
    MissionType,
    Result,
    item_from_msg,
    items_crc32,
    mavlink2,
    result_name,
)
from sitl_stub.validation import ardupilot_stored, check_item, validate_fence

Out = tuple[mavlink2.MAVLink_message, bytes, Addr]
_M = mavlink2
MAX_TRANSFERS_KEPT = 200


@dataclass(frozen=True)
class Timing:
    """Vehicle-side protocol timing (real seconds)."""

    retry_s: float
    abort_s: float
    max_retries: int
    cancel_on_abort: bool  # ardupilot sends OPERATION_CANCELLED; px4 gives up silently


TIMING = {"ardupilot": Timing(retry_s=1.0, abort_s=8.0, max_retries=8, cancel_on_abort=True),
          "px4": Timing(retry_s=0.25, abort_s=4.7, max_retries=20, cancel_on_abort=False)}


@dataclass
class _Upload:
    mission_type: int
    count: int
    partner: tuple[int, int]
    addr: Addr
    started_s: float
    last_rx_s: float
    last_request_s: float
    expected: int = 0
    retries: int = 0
    items: list[Item] = field(default_factory=list)
    record: dict = field(default_factory=dict)


@dataclass
class _Done:
    """The last finished upload of a type: its final item re-sent means our ACK was lost; we ACK again."""

    partner: tuple[int, int]
    count: int
    result: int
    opaque_id: int


class MissionServer:
    """Stored mission/fence/rally of one vehicle and the transfers that change them."""

    def __init__(self, profile: str, sysid: int, home: tuple[float, float, float], max_items: int,
                 boot_s: float, no_space_s: float, ceiling_m: Callable[[], float | None],
                 fence_supported: bool = True) -> None:
        self.profile = profile
        self.sysid = sysid
        self.home = home
        self.max_items = max_items
        self.no_space_until_s = boot_s + (no_space_s if profile == "ardupilot" else 0.0)
        self._ceiling_m = ceiling_m
        self.fence_supported = fence_supported
        self.timing = TIMING[profile]
        self.codec = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.stores: dict[int, list[Item]] = {0: [], 1: [], 2: []}
        if profile == "ardupilot":
            self.stores[0] = [self.home_item()]
        self.opaque: dict[int, int] = {0: 0, 1: 0, 2: 0}
        self.uploads: dict[int, _Upload] = {}
        self.done: dict[int, _Done] = {}
        self.transfers: list[dict] = []
        self.changed: set[int] = set()  # mission types whose stored list changed (the vehicle clears it)
        self.statustexts: list[str] = []  # refusals to announce (the vehicle sends and clears them)
        self.counters: dict[str, int] = {"ignored_not_partner": 0, "ignored_unexpected": 0,
                                         "ignored_wrong_seq": 0, "rerequests": 0, "ignored_broadcast": 0,
                                         "items_while_idle": 0, "denied_while_receiving": 0}

    # ---------------------------------------------------------------- helpers
    def home_item(self) -> Item:
        lat, lon, alt = self.home
        return Item(seq=0, frame=0, command=16, current=0, autocontinue=1, param1=0.0, param2=0.0, param3=0.0,
                    param4=0.0, x=int(round(lat * 1e7)), y=int(round(lon * 1e7)), z=float(alt), mission_type=0)

    def mission_items(self) -> list[Item]:
        """Real mission items (without ArduPilot's home at seq 0)."""
        items = self.stores[0]
        return items[1:] if self.profile == "ardupilot" else list(items)

    def _record(self, mission_type: int, direction: str, count: int, partner: tuple[int, int]) -> dict:
        rec = {"mission_type": int(mission_type), "mission_type_name": _type_name(mission_type),
               "direction": direction, "count": int(count), "result": "PENDING", "reason": "",
               "gcs": [partner[0], partner[1]], "opaque_id": 0}
        self.transfers.append(rec)
        if len(self.transfers) > MAX_TRANSFERS_KEPT:
            del self.transfers[: len(self.transfers) - MAX_TRANSFERS_KEPT]
        return rec

    def _ack(self, addr: Addr, partner: tuple[int, int], mission_type: int, result: int,
             opaque_id: int = 0) -> Out:
        msg = self.codec.mission_ack_encode(partner[0], partner[1], int(result), int(mission_type))
        ext = struct.pack("<I", opaque_id) if self.profile == "px4" else b""
        return msg, ext, addr

    def _refuse(self, addr: Addr, partner: tuple[int, int], mission_type: int, result: Result, reason: str,
                count: int = 0, direction: str = "upload") -> list[Out]:
        rec = self._record(mission_type, direction, count, partner)
        rec["result"], rec["reason"] = result.name, reason
        self.statustexts.append(reason)
        return [self._ack(addr, partner, mission_type, result)]

    def _request(self, up: _Upload) -> Out:
        if self.profile == "ardupilot":
            msg = self.codec.mission_request_encode(up.partner[0], up.partner[1], up.expected, up.mission_type)
        else:
            msg = self.codec.mission_request_int_encode(up.partner[0], up.partner[1], up.expected, up.mission_type)
        return msg, b"", up.addr

    def count_ext(self, mission_type: int) -> bytes:
        return struct.pack("<I", self.opaque[mission_type]) if self.profile == "px4" else b""

    # ---------------------------------------------------------------- entry points
    def handle(self, msg: mavlink2.MAVLink_message, addr: Addr, now_s: float) -> list[Out]:
        """One received mission-protocol message (already addressed to this system) -> replies."""
        mid = msg.get_msgId()
        partner = (msg.get_srcSystem(), msg.get_srcComponent())
        if self.profile == "px4" and getattr(msg, "target_system", self.sysid) == 0:
            self.counters["ignored_broadcast"] += 1
            return []
        mission_type = int(getattr(msg, "mission_type", 0))
        if mid == _M.MAVLINK_MSG_ID_MISSION_COUNT:
            return self._on_count(msg, mission_type, partner, addr, now_s)
        if mid in (_M.MAVLINK_MSG_ID_MISSION_ITEM_INT, _M.MAVLINK_MSG_ID_MISSION_ITEM):
            return self._on_item(msg, mission_type, partner, addr, now_s)
        if mid == _M.MAVLINK_MSG_ID_MISSION_REQUEST_LIST:
            return self._on_request_list(mission_type, partner, addr)
        if mid in (_M.MAVLINK_MSG_ID_MISSION_REQUEST_INT, _M.MAVLINK_MSG_ID_MISSION_REQUEST):
            return self._on_request(int(msg.seq), mission_type, partner, addr)
        if mid == _M.MAVLINK_MSG_ID_MISSION_ACK:
            return self._on_gcs_ack(int(msg.type), mission_type, partner)
        if mid == _M.MAVLINK_MSG_ID_MISSION_CLEAR_ALL:
            return self._on_clear(mission_type, partner, addr)
        return []

    def tick(self, now_s: float) -> list[Out]:
        """Re-request the expected item after the retry interval; abort silent uploads."""
        out: list[Out] = []
        for mission_type, up in list(self.uploads.items()):
            if now_s - up.last_rx_s >= self.timing.abort_s or up.retries > self.timing.max_retries:
                reason = (f"{_type_name(mission_type).lower()} upload timed out waiting for item "
                          f"{up.expected} of {up.count}")
                up.record["result"] = "OPERATION_CANCELLED" if self.timing.cancel_on_abort else "TIMEOUT"
                up.record["reason"] = reason
                del self.uploads[mission_type]
                self.statustexts.append(reason)
                if self.timing.cancel_on_abort:
                    out.append(self._ack(up.addr, up.partner, mission_type, Result.OPERATION_CANCELLED))
                continue
            if now_s - up.last_request_s >= self.timing.retry_s:
                up.last_request_s = now_s
                up.retries += 1
                self.counters["rerequests"] += 1
                out.append(self._request(up))
        return out

    def busy_with(self) -> tuple[int, int] | None:
        """The GCS an upload is in progress with, if any."""
        for up in self.uploads.values():
            return up.partner
        return None

    # ---------------------------------------------------------------- upload
    def _on_count(self, msg: mavlink2.MAVLink_message, mission_type: int, partner: tuple[int, int], addr: Addr,
                  now_s: float) -> list[Out]:
        count = int(msg.count)
        if mission_type not in (0, 1, 2):
            return self._refuse(addr, partner, mission_type, Result.UNSUPPORTED,
                                f"mission type {mission_type} not supported", count)
        busy = self.busy_with()
        if busy is not None and busy != partner:
            return self._refuse(addr, partner, mission_type, Result.DENIED,
                                f"upload denied: another ground station ({busy[0]}/{busy[1]}) is uploading", count)
        current = self.uploads.get(mission_type)
        if current is not None and current.count == count and current.expected == 0:
            current.last_rx_s = current.last_request_s = now_s  # our first request was lost: ask again
            return [self._request(current)]
        if current is not None:
            current.record["result"], current.record["reason"] = "OPERATION_CANCELLED", "restarted by a new COUNT"
            del self.uploads[mission_type]
        if mission_type == MissionType.FENCE and not self.fence_supported:
            return self._refuse(addr, partner, mission_type, Result.UNSUPPORTED, "fence not supported", count)
        if now_s < self.no_space_until_s:
            return self._refuse(addr, partner, mission_type, Result.NO_SPACE,
                                "Only 0 items are supported (mission storage not ready after boot)", count)
        if count > self.max_items:
            return self._refuse(addr, partner, mission_type, Result.NO_SPACE,
                                f"Only {self.max_items} items are supported, {count} offered", count)
        rec = self._record(mission_type, "upload", count, partner)
        if count == 0:
            self._store(mission_type, [])
            rec["result"] = "ACCEPTED"
            self.done[mission_type] = _Done(partner, 0, Result.ACCEPTED, self.opaque[mission_type])
            return [self._ack(addr, partner, mission_type, Result.ACCEPTED, self.opaque[mission_type])]
        if self.profile == "ardupilot" and mission_type != MissionType.FENCE:
            # Not atomic: ArduPilot truncates its stored list at the new count before any item arrives.
            self._store(mission_type, self.stores[mission_type][:count])
        up = _Upload(mission_type=mission_type, count=count, partner=partner, addr=addr, started_s=now_s,
                     last_rx_s=now_s, last_request_s=now_s, record=rec)
        self.uploads[mission_type] = up
        self.done.pop(mission_type, None)
        return [self._request(up)]

    def _on_item(self, msg: mavlink2.MAVLink_message, mission_type: int, partner: tuple[int, int], addr: Addr,
                 now_s: float) -> list[Out]:
        up = self.uploads.get(mission_type)
        seq = int(msg.seq)
        if up is None:
            if self.profile == "ardupilot":
                # ArduPilot answers any item while it is not receiving with MISSION_ACK ERROR, also a re-sent
                # copy of the last item of a transfer it has just completed (its ACCEPTED lost on the way).
                self.counters["items_while_idle"] += 1
                return [self._ack(addr, partner, mission_type, Result.ERROR)]
            done = self.done.get(mission_type)
            if done is not None and done.partner == partner and done.count and seq == done.count - 1:
                return [self._ack(addr, partner, mission_type, done.result, done.opaque_id)]  # PX4 re-ACKs
            self.counters["ignored_unexpected"] += 1
            return []
        if partner != up.partner:
            self.counters["ignored_not_partner"] += 1
            return []
        if seq != up.expected:
            self.counters["ignored_wrong_seq"] += 1
            if self.profile == "ardupilot":
                # ArduPilot ACKs INVALID_SEQUENCE for any item but the requested one (a duplicate, or a stale item
                # of an abandoned round) and keeps the transfer open; its retry timer re-requests.
                return [self._ack(up.addr, up.partner, up.mission_type, Result.INVALID_SEQUENCE)]
            return []  # px4: any wrong seq is silently ignored; the retry timer re-requests
        item = item_from_msg(msg, mission_type)
        home_alt = self.home[2]
        rejection = check_item(item, self.profile, self._ceiling_m(), home_alt)
        if rejection is not None and not (self.profile == "ardupilot" and mission_type == 0 and seq == 0):
            return self._fail(up, rejection[0], rejection[1])
        if self.profile == "ardupilot" and mission_type == MissionType.MISSION and seq == 0:
            item = self.home_item()  # seq 0 is home: the vehicle keeps its own
        elif self.profile == "ardupilot":
            item = ardupilot_stored(item)  # stored (and read back) the way ArduCopter stores it
        up.items.append(item)
        up.last_rx_s = up.last_request_s = now_s
        up.retries = 0
        if self.profile == "ardupilot" and mission_type != MissionType.FENCE:
            stored = self.stores[mission_type]
            if seq < len(stored):
                stored[seq] = item
            else:
                stored.append(item)
            self.changed.add(mission_type)
        up.expected += 1
        if up.expected < up.count:
            return [self._request(up)]
        return self._finish(up)

    def _fail(self, up: _Upload, result: Result, reason: str) -> list[Out]:
        del self.uploads[up.mission_type]
        up.record["result"], up.record["reason"] = result.name, reason
        self.statustexts.append(reason)
        self.done[up.mission_type] = _Done(up.partner, up.count, result, 0)
        return [self._ack(up.addr, up.partner, up.mission_type, result)]

    def _finish(self, up: _Upload) -> list[Out]:
        if up.mission_type == MissionType.FENCE:
            why = validate_fence(up.items)
            if why is not None:
                return self._fail(up, Result.ERROR, f"fence rejected: {why}")
        del self.uploads[up.mission_type]
        if self.profile == "px4" or up.mission_type == MissionType.FENCE:
            self._store(up.mission_type, list(up.items))
        opaque = self.opaque[up.mission_type]
        up.record["result"], up.record["opaque_id"] = "ACCEPTED", opaque
        self.done[up.mission_type] = _Done(up.partner, up.count, Result.ACCEPTED, opaque)
        return [self._ack(up.addr, up.partner, up.mission_type, Result.ACCEPTED, opaque)]

    def _store(self, mission_type: int, items: list[Item]) -> None:
        if self.profile == "ardupilot" and mission_type == MissionType.MISSION and not items:
            items = [self.home_item()]
        self.stores[mission_type] = list(items)
        self.opaque[mission_type] = items_crc32(items) if self.profile == "px4" else 0
        self.changed.add(mission_type)

    # ---------------------------------------------------------------- download and clear
    def _on_request_list(self, mission_type: int, partner: tuple[int, int], addr: Addr) -> list[Out]:
        if mission_type not in (0, 1, 2):
            return self._refuse(addr, partner, mission_type, Result.UNSUPPORTED,
                                f"mission type {mission_type} not supported", direction="download")
        if self.profile == "ardupilot" and self.uploads.get(mission_type) is not None:
            # ArduPilot DENIES a download of a list it is receiving (until that upload completes or is cancelled)
            self.counters["denied_while_receiving"] += 1
            return [self._ack(addr, partner, mission_type, Result.DENIED)]
        items = self.stores[mission_type]
        last = self.transfers[-1] if self.transfers else None
        if not (last and last["direction"] == "download" and last["result"] == "PENDING"
                and last["mission_type"] == mission_type and last["gcs"] == [partner[0], partner[1]]):
            rec = self._record(mission_type, "download", len(items), partner)
            rec["opaque_id"] = self.opaque[mission_type]
        msg = self.codec.mission_count_encode(partner[0], partner[1], len(items), mission_type)
        return [(msg, self.count_ext(mission_type), addr)]

    def _on_request(self, seq: int, mission_type: int, partner: tuple[int, int], addr: Addr) -> list[Out]:
        if self.uploads.get(mission_type) is not None:
            if self.profile == "ardupilot":
                self.counters["denied_while_receiving"] += 1
                return [self._ack(addr, partner, mission_type, Result.DENIED)]
            self.counters["ignored_unexpected"] += 1
            return []
        items = self.stores.get(mission_type)
        if items is None or not 0 <= seq < len(items):
            self.statustexts.append(f"requested item {seq} does not exist")
            return [self._ack(addr, partner, mission_type, Result.INVALID_SEQUENCE)]
        it = items[seq]
        msg = self.codec.mission_item_int_encode(partner[0], partner[1], seq, it.frame, it.command, it.current,
                                                 it.autocontinue, it.param1, it.param2, it.param3, it.param4,
                                                 it.x, it.y, it.z, mission_type)
        return [(msg, b"", addr)]

    def _on_gcs_ack(self, result: int, mission_type: int, partner: tuple[int, int]) -> list[Out]:
        for rec in reversed(self.transfers):
            if (rec["direction"] == "download" and rec["result"] == "PENDING"
                    and rec["mission_type"] == mission_type and rec["gcs"] == [partner[0], partner[1]]):
                rec["result"] = result_name(result)
                break
        return []

    def _on_clear(self, mission_type: int, partner: tuple[int, int], addr: Addr) -> list[Out]:
        types = (0, 1, 2) if mission_type == MissionType.ALL else (mission_type,)
        if any(t not in (0, 1, 2) for t in types):
            return self._refuse(addr, partner, mission_type, Result.UNSUPPORTED,
                                f"mission type {mission_type} not supported", direction="clear")
        busy = self.busy_with()
        if busy is not None and busy != partner:
            return self._refuse(addr, partner, mission_type, Result.DENIED,
                                "clear denied: another ground station is uploading", direction="clear")
        rec = self._record(mission_type, "clear", 0, partner)
        for t in types:
            up = self.uploads.pop(t, None)
            if up is not None:
                up.record["result"], up.record["reason"] = "OPERATION_CANCELLED", "cleared"
            self._store(t, [])
            self.done.pop(t, None)
        rec["result"] = "ACCEPTED"
        return [self._ack(addr, partner, mission_type, Result.ACCEPTED)]


def _type_name(mission_type: int) -> str:
    try:
        return MissionType(mission_type).name
    except ValueError:
        return f"TYPE_{mission_type}"
