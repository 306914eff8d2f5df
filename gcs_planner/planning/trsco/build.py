"""A safe initial flight per drone: pad -> vertical climb -> transit -> sweep -> transit -> vertical descent.

Every leg is checked against the conservative airspace raster (and exactly where the raster says no). A leg
that clips a building is repaired by raising its end points (raising never breaks clearance) or by a detour over
one corner beside it, whichever adds less length; a leg that crosses keep-out (tall buildings, no-fly zones,
the area edge) goes over one corner or is routed around it. Each detour is flown at the lowest level it needs:
what a flight climbs is length too. The result is safe for buildings before any optimisation; separation
between drones is the scheduler's job (`schedule.py`).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from gcs_planner.planning.trsco.airspace import Airspace

MARGIN_M = 0.1  # height kept above the conservative floor
TOP_MARGIN_M = 0.02  # and below the band top
ROUTE_WORTH_M = 5.0  # a one-corner detour longer than this over the straight leg at its level
ROUTE_WORTH_SHARE = 0.1  # (or this share of it) is compared with routes around keep-out
DETOUR_WORTH_M = 1.0  # a raise adding less length than this is taken without looking for a detour
SIDESTEP_LIFT_M = 0.5  # a preset lifted more than this above its wish looks for a cheaper spot beside it
SHORTCUT_EXACT_M = 4.0  # the shortcut pass tests exactly only legs the raster misses by at most this much
CLIMB_STEP_M = 1.0  # the climb above the pad is tried at every metre from the target's altitude up
RIDGE_STEP_M = 1.0  # the floor profile under a ridge (`_ridge`) is taken in steps about this long
DRAPE_WORTH_M = 0.5  # a level detour is draped (`_draped`) only when that could save more than this


@dataclass(frozen=True)
class Path:
    """One drone's waypoints (n x 3), the preset (x, y) per waypoint or None, and which waypoints are pinned."""

    drone_id: int
    pad_m: tuple[float, float]
    points_m: np.ndarray
    presets_m: tuple[tuple[float, float] | None, ...]
    fixed: tuple[bool, ...]
    dropped_presets: int = 0
    certificates: tuple[str, ...] = ()  # why each dropped preset was dropped

    @property
    def length_m(self) -> float:
        return float(np.linalg.norm(np.diff(self.points_m, axis=0), axis=1).sum())


class NoSafePoint(Exception):
    """A preset or leg of one drone has no safe point within reach (carries the certificate text)."""


def _band(air: Airspace) -> tuple[float, float]:
    """The altitudes constructed points keep to: MARGIN_M above the band's floor, TOP_MARGIN_M below its top."""
    return air.altitude_min_m + MARGIN_M, air.altitude_max_m - TOP_MARGIN_M


