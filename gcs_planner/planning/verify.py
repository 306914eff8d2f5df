"""The independent verifier: checks a whole Plan in continuous time, sharing no code with any planner.

What is checked (each violation names drone, segment, kind and amount):

* ``pad``: first and last waypoint on the drone's pad at z = 0 (within 0.01 m).
* ``band``: every waypoint but the first and last inside [altitude_min_m, altitude_max_m]. The first and last
  segments (take-off climb, landing descent) may be below altitude_min_m only if they are vertical at the pad;
  every other segment lies in the band because its end points do (the band is convex).
* ``clearance``: the exact 3-D distance from every point of every straight segment to every building volume
  (each built cell is the box [cell] x [0, height]) is >= clearance_m. Per segment/box pair the squared distance
  is a convex piecewise quadratic in the segment parameter; it is minimised exactly over its pieces (break points
  where the segment crosses a box face plane, plus each piece's stationary point). A bounding-box prefilter picks
  candidate cells; long segments are split only for the prefilter.
* ``clearance`` against footprints (a plan from map data, ``plan.footprints``): the same rule against each building
  part's own prism, polygon (with its holes) x [min_height_m, height_m], not only against the grid rasterised from
  them. Each polygon is cut into triangles; the squared distance from a point of the segment to a triangle's prism
  is convex along the segment, and is minimised by golden-section search (to well under TOL_M). An STR tree of
  the polygons picks the candidates (horizontal distance <= clearance_m).
* ``separation``: drones move linearly in time between waypoints from one common mission start and wait on their
  pads before their first and after their last time; on every interval between the two drones' merged waypoint
  times the relative position is linear, so the minimum distance is the closed-form minimum of a quadratic.
* ``deviation``: sweep waypoints (preset not null) within deviation_m, horizontally, of their preset.
* ``speed``: segment length / duration <= speed_mps (+1e-6); and >= MIN_SPEED_MPS (0.2 m/s, ArduPilot's
  WPNAV_WP_SPEED_MIN) for a segment of at least MIN_LEG_M (shorter ones are waits, flown as holds) that is not
  the vertical climb / descent at the pad: a vehicle flies a slower leg at the floor and waits at its end, ahead of
  this schedule (the encoder uses the same two numbers). ``time``: times start >= 0 and never decrease.
* ``area``: every waypoint inside the operating area (segments follow: the area is convex).
* ``no_fly``: no segment touches a no-fly zone, border included (zones are closed sets, as PX4's feasibility
  check treats them: a waypoint on the border is inside).
* ``path``: each drone's 3-D path length <= max_path_m.

``segment`` is the segment index s (waypoint s -> s + 1) for segment checks, the waypoint index for waypoint
checks (pad, band at a waypoint, deviation, area) and -1 for whole-flight checks (path); ``detail`` says which.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import shapely
from shapely.geometry import Polygon

from gcs_planner.planning.trajectories import Plan

TOL_M = 1e-6
SPEED_TOL_MPS = 1e-6
PAD_TOL_M = 0.01
MIN_LEG_M = 0.05  # a shorter segment is a wait (the encoder turns it into a hold; PX4 refuses closer waypoints)
MIN_SPEED_MPS = 0.2  # the slowest a vehicle flies a waypoint leg (ArduPilot WPNAV_WP_SPEED_MIN)
CLIMB_TOL_M = 0.05  # a segment this close (horizontally) to the pad at both ends, at the start or end, is the climb
MAX_PARTS = 256  # sub-segments per segment for the clearance prefilter
MAX_WINDOW_CELLS = 2_000_000  # candidate cells held at once by the clearance prefilter (~16 MB per array)
MAX_PAIRS = 50_000  # segment/box pairs per exact-distance batch (~6 MB per P x 15 x 3 array)


@dataclass(frozen=True)
class Violation:
    """One broken rule: which drone, which segment (or waypoint), what kind, by how much (m; m/s for speed)."""

    drone_id: int
    segment: int
    kind: str
    amount_m: float
    detail: str

    def to_json(self) -> dict[str, Any]:
        amount = self.amount_m if math.isfinite(self.amount_m) else None
        return {"drone_id": self.drone_id, "segment": self.segment, "kind": self.kind, "amount_m": amount,
                "detail": self.detail}


@dataclass(frozen=True)
class VerifyReport:
    """The verdict. min_clearance_m is inf when no building is within clearance_m + one cell of any segment."""

    ok: bool
    violations: tuple[Violation, ...]
    min_clearance_m: float
    min_separation_m: float

    def to_json(self) -> dict[str, Any]:
        def fin(v: float) -> float | None:
            return v if math.isfinite(v) else None

        return {"ok": self.ok, "violations": [v.to_json() for v in self.violations],
                "min_clearance_m": fin(self.min_clearance_m), "min_separation_m": fin(self.min_separation_m)}


DroneVerdicts = dict[tuple[Any, ...], tuple[list[Violation], float]]


def verify_plan(plan: Plan, *, flown: bool = False, memo: DroneVerdicts | None = None) -> VerifyReport:
    """Check every rule above on the whole flight of every drone; never raises for an unsafe plan.

    `flown`: the trajectories are a modelled flight (densely sampled motion, gcs_planner.flight), not waypoints
    to fly: the samples of the vertical climb and descent at the pad may be below the band, the speed cap is on
    the horizontal speed (as a vehicle's cruise speed is; it climbs at its own rate on top) and the slowest-leg
    rule does not apply (a vehicle speeding up from rest is slower than any leg's floor).

    `memo`: the single-drone rules' verdicts (waypoints, band, speed, area, clearance, footprints) by the drone's
    exact trajectory, for a caller that verifies variants of one plan (same world and limits) where most drones
    do not change between calls (flight.fit's mending rounds). The same verdicts, computed once per trajectory."""
    out: list[Violation] = []
    if memo is None:
        for d in plan.drones:
            out += _check_waypoints(plan, d.id, d.pad_m, np.asarray(d.waypoints_m, float),
                                    np.asarray(d.times_s, float), d.presets_m, flown)
        clear_v, min_clear = _check_clearance(plan)
        foot_v, min_foot = _check_footprints(plan)
        out += clear_v + foot_v
        min_clear = min(min_clear, min_foot)
    else:
        min_clear = math.inf
        for d in plan.drones:
            w, t = np.asarray(d.waypoints_m, float), np.asarray(d.times_s, float)
            key = (d.id, d.pad_m, flown, w.tobytes(), t.tobytes(), d.presets_m)
            if key not in memo:
                alone = replace(plan, drones=(d,))
                clear_v, clear_m = _check_clearance(alone)
                foot_v, foot_m = _check_footprints(alone)
                memo[key] = (_check_waypoints(plan, d.id, d.pad_m, w, t, d.presets_m, flown) + clear_v + foot_v,
                             min(clear_m, foot_m))
            found, near_m = memo[key]
            out += found
            min_clear = min(min_clear, near_m)
    sep_v, min_sep = _check_separation(plan)
    out += sep_v + _check_no_fly(plan)
    out.sort(key=lambda v: (v.drone_id, v.segment, v.kind))
    return VerifyReport(not out, tuple(out), min_clear, min_sep)


# --- per-drone, waypoint and segment rules --------------------------------------------------------------

def _check_waypoints(plan: Plan, did: int, pad: tuple[float, float], w: np.ndarray, t: np.ndarray,
                     presets: tuple[tuple[float, float] | None, ...], flown: bool = False) -> list[Violation]:
    lim = plan.limits
    out: list[Violation] = []
    n = len(w)
    over_pad = np.hypot(w[:, 0] - pad[0], w[:, 1] - pad[1]) <= CLIMB_TOL_M
    lead = int(np.argmin(over_pad)) if not over_pad.all() else n
    trail = int(np.argmin(over_pad[::-1])) if not over_pad.all() else n
    for k in (0, n - 1):
        off = math.hypot(w[k, 0] - pad[0], w[k, 1] - pad[1])
        if off > PAD_TOL_M or abs(w[k, 2]) > PAD_TOL_M:
            which = "first" if k == 0 else "last"
            out.append(Violation(did, k, "pad", max(off, abs(w[k, 2])),
                                 f"{which} waypoint ({w[k, 0]:.2f}, {w[k, 1]:.2f}, {w[k, 2]:.2f}) is not on pad "
                                 f"({pad[0]:.2f}, {pad[1]:.2f}) at z = 0"))
    z = w[1:-1, 2]
    for k in np.nonzero(z < lim.altitude_min_m - TOL_M)[0]:
        if flown and (k + 1 < lead or k + 1 >= n - trail):
            continue  # a sample of the vertical climb / descent at the pad
        out.append(Violation(did, int(k) + 1, "band", float(lim.altitude_min_m - z[k]),
                             f"waypoint {k + 1} at {z[k]:.2f} m is below altitude_min_m {lim.altitude_min_m}"))
    for k in np.nonzero(z > lim.altitude_max_m + TOL_M)[0]:
        out.append(Violation(did, int(k) + 1, "band", float(z[k] - lim.altitude_max_m),
                             f"waypoint {k + 1} at {z[k]:.2f} m is above altitude_max_m {lim.altitude_max_m}"))
    for s in {0, n - 2}:  # take-off and landing segments: below the band only straight up/down at the pad
        a, b = w[s], w[s + 1]
        low = min(a[2], b[2])
        horiz = math.hypot(b[0] - a[0], b[1] - a[1])
        if low < lim.altitude_min_m - TOL_M and horiz > PAD_TOL_M:
            out.append(Violation(did, s, "band", float(lim.altitude_min_m - low),
                                 f"segment {s} moves {horiz:.2f} m horizontally below altitude_min_m "
                                 f"{lim.altitude_min_m} (take-off/landing must be vertical at the pad)"))
    seg = np.diff(w, axis=0)
    length = np.linalg.norm(seg, axis=1)
    # a vehicle's speed cap is horizontal (it climbs at its own rate on top): a modelled flight is held to that
    moved = np.hypot(seg[:, 0], seg[:, 1]) if flown else length
    dt = np.diff(t)
    if t[0] < -TOL_M:
        out.append(Violation(did, 0, "time", float(-t[0]), f"times_s[0] = {t[0]:.3f} s is before the mission start"))
    for s in np.nonzero(dt < 0)[0]:
        out.append(Violation(did, int(s), "time", float(-dt[s]), f"segment {s} goes back in time by {-dt[s]:.3f} s"))
    with np.errstate(divide="ignore", invalid="ignore"):
        speed = np.where(dt > 0, moved / np.where(dt > 0, dt, 1.0), np.where(moved > TOL_M, np.inf, 0.0))
    for s in np.nonzero(speed > plan.speed_mps + SPEED_TOL_MPS)[0]:
        if math.isfinite(speed[s]):
            out.append(Violation(did, int(s), "speed", float(speed[s] - plan.speed_mps),
                                 f"segment {s} flies {speed[s]:.3f} m/s, above speed_mps {plan.speed_mps}"))
        else:
            out.append(Violation(did, int(s), "speed", float(length[s]),
                                 f"segment {s} moves {length[s]:.3f} m in zero time"))
    for s in np.nonzero((length >= MIN_LEG_M) & (dt > 0) & (speed < MIN_SPEED_MPS - SPEED_TOL_MPS))[0]:
        if flown or s + 1 < lead or s >= n - trail:  # the take-off climb / landing descent: the vehicle's own rate
            continue
        out.append(Violation(did, int(s), "speed", float(MIN_SPEED_MPS - speed[s]),
                             f"segment {s} flies {speed[s]:.3f} m/s over {length[s]:.2f} m, slower than the "
                             f"{MIN_SPEED_MPS} m/s a vehicle flies a waypoint leg (it would fly {MIN_SPEED_MPS} m/s "
                             "and wait at the end, ahead of this schedule)"))
    for k, p in enumerate(presets):
        if p is None:
            continue
        dev = math.hypot(w[k, 0] - p[0], w[k, 1] - p[1])
        if dev > lim.deviation_m + TOL_M:
            out.append(Violation(did, k, "deviation", dev - lim.deviation_m,
                                 f"waypoint {k} is {dev:.3f} m from its preset ({p[0]:.2f}, {p[1]:.2f}), "
                                 f"more than deviation_m {lim.deviation_m}"))
    (x0, y0), (x1, y1) = plan.area_m
    outside = np.maximum.reduce([x0 - w[:, 0], w[:, 0] - x1, y0 - w[:, 1], w[:, 1] - y1, np.zeros(n)])
    for k in np.nonzero(outside > TOL_M)[0]:
        out.append(Violation(did, int(k), "area", float(outside[k]),
                             f"waypoint {k} ({w[k, 0]:.2f}, {w[k, 1]:.2f}) is {outside[k]:.3f} m outside the "
                             "operating area"))
    total = float(length.sum())
    if plan.limits.max_path_m is not None and total > plan.limits.max_path_m + TOL_M:
        out.append(Violation(did, -1, "path", total - plan.limits.max_path_m,
                             f"path {total:.1f} m is longer than max_path_m {plan.limits.max_path_m}"))
    return out


# --- clearance: exact segment-to-box distance -------------------------------------------------------------

def _segment_box_distance(a: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Exact minimum distance from segments a->b to axis-aligned boxes [lo, hi], row-wise (P x 3 arrays)."""
    d = b - a
    with np.errstate(divide="ignore", invalid="ignore"):
        brk = np.concatenate([(lo - a) / d, (hi - a) / d], axis=1)  # P x 6
    brk = np.where(np.isfinite(brk), np.clip(brk, 0.0, 1.0), 0.0)
    s = np.sort(np.concatenate([np.zeros((len(a), 1)), brk, np.ones((len(a), 1))], axis=1), axis=1)  # P x 8
    s0, s1 = s[:, :-1], s[:, 1:]
    mid = (s0 + s1) / 2
    p_mid = a[:, None, :] + mid[..., None] * d[:, None, :]  # P x 7 x 3
    target = np.where(p_mid < lo[:, None, :], lo[:, None, :], np.where(p_mid > hi[:, None, :], hi[:, None, :], np.nan))
    active = np.isfinite(target)
    dd = np.where(active, d[:, None, :], 0.0)
    off = np.where(active, a[:, None, :] - np.nan_to_num(target), 0.0)
    alpha = (dd * dd).sum(axis=2)
    beta = 2.0 * (dd * off).sum(axis=2)
    with np.errstate(divide="ignore", invalid="ignore"):
        star = np.where(alpha > 0, -beta / (2.0 * alpha), s0)
    star = np.clip(star, s0, s1)
    cand = np.concatenate([s, star], axis=1)  # P x 15
    p = a[:, None, :] + cand[..., None] * d[:, None, :]
    gap = np.maximum(np.maximum(lo[:, None, :] - p, p - hi[:, None, :]), 0.0)
    return np.sqrt((gap * gap).sum(axis=2).min(axis=1))


def _clip_to_box(a: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Parameter interval [s0, s1] of each segment a->b inside the box [lo, hi] (s0 > s1: misses it)."""
    d = b - a
    s0 = np.zeros(len(a))
    s1 = np.ones(len(a))
    for k in range(3):
        with np.errstate(divide="ignore", invalid="ignore"):
            t_lo = (lo[k] - a[:, k]) / d[:, k]
            t_hi = (hi[k] - a[:, k]) / d[:, k]
        still = d[:, k] == 0
        inside = (a[:, k] >= lo[k]) & (a[:, k] <= hi[k])
        enter = np.where(still, np.where(inside, 0.0, 2.0), np.minimum(t_lo, t_hi))
        leave = np.where(still, np.where(inside, 1.0, -1.0), np.maximum(t_lo, t_hi))
        s0 = np.maximum(s0, np.nan_to_num(enter, nan=0.0))
        s1 = np.minimum(s1, np.nan_to_num(leave, nan=1.0))
    return s0, s1


def _check_clearance(plan: Plan) -> tuple[list[Violation], float]:
    c = plan.limits.clearance_m
    cell = plan.cell_m
    heights = np.asarray(plan.heights_m, float)
    n = heights.shape[0]
    reach = c + cell  # prefilter radius: violations need < c; the extra cell makes min_clearance_m informative
    a_list, b_list, owner, segidx = [], [], [], []
    sub_len = max(2.0 * cell, c, 1e-3)
    # only the part of a segment near the city can come close to a building: clip to the city box + reach
    box_lo = np.array([-reach, -reach, -np.inf])
    box_hi = np.array([n * cell + reach, n * cell + reach, float(heights.max()) + reach])
    for d in plan.drones:
        w = np.asarray(d.waypoints_m, float)
        a0, b0 = w[:-1], w[1:]
        s0, s1 = _clip_to_box(a0, b0, box_lo, box_hi)
        keep = s1 >= s0
        seg_ids = np.nonzero(keep)[0]
        a = a0[keep] + s0[keep, None] * (b0 - a0)[keep]
        b = a0[keep] + s1[keep, None] * (b0 - a0)[keep]
        if len(a) == 0:
            continue
        length = np.linalg.norm(b - a, axis=1)
        # the split only narrows the prefilter's boxes (any split is exact): cap it so tiny cells stay cheap
        parts = np.clip(np.ceil(length / sub_len), 1, MAX_PARTS).astype(int)
        rep = np.repeat(np.arange(len(a)), parts)
        k = np.concatenate([np.arange(p) for p in parts])
        tot = parts[rep]
        a_list.append(a[rep] + (k / tot)[:, None] * (b - a)[rep])
        b_list.append(a[rep] + ((k + 1) / tot)[:, None] * (b - a)[rep])
        owner.append(np.full(len(rep), d.id))
        segidx.append(seg_ids[rep])
    if not a_list or not np.any(heights > 0):
        return [], math.inf
    A, B = np.concatenate(a_list), np.concatenate(b_list)
    own, seg = np.concatenate(owner), np.concatenate(segidx)
    mn, mx = np.minimum(A, B), np.maximum(A, B)
    # candidate cells per sub-segment: its bounding box grown by `reach`, clipped to the grid (so a window is at
    # most n x n cells whatever clearance_m / cell_m say), taken in chunks of at most MAX_WINDOW_CELLS cells
    i0 = np.clip(np.floor((mn[:, 0] - reach) / cell), 0, n).astype(np.int64)
    j0 = np.clip(np.floor((mn[:, 1] - reach) / cell), 0, n).astype(np.int64)
    i1 = np.clip(np.floor((mx[:, 0] + reach) / cell), -1, n - 1).astype(np.int64)
    j1 = np.clip(np.floor((mx[:, 1] + reach) / cell), -1, n - 1).astype(np.int64)
    live = np.nonzero((i1 >= i0) & (j1 >= j0))[0]
    if len(live) == 0:
        return [], math.inf
    win = int(max((i1 - i0)[live].max(), (j1 - j0)[live].max())) + 1
    chunk = max(1, MAX_WINDOW_CELLS // (win * win))
    offs = np.arange(win)
    found: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
    for start in range(0, len(live), chunk):
        rows = live[start:start + chunk]
        ii = i0[rows, None, None] + offs[None, :, None]
        jj = j0[rows, None, None] + offs[None, None, :]
        ok = (ii <= i1[rows, None, None]) & (jj <= j1[rows, None, None]) & (ii < n) & (jj < n)
        h = np.where(ok, heights[np.clip(ii, 0, n - 1), np.clip(jj, 0, n - 1)], 0.0)
        # keep a cell only if its box is within `reach` of the sub-segment's bounding box (3-D box-to-box)
        lo_r, hi_r = mn[rows], mx[rows]
        gx = np.maximum(np.maximum(ii * cell - hi_r[:, 0, None, None], lo_r[:, 0, None, None] - (ii + 1) * cell), 0.0)
        gy = np.maximum(np.maximum(jj * cell - hi_r[:, 1, None, None], lo_r[:, 1, None, None] - (jj + 1) * cell), 0.0)
        gz = np.maximum(lo_r[:, 2, None, None] - h, 0.0)
        ok &= (h > 0) & (gx * gx + gy * gy + gz * gz < reach * reach)
        r, wi, wj = np.nonzero(ok)
        found.append((rows[r], ii[r, wi, 0], jj[r, 0, wj], h[r, wi, wj]))
    sub = np.concatenate([f[0] for f in found])
    if len(sub) == 0:
        return [], math.inf
    ci, cj, hh = (np.concatenate([f[k] for f in found]) for k in (1, 2, 3))
    lo = np.stack([ci * cell, cj * cell, np.zeros(len(sub))], axis=1)
    hi = np.stack([(ci + 1) * cell, (cj + 1) * cell, hh], axis=1)
    dist = np.concatenate([_segment_box_distance(A[sub[k:k + MAX_PAIRS]], B[sub[k:k + MAX_PAIRS]],
                                                 lo[k:k + MAX_PAIRS], hi[k:k + MAX_PAIRS])
                           for k in range(0, len(sub), MAX_PAIRS)])
    bad = dist < c - TOL_M
    out: list[Violation] = []
    if np.any(bad):
        keys: dict[tuple[int, int], int] = {}
        for m in np.nonzero(bad)[0]:
            key = (int(own[sub[m]]), int(seg[sub[m]]))
            if key not in keys or dist[m] < dist[keys[key]]:
                keys[key] = int(m)
        for (did, s), m in sorted(keys.items()):
            out.append(Violation(did, s, "clearance", float(c - dist[m]),
                                 f"segment {s} passes {dist[m]:.3f} m from building cell ({ci[m]}, {cj[m]}) "
                                 f"of height {hh[m]:.1f} m, less than clearance_m {c}"))
    return out, float(dist.min())


# --- clearance against building footprints (map data) --------------------------------------------------------

_GOLDEN_STEPS = 72  # golden-section steps: the parameter interval shrinks to 0.618^72 ~ 1e-15 of the segment
_FOOT_ROWS = 200_000  # (segment, triangle) rows evaluated at once (~40 MB of temporaries)


def _triangles(poly: Polygon) -> np.ndarray:
    """T x 3 x 2 corners of a constrained Delaunay triangulation of the polygon (holes left out)."""
    tris = shapely.get_parts(shapely.constrained_delaunay_triangles(poly))
    return np.asarray([np.asarray(t.exterior.coords)[:3] for t in tris], float).reshape(-1, 3, 2)


def _point_segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    v, u = b - a, p - a
    vv = (v * v).sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(vv > 0, (u * v).sum(axis=1) / vv, 0.0)
    t = np.clip(t, 0.0, 1.0)
    return np.hypot(u[:, 0] - t * v[:, 0], u[:, 1] - t * v[:, 1])


def _prism_distance2(p: np.ndarray, tri: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Squared 3-D distance from points p (R x 3) to the prisms tri (R x 3 x 2) x [lo, hi]."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    q = p[:, :2]

    def cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
        return u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]

    d1, d2, d3 = cross(b - a, q - a), cross(c - b, q - b), cross(a - c, q - c)
    inside = ((d1 >= 0) & (d2 >= 0) & (d3 >= 0)) | ((d1 <= 0) & (d2 <= 0) & (d3 <= 0))
    dxy = np.minimum(np.minimum(_point_segment_distance(q, a, b), _point_segment_distance(q, b, c)),
                     _point_segment_distance(q, c, a))
    dxy = np.where(inside, 0.0, dxy)
    gz = np.maximum(np.maximum(lo - p[:, 2], p[:, 2] - hi), 0.0)
    return dxy * dxy + gz * gz


def _segment_prism_distance(a: np.ndarray, b: np.ndarray, tri: np.ndarray, lo: np.ndarray,
                            hi: np.ndarray) -> np.ndarray:
    """Minimum distance from segments a->b to triangle prisms, row-wise: golden-section search of a convex
    function of the segment parameter (the distance to a convex set is convex along a line), ends included."""
    d = b - a

    def f(t: np.ndarray) -> np.ndarray:
        return _prism_distance2(a + t[:, None] * d, tri, lo, hi)

    g = (math.sqrt(5.0) - 1.0) / 2.0
    t0, t1 = np.zeros(len(a)), np.ones(len(a))
    best = np.minimum(f(t0), f(t1))
    x1, x2 = t1 - g * (t1 - t0), t0 + g * (t1 - t0)
    f1, f2 = f(x1), f(x2)
    for _ in range(_GOLDEN_STEPS):
        left = f1 < f2  # the minimum is in [t0, x2]: x1 becomes the new x2; else in [x1, t1]: x2 the new x1
        t1 = np.where(left, x2, t1)
        t0 = np.where(left, t0, x1)
        x1, x2 = np.where(left, t1 - g * (t1 - t0), x2), np.where(left, x1, t0 + g * (t1 - t0))
        fv = f(np.where(left, x1, x2))
        f1, f2 = np.where(left, fv, f2), np.where(left, f1, fv)
        best = np.minimum(best, fv)
    return np.sqrt(best)


def _check_footprints(plan: Plan) -> tuple[list[Violation], float]:
    c = plan.limits.clearance_m
    if not plan.footprints or c <= 0:
        return [], math.inf
    polys = [f.polygon() for f in plan.footprints]
    tree = shapely.STRtree(polys)
    a_l, b_l, own_l, seg_l = [], [], [], []
    for d in plan.drones:
        w = np.asarray(d.waypoints_m, float)
        a_l.append(w[:-1])
        b_l.append(w[1:])
        own_l.append(np.full(len(w) - 1, d.id))
        seg_l.append(np.arange(len(w) - 1))
    A, B, own, seg = (np.concatenate(v) for v in (a_l, b_l, own_l, seg_l))
    flat = np.hypot(*(B[:, :2] - A[:, :2]).T) <= 1e-9
    geoms = np.where(flat, shapely.points(A[:, :2]), shapely.linestrings(np.stack([A[:, :2], B[:, :2]], axis=1)))
    si, fi = tree.query(geoms, predicate="dwithin", distance=c)
    lo_z = np.array([f.min_height_m for f in plan.footprints])
    hi_z = np.array([f.height_m for f in plan.footprints])
    zmin, zmax = np.minimum(A[si, 2], B[si, 2]), np.maximum(A[si, 2], B[si, 2])
    gap = np.maximum(np.maximum(lo_z[fi] - zmax, zmin - hi_z[fi]), 0.0)
    keep = gap < c
    si, fi = si[keep], fi[keep]
    if len(si) == 0:
        return [], math.inf
    tris = {int(k): _triangles(polys[int(k)]) for k in np.unique(fi)}
    counts = np.array([len(tris[int(k)]) for k in fi])
    pair = np.repeat(np.arange(len(si)), counts)
    tri = np.concatenate([tris[int(k)] for k in fi])
    dist_rows = np.concatenate([
        _segment_prism_distance(A[si[pair[k:k + _FOOT_ROWS]]], B[si[pair[k:k + _FOOT_ROWS]]], tri[k:k + _FOOT_ROWS],
                                lo_z[fi[pair[k:k + _FOOT_ROWS]]], hi_z[fi[pair[k:k + _FOOT_ROWS]]])
        for k in range(0, len(pair), _FOOT_ROWS)])
    dist = np.full(len(si), math.inf)
    np.minimum.at(dist, pair, dist_rows)
    out: list[Violation] = []
    worst: dict[tuple[int, int], int] = {}
    for m in np.nonzero(dist < c - TOL_M)[0]:
        key = (int(own[si[m]]), int(seg[si[m]]))
        if key not in worst or dist[m] < dist[worst[key]]:
            worst[key] = int(m)
    for (did, s), m in sorted(worst.items()):
        f = plan.footprints[int(fi[m])]
        out.append(Violation(did, s, "clearance", float(c - dist[m]),
                             f"segment {s} passes {dist[m]:.3f} m from building {f.source or int(fi[m])} "
                             f"(footprint, {f.min_height_m:g}-{f.height_m:g} m), less than clearance_m {c}"))
    return out, float(dist.min())


# --- separation: synchronized linear motion --------------------------------------------------------------

def _positions(times: np.ndarray, w: np.ndarray, at: np.ndarray) -> np.ndarray:
    return np.stack([np.interp(at, times, w[:, k]) for k in range(3)], axis=1)


def _check_separation(plan: Plan) -> tuple[list[Violation], float]:
    sep = plan.limits.separation_m
    drones = plan.drones
    data = [(d.id, np.asarray(d.times_s, float), np.asarray(d.waypoints_m, float)) for d in drones]
    out: list[Violation] = []
    best = math.inf
    for x in range(len(data)):
        ida, ta, wa = data[x]
        for y in range(x + 1, len(data)):
            idb, tb, wb = data[y]
            t = np.unique(np.concatenate([ta, tb]))
            r = _positions(ta, wa, t) - _positions(tb, wb, t)
            if len(t) == 1:
                dmin, tau = np.linalg.norm(r, axis=1), np.zeros(1)
                tmin = t
            else:
                r0, dr = r[:-1], np.diff(r, axis=0)
                den = (dr * dr).sum(axis=1)
                with np.errstate(divide="ignore", invalid="ignore"):
                    tau = np.where(den > 0, -(r0 * dr).sum(axis=1) / den, 0.0)
                tau = np.clip(tau, 0.0, 1.0)
                dmin = np.linalg.norm(r0 + tau[:, None] * dr, axis=1)
                tmin = t[:-1] + tau * np.diff(t)
            best = min(best, float(dmin.min()))
            bad = dmin < sep - TOL_M
            if not np.any(bad):
                continue
            # one violation per contiguous run of too-close intervals, at its worst moment
            idx = np.nonzero(bad)[0]
            runs = np.split(idx, np.nonzero(np.diff(idx) > 1)[0] + 1)
            for run in runs:
                m = run[int(np.argmin(dmin[run]))]
                tw = float(tmin[m])
                s = int(np.clip(np.searchsorted(ta, tw, side="right") - 1, 0, len(ta) - 2))
                out.append(Violation(ida, s, "separation", float(sep - dmin[m]),
                                     f"drones {ida} and {idb} are {dmin[m]:.3f} m apart at t = {tw:.2f} s, "
                                     f"less than separation_m {sep}"))
    return out, best


# --- no-fly zones ------------------------------------------------------------------------------------------

def _check_no_fly(plan: Plan) -> list[Violation]:
    if not plan.no_fly_zones:
        return []
    zones = [Polygon(z) for z in plan.no_fly_zones]  # simple polygons: every reader refuses the others
    out: list[Violation] = []
    bad = [k for k, z in enumerate(zones) if not z.is_valid or z.area <= 0]
    if bad:  # a plan built in code, not read: no verdict on a zone whose inside is not defined
        return [Violation(d.id, -1, "no_fly", math.inf, f"no-fly zone {k} is not a simple polygon with area")
                for d in plan.drones for k in bad]
    for d in plan.drones:
        w = np.asarray(d.waypoints_m, float)[:, :2]
        a, b = w[:-1], w[1:]
        degenerate = np.hypot(*(b - a).T) <= 1e-9
        geoms = np.where(degenerate, shapely.points(a),
                         shapely.linestrings(np.stack([a, b], axis=1)))  # vertical segments are points
        for k, zone in enumerate(zones):
            shapely.prepare(zone)
            hit = shapely.intersects(geoms, zone)
            for s in np.nonzero(hit)[0]:
                g = geoms[s]
                inside = shapely.intersection(g, zone)
                amount = float(inside.length) if inside.length > 0 else float(zone.boundary.distance(g))
                detail = (f"segment {s} touches the border of no-fly zone {k}" if shapely.touches(g, zone)
                          else f"segment {s} enters no-fly zone {k} ({amount:.3f} m inside)")
                out.append(Violation(d.id, int(s), "no_fly", amount, detail))
    return out
