"""The SCP subproblem over all drones' waypoints: convex INNER approximations, so every accepted step is safe.

Per waypoint everything becomes bounds: the trust box, the altitude band, the deviation box (a box inside the
deviation disc that holds the current point), and for each adjacent segment a building-free corridor box that
holds the current segment (both end points inside it => the whole segment inside it => clear). Rows: speed (a box
in the segment's own frame inscribed in the speed ball) and, per close pair of drones and overlapping time
interval, a separating plane along the current closest-approach direction applied at both interval ends (so the
relative motion, linear in between, stays on the far side), with an L1-penalised slack for recovery. Only pairs
and segments that can become active inside the trust region enter (filtering).

Objective: the paper's length and smoothness terms, each norm replaced by its tight quadratic majoriser
||v|| <= (||v||^2 + a^2) / 2a at the current point, plus a quadratic tracking term to the presets (keeps the
screened area: the length term alone pulls neighbouring lanes together).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from gcs_planner.planning.qp import QPProblem
from gcs_planner.planning.qp import solve as qp_solve
from gcs_planner.planning.timed import interval_distances
from gcs_planner.planning.trsco.airspace import Airspace
from gcs_planner.planning.verify import MIN_LEG_M, MIN_SPEED_MPS

CORRIDOR_MARGIN_M = 0.05
MIN_SPEED_FACTOR = 1.05  # legs are kept this much above the verifier's slowest leg speed
SEP_MARGIN_M = 0.05
_SQRT3 = math.sqrt(3.0)
# a step only has to be good enough for the true-merit test: PIQP to 1e-5 with one scaling pass takes ~0.8 of
# the time of 1e-6 with 3 passes on these problems (5.9 vs 7.7 ms at 10 drones, the same merit to 4 digits);
# speed rows keep SPEED_ROW_MARGIN below the true limit, so that the solver's residual does not show up as a true
# violation (measured: the closest leg stayed 2.4 mm under the limit over 40 steps; not guaranteed on very short
# legs, where the self-check holds the true constraints to 1e-6 and falls back to the construction)
_PIQP_STEP: dict[str, float] = {"eps": 1e-5, "preconditioner_iter": 1}
SPEED_ROW_MARGIN = 1e-4  # relative


@dataclass(frozen=True)
class Weights:
    length: float = 1.0
    smooth: float = 1.0
    track: float = 2.0
    penalty: float = 100.0


@dataclass(frozen=True, eq=False)
class Fleet:
    """Fixed data of the problem: per drone its times, presets, pins; offsets into the stacked variable.

    Also the stacked forms the assembly uses every iteration: first/second difference operators on the
    3n-vector (within drones only), the segment end indices, presets and pins over all waypoints.
    """

    times: tuple[np.ndarray, ...]
    presets: tuple[np.ndarray, ...]  # n_k x 2, NaN where no preset
    fixed: tuple[np.ndarray, ...]  # bool n_k
    offsets: tuple[int, ...]
    sizes: tuple[int, ...]
    air: Airspace
    speed_mps: float
    separation_m: float
    deviation_m: float
    weights: Weights
    seg_a: np.ndarray  # global waypoint index of each segment's start
    acc_a: np.ndarray  # and of each run of three consecutive waypoints (the second differences)
    seg_dt: np.ndarray
    all_presets: np.ndarray
    all_fixed: np.ndarray
    p_pattern: sp.csc_matrix | None = field(default=None, repr=False, compare=False)  # see `_objective_pattern`
    p_mask: np.ndarray | None = field(default=None, repr=False, compare=False)
    p_track: np.ndarray | None = field(default=None, repr=False, compare=False)
    pair_cache: dict[bytes, tuple[float, list[tuple[int, int, np.ndarray, np.ndarray]]]] = field(
        default_factory=dict, repr=False, compare=False)
    time_origin: float = 0.0  # drone d's times, less time_origin, plus d * time_span: one sorted array
    time_span: float = 0.0
    time_keys: np.ndarray | None = field(default=None, repr=False, compare=False)
    all_times: np.ndarray | None = field(default=None, repr=False, compare=False)  # every drone's times, stacked
    climb_mps: float = math.inf  # vertical rates on a leg (see `build.timed`); the pinned pad columns exempt
    descent_mps: float = math.inf

    def split(self, x: np.ndarray) -> list[np.ndarray]:
        return [x[o:o + 3 * n].reshape(n, 3) for o, n in zip(self.offsets, self.sizes, strict=True)]

    @functools.cached_property
    def d1(self) -> sp.csr_matrix:
        """First differences within each drone, per coordinate: (segments * 3) x 3n, = kron(block_diag(diff_k),
        eye(3)). The assembly takes the differences from the waypoints directly; this is the operator form."""
        return _stencil(self.seg_a, (-1.0, 1.0), 3 * int(sum(self.sizes)))

    @functools.cached_property
    def d2(self) -> sp.csr_matrix:
        """Second differences within each drone, per coordinate (see `d1`)."""
        return _stencil(self.acc_a, (1.0, -2.0, 1.0), 3 * int(sum(self.sizes)))


def make_fleet(times: list[np.ndarray], presets: list[np.ndarray], fixed: list[np.ndarray], air: Airspace,
               speed_mps: float, separation_m: float, deviation_m: float, weights: Weights = Weights(),
               climb_mps: float = math.inf, descent_mps: float = math.inf) -> Fleet:
    sizes = tuple(len(t) for t in times)
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(int)
    offsets = tuple(int(3 * v) for v in starts)
    total = int(sum(sizes))
    seg_a, seg_dt, acc_a = [], [], []
    for st, n, t in zip(starts, sizes, times, strict=True):
        seg_a.append(st + np.arange(n - 1))
        acc_a.append(st + np.arange(max(n - 2, 0)))
        seg_dt.append(np.diff(t))
    if not total:
        return None  # type: ignore[return-value]
    all_presets = np.vstack(presets)
    pattern, mask, track = _objective_pattern(sizes, all_presets, weights)
    origin = float(min(float(t[0]) for t in times))
    span = float(max(float(t[-1]) for t in times)) - origin + 1.0
    keys = np.concatenate([(t - origin) + k * span for k, t in enumerate(times)])
    return Fleet(tuple(times), tuple(presets), tuple(fixed), offsets, sizes, air, speed_mps, separation_m,
                 deviation_m, weights, np.concatenate(seg_a).astype(np.int64),
                 np.concatenate(acc_a).astype(np.int64), np.concatenate(seg_dt), all_presets, np.concatenate(fixed),
                 pattern, mask, track, time_origin=origin, time_span=span,
                 time_keys=keys, all_times=np.concatenate(times), climb_mps=climb_mps, descent_mps=descent_mps)


def _stencil(first: np.ndarray, coefs: tuple[float, ...], n: int) -> sp.csr_matrix:
    """Rows 3g + c (c = x, y, z) holding coefs[k] at column 3 (first[g] + k) + c: a difference operator on x."""
    rows = (3 * np.arange(len(first))[:, None] + np.arange(3)[None, :]).ravel()  # g-major, then c
    base = (3 * first[:, None] + np.arange(3)[None, :]).ravel()
    r = np.repeat(rows, len(coefs))
    c = (base[:, None] + 3 * np.arange(len(coefs))[None, :]).ravel()
    v = np.tile(np.asarray(coefs, float), len(rows))
    return sp.csr_matrix((v, (r, c)), shape=(len(rows), n))


def _objective_pattern(sizes: tuple[int, ...], presets: np.ndarray,
                       weights: Weights) -> tuple[sp.csc_matrix, np.ndarray, np.ndarray]:
    """The fixed pattern of the objective's P = D1' W1 D1 + D2' W2 D2 + T, where the differences couple a
    coordinate of waypoint g with the same coordinate of g - 2 .. g + 2 of the same drone.

    Returns the CSC pattern (column 3 g + c holds rows 3 (g + k) + c, k = -2 .. 2 where in the same drone),
    the mask of those (g, c, k) slots, and the tracking diagonal per (g, c): `_objective_data` fills the
    slots from the row weights in a few array operations, every iteration.
    """
    total = int(sum(sizes))
    drone = np.repeat(np.arange(len(sizes)), sizes)
    near = np.arange(total)[:, None] + np.arange(-2, 3)[None, :]
    same = (near >= 0) & (near < total)
    same[same] = (drone[near[same]] == np.broadcast_to(drone[:, None], near.shape)[same])
    mask = np.broadcast_to(same[:, None, :], (total, 3, 5))
    rows = (3 * near[:, None, :] + np.arange(3)[None, :, None])[mask]
    indptr = np.zeros(3 * total + 1, np.int64)
    np.cumsum(mask.sum(axis=2).ravel(), out=indptr[1:])
    pattern = sp.csc_matrix((np.ones(rows.size), rows, indptr), shape=(3 * total, 3 * total))
    pattern.has_sorted_indices = True
    track = np.zeros((total, 3))
    track[~np.isnan(presets[:, 0]), :2] = 2.0 * weights.track
    return pattern, mask, track


def _objective_data(fleet: Fleet, seg_w: np.ndarray, acc_w: np.ndarray) -> np.ndarray:
    """P's values on the fixed pattern: D1' diag(seg_w) D1 + D2' diag(acc_w) D2 + tracking (weights per
    segment / per second difference, shared by its three coordinates), as waypoint-level bands."""
    total = len(fleet.all_fixed)
    w = np.zeros(total + 2)  # w[g + 2]: the segment from g to g + 1; u: the difference over g, g + 1, g + 2
    u = np.zeros(total + 2)
    w[fleet.seg_a + 2] = seg_w
    u[fleet.acc_a + 2] = acc_w
    w0, w_1 = w[2:], w[1:-1]
    u0, u_1, u_2 = u[2:], u[1:-1], u[:-2]
    band = np.empty((total, 5))
    band[:, 2] = w0 + w_1 + u0 + 4.0 * u_1 + u_2  # (g, g)
    band[:, 3] = -w0 - 2.0 * (u0 + u_1)  # (g, g + 1)
    band[:, 4] = u0  # (g, g + 2)
    band[1:, 1] = band[:-1, 3]  # (g, g - 1): symmetric
    band[2:, 0] = band[:-2, 4]
    full = np.repeat(band[:, None, :], 3, axis=1)
    full[:, :, 2] += fleet.p_track
    return full[fleet.p_mask]


# --- true objective and violations --------------------------------------------------------------------

def objective(fleet: Fleet, x: np.ndarray) -> float:
    """Paper-style length + smoothness (norms, not squares) + tracking, over all drones (all at once)."""
    w = fleet.weights
    pts = x.reshape(-1, 3)
    d1 = pts[fleet.seg_a + 1] - pts[fleet.seg_a]
    second = np.searchsorted(fleet.seg_a, fleet.acc_a)  # the segment starting a second difference's triple
    pre = fleet.all_presets
    m = ~np.isnan(pre[:, 0])
    return (w.length * float(np.linalg.norm(d1, axis=1).sum())
            + w.smooth * float(np.linalg.norm(d1[second + 1] - d1[second], axis=1).sum())
            + w.track * float(((pts[m, :2] - pre[m]) ** 2).sum()))


def close_pairs(fleet: Fleet, x: np.ndarray, reach_m: float) -> list[tuple[int, int, np.ndarray, np.ndarray]]:
    """Drone pairs whose bounding boxes come within reach_m, with their merged times and interval distances.

    The merit, the history and the next subproblem all ask about the same iterate: the last few answers are
    kept (an answer for a larger reach serves a smaller one: callers filter by the interval distances).
    """
    cache = fleet.pair_cache
    key = x.tobytes()
    hit = cache.get(key)
    if hit is not None and hit[0] >= reach_m:
        return hit[1]
    reach = max(reach_m, fleet.separation_m + 2.0 * _SQRT3 * 3.0 + SEP_MARGIN_M)
    out = _close_pairs(fleet, x, reach)
    if len(cache) > 16:
        cache.clear()
    cache[key] = (reach, out)
    return out


def _close_pairs(fleet: Fleet, x: np.ndarray, reach_m: float) -> list[tuple[int, int, np.ndarray, np.ndarray]]:
    pts = fleet.split(x)
    lo = np.array([p.min(axis=0) for p in pts])
    hi = np.array([p.max(axis=0) for p in pts])
    out = []
    for a in range(len(pts)):
        apart = np.any((lo[a + 1:] > hi[a] + reach_m) | (lo[a] > hi[a + 1:] + reach_m), axis=1)
        for b in np.flatnonzero(~apart) + a + 1:
            t, dist = interval_distances(fleet.times[a], pts[a], fleet.times[b], pts[b])
            out.append((a, int(b), t, dist))
    return out


def violation(fleet: Fleet, x: np.ndarray) -> float:
    """Sum of true violations (m) that corridors do not already exclude: separation, speed, slow legs, deviation."""
    v = 0.0
    for _, _, _, dist in close_pairs(fleet, x, fleet.separation_m):
        v += float(np.maximum(fleet.separation_m - dist, 0.0).sum())
    air = fleet.air
    pts = x.reshape(-1, 3)  # every drone at once: its segments, presets and inner points
    sa = fleet.seg_a
    d = pts[sa + 1] - pts[sa]
    length = np.linalg.norm(d, axis=1)
    dt = fleet.seg_dt
    v += float(np.maximum(length - fleet.speed_mps * dt, 0.0).sum())
    # too slow: a leg of at least MIN_LEG_M below MIN_SPEED_MPS (legs between two pinned points are the
    # constructed pad climb / descent and hover, as built)
    legs = ~(fleet.all_fixed[sa] & fleet.all_fixed[sa + 1])
    slow = (length >= MIN_LEG_M) & legs
    v += float(np.maximum(MIN_SPEED_MPS * dt[slow] - length[slow], 0.0).sum())
    rise = d[legs, 2]
    legs_dt = dt[legs]
    v += float(np.maximum(rise - fleet.climb_mps * legs_dt, 0.0).sum()
               + np.maximum(-rise - fleet.descent_mps * legs_dt, 0.0).sum())
    pre = fleet.all_presets
    m = ~np.isnan(pre[:, 0])
    dev = np.linalg.norm(pts[m, :2] - pre[m], axis=1)
    v += float(np.maximum(dev - fleet.deviation_m, 0.0).sum())
    inner = np.ones(len(pts), bool)  # not a drone's first or last point (the pad)
    starts = np.asarray(fleet.offsets) // 3
    inner[starts] = False
    inner[starts + np.asarray(fleet.sizes) - 1] = False
    z = pts[inner, 2]
    v += float(np.maximum(air.altitude_min_m - z, 0.0).sum() + np.maximum(z - air.altitude_max_m, 0.0).sum())
    return v


def merit(fleet: Fleet, x: np.ndarray) -> float:
    return objective(fleet, x) + fleet.weights.penalty * violation(fleet, x)


# --- the subproblem -----------------------------------------------------------------------------------

def _diff_matrix(n: int, order: int) -> sp.csr_matrix:
    d = sp.eye(n, format="csr")
    for _ in range(order):
        d = (d[1:] - d[:-1]).tocsr()
    return d


def _corridor(air: Airspace, a: np.ndarray, b: np.ndarray, r: float) -> tuple[np.ndarray, np.ndarray] | None:
    """A building-free box holding the segment a-b, grown by up to r horizontally; None if even r = 0 fails."""
    zmin = min(a[2], b[2])
    lo_xy = np.minimum(a[:2], b[:2])
    hi_xy = np.maximum(a[:2], b[:2])
    for grow in (r, 0.5 * r, 0.0):
        lo, hi = lo_xy - grow, hi_xy + grow
        floor = air.box_floor(lo[0], lo[1], hi[0], hi[1]) + CORRIDOR_MARGIN_M
        if floor <= zmin:
            return np.array([lo[0], lo[1], floor]), np.array([hi[0], hi[1], np.inf])
    return None


def _frames(v: np.ndarray) -> np.ndarray:
    """Per row of v (m x 3) an orthonormal frame: [m, 3 rows e1 (along v), e2, e3, 3]."""
    n = np.linalg.norm(v, axis=1, keepdims=True)
    e1 = np.where(n > 1e-9, v / np.maximum(n, 1e-12), np.array([1.0, 0.0, 0.0]))
    helper = np.where(np.abs(e1[:, 2:3]) < 0.9, np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0]))
    e2 = np.cross(e1, helper)
    e2 /= np.linalg.norm(e2, axis=1, keepdims=True)
    return np.stack([e1, e2, np.cross(e1, e2)], axis=1)


@dataclass(frozen=True, eq=False)
class Subproblem:
    qp: QPProblem
    n_x: int  # trajectory variables; the rest are separation slacks
    model_at_current: float
    constant: float
    rows_separation: int
    rows_speed: int


def _bounds(fleet: Fleet, pts: np.ndarray, r: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-waypoint box: trust box, band, deviation box and the corridor boxes of both adjacent segments."""
    band_lo = fleet.air.altitude_min_m + CORRIDOR_MARGIN_M
    band_hi = fleet.air.altitude_max_m - CORRIDOR_MARGIN_M
    lo = pts - r
    hi = pts + r
    lo[:, 2] = np.maximum(lo[:, 2], np.minimum(band_lo, pts[:, 2]))
    hi[:, 2] = np.minimum(hi[:, 2], np.maximum(band_hi, pts[:, 2]))
    pre = fleet.all_presets
    m = ~np.isnan(pre[:, 0])
    if m.any():
        dev = 0.999 * fleet.deviation_m
        half = dev / math.sqrt(2.0)
        off = np.abs(pts[m, :2] - pre[m])
        bx = np.where(off[:, 0] > half, off[:, 0], np.where(off[:, 1] > half,
                      np.sqrt(np.maximum(dev * dev - off[:, 1] ** 2, 0.0)), half))
        by = np.where(off[:, 0] > half, np.sqrt(np.maximum(dev * dev - off[:, 0] ** 2, 0.0)),
                      np.where(off[:, 1] > half, off[:, 1], half))
        lo[m, 0] = np.maximum(lo[m, 0], pre[m, 0] - bx)
        hi[m, 0] = np.minimum(hi[m, 0], pre[m, 0] + bx)
        lo[m, 1] = np.maximum(lo[m, 1], pre[m, 1] - by)
        hi[m, 1] = np.minimum(hi[m, 1], pre[m, 1] + by)
    pin = fleet.all_fixed.copy()
    a_idx = fleet.seg_a
    live = a_idx[~(pin[a_idx] & pin[a_idx + 1])]
    air = fleet.air
    # corridor per live segment: its bounding box grown by r, r/2 or 0, the first whose floor is below the
    # segment's lowest end (all segments at once through the sparse max table)
    pa, pb = pts[live], pts[live + 1]
    zmin = np.minimum(pa[:, 2], pb[:, 2])
    lo_xy, hi_xy = np.minimum(pa[:, :2], pb[:, :2]), np.maximum(pa[:, :2], pb[:, :2])
    box_lo = np.full((len(live), 3), np.nan)
    box_hi = np.full((len(live), 3), np.nan)
    todo = np.ones(len(live), bool)
    for grow in (r, 0.5 * r, 0.0):
        if not todo.any():
            break
        f = air.box_floors(lo_xy[todo] - grow, hi_xy[todo] + grow) + CORRIDOR_MARGIN_M
        hit = f <= zmin[todo]
        rows = np.flatnonzero(todo)[hit]
        box_lo[rows, :2] = lo_xy[rows] - grow
        box_hi[rows, :2] = hi_xy[rows] + grow
        box_lo[rows, 2] = f[hit]
        box_hi[rows, 2] = np.inf
        todo[rows] = False
    pin[live[todo]] = True
    pin[live[todo] + 1] = True
    done = ~todo
    for shift in (0, 1):
        np.maximum.at(lo, live[done] + shift, box_lo[done])
        np.minimum.at(hi, live[done] + shift, box_hi[done])
    lo[pin] = pts[pin]
    hi[pin] = pts[pin]
    return np.minimum(lo, pts), np.maximum(hi, pts)  # the current point is always feasible (guards round-off)


