"""Planner benchmark: every method on the same generated scenarios, in one process, side by side.

Scenario class (paper): a square city of 1 m cells, 25 % built, buildings 10-50 m, band 20-50 m, clearance and
separation 5 m, deviation 3 m, 40 waypoints per drone. For fleets beyond 10 drones the city grows so that the area
per drone stays that of the paper's 5-drone case: size_cells = round(50 * sqrt(N / 5)) (50 up to 10 drones,
as in the paper). Seed k generates city k.
A scenario file (e.g. missions/city-20.toml) can be given instead: its class, city seeds 0..K-1.

Wall time per plan = the service's solve_time_s (world + allocation + method: preset generation and timing are
part of the planning time); verification and metrics are not timed. Pure: returns data, no printing.
"""

from __future__ import annotations

import math
import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from typing import Any

from gcs_planner.errors import PlannerError
from gcs_planner.world.scenario import Scenario, parse_scenario

PAPER_CLASS: dict[str, Any] = {
    "name": "paper-class",
    "origin": {"lat": 52.52, "lon": 13.405, "alt_amsl_m": 34.0},
    "city": {"size_cells": 50, "cell_m": 1.0, "density": 0.25, "height_min_m": 10.0, "height_max_m": 50.0,
             "footprint_min_cells": 2, "footprint_max_cells": 6, "seed": 0},
    "area": {"margin_m": 10.0},
    "fleet": {"drones": 5, "waypoints": 40, "speed_mps": 5.0},
    "limits": {"altitude_min_m": 20.0, "altitude_max_m": 50.0, "clearance_m": 5.0, "separation_m": 5.0,
               "deviation_m": 3.0, "max_path_m": 2000.0},
    "camera": {"fov_deg": 20.0},
}


def paper_scenario(drones: int, seed: int) -> Scenario:
    """The paper-class scenario for `drones` drones and city seed `seed` (city grown beyond 5 drones' area)."""
    data = {k: (dict(v) if isinstance(v, dict) else v) for k, v in PAPER_CLASS.items()}
    data["city"]["seed"] = seed
    data["city"]["size_cells"] = 50 if drones <= 10 else round(50 * math.sqrt(drones / 5))
    data["fleet"]["drones"] = drones
    data["name"] = f"paper-class-{drones}-s{seed}"
    return parse_scenario(data)


def file_scenario(base: Scenario, seed: int) -> Scenario:
    """`base` with city seed `seed` (its class, another city)."""
    return replace(base, name=f"{base.name}-s{seed}", city=replace(base.city, seed=seed))


@dataclass(frozen=True)
class Run:
    """One method on one scenario."""

    method: str
    drones: int
    seed: int
    wall_s: float
    iterations: int
    time_per_iteration_s: float
    path_length_m: float
    reference_length_m: float
    worst_drone_path_ratio: float  # max over drones of its path / its reference polyline
    drones_within_share: float  # share of drones whose path is <= 1.10 x their reference polyline
    worst_drone_transit_share: float  # of the worst drone's excess, the share in its transit (pad <-> presets) legs
    over_horizontal_m: float  # drones above 1.10 x reference: horizontal length minus their references'
    over_vertical_m: float  # and vertical travel minus their references'
    smoothness: float
    coverage_fraction: float
    verified: bool
    status: str
    reason: str
    verify_s: float = math.nan  # the independent verifier on the returned plan (not part of wall_s)
    first_wall_s: float = math.nan  # with repeats, the first run's wall time (wall_s is the fastest run's)


@dataclass(frozen=True)
class Row:
    """Aggregates per method and fleet size (medians over seeds unless named max/share)."""

    method: str
    drones: int
    seeds: int
    median_wall_s: float
    max_wall_s: float
    median_iterations: float
    median_time_per_iteration_s: float
    median_path_length_m: float
    median_path_ratio: float  # path / reference polyline (pad -> presets -> pad)
    max_path_ratio: float
    median_worst_drone_ratio: float  # per run the worst drone's path / its reference; median over runs
    drones_within_share: float  # over all drones of all runs: path <= 1.10 x reference
    median_worst_transit_share: float  # per run the share of the worst drone's excess in transit; median
    over_horizontal_m: float  # summed over runs: drones above 1.10 x reference, their extra horizontal length
    over_vertical_m: float  # and their extra vertical travel
    median_smoothness: float
    median_coverage_fraction: float
    verified_share: float
    statuses: dict[str, int]
    median_verify_s: float = math.nan
    median_first_wall_s: float = math.nan  # median of each plan's first run (= median_wall_s without repeats)


