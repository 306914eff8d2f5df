"""Plan metrics: path length, smoothness, screened coverage (union of footprints), the paper's coverage figure.

Coverage: under every point of every path the thermal camera (nadir, full cone ``fov_deg``) sees a disc of radius
(z - surface) * tan(fov / 2), surface = roof height under the point or 0 on the street. ``coverage_m2`` is the area
of street cells inside the union of those discs, rasterised on a grid of cell_m / 4 (path sampled every half grid
step, radii rounded down to a grid step: a slight under-estimate). ``coverage_fraction`` divides by the street
area. ``paper_coverage_m2`` is the paper-style figure: the integral of the footprint width 2 r along the
horizontal path, overlaps counted every time (it grows with path length and can exceed the map).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy import ndimage

from gcs_planner.planning.trajectories import Metrics, Plan
from gcs_planner.planning.verify import VerifyReport

RASTER_PER_CELL = 4


def path_length_m(plan: Plan) -> float:
    """Total 3-D path length of all drones (m)."""
    return float(sum(np.linalg.norm(np.diff(d.as_array(), axis=0), axis=1).sum() for d in plan.drones))


def smoothness(plan: Plan) -> float:
    """The paper's smoothness term: sum over drones and t of ||x(t+1) - 2 x(t) + x(t-1)|| (m)."""
    total = 0.0
    for d in plan.drones:
        w = d.as_array()
        if len(w) >= 3:
            total += float(np.linalg.norm(w[2:] - 2 * w[1:-1] + w[:-2], axis=1).sum())
    return total


def _samples(plan: Plan, step_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Points along every segment of every path, at most step_m apart (N x 3), each segment's ends included, and
    the index of the segment each point is on (numbered across the plan: consecutive points on one segment share
    it)."""
    pts, seg_ids = [], []
    first = 0
    for d in plan.drones:
        w = d.as_array()
        if len(w) < 2:
            continue
        a, step = w[:-1], w[1:] - w[:-1]
        n = np.maximum(1, np.ceil(np.linalg.norm(step, axis=1) / step_m)).astype(np.int64)
        rep = np.repeat(np.arange(len(a)), n + 1)
        start = np.concatenate([[0], np.cumsum(n + 1)[:-1]])
        s = (np.arange(len(rep)) - start[rep]) / n[rep]
        pts.append(a[rep] + s[:, None] * step[rep])
        seg_ids.append(rep + first)
        first += len(a)
    if not pts:
        return np.zeros((0, 3)), np.zeros(0, dtype=np.int64)
    return np.concatenate(pts), np.concatenate(seg_ids)


def _surface_m(plan: Plan, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    h = np.asarray(plan.heights_m, float)
    n = h.shape[0]
    i = np.floor(x / plan.cell_m).astype(np.int64)
    j = np.floor(y / plan.cell_m).astype(np.int64)
    inside = (i >= 0) & (i < n) & (j >= 0) & (j < n)
    return np.where(inside, h[np.clip(i, 0, n - 1), np.clip(j, 0, n - 1)], 0.0)


def coverage(plan: Plan, fov_deg: float) -> tuple[float, float, float]:
    """(coverage_m2, coverage_fraction, paper_coverage_m2) for the plan's paths and a camera of fov_deg."""
    tan_half = math.tan(math.radians(fov_deg) / 2.0)
    h = np.asarray(plan.heights_m, float)
    n = h.shape[0]
    res = plan.cell_m / RASTER_PER_CELL
    street_cells = h <= 0
    street_area = float(street_cells.sum()) * plan.cell_m ** 2
    pts, seg = _samples(plan, res / 2.0)
    if len(pts) == 0 or street_area <= 0:
        return 0.0, 0.0, 0.0
    radius = np.maximum(pts[:, 2] - _surface_m(plan, pts[:, 0], pts[:, 1]), 0.0) * tan_half
    # paper figure: integral of 2 r over the horizontal path (trapezoid per consecutive sample of one segment)
    same = seg[1:] == seg[:-1]
    dl = np.hypot(*np.diff(pts[:, :2], axis=0).T)
    paper = float((dl * (radius[1:] + radius[:-1]))[same].sum())
    # union of discs on the raster: per radius level, a distance transform from the samples of that level
    pad = int(math.ceil(float(radius.max()) / res)) + 1
    size = n * RASTER_PER_CELL + 2 * pad
    gi = np.floor(pts[:, 0] / res).astype(np.int64) + pad
    gj = np.floor(pts[:, 1] / res).astype(np.int64) + pad
    keep = (gi >= 0) & (gi < size) & (gj >= 0) & (gj < size)
    gi, gj = gi[keep], gj[keep]
    level = np.floor(radius[keep] / res).astype(np.int64)
    best = np.full((size, size), -1, dtype=np.int64)
    np.maximum.at(best, (gi, gj), level)
    covered = np.zeros((size, size), dtype=bool)
    for lv in np.unique(best[best >= 0]):
        # only cells within lv of this level's samples can be covered by them: the transform runs on their box
        ii, jj = np.nonzero(best == lv)
        i0, j0 = max(int(ii.min()) - lv - 1, 0), max(int(jj.min()) - lv - 1, 0)
        i1, j1 = int(ii.max()) + lv + 2, int(jj.max()) + lv + 2
        dist = ndimage.distance_transform_edt(best[i0:i1, j0:j1] != lv)
        covered[i0:i1, j0:j1] |= dist <= lv
    street = np.repeat(np.repeat(street_cells, RASTER_PER_CELL, axis=0), RASTER_PER_CELL, axis=1)
    inner = covered[pad:pad + n * RASTER_PER_CELL, pad:pad + n * RASTER_PER_CELL] & street
    area = float(inner.sum()) * res * res
    return area, area / street_area, paper


def compute_metrics(plan: Plan, report: VerifyReport, *, fov_deg: float, solve_time_s: float, iterations: int,
                    extra: dict[str, Any] | None = None) -> Metrics:
    """All metrics of a plan; `verified` is the verifier's verdict in `report`."""
    cov, frac, paper = coverage(plan, fov_deg)
    return Metrics(
        path_length_m=path_length_m(plan),
        smoothness=smoothness(plan),
        coverage_m2=cov,
        coverage_fraction=frac,
        paper_coverage_m2=paper,
        solve_time_s=solve_time_s,
        iterations=iterations,
        verified=report.ok,
        min_clearance_m=report.min_clearance_m,
        min_separation_m=report.min_separation_m,
        extra=dict(extra or {}),
    )
