"""What every planning method returns, and the progress hook the CLI listens to.

A method (``trsco``, ``paper-enhanced``, ``paper-original``, ``paper-scs``) is a function
``plan(world, allocation, *, progress=None) -> MethodResult``. It only proposes trajectories: whether they are
safe is decided afterwards by the independent verifier, never by the method itself.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from gcs_planner.planning.trajectories import DroneTrajectory

if TYPE_CHECKING:
    from gcs_planner.world.allocation import Allocation


@dataclass(frozen=True)
class IterationInfo:
    """One outer iteration: its number, wall time (s), trust radius (m), merit and max violation (m)."""

    iteration: int
    time_s: float
    radius_m: float = float("nan")
    merit: float = float("nan")
    violation_m: float = float("nan")
    accepted: bool = True


Progress = Callable[[IterationInfo], None]


@dataclass(frozen=True)
class MethodResult:
    """Trajectories (one per drone, pad to pad) plus how the method got there.

    `status` is the method's own word ("converged", "max_iterations", "infeasible", "no_safe_plan"...);
    `reason` explains a failure (a certificate where one exists). `drones` may be empty when no plan exists.
    """

    drones: tuple[DroneTrajectory, ...]
    status: str
    iterations: int
    iteration_times_s: tuple[float, ...] = ()
    reason: str = ""
    extra: dict[str, Any] = field(default_factory=dict)
    # the allocation the trajectories fly, when the method changed the one it was given (drones trading shares)
    allocation: Allocation | None = None
