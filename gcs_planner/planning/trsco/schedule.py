"""Drone-to-drone separation in continuous time, and departure delays that establish it.

Motion is linear in time between waypoints; a drone waits at its first point before its first time and at its
last point after its last time. Over each interval between the merged breakpoints of two drones the relative
position is linear, so the minimum distance is a closed-form clipped quadratic.
"""

from __future__ import annotations

import math

import numpy as np

from gcs_planner.planning.timed import interval_distances
from gcs_planner.planning.trsco.build import Path, timed


def min_distance(ta: np.ndarray, pa: np.ndarray, tb: np.ndarray, pb: np.ndarray) -> float:
    """Smallest distance (m) between two timed polylines over all time."""
    return float(interval_distances(ta, pa, tb, pb)[1].min())


def _boxes_apart(pa: np.ndarray, pb: np.ndarray, gap: float) -> bool:
    lo_a, hi_a = pa.min(axis=0), pa.max(axis=0)
    lo_b, hi_b = pb.min(axis=0), pb.max(axis=0)
    return bool(np.any(lo_a > hi_b + gap) or np.any(lo_b > hi_a + gap))


def _greedy(paths: list[Path], speed_mps: float, gap: float, step: float, max_delay_s: float,
            rates: tuple[float, float]) -> tuple[list[tuple[np.ndarray, np.ndarray]], list[float], list[int]]:
    out: list[tuple[np.ndarray, np.ndarray]] = []
    delays: list[float] = []
    failed: list[int] = []
    for path in paths:
        near = [k for k, (pts, _) in enumerate(out) if not _boxes_apart(pts, path.points_m, gap)]
        delay = 0.0
        while True:
            found = None
            for hover in (True, False) if delay > 0 else (True,):
                pts, ts = timed(path.points_m, speed_mps, delay, hover, *rates)
                if all(min_distance(ts, pts, out[k][1], out[k][0]) >= gap for k in near):
                    found = (pts, ts)
                    break
            if found is not None:
                break
            delay += step
            if delay > max_delay_s:
                failed.append(path.drone_id)
                found = (pts, ts)
                break
        out.append(found)
        delays.append(delay)
    return out, delays, failed


def schedule(paths: list[Path], speed_mps: float, separation_m: float, *, step_s: float | None = None,
             max_delay_s: float = 600.0, retries: int = 3, climb_mps: float = math.inf,
             descent_mps: float = math.inf) -> tuple[list[tuple[np.ndarray, np.ndarray]], list[float], list[int]]:
    """Greedy departure delays: each drone in turn takes the smallest delay that keeps it separated.

    A drone for which no delay up to `max_delay_s` works (it is in the way of earlier drones whatever it does,
    e.g. its pad lies under their transit) is moved to the front and the fleet is scheduled again, up to
    `retries` times. climb_mps / descent_mps: see `timed`. Returns per drone (points, times) in the input order,
    the delays (s), and the ids of drones still unseparated (they keep the largest tried delay; the SCP then works
    on the residual violation).
    """
    gap = separation_m + 0.3
    step = step_s if step_s is not None else max(0.5, (separation_m + 1.0) / speed_mps)
    order = list(range(len(paths)))
    best: tuple[list[tuple[np.ndarray, np.ndarray]], list[float], list[int]] | None = None
    for _ in range(retries + 1):
        out, delays, failed = _greedy([paths[k] for k in order], speed_mps, gap, step, max_delay_s,
                                      (climb_mps, descent_mps))
        back = sorted(range(len(order)), key=lambda i: order[i])
        result = ([out[i] for i in back], [delays[i] for i in back], failed)
        if best is None or len(failed) < len(best[2]):
            best = result
        if not failed:
            break
        ids = {p.drone_id: k for k, p in enumerate(paths)}
        first = [ids[d] for d in failed]
        order = first + [k for k in order if k not in first]
    assert best is not None
    return best
