"""The paper's convex subproblem around a reference trajectory, built fresh with cvxpy each iteration.

All drones' waypoints are stacked into one variable X (n x 3), drone after drone. Per waypoint class:

* pad waypoints (the leading and trailing run of waypoints straight above the drone's pad: the ground point
  and the top of the vertical climb / start of the descent) are fixed to the reference;
* sweep waypoints (those with a preset) get the paper's constraints: band z_min <= z <= z_max, box
  0 <= x, y <= S - 1 (in metres: (S - 1) * cell_m), deviation box |x - x_p| <= d_dev, |y - y_p| <= d_dev;
* transit waypoints (no preset, not above the pad) get the band and the operating area as their box, since the
  pads lie in the margin outside the paper's box.

Every free waypoint gets the Taylor-linearised roof constraint and, when a trust region is used, ||x - x_r|| <=
delta. Separation (paper: ||x_k(t) - x_m(t)|| >= d_drone at the same waypoint index t) is non-convex; cvxpy
rejects it as written, so it is replaced by the half-space n . (x_k(t) - x_m(t)) >= d_drone with n the unit
reference separation direction (an inner approximation: satisfying it satisfies the original).

Filtering (enhanced only): a waypoint's roof constraint is kept only if a building cell lies within delta
(horizontally) of its reference point; a pair (k, m, t) only if its reference distance is <= d_drone + 2 delta
(farther, neither trust ball can reach the other's).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import cvxpy as cp
import numpy as np
import scipy.sparse as sp

from gcs_planner.planning.paper.model import HeightMap, PaperInputs
from gcs_planner.planning.paper.settings import PaperSettings
from gcs_planner.planning.trajectories import DroneTrajectory


@dataclass(frozen=True, eq=False)
class Layout:
    """Where each drone's waypoints sit in the stacked variable, and each waypoint's class."""

    ids: tuple[int, ...]           # drone id of drone k (k = position in the stack)
    offsets: tuple[int, ...]       # start row of drone k
    lengths: tuple[int, ...]
    fixed: np.ndarray              # bool (n,)
    sweep: np.ndarray              # bool (n,): has a preset
    presets_m: np.ndarray          # (n, 2), nan where no preset
    d1: sp.csr_matrix              # first differences within each drone ((n - N) x n)
    d2: sp.csr_matrix              # second differences within each drone

    @property
    def size(self) -> int:
        return int(self.fixed.size)

    @classmethod
    def from_inputs(cls, inputs: PaperInputs) -> Layout:
        ids, offsets, lengths, fixed, sweep, presets = [], [], [], [], [], []
        d1_blocks, d2_blocks = [], []
        start = 0
        for ref in inputs.references:
            n = len(ref.waypoints_m)
            ids.append(ref.id)
            offsets.append(start)
            lengths.append(n)
            fixed.append(_pad_run(ref))
            sweep.append(np.array([p is not None for p in ref.presets_m]))
            presets.append(np.array([(math.nan, math.nan) if p is None else p for p in ref.presets_m], dtype=float))
            d1_blocks.append(sp.diags([-np.ones(n - 1), np.ones(n - 1)], [0, 1], shape=(n - 1, n)))
            if n >= 3:
                d2_blocks.append(sp.diags([np.ones(n - 2), -2 * np.ones(n - 2), np.ones(n - 2)], [0, 1, 2],
                                          shape=(n - 2, n)))
            else:
                d2_blocks.append(sp.csr_matrix((0, n)))
            start += n
        fixed_a = np.concatenate(fixed)
        sweep_a = np.concatenate(sweep) & ~fixed_a
        return cls(tuple(ids), tuple(offsets), tuple(lengths), fixed_a, sweep_a, np.concatenate(presets),
                   sp.block_diag(d1_blocks, format="csr"), sp.block_diag(d2_blocks, format="csr"))


def _pad_run(ref: DroneTrajectory) -> np.ndarray:
    """Leading and trailing waypoints straight above the pad (horizontal distance < 1 mm) without a preset."""
    n = len(ref.waypoints_m)
    above = np.array([p is None and math.hypot(w[0] - ref.pad_m[0], w[1] - ref.pad_m[1]) < 1e-3
                      for w, p in zip(ref.waypoints_m, ref.presets_m, strict=True)])
    fixed = np.zeros(n, dtype=bool)
    k = 0
    while k < n and above[k]:
        fixed[k] = True
        k += 1
    k = n - 1
    while k >= 0 and above[k]:
        fixed[k] = True
        k -= 1
    fixed[0] = fixed[-1] = True  # the pad itself is never moved
    return fixed


@dataclass(frozen=True)
class SubproblemSize:
    """How many constraints of each non-convex family entered the subproblem (filtering shrinks these)."""

    roof: int
    separation: int


def separation_pairs(layout: Layout) -> tuple[np.ndarray, np.ndarray]:
    """All (row_a, row_b) with drones k < m at the same waypoint index t, not both fixed."""
    rows_a, rows_b = [], []
    n_drones = len(layout.offsets)
    for k in range(n_drones):
        for m in range(k + 1, n_drones):
            t = np.arange(min(layout.lengths[k], layout.lengths[m]))
            a = layout.offsets[k] + t
            b = layout.offsets[m] + t
            keep = ~(layout.fixed[a] & layout.fixed[b])
            rows_a.append(a[keep])
            rows_b.append(b[keep])
    if not rows_a:
        return np.zeros(0, dtype=int), np.zeros(0, dtype=int)
    return np.concatenate(rows_a), np.concatenate(rows_b)


def objective_value(layout: Layout, x: np.ndarray) -> float:
    """The paper's J_smooth + J_length at a numeric trajectory."""
    return float(np.linalg.norm(layout.d2 @ x, axis=1).sum() + np.linalg.norm(layout.d1 @ x, axis=1).sum())


