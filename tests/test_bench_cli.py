"""`gcs-planner bench`: runs, writes table and JSON, rejects bad arguments with exit 2."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from gcs_planner.cli.main import main
from gcs_planner.planning.bench import BenchSpec, aggregate, paper_scenario, render_markdown, run_bench


def test_paper_class_grows_the_city_beyond_ten_drones() -> None:
    assert paper_scenario(5, 0).city.size_cells == 50
    assert paper_scenario(10, 0).city.size_cells == 50
    assert paper_scenario(20, 0).city.size_cells == 100
    assert paper_scenario(50, 3).city.size_cells == 158 and paper_scenario(50, 3).city.seed == 3


def test_bench_command_writes_table_and_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["bench", "--drones", "5", "--seeds", "1", "--methods", "trsco,reference", "--out", str(tmp_path),
                 "--quiet"])
    assert code == 0
    data = json.loads((tmp_path / "bench.json").read_text())
    rows = {r["method"]: r for r in data["rows"]}
    assert rows["trsco"]["verified_share"] == 1.0
    assert rows["trsco"]["median_wall_s"] > 0 and rows["trsco"]["median_iterations"] >= 1
    assert data["provenance"]["machine"]["cores"] >= 1
    # the reference method flies the reference polylines: every drone within 1.10, no excess to attribute
    assert rows["reference"]["median_worst_drone_ratio"] == pytest.approx(1.0)
    assert rows["reference"]["drones_within_share"] == 1.0
    assert rows["reference"]["median_worst_transit_share"] is None
    assert 0.0 <= rows["trsco"]["drones_within_share"] <= 1.0
    assert rows["reference"]["over_horizontal_m"] == 0.0 and rows["reference"]["over_vertical_m"] == 0.0
    table = (tmp_path / "bench.md").read_text()
    assert "| trsco | 5 | 1 |" in table and "| reference | 5 | 1 |" in table
    # the verifier's time is measured per run (not part of the wall time) and reported beside the table
    assert rows["trsco"]["median_verify_s"] > 0 and all(r["verify_s"] > 0 for r in data["runs"])
    assert "Verifier on the returned plan, median: trsco 5:" in table
    assert "| trsco | 5 | 1 |" in capsys.readouterr().out


def test_paper_methods_are_limited_and_said_so() -> None:
    spec = BenchSpec((5,), 2, ("reference", "paper-enhanced"), paper_seeds=0, paper_max_drones=10)
    runs, rows = run_bench(spec)
    assert {r.method for r in runs} == {"reference"}
    assert "paper methods: first 0 seeds only" in render_markdown(rows, spec)
    assert aggregate(runs)[0].seeds == 2


def test_repeats_keep_the_fastest_run_and_note_the_first_runs(monkeypatch: pytest.MonkeyPatch) -> None:
    import dataclasses

    import gcs_planner.planning.bench as bench

    real = bench.run_one
    walls = iter([0.30, 0.10, 0.20, 0.05, 0.40, 0.06])  # two plans, three runs each
    calls: list[int] = []

    def timed(method: str, scenario: object, seed: int) -> object:
        calls.append(seed)
        run = real(method, scenario, seed)  # type: ignore[arg-type]
        return dataclasses.replace(run, wall_s=next(walls))

    monkeypatch.setattr(bench, "run_one", timed)
    spec = BenchSpec((5,), 2, ("reference",), paper_seeds=0, paper_max_drones=10, repeat=3)
    runs, rows = run_bench(spec)
    assert calls == [0, 0, 0, 1, 1, 1]  # three runs of each plan, one reported
    assert [(r.wall_s, r.first_wall_s) for r in runs] == [(0.10, 0.30), (0.05, 0.05)]
    assert rows[0].median_wall_s == pytest.approx(0.075) and rows[0].median_first_wall_s == pytest.approx(0.175)
    assert "Each plan run 3 times back to back, the fastest kept" in render_markdown(rows, spec)
    monkeypatch.undo()
    once = BenchSpec((5,), 1, ("reference",), paper_seeds=0, paper_max_drones=10)
    single, single_rows = run_bench(once)
    assert single[0].first_wall_s == single[0].wall_s
    assert "back to back" not in render_markdown(single_rows, once)


@pytest.mark.parametrize("argv", [["bench", "--drones", "five"], ["bench", "--methods", "nope"],
                                  ["bench", "--seeds", "0"], ["bench", "--repeat", "0"]])
def test_bad_arguments_exit_2(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    assert main(argv) == 2
    assert "bench" in capsys.readouterr().err
