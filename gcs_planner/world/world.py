"""The world a planner flies in: city, pads, flyable airspace and keep-out, built once from a scenario.

Flyable airspace: a point is flyable iff it lies in the altitude band, inside the operating area, outside every
no-fly zone, and at least ``clearance_m`` in 3-D from every building (buildings are full-cell prisms from the
ground). Over a column (x, y) that means ``z >= floor(x, y)`` with

    floor(x, y) = max over building cells at horizontal distance d < clearance of  roof + sqrt(clearance^2 - d^2)

(0 where no building is that close). Buildings taller than ``altitude_max_m - clearance_m`` cannot be overflown:
they and everything horizontally closer than ``clearance_m`` to them form the *keep-out*, unflyable at every
altitude (a conservative superset of the columns whose floor is above the band).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import shapely
from scipy import ndimage
from shapely.geometry import Point, Polygon
from shapely.ops import unary_union

from gcs_planner.errors import ScenarioError
from gcs_planner.world.city import City, generate_city
from gcs_planner.world.floors import boxes_floor, building_boxes
from gcs_planner.world.scenario import Scenario

Point2 = tuple[float, float]

_EPS = 1e-9


@dataclass(frozen=True, eq=False)
class World:
    """Everything geometric a planner needs, derived from one Scenario (read-only arrays).

    Attributes:
        scenario: the validated scenario.
        city: building heights, ``heights_m[i, j]`` = x index i, y index j.
        pads_m: one (x, y) launch/landing pad per drone (scenario pads or default pads in the margin).
        tall_mask: cells whose building is taller than altitude_max_m - clearance_m (cannot be overflown).
        keepout_mask: cells any part of which is horizontally closer than clearance_m to a tall cell.
        keepout: the exact horizontal keep-out: tall cells buffered by clearance_m (shapely, may be empty).
        no_fly: union of the no-fly zones (shapely, may be empty).
        forbidden: keepout | no_fly: horizontal region unflyable at every altitude.
    """

    scenario: Scenario
    city: City
    pads_m: tuple[Point2, ...]
    tall_mask: np.ndarray
    keepout_mask: np.ndarray
    keepout: shapely.Geometry
    no_fly: shapely.Geometry
    forbidden: shapely.Geometry
    _boxes: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False, compare=False)  # buildings

    # --- convenience -----------------------------------------------------------------------------------
    @property
    def clearance_m(self) -> float:
        return self.scenario.limits.clearance_m

    @property
    def altitude_min_m(self) -> float:
        return self.scenario.limits.altitude_min_m

    @property
    def altitude_max_m(self) -> float:
        return self.scenario.limits.altitude_max_m

    @property
    def area_m(self) -> tuple[Point2, Point2]:
        return self.scenario.area_m

    @property
    def street_mask(self) -> np.ndarray:
        """True on street cells (no building): the screening area."""
        return self.city.street_mask

    # --- airspace --------------------------------------------------------------------------------------
    def clearance_floor_m(self, x_m: np.ndarray | float, y_m: np.ndarray | float) -> np.ndarray:
        """Lowest z (m) with >= clearance_m 3-D distance to every building, per (x, y); 0 where none is near.

        Vectorised over numpy arrays of x and y (same shape); ignores the band, area and no-fly zones.
        """
        x, y = np.broadcast_arrays(np.asarray(x_m, float), np.asarray(y_m, float))
        if self._boxes is None:
            object.__setattr__(self, "_boxes", building_boxes(self.city.heights_m, self.city.cell_m))
        lo, hi = self._boxes  # type: ignore[misc]
        return boxes_floor(lo, hi, self.clearance_m, x.ravel(), y.ravel()).reshape(x.shape)

    def min_safe_z_m(self, x_m: float, y_m: float) -> float:
        """Lowest z (m) in the altitude band at (x, y) with >= clearance_m to all buildings; inf if none.

        Only buildings and the band are considered (use is_flyable for area and no-fly zones).
        """
        floor = float(self.clearance_floor_m(x_m, y_m))
        z = max(floor, self.altitude_min_m)
        return z if z <= self.altitude_max_m + _EPS else math.inf

    def min_safe_z_array_m(self, x_m: np.ndarray, y_m: np.ndarray) -> np.ndarray:
        """Vectorised min_safe_z_m (inf where the band holds no safe altitude)."""
        z = np.maximum(self.clearance_floor_m(x_m, y_m), self.altitude_min_m)
        return np.where(z <= self.altitude_max_m + _EPS, z, np.inf)

    def in_area(self, x_m: float, y_m: float) -> bool:
        (x0, y0), (x1, y1) = self.area_m
        return x0 - _EPS <= x_m <= x1 + _EPS and y0 - _EPS <= y_m <= y1 + _EPS

    def in_no_fly(self, x_m: float, y_m: float) -> bool:
        """True strictly inside a no-fly zone (its boundary may be flown along)."""
        return bool(not self.no_fly.is_empty and self.no_fly.contains(Point(x_m, y_m)))

    def in_keepout(self, x_m: float, y_m: float) -> bool:
        """True where no altitude is flyable because of a tall building (horizontal distance < clearance_m)."""
        return bool(not self.keepout.is_empty and self.keepout.contains(Point(x_m, y_m)))

    def is_flyable(self, x_m: float, y_m: float, z_m: float) -> bool:
        """In the band, in the area, outside no-fly zones, and >= clearance_m (3-D) from every building."""
        lim = self.scenario.limits
        if not (lim.altitude_min_m - _EPS <= z_m <= lim.altitude_max_m + _EPS):
            return False
        if not self.in_area(x_m, y_m) or self.in_no_fly(x_m, y_m):
            return False
        return z_m >= float(self.clearance_floor_m(x_m, y_m)) - _EPS

    def flyable_mask(self, x_m: np.ndarray, y_m: np.ndarray, z_m: np.ndarray) -> np.ndarray:
        """Vectorised is_flyable over arrays of the same shape."""
        x, y, z = (np.asarray(a, float) for a in (x_m, y_m, z_m))
        lim = self.scenario.limits
        (ax0, ay0), (ax1, ay1) = self.area_m
        ok = (z >= lim.altitude_min_m - _EPS) & (z <= lim.altitude_max_m + _EPS)
        ok &= (x >= ax0 - _EPS) & (x <= ax1 + _EPS) & (y >= ay0 - _EPS) & (y <= ay1 + _EPS)
        ok &= z >= self.clearance_floor_m(x, y) - _EPS
        if not self.no_fly.is_empty and np.any(ok):
            inside = shapely.contains_xy(self.no_fly, x, y)
            ok &= ~np.asarray(inside, bool)
        return ok

    def street_cells(self) -> tuple[tuple[int, int], ...]:
        """All street cells (i, j), in row-major order of i then j."""
        ii, jj = np.nonzero(self.street_mask)
        return tuple((int(i), int(j)) for i, j in zip(ii, jj, strict=True))

    def cell_center_m(self, i: int, j: int) -> Point2:
        c = self.city.cell_m
        return ((i + 0.5) * c, (j + 0.5) * c)


def _cells_polygon(mask: np.ndarray, cell_m: float) -> shapely.Geometry:
    ii, jj = np.nonzero(mask)
    if len(ii) == 0:
        return Polygon()
    # runs of cells along j become one box each (fewer, larger boxes for the union), built in one vectorised call
    start = np.ones(len(ii), bool)
    start[1:] = (ii[1:] != ii[:-1]) | (jj[1:] != jj[:-1] + 1)
    first = np.flatnonzero(start)
    last = np.append(first[1:] - 1, len(ii) - 1)
    boxes = shapely.box(ii[first] * cell_m, jj[first] * cell_m, (ii[first] + 1) * cell_m, (jj[last] + 1) * cell_m)
    return shapely.union_all(boxes)


def _keepout_mask(tall: np.ndarray, cell_m: float, clearance_m: float) -> np.ndarray:
    """Cells within horizontal distance < clearance of a tall cell (box-to-box distance)."""
    if not tall.any():
        return np.zeros_like(tall)
    k = int(math.ceil(clearance_m / cell_m)) + 1
    offs = np.arange(-k, k + 1)
    gx = np.maximum(np.abs(offs)[:, None] - 1, 0) * cell_m
    gy = np.maximum(np.abs(offs)[None, :] - 1, 0) * cell_m
    structure = (gx * gx + gy * gy) < clearance_m * clearance_m
    structure[k, k] = True
    return ndimage.binary_dilation(tall, structure=structure)


def build_world(scenario: Scenario) -> World:
    """Generate (or read) the city and derive pads, keep-out and no-fly geometry.

    Raises ScenarioError when the scenario's pads are unsafe or default pads do not fit in the margin.
    """
    city = generate_city(scenario.city)
    lim = scenario.limits
    tall = city.heights_m > lim.altitude_max_m - lim.clearance_m
    tall.setflags(write=False)
    keep_mask = _keepout_mask(tall, city.cell_m, lim.clearance_m)
    keep_mask.setflags(write=False)
    tall_poly = _cells_polygon(tall, city.cell_m)
    keepout = tall_poly.buffer(lim.clearance_m, quad_segs=16) if not tall_poly.is_empty else Polygon()
    no_fly = unary_union([Polygon(z) for z in scenario.no_fly_zones]) if scenario.no_fly_zones else Polygon()
    if not no_fly.is_empty and not no_fly.is_valid:
        no_fly = shapely.make_valid(no_fly)
    forbidden = unary_union([g for g in (keepout, no_fly) if not g.is_empty]) if (
        not keepout.is_empty or not no_fly.is_empty) else Polygon()
    for g in (keepout, no_fly, forbidden):
        shapely.prepare(g)
    if scenario.fleet.pads is not None:
        pads = scenario.fleet.pads[: scenario.fleet.drones]
        _check_pads(scenario, city, no_fly, pads)
    else:
        pads = _default_pads(scenario, city, no_fly)
    return World(scenario, city, tuple(pads), tall, keep_mask, keepout, no_fly, forbidden)


def _horizontal_building_distance(city: City, x: np.ndarray, y: np.ndarray, radius_m: float) -> np.ndarray:
    """Horizontal distance from each point to the nearest building cell, capped at radius_m."""
    cell = city.cell_m
    n = city.size_cells
    out = np.full(np.shape(x), radius_m)
    # only points closer than radius_m to the city square can be closer than that to a building (the pad ring
    # usually lies farther out: then nothing is evaluated)
    size = city.size_m
    gap = np.hypot(np.maximum(np.maximum(-x, x - size), 0.0), np.maximum(np.maximum(-y, y - size), 0.0))
    near = gap < radius_m
    if not near.all():
        if near.any():
            out[near] = _horizontal_building_distance(city, x[near], y[near], radius_m)
        return out
    k = int(math.ceil(radius_m / cell)) + 1
    i0 = np.floor(x / cell).astype(np.int64)
    j0 = np.floor(y / cell).astype(np.int64)
    built = city.heights_m > 0
    for di in range(-k, k + 1):
        ii = i0 + di
        dx = np.maximum(np.maximum(ii * cell - x, x - (ii + 1) * cell), 0.0)
        for dj in range(-k, k + 1):
            jj = j0 + dj
            valid = (ii >= 0) & (ii < n) & (jj >= 0) & (jj < n)
            if not np.any(valid):
                continue
            dy = np.maximum(np.maximum(jj * cell - y, y - (jj + 1) * cell), 0.0)
            b = np.where(valid, built[np.clip(ii, 0, n - 1), np.clip(jj, 0, n - 1)], False)
            out = np.where(b, np.minimum(out, np.hypot(dx, dy)), out)
    return out


def _check_pads(scenario: Scenario, city: City, no_fly: shapely.Geometry, pads: tuple[Point2, ...]) -> None:
    c = scenario.limits.clearance_m
    xs = np.array([p[0] for p in pads])
    ys = np.array([p[1] for p in pads])
    dist = _horizontal_building_distance(city, xs, ys, max(c, 1.0))
    for k, (x, y) in enumerate(pads):
        if dist[k] < c - 1e-9:
            raise ScenarioError(
                f"scenario: fleet.pads[{k}] ({x}, {y}) is {dist[k]:.2f} m from a building, closer than "
                f"limits.clearance_m {c}; move the pad into open ground")
        if not no_fly.is_empty and no_fly.contains(Point(x, y)):
            raise ScenarioError(f"scenario: fleet.pads[{k}] ({x}, {y}) is inside a no-fly zone")


def _default_pads(scenario: Scenario, city: City, no_fly: shapely.Geometry) -> list[Point2]:
    """Pads evenly spread on a ring in the middle of the open margin, safe and separation_m + 1 m apart."""
    n = scenario.fleet.drones
    lim = scenario.limits
    margin = scenario.margin_m
    spacing = lim.separation_m + 1.0
    size = city.size_m
    r = margin / 2.0
    if margin <= 0:
        raise ScenarioError(
            f"scenario: area.margin_m is {margin}: no open margin for the {n} default pads (fleet.drones); "
            "widen area.margin_m or give fleet.pads")
    # ring: the square [-r, size + r]^2, walked counter-clockwise from its south-west corner
    side = size + 2 * r
    perimeter = 4 * side
    step = 0.25
    s = np.arange(0.0, perimeter, step)
    seg = np.minimum((s // side).astype(int), 3)
    u = s - seg * side
    x = np.select([seg == 0, seg == 1, seg == 2, seg == 3], [-r + u, size + r, size + r - u, -r])
    y = np.select([seg == 0, seg == 1, seg == 2, seg == 3], [-r, -r + u, size + r, size + r - u])
    safe = _horizontal_building_distance(city, x, y, max(lim.clearance_m, 1.0)) >= lim.clearance_m
    if not no_fly.is_empty:
        safe &= ~np.asarray(shapely.intersects_xy(no_fly.buffer(lim.separation_m / 2.0), x, y), bool)
    cand = np.nonzero(safe)[0]
    if len(cand) < n:
        raise ScenarioError(
            f"scenario: the open margin (area.margin_m {margin}) cannot hold {n} pads (fleet.drones) at least "
            f"limits.clearance_m {lim.clearance_m} from buildings; widen area.margin_m or give fleet.pads")
    # start in the middle of the south side so pads sit symmetrically around the city
    offset = side / 2.0 - (perimeter / n) / 2.0 if n > 1 else side / 2.0
    chosen: list[int] = []
    for k in range(n):
        target = (offset + k * perimeter / n) % perimeter
        arc = np.abs(s[cand] - target)
        arc = np.minimum(arc, perimeter - arc)
        for idx in cand[np.argsort(arc, kind="stable")]:
            if all(math.hypot(x[idx] - x[m], y[idx] - y[m]) >= spacing - 1e-9 for m in chosen):
                chosen.append(int(idx))
                break
        else:
            raise ScenarioError(
                f"scenario: the open margin (area.margin_m {margin}) cannot hold {n} pads (fleet.drones) spaced "
                f"{spacing:g} m (limits.separation_m + 1) apart; widen area.margin_m, reduce fleet.drones or give "
                "fleet.pads")
    return [(round(float(x[m]), 3), round(float(y[m]), 3)) for m in chosen]