def build_subproblem(inputs: PaperInputs, layout: Layout, hmap: HeightMap, pairs: tuple[np.ndarray, np.ndarray],
                     ref: np.ndarray, radius_m: float | None, settings: PaperSettings
                     ) -> tuple[cp.Problem, cp.Variable, SubproblemSize]:
    """The convex subproblem linearised at `ref` (n x 3); radius_m None = no trust region."""
    lim = inputs.limits
    x = cp.Variable((layout.size, 3), name="X")
    free = np.flatnonzero(~layout.fixed)
    fixed = np.flatnonzero(layout.fixed)
    sweep = np.flatnonzero(layout.sweep)
    transit = np.flatnonzero(~layout.fixed & ~layout.sweep)
    cons: list[cp.Constraint] = []
    if fixed.size:
        cons.append(x[fixed, :] == ref[fixed, :])
    if free.size:
        cons += [x[free, 2] >= lim.altitude_min_m, x[free, 2] <= lim.altitude_max_m]
    if sweep.size:
        cons += [x[sweep, 0:2] >= 0.0, x[sweep, 0:2] <= inputs.box_max_m,
                 cp.abs(x[sweep, 0:2] - layout.presets_m[sweep]) <= lim.deviation_m]
    if transit.size:
        (ax0, ay0), (ax1, ay1) = inputs.area_m
        cons += [x[transit, 0] >= ax0, x[transit, 0] <= ax1, x[transit, 1] >= ay0, x[transit, 1] <= ay1]

    # Roof: z >= h(x_r, y_r) + grad h . (xy - xy_r) + d_safe (first-order Taylor at the reference).
    roof = free
    if settings.filtering and radius_m is not None and roof.size:
        roof = roof[hmap.near_building(ref[roof, 0], ref[roof, 1], radius_m)]
    if roof.size:
        h = hmap.height(ref[roof, 0], ref[roof, 1])
        gx, gy = hmap.gradient(ref[roof, 0], ref[roof, 1])
        rhs = (h + lim.clearance_m - gx * ref[roof, 0] - gy * ref[roof, 1])
        cons.append(x[roof, 2] >= rhs + cp.multiply(gx, x[roof, 0]) + cp.multiply(gy, x[roof, 1]))

    # Separation, linearised along the current separation direction.
    a, b = pairs
    if settings.filtering and radius_m is not None and a.size:
        dist = np.linalg.norm(ref[a] - ref[b], axis=1)
        keep = dist <= lim.separation_m + 2.0 * radius_m
        a, b = a[keep], b[keep]
    if a.size:
        diff = ref[a] - ref[b]
        norm = np.linalg.norm(diff, axis=1)
        degenerate = norm < 1e-9
        diff[degenerate] = np.array([1.0, 0.0, 0.0])  # coincident references: any direction is a valid half-space
        normal = diff / np.linalg.norm(diff, axis=1)[:, None]
        cons.append(cp.sum(cp.multiply(normal, x[a, :] - x[b, :]), axis=1) >= lim.separation_m)

    if radius_m is not None and free.size:
        cons.append(cp.norm(x[free, :] - ref[free, :], 2, axis=1) <= radius_m)

    j = cp.sum(cp.norm(layout.d2 @ x, 2, axis=1)) + cp.sum(cp.norm(layout.d1 @ x, 2, axis=1))
    if settings.soft_term and radius_m is not None:
        j = j + settings.w_delta * radius_m ** settings.p  # a constant: delta is not a decision variable
    return cp.Problem(cp.Minimize(j), cons), x, SubproblemSize(int(roof.size), int(a.size))


def violation_m(inputs: PaperInputs, layout: Layout, hmap: HeightMap, pairs: tuple[np.ndarray, np.ndarray],
                x: np.ndarray) -> float:
    """l(X): the largest violation (m) of the paper's original constraints at a numeric trajectory.

    Roof (z >= h_obs(x, y) + d_safe with the true piecewise-constant height), separation at equal waypoint
    index (||x_k(t) - x_m(t)|| >= d_drone), band, box and deviation; fixed pad waypoints are exempt.
    """
    lim = inputs.limits
    free = ~layout.fixed
    worst = 0.0
    xf = x[free]
    if xf.size:
        roof = hmap.height(xf[:, 0], xf[:, 1]) + lim.clearance_m - xf[:, 2]
        band = np.maximum(lim.altitude_min_m - xf[:, 2], xf[:, 2] - lim.altitude_max_m)
        worst = max(worst, float(roof.max()), float(band.max()))
    if layout.sweep.any():
        xs = x[layout.sweep, 0:2]
        box = np.maximum(-xs, xs - inputs.box_max_m)
        dev = np.abs(xs - layout.presets_m[layout.sweep]) - lim.deviation_m
        worst = max(worst, float(box.max()), float(dev.max()))
    a, b = pairs
    if a.size:
        sep = lim.separation_m - np.linalg.norm(x[a] - x[b], axis=1)
        worst = max(worst, float(sep.max()))
    return max(worst, 0.0)


