"""Every branch of the ground-side transfer state machines, driven without sockets."""

from __future__ import annotations

import math

import pytest

from gcs_planner.errors import ProtocolError
from gcs_planner.mission.items import Command, Firmware, Frame, MissionItem, MissionResult, MissionType
from gcs_planner.protocol import (
    CANCELLED,
    TIMEOUT,
    Clear,
    Download,
    MissionAck,
    MissionClearAll,
    MissionCount,
    MissionItemMessage,
    MissionRequest,
    MissionRequestList,
    TransferConfig,
    Upload,
    compare_readback,
    strip_vehicle_home,
)
from gcs_planner.protocol.round_trip import RoundTripTimer

M = MissionType.MISSION


def wp(seq: int, z: float = 30.0, mission_type: int = M) -> MissionItem:
    return MissionItem(seq=seq, frame=Frame.GLOBAL_RELATIVE_ALT_INT, command=Command.NAV_WAYPOINT,
                       x=473977000 + seq * 100, y=85456000 + seq * 100, z=z, param4=math.nan,
                       mission_type=mission_type)


def items(n: int, mission_type: int = M) -> tuple[MissionItem, ...]:
    return tuple(wp(k, mission_type=mission_type) for k in range(n))


def test_upload_happy_path_answers_request_int_with_item_int() -> None:
    up = Upload(items(3), M)
    assert up.start(0.0) == (MissionCount(3, M),)
    for k in range(3):
        out = up.receive(MissionRequest(k, M), 0.1 * k)
        assert out == (MissionItemMessage(up.items[k]),)
    assert not up.done
    assert up.receive(MissionAck(MissionResult.ACCEPTED, M, opaque_id=77), 0.5) == ()
    r = up.result
    assert r is not None and r.ok and r.result == "ACCEPTED" and r.opaque_id == 77 and r.count == 3
    assert r.elapsed_s == pytest.approx(0.5)


def test_upload_answers_legacy_mission_request_with_item_int() -> None:
    up = Upload(items(2), M)
    up.start(0.0)
    out = up.receive(MissionRequest(0, M, legacy=True), 0.0)
    assert len(out) == 1 and isinstance(out[0], MissionItemMessage) and out[0].seq == 0


def test_upload_count_timeout_retries_then_gives_up() -> None:
    cfg = TransferConfig(timeout_s=1.5, retries=5)
    up = Upload(items(2), M, cfg)
    up.start(0.0)
    assert up.deadline_s == pytest.approx(1.5)
    assert up.poll(1.0) == ()  # not yet
    sent = 0
    t = 0.0
    while not up.done:
        t = up.deadline_s  # type: ignore[assignment]
        out = up.poll(t)
        sent += len(out)
        assert all(o == MissionCount(2, M) for o in out)
    assert sent == 5
    assert up.result is not None and up.result.result == TIMEOUT and not up.result.ok
    assert up.result.retries == 5 and up.result.seq is None
    assert "no MISSION_REQUEST" in up.result.reason
    assert t == pytest.approx(1.5 * 6)


def measured(rtt_s: float) -> RoundTripTimer:
    """A link timer that has seen one round trip of rtt_s (timeout rtt + 4 x rtt/2 = 3 rtt)."""
    timer = RoundTripTimer()
    timer.sample(rtt_s)
    return timer


def test_upload_item_timeout_resends_last_item_until_the_stall_bound() -> None:
    """Once the vehicle has answered, re-sends follow the link's measured round trip (doubling on each loss, at
    most 4x, at least 8 tries per stall window) and the upload ends only after stall_s without progress, naming
    the item. An upload does not feed
    the timer (the vehicle also asks on its own clock)."""
    up = Upload(items(3), M, TransferConfig(stall_s=5.0, restarts=0), timer=measured(0.1))
    up.start(0.0)
    up.receive(MissionRequest(0, M), 0.1)
    assert up.timer.samples == 1
    assert up.deadline_s == pytest.approx(0.1 + 0.3)  # srtt + 4 rttvar = 0.1 + 4 x 0.05
    waits, t = [], 0.1
    while not up.done:
        nxt = up.deadline_s
        assert nxt is not None
        out = up.poll(nxt)
        waits.append(round(nxt - t, 6))
        t = nxt
        assert out in ((MissionItemMessage(up.items[0]),), ())
    # doubling (at most 4x), but capped so that TRIES_PER_WINDOW (8) tries fit in the 5 s stall window
    assert waits[:4] == [pytest.approx(w) for w in (0.3, 0.6, 0.625, 0.625)]
    assert t == pytest.approx(0.1 + 5.0)  # the stall bound, counted from the last progress
    r = up.result
    assert r is not None and r.result == TIMEOUT and r.seq == 0 and "without progress" in r.reason


