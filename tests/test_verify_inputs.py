"""trajectories.json reader and verifier inputs: values the verifier cannot give a verdict on are refused
when read (naming the field), and a Plan built in code with them gets a violation, never an exception."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import pytest

from gcs_planner.errors import FileFormatError
from gcs_planner.mission.samples import sample_plan
from gcs_planner.planning.trajectories import plan_from_json, read_plan
from gcs_planner.planning.verify import verify_plan

BOWTIE = [[40.0, 40.0], [50.0, 50.0], [50.0, 40.0], [40.0, 50.0]]


def _doc() -> dict:
    return json.loads(json.dumps(sample_plan(2).to_json()))


def test_reader_refuses_self_intersecting_zone(tmp_path: Path) -> None:
    doc = _doc()
    doc["no_fly_zones"] = [[[0.0, 0.0], [5.0, 0.0], [5.0, 5.0]], BOWTIE]
    path = tmp_path / "trajectories.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(FileFormatError, match=r"no_fly_zones\[1\] is not a simple polygon \(Self-intersection"):
        read_plan(path)
    doc["no_fly_zones"] = [[[0.0, 0.0], [5.0, 0.0], [10.0, 0.0]]]
    with pytest.raises(FileFormatError, match=r"no_fly_zones\[0\] is not a simple polygon"):
        plan_from_json(doc)
    doc["no_fly_zones"] = [[[0.0, 0.0], [5.0, 0.0], [5.0, 5.0], [0.0, 0.0]]]  # closed ring: fine
    assert len(plan_from_json(doc).no_fly_zones) == 1


def test_verify_flags_a_bowtie_built_in_code() -> None:
    plan = sample_plan(2)
    assert verify_plan(plan).ok
    bad = replace(plan, no_fly_zones=(tuple(tuple(p) for p in BOWTIE),))
    report = verify_plan(bad)
    assert not report.ok
    assert {(v.kind, v.detail) for v in report.violations} == {
        ("no_fly", "no-fly zone 0 is not a simple polygon with area")}


@pytest.mark.parametrize("mutate, message", [
    (lambda d: d["limits"].update(clearance_m=-1.0), r"limits.clearance_m must be within 0..10000 m, got -1.0"),
    (lambda d: d["limits"].update(separation_m=-5.0), r"limits.separation_m must be within 0..10000 m"),
    (lambda d: d["limits"].update(deviation_m=-0.1), r"limits.deviation_m must be within 0..10000 m"),
    (lambda d: d["limits"].update(clearance_m=1e5), r"limits.clearance_m must be within 0..10000 m, got 100000.0"),
    (lambda d: d["limits"].update(altitude_min_m=-5.0), r"must satisfy 0 < min < max <= 100000 m"),
    (lambda d: d["limits"].update(max_path_m=-1.0), r"limits.max_path_m must be within"),
    (lambda d: d["limits"].update(speed_mps=1e9), r"limits.speed_mps must be within \(0, 1000\] m/s"),
    (lambda d: d["city"].update(cell_m=1e-9), r"city.cell_m must be within 0.001..10000 m, got 1e-09"),
])
def test_reader_range_checks_limits_and_cell(mutate, message) -> None:
    doc = _doc()
    mutate(doc)
    with pytest.raises(FileFormatError, match=message):
        plan_from_json(doc)


def test_verify_extreme_limits_built_in_code_stays_bounded() -> None:
    """cell_m 1e-9 with clearance_m 1e5 made the candidate window 2e14 cells wide (MemoryError): the window is
    clipped to the grid and taken in chunks, and the verdict is still exact."""
    import numpy as np

    plan = sample_plan(2)
    heights = np.zeros((40, 40))
    heights[10:12, 10:12] = 30.0
    for cell, clearance in ((1e-9, 1e5), (1e-3, 1e4), (1.0, 1e4)):
        extreme = replace(plan, cell_m=cell, heights_m=heights, limits=replace(plan.limits, clearance_m=clearance))
        report = verify_plan(extreme)
        assert {v.kind for v in report.violations} == {"clearance"}, (cell, report.violations[:3])
        assert math.isfinite(report.min_clearance_m) and report.min_clearance_m < clearance


@pytest.mark.parametrize("mutate, message", [
    (lambda d: d["drones"][0]["waypoints_m"].__setitem__(1, [1e300, 1e300, 30.0]),
     r"drones\[0\].waypoints_m\[1\] \(1e\+300, 1e\+300\) is more than 1e\+06 m from the origin"),
    (lambda d: d["drones"][0]["waypoints_m"].__setitem__(1, [1.0, 1.0, 1e6]),
     r"drones\[0\].waypoints_m\[1\] z 1e\+06 m is outside -10000..100000 m"),
    (lambda d: d["origin"].update(alt_amsl_m=1e300), r"origin.alt_amsl_m 1e\+300 m is outside"),
    (lambda d: d["drones"][0].update(pad_m=[-2e6, 0.0]), r"drones\[0\].pad_m \(-2e\+06, 0\) is more than"),
    (lambda d: d["city"]["heights_m"][0].__setitem__(0, 1e200), r"city.heights_m must be within 0..100000 m"),
])
def test_reader_bounds_coordinates(mutate, message) -> None:
    doc = _doc()
    mutate(doc)
    with pytest.raises(FileFormatError, match=message):
        plan_from_json(doc)


def test_reader_requires_times_to_start_at_zero() -> None:
    doc = _doc()
    doc["drones"][1]["times_s"] = [t + 5.0 for t in doc["drones"][1]["times_s"]]
    with pytest.raises(FileFormatError, match=r"drones\[1\].times_s\[0\] must be 0 \(the common mission start"):
        plan_from_json(doc)
