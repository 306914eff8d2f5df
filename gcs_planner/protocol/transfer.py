"""Ground-side mission transfers (upload, download, clear) as sans-I/O state machines.

A transfer is fed received messages and the current time and answers with the messages to send; it never
touches a socket or a clock, so tests drive every branch (timeouts, retries, error ACKs, NO_SPACE, out-of-
sequence) directly. A driver loop (gcs_planner.link.driver) moves messages between a transfer and a link::

    t = Upload(items, MissionType.MISSION, timer=session.timer)
    send(t.start(now))
    while not t.done:
        msg = receive(until=t.deadline_s)
        send(t.receive(msg, now) if msg else t.poll(now))
    t.result  # TransferResult

How long it waits and when it gives up (docs/reliability.md):
- Each message waits the link's retransmission timeout (protocol.round_trip: measured round trip, RFC 6298),
  doubled on each consecutive loss; the first exchange on a link nothing has been measured on keeps the spec's
  1500 ms and 5 retries (mavlink-devguide services/mission.md).
- A transfer keeps going while it makes progress (the vehicle asks for a new item, sends a new one, or ACKs) and
  ends in TIMEOUT when nothing has progressed for `stall_s` (or 4 timeouts, if that is longer). An upload whose
  vehicle goes quiet mid-way for half that time (PX4 drops a transfer silently after ~4.7 s), or cancels it
  (ArduPilot, after 8 s), starts over from MISSION_COUNT, up to `restarts` times.
- Spec behaviour otherwise: MISSION_REQUEST and MISSION_REQUEST_INT both answered with MISSION_ITEM_INT, any
  error ACK ends the transfer, out-of-sequence items are dropped and the expected one re-requested, cancel is ACK
  OPERATION_CANCELLED. An ACK ACCEPTED before the last item was asked for is never taken as success.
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
from gcs_planner.protocol.round_trip import RoundTripTimer

# Outcomes that are not a MAV_MISSION_RESULT: the vehicle never answered, or we cancelled.
TIMEOUT = "TIMEOUT"
CANCELLED = "CANCELLED"
# The vehicle answered our last item with MISSION_ACK ERROR. ArduPilot answers ERROR to any item that arrives
# when it is not receiving: after it completed the transfer (its ACCEPTED lost, our re-sent last item answered
# with ERROR), as well as when storing failed. Only a read-back tells which; the upload is not success.
UNCONFIRMED = "UNCONFIRMED"

DEFAULT_TIMEOUT_S = 1.5
DEFAULT_RETRIES = 5
DEFAULT_STALL_S = 10.0  # without progress; ArduPilot itself cancels an upload after 8 s without an item
DEFAULT_RESTARTS = 3
DEFAULT_NO_SPACE_WAIT_S = 5.0  # ArduPilot answers NO_SPACE for ~3 s after boot
DEFAULT_NO_SPACE_RETRY_S = 0.5
# After ArduPilot's INVALID_SEQUENCE for a re-sent item (it has the item; its request for the next was lost) we
# wait for its own re-request (every 1 s) instead of sending the same item again and again.
VEHICLE_REREQUEST_WAIT_S = 1.2
MAX_BUSY_RESTARTS = 30  # a download asked again at most this often while the vehicle says it is receiving (ArduPilot
# cancels a phantom upload after 8 s; asked every >= 1.2 s this is >= 36 s)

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
    concerned (None when the failure is not about one item); `items` is what a download received; `retries` is
    how many messages were re-sent on our timeouts (answers to a vehicle's own re-requests are not counted)."""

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
    sent: int = 0  # every message we sent
    # Copies of an upload's last message still unanswered when it ended: their answers may come after the end
    # (ArduPilot answers each with MISSION_ACK ERROR, PX4 with the ACK again). The read-back that follows
    # must not take them for its own.
    unanswered_copies: int = 0


