"""The QP every planner subproblem becomes, and what a solve returns.

    minimise  1/2 x'Px + q'x
    s.t.      A x = b,   g_l <= G x <= g_u,   x_l <= x <= x_u

Sparse CSC matrices throughout; infinite bounds mean "no bound". Built once, validated once, frozen.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from gcs_planner.errors import SolverError


def _vec(v: np.ndarray | None, n: int, fill: float, name: str) -> np.ndarray:
    if v is None:
        out = np.full(n, fill)
    else:
        out = np.asarray(v, dtype=float).reshape(-1).copy()
        if out.shape != (n,):
            raise SolverError(f"QP: {name} has length {out.shape[0]}, expected {n}")
    out.setflags(write=False)
    return out


def _csc(m: sp.spmatrix | np.ndarray | None, rows: int, cols: int, name: str) -> sp.csc_matrix:
    if m is None:
        return sp.csc_matrix((rows, cols))
    out = sp.csc_matrix(m, dtype=float)
    if out.shape != (rows, cols):
        raise SolverError(f"QP: {name} has shape {out.shape}, expected {(rows, cols)}")
    out.sum_duplicates()
    out.sort_indices()
    return out


def _submatrix(m: sp.csc_matrix, rows: np.ndarray | None, cols: np.ndarray) -> sp.csc_matrix:
    """m[rows][:, cols] for boolean masks by masking the CSC arrays (sorted indices stay sorted); rows None = all."""
    col_of = np.repeat(np.arange(m.shape[1]), np.diff(m.indptr))
    keep = cols[col_of]
    new_row = m.indices
    n_rows = m.shape[0]
    if rows is not None:
        keep &= rows[m.indices]
        new_row = (np.cumsum(rows) - 1)[m.indices]
        n_rows = int(rows.sum())
    new_col = (np.cumsum(cols) - 1)[col_of[keep]]
    n_cols = int(cols.sum())
    indptr = np.concatenate([[0], np.cumsum(np.bincount(new_col, minlength=n_cols))])
    out = sp.csc_matrix((m.data[keep], new_row[keep], indptr), shape=(n_rows, n_cols))
    out.has_sorted_indices = True
    return out


@dataclass(frozen=True, eq=False)
class QPProblem:
    """A convex QP in the form above. Use `QPProblem.build` to get shapes checked and defaults filled."""

    P: sp.csc_matrix
    q: np.ndarray
    A: sp.csc_matrix
    b: np.ndarray
    G: sp.csc_matrix
    g_l: np.ndarray
    g_u: np.ndarray
    x_l: np.ndarray
    x_u: np.ndarray

    @property
    def n(self) -> int:
        return int(self.q.shape[0])

    @classmethod
    def build(cls, P: sp.spmatrix | np.ndarray, q: np.ndarray, *, A: sp.spmatrix | None = None,
              b: np.ndarray | None = None, G: sp.spmatrix | None = None, g_l: np.ndarray | None = None,
              g_u: np.ndarray | None = None, x_l: np.ndarray | None = None,
              x_u: np.ndarray | None = None, symmetric: bool = False) -> QPProblem:
        """Check shapes, symmetrise P (unless the caller built it symmetric), fill missing bounds with +-inf.

        Raises SolverError on a malformed input.
        """
        q_arr = np.asarray(q, dtype=float).reshape(-1)
        n = q_arr.shape[0]
        p = _csc(P, n, n, "P")
        if not symmetric:
            p = sp.csc_matrix((p + p.T) * 0.5)
            p.sort_indices()
        m_eq = 0 if A is None else A.shape[0]
        m_in = 0 if G is None else G.shape[0]
        prob = cls(P=p, q=_vec(q_arr, n, 0.0, "q"), A=_csc(A, m_eq, n, "A"), b=_vec(b, m_eq, 0.0, "b"),
                   G=_csc(G, m_in, n, "G"), g_l=_vec(g_l, m_in, -np.inf, "g_l"), g_u=_vec(g_u, m_in, np.inf, "g_u"),
                   x_l=_vec(x_l, n, -np.inf, "x_l"), x_u=_vec(x_u, n, np.inf, "x_u"))
        for name, lo, hi in (("g", prob.g_l, prob.g_u), ("x", prob.x_l, prob.x_u)):
            if np.any(np.isnan(lo)) or np.any(np.isnan(hi)):
                raise SolverError(f"QP: NaN in {name} bounds")
            bad = np.flatnonzero(lo > hi)
            if bad.size:
                k = int(bad[0])
                raise SolverError(f"QP: {name}_l[{k}] = {lo[k]} is above {name}_u[{k}] = {hi[k]} (empty bounds)",
                                  status="infeasible_bounds")
        if not (np.all(np.isfinite(p.data)) and np.all(np.isfinite(prob.q))):
            raise SolverError("QP: P or q holds a non-finite value")
        return prob

    def without_fixed(self) -> tuple[QPProblem, np.ndarray, np.ndarray]:
        """The same QP over the variables whose bounds differ (x_l == x_u are substituted).

        Returns (reduced problem, boolean mask of the kept variables, full-length values of the fixed ones).
        Fixed variables cost an interior-point solver as much as free ones; the SCP pins many waypoints.
        """
        free = self.x_l < self.x_u
        if free.all():
            return self, free, np.zeros(self.n)
        xf = np.where(free, 0.0, self.x_l)
        p_ff = _submatrix(self.P, free, free)
        q = self.q[free] + (self.P @ xf)[free]
        kw: dict[str, object] = {}
        if self.A.shape[0]:
            kw["A"] = _submatrix(self.A, None, free)
            kw["b"] = self.b - self.A @ xf
        if self.G.shape[0]:
            shift = self.G @ xf
            kw["G"] = _submatrix(self.G, None, free)
            kw["g_l"] = self.g_l - shift
            kw["g_u"] = self.g_u - shift
        return (QPProblem.build(p_ff, q, x_l=self.x_l[free], x_u=self.x_u[free], symmetric=True,
                                **kw), free, xf)  # type: ignore[arg-type]

    def objective(self, x: np.ndarray) -> float:
        """1/2 x'Px + q'x."""
        return float(0.5 * x @ (self.P @ x) + self.q @ x)

    def max_violation(self, x: np.ndarray) -> float:
        """Largest violation of any constraint at x (0 when feasible)."""
        v = 0.0
        if self.A.shape[0]:
            v = max(v, float(np.max(np.abs(self.A @ x - self.b))))
        if self.G.shape[0]:
            gx = self.G @ x
            v = max(v, float(np.max(np.maximum(self.g_l - gx, 0.0))), float(np.max(np.maximum(gx - self.g_u, 0.0))))
        if self.n:
            v = max(v, float(np.max(np.maximum(self.x_l - x, 0.0))), float(np.max(np.maximum(x - self.x_u, 0.0))))
        return v


@dataclass(frozen=True, eq=False)
class QPSolution:
    """A solved QP: primal x, objective value, the backend's status word, iterations and solve time (s)."""

    x: np.ndarray
    objective: float
    status: str
    solver: str
    iterations: int
    solve_time_s: float
