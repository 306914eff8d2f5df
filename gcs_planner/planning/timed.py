"""Distances between timed polylines (pure): positions linear in time between breakpoints, held before the
first and after the last. Used by the TR-SCO scheduler and by the flight fitter; the verifier has its own.
"""

from __future__ import annotations

import numpy as np


def interval_distances(ta: np.ndarray, pa: np.ndarray, tb: np.ndarray,
                       pb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Merged breakpoints and the minimum distance over each interval between them."""
    t = np.concatenate((ta, tb))
    t.sort()
    t = t[np.concatenate(([True], t[1:] != t[:-1]))]  # np.unique, without its overhead (called per pair)
    ra = np.empty((t.size, 3))  # relative position at each breakpoint
    for k in range(3):
        np.subtract(np.interp(t, ta, pa[:, k]), np.interp(t, tb, pb[:, k]), out=ra[:, k])
    if t.size == 1:
        return t, np.sqrt(np.add.reduce(ra * ra, axis=1))
    r0, r1 = ra[:-1], ra[1:]
    d = r1 - r0
    dd = np.einsum("ij,ij->i", d, d)
    s = np.where(dd > 1e-18, np.minimum(np.maximum(-np.einsum("ij,ij->i", r0, d) / np.maximum(dd, 1e-18), 0.0),
                                        1.0), 0.0)
    closest = r0 + s[:, None] * d
    return t, np.sqrt(np.add.reduce(closest * closest, axis=1))
