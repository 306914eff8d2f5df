"""`gcs-planner plan` / `verify`, the planning service and the metrics, end to end on small scenarios."""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from gcs_planner.cli.main import main
from gcs_planner.errors import PlanningError
from gcs_planner.geo import Origin
from gcs_planner.planning import service
from gcs_planner.planning.method import MethodResult
from gcs_planner.planning.methods import METHODS
from gcs_planner.planning.metrics import coverage, path_length_m, smoothness
from gcs_planner.planning.trajectories import DroneTrajectory, Plan, read_plan
from gcs_planner.world.scenario import Limits, parse_scenario

MISSIONS = Path(__file__).resolve().parents[1] / "missions"


def _open_scenario(tmp_path: Path) -> Path:
    """One drone over a 40 m square with no buildings: the naive flight is safe."""
    data = tomllib.loads((MISSIONS / "paper-5.toml").read_text())
    text = (MISSIONS / "paper-5.toml").read_text()
    text = text.replace("size_cells = 50", "size_cells = 20").replace("density = 0.25", "density = 0.0")
    text = text.replace("drones = 5", "drones = 1").replace('name = "paper-5"', 'name = "open-1"')
    assert data["fleet"]["drones"] == 5 and "density = 0.0" in text
    path = tmp_path / "open-1.toml"
    path.write_text(text)
    return path


