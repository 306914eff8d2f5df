"""Every constant the paper leaves open, chosen once here and documented (README "The paper's methods").

The paper (Enhanced TR-SCO) gives the objective, the constraints and the shape of the trust-region update, but
no numbers for c1, c2, eps, the initial radius, p, w_delta, the convergence test or the iteration cap. The three
reproduced methods differ only in the fields below; everything else (the subproblem) is shared.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

TrustRegion = Literal["adaptive", "static", "none"]
UpdateRule = Literal["equations", "prose"]


@dataclass(frozen=True)
class PaperSettings:
    """One reproduced method: trust-region mode, filtering, solver and the paper's open constants.

    radius0_m: initial trust radius delta^0 (m, per waypoint, 3-D Euclidean).
    c1 / c2: shrink (0 < c1 < 1) / grow (c2 > 1) factors of the adaptive update. rule "equations" (the
        default, the paper's equations): grow when the violation l(X^q) > eps_m, shrink otherwise; rule "prose"
        (the paper's text, for comparison only): shrink when violated, grow otherwise.
    eps_m: the violation threshold eps_rho (m).
    p / w_delta: the "higher-order soft trust region" term w_delta * delta^p added to the objective. delta is
        not a variable of the subproblem, so the term is a constant and cannot change the solution (kept anyway).
    max_iterations: cap on convex subproblems.
    step_tol_m / objective_rtol: convergence test (with violation <= eps_m): largest waypoint move <= step_tol_m,
        or relative change of the true objective <= objective_rtol.
    """

    name: str
    trust_region: TrustRegion
    filtering: bool
    solver: str
    rule: UpdateRule = "equations"
    radius0_m: float = 5.0
    c1: float = 0.7
    c2: float = 1.5
    eps_m: float = 0.01
    p: float = 2.0
    w_delta: float = 1.0
    soft_term: bool = False
    max_iterations: int = 30
    step_tol_m: float = 0.01
    objective_rtol: float = 1e-4
    solver_options: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name, "trust_region": self.trust_region, "filtering": self.filtering,
            "solver": self.solver, "rule": self.rule, "radius0_m": self.radius0_m, "c1": self.c1, "c2": self.c2,
            "eps_m": self.eps_m,
            "p": self.p, "w_delta": self.w_delta, "soft_term": self.soft_term,
            "max_iterations": self.max_iterations, "step_tol_m": self.step_tol_m,
            "objective_rtol": self.objective_rtol, "solver_options": dict(self.solver_options),
        }


# Enhanced TR-SCO as written: adaptive radius by the update equations, trust-region filtering, w_delta * delta^p.
ENHANCED = PaperSettings(name="paper-enhanced", trust_region="adaptive", filtering=True, solver="CLARABEL",
                         soft_term=True)
# "Original TR-SCO": the same subproblem with a static trust region and every constraint kept.
ORIGINAL = PaperSettings(name="paper-original", trust_region="static", filtering=False, solver="CLARABEL")
# The SCS baseline: the same sequential linearisation with no trust region at all, solved by SCS.
SCS = PaperSettings(name="paper-scs", trust_region="none", filtering=False, solver="SCS")
# Not a registered planner: Enhanced with the update rule of the paper's prose, to measure what the contradiction
# costs (README table --breakdown).
ENHANCED_PROSE = PaperSettings(name="paper-enhanced-prose", trust_region="adaptive", filtering=True,
                               solver="CLARABEL", soft_term=True, rule="prose")