def _length(w: Sequence[Sequence[float]]) -> float:
    return sum(math.dist(a, b) for a, b in zip(w, w[1:], strict=False))


def _transit_m(waypoints: Sequence[Sequence[float]], marks: Sequence[object]) -> float:
    """Length flown before the first preset and after the last (pad, climb, transit; the whole flight if none)."""
    idx = [i for i, m in enumerate(marks) if m is not None]
    if not idx:
        return _length(waypoints)
    return _length(waypoints[:idx[0] + 1]) + _length(waypoints[idx[-1]:])


@dataclass(frozen=True)
class _PerDrone:
    reference_m: float  # the fleet's total reference length
    worst_ratio: float  # max over drones of path / reference polyline
    within_share: float  # share of drones with path <= 1.10 x reference
    worst_transit_share: float  # of the worst drone's excess over its reference, the share in its transit legs
    over_horizontal_m: float  # drones above 1.10 x reference: their horizontal length minus their reference's
    over_vertical_m: float  # and their vertical travel (sum of |dz|) minus their reference's


def _h_v(waypoints: Sequence[Sequence[float]]) -> tuple[float, float]:
    """Horizontal length and vertical travel (sum of |dz|) of a polyline."""
    h = v = 0.0
    for a, b in zip(waypoints, waypoints[1:], strict=False):
        h += math.hypot(b[0] - a[0], b[1] - a[1])
        v += abs(b[2] - a[2])
    return h, v


def _per_drone(outcome: Any) -> _PerDrone:
    """Each drone against its reference polyline (pad -> climb -> presets -> pad, ignoring obstacles)."""
    from gcs_planner.world.allocation import reference_flight

    total, worst, within, count, transit = 0.0, 0.0, 0, 0, math.nan
    over_h = over_v = 0.0
    flown = {d.id: d for d in outcome.plan.drones}
    for task in outcome.allocation.tasks:
        ref_flight = reference_flight(outcome.world, task)
        ref = _length(ref_flight.waypoints_m)
        total += ref
        d = flown.get(task.id)
        if ref <= 0 or d is None:
            continue
        length = _length(d.waypoints_m)
        count += 1
        within += length <= 1.10 * ref + 1e-9
        if length > 1.10 * ref + 1e-9:
            (fh, fv), (rh, rv) = _h_v(d.waypoints_m), _h_v(ref_flight.waypoints_m)
            over_h += fh - rh
            over_v += fv - rv
        if length / ref > worst:
            worst = length / ref
            excess = length - ref
            extra_transit = _transit_m(d.waypoints_m, d.presets_m) - _transit_m(ref_flight.waypoints_m,
                                                                                   ref_flight.presets_m)
            transit = min(max(extra_transit / excess, 0.0), 1.0) if excess > 1e-9 else math.nan
    return _PerDrone(total, worst, within / count if count else math.nan, transit, over_h, over_v)


def run_one(method: str, scenario: Scenario, seed: int) -> Run:
    """Plan `scenario` with `method` through the service; a planner error is a failed, unverified run."""
    from gcs_planner.planning.service import plan_scenario_full

    n = scenario.fleet.drones
    started = time.perf_counter()
    try:
        out = plan_scenario_full(scenario, method)
    except PlannerError as exc:
        wall = time.perf_counter() - started
        return Run(method, n, seed, wall, 0, math.nan, math.nan, math.nan, math.nan, math.nan, math.nan, math.nan,
                   math.nan, math.nan, math.nan, False, "error", str(exc)[:300])
    m = out.plan.metrics
    assert m is not None
    its = max(int(m.iterations), 0)
    iter_times = out.result.iteration_times_s
    per_it = statistics.median(iter_times) if iter_times else (m.solve_time_s / its if its else math.nan)
    pd = _per_drone(out)
    return Run(method, n, seed, m.solve_time_s, its, per_it, m.path_length_m, pd.reference_m, pd.worst_ratio,
               pd.within_share, pd.worst_transit_share, pd.over_horizontal_m, pd.over_vertical_m, m.smoothness,
               m.coverage_fraction, bool(m.verified),
               out.result.status, out.result.reason[:300], out.verify_s)