def diagnose_infeasible(inputs: PaperInputs, layout: Layout, hmap: HeightMap, pairs: tuple[np.ndarray, np.ndarray],
                        ref: np.ndarray, radius_m: float | None, settings: PaperSettings) -> str:
    """A certain (sufficient, not necessary) cause of an infeasible subproblem, found by interval bounds.

    Each waypoint's coordinates are boxed by everything that bounds them alone (fixed value; band; paper box or
    area; deviation box; the trust ball's bounding box). If a box is empty, or a roof row needs more than the box's
    top even at its best corner, or a separation half-space cannot be reached from the two boxes, that row alone
    makes the subproblem infeasible. Empty string when no single row explains it (the rows conflict jointly).
    """
    lim = inputs.limits
    n = layout.size
    lo = np.full((n, 3), -np.inf)
    hi = np.full((n, 3), np.inf)
    free = ~layout.fixed
    lo[free, 2], hi[free, 2] = lim.altitude_min_m, lim.altitude_max_m
    (ax0, ay0), (ax1, ay1) = inputs.area_m
    lo[free, 0], hi[free, 0], lo[free, 1], hi[free, 1] = ax0, ax1, ay0, ay1
    sw = layout.sweep
    lo[sw, 0:2] = np.maximum(np.maximum(lo[sw, 0:2], 0.0), layout.presets_m[sw] - lim.deviation_m)
    hi[sw, 0:2] = np.minimum(np.minimum(hi[sw, 0:2], inputs.box_max_m), layout.presets_m[sw] + lim.deviation_m)
    if radius_m is not None:
        lo[free] = np.maximum(lo[free], ref[free] - radius_m)
        hi[free] = np.minimum(hi[free], ref[free] + radius_m)
    lo[layout.fixed] = hi[layout.fixed] = ref[layout.fixed]
    where = _where(layout)
    empty = np.flatnonzero(np.any(lo > hi + 1e-9, axis=1))
    if empty.size:
        k = int(empty[0])
        return (f"{where(k)}: its band, box, deviation box and trust region (radius {radius_m} m) do not "
                f"intersect")
    roof = np.flatnonzero(free)
    if settings.filtering and radius_m is not None and roof.size:
        roof = roof[hmap.near_building(ref[roof, 0], ref[roof, 1], radius_m)]
    if roof.size:
        h = hmap.height(ref[roof, 0], ref[roof, 1])
        gx, gy = hmap.gradient(ref[roof, 0], ref[roof, 1])
        need = (h + lim.clearance_m + gx * (np.where(gx > 0, lo[roof, 0], hi[roof, 0]) - ref[roof, 0])
                + gy * (np.where(gy > 0, lo[roof, 1], hi[roof, 1]) - ref[roof, 1]))
        bad = np.flatnonzero(need > hi[roof, 2] + 1e-9)
        if bad.size:
            k = int(roof[bad[0]])
            return (f"{where(k)}: the linearised roof row (roof {float(h[bad[0]]):.1f} m under the reference + "
                    f"clearance_m {lim.clearance_m}, gradient term at best) needs z >= {float(need[bad[0]]):.2f} m "
                    f"but its bounds (band, trust region) allow z <= {float(hi[k, 2]):.2f} m")
    a, b = pairs
    if a.size:
        diff = ref[a] - ref[b]
        norm = np.linalg.norm(diff, axis=1)
        diff[norm < 1e-9] = np.array([1.0, 0.0, 0.0])
        nrm = diff / np.linalg.norm(diff, axis=1)[:, None]
        best = (np.where(nrm > 0, hi[a], lo[a]) * nrm).sum(axis=1) - (np.where(nrm > 0, lo[b], hi[b]) * nrm).sum(axis=1)
        bad = np.flatnonzero(best < lim.separation_m - 1e-9)
        if bad.size:
            q = int(bad[0])
            return (f"{where(int(a[q]))} and {where(int(b[q]))}: the linearised separation row cannot reach "
                    f"separation_m {lim.separation_m} (at most {float(best[q]):.2f} m within their bounds)")
    return ""


def _where(layout: Layout) -> Callable[[int], str]:
    starts = np.asarray(layout.offsets)

    def name(row: int) -> str:
        k = int(np.searchsorted(starts, row, side="right") - 1)
        return f"drone {layout.ids[k]} waypoint {row - layout.offsets[k]}"

    return name
