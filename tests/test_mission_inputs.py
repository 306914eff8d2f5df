"""fleet.json reader and pre-upload checks on values they cannot judge: refused with the field named, or
reported as a problem (a fleet built in code), never an exception."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest

from gcs_planner.errors import FileFormatError
from gcs_planner.mission.checks import check_missions
from gcs_planner.mission.encode import encode_vehicle
from gcs_planner.mission.export import export_plan_dir, fleet_for_plan
from gcs_planner.mission.fleet_file import read_fleet
from gcs_planner.mission.samples import sample_plan

BOWTIE = ((40.0, 40.0), (50.0, 50.0), (50.0, 40.0), (40.0, 50.0))


def test_fleet_reader_refuses_self_intersecting_zone(tmp_path: Path) -> None:
    export_plan_dir(sample_plan(2), tmp_path)
    path = tmp_path / "fleet.json"
    doc = json.loads(path.read_text())
    doc["no_fly_zones"] = [[list(p) for p in BOWTIE]]
    path.write_text(json.dumps(doc))
    with pytest.raises(FileFormatError, match=r"fleet.json: no_fly_zones\[0\] is not a simple polygon"):
        read_fleet(path)


def test_check_reports_a_bowtie_fleet_built_in_code() -> None:
    plan = sample_plan(1)
    vm = encode_vehicle(plan, plan.drones[0])
    fleet = replace(fleet_for_plan(plan, "ardupilot"), no_fly_zones=(BOWTIE,))
    problems = [p.text for p in check_missions(vm, fleet)]
    assert len(problems) == 1 and "no-fly zone 0 of fleet.json is not a simple polygon" in problems[0], problems


@pytest.mark.parametrize("key, value, message", [
    ("clearance_m", -1.0, r"limits.clearance_m must be within 0..10000 m, got -1.0"),
    ("separation_m", 1e7, r"limits.separation_m must be within 0..10000 m"),
    ("altitude_max_m", 1e300, r"must satisfy 0 < min < max <= 100000 m"),
    ("speed_mps", 1e6, r"limits.speed_mps must be within"),
])
def test_fleet_reader_range_checks_limits(tmp_path: Path, key: str, value: float, message: str) -> None:
    export_plan_dir(sample_plan(2), tmp_path)
    path = tmp_path / "fleet.json"
    doc = json.loads(path.read_text())
    doc["limits"][key] = value
    path.write_text(json.dumps(doc))
    with pytest.raises(FileFormatError, match=message):
        read_fleet(path)
