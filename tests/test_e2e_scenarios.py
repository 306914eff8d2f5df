"""The paper's 5- and 10-drone scenarios planned, uploaded and flown end to end on both stub profiles."""

from __future__ import annotations

from pathlib import Path

import pytest

from gcs_planner.planning.trajectories import Plan
from gcs_planner.service.fly import fly, plan_for
from gcs_planner.service.results import UploadOptions

REPO = Path(__file__).resolve().parents[1]
FAST = UploadOptions(timeout_s=0.5, retries=3, feasibility_wait_s=0.6, heartbeat_timeout_s=3.0,
                     capability_timeout_s=1.5, no_space_wait_s=2.0)
_PLANS: dict[str, Plan] = {}


def _plan(name: str) -> Plan:
    if name not in _PLANS:
        _PLANS[name], _ = plan_for(REPO / "missions" / f"{name}.toml", "trsco")
    return _PLANS[name]


@pytest.mark.parametrize("profile", ["ardupilot", "px4"])
@pytest.mark.parametrize("scenario", ["paper-5", "paper-10"])
def test_scenario_flown_end_to_end(tmp_path: Path, scenario: str, profile: str) -> None:
    plan = _plan(scenario)
    assert plan.metrics is not None and plan.metrics.verified, "the planner's plan must pass the verifier"
    # 100x as in test_e2e_fleet: at 200x a stall of a few ms in either process (a busy 2-core CI machine) is half
    # a second of flight, and paper-5 was once flown 4.32 m apart against 6.54 m planned; 100x halves that
    rep = fly(plan=plan, out_dir=tmp_path, profile=profile, speedup=100.0, options=FAST,
              stub={"no_space_s": 0.3}, flight_timeout_s=30.0)
    n = len(plan.drones)
    assert len(rep.fleet.vehicles) == n
    for v in rep.fleet.vehicles:
        assert v.accepted, f"vehicle {v.vehicle_id}: {v.result} {v.reason}"
        assert [t.result for t in v.transfers] == ["ACCEPTED"] * 6  # fence, rally, mission: each up + read back
        assert v.flight is not None and v.flight.completed, f"vehicle {v.vehicle_id}: {v.flight}"
    assert rep.breaches == 0
    for sv in rep.stub_report["vehicles"]:
        assert sv["flight"]["completed"] and sv["flight"]["breaches"] == 0
    assert rep.min_separation_m is not None
    required = plan.limits.separation_m
    assert rep.min_separation_m >= required, (f"flew {rep.min_separation_m:.2f} m apart (planned "
                                              f"{plan.metrics.min_separation_m:.2f} m, required {required} m)")
