"""trsco end to end on a paper-class city: verified, coverage kept, path near the reference, method registered."""

from __future__ import annotations

from gcs_planner.planning.bench import paper_scenario
from gcs_planner.planning.service import plan_scenario_full


def test_paper_class_plan_is_verified_and_keeps_coverage() -> None:
    scen = paper_scenario(5, 1)
    out = plan_scenario_full(scen, "trsco")
    ref = plan_scenario_full(scen, "reference")
    m, mr = out.plan.metrics, ref.plan.metrics
    assert m is not None and mr is not None
    assert m.verified, out.report.violations[:3]
    assert out.result.status in ("converged", "max_iterations", "radius_collapsed")
    assert m.coverage_fraction >= mr.coverage_fraction - 0.02
    assert m.path_length_m <= 1.25 * mr.path_length_m
    assert out.result.iterations >= 1 and len(out.result.iteration_times_s) == out.result.iterations