def test_upload_stalled_midway_restarts_from_count() -> None:
    up = Upload(items(3), M, TransferConfig(stall_s=2.0, restarts=1), timer=measured(0.01))
    up.start(0.0)
    up.receive(MissionRequest(0, M), 0.0)
    up.receive(MissionRequest(1, M), 0.0)
    out: tuple = ()
    t = 0.0
    while out != (MissionCount(3, M),):  # the vehicle went quiet: item 1 re-sent, then a restart from COUNT
        assert up.deadline_s is not None and not up.done
        t = up.deadline_s
        out = up.poll(t)
    assert t == pytest.approx(1.0)  # after half the stall bound
    for k in range(3):
        assert up.receive(MissionRequest(k, M), t + 0.1) == (MissionItemMessage(up.items[k]),)
    up.receive(MissionAck(MissionResult.ACCEPTED, M), t + 0.2)
    assert up.result is not None and up.result.ok and up.result.restarts == 1


def test_a_vehicle_gone_for_good_mid_upload_fails_at_the_stall_bound_after_one_restart() -> None:
    up = Upload(items(3), M, TransferConfig(stall_s=2.0, restarts=3), timer=measured(0.01))
    up.start(0.0)
    up.receive(MissionRequest(0, M), 0.0)
    sent = []
    while not up.done:
        t = up.deadline_s
        assert t is not None
        sent += up.poll(t)
    r = up.result
    assert r is not None and r.result == TIMEOUT and r.restarts == 1 and r.elapsed_s == pytest.approx(2.0)
    assert sent.count(MissionCount(3, M)) >= 1 and "restart" in r.reason


def test_upload_restart_not_used_for_a_vehicle_that_never_answered() -> None:
    up = Upload(items(2), M, TransferConfig(timeout_s=0.1, retries=1, restarts=3))
    up.start(0.0)
    up.poll(0.1)
    up.poll(0.2)
    assert up.result is not None and up.result.result == TIMEOUT and up.result.restarts == 0


def test_upload_progress_opens_a_fresh_stall_window() -> None:
    up = Upload(items(3), M, TransferConfig(stall_s=3.0, restarts=0), timer=measured(0.01))
    up.start(0.0)
    up.receive(MissionRequest(0, M), 0.01)
    while up.deadline_s is not None and up.deadline_s < 2.9:  # item 0 re-sent meanwhile
        up.poll(up.deadline_s)
    up.receive(MissionRequest(1, M), 2.9)  # progress just inside the window
    while not up.done:
        t = up.deadline_s
        assert t is not None
        assert t <= 5.9 + 1e-9
        up.poll(t)
    r = up.result
    assert r is not None and r.result == TIMEOUT and r.seq == 1
    assert r.elapsed_s == pytest.approx(2.9 + 3.0)  # 3 s after the progress at 2.9, not after the start


def test_a_vehicle_re_requesting_the_same_item_forever_is_no_progress() -> None:
    """Each re-request is answered (spec) but does not extend the stall window: the deadline stays capped."""
    up = Upload(items(3), M, TransferConfig(stall_s=2.0, restarts=0), timer=measured(0.01))
    up.start(0.0)
    up.receive(MissionRequest(0, M), 0.01)
    t = 0.01
    while not up.done and t < 10:
        t += 0.05
        if up.deadline_s is not None and t >= up.deadline_s:
            up.poll(t)
        else:
            assert up.receive(MissionRequest(0, M), t) == (MissionItemMessage(up.items[0]),)
    assert up.result is not None and up.result.result == TIMEOUT and t == pytest.approx(2.01, abs=0.06)


