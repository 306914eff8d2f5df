"""Screening allocation (the paper's undefined "waypoint allocation W_k"): who screens which street cells, and where.

Choices (documented in README "Allocation"):

* Screening area = the street cells (no building), each weighted 1, or by a synthetic pedestrian density when
  ``pedestrian_seed`` is given (a few seeded Gaussian hot spots on top of 1).
* Split: balanced recursive bisection. The cell set is cut across its longer bounding-box side at the weight
  quantile n1 / n (n1 = n // 2 drones on one side; a street cell in keep-out or a no-fly zone weighs
  KEEP_OUT_WEIGHT of its weight: the flyable work is balanced), recursively, so every street cell is assigned
  to exactly one drone, shares are compact blocks and their weights differ by rounding only (one cell per cut
  level at most).
  Keep-out walls: a cell is *free* if its centre is outside keep-out and no-fly zones (the top of the band). When
  the cut across the longer side leaves a wall inside a half (more than WALL_SHARE of the smaller half's free
  cells are not 8-connected to their half's largest free component), the cut across the shorter side, at the
  same quantile, is taken instead if it scores lower (cut-off free cells + difference in free cells per drone),
  so shares are cut along walls where a balanced cut can follow them. A share none of whose cells can be
  screened from a flyable spot (keep-out, no-fly zone) is merged with a neighbour and the pair is split again by
  screenable weight, so every share has something to screen.
  Pockets: a share's territory is its street cells and the building cells nearest them; its pieces are the
  8-connected parts of the territory whose cell centres are free (a low building is flown over). A piece other
  than the largest (a pocket) of at most WALL_SHARE of the share's cells, bordered by another share's piece,
  goes to the share bordering it most: that drone reaches it without flying round keep-out.
* Pads: shares are matched to the drones' pads by a minimum-total-cost assignment: distance pad -> share
  centroid, + 3 x the keep-out length on the straight line from the pad to the share's nearest free cell.
* Sweep layer: each drone gets a sweep altitude ``layer_z_m`` = altitude_min + 1 m + k (separation_m + 1 m), k in
  0..L-1 (L <= 3, as many as fit under altitude_max - 1 m); neighbouring shares get different layers (greedy
  colouring) so drones working side by side are vertically apart.
* Presets: a boustrophedon sweep over the share with lanes along its longer side, lane spacing = camera footprint
  width 2 * layer_z * tan(fov / 2), started where its pad legs cost least (of four starts). Candidate points
  every cell_m / 2 along the sweep get z = max(layer, clearance floor + 0.5 m) and are kept only if flyable
  (in band, in area, outside keep-out and no-fly zones). fleet.waypoints of them are picked evenly by arc
  length; a share with fewer flyable candidates gets fewer presets. When the lane centre lines miss every
  flyable spot, the share's flyable cell centres (boustrophedon order) are the candidates.
  Candidates off the share's largest piece (grown by one cell) are dropped when others remain: slivers between
  keep-out rings and walled-in pockets are reached only by flying out of the share and round, if at all.
* Preset order (the order the reference flight pad -> presets -> pad and the planner visit them): the picked
  presets fall into *runs*, stretches of consecutive flyable candidates of the sweep; between two runs the sweep
  crossed keep-out or a no-fly zone. If every jump between runs and both pad legs are clear straight lines (on a
  cell_m raster of the forbidden region), the sweep order stays. Otherwise the runs are chained again: a tour
  pad -> runs (each either way round) -> pad, where a clear jump costs its length and a blocked one the shortest
  way between its ends over clear jumps and along runs (or, without one, its length + 3 x its blocked length +
  2 lane spacings): the nearest-next chain from the pad, improved by 2-opt, replaces the sweep order if it costs
  less. So a share split by a wall is swept one side after the other, crossing the wall once or going round it
  where the runs lead round, instead of on every lane. Same presets, other order; deterministic.
"""

from __future__ import annotations

import functools
import itertools
import math
from dataclasses import dataclass, field, replace

import numpy as np
import shapely
from scipy import ndimage

from gcs_planner.errors import PlanningError
from gcs_planner.planning.trajectories import DroneTrajectory
from gcs_planner.world.world import World

Point2 = tuple[float, float]
Point3 = tuple[float, float, float]

PRESET_MARGIN_M = 0.5  # presets sit this far above the clearance floor
KEEP_OUT_WEIGHT = 0.2  # the split weighs a street cell in keep-out or a no-fly zone at this share of its weight:
# it cannot be flown over, only seen from beside it, so the drones' flyable work is what the split balances
WALL_SHARE = 0.1  # bisection: a cut cutting off more than this share of the smaller half's free cells from the
# halves' largest free components (a keep-out wall inside a half) is compared with the cut across the other side


@dataclass(frozen=True)
class DroneTask:
    """One drone's screening job: its pad, its street cells, and its ordered sweep presets (x, y, z metres)."""

    id: int
    pad_m: Point2
    share_cells: tuple[tuple[int, int], ...]
    presets_m: tuple[Point3, ...]
    layer_z_m: float = float("nan")
    lane_spacing_m: float = float("nan")


