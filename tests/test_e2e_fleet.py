"""Loopback end to end against sitl_stub: upload to a fleet, read back, fly; refusals; a silent vehicle.

Real UDP on 127.0.0.1, free ports, embedded StubFleet; every wait is bounded.
"""

from __future__ import annotations

import json
import time
from dataclasses import replace
from pathlib import Path

import pytest
from _e2e_plans import strip_plan

from gcs_planner.cli.main import main
from gcs_planner.mission.export import export_plan_dir
from gcs_planner.mission.fleet_file import read_fleet
from gcs_planner.planning.trajectories import write_plan
from gcs_planner.service.fly import fly
from gcs_planner.service.results import UploadOptions, VehicleTarget
from gcs_planner.service.upload import prepare_from, prepare_upload, upload_fleet

FAST = UploadOptions(timeout_s=0.5, retries=3, feasibility_wait_s=1.0, heartbeat_timeout_s=2.0,
                     capability_timeout_s=1.0, no_space_wait_s=2.0)
STUB = {"no_space_s": 0.3}


@pytest.mark.parametrize("profile", ["ardupilot", "px4"])
def test_fleet_accepted_read_back_and_flown(tmp_path: Path, profile: str) -> None:
    plan = strip_plan(3)
    rep = fly(plan=plan, out_dir=tmp_path, profile=profile, speedup=100.0, options=FAST, stub=STUB,
              flight_timeout_s=20.0)
    fleet = rep.fleet
    assert fleet.all_accepted, [v.reason for v in fleet.vehicles]
    for v in fleet.vehicles:
        assert v.firmware == profile
        kinds = [(t.mission_type, t.direction, t.result) for t in v.transfers]
        assert kinds == [(m, d, "ACCEPTED") for m in ("FENCE", "RALLY", "MISSION") for d in ("upload", "download")]
        assert v.flight is not None and v.flight.completed, v.flight
        up, down = v.transfers[4], v.transfers[5]  # mission upload and its read-back
        if profile == "px4":  # CRC32 of the items, in the ACK and in the download's COUNT
            assert up.opaque_id != 0 and up.opaque_id == down.opaque_id
    assert fleet.all_completed and rep.ok
    assert rep.breaches == 0
    assert rep.min_separation_m is not None and rep.min_separation_m >= plan.limits.separation_m
    # the stub holds what we sent, and agrees the flights completed
    for sv in rep.stub_report["vehicles"]:
        assert sv["flight"]["completed"] and sv["flight"]["breaches"] == 0
    saved = json.loads((tmp_path / "report.json").read_text())
    assert saved["ok"] is True and len(saved["fleet"]["vehicles"]) == 3
    for name in ("trajectories.json", "fleet.json", "vehicle-0.plan", "vehicle-2.waypoints"):
        assert (tmp_path / name).is_file()
    assert not (tmp_path / "plan.png").exists()  # drawn only on request (--png)


@pytest.mark.parametrize("profile,result", [("ardupilot", "INVALID_PARAM7"), ("px4", "FEASIBILITY")])
def test_vehicle_with_low_ceiling_refuses_others_accept_none_armed(tmp_path: Path, profile: str,
                                                                     result: str) -> None:
    plan = strip_plan(3)
    stub = {**STUB, "overrides": {1: {"altitude_ceiling_m": 15.0}}}
    rep = fly(plan=plan, out_dir=tmp_path, profile=profile, speedup=100.0, options=FAST, stub=stub,
              flight_timeout_s=10.0)
    by_id = {v.vehicle_id: v for v in rep.fleet.vehicles}
    bad = by_id[1]
    assert not bad.accepted and bad.result == result
    assert bad.mission_type == "MISSION"
    if profile == "ardupilot":  # refused at upload: the item is named, and the vehicle's reason
        assert bad.seq == 1 and "NAV_TAKEOFF" in bad.item and "ceiling" in bad.reason
    else:  # accepted, then dropped by the feasibility check
        assert "Mission rejected" in bad.reason and "ceiling 15.0 m" in bad.reason
    assert by_id[0].accepted and by_id[2].accepted
    assert rep.fleet.flown is False and "none was armed" in rep.fleet.note
    assert all(not sv["flight"]["armed"] and not sv["flight"]["started"] for sv in rep.stub_report["vehicles"])
    assert not rep.ok


