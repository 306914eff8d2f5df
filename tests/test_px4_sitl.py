"""Against the real autopilot: PX4 SITL (SIH quadcopter) from ../shared/px4/ (or $GCS_PX4_RUN), several instances
side by side, instance = sysid - 1 (PX4 fixes its ports by instance: the tests skip when those are taken).

* the paper-5 fleet (and paper-10 on the shared link), uploaded right after boot (fence, rally, mission, each read
  back) on PX4's usual shared link (every vehicle on udpin:127.0.0.1:14550, told apart by sysid) and on one port
  per vehicle: every vehicle accepts, each result comes from its own vehicle (its sysid, its own mission's opaque
  id in ACK and read-back), none is refused for the mission check PX4 runs after its ACK;
* `fly --sim px4`: the paper-5 fleet flies and lands, judged by the separation its positions showed.

Skipped, with the reason, where PX4 SITL is absent. Every wait is bounded.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from gcs_planner.service.px4_sitl import Px4Fleet, busy_ports, find_run_script

RUN = find_run_script()
pytestmark = [pytest.mark.skipif(RUN is None, reason="PX4 SITL not found: put it at ../shared/px4/run.sh or set "
                                 "$GCS_PX4_RUN"),
              pytest.mark.timeout(600)]
MISSIONS = Path(__file__).parents[1] / "missions"


def _prepared(tmp_path: Path, scenario: str):  # type: ignore[no-untyped-def]
    from gcs_planner.mission.fleet_file import read_fleet
    from gcs_planner.planning.service import plan_scenario
    from gcs_planner.service.plan_dir import write_plan_dir
    from gcs_planner.service.upload import prepare_from
    from gcs_planner.world.scenario import load_scenario

    plan = plan_scenario(load_scenario(MISSIONS / scenario), "trsco", firmware="px4")
    write_plan_dir(plan, tmp_path, "px4", plot=False)
    fleet = read_fleet(tmp_path / "fleet.json")
    return prepare_from(plan, fleet), fleet


@pytest.mark.parametrize(("scenario", "shared_link"), [("paper-5.toml", True), ("paper-5.toml", False),
                                                       ("paper-10.toml", True)],
                         ids=["paper5-shared-14550", "paper5-port-per-vehicle", "paper10-shared-14550"])
def test_fleet_right_after_boot_is_accepted_by_every_vehicle(tmp_path: Path, scenario: str,
                                                             shared_link: bool) -> None:
    from gcs_planner.service.results import UploadOptions, VehicleTarget
    from gcs_planner.service.upload import upload_fleet

    prepared, fleet = _prepared(tmp_path, scenario)
    sysids = [v.sysid for v in fleet.vehicles]
    busy = busy_ports(sysids, shared_link)
    if busy:
        pytest.skip(f"PX4 SITL's fixed ports {busy} are in use on this machine")
    with Px4Fleet([v.home for v in fleet.vehicles], sysids, shared_link=shared_link) as sitl:
        targets = [VehicleTarget(v.id, s.connection, v.sysid, v.home)
                   for v, s in zip(fleet.vehicles, sitl.vehicles, strict=True)]
        if shared_link:
            assert len({t.connection for t in targets}) == 1
        res = upload_fleet(prepared, targets, UploadOptions(heartbeat_timeout_s=30.0))
    assert res.all_accepted, [(v.vehicle_id, v.result, v.reason) for v in res.vehicles]
    opaque: set[int] = set()
    for v, t in zip(res.vehicles, targets, strict=True):
        assert v.sysid == t.sysid and v.firmware == "px4"
        kinds = [(x.mission_type, x.direction, x.result) for x in v.transfers]
        assert kinds == [(m, d, "ACCEPTED") for m in ("FENCE", "RALLY", "MISSION") for d in ("upload", "download")]
        up, down = v.transfers[4], v.transfers[5]
        assert up.opaque_id != 0 and up.opaque_id == down.opaque_id  # its own mission, read back from it
        assert up.count == len(prepared.missions[v.vehicle_id].mission)
        opaque.add(up.opaque_id)
    assert len(opaque) == len(res.vehicles)  # different missions, none mixed up with another vehicle's


def test_fly_sim_px4_flies_paper5_and_keeps_its_separation(tmp_path: Path) -> None:
    """`gcs-planner fly --sim px4 --profile px4` (README): the fleet uploads its PX4-fitted missions, arms
    together, starts, flies and lands on PX4 SITL at 1x, watched from the vehicles' own positions. The schedule
    tolerates 8 s of relative timing error, and paced from the ground (released from their sync waypoints on time,
    DO_CHANGE_SPEED from their lateness) the vehicles keep well within it: the closest approach meets the
    separation (measured 12.0-13.2 m for 5 m required), every vehicle stays within 5 s of the fleet's common
    lateness (measured 3.1-3.7 s paced), each was paced, and fly exits ok."""
    from gcs_planner.service.fly import fly

    if busy_ports([1, 2, 3, 4, 5], False):
        pytest.skip("PX4 SITL's fixed ports for sysids 1-5 are in use on this machine")
    rep = fly(MISSIONS / "paper-5.toml", tmp_path, profile="px4", sim="px4", speedup=1.0)
    assert rep.fleet.all_accepted and rep.fleet.all_completed, [(v.vehicle_id, v.result, v.reason, v.flight)
                                                                for v in rep.fleet.vehicles]
    assert all(v.flight is not None and v.flight.positions >= 100 for v in rep.fleet.vehicles)
    assert rep.planned_separation_m is not None and rep.planned_separation_m >= 8.0  # fitted for PX4, with room
    assert rep.min_separation_m is not None and rep.min_separation_m >= rep.separation_required_m
    assert rep.ok
    figures = rep.fleet.figures
    assert figures is not None and figures["max_spread_s"] is not None and figures["max_spread_s"] < 5.0
    assert sorted(figures["pacing"]) == ["0", "1", "2", "3", "4"]
    assert all(p["commands"] >= 1 for p in figures["pacing"].values())
    assert rep.stub_report["sim"] == "px4" and len(rep.stub_report["vehicles"]) == 5