def _lift_needs(air: Airspace, wish: np.ndarray, raster: np.ndarray,
                exact: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per preset where it stands: the altitude it needs (its wish kept in the band, MARGIN_M over the lower of
    the raster's and the exact floor), and whether that stands (in the band, at most SIDESTEP_LIFT_M over the
    wish); where not, `_lift_preset` looks beside it."""
    low, top = _band(air)
    base = np.clip(wish, low, top)
    need = np.maximum(base, np.minimum(raster, exact) + MARGIN_M)
    return need, need <= np.minimum(top, base + SIDESTEP_LIFT_M)


def _lift_preset(air: Airspace, preset: tuple[float, float, float], dev_m: float, drone: int,
                 index: int, floor_m: float | None = None, exact_m: float | None = None) -> np.ndarray:
    """The preset at a safe altitude; if its column is unflyable or far above its wish there, the spot within the
    deviation that costs least (lift + sidestep).

    floor_m, exact_m: `air.floor_at` and `air.point_floor` of the preset when the caller has them (batched).
    The exact floor decides: the raster's can be tens of metres higher beside a tall building (its cells are
    judged by their nearest point), and one high preset lifts a whole flat sweep.
    """
    low, top = _band(air)
    x, y, z = preset
    z = min(z, top)  # the allocation's altitude is a wish; the band top with our margin wins
    raster = air.floor_at(x, y) if floor_m is None else floor_m
    exact = air.point_floor(x, y) if exact_m is None else exact_m
    need, stands = _lift_needs(air, np.array([z]), np.array([raster]), np.array([exact]))
    if stands[0]:
        return np.array([x, y, need[0]])
    # lifted far above its wish (beside a wall: a preset exactly clearance_m from one is lifted over its roof by
    # our 2 mm margin) or unflyable: the spot within the deviation that costs least, lift plus sidestep
    reach = 0.95 * dev_m
    near = min(reach, 24 * air.h_m / 2)
    gx, gy, r = _spots(reach, air.h_m)
    px, py = x + gx, y + gy
    spots = np.column_stack([px, py])
    raster = air.box_floors(spots, spots)
    floor = np.minimum(raster, air.point_floors(px, py))
    need_z = np.maximum(np.maximum(z, low), floor + MARGIN_M)
    ok = np.flatnonzero(need_z <= top)
    if not ok.size:
        where = (f"within deviation_m {dev_m:g}" if reach <= near else
                 f"within {near:g} m (every {air.h_m / 2:g} m) or on a {2 * reach / 48:.3g} m grid out to "
                 f"deviation_m {dev_m:g}")
        raise NoSafePoint(
            f"drone {drone}: preset {index} at ({x:.1f}, {y:.1f}) has no safe point {where} "
            f"(every column there is keep-out, a no-fly zone or outside the area)")
    k = int(ok[np.argmin(need_z[ok] + r[ok])])
    return np.array([px[k], py[k], need_z[k]])


@functools.lru_cache(maxsize=16)
def _spots(reach: float, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`_lift_preset`'s candidate offsets (x, y) and their distances, within `reach` (the same for every preset
    of a plan: built once). Half-cell steps out to 24 of them and, for a wide deviation disc, 49 x 49 over all of
    it (bounded work whatever deviation_m is); then rings a hair off the preset (off a wall by a hair first)."""
    near = min(reach, 24 * h / 2)
    grids = [np.linspace(-near, near, 2 * max(2, int(math.ceil(near / (h / 2)))) + 1)]
    if reach > near:
        grids.append(np.linspace(-reach, reach, 49))
    meshes = [[v.ravel() for v in np.meshgrid(g, g, indexing="ij")] for g in grids]  # each includes (0, 0)
    gx, gy = np.concatenate([m[0] for m in meshes]), np.concatenate([m[1] for m in meshes])
    ring = np.array([0.01, 0.02, 0.05, 0.1])
    angles = np.linspace(0.0, 2.0 * math.pi, 16, endpoint=False)
    gx = np.concatenate([gx, np.outer(ring, np.cos(angles)).ravel()])
    gy = np.concatenate([gy, np.outer(ring, np.sin(angles)).ravel()])
    r = np.hypot(gx, gy)
    inside = r <= reach
    out = gx[inside], gy[inside], r[inside]
    for v in out:
        v.setflags(write=False)
    return out