@dataclass(frozen=True)
class TransferConfig:
    """When to re-send and when to give up. `timeout_s` / `retries`: the first exchange on a link whose round trip
    is not measured yet (the spec's 1500 ms, 5 retries); afterwards the link's timer decides. `stall_s`: how long
    without progress ends the transfer (TIMEOUT). `restarts`: an upload whose vehicle stops asking mid-way for
    half of that (it dropped the transfer) or cancels it starts over from MISSION_COUNT this many times.
    `no_space_wait_s` bounds how long a NO_SPACE answer to MISSION_COUNT is waited out (a vehicle just booted),
    re-sending the COUNT every `no_space_retry_s`."""

    timeout_s: float = DEFAULT_TIMEOUT_S
    retries: int = DEFAULT_RETRIES
    stall_s: float = DEFAULT_STALL_S
    no_space_wait_s: float = DEFAULT_NO_SPACE_WAIT_S
    no_space_retry_s: float = DEFAULT_NO_SPACE_RETRY_S
    restarts: int = DEFAULT_RESTARTS

    def __post_init__(self) -> None:
        if not self.timeout_s > 0:
            raise ProtocolError(f"timeout must be > 0 s, got {self.timeout_s}")
        if self.retries < 0:
            raise ProtocolError(f"retries must be >= 0, got {self.retries}")
        if not self.stall_s > 0 or self.stall_s != self.stall_s or self.stall_s == float("inf"):
            raise ProtocolError(f"stall time must be a finite number of seconds > 0, got {self.stall_s}")
        if self.restarts < 0:
            raise ProtocolError(f"restarts must be >= 0, got {self.restarts}")
        if self.no_space_wait_s < 0 or not self.no_space_retry_s > 0:
            raise ProtocolError("no_space_wait_s must be >= 0 and no_space_retry_s > 0")


