"""A conservative raster of the airspace that the planner's own constraints are built on.

`floor_m[u, v]` on a fine grid (cell `h_m`, usually finer than the city's) is a z above which EVERY point of
fine cell (u, v) is >= clearance_m from every building: roof + sqrt(c^2 - d_min^2) with d_min the smallest
box-to-box distance, so it over-estimates the exact floor by at most one fine cell of horizontal slack. Cells not
wholly inside the operating area, or touching a no-fly zone, are +inf. Because the floor is a function of (x, y)
only, raising any waypoint never breaks clearance: every repair in `build` relies on that monotonicity.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import shapely
from scipy import ndimage
from scipy.sparse import csgraph, csr_matrix

from gcs_planner.world.floors import boxes_floor, building_boxes, dilated_floor
from gcs_planner.world.world import World

_TOO_LONG: list[tuple[float, float]] = []  # `_route`'s answer "longer than the caller's bound" (identity)
_TINY = 1e-9
_ON_LINE = np.array([-1e-9, 1e-9])  # an end within this of a grid line touches the cells on both sides


@dataclass(frozen=True, eq=False)
class Airspace:
    """Fine floor raster plus the band; all methods are pure queries."""

    origin_m: tuple[float, float]
    h_m: float
    floor_m: np.ndarray  # [u, v] = x index, y index
    altitude_min_m: float
    altitude_max_m: float
    blocked_m: np.ndarray  # 0 where the fine cell is inside the area and clear of no-fly zones, else inf
    heights_m: np.ndarray  # the city, for the exact second opinion
    cell_m: float
    clearance_m: float
    _labels: dict[float, np.ndarray] = field(default_factory=dict, repr=False, compare=False)
    _graphs: dict[tuple[float, int], tuple[csr_matrix, np.ndarray]] = field(default_factory=dict, repr=False,
                                                                             compare=False)
    _flat: tuple[np.ndarray, int] | None = field(default=None, repr=False, compare=False)
    _padded: tuple[np.ndarray, float, np.ndarray, float, float, np.ndarray] | None = field(
        default=None, repr=False, compare=False)
    _rects: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False, compare=False)
    _routes: dict[tuple[float, ...], list[tuple[float, float]] | None] = field(default_factory=dict, repr=False,
                                                                                compare=False)

    def build_table(self) -> None:
        """The row-wise sparse max table behind `box_floors` (static data: built once, at set-up).

        Level b holds, per fine cell (u, v), the max over cells v .. v + 2^b - 1 of row u; all levels live in ONE
        flat array (`_flat`: the array and the size of a level). A box is the max of its rows' two overlapping
        runs: ~log2(n) levels of the raster (a 2-D table would be log2(n)^2 of them, megabytes a plan).
        """
        if self._flat is not None:
            return
        nu, nv = self.shape
        kb = max(1, int(math.floor(math.log2(nv))) + 1)
        levels = np.empty((kb, nu, nv))  # level b is valid for v <= nv - 2^b (the rest is never read)
        levels[0] = self.floor_m
        for b in range(1, kb):
            step, width = 1 << (b - 1), nv - (1 << b) + 1
            np.maximum(levels[b - 1, :, :width], levels[b - 1, :, step:step + width], out=levels[b, :, :width])
        flat = levels.ravel()
        flat.setflags(write=False)
        object.__setattr__(self, "_flat", (flat, nu * nv))

    def box_floors(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """Vectorised `box_floor` for boxes lo[i] .. hi[i] (m x 2 arrays): per box and row, two runs of the row
        table (`build_table`), then the max over the box's rows."""
        self.build_table()
        flat, size = self._flat  # type: ignore[misc]
        ox, oy = self.origin_m
        h = self.h_m
        nu, nv = self.shape
        u0 = np.floor((lo[:, 0] - ox) / h - _TINY).astype(np.int64)
        u1 = np.floor((hi[:, 0] - ox) / h + _TINY).astype(np.int64)
        v0 = np.floor((lo[:, 1] - oy) / h - _TINY).astype(np.int64)
        v1 = np.floor((hi[:, 1] - oy) / h + _TINY).astype(np.int64)
        out = np.full(len(lo), np.inf)
        ok = (u0 >= 0) & (v0 >= 0) & (u1 < nu) & (v1 < nv)
        if not ok.any():
            return out
        u0, u1, v0, v1 = u0[ok], u1[ok], v0[ok], v1[ok]
        if np.array_equal(u0, u1) and np.array_equal(v0, v1):  # points inside their cells: the raster itself
            out[ok] = self.floor_m[u0, v0]
            return out
        kv = np.floor(np.log2(v1 - v0 + 1)).astype(np.int64)
        rows = u1 - u0 + 1
        first = np.cumsum(rows) - rows  # where each box's rows start in the expanded list
        box = np.repeat(np.arange(len(u0)), rows)
        start = kv * size + u0 * nv - first * nv  # + (row number in the list) * nv: the row's start in its level
        run = start[box] + np.arange(box.size) * nv
        best = np.maximum(flat[run + v0[box]], flat[run + (v1 - (1 << kv) + 1)[box]])
        out[ok] = np.maximum.reduceat(best, first)
        return out

    @property
    def shape(self) -> tuple[int, int]:
        return (int(self.floor_m.shape[0]), int(self.floor_m.shape[1]))

    def cell_of(self, x_m: float, y_m: float) -> tuple[int, int]:
        u = int(math.floor((x_m - self.origin_m[0]) / self.h_m))
        v = int(math.floor((y_m - self.origin_m[1]) / self.h_m))
        return (u, v)

    def floor_at(self, x_m: float, y_m: float) -> float:
        """Conservative floor at a point: the max over the fine cells touching it (inf outside the raster)."""
        return self.box_floor(x_m, y_m, x_m, y_m)

    def box_floor(self, x0_m: float, y0_m: float, x1_m: float, y1_m: float, raster: np.ndarray | None = None) -> float:
        """Max floor over every fine cell the closed box [x0, x1] x [y0, y1] touches (inf if it leaves the raster)."""
        ox, oy = self.origin_m
        h = self.h_m
        u0 = math.floor((x0_m - ox) / h - _TINY)
        u1 = math.floor((x1_m - ox) / h + _TINY)
        v0 = math.floor((y0_m - oy) / h - _TINY)
        v1 = math.floor((y1_m - oy) / h + _TINY)
        nu, nv = self.shape
        if u0 < 0 or v0 < 0 or u1 >= nu or v1 >= nv:
            return math.inf
        grid = self.floor_m if raster is None else raster
        return float(grid[u0:u1 + 1, v0:v1 + 1].max())

    def clear(self, a: np.ndarray, b: np.ndarray, deficit: float | None = None) -> bool:
        """Is the segment a->b clear? `clear_many` for one segment (raster first, exact where it says no).

        deficit: the segment's raster deficit when the caller already has it (from a batched `deficits`).
        """
        a1, b1 = np.asarray(a, float)[None, :], np.asarray(b, float)[None, :]
        return bool(self.clear_many(a1, b1, None if deficit is None else np.array([deficit]))[0])

    def _boxes(self) -> tuple[np.ndarray, np.ndarray]:
        """The buildings as few boxes: runs of equal-height cells merged into rectangles (cached)."""
        if self._rects is None:
            object.__setattr__(self, "_rects", building_boxes(self.heights_m, self.cell_m))
        return self._rects  # type: ignore[return-value]

    def exact_distance(self, a: np.ndarray, b: np.ndarray) -> float:
        """Smallest 3-D distance from segment a->b to any building box (inf when none is within clearance)."""
        return float(self.exact_distances(np.asarray(a, float)[None, :], np.asarray(b, float)[None, :])[0])

    def exact_distances(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Batched `exact_distance` for segments a[i] -> b[i]: every (segment, nearby box) pair in one evaluation."""
        lo, hi = self._boxes()
        m = len(a)
        out = np.full(m, math.inf)
        if lo.shape[0] == 0 or m == 0:
            return out
        reach = self.clearance_m + 1e-6
        s_lo = np.minimum(a, b) - reach
        s_hi = np.maximum(a, b) + reach
        seg, box = np.nonzero(((lo <= s_hi[:, None, :]) & (hi >= s_lo[:, None, :])).all(axis=2))
        if seg.size:
            np.minimum.at(out, seg, np.sqrt(_segment_box_dist2(a[seg], b[seg], lo[box], hi[box])))
        return out

    def point_floors(self, x_m: np.ndarray, y_m: np.ndarray) -> np.ndarray:
        """Exact lowest clear z at points, 2 mm over the exact floor (inf where the area or a no-fly zone forbids
        it)."""
        x = np.asarray(x_m, float)
        y = np.asarray(y_m, float)
        lo, hi = self._boxes()
        out = boxes_floor(lo, hi, self.clearance_m + 2e-3, x.ravel(), y.ravel()).reshape(x.shape)
        return np.where(self._blocked_at(x, y), np.inf, out)

    def _blocked_at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        ox, oy = self.origin_m
        nu, nv = self.shape
        finite = np.isfinite(x) & np.isfinite(y)  # a non-finite point is blocked
        u = np.floor((np.where(finite, x, ox - 1.0) - ox) / self.h_m).astype(np.int64)
        v = np.floor((np.where(finite, y, oy - 1.0) - oy) / self.h_m).astype(np.int64)
        ok = (u >= 0) & (v >= 0) & (u < nu) & (v < nv)
        res = np.ones(x.shape, bool)
        res[ok] = np.isinf(self.blocked_m[u[ok], v[ok]])
        return res

    def _ring(self) -> tuple[np.ndarray, float, np.ndarray, float, float, np.ndarray]:
        """The raster tests' static data (built once): the raster with a ring of +inf around it, flattened, its row
        stride, the origin, the raster's shape and column numbers 0, 1, 2, ... (as many as a leg across it
        crosses grid lines; a longer one makes its own)."""
        if self._padded is None:
            nu, nv = self.shape
            grid = np.pad(self.floor_m, 1, constant_values=np.inf)
            object.__setattr__(self, "_padded", (grid.ravel(), float(grid.shape[1]), np.asarray(self.origin_m, float),
                                                 float(nu), float(nv), np.arange(max(nu, nv) + 3, dtype=float)))
        return self._padded  # type: ignore[return-value]

    def deficits(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Batched `segment_deficit` for segments a[i] -> b[i] (m x 3 arrays); same exact raster test.

        Most callers pass a handful of segments, so the numpy call count is what it costs: grid units throughout,
        one flat gather per part, the +inf ring instead of bounds tests (an end off the raster touches it; the
        segment between two ends on it stays on it).
        """
        a = np.asarray(a, float)
        b = np.asarray(b, float)
        m = a.shape[0]
        if m == 0:
            return np.zeros(0)
        flat, stride, o2, nu, nv, cols = self._ring()
        e = np.concatenate((a, b))
        g = (e[:, :2] - o2) / self.h_m  # both ends in grid units (divided, as `_pieces` does: the same cells)
        ga, gb = g[:m], g[m:]
        dg = gb - ga
        first = np.ceil(np.minimum(ga, gb))  # the first grid line crossed per axis, and how many
        count = np.floor(np.maximum(ga, gb)) - first + 1.0
        wx, wy = (int(w) for w in count.max(axis=0))
        if max(wx, wy) > cols.size:  # a leg longer than the raster is wide (one end far off it)
            cols = np.arange(max(wx, wy), dtype=float)
        za = a[:, 2:3]
        dz = b[:, 2:3] - za
        base = stride + 1.0  # flat index of raster cell (0, 0) in the ringed grid
        if wx or wy:
            # breakpoints: 0, 1 and every grid-line crossing (the unused columns of a row at 1: empty pieces)
            step = np.where(dg == 0.0, np.inf, dg)
            t = np.empty((m, 2 + wx + wy))
            t[:, :2] = (0.0, 1.0)
            for k, lo, w in ((0, 2, wx), (1, 2 + wx, wy)):
                if w:
                    tk = t[:, lo:lo + w]
                    np.divide(first[:, k:k + 1] + cols[:w] - ga[:, k:k + 1], step[:, k:k + 1], out=tk)
                    tk[cols[:w] >= count[:, k:k + 1]] = 1.0
            t.sort(axis=1)
            z = za + t * dz
            zmin = np.minimum(z[:, :-1], z[:, 1:])  # the lowest point of each piece, and the cell it lies in
            tm = (t[:, :-1] + t[:, 1:]) * 0.5
            idx = np.floor(ga[:, 0:1] + tm * dg[:, 0:1]) * stride
            idx += np.floor(ga[:, 1:2] + tm * dg[:, 1:2])
            idx += base
            worst = (flat.take(idx.astype(np.int64), mode="clip") - zmin).max(axis=1)
        else:
            idx = np.floor(ga[:, 0] + 0.5 * dg[:, 0]) * stride + np.floor(ga[:, 1] + 0.5 * dg[:, 1]) + base
            worst = flat.take(idx.astype(np.int64), mode="clip") - np.minimum(a[:, 2], b[:, 2])
        # end points: every fine cell they touch (they may sit on a grid line); off the raster: the ring
        u = np.floor(g[:, 0:1] + _ON_LINE)
        v = np.floor(g[:, 1:2] + _ON_LINE)
        np.minimum(np.maximum(u, -1.0, out=u), nu, out=u)
        np.minimum(np.maximum(v, -1.0, out=v), nv, out=v)
        idx = (u * stride)[:, :, None] + v[:, None, :] + base
        f = flat.take(idx.astype(np.int64)).reshape(2 * m, 4).max(axis=1) - e[:, 2]
        return np.maximum(worst, np.maximum(f[:m], f[m:]))

    def floor_profile(self, a_xy: np.ndarray, b_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The raster floor under the horizontal line a -> b: breakpoints t (0 .. 1, where it crosses grid lines)
        and the floor over each piece between them (inf off the raster). Flying at or above the floor over each
        piece is what `deficits` calls clear. The pieces of `_pieces`, read in one flat gather through the ring
        of +inf (ridges ask for one profile per leg)."""
        if not math.isfinite(float(a_xy[0]) + float(a_xy[1]) + float(b_xy[0]) + float(b_xy[1])):
            return np.array([0.0, 1.0]), np.array([np.inf])  # no such place: not flyable
        t, u, v = self._pieces(a_xy, b_xy)
        if t.size < 2:
            return np.array([0.0, 1.0]), np.array([self.floor_at(float(a_xy[0]), float(a_xy[1]))])
        nu, nv = self.shape
        flat = self._ring()[0]
        np.minimum(np.maximum(u, -1, out=u), nu, out=u)  # off the raster: the ring
        np.minimum(np.maximum(v, -1, out=v), nv, out=v)
        return t, flat.take((u + 1) * (nv + 2) + (v + 1))

    def _pieces(self, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The segment a -> b (x, y used) cut at every grid line it crosses: breakpoints t (0 .. 1) and, per piece
        between them, the fine cell (u, v) it lies in (its midpoint's; may be off the raster). Scalar set-up:
        one segment a call (`floor_profile`, the scalar `segment_deficit`)."""
        h = self.h_m
        ox, oy = self.origin_m
        cols = self._ring()[5]
        ax, ay, bx, by = float(a[0]), float(a[1]), float(b[0]), float(b[1])
        parts = [np.array([0.0, 1.0])]
        for a0, b0, o in ((ax, bx, ox), (ay, by, oy)):
            d = b0 - a0
            if abs(d) > 1e-12:
                g0, g1 = sorted(((a0 - o) / h, (b0 - o) / h))
                first = math.ceil(g0)
                count = math.floor(g1) - first + 1
                if count > 0:
                    lines = cols[:count] if count <= cols.size else np.arange(count, dtype=float)
                    parts.append(((lines + first) * h + o - a0) / d)
        t = np.concatenate(parts)
        np.minimum(np.maximum(t, 0.0, out=t), 1.0, out=t)
        t.sort()
        t = t[np.concatenate(([True], t[1:] != t[:-1]))]  # np.unique, without its overhead
        tm = (t[:-1] + t[1:]) * 0.5
        u = np.floor((ax + tm * (bx - ax) - ox) / h).astype(np.int64)
        v = np.floor((ay + tm * (by - ay) - oy) / h).astype(np.int64)
        return t, u, v

    def clear_many(self, a: np.ndarray, b: np.ndarray, deficits: np.ndarray | None = None) -> np.ndarray:
        """Batched `clear`: the raster for all segments at once, one batched exact test where it says no."""
        a = np.asarray(a, float)
        b = np.asarray(b, float)
        dfc = self.deficits(a, b) if deficits is None else deficits
        ok = dfc <= 0.0
        rest = np.flatnonzero(~ok & np.isfinite(dfc))  # infinite: the area edge or a no-fly zone
        if rest.size:
            ok[rest] = self.exact_distances(a[rest], b[rest]) >= self.clearance_m
        return ok

    def point_floor(self, x_m: float, y_m: float) -> float:
        """Exact lowest clear z at a point (inf where the area or a no-fly zone forbids it)."""
        return float(self.point_floors(np.array([x_m]), np.array([y_m]))[0])

    def segment_deficit(self, a: np.ndarray, b: np.ndarray, raster: np.ndarray | None = None) -> float:
        """max over fine cells the segment a->b crosses of (floor - lowest z of the segment inside that cell).

        <= 0 means the whole segment is >= clearance from every building (and inside the area, outside no-fly
        zones). Exact on the raster: the segment is cut at every grid line it crosses.
        """
        if raster is None:
            return float(self.deficits(np.asarray(a, float)[None, :], np.asarray(b, float)[None, :])[0])
        t, u, v = self._pieces(a, b)
        z = a[2] + t * (b[2] - a[2])
        zmin = np.minimum(z[:-1], z[1:]) if t.size > 1 else z[:1]
        nu, nv = self.shape
        grid = self.floor_m if raster is None else raster
        worst = -math.inf
        # each sub-interval lies in one cell (its midpoint's); the end points are checked in every touching cell
        if t.size > 1:
            if np.any((u < 0) | (v < 0) | (u >= nu) | (v >= nv)):
                return math.inf
            worst = float(np.max(grid[u, v] - zmin))
        for p in (a, b):
            worst = max(worst, self.box_floor(p[0], p[1], p[0], p[1], grid) - p[2])
        return worst

    def layer_mask(self, z_m: float) -> np.ndarray:
        """Fine cells flyable at altitude z_m."""
        return self.floor_m <= z_m

    def _labels_at(self, key: float) -> np.ndarray:
        lab = self._labels.get(key)  # type: ignore[call-overload]
        if lab is None:
            lab, _ = ndimage.label(self.floor_m <= key, structure=np.ones((3, 3), bool))
            self._labels[key] = lab  # type: ignore[index]
        return lab

    def _graph_at(self, key: float, block: int = 1) -> tuple[csr_matrix, np.ndarray]:
        """The grid graph of the cells free at level `key` (cached); block > 1: of block x block groups of fine
        cells, a group free when all its cells are (the raster's edge padded as blocked)."""
        cached = self._graphs.get((key, block))  # type: ignore[call-overload]
        if cached is None:
            free = self.floor_m <= key
            if block > 1:
                nu, nv = free.shape
                hu, hv = -(-nu // block), -(-nv // block)
                grid = np.zeros((hu * block, hv * block), bool)
                grid[:nu, :nv] = free
                free = grid.reshape(hu, block, hv, block).all(axis=(1, 3))
            cached = (_grid_graph(free, self.h_m * block), free)
            self._graphs[(key, block)] = cached  # type: ignore[index]
        return cached

    def _connected(self, su: int, sv: int, gu: int, gv: int, key: float) -> bool:
        """Can the two cells be joined through cells free at level `key`? (components, cached per level)

        A blocked end cell counts as touching the components of its free neighbours.
        """
        lab = self._labels_at(key)
        return bool(_touch(lab, su, sv) & _touch(lab, gu, gv))

    def lowest_connected_level(self, start_xy: tuple[float, float], goal_xy: tuple[float, float], low_m: float,
                               below_m: float) -> float | None:
        """The lowest routing level from low_m up (low_m itself, then the 2.5 m steps of `_level_key`) at
        which the two points' cells are joined through free cells, if one lies below below_m (component labels,
        cached per level: no path search)."""
        ends = self._end_cells(start_xy, goal_xy)
        if ends is None:
            return None
        z = low_m
        while z < below_m:
            key = self._level_key(z)
            if self._connected(*ends, key):
                return z
            z = key + 2.5
        return None

    def _end_cells(self, start_xy: tuple[float, float],
                   goal_xy: tuple[float, float]) -> tuple[int, int, int, int] | None:
        """The fine cells (su, sv, gu, gv) of a leg's two ends, or None when either is off the raster."""
        su, sv = self.cell_of(*start_xy)
        gu, gv = self.cell_of(*goal_xy)
        nu, nv = self.shape
        if not (0 <= su < nu and 0 <= sv < nv and 0 <= gu < nu and 0 <= gv < nv):
            return None
        return su, sv, gu, gv

    def _level_key(self, z_m: float) -> float:
        """The routing level z_m is quantised DOWN to: 2.5 m steps, 0.25 m within 1 m of the band top. Graphs and
        component labels are built once per level and cached; what is free at the quantised level is free at z_m
        too."""
        if z_m > self.altitude_max_m - 1.0:
            return math.floor(z_m * 4.0) / 4.0
        return math.floor(z_m / 2.5) * 2.5

    def route(self, start_xy: tuple[float, float], goal_xy: tuple[float, float], z_m: float,
              longer_than_m: float | None = None) -> list[tuple[float, float]] | None:
        """Shortest 8-connected path through fine cells flyable at z_m, string-pulled; None when disconnected.

        Returns intermediate corner points (start and goal excluded) such that every horizontal leg at z_m is
        clear by `segment_deficit`. longer_than_m: also None when the path is sure to be at least that long (the
        caller has a shorter way): the grid path then is not string-pulled, the costly part of a route.
        """
        memo = (float(start_xy[0]), float(start_xy[1]), float(goal_xy[0]), float(goal_xy[1]), float(z_m))
        if memo in self._routes:  # a pure query: the constructions of one drone ask some legs more than once
            hit = self._routes[memo]
            return None if hit is None else list(hit)
        found = self._route(start_xy, goal_xy, z_m, longer_than_m)
        if found is _TOO_LONG:
            return None  # not memoised: the answer depends on the caller's bound
        if len(self._routes) > 4096:
            self._routes.clear()
        self._routes[memo] = found
        return None if found is None else list(found)

    def _route(self, start_xy: tuple[float, float], goal_xy: tuple[float, float], z_m: float,
               longer_than_m: float | None = None) -> list[tuple[float, float]] | None:
        ends = self._end_cells(start_xy, goal_xy)
        if ends is None:
            return None
        su, sv, gu, gv = ends
        key = self._level_key(z_m)
        if not self._connected(su, sv, gu, gv, key):
            return None
        cells = self._route_window(su, sv, gu, gv, key)
        if cells is not None:
            if longer_than_m is not None and self._surely_longer(cells, longer_than_m):
                return _TOO_LONG
            return self._pull(cells, start_xy, goal_xy, z_m)
        # the detour leaves the window: the whole raster, first in 2 x 2 groups (a quarter of the nodes; for a
        # long detour the few decimetres that grain costs do not matter), then in fine cells if that fails
        for block in (2, 1):
            cells = self._route_full(su, sv, gu, gv, key, block)
            found = None if cells is None else self._pull(cells, start_xy, goal_xy, z_m)
            if found is not None:
                return found
        return None

    def _surely_longer(self, cells: list[tuple[int, int]], length_m: float) -> bool:
        """Whether every string pulling of this 8-connected grid path is at least length_m long.

        A shortest 8-connected path is at most 1/cos(22.5 deg) = 1.0824 x the shortest path through the same
        free cells, plus a cell at each end (start and goal sit anywhere in their cells).
        """
        c = np.asarray(cells, float)
        steps = np.abs(np.diff(c, axis=0))
        grid_m = self.h_m * float(np.sum(np.where(steps.min(axis=1) > 0, math.sqrt(2.0), 1.0)))
        return (grid_m - 2.0 * math.sqrt(2.0) * self.h_m) / 1.0824 >= length_m

    def _route_window(self, su: int, sv: int, gu: int, gv: int, key: float) -> list[tuple[int, int]] | None:
        """Dijkstra on a small window around the two cells (cheap to build); None if the path leaves it."""
        nu, nv = self.shape
        pad = max(6, max(abs(su - gu), abs(sv - gv)) // 2 + 4)
        u0, u1 = max(0, min(su, gu) - pad), min(nu, max(su, gu) + pad + 1)
        v0, v1 = max(0, min(sv, gv) - pad), min(nv, max(sv, gv) + pad + 1)
        free = self.floor_m[u0:u1, v0:v1] <= key
        free[su - u0, sv - v0] = free[gu - u0, gv - v0] = True
        wn = v1 - v0
        src, dst = (su - u0) * wn + (sv - v0), (gu - u0) * wn + (gv - v0)
        dist, pred = csgraph.dijkstra(_grid_graph(free, self.h_m), indices=src, return_predecessors=True,
                                      directed=True)
        if not np.isfinite(dist[dst]):
            return None
        chain = [dst]
        while chain[-1] != src:
            chain.append(int(pred[chain[-1]]))
        chain.reverse()
        return [((c // wn) + u0, (c % wn) + v0) for c in chain]

    def _route_full(self, su: int, sv: int, gu: int, gv: int, key: float,
                    block: int = 1) -> list[tuple[float, float]] | None:
        """Dijkstra on the cached whole-raster graph of the level, with a growing search radius.

        block > 1: on the graph of block x block groups (see `_graph_at`); the path is returned in fine-cell
        coordinates of the group centres (fractional), which `_pull` turns into points.
        """
        graph, free = self._graph_at(key, block)
        nu, nv = free.shape
        bu, bv, eu, ev = su // block, sv // block, gu // block, gv // block

        def sources(u: int, v: int) -> list[int]:
            if free[u, v]:
                return [u * nv + v]
            return [uu * nv + vv for uu in range(max(0, u - 1), min(nu, u + 2))
                    for vv in range(max(0, v - 1), min(nv, v + 2)) if free[uu, vv]]

        src, dst = sources(bu, bv), sources(eu, ev)
        if not src or not dst:
            return None
        straight = self.h_m * math.hypot(su - gu, sv - gv)
        for limit in (1.6 * straight + 12.0, 4.0 * straight + 40.0, np.inf):  # the search region grows only if
            dist, pred, _ = csgraph.dijkstra(graph, indices=src, return_predecessors=True, directed=True,
                                             min_only=True, limit=limit)  # the detour is long (path exists)
            if np.isfinite(dist[dst]).any():
                break
        end = dst[int(np.argmin(dist[dst]))]
        if not np.isfinite(dist[end]):
            return None
        chain = [end]
        while pred[chain[-1]] >= 0:
            chain.append(int(pred[chain[-1]]))
        chain.reverse()
        off = (block - 1) / 2.0  # fine-cell coordinate of a group's centre (between cells when block is even)
        cells = [(float(su), float(sv)), *[(block * (c // nv) + off, block * (c % nv) + off) for c in chain],
                 (float(gu), float(gv))]
        return [c for k, c in enumerate(cells) if k == 0 or c != cells[k - 1]]

    def _pull(self, cells: list[tuple[float, float]], start_xy: tuple[float, float], goal_xy: tuple[float, float],
              z_m: float) -> list[tuple[float, float]] | None:
        ox, oy = self.origin_m
        # keep the cells where the grid path turns (a straight run between turns is one visible leg anyway)
        inner = np.array(cells[1:-1], dtype=float).reshape(-1, 2)
        if len(inner) > 2:
            step = np.diff(inner, axis=0)
            turn = np.any(step[1:] != step[:-1], axis=1)
            inner = inner[np.concatenate([[True], turn, [True]])]
        mids = np.column_stack([ox + (inner[:, 0] + 0.5) * self.h_m, oy + (inner[:, 1] + 0.5) * self.h_m])
        xy = np.vstack([np.array([start_xy]), mids, np.array([goal_xy])])
        arr = np.column_stack([xy, np.full(len(xy), z_m)])
        # string pulling: from each kept point, jump to the farthest point still visible (the raster decides
        # between cell centres; the exact test is needed only for legs that touch the start or the goal, which
        # may sit in cells the conservative raster calls blocked)
        exact_start = self.box_floor(start_xy[0], start_xy[1], start_xy[0], start_xy[1]) > z_m
        exact_goal = self.box_floor(goal_xy[0], goal_xy[1], goal_xy[0], goal_xy[1]) > z_m
        out: list[tuple[float, float]] = []
        last = len(arr) - 1
        i = 0
        while i < last:
            j = self._farthest_visible(arr, i, exact_start and i == 0, exact_goal)
            if j is None:
                return None
            if j != last:
                out.append((float(arr[j, 0]), float(arr[j, 1])))
            i = j
        return out

    def _farthest_visible(self, pts: np.ndarray, i: int, exact_from: bool, exact_goal: bool) -> int | None:
        """The goal if visible from pts[i], else the end of the visible prefix pts[i+1..]; None if pts[i+1] is not.

        The prefix is tested in chunks of growing size (most prefixes are short), the goal with the first chunk:
        one batched raster call each, and one batched exact test for the legs the raster cannot decide.
        """
        last = len(pts) - 1
        lo, size = i + 1, 16
        while lo < last or lo == i + 1:
            hi = min(last, lo + size)
            first = lo == i + 1
            ends = np.vstack([pts[lo:hi], pts[last:]]) if first else pts[lo:hi]
            starts = np.repeat(pts[i:i + 1], len(ends), axis=0)
            dfc = self.deficits(starts, ends)
            vis = dfc <= 0.0
            unsure = ~vis & np.isfinite(dfc)
            if not exact_from:  # then only the leg to the goal may need the exact test
                unsure[:-1] = False
                unsure[-1] &= first and exact_goal
            if unsure.any():
                vis[unsure] = self.exact_distances(starts[unsure], ends[unsure]) >= self.clearance_m
            if first:
                if vis[-1]:
                    return last
                vis = vis[:-1]
                if not vis.size or not vis[0]:
                    return None
            if not vis.all():
                return lo + int(np.argmin(vis)) - 1
            lo, size = hi, 2 * size
        return last - 1


def _touch(lab: np.ndarray, u: int, v: int) -> set[int]:
    if lab[u, v]:
        return {int(lab[u, v])}
    nu, nv = lab.shape
    block = lab[max(0, u - 1):min(nu, u + 2), max(0, v - 1):min(nv, v + 2)]
    return {int(c) for c in np.unique(block) if c}


def _segment_box_dist2(a: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Exact squared distance from segment a[i]->b[i] to box [lo_i, hi_i], per row (all m x 3).

    Along the segment the squared distance is a convex piecewise quadratic whose pieces change where the point
    crosses a face plane; its minimum is at an end, a break point, or a piece's own stationary point.
    """
    m = lo.shape[0]
    d = b - a
    d6 = np.concatenate((d, d), axis=1)
    brk = np.divide(np.concatenate((lo - a, hi - a), axis=1), d6, out=np.zeros((m, 6)), where=d6 != 0.0)
    s = np.empty((m, 8))  # 0, the six face crossings (clipped to the segment), 1
    s[:, 0], s[:, 7] = 0.0, 1.0
    np.minimum(np.maximum(brk, 0.0, out=s[:, 1:7]), 1.0, out=s[:, 1:7])
    s.sort(axis=1)
    a3, d3, lo3, hi3 = a[:, None, :], d[:, None, :], lo[:, None, :], hi[:, None, :]
    mid = 0.5 * (s[:, :-1] + s[:, 1:])
    pm = a3 + mid[:, :, None] * d3  # per piece, which faces are active (the point below lo or above hi)
    below = pm < lo3
    active = below | (pm > hi3)
    dd = np.where(active, d3, 0.0)
    den = np.einsum("ijk,ijk->ij", dd, dd)
    star = np.divide(-np.einsum("ijk,ijk->ij", dd, a3 - np.where(below, lo3, hi3)), den, out=mid, where=den > 1e-18)
    np.minimum(np.maximum(star, s[:, :-1], out=star), s[:, 1:], out=star)
    p = a3 + np.concatenate((s, star), axis=1)[:, :, None] * d3  # every candidate minimiser, evaluated at once
    g = np.maximum(np.maximum(lo3 - p, p - hi3), 0.0)
    return np.einsum("ijk,ijk->ij", g, g).min(axis=1)


_STEPS = ((-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1))  # in increasing flat offset


def _grid_graph(free: np.ndarray, h: float) -> csr_matrix:
    """8-connected graph over free cells; a diagonal step needs both cells beside it free (no corner cutting).

    Symmetric (each edge stored both ways), for `csgraph.dijkstra(..., directed=True)`. Built straight in CSR
    form: per cell its usable steps in increasing neighbour order (no COO sort; the whole raster's graph is
    built per routing level).
    """
    nu, nv = free.shape
    n = nu * nv
    ring = np.zeros((nu + 2, nv + 2), bool)
    ring[1:-1, 1:-1] = free
    ok = np.empty((n, len(_STEPS)), bool)
    weight = np.empty(len(_STEPS))
    shift = np.empty(len(_STEPS), np.int64)
    for k, (du, dv) in enumerate(_STEPS):
        step = free & ring[1 + du:nu + 1 + du, 1 + dv:nv + 1 + dv]
        if du and dv:
            step &= ring[1 + du:nu + 1 + du, 1:-1] & ring[1:-1, 1 + dv:nv + 1 + dv]
        ok[:, k] = step.ravel()
        weight[k] = h * math.hypot(du, dv)
        shift[k] = du * nv + dv
    slot = np.flatnonzero(ok)  # cell-major, steps in order (8 a cell)
    cell, k = slot >> 3, slot & 7
    indptr = np.zeros(n + 1, np.int64)
    np.cumsum(np.bincount(cell, minlength=n), out=indptr[1:])
    graph = csr_matrix((weight[k], cell + shift[k], indptr), shape=(n, n))
    graph.has_sorted_indices = True
    return graph


def build_airspace(world: World) -> Airspace:
    """Rasterise the world's buildings, area and no-fly zones into the conservative fine floor."""
    city = world.city
    lim = world.scenario.limits
    cell = city.cell_m
    factor = max(2, math.ceil(cell / 1.25 - 1e-9))
    h = cell / factor
    (ax0, ay0), (ax1, ay1) = world.area_m
    pad_lo_x = math.ceil(-ax0 / h - 1e-9)
    pad_lo_y = math.ceil(-ay0 / h - 1e-9)
    pad_hi_x = math.ceil((ax1 - city.size_m) / h - 1e-9)
    pad_hi_y = math.ceil((ay1 - city.size_m) / h - 1e-9)
    fine = np.kron(city.heights_m, np.ones((factor, factor)))
    fine = np.where(fine > 0, fine, -np.inf)
    fine = np.pad(fine, ((pad_lo_x, pad_hi_x), (pad_lo_y, pad_hi_y)), constant_values=-np.inf)
    c = lim.clearance_m
    floor = dilated_floor(city.heights_m, factor, h, c, (pad_lo_x, pad_hi_x, pad_lo_y, pad_hi_y))
    floor = np.where(np.isfinite(floor), floor, 0.0)
    floor = np.maximum(floor, np.where(np.isfinite(fine), fine + c, 0.0))
    ox, oy = -pad_lo_x * h, -pad_lo_y * h
    nu, nv = floor.shape
    x_lo = ox + np.arange(nu) * h
    y_lo = oy + np.arange(nv) * h
    outside = ((x_lo < ax0 - 1e-9) | (x_lo + h > ax1 + 1e-9))[:, None] | \
        ((y_lo < ay0 - 1e-9) | (y_lo + h > ay1 + 1e-9))[None, :]
    floor[outside] = np.inf
    blocked = np.where(outside, np.inf, 0.0)
    if not world.no_fly.is_empty:
        xc, yc = np.meshgrid(x_lo + h / 2, y_lo + h / 2, indexing="ij")
        grown = world.no_fly.buffer(h * 0.7072 + 1e-6)
        inside = np.asarray(shapely.intersects_xy(grown, xc.ravel(), yc.ravel()), bool).reshape(nu, nv)
        floor[inside] = np.inf
        blocked[inside] = np.inf
    floor.setflags(write=False)
    blocked.setflags(write=False)
    air = Airspace((ox, oy), h, floor, lim.altitude_min_m, lim.altitude_max_m, blocked, city.heights_m, cell,
                   lim.clearance_m)
    air.build_table()  # static: every SCP iteration's corridor boxes query it
    return air
