"""Hostile map files: the GeoJSON reader (through a scenario) and the footprints of trajectories.json raise only
PlannerError subclasses with one clear line, whatever the document (mutations of the district example)."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_fuzz_readers import _dumps, _mutate, _only_planner_errors

from gcs_planner.planning.trajectories import plan_from_json
from gcs_planner.world.scenario import load_scenario

EXAMPLES = int(os.environ.get("GCS_FUZZ_EXAMPLES", "250")) // 2
FUZZ = settings(max_examples=EXAMPLES, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
DISTRICT = Path(__file__).resolve().parents[1] / "missions" / "district-geojson"


@pytest.fixture(scope="module")
def district(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """The example as one FeatureCollection with kinds, its scenario, and a plan's JSON holding its footprints."""
    d = tmp_path_factory.mktemp("map")
    feats = []
    for name, kind in (("buildings", "building"), ("zones", "no_fly_zone"), ("pads", "pad"), ("area", "area")):
        for f in json.loads((DISTRICT / f"{name}.geojson").read_text())["features"]:
            f["properties"]["kind"] = kind
            feats.append(f)
    text = (DISTRICT / "district.toml").read_text()
    head, tail = text.split("[map]")
    tail = "\n".join(line for line in tail.splitlines() if ".geojson" not in line)
    (d / "s.toml").write_text(head + '[map]\nfeatures = "all.geojson"' + tail)
    fc = {"type": "FeatureCollection", "features": feats}
    (d / "all.geojson").write_text(json.dumps(fc))
    scenario = load_scenario(d / "s.toml")
    from gcs_planner.planning.service import plan_scenario_full

    plan = plan_scenario_full(scenario, "reference").plan
    return {"dir": d, "fc": fc, "plan": plan.to_json()}


@FUZZ
@given(data=st.data())
def test_map_mutations_raise_only_planner_errors(district: dict[str, Any], data: st.DataObject) -> None:
    doc = _mutate(district["fc"], data, data.draw(st.integers(1, 4)))
    (district["dir"] / "all.geojson").write_text(_dumps(doc))
    _only_planner_errors(lambda: load_scenario(district["dir"] / "s.toml"))


@FUZZ
@given(data=st.data())
def test_footprint_mutations_raise_only_planner_errors(district: dict[str, Any], data: st.DataObject) -> None:
    doc = dict(district["plan"])
    doc["footprints"] = _mutate(doc["footprints"], data, data.draw(st.integers(1, 3)))
    _only_planner_errors(lambda: plan_from_json(doc))
