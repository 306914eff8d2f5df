"""cvxpy reference backend (PIQP underneath by default): slow, for cross-checks only."""

from __future__ import annotations

import time

import cvxpy as cp
import numpy as np

from gcs_planner.errors import SolverError
from gcs_planner.planning.qp.problem import QPProblem, QPSolution


def solve(prob: QPProblem, *, backend: str = "PIQP") -> QPSolution:
    """Build the cvxpy problem and solve it; raises SolverError with cvxpy's status when not optimal."""
    started = time.perf_counter()
    x = cp.Variable(prob.n)
    cons = []
    if prob.A.shape[0]:
        cons.append(prob.A @ x == prob.b)
    if prob.G.shape[0]:
        lo, hi = np.isfinite(prob.g_l), np.isfinite(prob.g_u)
        if lo.any():
            cons.append(prob.G[lo] @ x >= prob.g_l[lo])
        if hi.any():
            cons.append(prob.G[hi] @ x <= prob.g_u[hi])
    lo, hi = np.flatnonzero(np.isfinite(prob.x_l)), np.flatnonzero(np.isfinite(prob.x_u))
    if lo.size:
        cons.append(x[lo] >= prob.x_l[lo])
    if hi.size:
        cons.append(x[hi] <= prob.x_u[hi])
    obj = 0.5 * cp.quad_form(x, cp.psd_wrap(prob.P)) + prob.q @ x
    problem = cp.Problem(cp.Minimize(obj), cons)
    try:
        problem.solve(solver=backend)
    except cp.error.SolverError as exc:
        raise SolverError(f"cvxpy/{backend} failed: {exc}", status="solver_error") from None
    if problem.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or x.value is None:
        raise SolverError(f"cvxpy/{backend} did not solve the QP: {problem.status}", status=str(problem.status))
    xv = np.asarray(x.value, dtype=float)
    return QPSolution(x=xv, objective=prob.objective(xv), status=str(problem.status), solver=f"cvxpy-{backend}",
                      iterations=int(problem.solver_stats.num_iters or 0), solve_time_s=time.perf_counter() - started)
