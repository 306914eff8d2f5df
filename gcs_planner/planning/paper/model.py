"""What the paper's methods see of the world: a height map, the limits, and one reference flight per drone.

The paper's model is vertical only: the obstacle constraint is z >= h_obs(x, y) + d_safe with h_obs the
piecewise-constant building height under the point. Its gradient is needed for the first-order Taylor
expansion; we take central differences on the cell grid (zero height outside the city), evaluated at the cell
under the reference point. That gradient is 0 on flat cells and (h_next - h_prev) / (2 cell) at walls.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gcs_planner.errors import PlanningError
from gcs_planner.planning.trajectories import DroneTrajectory
from gcs_planner.world.allocation import Allocation, reference_flight
from gcs_planner.world.scenario import Limits
from gcs_planner.world.world import World

Point2 = tuple[float, float]


@dataclass(frozen=True, eq=False)
class PaperInputs:
    """The fixed data of one run: city heights, limits, area, fleet speed and the reference flights."""

    heights_m: np.ndarray
    cell_m: float
    limits: Limits
    area_m: tuple[Point2, Point2]
    speed_mps: float
    references: tuple[DroneTrajectory, ...]

    def __post_init__(self) -> None:
        h = np.asarray(self.heights_m, dtype=float)
        if h.ndim != 2 or h.shape[0] != h.shape[1]:
            raise PlanningError(f"paper methods: heights must be a square grid, got shape {h.shape}")
        object.__setattr__(self, "heights_m", h)
        if not self.references:
            raise PlanningError("paper methods: no drones to plan (allocation has no tasks)")

    @property
    def size_cells(self) -> int:
        return int(self.heights_m.shape[0])

    @property
    def box_max_m(self) -> float:
        """The paper's box 0 <= x, y <= S - 1, in metres (S - 1 cells)."""
        return (self.size_cells - 1) * self.cell_m


def inputs_from_world(world: World, allocation: Allocation) -> PaperInputs:
    """Build the inputs from the World and the Allocation: one reference flight (x^0) per task."""
    scenario = world.scenario
    refs = tuple(reference_flight(world, task) for task in allocation.tasks)
    return PaperInputs(
        heights_m=np.asarray(world.city.heights_m, dtype=float),
        cell_m=float(world.city.cell_m),
        limits=scenario.limits,
        area_m=scenario.area_m,
        speed_mps=float(scenario.fleet.speed_mps),
        references=refs,
    )


@dataclass(frozen=True, eq=False)
class HeightMap:
    """h_obs and its central-difference gradient on the grid, padded with one ring of zero-height cells."""

    cell_m: float
    padded_m: np.ndarray  # (S + 2, S + 2); padded_m[i + 1, j + 1] = heights[i, j]
    grad_x: np.ndarray    # same shape, d h / d x (m/m)
    grad_y: np.ndarray

    @classmethod
    def from_heights(cls, heights_m: np.ndarray, cell_m: float) -> HeightMap:
        hp = np.pad(np.asarray(heights_m, dtype=float), 2)  # two rings so the central difference fits
        gx = np.zeros_like(hp)
        gy = np.zeros_like(hp)
        gx[1:-1, :] = (hp[2:, :] - hp[:-2, :]) / (2.0 * cell_m)
        gy[:, 1:-1] = (hp[:, 2:] - hp[:, :-2]) / (2.0 * cell_m)
        return cls(cell_m, hp[1:-1, 1:-1].copy(), gx[1:-1, 1:-1].copy(), gy[1:-1, 1:-1].copy())

    def _index(self, x_m: np.ndarray, y_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = self.padded_m.shape[0]
        i = np.floor(np.asarray(x_m) / self.cell_m).astype(int) + 1
        j = np.floor(np.asarray(y_m) / self.cell_m).astype(int) + 1
        inside = (i >= 0) & (i < n) & (j >= 0) & (j < n)
        return np.clip(i, 0, n - 1), np.clip(j, 0, n - 1), inside

    def height(self, x_m: np.ndarray, y_m: np.ndarray) -> np.ndarray:
        """Building height under each point (0 on streets and outside the city)."""
        i, j, inside = self._index(x_m, y_m)
        return np.where(inside, self.padded_m[i, j], 0.0)

    def gradient(self, x_m: np.ndarray, y_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(dh/dx, dh/dy) at the cell under each point (0 far outside the city)."""
        i, j, inside = self._index(x_m, y_m)
        return np.where(inside, self.grad_x[i, j], 0.0), np.where(inside, self.grad_y[i, j], 0.0)

    def near_building(self, x_m: np.ndarray, y_m: np.ndarray, radius_m: float) -> np.ndarray:
        """True where some building cell lies within horizontal distance radius_m of the point (filtering)."""
        x = np.atleast_1d(np.asarray(x_m, dtype=float))
        y = np.atleast_1d(np.asarray(y_m, dtype=float))
        heights = self.padded_m[1:-1, 1:-1]
        bi, bj = np.nonzero(heights > 0.0)
        if bi.size == 0 or not math.isfinite(radius_m):
            return np.full(x.shape, bi.size > 0)
        c = self.cell_m
        x0, x1, y0, y1 = bi * c, (bi + 1) * c, bj * c, (bj + 1) * c
        out = np.zeros(x.shape, dtype=bool)
        step = max(1, 1_000_000 // bi.size)  # exact point-to-cell-box distance, building cells only, in chunks
        for s in range(0, x.size, step):
            px, py = x[s:s + step, None], y[s:s + step, None]
            dx = np.maximum(np.maximum(x0 - px, px - x1), 0.0)
            dy = np.maximum(np.maximum(y0 - py, py - y1), 0.0)
            out[s:s + step] = np.any(dx * dx + dy * dy <= radius_m * radius_m, axis=1)
        return out
