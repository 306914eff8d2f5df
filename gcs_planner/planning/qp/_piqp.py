"""Native PIQP sparse backend.

piqp 0.6.4: `update()` with a different sparsity pattern prints "nonzeros missmatch", changes nothing, and the
next solve reports SOLVED for the OLD problem. So `solve` always sets up afresh, and `PiqpSession` only calls
update when every matrix keeps exactly the pattern it was set up with (else it sets up again).
"""

from __future__ import annotations

import time

import numpy as np
import piqp
import scipy.sparse as sp

from gcs_planner.errors import SolverError
from gcs_planner.planning.qp.problem import QPProblem, QPSolution

_BIG = 1e30  # PIQP wants finite numbers or +-inf; clip huge bounds to inf-compatible values


def _upper(p: sp.csc_matrix) -> sp.csc_matrix:
    """The upper triangle of a CSC matrix with sorted indices (what QPProblem holds), by masking its arrays."""
    p = sp.csc_matrix(p)
    if not p.has_sorted_indices:
        p.sort_indices()
    cols = np.repeat(np.arange(p.shape[1]), np.diff(p.indptr))
    keep = p.indices <= cols
    indptr = np.concatenate([[0], np.cumsum(np.bincount(cols[keep], minlength=p.shape[1]))])
    return sp.csc_matrix((p.data[keep], p.indices[keep], indptr), shape=p.shape)


def _args(prob: QPProblem) -> dict[str, object]:
    kw: dict[str, object] = {"P": _upper(prob.P), "c": np.array(prob.q)}
    if prob.A.shape[0]:
        kw["A"], kw["b"] = prob.A, np.array(prob.b)
    if prob.G.shape[0]:
        kw["G"], kw["h_l"], kw["h_u"] = prob.G, np.array(prob.g_l), np.array(prob.g_u)
    kw["x_l"], kw["x_u"] = np.array(prob.x_l), np.array(prob.x_u)
    return kw


def _result(solver: piqp.SparseSolver, n: int, started: float) -> QPSolution:
    status = solver.solve()
    name = str(status).split(".")[-1]
    if status != piqp.PIQP_SOLVED:
        raise SolverError(f"PIQP did not solve the QP: {name}", status=name)
    res = solver.result
    x = np.array(res.x, dtype=float).reshape(n)
    return QPSolution(x=x, objective=float(res.info.primal_obj), status=name, solver="piqp",
                      iterations=int(res.info.iter), solve_time_s=time.perf_counter() - started)


def _new_solver(eps: float, preconditioner_iter: int = 10) -> piqp.SparseSolver:
    """eps bounds the residuals AND the duality gap (PIQP's own gap tolerance, 1e-9, would keep it iterating for
    digits nobody asked for); preconditioner_iter: Ruiz scaling passes (PIQP's default 10)."""
    s = piqp.SparseSolver()
    s.settings.verbose = False
    s.settings.eps_abs = eps
    s.settings.eps_rel = eps
    s.settings.eps_duality_gap_abs = eps
    s.settings.eps_duality_gap_rel = eps
    s.settings.preconditioner_iter = preconditioner_iter
    return s


def solve(prob: QPProblem, *, eps: float = 1e-7, preconditioner_iter: int = 10) -> QPSolution:
    """Set up and solve once; raises SolverError carrying PIQP's status when not SOLVED."""
    started = time.perf_counter()
    s = _new_solver(eps, preconditioner_iter)
    s.setup(**_args(prob))
    return _result(s, prob.n, started)


def _pattern(m: sp.csc_matrix) -> tuple[tuple[int, int], bytes, bytes]:
    return (m.shape, m.indptr.tobytes(), m.indices.tobytes())


class PiqpSession:
    """Repeated solves of problems that often share a pattern: update() when it is safe, setup() otherwise."""

    def __init__(self, eps: float = 1e-7) -> None:
        self._eps = eps
        self._solver: piqp.SparseSolver | None = None
        self._key: tuple[object, ...] | None = None
        self.setups = 0
        self.updates = 0

    def _key_of(self, prob: QPProblem) -> tuple[object, ...]:
        return (prob.n, _pattern(_upper(prob.P)), _pattern(prob.A), _pattern(prob.G))

    def solve(self, prob: QPProblem) -> QPSolution:
        started = time.perf_counter()
        key = self._key_of(prob)
        kw = _args(prob)
        if self._solver is not None and key == self._key:
            self._solver.update(**kw)
            self.updates += 1
        else:
            self._solver = _new_solver(self._eps)
            self._solver.setup(**kw)
            self._key = key
            self.setups += 1
        return _result(self._solver, prob.n, started)