def _median(values: Sequence[float]) -> float:
    vals = [v for v in values if not math.isnan(v)]
    return statistics.median(vals) if vals else math.nan


def _sum(values: Sequence[float]) -> float:
    return float(sum(v for v in values if not math.isnan(v)))


def _weighted_within(rs: Sequence[Run]) -> float:
    """Share of all drones (every run weighted by its fleet size) within 1.10 x their reference."""
    ok = [(r.drones_within_share, r.drones) for r in rs if not math.isnan(r.drones_within_share)]
    return sum(s * n for s, n in ok) / sum(n for _, n in ok) if ok else math.nan


def aggregate(runs: Sequence[Run]) -> list[Row]:
    """One row per (method, drones), in first-seen order."""
    keys: list[tuple[str, int]] = []
    for r in runs:
        if (r.method, r.drones) not in keys:
            keys.append((r.method, r.drones))
    rows = []
    for method, n in keys:
        rs = [r for r in runs if r.method == method and r.drones == n]
        ratios = [r.path_length_m / r.reference_length_m for r in rs if r.reference_length_m > 0]
        statuses: dict[str, int] = {}
        for r in rs:
            statuses[r.status] = statuses.get(r.status, 0) + 1
        rows.append(Row(method, n, len(rs), _median([r.wall_s for r in rs]), max(r.wall_s for r in rs),
                        _median([float(r.iterations) for r in rs]), _median([r.time_per_iteration_s for r in rs]),
                        _median([r.path_length_m for r in rs]), _median(ratios),
                        max((x for x in ratios if not math.isnan(x)), default=math.nan),
                        _median([r.worst_drone_path_ratio for r in rs]), _weighted_within(rs),
                        _median([r.worst_drone_transit_share for r in rs]), _sum([r.over_horizontal_m for r in rs]),
                        _sum([r.over_vertical_m for r in rs]), _median([r.smoothness for r in rs]),
                        _median([r.coverage_fraction for r in rs]),
                        sum(r.verified for r in rs) / len(rs), statuses, _median([r.verify_s for r in rs]),
                        _median([r.first_wall_s for r in rs])))
    return rows


@dataclass(frozen=True)
class BenchSpec:
    """What to run. paper_seeds / paper_max_drones limit the slow paper methods (said so in the table)."""

    drones: tuple[int, ...]
    seeds: int
    methods: tuple[str, ...]
    paper_seeds: int
    paper_max_drones: int
    scenario: Scenario | None = None
    repeat: int = 1  # runs of each plan; the fastest is kept (every run makes the same plan: deterministic)


def _repeated(method: str, scenario: Scenario, seed: int, repeat: int) -> Run:
    """`run_one` `repeat` times back to back: the fastest run that ended as the first did (its time and time per
    iteration; the plans are the same, the methods being deterministic), with the first run's wall time beside it.
    On a shared machine the fastest is the plan's cost with the least interference from other tenants; the first
    is what a single run of the benchmark would have recorded (the process is warm either way)."""
    first = best = run_one(method, scenario, seed)
    for _ in range(repeat - 1):
        again = run_one(method, scenario, seed)
        if again.status == first.status and again.wall_s < best.wall_s:
            best = again
    return replace(best, first_wall_s=first.wall_s)


