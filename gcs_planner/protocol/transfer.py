"""Ground-side mission transfers (upload, download, clear) as sans-I/O state machines.

A transfer is fed received messages and the current time and answers with the messages to send; it never
touches a socket or a clock, so tests drive every branch (timeouts, retries, error ACKs, NO_SPACE, out-of-
sequence) directly. A driver loop (gcs_planner.link.driver) moves messages between a transfer and a link::

    t = Upload(items, MissionType.MISSION)
    send(t.start(now))
    while not t.done:
        msg = receive(until=t.deadline_s)
        send(t.receive(msg, now) if msg else t.poll(now))
    t.result  # TransferResult

Spec behaviour (mavlink-devguide services/mission.md): 1500 ms default timeout, 5 retries of the last message,
MISSION_REQUEST and MISSION_REQUEST_INT both answered with MISSION_ITEM_INT, any error ACK ends the transfer,
out-of-sequence items are dropped and the expected one re-requested, cancel is ACK OPERATION_CANCELLED.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from gcs_planner.errors import ProtocolError
from gcs_planner.mission.items import MissionItem, MissionResult, MissionType, describe
from gcs_planner.protocol.messages import (
    MissionAck,
    MissionClearAll,
    MissionCount,
    MissionItemMessage,
    MissionRequest,
    MissionRequestList,
    ProtocolMessage,
)

# Outcomes that are not a MAV_MISSION_RESULT: the vehicle never answered, or we cancelled.
TIMEOUT = "TIMEOUT"
CANCELLED = "CANCELLED"

DEFAULT_TIMEOUT_S = 1.5
DEFAULT_RETRIES = 5
DEFAULT_NO_SPACE_WAIT_S = 5.0  # ArduPilot answers NO_SPACE for ~3 s after boot
DEFAULT_NO_SPACE_RETRY_S = 0.5

_RESULT_TEXT = {
    MissionResult.ERROR: "generic error",
    MissionResult.UNSUPPORTED_FRAME: "coordinate frame not supported",
    MissionResult.UNSUPPORTED: "command not supported",
    MissionResult.NO_SPACE: "mission does not fit in the vehicle's storage",
    MissionResult.INVALID: "invalid item",
    MissionResult.INVALID_PARAM1: "param1 invalid",
    MissionResult.INVALID_PARAM2: "param2 invalid",
    MissionResult.INVALID_PARAM3: "param3 invalid",
    MissionResult.INVALID_PARAM4: "param4 invalid",
    MissionResult.INVALID_PARAM5_X: "x / latitude invalid",
    MissionResult.INVALID_PARAM6_Y: "y / longitude invalid",
    MissionResult.INVALID_PARAM7: "z / altitude invalid",
    MissionResult.INVALID_SEQUENCE: "item received out of sequence",
    MissionResult.DENIED: "vehicle denied the transfer (another ground station busy?)",
    MissionResult.OPERATION_CANCELLED: "vehicle cancelled the transfer",
}


def result_name(result: int) -> str:
    """MAV_MISSION_RESULT value -> its name ('INVALID_PARAM7'); unknown values -> 'RESULT_<n>'."""
    try:
        return MissionResult(result).name
    except ValueError:
        return f"RESULT_{result}"


def mission_type_name(mission_type: int) -> str:
    try:
        return MissionType(mission_type).name
    except ValueError:
        return f"TYPE_{mission_type}"


@dataclass(frozen=True)
class TransferResult:
    """How a transfer ended. `result` is a MAV_MISSION_RESULT name, 'TIMEOUT' or 'CANCELLED'; `seq` is the item
    concerned (None when the failure is not about one item); `items` is what a download received."""

    kind: str  # "upload" | "download" | "clear"
    mission_type: int
    ok: bool
    result: str
    count: int
    seq: int | None = None
    reason: str = ""
    items: tuple[MissionItem, ...] = ()
    opaque_id: int = 0
    retries: int = 0
    elapsed_s: float = 0.0
    out_of_sequence: int = 0
    restarts: int = 0


@dataclass(frozen=True)
class TransferConfig:
    """Timeouts (s) and retry limits; defaults are the spec's. `no_space_wait_s` bounds how long a NO_SPACE
    answer to MISSION_COUNT is waited out (a vehicle just booted), re-sending the COUNT every
    `no_space_retry_s`. `restarts`: an upload that stalls mid-way (the vehicle stopped asking, e.g. it dropped the
    transfer after a duplicated datagram) starts over from MISSION_COUNT this many times before TIMEOUT."""

    timeout_s: float = DEFAULT_TIMEOUT_S
    retries: int = DEFAULT_RETRIES
    no_space_wait_s: float = DEFAULT_NO_SPACE_WAIT_S
    no_space_retry_s: float = DEFAULT_NO_SPACE_RETRY_S
    restarts: int = 1

    def __post_init__(self) -> None:
        if not self.timeout_s > 0:
            raise ProtocolError(f"timeout must be > 0 s, got {self.timeout_s}")
        if self.retries < 0:
            raise ProtocolError(f"retries must be >= 0, got {self.retries}")
        if self.restarts < 0:
            raise ProtocolError(f"restarts must be >= 0, got {self.restarts}")
        if self.no_space_wait_s < 0 or not self.no_space_retry_s > 0:
            raise ProtocolError("no_space_wait_s must be >= 0 and no_space_retry_s > 0")


class _Transfer:
    """Common state: timer, retries, result. Subclasses implement _first, _on and _resend."""

    kind = ""

    def __init__(self, mission_type: int, config: TransferConfig | None = None) -> None:
        self.mission_type = int(mission_type)
        self.config = config or TransferConfig()
        self.result: TransferResult | None = None
        self.deadline_s: float | None = None
        self._started_s: float | None = None
        self._retries_left = self.config.retries
        self._retries_used = 0
        self._out_of_sequence = 0
        self._opaque_id = 0

    # -- public API ---------------------------------------------------------------------------------------
    @property
    def done(self) -> bool:
        return self.result is not None

    def start(self, now_s: float) -> tuple[ProtocolMessage, ...]:
        """Begin the transfer; returns the first message(s) to send."""
        if self._started_s is not None:
            raise ProtocolError(f"{self.kind} of {mission_type_name(self.mission_type)} already started")
        self._started_s = now_s
        return self._first(now_s)

    def receive(self, msg: ProtocolMessage, now_s: float) -> tuple[ProtocolMessage, ...]:
        """Feed one message from the vehicle; returns what to send in answer (often nothing)."""
        if self.done or self._started_s is None:
            return ()
        if getattr(msg, "mission_type", self.mission_type) != self.mission_type:
            return ()  # another transfer's traffic
        out = self._on(msg, now_s)
        return () if out is None else out

    def poll(self, now_s: float) -> tuple[ProtocolMessage, ...]:
        """Call when `deadline_s` has passed: re-sends the last message or gives up after the retries."""
        if self.done or self.deadline_s is None or now_s < self.deadline_s:
            return ()
        if self._retries_left <= 0:
            again = self._exhausted(now_s)
            if again is not None:
                return again
            self._finish(now_s, False, TIMEOUT, seq=self._timeout_seq(), reason=self._timeout_reason())
            return ()
        self._retries_left -= 1
        self._retries_used += 1
        self._arm(now_s)
        return self._resend(now_s)

    def cancel(self, now_s: float) -> tuple[ProtocolMessage, ...]:
        """Abort: tells the vehicle (ACK OPERATION_CANCELLED) and ends with result 'CANCELLED'."""
        if self.done:
            return ()
        self._finish(now_s, False, CANCELLED, reason="cancelled by the ground station")
        return (MissionAck(MissionResult.OPERATION_CANCELLED, self.mission_type),)

    # -- helpers for subclasses ------------------------------------------------------------------------------
    def _arm(self, now_s: float, delay_s: float | None = None) -> None:
        self.deadline_s = now_s + (self.config.timeout_s if delay_s is None else delay_s)

    def _progress(self, now_s: float) -> None:
        """The vehicle answered: fresh retries for the next message (the limit is per message)."""
        self._retries_left = self.config.retries
        self._arm(now_s)

    def _finish(self, now_s: float, ok: bool, result: str, *, seq: int | None = None, reason: str = "",
                items: tuple[MissionItem, ...] = ()) -> None:
        self.deadline_s = None
        self.result = TransferResult(
            kind=self.kind, mission_type=self.mission_type, ok=ok, result=result, count=self._count(), seq=seq,
            reason=reason, items=items, opaque_id=self._opaque_id, retries=self._retries_used,
            elapsed_s=now_s - (now_s if self._started_s is None else self._started_s),
            out_of_sequence=self._out_of_sequence, restarts=int(getattr(self, "restarts", 0)))

    def _exhausted(self, now_s: float) -> tuple[ProtocolMessage, ...] | None:
        """Retries used up: return messages to try another way, or None to fail with TIMEOUT."""
        return None

    def _timeout_reason(self) -> str:
        return (f"no answer from the vehicle within {self.config.timeout_s:g} s after "
                f"{self.config.retries} retries ({self.kind} of {mission_type_name(self.mission_type)})")

    def _timeout_seq(self) -> int | None:
        return None

    def _count(self) -> int:
        return 0

    def _first(self, now_s: float) -> tuple[ProtocolMessage, ...]:
        raise NotImplementedError

    def _on(self, msg: ProtocolMessage, now_s: float) -> tuple[ProtocolMessage, ...] | None:
        raise NotImplementedError

    def _resend(self, now_s: float) -> tuple[ProtocolMessage, ...]:
        raise NotImplementedError


def _error_reason(result: int, item: MissionItem | None) -> str:
    text = _RESULT_TEXT.get(result, "vehicle refused") if result in MissionResult._value2member_map_ else \
        "vehicle refused"
    return f"{result_name(result)}: {text}" + (f" at {describe(item)}" if item is not None else "")


class Upload(_Transfer):
    """Send `items` (seq 0..n-1, all of `mission_type`): COUNT -> REQUEST(_INT) k <-> ITEM_INT k -> ACK."""

    kind = "upload"

    def __init__(self, items: Sequence[MissionItem], mission_type: int, config: TransferConfig | None = None) -> None:
        super().__init__(mission_type, config)
        self.items = tuple(items)
        for k, it in enumerate(self.items):
            if it.seq != k:
                raise ProtocolError(f"upload item {k} has seq {it.seq}; items must be numbered 0..n-1")
            if int(it.mission_type) != self.mission_type:
                raise ProtocolError(f"upload item {k} is of mission type {it.mission_type}, expected "
                                    f"{self.mission_type}")
        self._last_sent: int | None = None  # seq of the last item sent (None: only COUNT so far)
        self._highest_requested = -1
        self._no_space_since: float | None = None
        self._restarts_left = self.config.restarts
        self.restarts = 0
        self.ignored_requests = 0
        self.early_acks = 0  # ACCEPTED before the last item was requested: never taken as success

    @property
    def items_sent(self) -> int:
        return self._highest_requested + 1

    def _count(self) -> int:
        return len(self.items)

    def _count_msg(self) -> MissionCount:
        return MissionCount(len(self.items), self.mission_type)

    def _first(self, now_s: float) -> tuple[ProtocolMessage, ...]:
        self._arm(now_s)
        return (self._count_msg(),)

    def _resend(self, now_s: float) -> tuple[ProtocolMessage, ...]:
        if self._last_sent is None:
            return (self._count_msg(),)
        return (MissionItemMessage(self.items[self._last_sent]),)

    def _timeout_seq(self) -> int | None:
        return self._last_sent

    def _exhausted(self, now_s: float) -> tuple[ProtocolMessage, ...] | None:
        if self._last_sent is None or self._restarts_left <= 0:
            return None  # never answered at all, or restarted enough: TIMEOUT
        # The vehicle made progress, then went quiet: its side of the transfer probably ended (ArduPilot ends
        # it on an out-of-sequence item). A new MISSION_COUNT starts a fresh transfer on every autopilot.
        self._restarts_left -= 1
        self.restarts += 1
        self._last_sent = None
        self._highest_requested = -1
        self._retries_left = self.config.retries
        self._arm(now_s)
        return (self._count_msg(),)

    def _timeout_reason(self) -> str:
        if self._last_sent is None:
            what = f"no MISSION_REQUEST for MISSION_COUNT {len(self.items)}"
        elif self._last_sent == len(self.items) - 1:
            what = f"no MISSION_ACK after the last item (seq {self._last_sent})"
        else:
            what = f"no request for the item after seq {self._last_sent}"
        early = (f"; the vehicle sent MISSION_ACK ACCEPTED {self.early_acks} time(s) before the last item was "
                 f"requested (not taken as success)" if self.early_acks else "")
        return (f"{what} within {self.config.timeout_s:g} s after {self.config.retries} retries "
                f"(upload of {mission_type_name(self.mission_type)}){early}")

    def _on(self, msg: ProtocolMessage, now_s: float) -> tuple[ProtocolMessage, ...] | None:
        if isinstance(msg, MissionRequest):
            if self._no_space_since is not None:
                self._no_space_since = None  # the vehicle came round
            if not 0 <= msg.seq < len(self.items):
                self.ignored_requests += 1
                return None
            if msg.seq < self._highest_requested:
                self._out_of_sequence += 1  # a re-request of an earlier item: resend it, it was lost
            self._highest_requested = max(self._highest_requested, msg.seq)
            self._last_sent = msg.seq
            self._progress(now_s)
            return (MissionItemMessage(self.items[msg.seq]),)
        if isinstance(msg, MissionAck):
            return self._on_ack(msg, now_s)
        return None

    def _on_ack(self, msg: MissionAck, now_s: float) -> tuple[ProtocolMessage, ...] | None:
        self._opaque_id = msg.opaque_id
        if msg.result == MissionResult.ACCEPTED:
            if self._highest_requested < len(self.items) - 1:
                # An ACCEPTED before the last item was asked for is never success, read-back or not: the vehicle
                # cannot hold items it never received (or the ACK is a stale one). Keep waiting: the retries
                # and the restart from MISSION_COUNT either complete the transfer or end it in TIMEOUT.
                self.early_acks += 1
                return None
            self._finish(now_s, True, "ACCEPTED")
            return None
        if msg.result == MissionResult.NO_SPACE and self._last_sent is None:
            since = self._no_space_since if self._no_space_since is not None else now_s
            self._no_space_since = since
            if now_s - since + self.config.no_space_retry_s <= self.config.no_space_wait_s:
                # Right after boot ArduPilot says "Only 0 items are supported": wait and try the COUNT again.
                self._retries_left = self.config.retries
                self.deadline_s = now_s + self.config.no_space_retry_s
                return None
            self._finish(now_s, False, "NO_SPACE", reason=(
                f"NO_SPACE: vehicle has no room for {len(self.items)} items "
                f"(still refused after {self.config.no_space_wait_s:g} s)"))
            return None
        if msg.result == MissionResult.OPERATION_CANCELLED and self._last_sent is not None:
            # The vehicle took items, then gave up on us (ArduPilot cancels after ~8 s without a new item: a
            # lossy link, not a refusal). Start over from MISSION_COUNT if the restart budget allows.
            restart = self._exhausted(now_s)
            if restart is not None:
                return restart
        if msg.result == MissionResult.INVALID_SEQUENCE and (self._last_sent is not None or self.restarts):
            # ArduPilot ACKs INVALID_SEQUENCE for a duplicate item but keeps the transfer open; it re-requests
            # the one it wants (after a restart: a stale item of the abandoned round). Keep waiting; the
            # timeout still bounds us.
            self._out_of_sequence += 1
            return None
        item = self.items[self._last_sent] if self._last_sent is not None else None
        self._finish(now_s, False, result_name(msg.result), seq=self._last_sent,
                     reason=_error_reason(msg.result, item))
        return None


class Download(_Transfer):
    """Read the vehicle's `mission_type` list: REQUEST_LIST -> COUNT -> REQUEST_INT k <-> ITEM k -> ACK."""

    kind = "download"

    def __init__(self, mission_type: int, config: TransferConfig | None = None) -> None:
        super().__init__(mission_type, config)
        self._count_n: int | None = None
        self._received: list[MissionItem] = []

    def _count(self) -> int:
        return self._count_n or 0

    def _expected(self) -> int:
        return len(self._received)

    def _first(self, now_s: float) -> tuple[ProtocolMessage, ...]:
        self._arm(now_s)
        return (MissionRequestList(self.mission_type),)

    def _resend(self, now_s: float) -> tuple[ProtocolMessage, ...]:
        if self._count_n is None:
            return (MissionRequestList(self.mission_type),)
        return (MissionRequest(self._expected(), self.mission_type),)

    def _timeout_seq(self) -> int | None:
        return None if self._count_n is None else self._expected()

    def _timeout_reason(self) -> str:
        what = ("no MISSION_COUNT for MISSION_REQUEST_LIST" if self._count_n is None
                else f"no MISSION_ITEM_INT seq {self._expected()} of {self._count_n}")
        return (f"{what} within {self.config.timeout_s:g} s after {self.config.retries} retries "
                f"(download of {mission_type_name(self.mission_type)})")

    def _on(self, msg: ProtocolMessage, now_s: float) -> tuple[ProtocolMessage, ...] | None:
        if isinstance(msg, MissionCount):
            if self._count_n is not None:
                return None  # a duplicate COUNT (our REQUEST_LIST was re-sent): already counting
            self._count_n = msg.count
            self._opaque_id = msg.opaque_id
            self._progress(now_s)
            if msg.count == 0:
                return self._complete(now_s)
            return (MissionRequest(0, self.mission_type),)
        if isinstance(msg, MissionItemMessage):
            if self._count_n is None:
                return None
            if msg.seq != self._expected():
                self._out_of_sequence += 1
                if msg.seq > self._expected():
                    self._arm(now_s)
                    return (MissionRequest(self._expected(), self.mission_type),)
                return None  # a duplicate of one we already have
            self._received.append(msg.item)
            self._progress(now_s)
            if len(self._received) == self._count_n:
                return self._complete(now_s)
            return (MissionRequest(self._expected(), self.mission_type),)
        if isinstance(msg, MissionAck) and msg.result != MissionResult.ACCEPTED:
            self._finish(now_s, False, result_name(msg.result), seq=self._timeout_seq(),
                         reason=_error_reason(msg.result, None) + " (during download)")
        return None

    def _complete(self, now_s: float) -> tuple[ProtocolMessage, ...]:
        self._finish(now_s, True, "ACCEPTED", items=tuple(self._received))
        return (MissionAck(MissionResult.ACCEPTED, self.mission_type),)


class Clear(_Transfer):
    """MISSION_CLEAR_ALL -> ACK."""

    kind = "clear"

    def _first(self, now_s: float) -> tuple[ProtocolMessage, ...]:
        self._arm(now_s)
        return (MissionClearAll(self.mission_type),)

    def _resend(self, now_s: float) -> tuple[ProtocolMessage, ...]:
        return (MissionClearAll(self.mission_type),)

    def _on(self, msg: ProtocolMessage, now_s: float) -> tuple[ProtocolMessage, ...] | None:
        if isinstance(msg, MissionAck):
            self._opaque_id = msg.opaque_id
            ok = msg.result == MissionResult.ACCEPTED
            self._finish(now_s, ok, result_name(msg.result), reason="" if ok else _error_reason(msg.result, None))
        return None


Transfer = Upload | Download | Clear
