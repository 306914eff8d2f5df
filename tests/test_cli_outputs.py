"""CLI output paths (review findings 9 and 10): an unwritable --out or a closed stdout pipe is one clear line, no
traceback; a plan directory is never left mixing new trajectories with an older fleet's mission files."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import pytest
from _e2e_plans import strip_plan

import gcs_planner.cli.plan_cmd as plan_cmd
from gcs_planner.cli.main import main
from gcs_planner.errors import OutputError
from gcs_planner.files import write_text_atomic
from gcs_planner.mission.export import export_plan_dir
from gcs_planner.planning.trajectories import write_plan
from gcs_planner.planning.verify import verify_plan
from gcs_planner.service.upload import prepare_upload

ROOT = Path(__file__).resolve().parents[1]


def test_export_and_plan_to_an_impossible_directory_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    traj = tmp_path / "trajectories.json"
    write_plan(traj, strip_plan(2))
    assert main(["export", str(traj), "--out", "/dev/null/x"]) == 2
    err = capsys.readouterr().err
    assert "/dev/null/x" in err and "Traceback" not in err and err.count("\n") == 1
    assert main(["plan", str(ROOT / "missions/paper-5.toml"), "--out", "/dev/null/x"]) == 2
    assert "/dev/null/x" in capsys.readouterr().err


def test_atomic_write_under_a_file_is_an_output_error(tmp_path: Path) -> None:
    (tmp_path / "f").write_text("x")
    with pytest.raises(OutputError, match="f/out.txt|not a directory"):
        write_text_atomic(tmp_path / "f" / "out.txt", "hello")


def test_closed_stdout_pipe_is_not_a_traceback(tmp_path: Path) -> None:
    write_plan(tmp_path / "trajectories.json", strip_plan(3))
    p = subprocess.Popen([sys.executable, "-c", "from gcs_planner.cli.main import run; run()", "verify",
                          str(tmp_path), "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=ROOT)
    assert p.stdout is not None and p.stderr is not None
    p.stdout.close()  # the reader (`| head`) is gone before anything is written
    err = p.stderr.read().decode()
    p.wait(timeout=60)
    assert "Traceback" not in err and "BrokenPipeError" not in err, err


def _fake_planner(monkeypatch: pytest.MonkeyPatch, plan) -> None:  # type: ignore[no-untyped-def]
    monkeypatch.setattr(plan_cmd, "load_scenario", lambda path: SimpleNamespace(name="strips"))
    monkeypatch.setattr(plan_cmd, "plan_scenario_full",
                        lambda scenario, method, progress=None, firmware=None: SimpleNamespace(
                            plan=plan, report=verify_plan(plan)))


def test_plan_into_an_old_plan_dir_removes_stale_vehicle_files(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    old = strip_plan(3)
    write_plan(tmp_path / "trajectories.json", old)
    export_plan_dir(old, tmp_path, "ardupilot")
    _fake_planner(monkeypatch, strip_plan(2))
    assert main(["plan", "x.toml", "--out", str(tmp_path), "--json"]) == 0
    names = sorted(p.name for p in tmp_path.iterdir() if not p.name.startswith("."))
    assert "vehicle-2.plan" not in names and "vehicle-2.waypoints" not in names
    assert json.loads((tmp_path / "fleet.json").read_text())["vehicles"][-1]["id"] == 1
    assert set(prepare_upload(tmp_path).missions) == {0, 1}


def test_failed_export_leaves_no_old_fleet_beside_new_trajectories(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                                   capsys: pytest.CaptureFixture[str]) -> None:
    old = strip_plan(2)
    write_plan(tmp_path / "trajectories.json", old)
    export_plan_dir(old, tmp_path, "ardupilot")
    new = strip_plan(2)
    new = replace(new, drones=(new.drones[0], replace(new.drones[1], id=300)))  # no MAVLink sysid: export fails
    _fake_planner(monkeypatch, new)
    assert main(["plan", "x.toml", "--out", str(tmp_path), "--json"]) == 1
    out = json.loads(capsys.readouterr().out)
    assert "mission export failed" in out["note"]
    assert not (tmp_path / "fleet.json").exists()
    assert not list(tmp_path.glob("vehicle-*"))
    assert json.loads((tmp_path / "trajectories.json").read_text())["drones"][1]["id"] == 300


@pytest.mark.parametrize(("argv", "never"), [
    (["--help"], ("numpy", "matplotlib", "scipy", "cvxpy", "pymavlink", "gcs_planner.planning.methods")),
    (["check", "missions/examples/paper-5"], ("matplotlib", "scipy", "cvxpy", "pymavlink",
                                               "gcs_planner.planning.methods", "gcs_planner.planning.trsco")),
])
def test_help_and_check_never_load_the_planner_or_matplotlib(argv: list[str], never: tuple[str, ...]) -> None:
    """Sub-commands import what they use when they run: `--help` and `check` answer at once."""
    code = ("import contextlib, io, sys\nfrom gcs_planner.cli.main import main\n"
            "with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):\n"
            f"    rc = main({argv!r})\n"
            f"print(rc, [m for m in {never!r} if m in sys.modules])\n")
    root = Path(__file__).resolve().parents[1]
    out = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True, timeout=60,
                         check=True).stdout.split(maxsplit=1)
    assert out[0] == "0" and out[1].strip() == "[]", out
