"""Needless re-sends from the ground station, counted where the truth is known: at the vehicle (no I/O here).

TCP's "spurious retransmission", for MAVLink: a copy of a GCS message is a needless re-send when an earlier copy
of the same message (same key, same GCS address) was delivered to the vehicle and answered, that answer was
delivered, and the new copy reached the vehicle's socket before the answer reached the ground. The vehicle stamps
each copy when its socket reads it (before the inbound fault delay) and each answer when it is written to the
socket (after the outbound fault delay, loopback delivers at once); the answer of a copy is its first delivered
reply of the kinds the ground station waits for (a STATUSTEXT beside a lost COMMAND_ACK answers nothing).

A link fault that duplicates a datagram is one arrival: both deliveries share the copy. Repeats sent after the
answer arrived (a second upload, a late retry) are never needless, and a copy whose answer was lost makes later
copies legitimate.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

from sitl_stub.proto import Addr, mavlink2

_M = mavlink2
Key = tuple[object, ...]
HORIZON_S = 30.0  # copies older than this cannot be overtaken any more (latency <= 10 s each way)
_SWEEP_EVERY = 1024

_MISSION_ANSWERS = frozenset({_M.MAVLINK_MSG_ID_MISSION_REQUEST, _M.MAVLINK_MSG_ID_MISSION_REQUEST_INT,
                              _M.MAVLINK_MSG_ID_MISSION_ACK})
# key kind -> the replies a ground station waits for after sending it
ANSWERS: dict[str, frozenset[int]] = {
    "item": _MISSION_ANSWERS,
    "count": _MISSION_ANSWERS,
    "request": frozenset({_M.MAVLINK_MSG_ID_MISSION_ITEM_INT, _M.MAVLINK_MSG_ID_MISSION_ITEM,
                          _M.MAVLINK_MSG_ID_MISSION_ACK}),
    "request_list": frozenset({_M.MAVLINK_MSG_ID_MISSION_COUNT, _M.MAVLINK_MSG_ID_MISSION_ACK}),
    "clear_all": frozenset({_M.MAVLINK_MSG_ID_MISSION_ACK}),
    "command": frozenset({_M.MAVLINK_MSG_ID_COMMAND_ACK}),
    "param_set": frozenset({_M.MAVLINK_MSG_ID_PARAM_VALUE}),
    "param_read": frozenset({_M.MAVLINK_MSG_ID_PARAM_VALUE}),
}
TRACKED_IDS = frozenset({_M.MAVLINK_MSG_ID_MISSION_ITEM, _M.MAVLINK_MSG_ID_MISSION_ITEM_INT,
                         _M.MAVLINK_MSG_ID_MISSION_REQUEST, _M.MAVLINK_MSG_ID_MISSION_REQUEST_INT,
                         _M.MAVLINK_MSG_ID_MISSION_COUNT, _M.MAVLINK_MSG_ID_MISSION_REQUEST_LIST,
                         _M.MAVLINK_MSG_ID_MISSION_CLEAR_ALL, _M.MAVLINK_MSG_ID_COMMAND_LONG,
                         _M.MAVLINK_MSG_ID_PARAM_SET, _M.MAVLINK_MSG_ID_PARAM_REQUEST_READ})


def _text(raw: object) -> str:
    if isinstance(raw, bytes | bytearray):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0].strip().upper()


def message_key(msg: mavlink2.MAVLink_message) -> Key | None:
    """The identity of a GCS request whose copies are compared, or None for messages that are not tracked."""
    mid = msg.get_msgId()
    if mid not in TRACKED_IDS:
        return None
    mission_type = int(getattr(msg, "mission_type", 0))
    if mid in (_M.MAVLINK_MSG_ID_MISSION_ITEM, _M.MAVLINK_MSG_ID_MISSION_ITEM_INT):
        return ("item", mission_type, int(msg.seq))
    if mid in (_M.MAVLINK_MSG_ID_MISSION_REQUEST, _M.MAVLINK_MSG_ID_MISSION_REQUEST_INT):
        return ("request", mission_type, int(msg.seq))
    if mid == _M.MAVLINK_MSG_ID_MISSION_COUNT:
        return ("count", mission_type, int(msg.count))
    if mid == _M.MAVLINK_MSG_ID_MISSION_REQUEST_LIST:
        return ("request_list", mission_type)
    if mid == _M.MAVLINK_MSG_ID_MISSION_CLEAR_ALL:
        return ("clear_all", mission_type)
    if mid == _M.MAVLINK_MSG_ID_COMMAND_LONG:
        return ("command", int(msg.command))  # a retry carries confirmation + 1: the same key
    if mid == _M.MAVLINK_MSG_ID_PARAM_SET:
        return ("param_set", _text(msg.param_id))
    name = _text(msg.param_id)  # PARAM_REQUEST_READ: by name, or by index when the name is empty
    return ("param_read", name if name else f"#{int(msg.param_index)}")


@dataclass(eq=False)
class Copy:
    """One arrival of a tracked GCS message at the vehicle's socket."""

    key: Key
    peer: Addr
    arrived_s: float
    answered_s: float | None = None
    needless: bool = False

    @property
    def answers(self) -> frozenset[int]:
        return ANSWERS[str(self.key[0])]


@dataclass
class _Kind:
    gcs_messages: int = 0
    needless_resends: int = 0


@dataclass
class ResendTracker:
    """Per vehicle: every tracked GCS message arriving, and which copies were needless re-sends."""

    horizon_s: float = HORIZON_S
    gcs_messages: int = 0
    needless_resends: int = 0
    _recent: dict[tuple[Addr, Key], deque[Copy]] = field(default_factory=dict)
    _kinds: dict[str, _Kind] = field(default_factory=dict)
    _since_sweep: int = 0

    def arrival(self, peer: Addr, key: Key, arrived_s: float) -> Copy:
        """Record one copy read from the socket at arrived_s (monotonic seconds)."""
        copy = Copy(key, peer, arrived_s)
        self.gcs_messages += 1
        self._kinds.setdefault(str(key[0]), _Kind()).gcs_messages += 1
        recent = self._recent.setdefault((peer, key), deque())
        while recent and recent[0].arrived_s < arrived_s - self.horizon_s:
            recent.popleft()
        recent.append(copy)
        self._since_sweep += 1
        if self._since_sweep >= _SWEEP_EVERY:
            self._sweep(arrived_s)
        return copy

    def answered(self, copy: Copy, written_s: float) -> None:
        """An answer to `copy` was written at written_s: the copies that arrived in between were needless."""
        if copy.answered_s is not None:
            return  # only its first delivered answer counts
        copy.answered_s = written_s
        recent = self._recent.get((copy.peer, copy.key))
        if not recent:
            return
        for later in reversed(recent):  # arrival order; stop at the answered copy
            if later.arrived_s <= copy.arrived_s:
                break
            if later.arrived_s < written_s and not later.needless:
                later.needless = True
                self.needless_resends += 1
                self._kinds[str(later.key[0])].needless_resends += 1

    def _sweep(self, now_s: float) -> None:
        self._since_sweep = 0
        for k in [k for k, d in self._recent.items() if not d or d[-1].arrived_s < now_s - self.horizon_s]:
            del self._recent[k]

    def stats(self) -> dict:
        """JSON-ready totals and the same split by message kind."""
        return {"gcs_messages": self.gcs_messages, "needless_resends": self.needless_resends,
                "by_kind": {k: {"gcs_messages": v.gcs_messages, "needless_resends": v.needless_resends}
                            for k, v in sorted(self._kinds.items())}}
