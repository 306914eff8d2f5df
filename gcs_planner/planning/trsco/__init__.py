"""`--method trsco`: the planner we ship. Safe construction first, then a trust-region SCP that only improves it.

1. `airspace`: a conservative fine floor raster (buildings + clearance, area edge, no-fly zones).
2. `build`: per drone pad -> vertical climb -> transit -> sweep (one flat altitude first) -> transit -> descent,
   every leg repaired (raised, one-corner detour) or routed around keep-out, so it clears every building before
   any optimisation.
3. `schedule`: greedy departure delays (a hover at the climb top, or a slow climb) so drones are separated in
   continuous time.
4. `scp` + `region`: trust-region SCP over all waypoints with inner convex approximations (corridor boxes,
   separating planes, speed boxes, deviation boxes, band), accepted by the true merit.
5. A final self-check on the result; the independent verifier in the service has the last word.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from gcs_planner.planning.method import MethodResult, Progress
from gcs_planner.planning.trajectories import DroneTrajectory
from gcs_planner.planning.trsco.airspace import Airspace, build_airspace
from gcs_planner.planning.trsco.build import NoSafePoint, Path, build_path
from gcs_planner.planning.trsco.region import RegionSettings, trust_region
from gcs_planner.planning.trsco.schedule import schedule
from gcs_planner.planning.trsco.scp import Fleet, Weights, make_fleet, objective, solve_step, violation
from gcs_planner.world.allocation import Allocation, DroneTask, reference_length_m, swap_shares
from gcs_planner.world.world import World


@dataclass(frozen=True)
class TrscoSettings:
    """speed_factor: planned speed as a share of speed_mps (slack for the optimiser); solver: QP backend;
    tracking_margin_m: separation planned beyond separation_m, for vehicles that trail or lead the timed plan a little
    (acceleration, climb rate, waypoint acceptance radius); the verifier still checks separation_m itself."""

    speed_factor: float = 0.9
    tracking_margin_m: float = 1.0
    region: RegionSettings = RegionSettings(gain_tol=0.02)
    weights: Weights = Weights()
    solver: str = "piqp"
    optimise: bool = True
    flat_quantiles: tuple[float | None, ...] = (1.0, None)
    swap_over: float | None = 1.10  # a drone flying more than this x its reference tries its neighbours' shares
    swap_neighbours: int = 2
    swap_attempts: int = 2  # trades tried per plan at most (each builds one or two flights again)
    climb_mps: float = 2.5  # vertical rates on a leg: ArduPilot WPNAV_SPEED_UP / WPNAV_SPEED_DN defaults (PX4
    descent_mps: float = 1.5  # MPC_Z_V_AUTO_UP 3 / MPC_Z_V_AUTO_DN 1.5); planned at speed_factor of them too


REBUILD_OVER_REFERENCE = 1.05  # a construction this much longer than the drone's reference tries the next too


def _shortest(air: Airspace, task: DroneTask, dev_m: float, quantiles: tuple[float | None, ...]) -> Path:
    """The first construction that reaches every preset within REBUILD_OVER_REFERENCE of the drone's reference,
    else the one skipping fewest presets, then the shortest, of all tried.

    Flat sweeps (the first) are usually the shorter: fewer climbs over roofs. Where one is long all the same
    (a sweep lifted high for a few presets, far from a low pad leg) the next construction is tried (~5 % of the
    drones at 50).
    """
    best: Path | None = None
    error: NoSafePoint | None = None
    good_m = REBUILD_OVER_REFERENCE * reference_length_m(task) if task.presets_m else math.inf
    for q in quantiles:
        if best is not None and best.dropped_presets == 0 and best.length_m <= good_m:
            break
        try:
            p = build_path(air, task.id, task.pad_m, task.presets_m, dev_m, q)
        except NoSafePoint as exc:
            error = exc
            continue
        if best is None or (p.dropped_presets, p.length_m) < (best.dropped_presets, best.length_m):
            best = p
    if best is None:
        assert error is not None
        raise error
    return best


def _swap_outliers(world: World, air: Airspace, allocation: Allocation, paths: list[Path], dev_m: float,
                   settings: TrscoSettings) -> tuple[Allocation, list[Path]]:
    """Drones whose construction flies more than settings.swap_over x their reference, worst first, try trading
    shares with the drones of the nearest pads (`swap_shares`); a trade is kept when the worse of the two drones'
    ratios drops. The pad matching minimises an estimate over the whole fleet; this looks at the flights built."""
    assert settings.swap_over is not None
    refs = [reference_length_m(t) for t in allocation.tasks]
    ratio = [p.length_m / r if r > 0 else 1.0 for p, r in zip(paths, refs, strict=True)]
    pads = np.array([t.pad_m for t in allocation.tasks], float)
    attempts = settings.swap_attempts
    for i in sorted(range(len(paths)), key=lambda k: -ratio[k]):
        if ratio[i] <= settings.swap_over or paths[i].dropped_presets:
            continue  # (the order is fixed at the start; a drone is judged by its ratio when its turn comes)
        near = [j for j in np.argsort(np.hypot(*(pads - pads[i]).T), kind="stable").tolist() if j != i]
        for j in near[:settings.swap_neighbours]:
            if attempts <= 0:
                return allocation, paths
            attempts -= 1
            traded = swap_shares(world, allocation, i, j)
            if traded is None:
                continue
            bar = max(ratio[i], ratio[j]) - 1e-3
            try:
                pi = _shortest(air, traded.tasks[i], dev_m, settings.flat_quantiles)
                ri = pi.length_m / reference_length_m(traded.tasks[i])
                if ri >= bar or pi.dropped_presets > paths[i].dropped_presets:
                    continue  # no better for drone i: drone j's flight need not be built
                pj = _shortest(air, traded.tasks[j], dev_m, settings.flat_quantiles)
            except NoSafePoint:
                continue
            rj = pj.length_m / reference_length_m(traded.tasks[j])
            if rj < bar and pj.dropped_presets <= paths[j].dropped_presets:
                allocation, paths[i], paths[j], ratio[i], ratio[j] = traded, pi, pj, ri, rj
                if ratio[i] <= settings.swap_over:
                    break
    return allocation, paths


def _building_deficit(air: Airspace, flights: list[np.ndarray], built: list[np.ndarray]) -> float:
    """1.0 if some non-pad segment of some flight is not clear of buildings / area / no-fly zones, else -1.0.

    `built`: the constructed flights, every leg of which was tested when it was made: only segments with a moved
    end point are tested again, all drones' in one batched test.
    """
    starts, ends = [], []
    for pts, b in zip(flights, built, strict=True):
        if len(pts) < 4:
            continue
        a, e = pts[1:-2], pts[2:-1]
        if b.shape == pts.shape:
            moved = np.any(np.abs(pts - b) > 0.0, axis=1)
            sel = moved[1:-2] | moved[2:-1]
            a, e = a[sel], e[sel]
        starts.append(a)
        ends.append(e)
    if not starts:
        return -1.0
    a, e = np.concatenate(starts), np.concatenate(ends)
    return 1.0 if len(a) and not air.clear_many(a, e).all() else -1.0


def plan(world: World, allocation: Allocation, *, progress: Progress | None = None,
         settings: TrscoSettings = TrscoSettings()) -> MethodResult:
    """Plan every drone of the allocation; status "no_safe_plan" (with the reason) when no safe plan was found."""
    started = time.perf_counter()
    given = allocation
    lim = world.scenario.limits
    speed = world.scenario.fleet.speed_mps
    air = build_airspace(world)
    marks = {"airspace_s": time.perf_counter() - started}
    paths: list[Path] = []
    for task in allocation.tasks:
        try:
            paths.append(_shortest(air, task, lim.deviation_m, settings.flat_quantiles))
        except NoSafePoint as exc:
            return MethodResult((), "no_safe_plan", 0, reason=str(exc),
                                extra={"setup_time_s": time.perf_counter() - started})
    if settings.swap_over is not None:
        allocation, paths = _swap_outliers(world, air, allocation, paths, lim.deviation_m, settings)
    marks["build_s"] = time.perf_counter() - started
    sep_m = lim.separation_m + settings.tracking_margin_m
    f = settings.speed_factor
    timed_paths, delays, unscheduled = schedule(paths, speed * f, sep_m, climb_mps=settings.climb_mps * f,
                                                descent_mps=settings.descent_mps * f)
    times, presets, fixed = [], [], []
    for path, (pts, ts) in zip(paths, timed_paths, strict=True):
        pre = list(path.presets_m)
        fx = list(path.fixed)
        if len(pts) > len(path.points_m):  # the hover at the climb top
            pre.insert(1, None)
            fx.insert(1, True)
        times.append(ts)
        presets.append(np.array([[np.nan, np.nan] if p is None else p for p in pre], dtype=float))
        fixed.append(np.array(fx, dtype=bool))
    fleet: Fleet = make_fleet(times, presets, fixed, air, speed, sep_m, lim.deviation_m, settings.weights,
                              settings.climb_mps, settings.descent_mps)
    x0 = np.concatenate([pts.ravel() for pts, _ in timed_paths])
    setup_s = time.perf_counter() - started
    marks["schedule_s"] = setup_s
    x = x0
    iterations, iter_times, status = 0, (), "constructed"
    memo: dict[bytes, tuple[float, float]] = {}

    def known(xx: np.ndarray) -> tuple[float, float]:
        """(objective, violation) of an iterate: the loop's merit, history and convergence test, the self-check
        and the reported merits all ask about the same two or three iterates."""
        key = xx.tobytes()
        if key not in memo:
            if len(memo) > 8:
                memo.clear()
            memo[key] = (objective(fleet, xx), violation(fleet, xx))
        return memo[key]

    def violation_of(xx: np.ndarray) -> float:
        return known(xx)[1]

    def true_merit(xx: np.ndarray) -> float:
        f, v = known(xx)
        return f + settings.weights.penalty * v

    if settings.optimise:
        res = trust_region(x0, lambda xx, r: solve_step(fleet, xx, r, settings.solver), true_merit, violation_of,
                           settings.region, progress)
        x, iterations, iter_times, status = res.x, res.iterations, res.iteration_times_s, res.status
    marks["scp_s"] = time.perf_counter() - started
    # self-check; fall back to the construction if the optimised plan is somehow worse
    reason = ""

    def problems(xx: np.ndarray) -> tuple[float, float]:
        return violation_of(xx), _building_deficit(air, fleet.split(xx), fleet.split(x0))

    viol, deficit = problems(x)
    if (viol > 1e-6 or deficit > 0.0) and x is not x0:
        v0, d0 = problems(x0)
        if v0 <= viol and d0 <= max(deficit, 0.0):
            x, viol, deficit = x0, v0, d0
    if viol > 1e-6 or deficit > 0.0:
        status = "no_safe_plan"
        parts = []
        if unscheduled:
            parts.append(f"drones {unscheduled} could not be separated by any departure delay")
        if viol > 1e-6:
            parts.append(f"residual separation/speed/deviation violation {viol:.3f} m")
        if deficit > 0.0:
            parts.append("a leg is too close to a building or leaves the flyable area")
        reason = "; ".join(parts)
    marks["check_s"] = time.perf_counter() - started
    dropped = [c for p in paths for c in p.certificates]
    if dropped and status != "no_safe_plan":
        reason = (f"{len(dropped)} of {sum(len(t.presets_m) for t in allocation.tasks)} presets skipped (no safe "
                  f"way to reach them); first: {dropped[0]}")
    drones = []
    for k, pts in enumerate(fleet.split(x)):
        path = paths[k]
        pre = tuple(None if p[0] != p[0] else (p[0], p[1]) for p in fleet.presets[k].tolist())  # NaN: none
        wps = [tuple(p) for p in pts.tolist()]
        wps[0] = (path.pad_m[0], path.pad_m[1], 0.0)
        wps[-1] = (path.pad_m[0], path.pad_m[1], 0.0)
        drones.append(DroneTrajectory(path.drone_id, path.pad_m, tuple(wps), tuple(fleet.times[k].tolist()), pre))
    return MethodResult(tuple(drones), status, iterations, tuple(iter_times), reason,
                        extra={"setup_time_s": setup_s, "delays_s": delays, "marks_s": marks,
                               "dropped_presets": sum(p.dropped_presets for p in paths), "solver": settings.solver,
                               "constructed_merit": true_merit(x0), "merit": true_merit(x)},
                        allocation=allocation if allocation is not given else None)


__all__ = ["TrscoSettings", "plan"]
