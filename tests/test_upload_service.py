"""Upload service without vehicles: where vehicles are, option validation, refusals before anything is sent."""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

import pytest
from _e2e_plans import strip_plan

from gcs_planner.cli.upload_cmd import add_arguments, options_from_args, parse_vehicle_args
from gcs_planner.errors import FileFormatError, PlanningError
from gcs_planner.mission.export import export_plan_dir
from gcs_planner.mission.fleet_file import read_fleet
from gcs_planner.planning.trajectories import write_plan
from gcs_planner.service.results import UploadOptions
from gcs_planner.service.upload import prepare_from, prepare_upload, targets_for, upload_fleet


def _dir(tmp_path: Path, n: int = 3) -> Path:
    plan = strip_plan(n)
    write_plan(tmp_path / "trajectories.json", plan)
    export_plan_dir(plan, tmp_path, "ardupilot")
    return tmp_path


def test_targets_from_base_port_and_from_vehicle_map(tmp_path: Path) -> None:
    fleet = read_fleet(_dir(tmp_path) / "fleet.json")
    ts = targets_for(fleet, base_port=14550, host="10.0.0.9")
    assert [t.connection for t in ts] == [f"udpout:10.0.0.9:{14550 + k}" for k in range(3)]
    assert [t.sysid for t in ts] == [v.sysid for v in fleet.vehicles]
    assert [t.home for t in ts] == [v.home for v in fleet.vehicles]
    ts = targets_for(fleet, vehicles={2: "udpin:0.0.0.0:14550", 0: "udpin:0.0.0.0:14550"})
    assert [t.vehicle_id for t in ts] == [0, 2] and ts[1].sysid == fleet.vehicles[2].sysid
    with pytest.raises(FileFormatError, match="no such vehicle"):
        targets_for(fleet, vehicles={9: "udpout:127.0.0.1:1"})
    with pytest.raises(FileFormatError, match="--vehicle ID=CONNECTION"):
        targets_for(fleet)
    with pytest.raises(FileFormatError, match="out of range"):
        targets_for(fleet, base_port=65534)


def test_vehicle_args_and_options_validation(tmp_path: Path) -> None:
    assert parse_vehicle_args(["3=udpout:127.0.0.1:14551", "4=udpin:0.0.0.0:14550"]) == {
        3: "udpout:127.0.0.1:14551", 4: "udpin:0.0.0.0:14550"}
    for bad in (["x=udpout:h:1"], ["3udpout:h:1"], ["3=tcp:h:1"], ["1=udpout:h:1", "1=udpout:h:2"]):
        with pytest.raises(FileFormatError):
            parse_vehicle_args(bad)
    p = argparse.ArgumentParser()
    add_arguments(p)
    args = p.parse_args([str(tmp_path), "--fleet-base-port", "14550", "--timeout-ms", "250", "--retries", "7"])
    o = options_from_args(args)
    assert o.timeout_s == 0.25 and o.retries == 7 and o.gcs_sysid == 245 and o.gcs_compid == 190
    for extra in (["--retries", "-1"], ["--timeout-ms", "0"], ["--gcs-sysid", "0"]):
        with pytest.raises(FileFormatError):
            options_from_args(p.parse_args([str(tmp_path), "--fleet-base-port", "1"] + extra))
    key = tmp_path / "key"
    key.write_text("00" * 32)
    o = options_from_args(p.parse_args([str(tmp_path), "--fleet-base-port", "1", "--signing-key-file", str(key)]))
    assert o.signing_key == bytes(32)
    with pytest.raises(FileFormatError, match="cannot read"):
        options_from_args(p.parse_args([str(tmp_path), "--fleet-base-port", "1", "--signing-key-file",
                                        str(tmp_path / "nokey")]))


def test_prepare_refuses_missing_files_and_unverified_plans(tmp_path: Path) -> None:
    with pytest.raises(FileFormatError, match="not a plan directory"):
        prepare_upload(tmp_path / "absent")
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileFormatError, match="trajectories.json is missing"):
        prepare_upload(tmp_path / "empty")
    d = _dir(tmp_path / "unverified")
    plan = strip_plan(3)
    assert plan.metrics is not None
    write_plan(d / "trajectories.json", plan.with_metrics(replace(plan.metrics, verified=False)))
    with pytest.raises(PlanningError, match="never uploaded"):
        prepare_upload(d)
    ok = prepare_upload(_dir(tmp_path / "ok"))
    assert set(ok.missions) == {0, 1, 2} and all(p == () for p in ok.problems.values())


def test_failing_checks_refuse_before_anything_is_sent(tmp_path: Path) -> None:
    d = _dir(tmp_path)
    plan = strip_plan(3)
    fleet = read_fleet(d / "fleet.json")
    # vehicle 1 flies above the altitude band: its checks fail
    bad = plan.drones[1]
    pts = tuple((x, y, 60.0 if 0 < k < len(bad.waypoints_m) - 1 else z) for k, (x, y, z) in enumerate(bad.waypoints_m))
    plan = replace(plan, drones=(plan.drones[0], replace(bad, waypoints_m=pts), plan.drones[2]))
    prepared = prepare_from(plan, fleet)
    assert prepared.problems[1] and not prepared.problems[0]
    assert any("altitude_max_m" in p for p in prepared.problems[1])
    targets = targets_for(fleet, base_port=9)  # nobody listens: a contact attempt would take the heartbeat bound
    t0 = time.monotonic()
    res = upload_fleet(prepared, targets, UploadOptions(heartbeat_timeout_s=5.0), fly=True)
    assert time.monotonic() - t0 < 1.0  # nothing was sent to anyone
    by_id = {v.vehicle_id: v for v in res.vehicles}
    assert by_id[1].result == "CHECK_FAILED" and "altitude_max_m" in by_id[1].reason
    assert by_id[0].result == by_id[2].result == "NOT_SENT"
    assert not res.all_accepted and not res.flown and "none was armed" in res.note
