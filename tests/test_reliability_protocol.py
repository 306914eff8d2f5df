"""Protocol-core reliability branches found by the fault benchmark (sans-I/O: no sockets, simulated time).

At 30 % loss each way an ArduPilot vehicle sometimes hears nothing for 8 s mid-upload and cancels its side
(MISSION_ACK OPERATION_CANCELLED). After progress that is a link failure, not a refusal: the upload starts over
from MISSION_COUNT (within the restart budget) instead of failing; a cancel before any progress, or with no
restarts left, still ends the transfer with the vehicle's result.
"""

from __future__ import annotations

from gcs_planner.link.driver import _default_bound
from gcs_planner.mission.items import MissionResult
from gcs_planner.protocol.messages import MissionAck, MissionCount, MissionItemMessage, MissionRequest
from gcs_planner.protocol.transfer import TransferConfig, Upload
from gcs_planner.service.backend import NativeBackend
from gcs_planner.service.results import UploadOptions
from gcs_planner.service.upload_bench import bench_mission

M = 0
CANCEL = MissionAck(MissionResult.OPERATION_CANCELLED, M)


def _upload(n: int = 5, restarts: int = 1) -> Upload:
    return Upload(bench_mission(n), M, TransferConfig(timeout_s=0.5, retries=3, restarts=restarts))


def test_vehicle_cancel_after_progress_restarts_from_count() -> None:
    up = _upload()
    assert up.start(0.0) == (MissionCount(5, M),)
    for k in range(3):
        assert up.receive(MissionRequest(k, M), 0.1 * k) == (MissionItemMessage(up.items[k]),)
    assert up.receive(CANCEL, 8.5) == (MissionCount(5, M),)  # the vehicle gave up on a lossy link: start over
    assert not up.done
    for k in range(5):
        assert up.receive(MissionRequest(k, M), 9.0) == (MissionItemMessage(up.items[k]),)
    up.receive(MissionAck(MissionResult.ACCEPTED, M), 9.1)
    assert up.result is not None and up.result.ok and up.result.restarts == 1


def test_vehicle_cancel_with_no_restart_left_or_no_progress_ends_the_upload() -> None:
    up = _upload(restarts=0)
    up.start(0.0)
    up.receive(MissionRequest(0, M), 0.1)
    up.receive(CANCEL, 8.5)
    assert up.result is not None and not up.result.ok and up.result.result == "OPERATION_CANCELLED"
    fresh = _upload()
    fresh.start(0.0)
    fresh.receive(CANCEL, 0.1)  # cancelled before asking for anything: the vehicle's answer stands
    assert fresh.result is not None and fresh.result.result == "OPERATION_CANCELLED"


def test_transfer_bound_grows_with_the_stall_time() -> None:
    """--stall-s is the operator's patience: the hard cap on a transfer follows it (and every restart)."""
    default = NativeBackend([], UploadOptions())._config()
    patient = NativeBackend([], UploadOptions(stall_s=30.0))._config()
    assert default.restarts >= 1 and patient.stall_s == 30.0
    items = bench_mission(100)
    base, longer = _default_bound(Upload(items, M, default)), _default_bound(Upload(items, M, patient))
    assert longer >= base + (1 + default.restarts) * (30.0 - default.stall_s)


def test_invalid_sequence_after_a_restart_keeps_waiting() -> None:
    """After starting over, a stale item of the abandoned round still in flight makes ArduPilot ACK
    INVALID_SEQUENCE: that never refuses our COUNT, so the upload waits on (bounded by its stall time)."""
    up = Upload(bench_mission(3), M, TransferConfig(timeout_s=0.5, retries=3, stall_s=2.0, restarts=1))
    up.start(0.0)
    up.receive(MissionRequest(0, M), 0.1)
    restarted_at = None
    for k in range(1, 40):  # the vehicle went quiet after progress: re-sends, then a restart from COUNT
        t = 0.1 + 0.05 * k
        if MissionCount(3, M) in up.poll(t):
            restarted_at = t
            break
    assert restarted_at is not None and restarted_at >= 0.1 + up.stall_bound_s / 2 - 0.05 and not up.done
    up.receive(MissionAck(MissionResult.INVALID_SEQUENCE, M), restarted_at + 0.1)
    assert not up.done
    for k in range(3):
        up.receive(MissionRequest(k, M), restarted_at + 0.2)
    up.receive(MissionAck(MissionResult.ACCEPTED, M), restarted_at + 0.3)
    assert up.result is not None and up.result.ok and up.result.restarts == 1


