"""Clearance floors of a height grid by grey dilation: max over building cells of roof + sqrt(c^2 - d^2).

d is the smallest distance between the two cells' boxes, so each value is the floor of the WORST point of its
cell: an upper bound of the exact floor there. The planner's airspace raster (`trsco.airspace`, on a grid finer
than the city's) is this dilation.
The exact floor at points (`boxes_floor`) is the same maximum over the buildings as boxes, at the points
themselves: the world's `clearance_floor_m` and the planner's exact second opinion.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import ndimage


def fine_dilation(fine: np.ndarray, h: float, c: float) -> np.ndarray:
    """max over fine building cells v of roof_v + sqrt(c^2 - d_min(u, v)^2) (d_min < c), per fine cell u.

    The direct form, one grey dilation on the fine grid; `dilated_floor` computes the same numbers faster.
    """
    k = int(math.ceil(c / h)) + 1
    a = np.arange(-k, k + 1)
    dmin = h * np.hypot(np.maximum(np.abs(a)[:, None] - 1, 0), np.maximum(np.abs(a)[None, :] - 1, 0))
    footprint = dmin < c
    structure = np.where(footprint, np.sqrt(np.maximum(c * c - dmin * dmin, 0.0)), 0.0)
    return ndimage.grey_dilation(fine, footprint=footprint, structure=structure, mode="constant", cval=-np.inf)


def dilated_floor(heights: np.ndarray, factor: int, h: float, c: float,
                   pads: tuple[int, int, int, int]) -> np.ndarray:
    """`fine_dilation` of the city upsampled by `factor` and padded by `pads` fine cells, on the CITY grid.

    A building is a whole city cell, so for a fine cell at phase (px, py) inside city cell I, the nearest fine
    cell of city cell I + D is at a gap that depends on (D, px, py) only: one small dilation per phase on the
    city grid (factor^2 of them) gives the same maxima as one large dilation on the fine grid, about 3x faster.
    """
    lo_x, hi_x, lo_y, hi_y = pads
    n_i, n_j = heights.shape
    built = np.where(heights > 0, heights, -np.inf)
    kc = int(math.ceil(c / (h * factor))) + 1
    # city indices spanned by the padded fine grid: I = floor(U / factor), U = u - lo (may be negative)
    i0, i1 = -((lo_x + factor - 1) // factor), (n_i * factor + hi_x - 1) // factor
    j0, j1 = -((lo_y + factor - 1) // factor), (n_j * factor + hi_y - 1) // factor
    ext = np.full((i1 - i0 + 1, j1 - j0 + 1), -np.inf)
    ext[-i0:-i0 + n_i, -j0:-j0 + n_j] = built
    d = np.arange(-kc, kc + 1)
    out = np.full(((i1 - i0 + 1) * factor, (j1 - j0 + 1) * factor), -np.inf)
    for px in range(factor):
        gx = np.maximum(np.maximum(factor * d - px - 1, px - factor * d - factor), 0)
        for py in range(factor):
            gy = np.maximum(np.maximum(factor * d - py - 1, py - factor * d - factor), 0)
            dmin = h * np.hypot(gx[:, None].astype(float), gy[None, :].astype(float))
            footprint = dmin < c
            structure = np.where(footprint, np.sqrt(np.maximum(c * c - dmin * dmin, 0.0)), 0.0)
            # grey_dilation reflects the structure: out[I] = max_D ext[I - D] + s[D]; we need ext[I + D] + s[D]
            res = ndimage.grey_dilation(ext, footprint=footprint[::-1, ::-1], structure=structure[::-1, ::-1],
                                        mode="constant", cval=-np.inf)
            out[px::factor, py::factor] = res
    # row r of `out` is unpadded fine index U = r + factor * i0; the padded grid's row u is U + lo_x
    su, sv = -factor * i0 - lo_x, -factor * j0 - lo_y
    nu, nv = n_i * factor + lo_x + hi_x, n_j * factor + lo_y + hi_y
    return out[su:su + nu, sv:sv + nv]


def building_boxes(heights: np.ndarray, cell_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Cover the built cells exactly by rectangles of equal height, disjoint (vectorised): corners lo, hi (k x 3,
    z from 0 to the roof).

    Runs of equal height along j in every row, then equal runs (same columns and height) in consecutive rows
    stacked into one rectangle.
    """
    n_i, n_j = heights.shape
    h = np.asarray(heights, float)
    pad = np.zeros((n_i, 1))
    ext = np.hstack([pad, h, pad])
    change = ext[:, 1:] != ext[:, :-1]  # n_i x (n_j + 1): a run starts or ends at column boundary k
    ri, rk = np.nonzero(change)
    # consecutive boundaries in a row delimit a run [rk[t], rk[t+1]); keep the built ones
    same_row = ri[:-1] == ri[1:]
    i_run, j0, j1 = ri[:-1][same_row], rk[:-1][same_row], rk[1:][same_row]
    hv = h[i_run, j0]
    built = hv > 0
    i_run, j0, j1, hv = i_run[built], j0[built], j1[built], hv[built]
    if i_run.size == 0:
        return np.zeros((0, 3)), np.zeros((0, 3))
    order = np.lexsort((i_run, hv, j1, j0))
    i_run, j0, j1, hv = i_run[order], j0[order], j1[order], hv[order]
    new_box = np.ones(len(i_run), bool)
    new_box[1:] = (j0[1:] != j0[:-1]) | (j1[1:] != j1[:-1]) | (hv[1:] != hv[:-1]) | (i_run[1:] != i_run[:-1] + 1)
    first = np.flatnonzero(new_box)
    last = np.concatenate([first[1:], [len(i_run)]]) - 1
    lo = np.column_stack([i_run[first] * cell_m, j0[first] * cell_m, np.zeros(len(first))])
    hi = np.column_stack([(i_run[last] + 1) * cell_m, j1[first] * cell_m, hv[first]])
    return lo.astype(float), hi.astype(float)


