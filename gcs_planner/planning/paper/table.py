"""The README table: the paper's three methods on paper-5 and paper-10, through the same plan_scenario as `plan`.

Run ``python -m gcs_planner.planning.paper.table`` (``--scenario FILE`` / ``--method NAME`` to change the set).
Every figure comes from the service behind plan_scenario (plan_scenario_full, which also hands back the method
result and the verifier report): world + allocation + method timed together, verified by the independent
verifier, metrics computed by the metrics module. This module's ``__main__`` guard is its only output.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING

from gcs_planner.errors import PlannerError

if TYPE_CHECKING:
    from gcs_planner.planning.service import PlanOutcome

PAPER_METHODS = ("paper-enhanced", "paper-original", "paper-scs")
MISSIONS_DIR = Path(__file__).resolve().parents[3] / "missions"
DEFAULT_SCENARIOS = (MISSIONS_DIR / "paper-5.toml", MISSIONS_DIR / "paper-10.toml")


@dataclass(frozen=True)
class TableRow:
    """One method on one scenario, as measured (nan where a figure does not exist)."""

    scenario: str
    method: str
    drones: int
    path_length_m: float
    coverage_m2: float
    coverage_fraction: float
    paper_coverage_m2: float
    total_time_s: float
    time_per_iteration_s: float
    iterations: int
    status: str
    verified: bool
    violations: int
    min_clearance_m: float
    min_separation_m: float
    violation_kinds: tuple[tuple[str, int], ...] = ()   # (kind, count), most frequent first
    error: str = ""


def row_from_outcome(outcome: PlanOutcome) -> TableRow:
    """Read one row off plan_scenario_full's outcome: the plan's metrics, the method result, the verifier report."""
    plan, result, report = outcome.plan, outcome.result, outcome.report
    m = plan.metrics
    if m is None:
        raise PlannerError(f"{plan.method} on {plan.scenario}: plan has no metrics")
    times = [float(t) for t in result.iteration_times_s]
    return TableRow(
        scenario=plan.scenario, method=plan.method, drones=len(plan.drones),
        path_length_m=float(m.path_length_m), coverage_m2=float(m.coverage_m2),
        coverage_fraction=float(m.coverage_fraction), paper_coverage_m2=float(m.paper_coverage_m2),
        total_time_s=float(m.solve_time_s),
        time_per_iteration_s=(sum(times) / len(times)) if times else math.nan,
        iterations=int(m.iterations), status=result.status, verified=bool(m.verified),
        violations=len(report.violations), min_clearance_m=float(m.min_clearance_m),
        min_separation_m=float(m.min_separation_m),
        violation_kinds=tuple(Counter(v.kind for v in report.violations).most_common()),
    )


def run_table(scenarios: Sequence[Path] = DEFAULT_SCENARIOS, methods: Sequence[str] = PAPER_METHODS,
              on_row: Callable[[TableRow], None] | None = None) -> tuple[TableRow, ...]:
    """Plan every scenario with every method; a method that cannot produce a plan becomes an error row."""
    from gcs_planner.planning.service import plan_scenario_full
    from gcs_planner.world.scenario import load_scenario

    rows = []
    for path in scenarios:
        scenario = load_scenario(path)
        for method in methods:
            try:
                row = row_from_outcome(plan_scenario_full(scenario, method=method))
            except PlannerError as exc:
                nan = math.nan
                row = TableRow(scenario.name, method, scenario.fleet.drones, nan, nan, nan, nan, nan, nan, 0,
                               "error", False, 0, nan, nan, error=str(exc))
            rows.append(row)
            if on_row is not None:
                on_row(row)
    return tuple(rows)


@dataclass(frozen=True)
class TimingRow:
    """Where a paper method's time goes: building the cvxpy problem, cvxpy compiling it, the solver itself."""

    scenario: str
    method: str
    iterations: int
    status: str
    total_s: float
    build_s: float
    compile_s: float
    solver_s: float