class _Transfer:
    """Common state: the outstanding message's send times (for the timer), progress, result. Subclasses
    implement _first, _on and _resend and call _sent / _answered / _progress."""

    kind = ""
    samples_round_trips = True  # False where the vehicle also asks on its own timer (an upload)

    def __init__(self, mission_type: int, config: TransferConfig | None = None,
                 timer: RoundTripTimer | None = None) -> None:
        self.mission_type = int(mission_type)
        self.config = config or TransferConfig()
        self.timer = timer if timer is not None else RoundTripTimer(initial_s=self.config.timeout_s)
        self.result: TransferResult | None = None
        self.deadline_s: float | None = None
        self._started_s: float | None = None
        self._heard = False  # the vehicle answered something in this transfer
        self._progress_s = 0.0
        self._sends: list[float] = []  # send times of the message now awaiting its answer
        self._loss_timer = True  # False while the deadline waits on the vehicle, not on a lost message
        self._first_retries = 0
        self._retries_used = 0
        self._sent_count = 0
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
        self._started_s = self._progress_s = now_s
        return self._out(self._first(now_s), now_s, fresh=True)

    def receive(self, msg: ProtocolMessage, now_s: float) -> tuple[ProtocolMessage, ...]:
        """Feed one message from the vehicle; returns what to send in answer (often nothing)."""
        if self.done or self._started_s is None:
            return ()
        if getattr(msg, "mission_type", self.mission_type) != self.mission_type:
            return ()  # another transfer's traffic
        out = self._on(msg, now_s)
        return () if out is None else out

    def poll(self, now_s: float) -> tuple[ProtocolMessage, ...]:
        """Call when `deadline_s` has passed: re-sends the outstanding message, or gives up."""
        if self.done or self.deadline_s is None or now_s < self.deadline_s:
            return ()
        if self._loss_timer:
            self.timer.timed_out()
        if self._unmeasured_first_exchange():
            if self._first_retries >= self.config.retries:
                self._finish(now_s, False, TIMEOUT, seq=self._timeout_seq(), reason=self._timeout_reason(now_s))
                return ()
            self._first_retries += 1
        elif now_s - self._progress_s >= self.stall_bound_s:
            self._finish(now_s, False, TIMEOUT, seq=self._timeout_seq(), reason=self._timeout_reason(now_s))
            return ()
        else:
            again = self._quiet(now_s)
            if again is not None:
                return again
        self._retries_used += 1
        self._loss_timer = True
        self._arm(now_s)
        return self._out(self._resend(now_s), now_s, fresh=False)

    def cancel(self, now_s: float) -> tuple[ProtocolMessage, ...]:
        """Abort: tells the vehicle (ACK OPERATION_CANCELLED) and ends with result 'CANCELLED'."""
        if self.done:
            return ()
        self._finish(now_s, False, CANCELLED, reason="cancelled by the ground station")
        return (MissionAck(MissionResult.OPERATION_CANCELLED, self.mission_type),)

    @property
    def stall_bound_s(self) -> float:
        """How long without progress ends the transfer: stall_s, or 4 timeouts on a slow link."""
        return max(self.config.stall_s, 4.0 * self.timer.base_s)

    # -- helpers for subclasses ------------------------------------------------------------------------------
    def _unmeasured_first_exchange(self) -> bool:
        return not self._heard and not self.timer.measured

    def _wait_s(self) -> float:
        return self.config.timeout_s if self._unmeasured_first_exchange() else self.timer.resend_s(self.stall_bound_s)

    def _arm(self, now_s: float, delay_s: float | None = None) -> None:
        self.deadline_s = now_s + (self._wait_s() if delay_s is None else delay_s)
        if not self._unmeasured_first_exchange():
            # never past the stall bound: a vehicle re-requesting the same item forever is no progress
            self.deadline_s = min(self.deadline_s, self._progress_s + self.stall_bound_s, self._checkpoint_s())

    def _out(self, msgs: tuple[ProtocolMessage, ...], now_s: float, *, fresh: bool) -> tuple[ProtocolMessage, ...]:
        """Record the sending of the outstanding message (fresh: a new one; else the same one again)."""
        if msgs:
            if fresh:
                self._sends = []
            self._sends.append(now_s)
            self._sent_count += len(msgs)
        return msgs

    def _answered(self, now_s: float) -> None:
        """The outstanding message got its answer: the timer learns from it (round_trip: Karn's rule and its
        exceptions) where the vehicle answers only us. Then nothing is outstanding until the next _out."""
        self._heard = True
        sends, self._sends = self._sends, []
        if self.samples_round_trips:
            self.timer.answered([now_s - t for t in sends])
        else:
            self.timer.alive()

    def _progress(self, now_s: float) -> None:
        """The vehicle moved the transfer on: a fresh stall window and timeout."""
        self._heard = True
        self._progress_s = now_s
        self._loss_timer = True
        self._arm(now_s)

    def _finish(self, now_s: float, ok: bool, result: str, *, seq: int | None = None, reason: str = "",
                items: tuple[MissionItem, ...] = ()) -> None:
        self.deadline_s = None
        self.result = TransferResult(
            kind=self.kind, mission_type=self.mission_type, ok=ok, result=result, count=self._count(), seq=seq,
            reason=reason, items=items, opaque_id=self._opaque_id, retries=self._retries_used,
            elapsed_s=now_s - (now_s if self._started_s is None else self._started_s),
            out_of_sequence=self._out_of_sequence, restarts=int(getattr(self, "restarts", 0)),
            sent=self._sent_count, unanswered_copies=int(getattr(self, "_unanswered_copies", 0)))

    def _quiet(self, now_s: float) -> tuple[ProtocolMessage, ...] | None:
        """Called at each of our timeouts before the stall bound: messages to try another way, or None."""
        return None

    def _checkpoint_s(self) -> float:
        """A time at which poll must run even without a timeout (for _quiet); inf when none."""
        return float("inf")

    def _timeout_reason(self, now_s: float) -> str:
        return f"{self._what_missing()} {self._waited(now_s)} ({self.kind} of {mission_type_name(self.mission_type)})"

    def _waited(self, now_s: float) -> str:
        if not self._heard and not self.timer.measured:
            return f"within {self.config.timeout_s:g} s after {self.config.retries} retries"
        return (f"for {now_s - self._progress_s:.1f} s without progress (limit {self.stall_bound_s:g} s; "
                f"{self.timer.describe()})")

    def _what_missing(self) -> str:
        return "no answer from the vehicle"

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
    """Send `items` (seq 0..n-1, all of `mission_type`): COUNT -> REQUEST(_INT) k <-> ITEM_INT k -> ACK.

    The vehicle drives an upload: it re-requests on its own timer (ArduPilot 1 s, PX4 0.5 s), so a request may
    come at any time after our item and is no round-trip sample; an upload uses the link's timer (learnt from
    the exchanges we drive: capability request, downloads, commands) without feeding it."""

    kind = "upload"
    samples_round_trips = False

    def __init__(self, items: Sequence[MissionItem], mission_type: int, config: TransferConfig | None = None,
                 timer: RoundTripTimer | None = None) -> None:
        super().__init__(mission_type, config, timer)
        self.items = tuple(items)
        for k, it in enumerate(self.items):
            if it.seq != k:
                raise ProtocolError(f"upload item {k} has seq {it.seq}; items must be numbered 0..n-1")
            if int(it.mission_type) != self.mission_type:
                raise ProtocolError(f"upload item {k} is of mission type {it.mission_type}, expected "
                                    f"{self.mission_type}")
        self._last_sent: int | None = None  # seq of the last item sent (None: only COUNT so far)
        self._highest_requested = -1  # in this round (since the last MISSION_COUNT)
        self._no_space_since: float | None = None
        self._restarts_left = self.config.restarts
        self._restarted_quiet = False  # a restart for quiet since the last progress (one per quiet spell)
        self.restarts = 0
        self.ignored_requests = 0
        self.crossed_requests = 0  # re-requests that crossed our copy in flight: not answered again
        self.stale_requests = 0  # late copies of requests for earlier items: not answered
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

    def _restart_possible(self) -> bool:
        return self._restarts_left > 0 and self._last_sent is not None and not self._restarted_quiet

    def _checkpoint_s(self) -> float:
        return self._progress_s + 0.5 * self.stall_bound_s if self._restart_possible() else float("inf")

    def _quiet(self, now_s: float) -> tuple[ProtocolMessage, ...] | None:
        # The vehicle made progress, then went quiet for half the stall bound: its side of the transfer probably
        # ended (PX4 drops it silently after ~4.7 s without an item). A new MISSION_COUNT starts a fresh transfer
        # on every autopilot; if nothing answers that either, the stall bound ends the upload.
        if not self._restart_possible() or now_s - self._progress_s < 0.5 * self.stall_bound_s:
            return None
        self._restarted_quiet = True
        return self._restart(now_s)

    def _restart(self, now_s: float) -> tuple[ProtocolMessage, ...]:
        self._restarts_left -= 1
        self.restarts += 1
        self._last_sent = None
        self._highest_requested = -1
        self._loss_timer = True
        self._arm(now_s)
        return self._out((self._count_msg(),), now_s, fresh=True)

    def _what_missing(self) -> str:
        if self._last_sent is None:
            what = f"no MISSION_REQUEST for MISSION_COUNT {len(self.items)}"
        elif self._last_sent == len(self.items) - 1:
            what = f"no MISSION_ACK after the last item (seq {self._last_sent})"
        else:
            what = f"no request for the item after seq {self._last_sent}"
        if self.restarts:
            what += f" after {self.restarts} restart(s) from MISSION_COUNT"
        if self.early_acks:
            what += (f"; the vehicle sent MISSION_ACK ACCEPTED {self.early_acks} time(s) before the last item was "
                     f"requested (not taken as success)")
        return what

    def _on(self, msg: ProtocolMessage, now_s: float) -> tuple[ProtocolMessage, ...] | None:
        if isinstance(msg, MissionRequest):
            self._no_space_since = None  # the vehicle came round (if it had said NO_SPACE)
            if not 0 <= msg.seq < len(self.items):
                self.ignored_requests += 1
                return None
            expected = 0 if self._last_sent is None else self._last_sent + 1
            if 0 < msg.seq < self._highest_requested:
                # A request for an item before the one the vehicle asked for last: a late copy the link duplicated
                # or delayed (a vehicle only ever asks again for its current item, or for item 0 when it starts
                # over). Answering it would send an item the vehicle no longer wants (ArduPilot: INVALID_SEQUENCE,
                # or ERROR once the transfer is complete).
                self.stale_requests += 1
                self._heard = True
                return None
            if (msg.seq == self._last_sent and msg.seq <= self._highest_requested and self._sends
                    and self.timer.srtt_s is not None and now_s - self._sends[-1] < self.timer.srtt_s):
                # The vehicle's own re-request of the item we sent less than a round trip ago: it crossed our
                # copy on the way (PX4 re-requests every 250 ms, faster than a 300 ms radio answers). That copy
                # may still arrive; sending another is the needless re-send. If it was lost, the vehicle's next
                # re-request or our own timeout sends it again.
                self.crossed_requests += 1
                self._heard = True
                return None
            if msg.seq == expected:
                self._answered(now_s)  # the answer to our COUNT / last item
            else:
                self._heard = True
            if msg.seq <= self._highest_requested:
                self._out_of_sequence += 1  # a re-request of an earlier item: resend it, it was lost
                self._loss_timer = True
                self._arm(now_s)
            else:
                self._highest_requested = msg.seq
                self._restarted_quiet = False
                self._progress(now_s)
            same = msg.seq == self._last_sent
            self._last_sent = msg.seq
            return self._out((MissionItemMessage(self.items[msg.seq]),), now_s, fresh=not same)
        if isinstance(msg, MissionAck):
            return self._on_ack(msg, now_s)
        return None

    def _on_ack(self, msg: MissionAck, now_s: float) -> tuple[ProtocolMessage, ...] | None:
        self._opaque_id = msg.opaque_id
        if self._last_sent == len(self.items) - 1:
            self._unanswered_copies = max(0, len(self._sends) - 1)  # this ACK answers one copy of the last item
        if msg.result == MissionResult.ACCEPTED:
            if self._highest_requested < len(self.items) - 1:
                # An ACCEPTED before the last item was asked for is never success, read-back or not: the vehicle
                # cannot hold items it never received (or the ACK is a stale one). Keep waiting: the re-sends and
                # the restart from MISSION_COUNT either complete the transfer or end it in TIMEOUT.
                self.early_acks += 1
                return None
            self._answered(now_s)
            self._finish(now_s, True, "ACCEPTED")
            return None
        if msg.result == MissionResult.NO_SPACE and self._last_sent is None:
            self._heard = True
            since = self._no_space_since if self._no_space_since is not None else now_s
            self._no_space_since = since
            if now_s - since + self.config.no_space_retry_s <= self.config.no_space_wait_s:
                # Right after boot ArduPilot says "Only 0 items are supported": wait and try the COUNT again.
                self._progress_s = now_s
                self._loss_timer = False
                self._sends = []
                self.deadline_s = now_s + self.config.no_space_retry_s
                return None
            self._finish(now_s, False, "NO_SPACE", reason=(
                f"NO_SPACE: vehicle has no room for {len(self.items)} items "
                f"(still refused after {self.config.no_space_wait_s:g} s)"))
            return None
        if msg.result == MissionResult.OPERATION_CANCELLED and self._last_sent is not None and self._restarts_left:
            # The vehicle took items, then gave up on us (ArduPilot cancels after ~8 s without a new item: a
            # lossy link, not a refusal). It is alive and answering: start over from MISSION_COUNT with a fresh
            # stall window, if the restart budget allows.
            self._progress_s = now_s
            return self._restart(now_s)
        if msg.result == MissionResult.INVALID_SEQUENCE and (self._last_sent is not None or self.restarts):
            # ArduPilot ACKs INVALID_SEQUENCE for a duplicate item but keeps the transfer open and re-requests
            # the one it wants on its own timer (1 s): it has our item, its request was lost. Wait for that
            # rather than sending the same item again. The stall bound still ends a transfer going nowhere.
            self._heard = True
            self._out_of_sequence += 1
            self._sends = []
            self._loss_timer = False
            self.deadline_s = now_s + max(self.timer.rto_s, VEHICLE_REREQUEST_WAIT_S)
            return None
        item = self.items[self._last_sent] if self._last_sent is not None else None
        reason = _error_reason(msg.result, item)
        if msg.result == MissionResult.ERROR and self._last_sent == len(self.items) - 1:
            self._finish(now_s, False, UNCONFIRMED, seq=self._last_sent, reason=(
                f"{reason}, in answer to the last item: the vehicle had either stored the list already (its "
                f"MISSION_ACK ACCEPTED lost, a later copy of the item answered ERROR) or failed to store it; "
                f"only a read-back tells"))
            return None
        self._finish(now_s, False, result_name(msg.result), seq=self._last_sent, reason=reason)
        return None