_BOX_BATCH = 2_000_000  # (point, box) pairs evaluated at once by `boxes_floor`


def boxes_floor(lo: np.ndarray, hi: np.ndarray, clearance_m: float, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Exact clearance floor at points (x, y) (1-D arrays): max over the boxes within clearance_m horizontally of
    roof + sqrt(c^2 - d^2), d the horizontal distance to the box (a point over a roof: d = 0); 0 where none is
    that near.

    Boxes of equal-height cells give the same maxima as the cells one by one (d to a box = the least d to its
    cells), and only those near the points' bounding box are looked at: a share's few, not the whole city's.
    """
    out = np.zeros(x.shape)
    if lo.shape[0] == 0 or x.size == 0:
        return out
    c2 = clearance_m * clearance_m
    step = max(1, _BOX_BATCH // lo.shape[0])
    for k in range(0, x.size, step):
        px, py = x[k:k + step], y[k:k + step]
        bl, bh = lo, hi
        if np.isfinite(px).all() and np.isfinite(py).all():
            near = ((lo[:, 0] <= px.max() + clearance_m) & (hi[:, 0] >= px.min() - clearance_m)
                    & (lo[:, 1] <= py.max() + clearance_m) & (hi[:, 1] >= py.min() - clearance_m))
            bl, bh = lo[near], hi[near]
            if bl.shape[0] == 0:
                continue
        dx = np.maximum(np.maximum(bl[:, 0] - px[:, None], px[:, None] - bh[:, 0]), 0.0)
        dy = np.maximum(np.maximum(bl[:, 1] - py[:, None], py[:, None] - bh[:, 1]), 0.0)
        d2 = dx * dx + dy * dy
        near_roof = (d2 < c2) | (d2 <= 0.0)
        out[k:k + step] = np.where(near_roof, bh[:, 2] + np.sqrt(np.maximum(c2 - d2, 0.0)), 0.0).max(axis=1)
    return out