def run_bench(spec: BenchSpec, on_run: Callable[[Run], None] | None = None) -> tuple[list[Run], list[Row]]:
    """Run every method on the same scenarios; `on_run` is called after each plan (for progress output)."""
    runs: list[Run] = []
    fleets = (spec.scenario.fleet.drones,) if spec.scenario is not None else spec.drones
    for n in fleets:
        for seed in range(spec.seeds):
            scen = file_scenario(spec.scenario, seed) if spec.scenario is not None else paper_scenario(n, seed)
            for method in spec.methods:
                if method.startswith("paper") and (seed >= spec.paper_seeds or n > spec.paper_max_drones):
                    continue
                run = _repeated(method, scen, seed, spec.repeat)
                runs.append(run)
                if on_run is not None:
                    on_run(run)
    return runs, aggregate(runs)


def _fmt(v: float, spec: str) -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, spec)


def _pct(v: float) -> str:
    return "-" if math.isnan(v) else f"{v * 100:.0f} %"


def render_markdown(rows: Sequence[Row], spec: BenchSpec) -> str:
    """The table recorded in README."""
    head = ("| method | drones | seeds | median wall (s) | max wall (s) | iterations | time/iter (ms) | path (m) | "
            "path / reference | max path / ref | worst drone / ref | drones <= 1.10 ref | worst's excess in transit "
            "| smoothness | coverage | verified |")
    lines = [head, "|" + "---|" * 16]
    for r in rows:
        lines.append(
            f"| {r.method} | {r.drones} | {r.seeds} | {_fmt(r.median_wall_s, '.3f')} | {_fmt(r.max_wall_s, '.3f')} | "
            f"{_fmt(r.median_iterations, '.0f')} | {_fmt(r.median_time_per_iteration_s * 1000, '.1f')} | "
            f"{_fmt(r.median_path_length_m, '.0f')} | {_fmt(r.median_path_ratio, '.3f')} | "
            f"{_fmt(r.max_path_ratio, '.3f')} | {_fmt(r.median_worst_drone_ratio, '.3f')} | "
            f"{_pct(r.drones_within_share)} | {_pct(r.median_worst_transit_share)} | "
            f"{_fmt(r.median_smoothness, '.0f')} | "
            f"{_fmt(r.median_coverage_fraction, '.3f')} | {r.verified_share * 100:.0f} % |")
    notes = []
    if any(m.startswith("paper") for m in spec.methods):
        notes.append(f"paper methods: first {spec.paper_seeds} seeds only, fleets <= {spec.paper_max_drones} drones.")
    notes.append("wall = world + allocation + method (setup included); time/iter = median SCP iteration.")
    if spec.repeat > 1:
        firsts = [f"{r.method} {r.drones}: {r.median_first_wall_s:.3f} s" for r in rows]
        notes.append(f"Each plan run {spec.repeat} times back to back, the fastest kept (median and max wall, "
                     "time/iter); median wall of the first runs: " + "; ".join(firsts) + ".")
    checks = [f"{r.method} {r.drones}: {r.median_verify_s * 1000:.0f} ms" for r in rows
              if not math.isnan(r.median_verify_s)]
    if checks:
        notes.append("Verifier on the returned plan, median: " + "; ".join(checks) + ".")
    over = [f"{r.method} {r.drones}: {r.over_horizontal_m:+.0f} m horizontal, {r.over_vertical_m:+.0f} m vertical"
            for r in rows if r.drones_within_share < 1.0]
    if over:
        notes.append("Drones above 1.10 x their reference, extra length against it (all runs): " + "; ".join(over)
                     + ".")
    return "\n".join(lines) + "\n\n" + " ".join(notes) + "\n"


def to_json(runs: Sequence[Run], rows: Sequence[Row], spec: BenchSpec) -> dict[str, Any]:
    def clean(d: dict[str, Any]) -> dict[str, Any]:
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()}

    return {"spec": {"drones": list(spec.drones), "seeds": spec.seeds, "methods": list(spec.methods),
                     "paper_seeds": spec.paper_seeds, "paper_max_drones": spec.paper_max_drones,
                     "repeat": spec.repeat,
                     "scenario": spec.scenario.name if spec.scenario is not None else "paper-class"},
            "rows": [clean(asdict(r)) for r in rows], "runs": [clean(asdict(r)) for r in runs]}
