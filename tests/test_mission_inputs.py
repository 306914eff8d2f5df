"""fleet.json reader and pre-upload checks on values they cannot judge: refused with the field named, or
reported as a problem (a fleet built in code), never an exception."""

from __future__ import annotations

import json
import math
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


def test_deg_to_e7_refuses_what_int32_cannot_hold() -> None:
    from gcs_planner.errors import EncodingError
    from gcs_planner.mission.items import deg_to_e7

    assert deg_to_e7(52.5200001) == 525200001 and deg_to_e7(-180.0) == -1_800_000_000
    assert deg_to_e7(214.7483647) == 2**31 - 1
    for bad in (math.nan, math.inf, 1e300, 214.75, -214.75):
        with pytest.raises(EncodingError, match="must be a finite int32"):
            deg_to_e7(bad)


def test_encode_refuses_far_off_points_built_in_code() -> None:
    from gcs_planner.errors import EncodingError
    from gcs_planner.geo import Origin

    plan = sample_plan(1)
    d = plan.drones[0]
    far = replace(d, waypoints_m=(d.waypoints_m[0], (1e300, 1e300, 30.0), *d.waypoints_m[2:]))
    with pytest.raises(EncodingError, match=r"drone 0: waypoint 1 \(1e\+300, 1e\+300\) is more than 1e\+06 m"):
        encode_vehicle(replace(plan, drones=(far,)), far)
    high = replace(plan, origin=Origin(plan.origin.lat_deg, plan.origin.lon_deg, 1e300))
    with pytest.raises(EncodingError, match="origin.alt_amsl_m 1e\\+300 m is outside"):
        encode_vehicle(high, d)


@pytest.mark.parametrize("mutate, message", [
    (lambda d: d["vehicles"][0]["home"].update(alt_amsl_m=1e300), r"vehicles\[0\].home.alt_amsl_m 1e\+300 m"),
    (lambda d: d["origin"].update(alt_amsl_m=-1e5), r"origin.alt_amsl_m -100000 m is outside"),
    (lambda d: d["vehicles"][0].update(pad_m=[1e7, 0.0]), r"vehicles\[0\].pad_m \(1e\+07, 0\) is more than"),
    (lambda d: d.update(area=[[-1e9, 0.0], [10.0, 10.0]]), r"area\[0\] \(-1e\+09, 0\) is more than"),
])
def test_fleet_reader_bounds_coordinates(tmp_path: Path, mutate, message) -> None:
    export_plan_dir(sample_plan(2), tmp_path)
    path = tmp_path / "fleet.json"
    doc = json.loads(path.read_text())
    mutate(doc)
    path.write_text(json.dumps(doc))
    with pytest.raises(FileFormatError, match=message):
        read_fleet(path)


def test_plan_reader_bounds_home() -> None:
    from gcs_planner.mission.encode import pad_home
    from gcs_planner.mission.qgc_plan import plan_to_json, read_qgc_plan_full

    plan = sample_plan(1)
    d = plan.drones[0]
    doc = plan_to_json(encode_vehicle(plan, d), pad_home(plan, d), "ardupilot")
    assert read_qgc_plan_full(json.dumps(doc))[1] == pad_home(plan, d)
    doc["mission"]["plannedHomePosition"][2] = 1e300
    with pytest.raises(FileFormatError, match=r"plannedHomePosition\[2\] \(alt_amsl\) 1e\+300 m is outside"):
        read_qgc_plan_full(json.dumps(doc))
