"""How long to wait for a vehicle's answer: a retransmission timer per link, as TCP computes it (RFC 6298).

Radios differ by three orders of magnitude (loopback ~1 ms, a 57600-baud SiK radio 100-300 ms, a relayed link
seconds), so no fixed timeout suits them all: a fixed 1.5 s wastes 1.5 s per lost packet on a fast link and
re-sends everything on a slow one. The timer learns each link's round trip from request/answer pairs:

    srtt <- R, rttvar <- R/2                          (first sample)
    rttvar <- 3/4 rttvar + 1/4 |srtt - R|             (later samples, in this order)
    srtt <- 7/8 srtt + 1/8 R
    rto = clamp(srtt + max(granularity, 4 rttvar), floor, ceiling)

Before any sample the timeout is the mission protocol's 1500 ms. Each timeout doubles it until a fresh sample
arrives (RFC 6298 5.5-5.7), but at most 4x: on a radio, loss is noise, not congestion, and at 30 % loss each way
half the exchanges fail, so an unbounded doubling would leave whole seconds between tries. Only exchanges
answered without a re-send are sampled (Karn's algorithm: the answer to a re-sent message cannot say which copy
it answers), with two exceptions: an answer that comes back sooner than half the fastest round trip seen after a
re-send answers an earlier copy (the re-send was spurious, as Eifel detects it: sample the copy before; only on
links slower than EIFEL_MIN_RTT_S, where half a round trip is well above a ground station's scheduling jitter: on
loopback such a rule mistakes quick answers to the latest copy for late ones and feeds the timeout into its own
estimate, which then runs away), and after
AMBIGUOUS_LIMIT answers in a row that all needed re-sends, the time since the latest copy is taken (exact when
it answers that copy, as on a lossy link; a lower bound otherwise), so a timer whose estimate is far too low
(the latency jumped) cannot stay stuck re-sending everything: each such sample moves it up.
One timer serves all of a vehicle's exchanges (transfers, commands, parameters), so what a mission upload learns,
the fleet start uses.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from gcs_planner.errors import ProtocolError

INITIAL_TIMEOUT_S = 1.5  # the mission protocol's default, used until the link has been measured
FLOOR_S = 0.02  # below this a busy ground station's own scheduling jitter looks like loss
CEILING_S = 10.0
GRANULARITY_S = 0.005
MAX_BACKOFF = 2  # doublings: the timeout grows at most 4x on consecutive losses
AMBIGUOUS_LIMIT = 8
# a wait that gives up after W seconds re-sends at least every W / 8 (on a 300 ms link with 10 % loss each way,
# 19 % of exchanges fail: 6 tries in a 10 s window failed once in 22 000 downloaded items, 9 tries make it 1 in 3M)
TRIES_PER_WINDOW = 8
# Below this fastest round trip an answer "sooner than half of it" is the scheduling jitter of a fast link, not an
# answer to an earlier copy: the Eifel exception is used only on links slower than this.
EIFEL_MIN_RTT_S = 2 * FLOOR_S


@dataclass
class RoundTripTimer:
    """The retransmission timeout (s) of one link; fed with measured round trips and timeouts."""

    initial_s: float = INITIAL_TIMEOUT_S
    floor_s: float = FLOOR_S
    ceiling_s: float = CEILING_S
    srtt_s: float | None = None
    rttvar_s: float = 0.0
    backoff: int = 0
    samples: int = 0
    timeouts: int = 0
    ambiguous: int = 0  # answers in a row that needed re-sends (no clean sample)
    min_rtt_s: float | None = None  # the fastest round trip seen: no answer can beat it by much
    history: list[float] = field(default_factory=list, repr=False)  # the last samples, for reports

    def __post_init__(self) -> None:
        if not 0 < self.floor_s <= self.ceiling_s:
            raise ProtocolError(f"round-trip timer: need 0 < floor ({self.floor_s}) <= ceiling ({self.ceiling_s})")
        if not self.initial_s > 0:
            raise ProtocolError(f"round-trip timer: initial timeout must be > 0 s, got {self.initial_s}")

    @property
    def measured(self) -> bool:
        return self.srtt_s is not None

    @property
    def base_s(self) -> float:
        """The timeout without backoff."""
        if self.srtt_s is None:
            return self.initial_s
        rto = self.srtt_s + max(GRANULARITY_S, 4.0 * self.rttvar_s)
        return min(self.ceiling_s, max(self.floor_s, rto))

    @property
    def rto_s(self) -> float:
        """How long to wait for an answer now (s)."""
        return min(max(self.ceiling_s, self.initial_s), self.base_s * 2.0 ** self.backoff)

    def resend_s(self, window_s: float) -> float:
        """How long to wait before re-sending within a wait that gives up after window_s: the timeout, but never
        so long that fewer than TRIES_PER_WINDOW tries fit in the window (backoff must not spend the patience),
        and never less than the timeout without backoff (a copy sooner than the answer can come is needless)."""
        return max(1e-3, min(self.rto_s, max(window_s / TRIES_PER_WINDOW, self.base_s)))

    def sample(self, rtt_s: float) -> None:
        """A round trip measured on an exchange answered without a re-send."""
        if not rtt_s >= 0:  # NaN or negative: a clock problem, not a measurement
            return
        if self.srtt_s is None:
            self.srtt_s, self.rttvar_s = rtt_s, rtt_s / 2.0
        else:
            self.rttvar_s = 0.75 * self.rttvar_s + 0.25 * abs(self.srtt_s - rtt_s)
            self.srtt_s = 0.875 * self.srtt_s + 0.125 * rtt_s
        self.backoff = 0
        self.ambiguous = 0
        self.min_rtt_s = rtt_s if self.min_rtt_s is None else min(self.min_rtt_s, rtt_s)
        self.samples += 1
        self.history.append(rtt_s)
        del self.history[:-32]

    def answered(self, elapsed_s: list[float]) -> None:
        """An exchange got its answer; elapsed_s[i] is the time since its i-th copy was sent (oldest first)."""
        if not elapsed_s:
            return
        if len(elapsed_s) == 1:
            self.sample(elapsed_s[0])
        elif (self.min_rtt_s is not None and self.min_rtt_s >= EIFEL_MIN_RTT_S
              and elapsed_s[-1] < 0.5 * self.min_rtt_s):
            self.sample(elapsed_s[-2])  # faster than any round trip seen: it answers the copy before
        else:
            self.ambiguous += 1
            if self.ambiguous >= AMBIGUOUS_LIMIT:
                self.sample(elapsed_s[-1])

    def alive(self) -> None:
        """An answer that is no sample (the vehicle may have sent it on its own timer): the link works at this
        pace, so the backoff goes; the estimate stays."""
        self.backoff = 0

    def timed_out(self) -> None:
        """No answer within rto_s: wait twice as long next time, until a fresh sample."""
        self.timeouts += 1
        self.backoff = min(self.backoff + 1, MAX_BACKOFF)

    def describe(self) -> str:
        if self.srtt_s is None:
            return f"round trip not measured yet (timeout {self.rto_s * 1000:.0f} ms)"
        return (f"round trip {self.srtt_s * 1000:.0f} +/- {self.rttvar_s * 1000:.0f} ms, timeout "
                f"{self.rto_s * 1000:.0f} ms")
