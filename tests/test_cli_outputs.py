"""CLI output paths (review findings 9 and 10): an unwritable --out or a closed stdout pipe is one clear line, no
traceback; a plan directory is never left mixing new trajectories with an older fleet's mission files."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from _e2e_plans import strip_plan

from gcs_planner.cli.main import main
from gcs_planner.errors import OutputError
from gcs_planner.files import write_text_atomic
from gcs_planner.planning.trajectories import write_plan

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