def test_plan_writes_directory_and_reports_unverified(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "p5"
    rc = main(["plan", str(MISSIONS / "paper-5.toml"), "--out", str(out), "--method", "reference", "--png"])
    text = capsys.readouterr().out
    assert rc == 1  # the naive flight clips buildings: written, but not verified
    assert "verified: NO" in text
    for name in ("trajectories.json", "plan.png"):
        assert (out / name).stat().st_size > 0
    assert (out / "plan.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    raw = json.loads((out / "trajectories.json").read_text())
    for key in ("scenario", "method", "origin", "city", "limits", "area", "no_fly_zones", "drones", "metrics"):
        assert key in raw
    for key in ("path_length_m", "smoothness", "coverage_m2", "coverage_fraction", "paper_coverage_m2",
                "solve_time_s", "iterations", "verified", "min_clearance_m", "min_separation_m"):
        assert key in raw["metrics"]
    assert raw["metrics"]["verified"] is False and raw["metrics"]["status"] == "reference"
    assert raw["limits"]["speed_mps"] == 5.0
    plan = read_plan(out / "trajectories.json")
    assert len(plan.drones) == 5 and all(d.waypoints_m[0][2] == 0.0 for d in plan.drones)
    rc = main(["verify", str(out), "--json"])
    report = json.loads(capsys.readouterr().out)
    assert rc == 1 and report["ok"] is False and report["violations"]
    assert {v["kind"] for v in report["violations"]} >= {"clearance"}


def test_plan_and_verify_pass_on_open_ground(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    scen = _open_scenario(tmp_path)
    out = tmp_path / "open"
    rc = main(["plan", str(scen), "--out", str(out), "--method", "reference", "--json"])
    result = json.loads(capsys.readouterr().out)
    assert rc == 0, result["verify"]
    assert result["metrics"]["verified"] is True and result["verify"]["violations"] == []
    assert 0.5 < result["metrics"]["coverage_fraction"] <= 1.0
    assert main(["verify", str(out / "trajectories.json")]) == 0
    assert "OK" in capsys.readouterr().out


def test_bad_input_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text((MISSIONS / "paper-5.toml").read_text().replace("density = 0.25", "density = 2.5"))
    assert main(["plan", str(bad), "--out", str(tmp_path / "x")]) == 2
    assert "city.density" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()  # nothing half-written
    assert main(["plan", str(bad), "--out", str(tmp_path / "x"), "--method", "nope"]) == 2
    assert main(["verify", str(tmp_path / "missing")]) == 2


def test_missing_method_is_not_available(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                         capsys: pytest.CaptureFixture) -> None:
    monkeypatch.setitem(METHODS, "ghost", "gcs_planner.planning.ghost_method:plan")
    rc = main(["plan", str(_open_scenario(tmp_path)), "--out", str(tmp_path / "g"), "--method", "ghost"])
    assert rc == 1
    assert "not available" in capsys.readouterr().err


def test_method_without_trajectories_raises_with_reason(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    def nothing(*_args, **_kw) -> MethodResult:
        return MethodResult((), "infeasible", 3, reason="drone 2 cannot reach preset 7")

    monkeypatch.setattr(service, "run_method", nothing)
    scenario = parse_scenario(tomllib.loads(_open_scenario(tmp_path).read_text()))
    with pytest.raises(PlanningError, match="drone 2 cannot reach preset 7") as info:
        service.plan_scenario(scenario, "reference")
    assert info.value.reason == "drone 2 cannot reach preset 7"


def test_service_times_and_verifies(tmp_path: Path) -> None:
    scenario = parse_scenario(tomllib.loads(_open_scenario(tmp_path).read_text()))
    plan = service.plan_scenario(scenario, "reference")
    m = plan.metrics
    assert m is not None and m.verified is True and m.solve_time_s > 0
    assert m.extra["status"] == "reference" and m.extra["iteration_times_s"] == []
    assert m.path_length_m == pytest.approx(path_length_m(plan))


def test_metrics_on_a_straight_flight() -> None:
    wps = ((5.0, 20.0, 0.0), (5.0, 20.0, 20.0), (35.0, 20.0, 20.0), (35.0, 20.0, 0.0))
    d = DroneTrajectory(0, (5.0, 20.0), wps, (0.0, 4.0, 10.0, 14.0), (None,) * 4)
    plan = Plan("m", "m", Origin(0.0, 0.0, 0.0), 2.0, np.zeros((20, 20)),
                Limits(20.0, 50.0, 5.0, 5.0, 3.0), 5.0, ((-10.0, -10.0), (50.0, 50.0)), (), (d,))
    assert path_length_m(plan) == pytest.approx(70.0)
    assert smoothness(plan) == pytest.approx(2 * math.hypot(30.0, 20.0))
    r = 20.0 * math.tan(math.radians(10.0))
    area, frac, paper = coverage(plan, 20.0)
    assert paper == pytest.approx(30.0 * 2 * r, rel=1e-6)  # the strip, no caps, no union
    expected = 30.0 * 2 * r + math.pi * r * r  # the union: strip plus two half-disc caps
    assert area == pytest.approx(expected, rel=0.08)
    assert frac == pytest.approx(area / 1600.0)
    # flying the same line twice doubles the paper figure but not the screened area
    twice = DroneTrajectory(0, (5.0, 20.0), wps[:3] + ((5.0, 20.0, 20.0), (5.0, 20.0, 0.0)),
                            (0.0, 4.0, 10.0, 16.0, 20.0), (None,) * 5)
    plan2 = Plan("m", "m", plan.origin, 2.0, plan.heights_m, plan.limits, 5.0, plan.area_m, (), (twice,))
    area2, _, paper2 = coverage(plan2, 20.0)
    assert paper2 == pytest.approx(2 * paper) and area2 == pytest.approx(area)


def test_plan_png_only_on_request_and_a_stale_one_goes(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "p"
    assert main(["plan", str(MISSIONS / "paper-5.toml"), "--out", str(out), "--method", "reference", "--png"]) == 1
    assert (out / "plan.png").is_file()
    assert main(["plan", str(MISSIONS / "paper-5.toml"), "--out", str(out), "--method", "reference"]) == 1
    # not drawn this time: the earlier plan's picture must not stand beside the new trajectories
    assert not (out / "plan.png").exists() and (out / "trajectories.json").is_file()
    assert "plan.png" in capsys.readouterr().out  # named as removed
