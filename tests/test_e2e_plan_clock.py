"""The fleet flies on the plan's clock (issue "Real autopilot"), on the ArduCopter-like stub: what the vehicles
report, not what they were told, against the modelled flight; and the missions of the trajectories themselves,
flown the same way, show the drift ArduCopter showed.

Each fleet: gcs-planner's own fly() (plan, fit, upload, fence on, arm together, start in one burst, watch the
positions at 10 Hz of the vehicles' clock) against sitl_stub in a child process; every wait is bounded.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from gcs_planner.mission.encode import VehicleMissions, encode_fence, encode_mission, encode_rally
from gcs_planner.mission.export import export_plan_dir
from gcs_planner.mission.fleet_file import read_fleet
from gcs_planner.service.fly import fly, plan_for
from gcs_planner.service.results import VehicleTarget
from gcs_planner.service.stub_process import StubProcess
from gcs_planner.service.upload import PreparedUpload, upload_fleet

MISSIONS = Path(__file__).parents[1] / "missions"
pytestmark = pytest.mark.timeout(240)


def _check_on_the_plans_clock(rep, required_m: float) -> None:  # type: ignore[no-untyped-def]
    """The done-when figures of the issue, from the positions the vehicles reported."""
    assert rep.ok, [(v.vehicle_id, v.result, v.reason, v.flight) for v in rep.fleet.vehicles]
    fig = rep.fleet.figures
    assert fig is not None
    planned = rep.planned_separation_m
    assert fig["min_separation_m"] >= required_m and fig["min_separation_m"] >= planned - 1.0, (fig, planned)
    assert fig["max_spread_s"] <= 3.0, fig["max_spread_s"]  # every vehicle, every waypoint after the climb
    assert fig["flight_time_ratio"] <= 1.25
    for v in fig["vehicles"]:
        assert v["landing_offset_m"] <= 0.5 and v["samples"] > 100
        assert all(x is not None for x in v["lateness_s"])
    for v in rep.fleet.vehicles:
        assert v.fence is not None and v.fence["enabled"] and v.fence["FENCE_TYPE"] == 5.0
        assert v.fence["FENCE_ALT_MAX"] == pytest.approx(51.0)
    # the stub samples every pair every 0.1 simulated s on its own: an independent listener of the same flight
    stub_sep = rep.stub_report["fleet"]["min_separation_m"]
    assert abs(stub_sep - fig["min_separation_m"]) <= 1.0, (stub_sep, fig["min_separation_m"])
    for sv in rep.stub_report["vehicles"]:
        names = [c["name"] for c in sv["flight"]["capture"]]
        assert names == ["VIDEO_START_CAPTURE", "VIDEO_STOP_CAPTURE"]  # the camera records the sweep
        assert sv["flight"]["fence_enabled"] and sv["flight"]["breaches"] == 0


@pytest.mark.parametrize("scenario", ["paper-5.toml", "paper-10.toml"])
def test_fleet_keeps_the_plans_clock_on_the_stub(tmp_path: Path, scenario: str) -> None:
    rep = fly(MISSIONS / scenario, tmp_path, speedup=20.0)
    _check_on_the_plans_clock(rep, rep.separation_required_m)


def test_missions_of_the_raw_trajectories_drift_as_arducopter_did(tmp_path: Path) -> None:
    """The old missions (a NAV_WAYPOINT per trajectory waypoint, DO_CHANGE_SPEED per leg, 1.5 m legs): the
    ArduCopter-like stub flies them far slower than their plan, as ArduCopter SITL did (581 s of legs for 221 s
    planned), so the plan's timeline is not what is flown. The fitted missions of the same plan keep it."""
    plan, _ = plan_for(MISSIONS / "paper-5.toml", "trsco", firmware=None)  # trajectories only, no fitted flight
    assert plan.flight is None
    export_plan_dir(plan, tmp_path, "ardupilot")
    fleet = read_fleet(tmp_path / "fleet.json")
    missions = {d.id: VehicleMissions(d.id, encode_mission(plan, d), encode_fence(plan, d), encode_rally(plan, d))
                for d in plan.drones}
    prepared = PreparedUpload(plan, fleet, missions, {d.id: () for d in plan.drones})
    with StubProcess(vehicles=len(fleet.vehicles), profile="ardupilot", speedup=20.0,
                     homes_file=str(tmp_path / "fleet.json")) as stub:
        targets = [VehicleTarget(v.id, f"udpout:{h}:{p}", s, v.home)
                   for v, (h, p), s in zip(fleet.vehicles, stub.addresses, stub.sysids, strict=True)]
        res = upload_fleet(prepared, targets, fly=True, flight_timeout_s=120.0)
    assert res.all_completed, [(v.vehicle_id, v.reason, v.flight) for v in res.vehicles]
    planned = {d.id: d.times_s[-1] for d in plan.drones}
    ratios = [v.flight.flight_time_s / planned[v.vehicle_id] for v in res.vehicles]  # type: ignore[union-attr,operator]
    assert min(ratios) > 1.5, ratios  # every drone far behind its plan
    assert max(ratios) - min(ratios) > 0.2, ratios  # ... each by its own amount: the fleet falls apart
