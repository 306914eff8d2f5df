"""trajectories.json reader and verifier inputs: values the verifier cannot give a verdict on are refused
when read (naming the field), and a Plan built in code with them gets a violation, never an exception."""

from __future__ import annotations

import json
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