@pytest.mark.parametrize("navigator_delay_s", [0.4, 1.2])
def test_px4_checking_the_new_mission_after_the_ack_is_no_refusal(tmp_path: Path, navigator_delay_s: float) -> None:
    """PX4 SITL reports a freshly uploaded mission NO_MISSION until its check has passed (~1 s after boot; longer on
    a loaded machine): that is no feasibility refusal as long as it turns valid within the wait. A mission PX4 does
    reject is still refused, with its reason; one still not valid at the end of the wait is refused too."""
    plan = strip_plan(3)
    stub = {**STUB, "navigator_delay_s": navigator_delay_s, "overrides": {2: {"altitude_ceiling_m": 15.0}}}
    options = replace(FAST, feasibility_wait_s=2.0)
    rep = fly(plan=plan, out_dir=tmp_path, profile="px4", speedup=100.0, options=options, stub=stub,
              flight_timeout_s=10.0)
    by_id = {v.vehicle_id: v for v in rep.fleet.vehicles}
    assert by_id[0].accepted and by_id[1].accepted, [v.reason for v in rep.fleet.vehicles]
    assert not by_id[2].accepted and by_id[2].result == "FEASIBILITY" and "ceiling 15.0 m" in by_id[2].reason


def test_px4_mission_still_not_valid_at_the_end_of_the_wait_is_refused(tmp_path: Path) -> None:
    stub = {**STUB, "navigator_delay_s": 3.0}
    rep = fly(plan=strip_plan(2), out_dir=tmp_path, profile="px4", speedup=100.0,
              options=replace(FAST, feasibility_wait_s=1.0), stub=stub, flight_timeout_s=10.0)
    assert [v.result for v in rep.fleet.vehicles] == ["FEASIBILITY", "FEASIBILITY"]
    assert all("not valid" in v.reason for v in rep.fleet.vehicles) and rep.fleet.flown is False


def test_vehicle_without_fence_support_rejected_unless_mission_only(tmp_path: Path) -> None:
    plan = strip_plan(2)
    stub = {**STUB, "overrides": {0: {"no_fence_support": True}}}
    rep = fly(plan=plan, out_dir=tmp_path / "a", profile="px4", speedup=100.0, options=FAST, stub=stub,
              flight_timeout_s=10.0)
    v0, v1 = rep.fleet.vehicles
    assert not v0.accepted and v0.result == "NO_FENCE_SUPPORT" and "--mission-only" in v0.reason
    assert v0.transfers == ()  # nothing was sent to it
    assert v1.accepted and not rep.fleet.flown
    rep = fly(plan=plan, out_dir=tmp_path / "b", profile="px4", speedup=100.0,
              options=replace(FAST, mission_only=True), stub=stub, flight_timeout_s=10.0)
    assert rep.fleet.all_accepted and rep.fleet.all_completed
    assert all([t.mission_type for t in v.transfers] == ["MISSION", "MISSION"] for v in rep.fleet.vehicles)


