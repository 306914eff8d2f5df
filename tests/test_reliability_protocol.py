"""Protocol-core reliability branches found by the fault benchmark (sans-I/O: no sockets, simulated time).

At 30 % loss each way an ArduPilot vehicle sometimes hears nothing for 8 s mid-upload and cancels its side
(MISSION_ACK OPERATION_CANCELLED). After progress that is a link failure, not a refusal: the upload starts over
from MISSION_COUNT (within the restart budget) instead of failing; a cancel before any progress, or with no
restarts left, still ends the transfer with the vehicle's result. The restart budget grows with --retries.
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


def test_restart_budget_and_transfer_bound_grow_with_retries() -> None:
    default = NativeBackend([], UploadOptions())._config()
    patient = NativeBackend([], UploadOptions(retries=30))._config()
    assert default.restarts >= 1 and patient.restarts > default.restarts
    items = bench_mission(100)
    assert _default_bound(Upload(items, M, patient)) > 2 * _default_bound(Upload(items, M, default))


def test_invalid_sequence_after_a_restart_keeps_waiting() -> None:
    """After starting over, a stale item of the abandoned round still in flight makes ArduPilot ACK
    INVALID_SEQUENCE: that never refuses our COUNT, so the upload waits on (bounded by its timeout)."""
    up = _upload(n=3)
    up.start(0.0)
    up.receive(MissionRequest(0, M), 0.1)
    for t in (0.6, 1.1, 1.6, 2.1):  # the vehicle went quiet: 3 retries, then a restart from COUNT
        out = up.poll(t)
    assert out == (MissionCount(3, M),) and not up.done
    up.receive(MissionAck(MissionResult.INVALID_SEQUENCE, M), 2.2)
    assert not up.done
    for k in range(3):
        up.receive(MissionRequest(k, M), 2.3)
    up.receive(MissionAck(MissionResult.ACCEPTED, M), 2.4)
    assert up.result is not None and up.result.ok
