"""Resources: repeated fleets and uploads (accepted, refused and timed-out ones) leak no threads and no sockets
(threading.enumerate, /proc/self/fd), and a bigger fleet upload stays within a memory bound (tracemalloc) and
does not grow from one round to the next. CI size 10 vehicles x 100 items; the benchmark
(`python -m gcs_planner.service.reliability_bench --resources`) runs 50 x 200.
"""

from __future__ import annotations

import gc
import os
import threading
import time
import tracemalloc
from pathlib import Path

import pytest

from gcs_planner.service.results import FleetResult, UploadOptions
from gcs_planner.service.upload import upload_fleet
from gcs_planner.service.upload_bench import bench_mission, bench_targets, same_mission_upload

OPTS = UploadOptions(mission_only=True, feasibility_wait_s=0.0, timeout_s=0.3, retries=2, heartbeat_timeout_s=1.0)


def _fds() -> int:
    return len(os.listdir("/proc/self/fd"))


def _threads() -> set[str]:
    return {f"{t.name}#{t.ident}" for t in threading.enumerate()}


def _round(vehicles: int, items: int, overrides: dict[int, dict] | None = None,
           profile: str = "ardupilot", options: UploadOptions = OPTS) -> FleetResult:
    from sitl_stub import FleetConfig, StubFleet

    mission = bench_mission(items)
    cfg = FleetConfig(vehicles=vehicles, profile=profile, no_space_s=0.0, overrides=overrides or {})
    with StubFleet(cfg) as fleet:
        targets = bench_targets(fleet.addresses, fleet.sysids)
        prepared = same_mission_upload([t.vehicle_id for t in targets], mission)
        return upload_fleet(prepared, targets, options)


def _settle(baseline_threads: set[str], timeout_s: float = 3.0) -> set[str]:
    """Threads other than the baseline's, after giving finishing threads a moment to exit."""
    deadline = time.monotonic() + timeout_s
    while True:
        extra = _threads() - baseline_threads
        if not extra or time.monotonic() > deadline:
            return extra
        time.sleep(0.05)


@pytest.mark.skipif(not Path("/proc/self/fd").is_dir(), reason="needs /proc")
def test_repeated_fleets_and_uploads_leak_no_threads_or_sockets() -> None:
    _round(2, 5)  # warm-up: lazy imports, pymavlink dialect, selector classes
    gc.collect()
    threads0, fds0 = _threads(), _fds()
    outcomes = []
    for k in range(4):
        if k == 1:  # a vehicle that never answers (heartbeat timeout path)
            res = _round(3, 10, overrides={2: {"silent": True}})
        elif k == 2:  # a vehicle that refuses (altitude ceiling below the mission: error ACK path)
            res = _round(3, 10, overrides={0: {"altitude_ceiling_m": 10.0}})
        else:
            res = _round(3, 20, profile="px4" if k == 3 else "ardupilot")
        outcomes.append(sorted(v.result for v in res.vehicles))
        gc.collect()
        extra = _settle(threads0)
        assert not extra, f"round {k}: threads left running: {sorted(extra)}"
        assert _fds() <= fds0, f"round {k}: file descriptors {fds0} -> {_fds()} (sockets leaked)"
    assert outcomes[0] == ["ACCEPTED"] * 3 and outcomes[3] == ["ACCEPTED"] * 3
    assert "TIMEOUT" in outcomes[1] and "INVALID_PARAM7" in outcomes[2]  # the error paths really ran


def test_fleet_upload_memory_is_bounded_and_does_not_grow() -> None:
    _round(2, 5)
    gc.collect()
    slow = UploadOptions(mission_only=True, feasibility_wait_s=0.0, timeout_s=1.5, retries=5,
                         heartbeat_timeout_s=10.0)  # tracemalloc slows everything down ~2x
    tracemalloc.start()
    try:
        res = _round(10, 100, options=slow)
        gc.collect()
        after_first, peak_first = tracemalloc.get_traced_memory()
        tracemalloc.reset_peak()
        res2 = _round(10, 100, options=slow)
        gc.collect()
        after_second, peak_second = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert res.all_accepted and res2.all_accepted, [v.reason for v in res.vehicles + res2.vehicles][:3]
    mib = 1024 * 1024
    # 10 vehicles x 100 items: stub + client state is a few MiB; 64 MiB would mean something is hoarding
    assert peak_first < 64 * mib and peak_second < 64 * mib, (peak_first / mib, peak_second / mib)
    assert after_second - after_first < 4 * mib, ((after_first / mib), (after_second / mib))  # no growth