def test_silent_vehicle_times_out_within_bound_others_succeed(tmp_path: Path) -> None:
    from sitl_stub import FleetConfig, StubFleet

    plan = strip_plan(3)
    export_plan_dir(plan, tmp_path, "px4")
    fleet_file = read_fleet(tmp_path / "fleet.json")
    prepared = prepare_from(plan, fleet_file)
    cfg = FleetConfig(vehicles=3, profile="px4", homes_file=str(tmp_path / "fleet.json"),
                      overrides={2: {"silent": True}}, **STUB)
    with StubFleet(cfg) as stub:
        targets = [VehicleTarget(v.id, f"udpout:{h}:{p}", s, v.home)
                   for v, (h, p), s in zip(fleet_file.vehicles, stub.addresses, stub.sysids, strict=True)]
        t0 = time.monotonic()
        res = upload_fleet(prepared, targets, FAST)
        took = time.monotonic() - t0
    by_id = {v.vehicle_id: v for v in res.vehicles}
    assert by_id[0].accepted and by_id[1].accepted
    assert not by_id[2].accepted and by_id[2].result == "TIMEOUT" and "HEARTBEAT" in by_id[2].reason
    assert took < FAST.heartbeat_timeout_s + 3.0


@pytest.mark.parametrize("speedup,wait_s", [(1.0, 0.0), (100.0, 0.6)])
def test_px4_forgetting_a_mission_just_after_boot_is_uploaded_again(tmp_path: Path, speedup: float,
                                                                     wait_s: float) -> None:
    """PX4 SITL a few seconds after boot read a just-accepted mission back as 0 items (its navigator started
    over it): from a vehicle that young that is no mismatch, the mission is uploaded again and read back whole.
    A vehicle up for long (here 60 s of its clock at 100x) that does the same is a READBACK_MISMATCH."""
    from sitl_stub import FleetConfig, StubFleet

    plan = strip_plan(2)
    export_plan_dir(plan, tmp_path, "px4")
    fleet_file = read_fleet(tmp_path / "fleet.json")
    prepared = prepare_from(plan, fleet_file)
    cfg = FleetConfig(vehicles=2, profile="px4", homes_file=str(tmp_path / "fleet.json"), speedup=speedup,
                      overrides={1: {"forgets_first_mission": True}}, **STUB)
    with StubFleet(cfg) as stub:
        time.sleep(wait_s)
        targets = [VehicleTarget(v.id, f"udpout:{h}:{p}", s, v.home)
                   for v, (h, p), s in zip(fleet_file.vehicles, stub.addresses, stub.sysids, strict=True)]
        res = upload_fleet(prepared, targets, FAST)
        held = len(stub.report()["vehicles"][1]["mission"])
    v0, v1 = res.vehicles
    assert v0.accepted and len(v0.transfers) == 6
    missions = [(t.direction, t.count) for t in v1.transfers if t.mission_type == "MISSION"]
    sent = missions[0][1]
    if speedup == 1.0:
        assert v1.accepted, v1.reason
        assert missions == [("upload", sent), ("download", 0), ("upload", sent), ("download", sent)]
        assert held == sent
    else:
        assert not v1.accepted and v1.result == "READBACK_MISMATCH" and "0 items" in v1.reason, v1.transfers
        assert missions == [("upload", sent), ("download", 0)] and held == 0


def _plan_dir(tmp_path: Path, verified: bool = True) -> Path:
    plan = strip_plan(2)
    if not verified:
        assert plan.metrics is not None
        plan = plan.with_metrics(replace(plan.metrics, verified=False))
    write_plan(tmp_path / "trajectories.json", plan)
    export_plan_dir(plan, tmp_path, "ardupilot")
    return tmp_path


