"""The link timer (RFC 6298 with Karn's rule, a bounded backoff and Eifel-style spurious re-send detection)."""

from __future__ import annotations

import math

import pytest

from gcs_planner.errors import ProtocolError
from gcs_planner.protocol.round_trip import (
    AMBIGUOUS_LIMIT,
    CEILING_S,
    FLOOR_S,
    INITIAL_TIMEOUT_S,
    TRIES_PER_WINDOW,
    RoundTripTimer,
)


def test_unmeasured_timer_uses_the_spec_timeout_and_backs_off() -> None:
    t = RoundTripTimer()
    assert not t.measured and t.rto_s == INITIAL_TIMEOUT_S == 1.5
    t.timed_out()
    assert t.rto_s == 3.0
    t.timed_out()
    t.timed_out()  # at most 4x
    assert t.rto_s == 6.0 and t.timeouts == 3


def test_rfc6298_smoothing() -> None:
    t = RoundTripTimer()
    t.sample(0.2)
    assert (t.srtt_s, t.rttvar_s) == (0.2, 0.1)
    assert t.rto_s == pytest.approx(0.2 + 4 * 0.1)
    t.sample(0.4)  # rttvar first, with the old srtt
    assert t.rttvar_s == pytest.approx(0.75 * 0.1 + 0.25 * 0.2)
    assert t.srtt_s == pytest.approx(0.875 * 0.2 + 0.125 * 0.4)
    assert t.rto_s == pytest.approx(t.srtt_s + 4 * t.rttvar_s)


def test_floor_ceiling_and_a_sample_clears_the_backoff() -> None:
    t = RoundTripTimer()
    t.sample(0.001)
    assert t.rto_s == FLOOR_S
    t.timed_out()
    assert t.rto_s == 2 * FLOOR_S
    t.sample(0.001)
    assert t.backoff == 0 and t.rto_s == FLOOR_S
    slow = RoundTripTimer()
    slow.sample(30.0)
    assert slow.rto_s == CEILING_S
    slow.timed_out()
    assert slow.rto_s == CEILING_S


def test_converges_on_a_steady_link_and_follows_a_slower_one() -> None:
    t = RoundTripTimer()
    for _ in range(50):
        t.sample(0.300)
    assert t.srtt_s == pytest.approx(0.3, rel=1e-3) and t.rto_s < 0.32
    for _ in range(50):
        t.sample(0.900)
    assert t.srtt_s == pytest.approx(0.9, rel=0.01)


def test_karn_rule_ambiguous_answers_are_not_sampled() -> None:
    t = RoundTripTimer()
    t.sample(0.1)
    t.answered([0.35, 0.15])  # answered after a re-send: which copy? not sampled
    assert t.samples == 1 and t.ambiguous == 1
    t.answered([0.12])  # sent once: sampled, the streak ends
    assert t.samples == 2 and t.ambiguous == 0


def test_an_answer_faster_than_any_round_trip_reveals_a_spurious_resend() -> None:
    t = RoundTripTimer()
    t.sample(0.2)
    t.answered([0.25, 0.01])  # 10 ms after the re-send, but no round trip is under 200 ms: the first copy's
    assert t.samples == 2 and t.history[-1] == pytest.approx(0.25)


def test_on_a_fast_link_a_quick_answer_after_a_resend_is_not_taken_for_a_late_one() -> None:
    """Loopback answers in about a millisecond, with jitter of the same size: an answer 0.3 ms after a re-send
    may well answer that copy. Taking it for the answer to the copy before would sample the timeout itself, and
    at 30 % loss the estimate then feeds on itself up to the ceiling (seen in the reliability benchmark)."""
    t = RoundTripTimer()
    for _ in range(5):
        t.sample(0.001)
    for _ in range(30):  # a lossy stretch: each exchange needed a re-send, answered 0.3 ms after it
        t.timed_out()
        t.answered([t.rto_s + 0.0003, 0.0003])
    assert t.srtt_s is not None and t.srtt_s < 0.005, t.describe()  # the old rule: 9.6 s, the ceiling
    assert t.rto_s <= 4 * 2 * FLOOR_S


def test_resend_interval_leaves_room_for_several_tries_in_a_window() -> None:
    # a 300 ms radio (as the 200 ms-latency benchmark): backed off, the timeout would leave ~6 tries in 10 s,
    # which failed once in 22 000 items at 10 % loss each way; at least TRIES_PER_WINDOW fit now
    t = RoundTripTimer()
    for _ in range(20):
        t.sample(0.35)
    for _ in range(5):
        t.timed_out()
    assert t.rto_s > 10.0 / TRIES_PER_WINDOW  # backed off
    assert t.resend_s(10.0) == pytest.approx(10.0 / TRIES_PER_WINDOW) and TRIES_PER_WINDOW >= 8
    assert t.resend_s(100.0) == pytest.approx(t.rto_s)
    # but never sooner than the timeout without backoff: a copy before the answer can come is needless
    slow = RoundTripTimer()
    slow.sample(2.0)
    for _ in range(5):
        slow.timed_out()
    assert slow.resend_s(10.0) == pytest.approx(slow.base_s) and slow.base_s > 10.0 / TRIES_PER_WINDOW


def test_a_stuck_timer_unsticks_after_a_streak_of_ambiguous_answers() -> None:
    """The latency jumped far above the estimate: every message is re-sent before its answer, so Karn's rule
    alone would never sample again. After AMBIGUOUS_LIMIT such answers the time since the latest copy is taken."""
    t = RoundTripTimer()
    for _ in range(10):
        t.sample(0.05)
    before = t.rto_s
    for _ in range(AMBIGUOUS_LIMIT * 3):
        t.answered([2.0, 1.8, 1.4])
    assert t.samples > 10 and t.rto_s > 4 * before


def test_alive_drops_the_backoff_but_keeps_the_estimate() -> None:
    t = RoundTripTimer()
    t.sample(0.1)
    t.timed_out()
    t.alive()
    assert t.backoff == 0 and t.samples == 1


def test_bad_samples_and_settings() -> None:
    t = RoundTripTimer()
    for bad in (math.nan, -1.0):
        t.sample(bad)
    assert not t.measured
    with pytest.raises(ProtocolError):
        RoundTripTimer(floor_s=0.0)
    with pytest.raises(ProtocolError):
        RoundTripTimer(floor_s=2.0, ceiling_s=1.0)
    with pytest.raises(ProtocolError):
        RoundTripTimer(initial_s=0.0)