@dataclass(frozen=True)
class Allocation:
    """One task per drone (tasks[k].id == k) over `street_cells` street cells in total."""

    tasks: tuple[DroneTask, ...]
    street_cells: int
    # what making a task's presets again needs (`swap_shares`): the forbidden raster and each share's reach
    context: _Context | None = field(default=None, repr=False, compare=False)


@dataclass(frozen=True)
class _Context:
    blocked: _Blocked | None
    reach: tuple[tuple[np.ndarray, int, int] | None, ...]  # per drone, its share's (`_reach`)


def pedestrian_density(world: World, seed: int) -> np.ndarray:
    """Synthetic pedestrian weight per cell [i, j] (>= 1 on streets, 0 on buildings), deterministic in `seed`."""
    n = world.city.size_cells
    rng = np.random.default_rng(seed)
    ii, jj = np.meshgrid(np.arange(n) + 0.5, np.arange(n) + 0.5, indexing="ij")
    w = np.ones((n, n))
    for _ in range(max(1, n // 15)):
        ci, cj = rng.uniform(0, n, 2)
        sigma = rng.uniform(0.05, 0.15) * n
        w += rng.uniform(1.0, 4.0) * np.exp(-((ii - ci) ** 2 + (jj - cj) ** 2) / (2 * sigma * sigma))
    return np.where(world.street_mask, w, 0.0)


def _cut(cells: np.ndarray, weights: np.ndarray, n: int, n1: int, axis: int) -> tuple[np.ndarray, int]:
    """Row order of the cells along `axis` and the cut: the first `cut` rows carry ~n1 / n of the weight."""
    order = np.lexsort((cells[:, 1 - axis], cells[:, axis]))
    cum = np.cumsum(weights[order])
    cut = int(np.argmin(np.abs(cum - cum[-1] * n1 / n))) + 1
    cut = min(max(cut, n1), len(cells) - (n - n1))  # every drone gets at least one cell
    return order, cut


def _split_cells(free: np.ndarray, cells: np.ndarray) -> int:
    """Free (outside keep-out) cells of a cell set that are not in its largest 8-connected free component."""
    f = cells[free]
    if len(f) == 0:
        return 0
    lo = f.min(axis=0)
    grid = np.zeros(tuple(f.max(axis=0) - lo + 1), bool)
    grid[f[:, 0] - lo[0], f[:, 1] - lo[1]] = True
    lab, k = ndimage.label(grid, structure=np.ones((3, 3), bool))
    if k <= 1:
        return 0
    return int(len(f) - np.bincount(lab.ravel())[1:].max())


def _bisect(cells: np.ndarray, weights: np.ndarray, n: int, free: np.ndarray | None = None) -> list[np.ndarray]:
    """Split cell rows (i, j) into n groups of near-equal weight by recursive cuts across one side.

    Each cut is at the weight quantile n1 / n (n1 = n // 2 drones on the low side). Without `free` (per row:
    outside keep-out) it goes across the longer side. With it, when that cut leaves more than WALL_SHARE of the
    smaller half's free cells cut off from their half's largest free component (a keep-out wall inside a half),
    the cut across the shorter side is tried too, and the one with the lower score wins (the longer side on
    ties): cut-off free cells of both halves + the difference in free cells per drone between the halves.
    """
    if n == 1:
        return [cells]
    span = cells.max(axis=0) - cells.min(axis=0)
    long_axis = 0 if span[0] >= span[1] else 1
    options = [(long_axis, n // 2)]
    if free is not None and free.any() and not free.all():
        options += [(1 - long_axis, n // 2)]
    best = None
    for axis, n1 in options:
        order, cut = _cut(cells, weights, n, n1, axis)
        if len(options) == 1:
            best = (0.0, n1, order, cut)
            break
        fo = free[order]
        score = float(_split_cells(fo[:cut], cells[order[:cut]]) + _split_cells(fo[cut:], cells[order[cut:]]))
        if best is None and score <= WALL_SHARE * min(fo[:cut].sum(), fo[cut:].sum()):
            best = (score, n1, order, cut)  # the plain cut leaves no wall inside a half: keep it
            break
        score += abs(float(fo[:cut].sum()) / n1 - float(fo[cut:].sum()) / (n - n1))  # free cells per drone
        if best is None or score < best[0]:
            best = (score, n1, order, cut)
    assert best is not None
    _, n1, order, cut = best
    lo, hi = order[:cut], order[cut:]
    f_lo = None if free is None else free[lo]
    f_hi = None if free is None else free[hi]
    return _bisect(cells[lo], weights[lo], n1, f_lo) + _bisect(cells[hi], weights[hi], n - n1, f_hi)


_RING = np.ones((3, 3), bool)  # 8-connectivity


def _box(cells: np.ndarray, shape: tuple[int, ...], grow: int) -> tuple[slice, slice]:
    """The cells' bounding box in the grid, grown by `grow` cells (clipped)."""
    lo = np.maximum(cells.min(axis=0) - grow, 0)
    hi = np.minimum(cells.max(axis=0) + 1 + grow, shape)
    return slice(int(lo[0]), int(hi[0])), slice(int(lo[1]), int(hi[1]))


def _territory(owner: np.ndarray) -> np.ndarray:
    """The share grid with every building cell (-1) given to the share of its nearest street cell."""
    if not np.any(owner < 0):
        return owner
    _, (ni, nj) = ndimage.distance_transform_edt(owner < 0, return_indices=True)
    return owner[ni, nj]


def _pieces(passable: np.ndarray, territory: np.ndarray, k: int, box: tuple[slice, slice]) -> np.ndarray:
    """Labels (0 = none) of share k's 8-connected passable pieces of territory within `box`."""
    return ndimage.label(passable[box] & (territory[box] == k), structure=_RING)[0]


def _hand_over_pockets(groups: list[np.ndarray], passable: np.ndarray) -> list[np.ndarray]:
    """Give each share's pockets to the share they open onto.

    `passable`: per grid cell, its centre is outside keep-out and no-fly zones (a low building's cell is
    passable: it is flown over). A share's territory is its street cells and the building cells nearest them;
    its pieces are the 8-connected passable parts of it, and a pocket is a piece other than the largest. When
    another share's passable territory borders a pocket, the pocket's street cells go to the share bordering it
    most: its drone reaches them without crossing keep-out, where their own drone would fly round the keep-out
    to them and back. A pocket walled in by keep-out stays.
    """
    owner = np.full(passable.shape, -1)
    for k, g in enumerate(groups):
        owner[g[:, 0], g[:, 1]] = k
    territory = _territory(owner)
    moved = False
    for k, g in enumerate(groups):
        box = _box(g, passable.shape, 1)
        lab = _pieces(passable, territory, k, box)
        sizes = np.bincount(lab.ravel())[1:]
        if len(sizes) <= 1:
            continue
        t, o = territory[box], owner[box]  # views: the moves below change territory and owner
        open_ = passable[box] & (t != k)
        for c in np.argsort(-sizes, kind="stable")[1:] + 1:
            pocket = lab == c
            border = ndimage.binary_dilation(pocket, structure=_RING) & open_
            if border.any() and int((pocket & (o == k)).sum()) <= WALL_SHARE * len(g):
                m = np.bincount(t[border]).argmax()
                t[pocket] = m
                o[pocket & (o == k)] = m
                moved = True
    if not moved:
        return groups
    return [np.argwhere(owner == k) for k in range(len(groups))]


def _layers(world: World) -> list[float]:
    """Up to three sweep altitudes, separation_m + 1 m apart, from altitude_min + 1 m, all below altitude_max - 1 m."""
    lim = world.scenario.limits
    zs = [lim.altitude_min_m + 1.0 + k * (lim.separation_m + 1.0) for k in range(3)]
    zs = [z for z in zs if z <= lim.altitude_max_m - 1.0]
    return zs or [(lim.altitude_min_m + lim.altitude_max_m) / 2.0]


def _colour(owner: np.ndarray, n: int, colours: int) -> list[int]:
    """Greedy colouring of the share adjacency graph (8-neighbour cells of different owners).

    `owner`: the territory (`_territory`), so shares across a building touch.
    """
    adj: list[set[int]] = [set() for _ in range(n)]
    h, w = owner.shape
    padded = np.pad(owner, 1, constant_values=-1)
    for di, dj in ((1, 0), (0, 1), (1, 1), (1, -1)):
        a = owner
        b = padded[1 + di:1 + di + h, 1 + dj:1 + dj + w]
        m = (a >= 0) & (b >= 0) & (a != b)
        for pair in np.unique(a[m] * n + b[m]).tolist():  # each touching pair once
            p, q = divmod(pair, n)
            adj[p].add(q)
            adj[q].add(p)
    colour = [-1] * n
    used = [0] * colours
    for v in sorted(range(n), key=lambda v: -len(adj[v])):
        taken = {colour[u] for u in adj[v] if colour[u] >= 0}
        free = [c for c in range(colours) if c not in taken] or list(range(colours))
        c = min(free, key=lambda c: used[c])
        colour[v] = c
        used[c] += 1
    return colour


def _sweep_polyline(world: World, cells: np.ndarray, lane_m: float, pad: Point2 | None = None,
                    blocked: _Blocked | None = None) -> np.ndarray:
    """Boustrophedon polyline (x, y) over the share's cells, lanes along the longer side of its bounding box.

    With a pad, of the four ways to start it (first lane at either side, flown either way) the one whose pad
    legs (pad -> start, end -> pad) cost least: their length + 3 x the keep-out length on them.
    """
    c = world.city.cell_m
    centers = (cells + 0.5) * c
    lo, hi = centers.min(axis=0), centers.max(axis=0)
    along = 0 if (hi[0] - lo[0]) >= (hi[1] - lo[1]) else 1
    across = 1 - along
    width = hi[across] - lo[across] + c
    n_lanes = max(1, math.ceil(width / lane_m - 1e-9))
    start = lo[across] - c / 2
    lanes: list[tuple[float, float, float]] = []  # (across position, along from, along to)
    for k in range(n_lanes):
        band_lo = start + k * width / n_lanes
        band_hi = start + (k + 1) * width / n_lanes
        in_band = (centers[:, across] >= band_lo - 1e-9) & (centers[:, across] < band_hi + 1e-9)
        if np.any(in_band):
            lanes.append(((band_lo + band_hi) / 2, centers[in_band, along].min(), centers[in_band, along].max()))

    def poly(order: list[tuple[float, float, float]], forward: bool) -> np.ndarray:
        pts = np.empty((2 * len(order), 2))
        for k, (pos, a0, a1) in enumerate(order):
            ends = (a0, a1) if forward == (k % 2 == 0) else (a1, a0)
            pts[2 * k:2 * k + 2, along] = ends
            pts[2 * k:2 * k + 2, across] = pos
        return pts

    variants = [poly(lanes, True), poly(lanes, False), poly(lanes[::-1], True), poly(lanes[::-1], False)]
    if pad is None or not lanes:
        return variants[0]
    p = np.asarray(pad, float)
    a = np.array([p] * 4 + [v[-1] for v in variants])
    b = np.array([v[0] for v in variants] + [p] * 4)
    legs = np.linalg.norm(b - a, axis=1)
    if blocked is not None:
        legs = legs + 3.0 * _blocked_length(blocked, a, b)
    cost = legs[:4] + legs[4:]
    cost[0] -= 1e-9  # the plain start on ties
    return variants[int(np.argmin(cost))]


def _preset_z(world: World, pts: np.ndarray, layer_z: float) -> np.ndarray:
    """Preset altitude per (x, y) point: max(layer, clearance floor + margin)."""
    return np.maximum(float(layer_z), world.clearance_floor_m(pts[:, 0], pts[:, 1]) + PRESET_MARGIN_M)


def _flyable(world: World, pts: np.ndarray, layer_z: float) -> np.ndarray:
    """Whether a preset at `_preset_z` is flyable per point (band, area, keep-out, no-fly zones)."""
    lim = world.scenario.limits
    (ax0, ay0), (ax1, ay1) = world.area_m
    x, y, eps = pts[:, 0], pts[:, 1], 1e-9
    ok = (x >= ax0 - eps) & (x <= ax1 + eps) & (y >= ay0 - eps) & (y <= ay1 + eps)
    if ok.any():  # the exact floors of the candidates in the area (building boxes near the share: cheap)
        z = _preset_z(world, pts[ok], layer_z)
        ok[ok] = (z >= lim.altitude_min_m - eps) & (z <= lim.altitude_max_m + eps)
    if not world.forbidden.is_empty and ok.any():  # forbidden = keep-out | no-fly zones
        ok &= ~np.asarray(shapely.intersects_xy(world.forbidden, pts[:, 0], pts[:, 1]), bool)
    return ok


def _cell_order(world: World, cells: np.ndarray, lane_m: float) -> np.ndarray:
    """The share's cell centres (x, y) in boustrophedon order: by lane across the longer side, alternating."""
    c = world.city.cell_m
    centers = (cells + 0.5) * c
    lo, hi = centers.min(axis=0), centers.max(axis=0)
    along = 0 if (hi[0] - lo[0]) >= (hi[1] - lo[1]) else 1
    band = np.floor((centers[:, 1 - along] - lo[1 - along]) / max(lane_m, c)).astype(int)
    key = np.where(band % 2 == 0, centers[:, along], -centers[:, along])
    return centers[np.lexsort((key, band))]


def _screenable(world: World, cells: np.ndarray) -> np.ndarray:
    """Per street cell: is there a flyable preset altitude over its centre (the allocation's preset rule)?"""
    centers = (cells + 0.5) * world.city.cell_m
    return _flyable(world, centers, world.altitude_min_m)


def _give_flyable_screening(world: World, groups: list[np.ndarray], weights: np.ndarray,
                            cells: np.ndarray) -> list[np.ndarray]:
    """Re-split so that every share holds at least one screenable cell.

    A share none of whose cells can be screened from a flyable spot (it lies in keep-out or a no-fly zone) is
    merged with the neighbouring share holding the most screenable cells and the union is bisected again by
    screenable weight, so both halves get some. Every street cell stays in exactly one share. Shares that
    already have screenable cells are left as they are. Raises nothing: a share that cannot be repaired (no
    neighbour with two screenable cells) is left for `allocate` to refuse.
    """
    good = _screenable(world, cells)
    if good.all():
        return groups
    index = np.full(world.street_mask.shape, -1)
    index[cells[:, 0], cells[:, 1]] = np.arange(len(cells))
    groups = list(groups)
    for _ in range(2 * len(groups)):
        owner = np.full(world.street_mask.shape, -1)
        for k, g in enumerate(groups):
            owner[g[:, 0], g[:, 1]] = k
        counts = [int(good[index[g[:, 0], g[:, 1]]].sum()) for g in groups]
        bad = [k for k, cnt in enumerate(counts) if cnt == 0]
        if not bad:
            break
        k = bad[0]
        mask = np.zeros(owner.shape, bool)
        mask[groups[k][:, 0], groups[k][:, 1]] = True
        near = set(owner[ndimage.binary_dilation(mask, structure=np.ones((3, 3), bool), iterations=3)].tolist())
        near -= {-1, k}
        centre = groups[k].mean(axis=0)
        cand = [m for m in near if counts[m] >= 2]
        if cand:  # the touching share with the most screenable cells
            m = max(cand, key=lambda m: (counts[m], -float(np.linalg.norm(groups[m].mean(axis=0) - centre))))
        else:  # none touches: the nearest share that can spare a screenable cell
            far = [m for m in range(len(groups)) if counts[m] >= 2]
            if not far:
                break
            m = min(far, key=lambda m: float(np.linalg.norm(groups[m].mean(axis=0) - centre)))
        merged = np.vstack([groups[k], groups[m]])
        sel = index[merged[:, 0], merged[:, 1]]
        w = np.where(good[sel], weights[sel], 1e-6 * weights[sel])
        groups[k], groups[m] = _bisect(merged, w, 2)
    return groups


def _samples(poly: np.ndarray, step: float) -> np.ndarray:
    """The polyline's first point, then per leg n = ceil(length / step) evenly spaced points up to its end.

    All legs at once; the fractions are those of np.linspace(0, 1, n + 1)[1:] (i * (1 / n), the last exactly 1).
    """
    if len(poly) < 2:
        return poly[:1].copy()
    a, b = poly[:-1], poly[1:]
    n = np.maximum(1, np.ceil(np.linalg.norm(b - a, axis=1) / step).astype(np.int64))
    leg = np.repeat(np.arange(len(n)), n)
    first = np.concatenate([[0], np.cumsum(n)[:-1]])
    i = np.arange(int(n.sum())) - first[leg] + 1  # 1..n within each leg
    frac = i * (1.0 / n[leg])
    frac[i == n[leg]] = 1.0
    return np.vstack([poly[:1], a[leg] + frac[:, None] * (b[leg] - a[leg])])


@dataclass(frozen=True)
class _Blocked:
    """The forbidden region (keep-out | no-fly) rasterised at cell_m over the operating area (cell centre inside)."""

    mask: np.ndarray
    x0: float
    y0: float
    res: float


def _blocked_raster(world: World) -> _Blocked | None:
    if world.forbidden.is_empty:
        return None
    (x0, y0), (x1, y1) = world.area_m
    r = world.city.cell_m
    xs = x0 + r * (np.arange(max(1, math.ceil((x1 - x0) / r))) + 0.5)
    ys = y0 + r * (np.arange(max(1, math.ceil((y1 - y0) / r))) + 0.5)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    return _Blocked(np.asarray(shapely.intersects_xy(world.forbidden, gx, gy), bool), x0, y0, r)


def _raster_index(bl: _Blocked, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    i = np.minimum(np.maximum(((xy[..., 0] - bl.x0) / bl.res).astype(np.int64), 0), bl.mask.shape[0] - 1)
    j = np.minimum(np.maximum(((xy[..., 1] - bl.y0) / bl.res).astype(np.int64), 0), bl.mask.shape[1] - 1)
    return i, j


def _blocked_length(bl: _Blocked, a: np.ndarray, b: np.ndarray, samples: int = 32) -> np.ndarray:
    """Per straight leg a[k] -> b[k] (x, y): metres of it over forbidden raster cells (estimate, 0 = clear).

    The leg is sampled at `samples` interior points; those closer than one raster cell to either end are not
    counted (an end point is flyable, but its raster cell's centre may lie just inside the keep-out).
    """
    d = b - a
    length = np.hypot(d[:, 0], d[:, 1])
    t = (np.arange(samples) + 0.5) / samples
    i, j = _raster_index(bl, a[:, None, :] + t[None, :, None] * d[:, None, :])
    along = t[None, :] * length[:, None]
    inner = (along > bl.res) & (along < length[:, None] - bl.res)
    return (bl.mask[i, j] & inner).sum(axis=1) * length / samples


def _entry_penalty(bl: _Blocked, passable: np.ndarray, pads: np.ndarray, groups: list[np.ndarray],
                   cell_m: float) -> np.ndarray:
    """Per (pad, share): 3 x the keep-out length on the straight line from the pad to the share's nearest cell
    outside keep-out (0 when that line is clear or the share has no such cell). `passable`: as in `allocate`."""
    out = np.zeros((len(pads), len(groups)))
    cells = np.vstack(groups)
    xy = (cells + 0.5) * cell_m
    owner = np.repeat(np.arange(len(groups)), [len(g) for g in groups])
    free = passable[cells[:, 0], cells[:, 1]]
    xy, owner = xy[free], owner[free]
    if len(xy) == 0:
        return out
    d2 = ((pads[:, None, :] - xy[None, :, :]) ** 2).sum(axis=2)
    starts = np.flatnonzero(np.diff(np.concatenate([[-1], owner])))  # first free cell of each share (in order)
    shares = owner[starts]
    ends = np.empty((len(pads), len(shares), 2))
    for k, a in enumerate(starts):
        b = starts[k + 1] if k + 1 < len(starts) else len(xy)
        ends[:, k] = xy[a + np.argmin(d2[:, a:b], axis=1)]
    over = _blocked_length(bl, np.repeat(pads, len(shares), axis=0), ends.reshape(-1, 2))
    out[:, shares] = 3.0 * over.reshape(len(pads), len(shares))
    return out


def _tour_cost(cost: np.ndarray, seq: list[int]) -> float:
    """Cost of pad -> runs (seq: run k forward = 2k, reversed = 2k + 1) -> pad; cost over the end-point nodes."""
    exit_of = [s ^ 1 for s in seq]  # the node a run is left from: its other end
    nodes = [len(cost) - 1]
    for s, e in zip(seq, exit_of, strict=True):
        nodes += [s, e]
    nodes.append(len(cost) - 1)
    return float(sum(cost[nodes[k], nodes[k + 1]] for k in range(0, len(nodes), 2)))


@functools.cache
def _triu(m: int) -> tuple[np.ndarray, np.ndarray]:
    return np.triu_indices(m)


def _two_opt(cost: np.ndarray, seq: list[int]) -> list[int]:
    """2-opt over the run sequence: reversing a block of runs flips each of them; best improvement first."""
    seq = list(seq)
    pad = len(cost) - 1
    for _ in range(4 * len(seq)):
        m = len(seq)
        ent = np.array(seq)
        ext = ent ^ 1
        before = np.concatenate([[pad], ext])  # before[k]: the node the jump into run k starts from
        after = np.concatenate([ent, [pad]])  # after[k]: the node the jump out of run k - 1 lands on
        jump = cost[before, after]  # jump[k] = before[k] -> after[k], k = 0..m
        # reverse runs k..l: jumps before[k] -> ext[l] and ent[k] -> after[l + 1] replace jump[k], jump[l + 1]
        k, l_ = _triu(m)
        delta = cost[before[k], ext[l_]] + cost[ent[k], after[l_ + 1]] - jump[k] - jump[l_ + 1]
        best = int(np.argmin(delta))
        if delta[best] > -1e-9:
            break
        a, b = int(k[best]), int(l_[best])
        seq[a:b + 1] = [s ^ 1 for s in reversed(seq[a:b + 1])]
    return seq


def _chain_runs(bl: _Blocked, pts: np.ndarray, runs: list[np.ndarray], pad: Point2,
                lane_m: float) -> list[np.ndarray]:
    """Order and orient the flyable runs so the straight jumps between them avoid keep-out where they can.

    Nodes: every run's two ends and the pad. A jump whose straight line is clear costs its length; a blocked
    one costs the shortest way between its ends over clear jumps and along runs (a graph over the nodes: a
    detour the planner can fly), or, when there is none, its length + 3 x its blocked length + 2 lane spacings.
    Candidates: the sweep order as it is, and the nearest-next chain from the pad improved by 2-opt; the
    cheaper tour wins (the sweep order on ties).
    """
    ends = np.array([pts[r[p]] for r in runs for p in (0, -1)])  # node 2k = run k's first point, 2k + 1 its last
    nodes = np.vstack([ends, np.asarray(pad, float)[None, :]])
    n = len(nodes)
    jumps = np.vstack([nodes[-1:], ends[1::2]]), np.vstack([ends[0::2], nodes[-1:]])
    if not np.any(_blocked_length(bl, *jumps)):
        return runs  # the sweep order's jumps (and pad legs) are all clear: keep it
    iu, ju = np.triu_indices(n, 1)
    length = np.hypot(*(nodes[:, None, :] - nodes[None, :, :]).transpose(2, 0, 1))
    over = np.zeros((n, n))
    over[iu, ju] = _blocked_length(bl, nodes[iu], nodes[ju])
    over += over.T
    clear = over <= 0.0
    around = np.where(clear, length, np.inf)
    for k, r in enumerate(runs):
        run_m = float(np.linalg.norm(np.diff(pts[r], axis=0), axis=1).sum())
        around[2 * k, 2 * k + 1] = around[2 * k + 1, 2 * k] = min(around[2 * k, 2 * k + 1], run_m)
    for k in range(n):  # Floyd-Warshall (a few dozen nodes)
        np.minimum(around, around[:, k, None] + around[None, k, :], out=around)
    fallback = length + 3.0 * over + 2.0 * lane_m
    cost = np.where(clear, length, np.where(np.isfinite(around), np.maximum(around, length), fallback))
    sweep = [2 * k for k in range(len(runs))]
    chain: list[int] = []
    left = set(range(len(runs)))
    at = n - 1
    while left:
        s = min((2 * k + o for k in left for o in (0, 1)), key=lambda s: (cost[at, s], s))
        chain.append(s)
        left.discard(s // 2)
        at = s ^ 1
    chain = _two_opt(cost, chain)
    seq = chain if _tour_cost(cost, chain) < _tour_cost(cost, sweep) - 1e-9 else sweep
    return [runs[s // 2] if s % 2 == 0 else runs[s // 2][::-1] for s in seq]


def _pick_by_arc(a: np.ndarray, count: int) -> np.ndarray:
    """`count` positions into the strictly increasing arc lengths `a` (len(a) > count), spread from a[0] to a[-1].

    Per target the nearest candidate (the lower on a tie) after the previous pick, leaving room for the remaining
    ones: m_k = clip(nearest_k, m_(k-1) + 1, len - count + k), i.e. m_k - k = min(cummax(nearest_k - k), len - count).
    """
    targets = np.linspace(a[0], a[-1], count)
    j = np.clip(np.searchsorted(a, targets), 1, len(a) - 1)  # a[j - 1] < t <= a[j]
    nearest = np.where(np.abs(targets - a[j - 1]) <= np.abs(a[j] - targets), j - 1, j)
    k = np.arange(count)
    return np.minimum(np.maximum.accumulate(nearest - k), len(a) - count) + k


def _reach(passable: np.ndarray, territory: np.ndarray, k: int, cells: np.ndarray) -> tuple[np.ndarray, int, int]:
    """Where share k's presets may be: its largest passable piece of territory grown by one cell (a flyable spot
    beside it is reached without crossing keep-out); a mask over a box of the grid and the box's first (i, j)."""
    box = _box(cells, passable.shape, 1)
    lab = _pieces(passable, territory, k, box)
    sizes = np.bincount(lab.ravel())[1:]
    main = lab > 0 if len(sizes) <= 1 else lab == sizes.argmax() + 1
    return ndimage.binary_dilation(main, structure=_RING), box[0].start, box[1].start


def _presets(world: World, cells: np.ndarray, layer_z: float, count: int, pad: Point2 | None = None,
             blocked: _Blocked | None = None,
             reach: tuple[np.ndarray, int, int] | None = None) -> tuple[tuple[Point3, ...], float]:
    tan_half = math.tan(math.radians(world.scenario.fov_deg) / 2)
    lane = max(2.0 * layer_z * tan_half, world.city.cell_m)
    poly = _sweep_polyline(world, cells, lane, pad, blocked)
    step = world.city.cell_m / 2
    pts = _samples(poly, step)
    ok = _flyable(world, pts, layer_z)
    if not ok.any():
        # the lane centre lines miss every flyable spot of the share (they can all run through keep-out):
        # fall back to the share's flyable cell centres, visited lane by lane in boustrophedon order
        pts = _cell_order(world, cells, lane)
        ok = _flyable(world, pts, layer_z)
    if reach is not None and ok.any():
        # flyable spots off the share's main piece (slivers between keep-out rings, pockets) are dropped when
        # others remain: reaching them means flying round keep-out, out of the share and back
        mask, i0, j0 = reach
        ij = np.floor(pts / world.city.cell_m).astype(np.int64) - (i0, j0)
        inside = (ij[:, 0] >= 0) & (ij[:, 0] < mask.shape[0]) & (ij[:, 1] >= 0) & (ij[:, 1] < mask.shape[1])
        near = np.zeros(len(pts), bool)
        near[inside] = mask[ij[inside, 0], ij[inside, 1]]
        if (ok & near).any():
            ok &= near
    idx = np.nonzero(ok)[0]
    if len(idx) == 0:
        return (), lane
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    # a lane of zero length repeats a point: one preset per spot
    idx = idx[np.concatenate([[True], np.diff(arc[idx]) > 0.0])]
    if len(idx) <= count:
        pick = idx
    else:
        pick = idx[_pick_by_arc(arc[idx], count)]
    # flyable runs: maximal stretches of consecutive flyable candidates; a jump from one run to the next crosses
    # what made the gap (keep-out, a no-fly zone). The picked presets stay; only the order of the runs changes.
    run_of = np.cumsum(np.concatenate([[0], np.diff(idx) > 1]))[np.searchsorted(idx, pick)]
    runs = np.split(np.arange(len(pick)), np.flatnonzero(np.diff(run_of)) + 1)
    if len(runs) > 1 and blocked is not None and pad is not None:
        pick = pick[np.concatenate(_chain_runs(blocked, pts[pick, :2], runs, pad, lane))]
    z = _preset_z(world, pts[pick], layer_z)  # the altitude of the picked ones only
    return tuple((float(pts[m, 0]), float(pts[m, 1]), float(zm)) for m, zm in zip(pick, z, strict=True)), lane


def _tasks(world: World, groups: list[np.ndarray], blocked: _Blocked | None,
           passable: np.ndarray | None) -> tuple[list[DroneTask], _Context] | int:
    """Match shares to pads, colour layers, place presets; the id of a drone left without presets instead."""
    n = len(groups)
    c = world.city.cell_m
    centroids = np.array([(g.mean(axis=0) + 0.5) * c for g in groups])
    pads = np.asarray(world.pads_m, float)
    cost = np.linalg.norm(pads[:, None, :] - centroids[None, :, :], axis=2)
    if blocked is not None and passable is not None:
        cost = cost + _entry_penalty(blocked, passable, pads, groups, c)
    share_of = _assignment(cost)  # drone k -> group share_of[k]
    owner = np.full(world.street_mask.shape, -1)
    for k in range(n):
        g = groups[share_of[k]]
        owner[g[:, 0], g[:, 1]] = k
    territory = _territory(owner)
    layers = _layers(world)
    colour = _colour(territory, n, len(layers))
    tasks = []
    reaches = []
    for k in range(n):
        g = groups[share_of[k]]
        g = g[np.lexsort((g[:, 1], g[:, 0]))]
        layer = layers[colour[k]]
        reach = None if passable is None else _reach(passable, territory, k, g)
        presets, lane = _presets(world, g, layer, world.scenario.fleet.waypoints, world.pads_m[k], blocked, reach)
        if not presets:
            return k
        tasks.append(DroneTask(k, world.pads_m[k], tuple(map(tuple, g.tolist())), presets, layer, lane))
        reaches.append(reach)
    return tasks, _Context(blocked, tuple(reaches))


def allocate(world: World, *, pedestrian_seed: int | None = None) -> Allocation:
    """Split the street cells among the drones and give each drone its sweep presets.

    Raises PlanningError if there are fewer street cells than drones or a drone gets no flyable preset.
    """
    n = world.scenario.fleet.drones
    street = world.street_mask
    cells = np.argwhere(street)
    if len(cells) < n:
        raise PlanningError(f"allocation: {len(cells)} street cells cannot be shared among {n} drones")
    if pedestrian_seed is None:
        weights = np.ones(len(cells))
    else:
        dens = pedestrian_density(world, pedestrian_seed)
        weights = dens[cells[:, 0], cells[:, 1]]
    blocked = _blocked_raster(world)
    free = passable = None
    if blocked is not None:
        ij = np.indices(street.shape).reshape(2, -1).T
        passable = ~blocked.mask[_raster_index(blocked, (ij + 0.5) * world.city.cell_m)].reshape(street.shape)
        free = passable[cells[:, 0], cells[:, 1]]
    split = weights if free is None else np.where(free, weights, KEEP_OUT_WEIGHT * weights)
    groups = _bisect(cells, split, n, free)
    if passable is not None:
        groups = _hand_over_pockets(groups, passable)
    tasks = _tasks(world, groups, blocked, passable)
    if isinstance(tasks, int):  # some share has nothing flyable to screen: re-split it with a neighbour, once
        # (only then: the screenability of every street cell costs as much as the whole allocation)
        tasks = _tasks(world, _give_flyable_screening(world, groups, weights, cells), blocked, passable)
    if isinstance(tasks, int):
        raise PlanningError(
            f"allocation: drone {tasks}'s share has no flyable preset: every candidate is in keep-out, a no-fly "
            "zone or too close to buildings for the altitude band, and no neighbouring share can spare one")
    return Allocation(tuple(tasks[0]), int(len(cells)), tasks[1])


def swap_shares(world: World, allocation: Allocation, i: int, j: int) -> Allocation | None:
    """The allocation with drones i and j trading shares, each keeping its pad: both shares' presets made again
    for their new pad (the sweep's start and the order of its runs depend on it). None when that leaves one
    without a flyable preset, or the allocation does not carry what making presets needs (`context`).

    The pad matching minimises an estimate summed over the fleet; a planner that finds one drone's flight far
    longer than its reference can try its neighbours' shares (`trsco.plan`).
    """
    ctx = allocation.context
    if ctx is None:
        return None
    tasks = list(allocation.tasks)
    reach = list(ctx.reach)
    count = world.scenario.fleet.waypoints
    for a, b in ((i, j), (j, i)):
        src = allocation.tasks[b]
        cells = np.array(src.share_cells, dtype=np.int64).reshape(-1, 2)
        presets, lane = _presets(world, cells, src.layer_z_m, count, world.pads_m[a], ctx.blocked, ctx.reach[b])
        if not presets:
            return None
        tasks[a] = DroneTask(a, world.pads_m[a], src.share_cells, presets, src.layer_z_m, lane)
        reach[a] = ctx.reach[b]
    return replace(allocation, tasks=tuple(tasks), context=_Context(ctx.blocked, tuple(reach)))


def reference_flight(world: World, task: DroneTask, start_time_s: float = 0.0) -> DroneTrajectory:
    """The naive flight: pad (z=0) -> vertical climb -> straight through the presets -> back -> descend.

    Times follow fleet.speed_mps from `start_time_s` (the drone waits on its pad before). The climb goes to the
    first preset's altitude and the descent starts from the last one's. Not checked for safety.
    """
    pres = task.presets_m
    wps = _reference_waypoints(task)
    marks: list[Point2 | None] = [None, None, *[(p[0], p[1]) for p in pres], None, None]
    speed = world.scenario.fleet.speed_mps
    times = [start_time_s]
    for a, b in zip(wps[:-1], wps[1:], strict=True):
        times.append(times[-1] + math.dist(a, b) / speed)
    return DroneTrajectory(task.id, task.pad_m, tuple(wps), tuple(times), tuple(marks))


def _reference_waypoints(task: DroneTask) -> list[Point3]:
    """pad (z 0) -> above the pad at the first preset's altitude -> the presets -> above the pad at the last
    one's -> pad: the polyline of `reference_flight`."""
    px, py = task.pad_m
    pres = task.presets_m
    return [(px, py, 0.0), (px, py, pres[0][2]), *pres, (px, py, pres[-1][2]), (px, py, 0.0)]


def reference_length_m(task: DroneTask) -> float:
    """Length of `reference_flight`'s polyline (no world needed: the planner measures its flights against it)."""
    wps = _reference_waypoints(task)
    return float(sum(math.dist(a, b) for a, b in zip(wps, wps[1:], strict=False)))


BRUTE_FORCE_ASSIGNMENTS = 5040  # up to 7 drones: every assignment is tried (exact, ~1 ms)


def _assignment(cost: np.ndarray) -> np.ndarray:
    """The cheapest one-to-one assignment of rows (drones) to columns (shares): col[k] for row k.

    Small fleets try every assignment, which is exact and spares the CLI importing scipy.optimize (~0.2 s of a
    plan's start-up) for a 5 x 5 problem; larger ones use scipy's linear_sum_assignment."""
    n, m = cost.shape
    if n <= m and math.perm(m, n) <= BRUTE_FORCE_ASSIGNMENTS:
        perms = np.array(list(itertools.permutations(range(m), n)), dtype=np.intp).reshape(-1, n)
        totals = cost[np.arange(n)[None, :], perms].sum(axis=1)
        return perms[int(np.argmin(totals))]
    from scipy.optimize import linear_sum_assignment

    return linear_sum_assignment(cost)[1]