def test_first_exchange_on_an_unmeasured_link_keeps_the_spec_timeout_and_retries() -> None:
    up = Upload(items(2), M)
    up.start(0.0)
    times = []
    while not up.done:
        t = up.deadline_s
        assert t is not None
        times.append(t)
        up.poll(t)
    assert times == [pytest.approx(1.5 * k) for k in range(1, 7)]  # 5 retries 1.5 s apart, then TIMEOUT at 9 s
    assert up.result is not None and "within 1.5 s after 5 retries" in up.result.reason


def test_shared_timer_measured_elsewhere_sets_the_first_timeout() -> None:
    timer = measured(0.02)
    up = Upload(items(2), M, timer=timer)
    up.start(0.0)
    assert up.deadline_s == pytest.approx(timer.rto_s) and timer.rto_s == pytest.approx(0.06)


def test_download_feeds_the_timer_and_an_upload_does_not() -> None:
    d = Download(M)
    d.start(0.0)
    d.receive(MissionCount(1, M), 0.04)
    d.receive(MissionItemMessage(wp(0)), 0.07)
    assert d.result is not None and d.result.ok
    assert d.timer.samples == 2 and d.timer.srtt_s == pytest.approx(0.04 * 7 / 8 + 0.03 / 8)
    up = Upload(items(1), M, timer=d.timer)
    up.start(1.0)
    up.receive(MissionRequest(0, M), 1.5)  # may be the vehicle's own re-request: no sample
    assert up.timer.samples == 2


def test_invalid_sequence_waits_for_the_vehicles_own_re_request() -> None:
    """ArduPilot's INVALID_SEQUENCE for a re-sent item means it has the item and its request was lost: the next
    re-send waits for its re-request (1 s) instead of hammering the same item."""
    from gcs_planner.protocol.transfer import VEHICLE_REREQUEST_WAIT_S

    up = Upload(items(3), M, timer=measured(0.002))
    up.start(0.0)
    up.receive(MissionRequest(0, M), 0.001)
    up.receive(MissionRequest(1, M), 0.002)
    t = up.deadline_s
    assert t is not None and up.poll(t) == (MissionItemMessage(up.items[1]),)  # request 2 was lost
    up.receive(MissionAck(MissionResult.INVALID_SEQUENCE, M), t + 0.001)
    assert up.deadline_s == pytest.approx(t + 0.001 + VEHICLE_REREQUEST_WAIT_S)
    assert not up.done
    assert up.receive(MissionRequest(2, M), t + 1.0) == (MissionItemMessage(up.items[2]),)


@pytest.mark.parametrize("code", [MissionResult.INVALID_PARAM7, MissionResult.UNSUPPORTED, MissionResult.DENIED,
                                  MissionResult.ERROR, MissionResult.UNSUPPORTED_FRAME])
def test_upload_stops_on_error_ack_naming_result_and_item(code: MissionResult) -> None:
    up = Upload(items(4), M)
    up.start(0.0)
    up.receive(MissionRequest(0, M), 0.0)
    up.receive(MissionRequest(1, M), 0.0)
    up.receive(MissionAck(code, M), 0.1)
    r = up.result
    assert r is not None and not r.ok and r.result == code.name and r.seq == 1
    assert code.name in r.reason and "seq 1 NAV_WAYPOINT" in r.reason
    assert up.receive(MissionRequest(2, M), 0.2) == ()  # finished: nothing more is sent


