"""A generic trust-region loop over a convex model: accept or reject each step by the true merit.

The caller supplies `step(x, radius)` -> (x_new, predicted_decrease) (solving the convex subproblem; it may raise
SolverError) and `merit(x)` -> the true, non-linearised merit (objective + exact penalty on true violations).
Kept apart from the trajectory code so every branch can be tested with toy functions.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from gcs_planner.errors import SolverError
from gcs_planner.planning.method import IterationInfo, Progress


@dataclass(frozen=True)
class RegionSettings:
    """Radii in metres; ratios are actual / predicted decrease of the merit."""

    radius_m: float = 2.0
    radius_min_m: float = 0.05
    radius_max_m: float = 3.0
    accept_ratio: float = 0.1
    grow_ratio: float = 0.75
    shrink_ratio: float = 0.25
    grow: float = 2.0
    shrink: float = 0.25
    max_iterations: int = 3
    step_tol_m: float = 0.05
    decrease_tol: float = 1e-4
    gain_tol: float = 0.0  # stop once an accepted step improves the merit by less than this share (0: never)


@dataclass(frozen=True)
class RegionResult:
    x: np.ndarray
    merit: float
    status: str  # "converged" | "max_iterations" | "radius_collapsed"
    iterations: int
    accepted: int
    rejected: int
    solver_failures: int
    iteration_times_s: tuple[float, ...]
    history: tuple[IterationInfo, ...]


def trust_region(x0: np.ndarray, step: Callable[[np.ndarray, float], tuple[np.ndarray, float]],
                 merit: Callable[[np.ndarray], float], violation: Callable[[np.ndarray], float],
                 settings: RegionSettings = RegionSettings(), progress: Progress | None = None) -> RegionResult:
    """Run the loop from x0; the returned x is never worse (by the true merit) than x0."""
    s = settings
    x = np.array(x0, dtype=float)
    f = merit(x)
    r = s.radius_m
    times: list[float] = []
    history: list[IterationInfo] = []
    accepted = rejected = failures = 0
    status = "max_iterations"
    for it in range(1, s.max_iterations + 1):
        started = time.perf_counter()
        ok = failed = False
        f_before = f
        try:
            x_new, predicted = step(x, r)
        except SolverError:
            failures += 1
            failed = True
            x_new, predicted = x, 0.0
        moved = float(np.max(np.abs(x_new - x))) if x.size else 0.0
        if failed:
            r *= s.shrink  # infeasible or failed subproblem: fall back to the last iterate, smaller region
        elif predicted <= s.decrease_tol * max(1.0, abs(f)) or moved < 1e-9:
            status = "converged"
            times.append(time.perf_counter() - started)
            history.append(IterationInfo(it, times[-1], r, f, violation(x), False))
            if progress is not None:
                progress(history[-1])
            break
        else:
            f_new = merit(x_new)
            ratio = (f - f_new) / predicted
            if ratio >= s.accept_ratio:
                ok = True
                x, f = x_new, f_new
                accepted += 1
                if ratio >= s.grow_ratio and moved >= 0.5 * r:
                    r = min(r * s.grow, s.radius_max_m)
                elif ratio < s.shrink_ratio:
                    r *= s.shrink
            else:
                rejected += 1
                r *= s.shrink
        times.append(time.perf_counter() - started)
        history.append(IterationInfo(it, times[-1], r, f, violation(x), ok))
        if progress is not None:
            progress(history[-1])
        if ok and moved < s.step_tol_m and violation(x) <= 1e-9:
            status = "converged"
            break
        if ok and f_before - f < s.gain_tol * abs(f_before) and violation(x) <= 1e-9:
            status = "converged"  # the last accepted step bought little: the next ones buy less (convex model)
            break
        if r < s.radius_min_m:
            status = "radius_collapsed"
            break
    return RegionResult(x, f, status, len(times), accepted, rejected, failures, tuple(times), tuple(history))
