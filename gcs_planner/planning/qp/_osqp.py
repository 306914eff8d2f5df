"""OSQP backend (ADMM; warm start possible): for benchmark comparisons."""

from __future__ import annotations

import time

import numpy as np
import osqp
import scipy.sparse as sp

from gcs_planner.errors import SolverError
from gcs_planner.planning.qp.problem import QPProblem, QPSolution


def solve(prob: QPProblem, *, eps: float = 1e-6, x0: np.ndarray | None = None) -> QPSolution:
    """Stack all constraints into l <= Cx <= u and solve; raises SolverError with OSQP's status when not solved."""
    started = time.perf_counter()
    c = sp.vstack([prob.A, prob.G, sp.eye(prob.n)], format="csc")
    lo = np.concatenate([prob.b, prob.g_l, prob.x_l])
    hi = np.concatenate([prob.b, prob.g_u, prob.x_u])
    solver = osqp.OSQP()
    solver.setup(P=sp.triu(prob.P, format="csc"), q=np.array(prob.q), A=c, l=lo, u=hi, verbose=False,
                 eps_abs=eps, eps_rel=eps, polishing=True, max_iter=20000)
    if x0 is not None:
        solver.warm_start(x=np.asarray(x0, dtype=float))
    res = solver.solve(raise_error=False)
    status = str(res.info.status)
    if res.info.status_val not in (1, 2) or res.x is None:
        raise SolverError(f"OSQP did not solve the QP: {status}", status=status)
    xv = np.asarray(res.x, dtype=float)
    return QPSolution(x=xv, objective=prob.objective(xv), status=status, solver="osqp",
                      iterations=int(res.info.iter), solve_time_s=time.perf_counter() - started)
