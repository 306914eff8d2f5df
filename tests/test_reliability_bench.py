"""The reliability benchmark at a tiny size (the README figures come from its full 10 x 100 / 50 x 200 run)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from gcs_planner.cli.main import main
from gcs_planner.service.cli_bench import FLOOR_LABEL
from gcs_planner.service.reliability_bench import (
    FaultCase,
    bench_faults,
    bench_resources,
    render_faults,
    render_resources,
)


def test_fault_cases_report_success_rate_time_and_never_wrong() -> None:
    rows = bench_faults([FaultCase(0.0, 5, timeout_s=0.5), FaultCase(0.2, 10, timeout_s=0.3, profile="px4")],
                        vehicles=2, items=8, runs=1, parallel=2)
    assert [r.case.loss for r in rows] == [0.0, 0.2]  # order of the cases
    clean, lossy = rows
    assert clean.success_rate == 1.0 and clean.runs_all_accepted == 1 and clean.failures == {}
    assert 0.0 <= lossy.success_rate <= 1.0 and lossy.accepted + sum(lossy.failures.values()) == 2
    assert clean.wrong_accepted == 0 and lossy.wrong_accepted == 0
    assert clean.median_s < 5.0
    table = render_faults(rows)
    assert table.count("\n") == 3 and "| px4 | 20% |" in table


def test_resources_row_reports_cpu_memory_and_no_leftovers() -> None:
    row = bench_resources(vehicles=4, items=30, profile="ardupilot")
    assert row.all_accepted and row.threads_left <= 0 and row.fds_left <= 0
    assert row.client_peak_rss_mib > 10 and row.stub_peak_rss_mib > 10 and row.client_cpu_s >= 0
    assert "4 x 30" in render_resources(row)


def test_bench_cli_faults_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["bench", "--faults", "--fault-vehicles", "1", "--fault-items", "3", "--fault-runs", "1",
                 "--loss", "0", "--retries-grid", "5", "--json", "--out", str(tmp_path)])
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and out["faults"][0]["success_rate"] == 1.0
    record = json.loads((tmp_path / "bench.json").read_text())
    assert record["faults"][0]["vehicles"] == 1 and record["provenance"]["machine"]["cores"] >= 1
    assert "| 1 x 3 |" in (tmp_path / "bench.md").read_text()
    assert main(["bench", "--faults", "--fault-profiles", "nope", "--loss", "0"]) == 2  # bad input, one line


def test_ardupilot_rerequest_floor_follows_the_loss_and_matches_its_expectation() -> None:
    """The floor ArduPilot's own 1 s re-request sets: nothing without loss; with loss p each of R requests waits
    p / (1 - p) re-requests on average, so one vehicle's mean wait is R p / (1 - p) s and the slowest of ten waits
    more; at the benchmark's 111 requests and 10 % loss no run can end within 10 s."""
    from gcs_planner.service.reliability_bench import rerequest_floor_s

    assert rerequest_floor_s(0.0, 111, 10) == (0.0, 0.0)
    one, _ = rerequest_floor_s(0.1, 111, 1, trials=20000)
    assert one == pytest.approx(111 * 0.1 / 0.9, abs=1.0)
    ten, ten95 = rerequest_floor_s(0.1, 111, 10)
    assert ten > one + 3 and ten95 > ten and ten > 10.0
    assert rerequest_floor_s(0.3, 111, 10)[0] > 45.0
    with pytest.raises(ValueError):
        rerequest_floor_s(1.0, 111, 10)


def test_cli_bench_times_each_command_in_a_fresh_process(tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "--cli", "--cli-runs", "1", "--out", str(tmp_path), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    rows = {r["command"]: r for r in data["rows"]}
    assert set(rows) == {"gcs-planner --help", "gcs-planner plan missions/paper-5.toml --out DIR",
                         "gcs-planner plan missions/paper-5.toml --out DIR --png", "gcs-planner fly --out DIR",
                         FLOOR_LABEL}
    assert all(r["exit_codes"] == [0] and r["median_s"] > 0 for r in rows.values())
    assert rows["gcs-planner --help"]["median_s"] < rows["gcs-planner plan missions/paper-5.toml --out DIR"]["median_s"]
    assert rows[FLOOR_LABEL]["goal_s"] is None and rows[FLOOR_LABEL]["met"] is None
    assert (tmp_path / "bench.md").read_text().count("| `gcs-planner") == 4