class Download(_Transfer):
    """Read the vehicle's `mission_type` list: REQUEST_LIST -> COUNT -> REQUEST_INT k <-> ITEM k -> ACK."""

    kind = "download"

    def __init__(self, mission_type: int, config: TransferConfig | None = None,
                 timer: RoundTripTimer | None = None, stale_acks: int = 0, stale_invalid_sequence: int = 0) -> None:
        """`stale_acks`: ERROR acks still owed to the upload just before (TransferResult.unanswered_copies), to
        be ignored rather than taken for the vehicle refusing this download; `stale_invalid_sequence`: as many
        INVALID_SEQUENCE acks that upload may still be owed (its re-sent and out-of-sequence items)."""
        super().__init__(mission_type, config, timer)
        self._stale_invalid_sequence = max(0, int(stale_invalid_sequence))
        self._count_n: int | None = None
        self._received: list[MissionItem] = []
        self._stale_acks = max(0, int(stale_acks))
        self.stale_acks_ignored = 0
        self.busy_restarts = 0  # downloads asked again because the vehicle was receiving (DENIED / CANCELLED)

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

    def _what_missing(self) -> str:
        return ("no MISSION_COUNT for MISSION_REQUEST_LIST" if self._count_n is None
                else f"no MISSION_ITEM_INT seq {self._expected()} of {self._count_n}")

    def _on(self, msg: ProtocolMessage, now_s: float) -> tuple[ProtocolMessage, ...] | None:
        if isinstance(msg, MissionCount):
            if self._count_n is not None:
                return None  # a duplicate COUNT (our REQUEST_LIST was re-sent): already counting
            self._count_n = msg.count
            self._opaque_id = msg.opaque_id
            self._answered(now_s)
            self._progress(now_s)
            if msg.count == 0:
                return self._complete(now_s)
            return self._out((MissionRequest(0, self.mission_type),), now_s, fresh=True)
        if isinstance(msg, MissionItemMessage):
            if self._count_n is None:
                return None
            if msg.seq != self._expected():
                self._out_of_sequence += 1
                self._heard = True
                if msg.seq > self._expected():
                    self._arm(now_s)
                    return self._out((MissionRequest(self._expected(), self.mission_type),), now_s, fresh=False)
                return None  # a duplicate of one we already have
            self._received.append(msg.item)
            self._answered(now_s)
            self._progress(now_s)
            if len(self._received) == self._count_n:
                return self._complete(now_s)
            return self._out((MissionRequest(self._expected(), self.mission_type),), now_s, fresh=True)
        if (isinstance(msg, MissionAck) and msg.result == MissionResult.INVALID_SEQUENCE
                and self._stale_invalid_sequence > 0):
            # ArduPilot's answer to an out-of-sequence copy of an item of the upload just before, delayed by the
            # link past that upload's ACCEPTED: a download only asks for items 0..count-1, which the vehicle has.
            self._stale_invalid_sequence -= 1
            self.stale_acks_ignored += 1
            self._heard = True
            return None
        if isinstance(msg, MissionAck) and msg.result == MissionResult.ERROR and (self._stale_acks
                                                                                or self._count_n is None):
            # (before its MISSION_COUNT: ArduPilot never answers REQUEST_LIST with ERROR; this is its answer to a
            # copy of our last uploaded item that the link duplicated after the upload ended)
            self._stale_acks = max(0, self._stale_acks - 1)  # ArduPilot's answer to a late copy of our last item
            self.stale_acks_ignored += 1
            self._heard = True
            return None
        busy = (MissionResult.OPERATION_CANCELLED, MissionResult.DENIED)
        if isinstance(msg, MissionAck) and msg.result in busy and self.busy_restarts < MAX_BUSY_RESTARTS:
            # The vehicle is, or was until now, receiving an upload of this list: a late duplicate of our own
            # MISSION_COUNT starts one on ArduPilot after our upload ended; it DENIES downloads meanwhile and
            # cancels that upload after 8 s. Nothing is wrong with the list: ask again, from the start (DENIED:
            # after the vehicle's own retry period; CANCELLED: now).
            self.busy_restarts += 1
            self._count_n, self._received = None, []
            self._heard = True
            self._progress(now_s)
            self._sends, self._loss_timer = [], False
            if msg.result == MissionResult.OPERATION_CANCELLED:
                self._arm(now_s)
                return self._out((MissionRequestList(self.mission_type),), now_s, fresh=True)
            self.deadline_s = now_s + max(self.timer.rto_s, VEHICLE_REREQUEST_WAIT_S)
            return None
        if isinstance(msg, MissionAck) and msg.result != MissionResult.ACCEPTED:
            self._finish(now_s, False, result_name(msg.result), seq=self._timeout_seq(),
                         reason=_error_reason(msg.result, None) + " (during download)")
        return None

    def _complete(self, now_s: float) -> tuple[ProtocolMessage, ...]:
        self._finish(now_s, True, "ACCEPTED", items=tuple(self._received))
        self._sent_count += 1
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
            self._answered(now_s)
            ok = msg.result == MissionResult.ACCEPTED
            self._finish(now_s, ok, result_name(msg.result), reason="" if ok else _error_reason(msg.result, None))
        return None


Transfer = Upload | Download | Clear