def test_upload_no_space_after_boot_is_waited_out() -> None:
    cfg = TransferConfig(timeout_s=1.5, retries=5, no_space_wait_s=3.0, no_space_retry_s=0.5)
    up = Upload(items(2), M, cfg)
    up.start(0.0)
    assert up.receive(MissionAck(MissionResult.NO_SPACE, M), 0.01) == ()
    assert up.deadline_s == pytest.approx(0.51)
    assert up.poll(0.51) == (MissionCount(2, M),)
    up.receive(MissionAck(MissionResult.NO_SPACE, M), 0.52)
    assert up.poll(1.02) == (MissionCount(2, M),)
    # the vehicle is ready now
    assert up.receive(MissionRequest(0, M), 1.03) == (MissionItemMessage(up.items[0]),)
    up.receive(MissionRequest(1, M), 1.04)
    up.receive(MissionAck(MissionResult.ACCEPTED, M), 1.05)
    assert up.result is not None and up.result.ok


def test_upload_no_space_beyond_bound_fails() -> None:
    cfg = TransferConfig(no_space_wait_s=1.0, no_space_retry_s=0.5)
    up = Upload(items(2), M, cfg)
    up.start(0.0)
    t = 0.0
    for _ in range(10):
        up.receive(MissionAck(MissionResult.NO_SPACE, M), t)
        if up.done:
            break
        t = up.deadline_s  # type: ignore[assignment]
        up.poll(t)
    r = up.result
    assert r is not None and r.result == "NO_SPACE" and not r.ok and "no room for 2 items" in r.reason
    assert t <= 1.0 + 1e-9


def test_upload_no_space_mid_transfer_is_an_error() -> None:
    up = Upload(items(3), M)
    up.start(0.0)
    up.receive(MissionRequest(0, M), 0.0)
    up.receive(MissionAck(MissionResult.NO_SPACE, M), 0.1)
    assert up.result is not None and up.result.result == "NO_SPACE" and up.result.seq == 0


def test_upload_out_of_sequence_rerequest_is_answered_and_out_of_range_ignored() -> None:
    up = Upload(items(3), M)
    up.start(0.0)
    up.receive(MissionRequest(0, M), 0.0)
    up.receive(MissionRequest(1, M), 0.0)
    assert up.receive(MissionRequest(0, M), 0.0) == (MissionItemMessage(up.items[0]),)  # re-request
    assert up.receive(MissionRequest(7, M), 0.0) == ()
    assert up.ignored_requests == 1
    up.receive(MissionRequest(2, M), 0.0)
    up.receive(MissionAck(MissionResult.ACCEPTED, M), 0.0)
    assert up.result is not None and up.result.ok and up.result.out_of_sequence == 1


def test_upload_invalid_sequence_ack_mid_transfer_keeps_waiting() -> None:
    up = Upload(items(2), M)
    up.start(0.0)
    up.receive(MissionRequest(0, M), 0.0)
    up.receive(MissionAck(MissionResult.INVALID_SEQUENCE, M), 0.1)
    assert not up.done
    up.receive(MissionRequest(1, M), 0.2)
    up.receive(MissionAck(MissionResult.ACCEPTED, M), 0.3)
    assert up.result is not None and up.result.ok


def test_upload_ignores_other_mission_types() -> None:
    up = Upload(items(1, MissionType.FENCE), MissionType.FENCE)
    assert up.start(0.0) == (MissionCount(1, MissionType.FENCE),)
    assert up.receive(MissionRequest(0, M), 0.0) == ()
    assert up.receive(MissionAck(MissionResult.ERROR, M), 0.0) == ()
    assert not up.done
    assert up.receive(MissionRequest(0, MissionType.FENCE), 0.0)


def test_upload_cancel_sends_cancelled_ack() -> None:
    up = Upload(items(2), M)
    up.start(0.0)
    assert up.cancel(0.1) == (MissionAck(MissionResult.OPERATION_CANCELLED, M),)
    assert up.result is not None and up.result.result == CANCELLED
    assert up.cancel(0.2) == ()


def test_upload_rejects_misnumbered_items_and_double_start() -> None:
    with pytest.raises(ProtocolError, match="seq"):
        Upload((wp(1),), M)
    with pytest.raises(ProtocolError, match="mission type"):
        Upload((wp(0, mission_type=MissionType.RALLY),), M)
    up = Upload(items(1), M)
    up.start(0.0)
    with pytest.raises(ProtocolError, match="already started"):
        up.start(0.0)


