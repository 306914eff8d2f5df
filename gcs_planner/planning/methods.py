"""The registry of planning methods, imported lazily so a missing or broken method never breaks the others.

Each entry is ``"module:function"`` with ``function(world, allocation, *, progress=None) -> MethodResult``.
``reference`` is the naive flight of the allocation (pad -> climb -> presets -> pad), unoptimised: a baseline
and a test double, never safe by construction.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any

from gcs_planner.errors import PlanningError
from gcs_planner.planning.method import MethodResult, Progress
from gcs_planner.world.allocation import Allocation, reference_flight
from gcs_planner.world.world import World

METHODS: dict[str, str] = {
    "trsco": "gcs_planner.planning.trsco:plan",
    "paper-enhanced": "gcs_planner.planning.paper:plan_enhanced",
    "paper-original": "gcs_planner.planning.paper:plan_original",
    "paper-scs": "gcs_planner.planning.paper:plan_scs",
    "reference": "gcs_planner.planning.methods:plan_reference",
}


def plan_reference(world: World, allocation: Allocation, *, progress: Progress | None = None) -> MethodResult:
    """The allocation's naive flights, all starting at t = 0 (no optimisation, no safety guarantee)."""
    drones = tuple(reference_flight(world, task) for task in allocation.tasks)
    return MethodResult(drones=drones, status="reference", iterations=0)


def load_method(name: str) -> Callable[..., MethodResult]:
    """The plan function of method `name`; PlanningError if unknown or not available in this build."""
    if name not in METHODS:
        raise PlanningError(f"unknown method {name!r} (known: {', '.join(METHODS)})")
    module_name, func_name = METHODS[name].split(":")
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        missing = exc.name or ""
        if missing and (module_name == missing or module_name.startswith(missing + ".")):
            raise PlanningError(f"method {name!r} is not available in this build ({module_name} is missing)") from None
        raise PlanningError(f"method {name!r} cannot be loaded: {exc}") from None
    func: Any = getattr(module, func_name, None)
    if not callable(func):
        raise PlanningError(f"method {name!r} is not available in this build ({METHODS[name]} is missing)")
    return func


def run_method(name: str, world: World, allocation: Allocation, progress: Progress | None = None) -> MethodResult:
    """Run method `name` on the world and allocation; the result is not verified here."""
    return load_method(name)(world, allocation, progress=progress)
