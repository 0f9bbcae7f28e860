"""Capped nearest-source search on a grid, the one exact distance transform navigation compiles.

Why: the costmap's inflation and the controllers' local clearance both need, per cell, the nearest
source cell (lethal or obstacle) within a small reach, every cycle. scipy's full feature transform
does far more than that; this does the two passes of an exact Euclidean transform (Felzenszwalb
and Huttenlocher) only within reach: per column the row distance to the nearest source, then per
row the lower envelope of those parabolas. Each caller turns the nearest source into its own
distance expression, so its numbers stay exactly what they were with scipy.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def nearest_sources(sources: np.ndarray, reach: int) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover
    """``(dr, col)`` per cell: the nearest source within ``reach`` cells lies ``dr`` rows away in
    column ``col`` (``col`` is -1 where no column within reach has a source closer than ``reach``;
    ``dr`` is then meaningless). Exact in cells, ties broken by the lowest column."""
    h, w = sources.shape
    far = reach + 1
    up = np.empty((h, w), np.int64)  # |dr| to the nearest source in the column, capped at far
    for c in range(w):
        last = -(10**9)
        for r in range(h):
            if sources[r, c]:
                last = r
            up[r, c] = min(r - last, far)
        last = 10**9
        for r in range(h - 1, -1, -1):
            if sources[r, c]:
                last = r
            up[r, c] = min(up[r, c], last - r)
    col = np.full((h, w), -1, np.int64)
    dr = np.zeros((h, w), np.int64)
    v = np.empty(w, np.int64)  # the lower envelope's columns
    z = np.empty(w + 1)
    for r in range(h):
        row = up[r]
        k = -1
        for q in range(w):
            if row[q] >= far:  # nothing within reach in this column
                continue
            fq = row[q] * row[q] + q * q
            while k >= 0:
                u = v[k]
                sq = (fq - (row[u] * row[u] + u * u)) / (2.0 * (q - u))
                if sq <= z[k]:
                    k -= 1
                else:
                    break
            k += 1
            v[k] = q
            z[k] = -math.inf if k == 0 else sq
            z[k + 1] = math.inf
        if k < 0:
            continue
        j = 0
        for c in range(w):
            while z[j + 1] < c:
                j += 1
            q = v[j]
            col[r, c] = q
            dr[r, c] = row[q]
    return dr, col