def test_empty_upload_is_accepted_on_ack() -> None:
    up = Upload((), M)
    assert up.start(0.0) == (MissionCount(0, M),)
    up.receive(MissionAck(MissionResult.ACCEPTED, M), 0.1)
    assert up.result is not None and up.result.ok


def test_download_happy_path_and_opaque_id() -> None:
    d = Download(M)
    assert d.start(0.0) == (MissionRequestList(M),)
    assert d.receive(MissionCount(2, M, opaque_id=1234), 0.1) == (MissionRequest(0, M),)
    assert d.receive(MissionItemMessage(wp(0)), 0.2) == (MissionRequest(1, M),)
    assert d.receive(MissionItemMessage(wp(1)), 0.3) == (MissionAck(MissionResult.ACCEPTED, M),)
    r = d.result
    assert r is not None and r.ok and r.items == (wp(0), wp(1)) and r.opaque_id == 1234


def test_download_empty_list() -> None:
    d = Download(MissionType.RALLY)
    d.start(0.0)
    assert d.receive(MissionCount(0, MissionType.RALLY), 0.0) == (MissionAck(0, MissionType.RALLY),)
    assert d.result is not None and d.result.ok and d.result.items == ()


def test_download_out_of_sequence_item_dropped_and_expected_rerequested() -> None:
    d = Download(M)
    d.start(0.0)
    d.receive(MissionCount(3, M), 0.0)
    d.receive(MissionItemMessage(wp(0)), 0.0)
    assert d.receive(MissionItemMessage(wp(2)), 0.0) == (MissionRequest(1, M),)
    assert d.receive(MissionItemMessage(wp(0)), 0.0) == ()  # duplicate: dropped quietly
    d.receive(MissionItemMessage(wp(1)), 0.0)
    d.receive(MissionItemMessage(wp(2)), 0.0)
    assert d.result is not None and d.result.ok and [i.seq for i in d.result.items] == [0, 1, 2]
    assert d.result.out_of_sequence == 2


def test_download_timeouts_rerequest_then_fail() -> None:
    d = Download(M, TransferConfig(timeout_s=0.5, retries=2, stall_s=1.0))
    d.start(0.0)
    assert d.poll(0.5) == (MissionRequestList(M),)
    d.receive(MissionCount(2, M), 0.6)  # answers one of two copies: no sample (Karn), but progress
    assert d.timer.samples == 0
    d.receive(MissionCount(2, M), 0.61)  # duplicate COUNT ignored
    sent = []
    while not d.done:
        t = d.deadline_s
        assert t is not None
        sent += d.poll(t)
    assert sent and all(m == MissionRequest(0, M) for m in sent)
    r = d.result
    assert r is not None and r.result == TIMEOUT and r.seq == 0 and "seq 0 of 2" in r.reason
    assert r.elapsed_s == pytest.approx(0.6 + d.stall_bound_s)


def test_download_error_ack_from_vehicle() -> None:
    d = Download(M)
    d.start(0.0)
    d.receive(MissionAck(MissionResult.UNSUPPORTED, M), 0.1)  # (DENIED / CANCELLED: the vehicle is busy, asked again)
    assert d.result is not None and d.result.result == "UNSUPPORTED" and not d.result.ok


def test_clear_ok_error_and_timeout() -> None:
    c = Clear(MissionType.FENCE)
    assert c.start(0.0) == (MissionClearAll(MissionType.FENCE),)
    c.receive(MissionAck(0, MissionType.FENCE), 0.1)
    assert c.result is not None and c.result.ok
    c = Clear(M)
    c.start(0.0)
    c.receive(MissionAck(MissionResult.DENIED, M), 0.1)
    assert c.result is not None and c.result.result == "DENIED"
    c = Clear(M, TransferConfig(timeout_s=0.1, retries=0))
    c.start(0.0)
    c.poll(0.1)
    assert c.result is not None and c.result.result == TIMEOUT