def run_breakdown(scenarios: Sequence[Path] = DEFAULT_SCENARIOS,
                  methods: Sequence[str] = PAPER_METHODS) -> tuple[TimingRow, ...]:
    """Run the methods directly (no verifier, no metrics) and split their iteration time by phase.

    Besides the registered paper methods it knows "paper-enhanced-prose" (Enhanced with the prose's update rule).
    """
    from gcs_planner.planning import paper
    from gcs_planner.world.allocation import allocate
    from gcs_planner.world.scenario import load_scenario
    from gcs_planner.world.world import build_world

    funcs = {"paper-enhanced": paper.plan_enhanced, "paper-original": paper.plan_original,
             "paper-scs": paper.plan_scs,
             "paper-enhanced-prose": partial(paper.plan_enhanced, settings=paper.ENHANCED_PROSE)}
    rows = []
    for path in scenarios:
        scenario = load_scenario(path)
        world = build_world(scenario)
        allocation = allocate(world)
        for method in methods:
            if method not in funcs:
                raise PlannerError(f"--breakdown: {method!r} is not a paper method ({', '.join(funcs)})")
            result = funcs[method](world, allocation)
            e = result.extra
            rows.append(TimingRow(scenario.name, method, result.iterations, result.status,
                                  sum(result.iteration_times_s), sum(e["build_time_s"]),
                                  _nansum(e["compile_time_s"]), _nansum(e["solver_time_s"])))
    return tuple(rows)


def _nansum(values: Sequence[float]) -> float:
    return sum(v for v in values if math.isfinite(v))


def render_breakdown(rows: Sequence[TimingRow]) -> str:
    """Markdown: per method, total iteration time and the share spent outside the solver (cvxpy build+compile)."""
    head = ("scenario", "method", "status", "iterations", "iteration time (s)", "cvxpy build (s)", "cvxpy compile (s)",
            "solver (s)", "cvxpy share")
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(" --- " for _ in head) + "|"]
    for r in rows:
        share = (r.build_s + r.compile_s) / r.total_s if r.total_s > 0 else math.nan
        lines.append("| " + " | ".join((r.scenario, r.method, r.status, str(r.iterations), _num(r.total_s, 2),
                                         _num(r.build_s, 2), _num(r.compile_s, 2), _num(r.solver_s, 2),
                                         _num(100.0 * share, 0) + " %")) + " |")
    return "\n".join(lines) + "\n"


_HEADER = ("scenario", "method", "path length (m)", "coverage (m2)", "coverage (% of streets)",
           "paper_coverage_m2", "total time (s)", "time / iteration (s)", "iterations", "status",
           "min clearance (m)", "min separation (m)", "verified")


def render_markdown(rows: Sequence[TableRow]) -> str:
    """A GitHub markdown table of the rows (verified column: yes, or no with the violations counted by kind)."""
    lines = ["| " + " | ".join(_HEADER) + " |", "|" + "|".join(" --- " for _ in _HEADER) + "|"]
    for r in rows:
        if r.error:
            verdict = f"no: {r.error}"
        elif r.verified:
            verdict = "yes"
        else:
            kinds = ", ".join(f"{n} {kind}" for kind, n in r.violation_kinds) or f"{r.violations} violations"
            verdict = f"no: {kinds}"
        cells = (r.scenario, r.method, _num(r.path_length_m, 1), _num(r.coverage_m2, 0),
                 _num(100.0 * r.coverage_fraction, 1), _num(r.paper_coverage_m2, 0), _num(r.total_time_s, 2),
                 _num(r.time_per_iteration_s, 3), str(r.iterations), r.status, _num(r.min_clearance_m, 2),
                 _num(r.min_separation_m, 2), verdict)
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _num(value: float, digits: int) -> str:
    return "n/a" if not math.isfinite(value) else f"{value:.{digits}f}"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m gcs_planner.planning.paper.table",
                                     description="the paper's methods side by side, as a markdown table")
    parser.add_argument("--scenario", action="append", type=Path, help="scenario TOML (repeatable; default "
                        "missions/paper-5.toml and missions/paper-10.toml)")
    parser.add_argument("--method", action="append", help=f"method (repeatable; default {', '.join(PAPER_METHODS)})")
    parser.add_argument("--breakdown", action="store_true",
                        help="instead: run the methods directly and split their time into cvxpy build, cvxpy "
                             "compile and solver")
    parser.add_argument("--out", type=Path, default=None, help="record directory (bench.md with provenance)")
    args = parser.parse_args(argv)
    scenarios, methods = args.scenario or DEFAULT_SCENARIOS, args.method or PAPER_METHODS
    try:
        if args.breakdown:
            text = render_breakdown(run_breakdown(scenarios, methods))
        else:
            text = render_markdown(run_table(scenarios, methods))
    except PlannerError as exc:
        sys.stderr.write(f"table: error: {exc}\n")
        return 2
    if args.out is not None:
        import shlex

        from gcs_planner.records import write_record

        command = "python -m gcs_planner.planning.paper.table " + shlex.join(
            list(argv) if argv is not None else sys.argv[1:])
        write_record(args.out, "The paper's methods" + (" (time breakdown)" if args.breakdown else ""), text,
                     {"table_md": text}, command)
    sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