def test_error_in_answer_to_the_last_item_is_unconfirmed_not_a_refusal() -> None:
    """ArduPilot answers ERROR to an item it gets while not receiving, e.g. our re-sent last item after its
    ACCEPTED was lost: the upload's outcome is then unknown (UNCONFIRMED, never ok) and the read-back decides.
    An ERROR for any earlier item is the vehicle's refusal."""
    from gcs_planner.protocol.transfer import UNCONFIRMED

    up = _upload(n=3)
    up.start(0.0)
    for k in range(3):
        up.receive(MissionRequest(k, M), 0.1 * (k + 1))
    up.receive(MissionAck(MissionResult.ERROR, M), 1.0)
    assert up.result is not None and not up.result.ok and up.result.result == UNCONFIRMED
    assert up.result.seq == 2 and "read-back" in up.result.reason
    mid = _upload(n=3)
    mid.start(0.0)
    mid.receive(MissionRequest(0, M), 0.1)
    mid.receive(MissionAck(MissionResult.ERROR, M), 0.2)
    assert mid.result is not None and mid.result.result == "ERROR" and mid.result.seq == 0


def test_late_answers_to_a_resent_last_item_do_not_fail_the_read_back() -> None:
    """The last item went out twice (its answer was slow); the first copy's ACCEPTED ends the upload and the
    second copy's answer (ArduPilot: ERROR, the transfer being over) arrives during the read-back of the same
    list. The read-back knows one such answer is owed and ignores it; a second ERROR is the vehicle's refusal."""
    from gcs_planner.protocol.messages import MissionItemMessage as Item
    from gcs_planner.protocol.transfer import Download

    up = _upload(n=2)
    up.start(0.0)
    up.receive(MissionRequest(0, M), 0.1)
    up.receive(MissionRequest(1, M), 0.2)
    assert up.poll(0.2 + 0.5) == (Item(up.items[1]),)  # our timeout: the last item again
    up.receive(MissionAck(MissionResult.ACCEPTED, M), 0.75)
    assert up.result is not None and up.result.ok and up.result.unanswered_copies == 1
    down = Download(M, TransferConfig(timeout_s=0.5, retries=3), stale_acks=up.result.unanswered_copies)
    down.start(1.0)
    down.receive(MissionAck(MissionResult.ERROR, M), 1.01)  # the late answer to the second copy
    assert not down.done and down.stale_acks_ignored == 1
    down.receive(MissionAck(MissionResult.ERROR, M), 1.02)  # before the COUNT: also a late one (link duplicate)
    assert not down.done and down.stale_acks_ignored == 2
    down.receive(MissionCount(2, M), 1.03)
    down.receive(MissionAck(MissionResult.ERROR, M), 1.04)  # once the list is being read, none is owed: refusal
    assert down.result is not None and down.result.result == "ERROR"


def test_a_download_refused_because_the_vehicle_is_receiving_is_asked_again() -> None:
    """A late duplicate of our MISSION_COUNT starts a phantom upload on ArduPilot after ours ended: it DENIES
    downloads meanwhile and cancels the phantom after 8 s. The read-back waits and asks again, a bounded number
    of times; the list is read from the start."""
    from gcs_planner.protocol.messages import MissionRequestList
    from gcs_planner.protocol.transfer import MAX_BUSY_RESTARTS, Download

    down = Download(M, TransferConfig(timeout_s=0.5, retries=3))
    assert down.start(0.0) == (MissionRequestList(M),)
    assert down.receive(MissionAck(MissionResult.DENIED, M), 0.1) == ()
    assert not down.done and down.deadline_s is not None and down.deadline_s >= 0.1 + 1.2 - 1e-9
    assert down.poll(down.deadline_s) == (MissionRequestList(M),)  # asked again after the vehicle's retry period
    assert down.receive(MissionAck(MissionResult.OPERATION_CANCELLED, M), 1.5) == (MissionRequestList(M),)
    down.receive(MissionCount(1, M), 1.6)
    item = bench_mission(1)[0]
    down.receive(MissionItemMessage(item), 1.7)
    assert down.result is not None and down.result.ok and down.busy_restarts == 2
    stubborn = Download(M, TransferConfig(timeout_s=0.5, retries=3))
    stubborn.start(0.0)
    for k in range(MAX_BUSY_RESTARTS + 1):
        stubborn.receive(MissionAck(MissionResult.DENIED, M), 0.1 + k)
    assert stubborn.result is not None and stubborn.result.result == "DENIED"