def test_config_validation() -> None:
    with pytest.raises(ProtocolError):
        TransferConfig(timeout_s=0)
    with pytest.raises(ProtocolError):
        TransferConfig(retries=-1)
    with pytest.raises(ProtocolError):
        TransferConfig(restarts=-1)
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ProtocolError):
            TransferConfig(stall_s=bad)


def test_readback_equal_modulo_home_and_frame_renumbering() -> None:
    sent = items(3)
    home = MissionItem(seq=0, frame=Frame.GLOBAL, command=Command.NAV_WAYPOINT, x=1, y=2, z=500.0)
    got = (home,) + tuple(MissionItem(**{**it.__dict__, "seq": it.seq + 1, "frame": Frame.GLOBAL_RELATIVE_ALT})
                          for it in sent)
    stripped = strip_vehicle_home(got, Firmware.ARDUPILOT, M)
    assert [i.seq for i in stripped] == [0, 1, 2]
    assert compare_readback(sent, stripped) is None
    assert strip_vehicle_home(got, Firmware.PX4, M) == got
    assert strip_vehicle_home(got, Firmware.ARDUPILOT, MissionType.FENCE) == got


def test_readback_mismatch_is_reported() -> None:
    sent = items(3)
    changed = (sent[0], MissionItem(**{**sent[1].__dict__, "z": 45.0}), sent[2])
    m = compare_readback(sent, changed)
    assert m is not None and m.seq == 1 and "seq 1 NAV_WAYPOINT" in m.reason
    m = compare_readback(sent, sent[:2])
    assert m is not None and m.seq == 2 and "2 items, 3 were sent" in m.reason


def test_a_late_copy_of_a_request_for_an_earlier_item_is_not_answered() -> None:
    """Found by the 20-run benchmark (200 ms latency, duplication): a copy of the vehicle's request for item 6
    arrived after its request for 7; answering it sent item 6 to an ArduPilot that had completed, whose ERROR
    then failed the upload. A vehicle only asks again for its current item, or for item 0 when it starts over."""
    up = Upload(items(8), M, TransferConfig(), timer=measured(0.3))
    up.start(0.0)
    t = 0.0
    for k in range(8):
        t += 0.3
        assert up.receive(MissionRequest(k, M), t) == (MissionItemMessage(up.items[k]),)
    assert up.receive(MissionRequest(6, M), t + 0.05) == ()  # the link's late copy: nothing sent
    assert up.stale_requests == 1 and not up.done
    assert up.receive(MissionRequest(7, M), t + 2.0) == (MissionItemMessage(up.items[7]),)  # its re-request: sent
    assert up.receive(MissionRequest(0, M), t + 2.1) == (MissionItemMessage(up.items[0]),)  # starting over: sent
    up.receive(MissionAck(MissionResult.INVALID_SEQUENCE, M), t + 2.2)
    assert not up.done


def test_a_download_ignores_invalid_sequence_answers_owed_to_the_upload_before() -> None:
    """ArduPilot answers an out-of-sequence copy of an uploaded item with INVALID_SEQUENCE; delayed by the link
    past the upload's ACCEPTED it reached the read-back, which failed. Owed ones (budget from the upload) are
    ignored; beyond the budget INVALID_SEQUENCE is the vehicle's answer again."""
    down = Download(M, TransferConfig(), timer=measured(0.3), stale_invalid_sequence=1)
    down.start(0.0)
    down.receive(MissionCount(2, M), 0.3)
    down.receive(MissionAck(MissionResult.INVALID_SEQUENCE, M), 0.4)
    assert not down.done and down.stale_acks_ignored == 1
    down.receive(MissionItemMessage(wp(0)), 0.6)
    down.receive(MissionItemMessage(wp(1)), 0.9)
    assert down.done and down.result is not None and down.result.ok and len(down.result.items) == 2
    strict = Download(M, TransferConfig(), timer=measured(0.3))
    strict.start(0.0)
    strict.receive(MissionCount(2, M), 0.3)
    strict.receive(MissionAck(MissionResult.INVALID_SEQUENCE, M), 0.4)
    assert strict.done and strict.result is not None and strict.result.result == "INVALID_SEQUENCE"
