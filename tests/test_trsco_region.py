"""Trust-region logic on toy problems: rejection by the true merit, radius updates, failed-subproblem recovery."""

from __future__ import annotations

import numpy as np

from gcs_planner.errors import SolverError
from gcs_planner.planning.trsco.region import RegionSettings, trust_region


def _quadratic_step(target: np.ndarray):  # a model that steps toward target, clipped to the radius
    def step(x: np.ndarray, r: float) -> tuple[np.ndarray, float]:
        d = np.clip(target - x, -r, r)
        new = x + d
        return new, float(np.sum((x - target) ** 2) - np.sum((new - target) ** 2))

    return step


def test_step_rejected_when_true_merit_worsens_and_radius_shrinks() -> None:
    target = np.array([10.0])
    # the true merit disagrees with the model: every move away from 0 is worse
    res = trust_region(np.zeros(1), _quadratic_step(target), lambda x: float(abs(x[0])), lambda x: 0.0,
                       RegionSettings(radius_m=1.0, max_iterations=4, radius_min_m=1e-3))
    assert res.accepted == 0 and res.rejected == 4
    assert np.array_equal(res.x, np.zeros(1))  # never worse than the start
    radii = [h.radius_m for h in res.history]
    assert radii == sorted(radii, reverse=True) and radii[-1] < 1.0


def test_radius_grows_when_model_is_good_and_step_hits_the_region() -> None:
    target = np.array([10.0, -10.0])
    res = trust_region(np.zeros(2), _quadratic_step(target), lambda x: float(np.sum((x - target) ** 2)),
                       lambda x: 0.0, RegionSettings(radius_m=1.0, radius_max_m=8.0, max_iterations=3))
    radii = [h.radius_m for h in res.history]
    assert radii[0] == 2.0 and radii[1] == 4.0
    assert res.accepted == 3 and np.allclose(res.x, [7.0, -7.0])


def test_failed_subproblem_falls_back_to_last_iterate_and_recovers() -> None:
    target = np.array([3.0])
    calls = {"n": 0}
    inner = _quadratic_step(target)

    def flaky(x: np.ndarray, r: float) -> tuple[np.ndarray, float]:
        calls["n"] += 1
        if calls["n"] == 1:
            raise SolverError("toy infeasible", status="PIQP_PRIMAL_INFEASIBLE")
        return inner(x, r)

    res = trust_region(np.zeros(1), flaky, lambda x: float((x[0] - 3.0) ** 2), lambda x: 0.0,
                       RegionSettings(radius_m=4.0, max_iterations=6))
    assert res.solver_failures == 1
    assert not res.history[0].accepted and res.history[0].radius_m == 1.0  # shrunk after the failure
    assert abs(res.x[0] - 3.0) < 1e-9 and res.status == "converged"


def test_converges_on_small_step_and_respects_iteration_bound() -> None:
    target = np.array([0.01])
    res = trust_region(np.zeros(1), _quadratic_step(target), lambda x: float((x[0] - 0.01) ** 2), lambda x: 0.0,
                       RegionSettings(max_iterations=10))
    assert res.status == "converged" and res.iterations <= 2
    far = trust_region(np.zeros(1), _quadratic_step(np.array([100.0])), lambda x: float((x[0] - 100.0) ** 2),
                       lambda x: 0.0, RegionSettings(radius_m=0.5, radius_max_m=1.0, max_iterations=3))
    assert far.status == "max_iterations" and far.iterations == 3


def test_stops_when_an_accepted_step_gains_less_than_gain_tol() -> None:
    target = np.array([100.0])
    merit = lambda x: float((x[0] - 100.0) ** 2) + 1e4  # noqa: E731  (a constant: each step gains ~0.5 %)
    settings = RegionSettings(radius_m=0.5, radius_max_m=0.5, max_iterations=5)
    plain = trust_region(np.zeros(1), _quadratic_step(target), merit, lambda x: 0.0, settings)
    early = trust_region(np.zeros(1), _quadratic_step(target), merit, lambda x: 0.0,
                         RegionSettings(radius_m=0.5, radius_max_m=0.5, max_iterations=5, gain_tol=0.01))
    assert plain.iterations == 5 and plain.status == "max_iterations"
    assert early.iterations == 1 and early.status == "converged" and early.accepted == 1
    assert early.merit < merit(np.zeros(1))  # the accepted step is kept
    # a step that still gains more than gain_tol keeps the loop going
    big = trust_region(np.zeros(1), _quadratic_step(target), lambda x: float((x[0] - 100.0) ** 2), lambda x: 0.0,
                       RegionSettings(radius_m=0.5, radius_max_m=0.5, max_iterations=5, gain_tol=0.001))
    assert big.iterations == 5
