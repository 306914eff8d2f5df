"""Checks shared by the allocation tests."""

from __future__ import annotations

import numpy as np
import shapely

from gcs_planner.world.allocation import KEEP_OUT_WEIGHT, WALL_SHARE, Allocation
from gcs_planner.world.world import World


def free_cells(world: World, share_cells: tuple[tuple[int, int], ...]) -> np.ndarray:
    """Per share cell: its centre is outside keep-out and no-fly zones."""
    c = (np.asarray(share_cells, float) + 0.5) * world.city.cell_m
    if world.forbidden.is_empty:
        return np.ones(len(c), bool)
    return ~np.asarray(shapely.intersects_xy(world.forbidden, c[:, 0], c[:, 1]), bool)


def split_weights(world: World, alloc: Allocation) -> np.ndarray:
    """Per share, the weight the split balances (unit street weights): 1 per free cell (centre outside keep-out
    and no-fly zones), KEEP_OUT_WEIGHT per other cell."""
    return np.array([float(np.where(free_cells(world, t.share_cells), 1.0, KEEP_OUT_WEIGHT).sum())
                     for t in alloc.tasks])


def assert_balanced(world: World, alloc: Allocation) -> None:
    """Split weights equal to rounding (a cell per cut), but for pockets handed to a neighbour: each at most
    WALL_SHARE of its share's cells, a share giving or taking a few (a sanity bound; `_bisect` and
    `_hand_over_pockets` have their own tests)."""
    w = split_weights(world, alloc)
    cells = np.mean([len(t.share_cells) for t in alloc.tasks])
    assert w.max() - w.min() <= 2 + 3 * WALL_SHARE * cells, w
