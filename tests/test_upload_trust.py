"""prepare_upload trusts nothing stored: the verifier runs again, the verified flag must be the boolean true and
fleet.json must be the export of the verified trajectories (review finding 1)."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest
from _e2e_plans import strip_plan

from gcs_planner.errors import FileFormatError, PlanningError
from gcs_planner.mission.export import export_plan_dir
from gcs_planner.planning.trajectories import write_plan
from gcs_planner.service.upload import prepare_upload


def _dir(tmp_path: Path, n: int = 2) -> Path:
    plan = strip_plan(n)
    write_plan(tmp_path / "trajectories.json", plan)
    export_plan_dir(plan, tmp_path, "ardupilot")
    return tmp_path


def _edit(path: Path, fn) -> None:  # type: ignore[no-untyped-def]
    data = json.loads(path.read_text())
    fn(data)
    path.write_text(json.dumps(data))


def test_truthy_non_boolean_verified_flag_is_refused(tmp_path: Path) -> None:
    d = _dir(tmp_path)
    _edit(d / "trajectories.json", lambda j: j["metrics"].__setitem__("verified", "no"))
    with pytest.raises(PlanningError, match="'no'"):
        prepare_upload(d)


def test_stored_verified_true_does_not_bypass_the_verifier(tmp_path: Path) -> None:
    d = _dir(tmp_path)
    plan = strip_plan(2)
    bad = plan.drones[0]
    pts = tuple((x, y, 80.0) if k == 2 else (x, y, z) for k, (x, y, z) in enumerate(bad.waypoints_m))
    tampered = replace(plan, drones=(replace(bad, waypoints_m=pts), plan.drones[1]))
    assert tampered.metrics is not None and tampered.metrics.verified is True  # the stale claim
    write_plan(d / "trajectories.json", tampered)
    with pytest.raises(PlanningError, match="verifier rejects"):
        prepare_upload(d)


@pytest.mark.parametrize("what", ["limits", "zone", "pad", "home", "area", "origin", "vehicle"])
def test_fleet_json_differing_from_the_plan_is_refused(tmp_path: Path, what: str) -> None:
    d = _dir(tmp_path)
    assert prepare_upload(d).missions  # consistent as exported

    def tamper(j: dict) -> None:
        if what == "limits":
            j["limits"]["altitude_max_m"] = 120.0
        elif what == "zone":
            j["no_fly_zones"] = [[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]]
        elif what == "pad":
            j["vehicles"][0]["pad_m"] = [j["vehicles"][0]["pad_m"][0] + 30.0, j["vehicles"][0]["pad_m"][1]]
        elif what == "home":
            j["vehicles"][1]["home"]["lat"] += 0.001
        elif what == "area":
            j["area"][1][0] += 500.0
        elif what == "origin":
            j["origin"]["lon"] += 0.01
        else:
            j["vehicles"].pop()

    _edit(d / "fleet.json", tamper)
    with pytest.raises(FileFormatError, match="trajectories.json says"):
        prepare_upload(d)
