"""The paper's three methods, reproduced as written with cvxpy, as baselines measured on our scenarios.

* ``plan_enhanced``: Enhanced TR-SCO (adaptive radius by the paper's equations, trust-region filtering,
  w_delta * delta^p in the objective), solved with CLARABEL;
* ``plan_original``: the same with a static trust region and no filtering ("Original TR-SCO"), CLARABEL;
* ``plan_scs``: the same sequential linearisation without any trust region, solved with SCS.

Each is ``(world, allocation, *, progress=None) -> MethodResult``; the verifier decides whether the result is safe.
"""

from __future__ import annotations

from gcs_planner.planning.method import MethodResult, Progress
from gcs_planner.planning.paper.loop import run_paper_method, update_radius
from gcs_planner.planning.paper.model import PaperInputs, inputs_from_world
from gcs_planner.planning.paper.settings import ENHANCED, ENHANCED_PROSE, ORIGINAL, SCS, PaperSettings
from gcs_planner.world.allocation import Allocation
from gcs_planner.world.world import World

__all__ = ["ENHANCED", "ENHANCED_PROSE", "ORIGINAL", "SCS", "PaperInputs", "PaperSettings", "plan_enhanced",
           "plan_original", "plan_scs", "run_paper_method", "update_radius"]


def plan_enhanced(world: World, allocation: Allocation, *, progress: Progress | None = None,
                  settings: PaperSettings = ENHANCED) -> MethodResult:
    """Enhanced TR-SCO as written in the paper."""
    return run_paper_method(inputs_from_world(world, allocation), settings, progress)


def plan_original(world: World, allocation: Allocation, *, progress: Progress | None = None,
                  settings: PaperSettings = ORIGINAL) -> MethodResult:
    """TR-SCO with a static trust region and every constraint kept."""
    return run_paper_method(inputs_from_world(world, allocation), settings, progress)


def plan_scs(world: World, allocation: Allocation, *, progress: Progress | None = None,
             settings: PaperSettings = SCS) -> MethodResult:
    """Sequential linearisation without a trust region, solved with SCS."""
    return run_paper_method(inputs_from_world(world, allocation), settings, progress)
