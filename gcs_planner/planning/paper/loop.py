"""Algorithm 1 of the paper: linearise at the reference, solve, move the reference, update the radius, repeat.

The methods only propose trajectories and report how they got there; safety is the verifier's verdict.
A subproblem the solver declares infeasible ends the run with status "infeasible" and the last iterate; a
solver failure ends it with "solver_failed". Neither raises.
"""

from __future__ import annotations

import math
import time
from typing import Any

import cvxpy as cp
import numpy as np

from gcs_planner.planning.method import IterationInfo, MethodResult, Progress
from gcs_planner.planning.paper.model import HeightMap, PaperInputs
from gcs_planner.planning.paper.settings import PaperSettings
from gcs_planner.planning.paper.subproblem import (
    Layout,
    build_subproblem,
    diagnose_infeasible,
    objective_value,
    separation_pairs,
    violation_m,
)
from gcs_planner.planning.trajectories import DroneTrajectory

_INFEASIBLE = {cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE, cp.UNBOUNDED, cp.UNBOUNDED_INACCURATE}
_SOLVED = {cp.OPTIMAL, cp.OPTIMAL_INACCURATE}


def update_radius(radius_m: float, violation: float, settings: PaperSettings) -> float:
    """The paper's update EQUATIONS: delta * c2 (c2 > 1) if l(X) > eps, else delta * c1 (0 < c1 < 1).

    (The paper's prose says the opposite, shrink when violated; we follow the equations unless settings.rule is
    "prose", which exists only to measure the difference.) Static and absent trust regions keep their radius.
    """
    if settings.trust_region != "adaptive":
        return radius_m
    violated = violation > settings.eps_m
    if settings.rule == "prose":
        violated = not violated
    return radius_m * (settings.c2 if violated else settings.c1)


def run_paper_method(inputs: PaperInputs, settings: PaperSettings, progress: Progress | None = None) -> MethodResult:
    """Run one reproduced method to convergence, infeasibility or the iteration cap."""
    layout = Layout.from_inputs(inputs)
    hmap = HeightMap.from_heights(inputs.heights_m, inputs.cell_m)
    pairs = separation_pairs(layout)
    ref = np.concatenate([r.as_array() for r in inputs.references])
    radius: float | None = None if settings.trust_region == "none" else settings.radius0_m

    times: list[float] = []
    log: dict[str, list[Any]] = {key: [] for key in (
        "radius_m", "violation_m", "objective", "build_time_s", "solve_time_s", "compile_time_s", "solver_time_s",
        "roof_constraints", "separation_constraints", "solver_status")}
    status, reason = "max_iterations", ""
    j_old = objective_value(layout, ref)
    for q in range(1, settings.max_iterations + 1):
        t0 = time.perf_counter()
        problem, x, size = build_subproblem(inputs, layout, hmap, pairs, ref, radius, settings)
        t1 = time.perf_counter()
        solver_status = ""
        try:
            problem.solve(solver=settings.solver, **settings.solver_options)
            solver_status = str(problem.status)
        except cp.error.SolverError as exc:
            solver_status = f"solver error: {exc}"
        t2 = time.perf_counter()
        times.append(t2 - t0)
        log["build_time_s"].append(t1 - t0)
        log["solve_time_s"].append(t2 - t1)
        log["compile_time_s"].append(_stat(getattr(problem, "compilation_time", None)))
        stats = getattr(problem, "solver_stats", None)
        log["solver_time_s"].append(_stat(getattr(stats, "solve_time", None)))
        log["radius_m"].append(math.nan if radius is None else radius)
        log["roof_constraints"].append(size.roof)
        log["separation_constraints"].append(size.separation)
        log["solver_status"].append(solver_status)
        if problem.status in _INFEASIBLE or (problem.status in _SOLVED and x.value is None):
            status = "infeasible"
            cause = diagnose_infeasible(inputs, layout, hmap, pairs, ref, radius, settings)
            reason = (f"subproblem {q} is {problem.status} ({settings.solver}); "
                      + (f"cause: {cause}" if cause else "no single constraint explains it (rows conflict jointly)")
                      + "; returning the last iterate")
            _report(progress, q, times[-1], radius, math.nan, math.nan, accepted=False)
            break
        if problem.status not in _SOLVED:
            status = "solver_failed"
            reason = f"subproblem {q}: {settings.solver} returned {solver_status or problem.status}"
            _report(progress, q, times[-1], radius, math.nan, math.nan, accepted=False)
            break
        new = np.asarray(x.value, dtype=float)
        new[layout.fixed] = ref[layout.fixed]  # exact pad positions, not the solver's rounding of them
        viol = violation_m(inputs, layout, hmap, pairs, new)
        j_new = objective_value(layout, new)
        step = float(np.linalg.norm(new - ref, axis=1).max()) if new.size else 0.0
        log["violation_m"].append(viol)
        log["objective"].append(j_new)
        _report(progress, q, times[-1], radius, j_new, viol, accepted=True)
        ref = new
        small = step <= settings.step_tol_m or abs(j_new - j_old) <= settings.objective_rtol * max(1.0, abs(j_old))
        j_old = j_new
        if viol <= settings.eps_m and small:
            status, reason = "converged", ""
            break
        if radius is not None:
            radius = update_radius(radius, viol, settings)

    if status == "max_iterations":
        last_viol = log["violation_m"][-1] if log["violation_m"] else math.nan
        reason = (f"no convergence within {settings.max_iterations} iterations (last violation {last_viol:.3g} m"
                  + ("" if radius is None else f", radius {radius:.3g} m") + ")")
    drones = _trajectories(inputs, layout, ref)
    extra: dict[str, Any] = {"solver": settings.solver, "settings": settings.to_json(), **log}
    return MethodResult(drones=drones, status=status, iterations=len(times), iteration_times_s=tuple(times),
                        reason=reason, extra=extra)


def _stat(value: Any) -> float:
    return float(value) if isinstance(value, int | float) else math.nan


def _report(progress: Progress | None, q: int, time_s: float, radius: float | None, merit: float,
            viol: float, *, accepted: bool) -> None:
    if progress is not None:
        progress(IterationInfo(iteration=q, time_s=time_s, radius_m=math.nan if radius is None else radius,
                               merit=merit, violation_m=viol, accepted=accepted))


def _trajectories(inputs: PaperInputs, layout: Layout, x: np.ndarray) -> tuple[DroneTrajectory, ...]:
    """Split the stacked iterate back into drones; times at fleet speed from each reference's start time."""
    out = []
    for ref, start, n in zip(inputs.references, layout.offsets, layout.lengths, strict=True):
        w = x[start:start + n]
        seg = np.linalg.norm(np.diff(w, axis=0), axis=1)
        # 1 ns of slack per moving segment: a solver's near-duplicate waypoints (segments of ~1e-8 m) would
        # otherwise come out a hair above speed_mps after the float rounding of the cumulative times.
        dt = seg / inputs.speed_mps + np.where(seg > 0.0, 1e-9, 0.0)
        t = ref.times_s[0] + np.concatenate([[0.0], np.cumsum(dt)])
        out.append(DroneTrajectory(
            id=ref.id, pad_m=ref.pad_m,
            waypoints_m=tuple((float(p[0]), float(p[1]), float(p[2])) for p in w),
            times_s=tuple(float(v) for v in t),
            presets_m=ref.presets_m,
        ))
    return tuple(out)
