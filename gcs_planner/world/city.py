"""The city: building heights on a square grid of cells.

Cell (i, j) covers x in [i*cell_m, (i+1)*cell_m) and y in [j*cell_m, (j+1)*cell_m); ``heights_m[i, j]`` is
always x index i, y index j. Buildings are full-cell prisms from the ground (height 0 = street); map footprints
are put on the grid conservatively (gcs_planner.world.footprints).
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gcs_planner.errors import ScenarioError
from gcs_planner.world.footprints import rasterise_footprints
from gcs_planner.world.scenario import CitySpec


@dataclass(frozen=True, eq=False)
class City:
    """Building heights (metres) indexed [i, j] = [x index, y index]."""

    heights_m: np.ndarray
    cell_m: float

    def __post_init__(self) -> None:
        h = np.asarray(self.heights_m, dtype=float)
        if h.ndim != 2 or h.shape[0] != h.shape[1] or h.shape[0] < 1:
            raise ScenarioError(f"city: heights must be a square 2-D grid, got shape {h.shape}")
        if not np.all(np.isfinite(h)) or np.any(h < 0):
            raise ScenarioError("city: heights must be finite and >= 0")
        h.setflags(write=False)
        object.__setattr__(self, "heights_m", h)

    @property
    def size_cells(self) -> int:
        return int(self.heights_m.shape[0])

    @property
    def size_m(self) -> float:
        return self.size_cells * self.cell_m

    @property
    def street_mask(self) -> np.ndarray:
        """True on cells with no building."""
        return self.heights_m <= 0.0

    def height_at(self, x_m: float, y_m: float) -> float:
        """Building height under a point (0 outside the city square)."""
        i, j = math.floor(x_m / self.cell_m), math.floor(y_m / self.cell_m)
        if 0 <= i < self.size_cells and 0 <= j < self.size_cells:
            return float(self.heights_m[i, j])
        return 0.0

    def cell_box(self, i: int, j: int) -> tuple[float, float, float, float]:
        """(x_min, y_min, x_max, y_max) of cell (i, j)."""
        c = self.cell_m
        return (i * c, j * c, (i + 1) * c, (j + 1) * c)


def generate_city(spec: CitySpec) -> City:
    """Place cuboid buildings of random footprint and height until `density` of the cells is built.

    Deterministic for a given spec (numpy Generator seeded with `spec.seed`). Footprints are squares-ish
    rectangles of footprint_min..max cells per side; overlapping buildings merge (the taller wins).
    """
    if spec.heights_csv is not None:
        return City(read_heights_csv(spec.heights_csv), spec.cell_m)
    if spec.footprints is not None:  # map data: every cell a footprint touches, to its tallest roof
        return City(rasterise_footprints(spec.footprints, spec.size_cells, spec.cell_m), spec.cell_m)
    n = spec.size_cells
    rng = np.random.default_rng(spec.seed)
    heights = np.zeros((n, n))
    target = spec.density * n * n
    built = 0
    attempts = 0
    while built < target and attempts < 100_000:
        attempts += 1
        w = int(rng.integers(spec.footprint_min_cells, spec.footprint_max_cells + 1))
        d = int(rng.integers(spec.footprint_min_cells, spec.footprint_max_cells + 1))
        i0 = int(rng.integers(0, n - w + 1))
        j0 = int(rng.integers(0, n - d + 1))
        h = float(rng.uniform(spec.height_min_m, spec.height_max_m)) if spec.height_max_m > 0 else 0.0
        block = heights[i0:i0 + w, j0:j0 + d]
        new_cells = int(np.count_nonzero(block <= 0))
        if built + new_cells > target + max(w * d, 1) // 2 and built > 0:
            continue  # would overshoot the density by more than half a building: try a smaller one
        np.maximum(block, max(h, 1e-3), out=block)
        built += new_cells
    return City(heights, spec.cell_m)


def read_heights_csv(path: Path) -> np.ndarray:
    """Read a heights CSV: row j holds y index j (row 0 = southern edge), column i holds x index i.

    Returns the array indexed [i, j]. Errors name the line.
    """
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise ScenarioError(f"city.heights_csv: cannot read {path}: {exc.strerror or exc}") from None
    rows: list[list[float]] = []
    for lineno, row in enumerate(csv.reader(text.splitlines()), start=1):
        if not row or all(not c.strip() for c in row):
            continue
        try:
            values = [float(c) for c in row]
        except ValueError:
            raise ScenarioError(f"city.heights_csv {path} line {lineno}: not a number in {row!r}") from None
        if not all(math.isfinite(v) and v >= 0 for v in values):
            raise ScenarioError(f"city.heights_csv {path} line {lineno}: heights must be finite and >= 0")
        rows.append(values)
    if not rows:
        raise ScenarioError(f"city.heights_csv {path}: no rows")
    n = len(rows)
    for k, r in enumerate(rows, start=1):
        if len(r) != n:
            raise ScenarioError(
                f"city.heights_csv {path}: row {k} has {len(r)} columns; the grid must be square ({n} x {n})")
    return np.asarray(rows, dtype=float).T  # rows are y, columns x -> [i=x, j=y]


def write_heights_csv(heights_m: np.ndarray) -> str:
    """The CSV text for a heights grid indexed [i, j] (inverse of read_heights_csv)."""
    h = np.asarray(heights_m)
    return "\n".join(",".join(f"{h[i, j]:g}" for i in range(h.shape[0])) for j in range(h.shape[1])) + "\n"
