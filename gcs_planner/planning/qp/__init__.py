"""Sparse convex QPs for the planners: one `solve(problem, solver=...)` over small backend adapters.

Backends: "piqp" (native sparse API, the default and the fast path), "cvxpy" (cvxpy + PIQP, reference for
cross-checks), "osqp" (ADMM, warm start; benchmark comparison). A failed solve raises SolverError carrying the
backend's status; it never returns None.
"""

from __future__ import annotations

from typing import Any

from gcs_planner.errors import SolverError
from gcs_planner.planning.qp.problem import QPProblem, QPSolution

SOLVERS = ("piqp", "cvxpy", "osqp")


def solve(problem: QPProblem, solver: str = "piqp", **options: Any) -> QPSolution:
    """Solve `problem` with the named backend. Raises SolverError (status attached) on failure or unknown name."""
    if solver == "piqp":
        from gcs_planner.planning.qp import _piqp as backend
    elif solver == "cvxpy":
        from gcs_planner.planning.qp import _cvxpy as backend  # type: ignore[no-redef]
    elif solver == "osqp":
        from gcs_planner.planning.qp import _osqp as backend  # type: ignore[no-redef]
    else:
        raise SolverError(f"unknown QP solver {solver!r} (known: {', '.join(SOLVERS)})", status="unknown_solver")
    return backend.solve(problem, **options)


def session(eps: float = 1e-7) -> Any:
    """A PIQP session for repeated solves: reuses the factorisation setup only when the pattern is unchanged."""
    from gcs_planner.planning.qp._piqp import PiqpSession

    return PiqpSession(eps)


__all__ = ["SOLVERS", "QPProblem", "QPSolution", "session", "solve"]
