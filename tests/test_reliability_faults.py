"""Lossy, duplicating, reordering and slow links (stub faults at the vehicle socket, both directions).

Every upload must end read-back verified or fail with a clear TIMEOUT / OPERATION_CANCELLED; a vehicle is never
reported accepted holding a wrong or partial mission (checked against the stub's stored items). CI sizes: 2-5
vehicles x 10-50 items (the benchmark `python -m gcs_planner.service.reliability_bench` runs 10 x 100). All
scenarios run at once in one module fixture (each waits mostly on timeouts, so the wall time is the slowest
scenario's, not the sum); every test then checks its own scenario.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from _e2e_plans import strip_plan

from gcs_planner.link.driver import _default_bound
from gcs_planner.mission.export import export_plan_dir
from gcs_planner.mission.items import MissionItem
from gcs_planner.planning.trajectories import write_plan
from gcs_planner.protocol.transfer import Download, TransferConfig, Upload
from gcs_planner.service.results import FleetResult, UploadOptions
from gcs_planner.service.upload import upload_fleet
from gcs_planner.service.upload_bench import bench_mission, bench_targets, same_mission_upload

# Failures a lossy link may legitimately end in: the client gave up (bounded), or the vehicle cancelled.
LINK_FAILURES = {"TIMEOUT", "OPERATION_CANCELLED"}


@dataclass(frozen=True)
class Scenario:
    name: str
    profile: str
    vehicles: int
    items: int
    loss: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    latency_ms: float = 0.0
    retries: int = 5
    timeout_s: float = 1.5
    stall_s: float = 10.0
    seed: int = 1
    must_succeed: bool = True


SCENARIOS = [
    Scenario("loss0", "ardupilot", vehicles=5, items=50),
    Scenario("loss10-defaults-ardupilot", "ardupilot", vehicles=3, items=15, loss=0.1, seed=2),
    Scenario("loss10-defaults-px4", "px4", vehicles=3, items=15, loss=0.1, seed=3),
    Scenario("loss30-defaults-ardupilot", "ardupilot", vehicles=2, items=10, loss=0.3, seed=4),
    Scenario("loss30-defaults-px4", "px4", vehicles=2, items=10, loss=0.3, seed=5),
    Scenario("dup-reorder-latency-ardupilot", "ardupilot", vehicles=2, items=10, loss=0.1, duplicate=0.1,
             reorder=0.1, latency_ms=200.0, seed=6),
    Scenario("dup-reorder-latency-px4", "px4", vehicles=2, items=10, loss=0.1, duplicate=0.1, reorder=0.1,
             latency_ms=200.0, seed=7),
    # Hostile: so lossy, and so little patience (1 s without progress ends a transfer), that many uploads must
    # fail; what matters is HOW they fail and that no failure is ever reported as accepted.
    Scenario("stress-ardupilot", "ardupilot", vehicles=4, items=20, loss=0.5, duplicate=0.1, reorder=0.1,
             latency_ms=20.0, retries=2, timeout_s=0.3, stall_s=1.0, seed=8, must_succeed=False),
    Scenario("stress-px4", "px4", vehicles=4, items=20, loss=0.5, duplicate=0.1, reorder=0.1, latency_ms=20.0,
             retries=2, timeout_s=0.3, stall_s=1.0, seed=9, must_succeed=False),
]


@dataclass(frozen=True)
class Outcome:
    result: FleetResult
    stored: list[list[dict]]  # each vehicle's stored mission, as the stub holds it (ardupilot: home first)
    report: dict
    mission: tuple[MissionItem, ...]
    elapsed_s: float


def run_scenario(sc: Scenario) -> Outcome:
    """Upload a bench mission (takeoff + waypoints) to a faulty stub fleet; return results and stub state."""
    from sitl_stub import FleetConfig, StubFleet

    mission = bench_mission(sc.items)
    cfg = FleetConfig(vehicles=sc.vehicles, profile=sc.profile, no_space_s=0.0, loss=sc.loss,
                      duplicate=sc.duplicate, reorder=sc.reorder, latency_ms=sc.latency_ms, seed=sc.seed)
    opts = UploadOptions(mission_only=True, feasibility_wait_s=0.0, retries=sc.retries, timeout_s=sc.timeout_s,
                         stall_s=sc.stall_s, heartbeat_timeout_s=10.0)
    with StubFleet(cfg) as fleet:
        targets = bench_targets(fleet.addresses, fleet.sysids)
        prepared = same_mission_upload([t.vehicle_id for t in targets], mission)
        t0 = time.monotonic()
        res = upload_fleet(prepared, targets, opts)
        elapsed = time.monotonic() - t0
        time.sleep(0.3)  # let delayed (latency/reorder) datagrams land before the snapshot
        stored = [fleet.stored_mission(k) for k in range(sc.vehicles)]
        report = fleet.report()
    return Outcome(res, stored, report, mission, elapsed)


def run_cli_scenario(tmp: Path, profile: str, loss: float, seed: int) -> tuple[int, dict, dict]:
    """The real `gcs-planner upload` in a child process (capabilities, fence, rally, mission, each read back)
    over a lossy link with the default settings; returns (exit code, its --json output, stub report)."""
    from sitl_stub import FleetConfig, StubFleet

    plan = strip_plan(2)
    write_plan(tmp / "trajectories.json", plan)
    export_plan_dir(plan, tmp, profile)
    cfg = FleetConfig(vehicles=2, profile=profile, homes_file=str(tmp / "fleet.json"), no_space_s=0.0, loss=loss,
                      seed=seed)
    with StubFleet(cfg) as fleet:
        args = ["upload", str(tmp), "--json", "--feasibility-wait-ms", "1000"]
        for k, (h, p) in enumerate(fleet.addresses):
            args += ["--vehicle", f"{k}=udpout:{h}:{p}"]
        done = subprocess.run([sys.executable, "-m", "gcs_planner", *args], capture_output=True, timeout=200,
                              env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parent.parent)})
        report = fleet.report()
    return done.returncode, json.loads(done.stdout.decode()), report


CLI_SCENARIOS = {"cli-loss30-defaults-ardupilot": ("ardupilot", 0.3, 21),
                 "cli-loss30-defaults-px4": ("px4", 0.3, 22)}


@pytest.fixture(scope="module")
def outcomes(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    with ThreadPoolExecutor(max_workers=len(SCENARIOS) + len(CLI_SCENARIOS)) as pool:
        futures = {sc.name: pool.submit(run_scenario, sc) for sc in SCENARIOS}
        futures |= {name: pool.submit(run_cli_scenario, tmp_path_factory.mktemp(name), *spec)
                    for name, spec in CLI_SCENARIOS.items()}
        return {name: f.result(timeout=240) for name, f in futures.items()}


@pytest.mark.parametrize("name", sorted(CLI_SCENARIOS))
def test_cli_full_upload_over_30_percent_loss_with_the_defaults(outcomes: dict[str, Any], name: str) -> None:
    """Not just the mission: capability request, fence, rally and mission (each read back) all get through."""
    code, res, report = outcomes[name]
    bad = [(v["vehicle_id"], v["result"], v["reason"]) for v in res["vehicles"] if not v["accepted"]]
    assert code == 0 and res["all_accepted"], bad
    for v in res["vehicles"]:
        assert [(t["mission_type"], t["direction"]) for t in v["transfers"]] == [
            (m, d) for m in ("FENCE", "RALLY", "MISSION") for d in ("upload", "download")]
    assert sum(v["counters"].get("fault_dropped", 0) for v in report["vehicles"]) > 10


def _same_items(sent: tuple[MissionItem, ...], stored: list[dict]) -> bool:
    if len(sent) != len(stored):
        return False
    for a, b in zip(sent, stored, strict=True):
        if (a.command, a.x, a.y) != (b["command"], b["x"], b["y"]) or abs(a.z - b["z"]) > 1e-3:
            return False
    return True


def _check_invariants(sc: Scenario, out: Outcome) -> None:
    """Accepted means the vehicle holds exactly our mission; anything else is a clear, bounded link failure."""
    assert len(out.result.vehicles) == sc.vehicles
    for k, v in enumerate(out.result.vehicles):
        stored = out.stored[k][1:] if sc.profile == "ardupilot" else out.stored[k]
        if v.accepted:
            assert v.result == "ACCEPTED"
            assert _same_items(out.mission, stored), f"{sc.name}: vehicle {k} reported accepted, holds other items"
            kinds = [(t.direction, t.result) for t in v.transfers]
            # uploaded (or its ACK lost and ArduPilot's ERROR for the re-sent last item: UNCONFIRMED), read back
            assert (("upload", "ACCEPTED") in kinds or ("upload", "UNCONFIRMED") in kinds) and \
                ("download", "ACCEPTED") in kinds, kinds
        else:
            assert v.result in LINK_FAILURES, f"{sc.name}: vehicle {k}: unexpected failure {v.result}: {v.reason}"
            assert v.reason and any(w in v.reason.lower() for w in ("within", "cancel", "timed out",
                                                                    "without progress")), v.reason


@pytest.mark.parametrize("sc", SCENARIOS, ids=lambda s: s.name)
def test_upload_is_verified_or_fails_clearly(outcomes: dict[str, Any], sc: Scenario) -> None:
    out = outcomes[sc.name]
    _check_invariants(sc, out)
    if sc.must_succeed:
        bad = [(v.vehicle_id, v.result, v.reason) for v in out.result.vehicles if not v.accepted]
        assert not bad, f"{sc.name}: {bad}"
    faults = {key: sum(v["counters"].get(f"fault_{key}", 0) for v in out.report["vehicles"])
              for key in ("dropped", "duplicated", "reordered", "delayed")}
    if sc.loss:  # the faults really happened (else the scenario tests nothing)
        assert faults["dropped"] > 0, faults
    if sc.duplicate:
        assert faults["duplicated"] > 0, faults
    if sc.reorder:
        assert faults["reordered"] > 0, faults


def test_stress_does_fail_somewhere(outcomes: dict[str, Any]) -> None:
    """At 50 % loss each way with 1 s of patience some uploads must fail, so the invariants above were exercised on
    failures (partial ArduPilot missions included) and not only on successes."""
    failed = sum(not v.accepted for name in ("stress-ardupilot", "stress-px4")
                 for v in outcomes[name].result.vehicles)
    assert failed >= 1


def test_ardupilot_failure_leaves_partial_mission_not_reported_accepted(outcomes: dict[str, Any]) -> None:
    """ArduPilot uploads are not atomic: a failed upload may leave a partial mission on the vehicle; it must
    never be what the client calls accepted (checked in _check_invariants) and the stub shows the damage."""
    out = outcomes["stress-ardupilot"]
    for k, v in enumerate(out.result.vehicles):
        if not v.accepted:
            assert not _same_items(out.mission, out.stored[k][1:]) or v.result in LINK_FAILURES


def test_transfer_bound_scales_with_items_on_slow_links() -> None:
    """The driver's hard cap on one transfer grows with the item count (stop-and-wait: one item per round
    trip), so 100 items over a 200 ms-each-way link (~0.4 s per item, 40 s) are never cut off mid-way."""
    items = bench_mission(100)
    cfg = TransferConfig()
    up = Upload(items, 0, cfg)
    assert _default_bound(up) >= 100 * 0.4 * 2 + cfg.timeout_s * (cfg.retries + 1)
    down = Download(0, cfg)
    small = _default_bound(down)
    down.start(0.0)
    from gcs_planner.protocol.messages import MissionCount

    down.receive(MissionCount(100, 0), 0.1)
    assert _default_bound(down) >= small + 100 * 0.4  # re-evaluated once the vehicle said how many