def test_upload_cli_json_against_stub(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from sitl_stub import FleetConfig, StubFleet

    d = _plan_dir(tmp_path)
    with StubFleet(FleetConfig(vehicles=2, homes_file=str(d / "fleet.json"), **STUB)) as stub:
        args = ["upload", str(d), "--json", "--timeout-ms", "500", "--feasibility-wait-ms", "0"]
        for k, (h, p) in enumerate(stub.addresses):
            args += ["--vehicle", f"{k}=udpout:{h}:{p}"]
        code = main(args)
        out = json.loads(capsys.readouterr().out)
        stored = stub.stored_mission(0)
    assert code == 0 and out["all_accepted"] is True
    assert [v["result"] for v in out["vehicles"]] == ["ACCEPTED", "ACCEPTED"]
    n_sent = prepare_upload(d).missions[0].mission
    assert len(stored) == len(n_sent) + 1  # ardupilot: home at seq 0


def test_upload_cli_refuses_unverified_plan_and_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    d = _plan_dir(tmp_path, verified=False)
    assert main(["upload", str(d), "--vehicle", "0=udpout:127.0.0.1:9"]) == 1
    assert "never uploaded" in capsys.readouterr().err
    d2 = _plan_dir(tmp_path / "ok")
    assert main(["upload", str(d2), "--vehicle", "zero=udpout:127.0.0.1:9"]) == 2
    assert "ID=CONNECTION" in capsys.readouterr().err
    assert main(["upload", str(d2), "--vehicle", "7=udpout:127.0.0.1:9"]) == 2
    assert "no such vehicle" in capsys.readouterr().err
    assert main(["upload", str(tmp_path / "nope"), "--fleet-base-port", "14550"]) == 2


def test_fly_cli_default_scenario_from_another_directory(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.chdir(tmp_path)  # the default scenario must be found beside the package, not only in the cwd
    code = main(["fly", "--out", str(tmp_path / "run"), "--json", "--png"])
    out = json.loads(capsys.readouterr().out)
    assert out["scenario"] == "paper-5" and out["fleet"]["all_accepted"] is True
    assert code == (0 if out["ok"] else 1)
    assert out["fleet"]["all_completed"] is True and code == 0
    assert (tmp_path / "run" / "report.json").is_file() and (tmp_path / "run" / "plan.png").is_file()


def test_fly_cli_bad_scenario_is_usage_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["fly", str(tmp_path / "missing.toml"), "--out", str(tmp_path / "x")]) == 2
    assert "not found" in capsys.readouterr().err


def test_stub_process_spawned_ahead_starts_with_its_late_configuration() -> None:
    """fly spawns the stub's process before planning and configures it after: the fleet that comes up is the one
    configured late; a bad late configuration is a clear LinkError; a spawned child never configured goes away."""
    from gcs_planner.errors import LinkError
    from gcs_planner.service.stub_process import StubProcess

    early = StubProcess().spawn()
    try:
        early.start(vehicles=3, base_port=0, profile="px4")
        assert len(early.addresses) == 3 and early.sysids == [1, 2, 3]
        assert [v["profile"] for v in early.report()["vehicles"]] == ["px4"] * 3
    finally:
        early.stop()
    bad = StubProcess().spawn()
    with pytest.raises(LinkError, match="vehicles"):
        bad.start(vehicles=0, base_port=0)
    idle = StubProcess().spawn()
    proc = idle._proc
    t0 = time.monotonic()
    idle.stop()
    assert not proc.is_alive() and time.monotonic() - t0 < 11.0


def test_a_fleet_that_flew_closer_than_its_separation_is_not_ok() -> None:
    """As PX4 SITL flew the paper-5 missions without a model of its motion: all completed, 4.35 m apart for 5 m
    required. That is no success; the same fleet 5.2 m apart is; a lone vehicle has no separation to keep."""
    from gcs_planner.service.fly import FlyReport
    from gcs_planner.service.results import FleetResult, FlightOutcome, VehicleResult

    def vehicle(k: int) -> VehicleResult:
        return VehicleResult(vehicle_id=k, sysid=k + 1, connection="x", accepted=True, result="ACCEPTED",
                             flight=FlightOutcome(True, True, True))

    def report(n: int, sep: float | None) -> FlyReport:
        fleet = FleetResult(vehicles=tuple(vehicle(k) for k in range(n)), flown=True, min_separation_m=sep)
        assert fleet.all_completed
        return FlyReport("s", "trsco", "px4", 1.0, "out", fleet, {}, 5.0, sep, 0)

    assert not report(5, 4.35).ok and report(5, 5.2).ok
    assert not report(5, None).ok  # no positions: nothing shows the fleet kept apart
    assert report(1, None).ok
