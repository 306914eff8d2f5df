"""Checks shared by the allocation tests."""

from __future__ import annotations

import numpy as np
import shapely

from gcs_planner.world.allocation import KEEP_OUT_WEIGHT, WALL_SHARE, Allocation
from gcs_planner.world.world import World


def split_weights(world: World, alloc: Allocation) -> np.ndarray:
    """Per share, the weight the split balances (unit street weights): 1 per free cell (centre outside keep-out
    and no-fly zones), KEEP_OUT_WEIGHT per other cell."""
    out = []
    for task in alloc.tasks:
        c = (np.asarray(task.share_cells, float) + 0.5) * world.city.cell_m
        blocked = np.asarray(shapely.intersects_xy(world.forbidden, c[:, 0], c[:, 1]), bool) \
            if not world.forbidden.is_empty else np.zeros(len(c), bool)
        out.append(float(np.where(blocked, KEEP_OUT_WEIGHT, 1.0).sum()))
    return np.array(out)


def assert_balanced(world: World, alloc: Allocation) -> None:
    """Split weights equal to rounding (a cell per cut), but for pockets handed to a neighbour: each at most
    WALL_SHARE of its share's cells, a share giving or taking a few (a sanity bound; `_bisect` and
    `_hand_over_pockets` have their own tests)."""
    w = split_weights(world, alloc)
    cells = np.mean([len(t.share_cells) for t in alloc.tasks])
    assert w.max() - w.min() <= 2 + 3 * WALL_SHARE * cells, w
