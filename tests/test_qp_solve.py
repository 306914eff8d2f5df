"""The QP layer: backends agree, failures carry the status, PIQP pattern changes never answer an old problem."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from gcs_planner.errors import SolverError
from gcs_planner.planning.qp import QPProblem, session, solve


def _random_qp(seed: int, n: int = 12, m_in: int = 8, m_eq: int = 2) -> QPProblem:
    rng = np.random.default_rng(seed)
    m = sp.random(n, n, density=0.3, random_state=seed)
    p = (m @ m.T + sp.eye(n)).tocsc()
    g = sp.random(m_in, n, density=0.4, random_state=seed + 1, format="csc")
    a = sp.random(m_eq, n, density=0.5, random_state=seed + 2, format="csc")
    x0 = rng.uniform(-1, 1, n)  # a feasible point fixes consistent bounds
    gx = g @ x0
    return QPProblem.build(p, rng.normal(size=n), A=a, b=a @ x0, G=g, g_l=gx - rng.uniform(0, 1, m_in),
                           g_u=gx + rng.uniform(0, 1, m_in), x_l=x0 - 1.0, x_u=x0 + 1.0)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_piqp_cvxpy_and_osqp_agree(seed: int) -> None:
    prob = _random_qp(seed)
    native = solve(prob, "piqp")
    ref = solve(prob, "cvxpy")
    admm = solve(prob, "osqp")
    assert np.allclose(native.x, ref.x, atol=1e-4)
    assert np.allclose(native.x, admm.x, atol=1e-3)
    assert prob.max_violation(native.x) < 1e-6
    assert native.objective == pytest.approx(ref.objective, rel=1e-6, abs=1e-6)


def test_infeasible_raises_with_status() -> None:
    g = sp.csc_matrix(np.array([[1.0], [1.0]]))
    prob = QPProblem.build(sp.eye(1), np.zeros(1), G=g, g_l=np.array([1.0, -np.inf]), g_u=np.array([np.inf, 0.0]))
    with pytest.raises(SolverError) as err:
        solve(prob, "piqp")
    assert err.value.status and err.value.status != "PIQP_SOLVED"
    assert err.value.status in str(err.value)


def test_empty_bounds_and_unknown_solver_are_errors() -> None:
    with pytest.raises(SolverError, match="empty bounds"):
        QPProblem.build(sp.eye(2), np.zeros(2), x_l=np.array([0.0, 1.0]), x_u=np.array([1.0, 0.0]))
    with pytest.raises(SolverError, match="unknown QP solver"):
        solve(QPProblem.build(sp.eye(1), np.zeros(1)), "gurobi")


def test_session_answers_the_matrices_meant_when_the_pattern_changes() -> None:
    """piqp 0.6.4 silently keeps the OLD problem on an update with another pattern: the session must set up."""
    s = session()
    first = _random_qp(3)
    other = _random_qp(4)  # same sizes, different sparsity pattern
    assert solve(first, "piqp").x.shape == solve(other, "piqp").x.shape
    x1 = s.solve(first).x
    x2 = s.solve(other).x
    assert np.allclose(x1, solve(first, "cvxpy").x, atol=1e-4)
    assert np.allclose(x2, solve(other, "cvxpy").x, atol=1e-4)
    assert not np.allclose(x1, x2, atol=1e-3)
    assert s.setups == 2 and s.updates == 0
    # same pattern, new values: update() is used and the answer is the new problem's
    moved = QPProblem.build(other.P, other.q + 0.5, A=other.A, b=other.b, G=other.G, g_l=other.g_l, g_u=other.g_u,
                            x_l=other.x_l, x_u=other.x_u)
    x3 = s.solve(moved).x
    assert s.updates == 1
    assert np.allclose(x3, solve(moved, "cvxpy").x, atol=1e-4)
    assert not np.allclose(x3, x2, atol=1e-3)


def test_fixed_variables_are_substituted_exactly() -> None:
    prob = _random_qp(5)
    x_l = prob.x_l.copy()
    x_u = prob.x_u.copy()
    x_l[[1, 4]] = x_u[[1, 4]] = [0.3, -0.2]
    pinned = QPProblem.build(prob.P, prob.q, G=prob.G, g_l=prob.g_l - 10, g_u=prob.g_u + 10, x_l=x_l, x_u=x_u)
    reduced, free, values = pinned.without_fixed()
    assert reduced.n == prob.n - 2
    full = values.copy()
    full[free] = solve(reduced, "piqp").x
    assert np.allclose(full, solve(pinned, "cvxpy").x, atol=1e-4)
    assert full[1] == pytest.approx(0.3) and full[4] == pytest.approx(-0.2)