def _horizontal_needs(air: Airspace, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per leg a[k] -> b[k] (rows; x, y used): the lowest altitude at which it is clear flown horizontally."""
    lo, hi = np.array(a, float).reshape(-1, 3), np.array(b, float).reshape(-1, 3)
    lo[:, 2] = hi[:, 2] = 0.0
    return np.maximum(air.deficits(lo, hi), 0.0) + MARGIN_M


def _ridge(air: Airspace, a: np.ndarray, b: np.ndarray) -> tuple[float, list[np.ndarray]] | None:
    """`_drape` over the straight line from a to b."""
    return _drape(air, a, b, ())


def _drape(air: Airspace, a: np.ndarray, b: np.ndarray,
           via: Sequence[Sequence[float]]) -> tuple[float, list[np.ndarray]] | None:
    """The shortest flight from a to b over the horizontal polyline a -> via (x, y) -> b, at whatever height each
    stretch needs: the upper convex hull of the floor profile under the polyline unrolled (MARGIN_M above the
    raster's floor of every piece) and the two ends. Returns (its length, the points between a and b: the hull's
    corners and the polyline's), or None when something under the polyline cannot be overflown in the band
    (keep-out, a no-fly zone, the area edge) or the result fails the clear test.

    A leg raised to one level climbs at one end and descends at the other, length flat + both lifts; the hull
    climbs and descends along the way, each slope sqrt(run^2 + rise^2), and no higher than each obstacle needs.
    """
    top = _band(air)[1]
    xy = np.array([a[:2], *[(float(p[0]), float(p[1])) for p in via], b[:2]], float)
    d = xy[1:] - xy[:-1]
    seg = np.hypot(d[:, 0], d[:, 1])
    at = np.concatenate(([0.0], np.cumsum(seg)))  # arc length at each polyline point
    flat = float(at[-1])
    if flat < 1e-9:
        return None
    s0s, s1s, zs = [], [], []
    for k in np.flatnonzero(seg > 1e-9).tolist():
        t, f = air.floor_profile(xy[k], xy[k + 1])
        if not f.max() <= top:  # as in `_one_corner`, floors up to the band top are flown at the top
            return None
        s0s.append(at[k] + t[:-1] * seg[k])
        s1s.append(at[k] + t[1:] * seg[k])
        zs.append(np.minimum(f + MARGIN_M, top))
    s0, s1, z = (v[0] if len(v) == 1 else np.concatenate(v) for v in (s0s, s1s, zs))
    # pieces merged into steps about RIDGE_STEP_M long (their highest floor over all of them): the hull has a
    # corner per step at most, not one per fine cell of a rounded clearance ring
    step = np.floor(s0 / RIDGE_STEP_M)
    first = np.flatnonzero(np.concatenate(([True], step[1:] != step[:-1])))
    z = np.maximum.reduceat(z, first)
    s0, s1 = s0[first], np.concatenate((s0[first[1:]], s1[-1:]))
    # only what reaches above the straight line from a to b (a[2] + rise * s / flat) can shape the hull
    rise = b[2] - a[2]
    above = (z > a[2] + rise * s0 / flat) | (z > a[2] + rise * s1 / flat)
    sv = np.concatenate((s0[above], s1[above]))
    zv = np.concatenate((z[above], z[above]))
    order = np.lexsort((zv, sv))
    hull: list[tuple[float, float]] = [(0.0, float(a[2]))]
    for p in [*zip(sv[order].tolist(), zv[order].tolist(), strict=True), (flat, float(b[2]))]:
        while len(hull) >= 2:  # the upper hull, left to right (Andrew's monotone chain)
            (ox, oz), (qx, qz) = hull[-2], hull[-1]
            if (qx - ox) * (p[1] - oz) - (qz - oz) * (p[0] - ox) >= 0.0:  # not a clockwise turn: q is not on it
                hull.pop()
            else:
                break
        hull.append(p)
    marks = np.array(hull[1:-1], float).reshape(-1, 2)  # never a or b: each is off a's column or above it
    out = np.empty((len(marks), 3))
    out[:, 2] = marks[:, 1]
    if len(at) == 2:  # one straight leg: the marks are along it
        out[:, :2] = xy[0] + (marks[:, 0] / max(float(seg[0]), 1e-12))[:, None] * d[0]
    else:
        # the polyline's corners, at the hull's height there
        hs, hz = np.array([h[0] for h in hull]), np.array([h[1] for h in hull])
        corners = at[1:-1][np.min(np.abs(hs[None, :] - at[1:-1, None]), axis=1) > 1e-9]
        j = np.searchsorted(hs, corners)  # hs[j - 1] < corner < hs[j]
        w = (corners - hs[j - 1]) / (hs[j] - hs[j - 1])
        marks = np.vstack([marks, np.column_stack([corners, hz[j - 1] + w * (hz[j] - hz[j - 1])])])
        marks = marks[np.argsort(marks[:, 0], kind="stable")]  # a vertical pair of hull corners keeps its order
        leg = np.clip(np.searchsorted(at, marks[:, 0], side="right") - 1, 0, len(seg) - 1)
        w = np.where(seg[leg] > 1e-9, (marks[:, 0] - at[leg]) / np.maximum(seg[leg], 1e-12), 0.0)
        out = np.column_stack([xy[leg] + w[:, None] * (xy[leg + 1] - xy[leg]), marks[:, 1]])
    chain = np.concatenate((a[None, :], out, b[None, :]))
    starts, ends = chain[:-1], chain[1:]
    if not air.clear_many(starts, ends).all():
        return None
    return float(np.linalg.norm(ends - starts, axis=1).sum()), list(out)


def _draped(air: Airspace, a: np.ndarray, b: np.ndarray,
            way: tuple[float, list[np.ndarray]]) -> tuple[float, list[np.ndarray]]:
    """A detour flown at one level (a corner, a route; its points between a and b) or the same polyline draped
    over what lies under it (`_drape`), whichever is shorter."""
    via = _via(way[1], a, b)
    xy = np.array([a[:2], *via, b[:2]])
    horizontal = float(np.hypot(*np.diff(xy, axis=0).T).sum())
    if way[0] - math.hypot(horizontal, b[2] - a[2]) < DRAPE_WORTH_M:
        return way  # no draping of this polyline can be much shorter (a level way between ends at its level)
    draped = _drape(air, a, b, via)
    return draped if draped is not None and draped[0] < way[0] else way


def _via(pts: list[np.ndarray], a: np.ndarray, b: np.ndarray) -> list[np.ndarray]:
    """The (x, y) of a detour's points off the columns of its ends a and b: the polyline `_drape` follows."""
    return [p[:2] for p in pts if np.hypot(*(p[:2] - a[:2])) > 1e-9 and np.hypot(*(p[:2] - b[:2])) > 1e-9]


def _not_at_ends(pts: list[np.ndarray], a: np.ndarray, b: np.ndarray) -> list[np.ndarray]:
    """The points that coincide with neither end of the leg a -> b."""
    return [p for p in pts if min(float(np.max(np.abs(p - a))), float(np.max(np.abs(p - b)))) > 1e-9]


def _connect(air: Airspace, a: np.ndarray, b: np.ndarray, drone: int, what: str,
             known_clear: bool = False, need_m: float | None = None,
             exact_corners: bool = False) -> list[np.ndarray]:
    """Intermediate points that make a -> b safe (a and b flyable, in the band), possibly none.

    May raise a and/or b IN PLACE (a is the last point already placed): raising an end point never breaks the
    clearance of the legs before it. Attempts: direct; b raised, or both raised to the level the horizontal leg
    needs (or the band top), unless a one-corner detour adds less length; a route around keep-out.
    need_m: `_horizontal_needs` of the leg when the caller has it (batched). exact_corners: see `_one_corner`.
    """
    if known_clear:
        return []
    top = _band(air)[1]
    need = min(float(_horizontal_needs(air, a, b)[0]) if need_m is None else need_m, top)
    # candidates: direct; b raised; both raised to the needed level; both to the top
    cands = [(a[2], b[2])]
    cands += [(a[2], float(z)) for z in np.unique(np.linspace(b[2], max(need, b[2]), 4)[1:])]
    cands += [(max(a[2], lv), max(b[2], lv)) for lv in ((need, top) if need < top else (top,))]
    starts = np.array([[a[0], a[1], za] for za, _ in cands])
    ends = np.array([[b[0], b[1], zb] for _, zb in cands])
    dfc = air.deficits(starts, ends)
    raster_ok = dfc <= 0.0
    if raster_ok[0]:
        ok = raster_ok
    elif raster_ok.any():  # the raster is conservative: the exact test for the direct leg only
        ok = raster_ok.copy()
        ok[0] = air.clear(starts[0], ends[0], float(dfc[0]))
    else:  # exact tests of every candidate, batched
        ok = air.clear_many(starts, ends, dfc)
    raised: int | None = None
    over: tuple[float, list[np.ndarray] | None] | None = None  # the cheapest way over: (length, None = the raise)
    if ok.any():  # the raise that adds least length; a raised end is charged its lift once more for its other
        # leg (an upper bound: a long sloped neighbour grows by less), so a detour must beat it clearly
        cost = (starts[:, 2] - a[2]) + np.linalg.norm(ends - starts, axis=1) + (ends[:, 2] - b[2])
        raised = int(min(np.flatnonzero(ok), key=lambda i: cost[i]))
        if cost[raised] <= cost[0] + DETOUR_WORTH_M:
            a[2], b[2] = cands[raised]
            return []
        over = (float(cost[raised]), None)
    ridge = _ridge(air, a, b)  # climbing and descending along the leg instead of at its ends
    if ridge is not None and (over is None or ridge[0] < over[0]):
        if ridge[0] <= float(np.linalg.norm(b - a)) + DETOUR_WORTH_M:
            return ridge[1]  # a hair over the straight leg: no detour can be much shorter
        over = ridge
    low = max(a[2], b[2])
    corner = _one_corner(air, a, b, low, exact_corners)
    if corner is not None:
        corner = _draped(air, a, b, corner)
    flat = float(np.hypot(b[0] - a[0], b[1] - a[1]))
    at_level = flat + 2 * low - a[2] - b[2]  # the straight leg flown at its higher end's level
    worth = at_level + max(ROUTE_WORTH_M, ROUTE_WORTH_SHARE * flat)
    if over is not None and (corner is None or corner[0] >= over[0]):
        # a climb longer than that by more than ROUTE_WORTH_M competes with routes (one along a long low roof
        # climbs a little over a long way: a route round the roof's clearance ring is shorter)
        if over[0] <= min(worth, at_level + ROUTE_WORTH_M):
            return _take(over, a, b, cands, raised)
    elif corner is not None and corner[0] <= worth:
        return corner[1]  # within a few metres of the straight leg at its level: a route cannot gain much
    best: tuple[float, list[np.ndarray] | None] | None = min(
        (w for w in (corner, over) if w is not None), key=lambda w: w[0], default=None)
    # levels: the leg's own, the lowest at which its ends are joined at all (component labels, no search), the
    # band top; within 1 m of the top only the top (their routes differ by at most 2 m of climbing)
    levels = {top}
    if top - low >= 1.0:
        levels.add(low)
        joined = air.lowest_connected_level((float(a[0]), float(a[1])), (float(b[0]), float(b[1])), low, top - 1.0)
        if joined is not None:
            levels.add(joined)
    for level in sorted(levels):
        if best is not None and flat + 2 * level - a[2] - b[2] >= best[0]:
            break  # even a straight leg at this level would be longer than the best route found
        bound = None if best is None else best[0] - (2 * level - a[2] - b[2])
        corners = air.route((float(a[0]), float(a[1])), (float(b[0]), float(b[1])), level, bound)
        if corners is None:
            continue
        route = [np.array([a[0], a[1], level]), *[np.array([cx, cy, level]) for cx, cy in corners],
                 np.array([b[0], b[1], level])]
        full = [a, *route, b]
        length = float(sum(np.linalg.norm(q - p) for p, q in zip(full, full[1:], strict=False)))
        if best is None or length < best[0]:
            best = _draped(air, a, b, (length, route))
    if best is None:
        raise NoSafePoint(f"drone {drone}: {what} from ({a[0]:.1f}, {a[1]:.1f}) to ({b[0]:.1f}, {b[1]:.1f}) is cut "
                          f"off by keep-out (tall buildings, no-fly zones or the area edge) at every altitude")
    return _take(best, a, b, cands, raised)


def _take(way: tuple[float, list[np.ndarray] | None], a: np.ndarray, b: np.ndarray,
          cands: list[tuple[float, float]], raised: int | None) -> list[np.ndarray]:
    """`_connect`'s answer for the chosen way: the raise applied to a and b in place, or the way's points."""
    if way[1] is None:
        assert raised is not None
        a[2], b[2] = cands[raised]
        return []
    return _not_at_ends(way[1], a, b)


def _one_corner(air: Airspace, a: np.ndarray, b: np.ndarray, low: float,
                exact: bool = False) -> tuple[float, list[np.ndarray]] | None:
    """The shortest detour over ONE corner point beside the leg, each corner flown at the level it needs, or None.

    Most legs that cross keep-out only clip one building; this avoids a graph search for them. A corner's level
    is the lowest at which both its horizontal legs are clear (at least `low`, at most the band top): a detour beside a
    tall building that must pass over a lower one climbs just over that one, not to the band top.
    """
    top = _band(air)[1]
    d = b[:2] - a[:2]
    length = float(np.hypot(*d))
    if length < 1e-9:
        return None
    normal = np.array([-d[1], d[0]]) / length
    offsets = np.array([1, 2, 3, 5, 8, 12, 16, 24], float) * max(air.h_m, 1.0)
    offsets = np.concatenate([offsets, -offsets])
    fracs = np.array([0.25, 0.5, 0.75])
    corners = ((a[:2] + fracs[:, None, None] * d) + offsets[None, :, None] * normal[None, None, :]).reshape(-1, 2)
    # corners in a cell the raster blocks at the band top are dropped before the (costly) leg tests (with
    # `exact`, a few the exact test would clear are lost: fewer options, never an unsafe one)
    corners = corners[air.box_floors(corners, corners) <= top]
    k = len(corners)
    if k == 0:
        return None
    c3 = np.column_stack([corners, np.zeros(k)])
    # both legs of every corner in one batched call; the vertical legs a -> above a and above b -> b need no
    # test: above a clear point the column stays clear
    need = _horizontal_needs(air, np.vstack([np.tile(a, (k, 1)), c3]), np.vstack([c3, np.tile(b, (k, 1))]))
    # the lowest level with MARGIN_M above the floors; at the top, the floors themselves (as `_connect` tests)
    level = np.maximum(np.maximum(need[:k], need[k:]), low)
    level = np.where((level > top) & (level - MARGIN_M <= top), top, level)
    horiz_all = np.hypot(*(corners - a[:2]).T) + np.hypot(*(corners - b[:2]).T)
    if exact:  # the raster is conservative in gaps ~2 x clearance wide: corners it lifts, tested exactly at `low`
        up = np.flatnonzero((level > low + 1e-9) & (air.point_floors(corners[:, 0], corners[:, 1]) < low))
        if up.size:  # only those that would be the shortest (or tie it) flown at `low` are worth the exact test
            fine = level <= top
            best = float((horiz_all[fine] + (level[fine] - a[2]) + (level[fine] - b[2])).min()) if fine.any() \
                else math.inf
            up = up[horiz_all[up] + (low - a[2]) + (low - b[2]) <= best]
        if up.size:  # one batch: most fail, and a call costs more than its segments
            c_low = np.column_stack([corners[up], np.full(up.size, low)])
            a_low, b_low = np.tile([a[0], a[1], low], (up.size, 1)), np.tile([b[0], b[1], low], (up.size, 1))
            ok = air.clear_many(np.vstack([a_low, c_low]), np.vstack([c_low, b_low]))
            level[up[ok[:up.size] & ok[up.size:]]] = low
    good = np.flatnonzero(level <= top)
    if good.size == 0:
        return None
    lv = level[good]
    horiz = horiz_all[good]
    total = horiz + (lv - a[2]) + (lv - b[2])
    g = int(np.argmin(total))
    z = float(lv[g])
    pts = [np.array([a[0], a[1], z]), np.array([*corners[good[g]], z]), np.array([b[0], b[1], z])]
    return float(total[g]), _not_at_ends(pts, a, b)


def build_path(air: Airspace, drone_id: int, pad: tuple[float, float],
               presets: tuple[tuple[float, float, float], ...], dev_m: float,
               flat_quantile: float | None = None) -> Path:
    """The safe initial flight of one drone. Raises NoSafePoint with a certificate when none can be built.

    flat_quantile: if given, every sweep point is first lifted to that quantile of the lifted sweep altitudes
    (1.0 = one flat sweep altitude): fewer climbs and descents over roofs, a wider camera footprint.
    """
    problems = []
    xy = np.array([(p[0], p[1]) for p in presets], float).reshape(-1, 2)
    floors = air.box_floors(xy, xy)  # = floor_at of every preset, one batched query
    exact = air.point_floors(xy[:, 0], xy[:, 1])
    # `_lift_preset`'s common case for all presets at once; it sees only those lifted far or unflyable
    need, simple = _lift_needs(air, np.array([p[2] for p in presets], float).reshape(-1), floors, exact)
    sw = np.column_stack([xy, need])  # the sweep: one row per preset kept
    keep = np.ones(len(sw), bool)
    for k in np.flatnonzero(~simple).tolist():
        try:
            sw[k] = _lift_preset(air, presets[k], dev_m, drone_id, k, float(floors[k]), float(exact[k]))
        except NoSafePoint as exc:
            problems.append(str(exc))
            keep[k] = False
    kept = np.flatnonzero(keep).tolist()
    sw = sw[keep]
    if flat_quantile is not None and len(sw):
        level = sw[:, 2].max() if flat_quantile >= 1.0 else float(np.quantile(sw[:, 2], flat_quantile))
        sw[:, 2] = np.maximum(sw[:, 2], level)
    presets = tuple(presets[k] for k in kept)
    pts: list[np.ndarray] = []
    pre: list[tuple[float, float] | None] = []
    fixed: list[bool] = []

    def add(p: np.ndarray, preset: tuple[float, float] | None, pin: bool = False) -> None:
        if pts:
            (qx, qy, qz), (px, py, pz) = pts[-1].tolist(), p.tolist()
            if abs(qx - px) <= 1e-9 and abs(qy - py) <= 1e-9 and abs(qz - pz) <= 1e-9:
                if preset is not None:
                    pre[-1] = preset
                return
        pts.append(np.array(p, dtype=float))
        pre.append(preset)
        fixed.append(pin)

    if not len(sw):
        raise NoSafePoint(f"drone {drone_id}: none of its {len(problems)} presets has a safe point; "
                          f"first: {problems[0] if problems else 'it has no presets'}")
    ground = np.array([pad[0], pad[1], 0.0])
    climb, *lead = _pad_leg(air, pad, sw[0].copy())
    add(ground, None, True)
    add(climb, None, True)
    for p in lead:
        add(p, None)
    prev = start = pts[-1]
    kept_sweep = 0
    # one batched test (raster, then exact where the raster says no) of every direct leg at its lifted altitude;
    # a leg that passes stays clear when its end points are raised later (monotonicity: buildings stand on the
    # ground, so raising a point never brings it nearer one), so only the failures take the slow path
    froms = np.vstack([start[None, :], sw[:-1]])
    direct_ok = air.clear_many(froms, sw)
    # the level each failing leg needs flown horizontally (depends on x, y only), one batched call
    needs = np.full(len(sw), np.nan)
    fail = np.flatnonzero(~direct_ok)
    if fail.size:
        needs[fail] = _horizontal_needs(air, froms[fail], sw[fail])
    last_kept = -1
    clear_leg = direct_ok.tolist()
    for k in range(len(sw)):
        s = sw[k].copy()
        in_order = last_kept == k - 1  # else the leg starts at an earlier preset: nothing batched applies
        if not (clear_leg[k] and in_order):  # (a leg that passed the batched test needs nothing)
            what = "transit to the first preset" if prev is start else f"sweep leg to preset {kept[k]}"
            z_prev = float(pts[-1][2])
            try:
                mid = _connect(air, pts[-1], s, drone_id, what, False,
                               float(needs[k]) if in_order and not np.isnan(needs[k]) else None,
                               exact_corners=prev is start)
            except NoSafePoint as exc:
                pts[-1][2] = z_prev
                problems.append(str(exc))  # the preset is walled in on the raster: skip it
                continue
            for p in mid:
                add(p, None)
        add(s, (presets[k][0], presets[k][1]))
        prev = pts[-1]
        kept_sweep += 1
        last_kept = k
    if kept_sweep == 0:
        raise NoSafePoint(f"drone {drone_id}: none of its {len(presets)} presets can be reached safely; "
                          f"first: {problems[0]}")
    back, *trail = _pad_leg(air, pad, prev)
    z_last = float(pts[-1][2])
    try:
        for p in trail[::-1] if trail else _connect(air, pts[-1], back, drone_id, "transit back to the pad",
                                                           exact_corners=True):
            add(p, None)
        add(back, None, True)
    except NoSafePoint:
        # the conservative raster can hold a pocket that was entered by an exact test but shows no way out:
        # fly home the way we came (every one of those legs is clear, in either direction)
        pts[-1][2] = z_last
        for p in [q.copy() for q in pts[-2:0:-1]]:
            add(p, None)
        fixed[-1] = True  # the climb column above the pad, as a constructed return would end
    add(ground, None, True)
    _shortcut(air, pts, pre, fixed)
    return Path(drone_id, pad, np.array(pts), tuple(pre), tuple(fixed), len(problems), tuple(problems))


def _shortcut(air: Airspace, pts: list[np.ndarray], pre: list[tuple[float, float] | None],
              fixed: list[bool]) -> None:
    """Drop constructed corners (not presets, not pinned) whose neighbours see each other, in place.

    Legs are repaired one at a time: a corner placed for one leg often turns out unneeded once the next leg is
    placed (a detour that ends where the next one starts, a route back past the last preset). Each removal is
    a clear-tested leg, so the flight stays safe.
    """
    seen: dict[bytes, bool] = {}  # a corner's test, by (previous, itself, next): later rounds test only new ones
    while True:  # rounds of one batched test; never a leg from or to the ground points (the pad columns)
        cand = [j for j in range(2, len(pts) - 2) if pre[j] is None and not fixed[j]]
        if not cand:
            return
        keys = [pts[j - 1].tobytes() + pts[j].tobytes() + pts[j + 1].tobytes() for j in cand]
        new = [k for k, key in enumerate(keys) if key not in seen]
        if new:
            js = [cand[k] for k in new]
            a, b = np.array([pts[j - 1] for j in js]), np.array([pts[j + 1] for j in js])
            dfc = air.deficits(a, b)
            ok = dfc <= 0.0
            # within the raster's slack beside walls the exact test decides (beyond SHORTCUT_EXACT_M it never
            # passed on the paper class: the same worst-drone medians at 10/20/50 drones as testing every leg
            # exactly); a corner above the line between its neighbours is a ridge's (`_drape`: set on a floor the
            # raster holds; the exact test would gain centimetres): the raster alone decides for it
            c = np.array([pts[j] for j in js])
            d = b[:, :2] - a[:, :2]
            w = np.clip(np.einsum("ij,ij->i", c[:, :2] - a[:, :2], d)
                        / np.maximum(np.einsum("ij,ij->i", d, d), 1e-12), 0.0, 1.0)
            peak = c[:, 2] > a[:, 2] + w * (b[:, 2] - a[:, 2]) + 1e-6
            near = np.flatnonzero(~ok & (dfc <= SHORTCUT_EXACT_M) & ~peak)
            if near.size:
                ok[near] = air.clear_many(a[near], b[near], dfc[near])
            seen.update(zip((keys[k] for k in new), ok.tolist(), strict=True))
        drop: list[int] = []
        for j, key in zip(cand, keys, strict=True):
            if seen[key] and (not drop or j > drop[-1] + 1):  # two neighbours: only one per round (one leg tested)
                drop.append(j)
        if not drop:
            return
        for j in reversed(drop):
            del pts[j], pre[j], fixed[j]


def _pad_leg(air: Airspace, pad: tuple[float, float], target: np.ndarray) -> list[np.ndarray]:
    """The top of the vertical climb above the pad, then the points flown to just before `target`, if any.

    The shortest of: the lowest climb from which the straight leg is clear; a one-corner detour flown at the
    target's own level or the lowest its corner needs (a roof corner beside the pad: climbing over it costs twice
    its height, side-stepping it a few metres); a climb to the band's floor and the ridge from there (`_ridge`:
    climbing along the leg, over what lies under it). When none of them is clear, the climb alone: the caller
    connects it (`_connect`).
    """
    low, _ = _band(air)
    z0 = float(np.clip(target[2], *_band(air)))
    base = np.array([pad[0], pad[1], low])
    ridge = _ridge(air, base, target)
    options: list[tuple[float, list[np.ndarray]]] = []
    if ridge is not None:
        if ridge[0] <= float(np.linalg.norm(target - base)) + DETOUR_WORTH_M:
            return _above_pad(pad, base, ridge[1])  # (nearly) the straight slope: nothing can be much shorter
        if low + ridge[0] <= z0 + float(np.hypot(*(target[:2] - base[:2]))):
            # no climb straight up to z0 or above and on can be shorter, nor a sidestep flown at a level
            return _above_pad(pad, base, ridge[1])
        options.append((low + ridge[0], _above_pad(pad, base, ridge[1])))
    climb, clear = _climb_point(air, pad, target)
    if clear:
        options.append((float(climb[2]) + float(np.linalg.norm(target - climb)), [climb]))
        if climb[2] > z0 + 1e-9:
            at_z0 = np.array([pad[0], pad[1], z0])
            corner = _one_corner(air, at_z0, target, z0, exact=True)
            if corner is not None:
                level = float(corner[1][-1][2])  # every point of a one-corner detour is at its level
                above_pad = np.array([pad[0], pad[1], level])
                options.append((z0 + corner[0], [above_pad, *_not_at_ends(corner[1], above_pad, target)]))
                draped = _drape(air, base, target, _via(corner[1], base, target))
                if draped is not None:
                    options.append((low + draped[0], _above_pad(pad, base, draped[1])))
    if not clear and options:  # the caller would connect the climb (`_connect`: raises, detours, routes)
        c, t = climb.copy(), target.copy()
        try:
            mid = _connect(air, c, t, -1, "pad leg")
        except NoSafePoint:
            mid = None
        if mid is not None:
            full = [c, *mid, t]
            options.append((float(c[2]) + float(sum(np.linalg.norm(q - p) for p, q in zip(full, full[1:],
                            strict=False))) + float(t[2] - target[2]), [climb]))
    if not options:
        return [climb]
    return min(options, key=lambda o: o[0])[1]


def _above_pad(pad: tuple[float, float], base: np.ndarray, pts: list[np.ndarray]) -> list[np.ndarray]:
    """A pad leg from the climb to `base`: its top, then `pts`; a first point straight above the pad is the top."""
    if pts and abs(pts[0][0] - pad[0]) <= 1e-9 and abs(pts[0][1] - pad[1]) <= 1e-9:
        return pts
    return [base, *pts]


def _climb_point(air: Airspace, pad: tuple[float, float], target: np.ndarray) -> tuple[np.ndarray, bool]:
    """Top of the vertical climb above the pad: the target's altitude, or higher if that makes the leg clear;
    and whether some height did (else the target's altitude)."""
    low, top = _band(air)
    z0 = float(np.clip(target[2], low, top))
    zs = np.unique(np.concatenate([np.arange(z0, top, CLIMB_STEP_M), [top]]))  # one batched test of them all
    starts = np.column_stack([np.full(len(zs), pad[0]), np.full(len(zs), pad[1]), zs])
    ends = np.repeat(target[None, :], len(zs), axis=0)
    dfc = air.deficits(starts, ends)
    ok = dfc <= 0.0
    first = int(np.argmax(ok)) if ok.any() else len(zs)
    if first > 0:  # the raster is conservative (beside a roof corner by ~8 m here): exact tests below its answer
        ok[:first] = air.clear_many(starts[:first], ends[:first], dfc[:first])
    return (starts[int(np.argmax(ok))], True) if ok.any() else (starts[0], False)


def timed(points: np.ndarray, speed_mps: float, start_delay_s: float = 0.0, hover: bool = True,
          climb_mps: float = math.inf, descent_mps: float = math.inf) -> tuple[np.ndarray, np.ndarray]:
    """Times at `speed_mps` along the points, after a start delay spent at the pad.

    climb_mps, descent_mps: the vertical rates vehicles keep to on a leg (ArduPilot WPNAV_SPEED_UP / _DN, PX4
    MPC_Z_V_AUTO_UP / _DN): a steep airborne leg takes as long as its climb or descent needs at those, or the
    vehicles fall behind the fleet's timeline. The take-off and landing columns (first and last segment) keep
    `speed_mps`: the mission encoder syncs the fleet after the take-off, and landing ends the flight.
    hover=True: the delay is a hover at the top of the climb (a repeated second point), so the take-off stays
    one vertical segment and a mission encoder can turn the repeat into a hold time. hover=False: the take-off
    itself is stretched over the delay (a slow vertical climb), for when hovering there is in someone's way.
    """
    d = np.diff(points, axis=0)
    seg = np.linalg.norm(d, axis=1) / speed_mps
    if len(seg) > 2:
        rise = d[1:-1, 2]
        seg[1:-1] = np.maximum(seg[1:-1], np.maximum(rise / climb_mps, -rise / descent_mps))
    t = np.concatenate([[0.0], np.cumsum(seg)])
    if start_delay_s > 0 and hover:
        pts = np.vstack([points[:2], points[1:]])
        return pts, np.concatenate([t[:2], t[1:] + start_delay_s])
    if start_delay_s > 0:
        return points, np.concatenate([[0.0], t[1:] + start_delay_s])
    return points, t
