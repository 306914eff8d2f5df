"""Clearance floors of a height grid by grey dilation: max over building cells of roof + sqrt(c^2 - d^2).

d is the smallest distance between the two cells' boxes, so each value is the floor of the WORST point of its
cell: an upper bound of the exact floor there. The world's per-cell bound (`World.clearance_floor_bound_m`, on
the city grid) and the planner's airspace raster (`trsco.airspace`, on a finer grid) are both this dilation.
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