def _position_rows(fleet: Fleet, drones: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For drone drones[k] at time t[k]: global waypoint indices i, i+1 and weight alpha so that its position is
    (1-a) p_i + a p_i+1 (held at its first and last point). One search in the fleet's shifted time keys serves
    every drone."""
    keys = fleet.time_keys
    assert keys is not None
    first = np.asarray(fleet.offsets)[drones] // 3
    last = first + np.asarray(fleet.sizes)[drones] - 1
    query = (t - fleet.time_origin) + drones * fleet.time_span  # the keys' own arithmetic: a breakpoint hits its key
    i = np.clip(np.searchsorted(keys, query, side="right") - 1, first, last)
    j = np.minimum(i + 1, last)
    assert fleet.all_times is not None
    ti, tj = fleet.all_times[i], fleet.all_times[j]
    span = tj - ti
    alpha = np.where(span > 0, np.clip((t - ti) / np.where(span > 0, span, 1.0), 0.0, 1.0), 0.0)
    return i, j, alpha


def build_subproblem(fleet: Fleet, x: np.ndarray, r: float) -> Subproblem:
    """Assemble the sparse QP around the current stacked waypoints x with trust radius r (m)."""
    w = fleet.weights
    pts = x.reshape(-1, 3)
    n_x = x.size
    lo, hi = _bounds(fleet, pts, r)
    # objective: majorised length and smoothness (weights 1/a per row), exact tracking
    const = 0.0
    row_w = []
    for diff, weight in ((pts[fleet.seg_a + 1] - pts[fleet.seg_a], w.length),
                         (pts[fleet.acc_a] - 2.0 * pts[fleet.acc_a + 1] + pts[fleet.acc_a + 2], w.smooth)):
        a = np.maximum(np.linalg.norm(diff, axis=1), 1e-2)
        row_w.append(weight / a)  # D' diag(weight / a) D on the fixed pattern
        const += float(0.5 * weight * a.sum())
    p_data = _objective_data(fleet, *row_w)
    pre = fleet.all_presets
    m = ~np.isnan(pre[:, 0])
    qk = np.zeros((len(pts), 3))
    qk[m, :2] = -2.0 * w.track * pre[m]
    const += float(w.track * (pre[m] ** 2).sum())
    pat = fleet.p_pattern
    p_x = sp.csc_matrix((p_data, pat.indices, pat.indptr), shape=pat.shape)
    rows: list[np.ndarray] = []
    cols: list[np.ndarray] = []
    vals: list[np.ndarray] = []
    g_lo: list[np.ndarray] = []
    g_hi: list[np.ndarray] = []
    n_rows = 0
    # speed: a box in each segment's frame inscribed in the ball of radius v dt; only where it can bind
    a_idx = fleet.seg_a
    d0 = pts[a_idx + 1] - pts[a_idx]
    cur = np.linalg.norm(d0, axis=1)
    big_r = fleet.speed_mps * fleet.seg_dt * (1.0 - SPEED_ROW_MARGIN)
    free_seg = ~(fleet.all_fixed[a_idx] & fleet.all_fixed[a_idx + 1])
    need = free_seg & (cur + 2.0 * _SQRT3 * r > big_r)
    # the slowest a leg may be flown (vehicles fly a slower one at their floor and arrive early): e1 . d >= L on
    # the along row (an inner approximation of |d| >= L), wherever the current segment satisfies it and the trust
    # box could shrink it below (a shorter leg than MIN_LEG_M is a wait and may be as slow as it likes)
    slow_lo = MIN_SPEED_FACTOR * MIN_SPEED_MPS * fleet.seg_dt
    keep_fast = free_seg & (cur >= MIN_LEG_M) & (cur >= slow_lo) & (cur - 2.0 * _SQRT3 * r < slow_lo)
    # where the trust box alone bounds the sideways part (|lateral| <= 2 sqrt(3) r), one row along the segment
    # suffices: e1 . d <= sqrt(R^2 - 12 r^2) (it must still hold the current segment)
    along = np.sqrt(np.maximum(big_r * big_r - 12.0 * r * r, 0.0))
    one = (need & (along >= cur)) | (keep_fast & ~need)
    need &= ~one
    if one.any():
        sa, k = a_idx[one], int(one.sum())
        e1 = d0[one] / np.maximum(cur[one], 1e-12)[:, None]
        col_a = 3 * sa[:, None] + np.arange(3)[None, :]
        rows.append(np.repeat(n_rows + np.arange(k), 6))
        cols.append(np.concatenate([col_a, col_a + 3], axis=1).ravel())
        vals.append(np.concatenate([-e1, e1], axis=1).ravel())
        g_lo.append(np.where(keep_fast[one], slow_lo[one], -along[one]))
        g_hi.append(along[one])
        n_rows += k
    if need.any():
        sa, c0, br = a_idx[need], cur[need], big_r[need]
        a_half = np.maximum(c0, np.minimum(br, c0 + 0.5 * (br - c0)))
        b_half = np.sqrt(np.maximum(br * br - a_half * a_half, 0.0) / 2.0)
        fr = _frames(d0[need])  # m x 3 x 3
        k = len(sa)
        row_id = n_rows + np.arange(3 * k).reshape(k, 3)
        col_a = 3 * sa[:, None] + np.arange(3)[None, :]  # k x 3
        for e in range(3):
            rows.append(np.repeat(row_id[:, e], 6))
            cols.append(np.concatenate([col_a, col_a + 3], axis=1).ravel())
            vals.append(np.concatenate([-fr[:, e, :], fr[:, e, :]], axis=1).ravel())
        half = np.stack([a_half, b_half, b_half], axis=1)
        low = -half
        low[:, 0] = np.where(keep_fast[need], slow_lo[need], low[:, 0])  # the along row (e1) keeps it fast
        order = np.argsort(np.concatenate([row_id[:, e] for e in range(3)]))
        g_lo.append(low.T.ravel()[order])
        g_hi.append(half.T.ravel()[order])
        n_rows += 3 * k
    # vertical rates: z_b - z_a within [-descent dt, climb dt] where the trust box could reach either bound
    # (a bound the current segment already exceeds is widened to it: the current point stays feasible)
    up = fleet.climb_mps * fleet.seg_dt * (1.0 - SPEED_ROW_MARGIN)
    down = fleet.descent_mps * fleet.seg_dt * (1.0 - SPEED_ROW_MARGIN)
    rise = d0[:, 2]
    vert = free_seg & ((rise + 2.0 * r > up) | (-rise + 2.0 * r > down))
    if vert.any():
        sa, k = a_idx[vert], int(vert.sum())
        rows.append(np.repeat(n_rows + np.arange(k), 2))
        cols.append(np.stack([3 * sa + 2, 3 * sa + 5], axis=1).ravel())
        vals.append(np.tile([-1.0, 1.0], k))
        g_lo.append(np.minimum(-down[vert], rise[vert]))
        g_hi.append(np.maximum(up[vert], rise[vert]))
        n_rows += k
    speed_rows = n_rows
    # separation: per close pair and interval, one plane applied at both interval ends, one slack per interval
    reach = fleet.separation_m + 2.0 * _SQRT3 * r + SEP_MARGIN_M
    sep_req = fleet.separation_m + SEP_MARGIN_M
    # every close interval of every pair at once (rows and slacks in pair order, then interval order)
    da_l, db_l, t0_l, t1_l = [], [], [], []
    for da, db, t, dist in close_pairs(fleet, x, reach):
        if t.size < 2:
            continue
        js = np.flatnonzero(dist < reach)
        if js.size:
            da_l.append(np.full(js.size, da))
            db_l.append(np.full(js.size, db))
            t0_l.append(t[js])
            t1_l.append(t[js + 1])
    n_s = 0
    model_slack = 0.0
    if da_l:
        da_v, db_v = np.concatenate(da_l), np.concatenate(db_l)
        rel, parts = [], []
        for tt in (np.concatenate(t0_l), np.concatenate(t1_l)):
            ia, ja, al_a = _position_rows(fleet, da_v, tt)
            ib, jb, al_b = _position_rows(fleet, db_v, tt)
            rel.append((1 - al_a)[:, None] * pts[ia] + al_a[:, None] * pts[ja]
                       - (1 - al_b)[:, None] * pts[ib] - al_b[:, None] * pts[jb])
            parts.append(((ia, 1 - al_a), (ja, al_a), (ib, -(1 - al_b)), (jb, -al_b)))
        r0, r1 = rel
        dd = r1 - r0
        den = np.einsum("ij,ij->i", dd, dd)
        s_star = np.where(den > 1e-18, np.clip(-np.einsum("ij,ij->i", r0, dd) / np.maximum(den, 1e-18), 0, 1), 0.0)
        closest = r0 + s_star[:, None] * dd
        nrm = np.linalg.norm(closest, axis=1)
        ok = nrm > 1e-6
        k = int(ok.sum())
        if k:
            normal = closest[ok] / nrm[ok, None]
            # per pair: its k_p intervals' rows at the first interval ends, then at the second (as pair by pair)
            pair_of = (da_v * len(fleet.sizes) + db_v)[ok]
            new_pair = np.concatenate([[True], pair_of[1:] != pair_of[:-1]])
            start = np.maximum.accumulate(np.where(new_pair, np.arange(k), 0))
            count = np.diff(np.append(np.flatnonzero(new_pair), k))[np.cumsum(new_pair) - 1]
            q = np.arange(k)
            slack_cols = n_x + q
            for e, part in enumerate(parts):
                row_id = n_rows + start + q + e * count
                for idx, coef in part:
                    c = 3 * idx[ok][:, None] + np.arange(3)[None, :]
                    rows.append(np.repeat(row_id, 3))
                    cols.append(c.ravel())
                    vals.append((coef[ok][:, None] * normal).ravel())
                rows.append(row_id)
                cols.append(slack_cols)
                vals.append(np.ones(k))
            g_lo.append(np.full(2 * k, sep_req))
            g_hi.append(np.full(2 * k, np.inf))
            n_rows += 2 * k
            model_slack = w.penalty * float(np.maximum(sep_req - nrm[ok], 0.0).sum())
            n_s = k
    n_all = n_x + n_s
    # the slacks have no quadratic term: P gains n_s empty columns (and rows)
    p = sp.csc_matrix((p_x.data, p_x.indices, np.concatenate([p_x.indptr, np.full(n_s, p_x.indptr[-1])])),
                      shape=(n_all, n_all)) if n_s else p_x
    qv = np.concatenate([qk.ravel(), np.full(n_s, w.penalty)])
    lbv = np.concatenate([lo.ravel(), np.zeros(n_s)])
    ubv = np.concatenate([hi.ravel(), np.full(n_s, np.inf)])
    if n_rows:
        g = sp.csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n_rows, n_all))
        prob = QPProblem.build(p, qv, G=g, g_l=np.concatenate(g_lo), g_u=np.concatenate(g_hi), x_l=lbv, x_u=ubv,
                               symmetric=True)
    else:
        prob = QPProblem.build(p, qv, x_l=lbv, x_u=ubv, symmetric=True)
    x0 = np.concatenate([x, np.zeros(n_s)])
    model_cur = prob.objective(x0) + const + model_slack
    return Subproblem(prob, n_x, model_cur, const, n_rows - speed_rows, speed_rows)


def solve_step(fleet: Fleet, x: np.ndarray, r: float, solver: str = "piqp") -> tuple[np.ndarray, float]:
    """One subproblem solve: the new stacked waypoints (clipped into their bounds) and the predicted decrease."""
    sub = build_subproblem(fleet, x, r)
    reduced, free, z = sub.qp.without_fixed()
    sol = qp_solve(reduced, solver, **(_PIQP_STEP if solver == "piqp" else {}))
    z = z.copy()
    z[free] = sol.x
    z = np.clip(z, sub.qp.x_l, sub.qp.x_u)
    x_new = z[:sub.n_x]
    predicted = sub.model_at_current - (sub.qp.objective(z) + sub.constant)
    return x_new, float(predicted)
