"""Building footprints (polygons with holes, in local metres) and their conservative rasterisation onto the grid.

A footprint is one building part: an outline with courtyards, a roof height and the height its volume starts at
(``min_height_m``, 0 for a building standing on the ground), all metres above the flat ground. The planner flies
the grid; the grid must never put a building farther away than it is, so a cell touched by a footprint (any point
of the cell, its border included, in the closed polygon) is built to the tallest roof touching it, and the cell
is built from the ground even under a part that starts higher up (an overhang or a bridge is never flown under).
The verifier checks the footprint prisms themselves too (``planning.verify``), with their real ``min_height_m``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import Polygon

Point2 = tuple[float, float]
Ring = tuple[Point2, ...]


@dataclass(frozen=True)
class Footprint:
    """One building part: exterior ring, hole rings (local m, open: last vertex != first), heights (m above ground).

    `source` names where it came from ("buildings.geojson features[3]") so a verdict can point at it."""

    exterior_m: Ring
    holes_m: tuple[Ring, ...]
    height_m: float
    min_height_m: float = 0.0
    source: str = ""

    def polygon(self) -> Polygon:
        return Polygon(self.exterior_m, self.holes_m)

    def to_json(self) -> dict[str, object]:
        return {"exterior_m": [list(p) for p in self.exterior_m], "holes_m": [[list(p) for p in h]
                                                                          for h in self.holes_m],
                "height_m": self.height_m, "min_height_m": self.min_height_m, "source": self.source}


def footprints_extent_m(footprints: tuple[Footprint, ...]) -> tuple[float, float, float, float]:
    """(x_min, y_min, x_max, y_max) over every footprint's exterior."""
    pts = np.concatenate([np.asarray(f.exterior_m, float) for f in footprints])
    return float(pts[:, 0].min()), float(pts[:, 1].min()), float(pts[:, 0].max()), float(pts[:, 1].max())


def rasterise_footprints(footprints: tuple[Footprint, ...], size_cells: int, cell_m: float) -> np.ndarray:
    """heights[i, j] = the tallest roof of the footprints touching cell (i, j) (closed sets: a shared border
    counts), 0 where none does. Parts of footprints outside the grid square are ignored (readers refuse them)."""
    n = size_cells
    heights = np.zeros((n, n))
    for f in footprints:
        poly = f.polygon()
        x0, y0, x1, y1 = poly.bounds
        i0, j0 = max(0, math.floor(x0 / cell_m) - 1), max(0, math.floor(y0 / cell_m) - 1)
        i1, j1 = min(n - 1, math.floor(x1 / cell_m) + 1), min(n - 1, math.floor(y1 / cell_m) + 1)
        if i1 < i0 or j1 < j0:
            continue
        ii, jj = np.meshgrid(np.arange(i0, i1 + 1), np.arange(j0, j1 + 1), indexing="ij")
        boxes = shapely.box(ii * cell_m, jj * cell_m, (ii + 1) * cell_m, (jj + 1) * cell_m)
        shapely.prepare(poly)
        hit = shapely.intersects(poly, boxes)
        block = heights[i0:i1 + 1, j0:j1 + 1]
        np.maximum(block, np.where(hit, f.height_m, 0.0), out=block)
    return heights
