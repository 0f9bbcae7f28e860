"""8-connected grid searches (numba): A* for navfn and Dijkstra for the lattice's 2-D heuristic.

``cell_cost[row, col]`` is the cost of entering a cell per metre travelled (``inf`` = blocked);
a step's cost is its length times the mean of the two cells' costs.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from robot.nav.planners.heap import heap_grow, heap_pop, heap_push

_DR = np.array([1, -1, 0, 0, 1, 1, -1, -1], dtype=np.int64)
_DC = np.array([0, 0, 1, -1, 1, -1, 1, -1], dtype=np.int64)
_DL = np.array([1.0, 1.0, 1.0, 1.0, math.sqrt(2), math.sqrt(2), math.sqrt(2), math.sqrt(2)])


@njit(cache=True, nogil=True)
def dijkstra(cell_cost, goal_row, goal_col, res):
    """Cost-to-go from every cell to the goal cell (inf where unreachable)."""
    h, w = cell_cost.shape
    dist = np.full((h, w), np.inf)
    if not (0 <= goal_row < h and 0 <= goal_col < w) or not np.isfinite(cell_cost[goal_row, goal_col]):
        return dist
    keys = np.empty(h * w // 4 + 1024, dtype=np.float64)
    items = np.empty(h * w // 4 + 1024, dtype=np.int64)
    size = np.zeros(1, np.int64)
    dist[goal_row, goal_col] = 0.0
    heap_push(keys, items, size, 0.0, goal_row * w + goal_col)
    while size[0] > 0:
        d, idx = heap_pop(keys, items, size)
        r = idx // w
        c = idx - r * w
        if d > dist[r, c]:
            continue
        cc = cell_cost[r, c]
        for k in range(8):
            nr = r + _DR[k]
            nc = c + _DC[k]
            if nr < 0 or nr >= h or nc < 0 or nc >= w:
                continue
            ncost = cell_cost[nr, nc]
            if not np.isfinite(ncost):
                continue
            if k >= 4 and (not np.isfinite(cell_cost[r, nc]) or not np.isfinite(cell_cost[nr, c])):
                continue  # no corner cutting
            nd = d + _DL[k] * res * 0.5 * (cc + ncost)
            if nd < dist[nr, nc]:
                dist[nr, nc] = nd
                if size[0] >= keys.shape[0]:
                    keys, items = heap_grow(keys, items)
                heap_push(keys, items, size, nd, nr * w + nc)
    return dist


@njit(cache=True, nogil=True)
def astar(cell_cost, start_row, start_col, goal_row, goal_col, res, min_cost, max_expansions):
    """A* from start to goal; returns (cells (K, 2) row/col from start to goal, expansions).

    An empty array means no path (or the expansion budget ran out: expansions == max_expansions).
    """
    h, w = cell_cost.shape
    g = np.full(h * w, np.inf)
    parent = np.full(h * w, -1, dtype=np.int64)
    closed = np.zeros(h * w, dtype=np.bool_)
    keys = np.empty(4096, dtype=np.float64)
    items = np.empty(4096, dtype=np.int64)
    size = np.zeros(1, np.int64)
    s = start_row * w + start_col
    goal = goal_row * w + goal_col
    g[s] = 0.0
    heap_push(keys, items, size, 0.0, s)
    expansions = 0
    found = False
    while size[0] > 0 and expansions < max_expansions:
        _, idx = heap_pop(keys, items, size)
        if closed[idx]:
            continue
        closed[idx] = True
        expansions += 1
        if idx == goal:
            found = True
            break
        r = idx // w
        c = idx - r * w
        cc = cell_cost[r, c]
        for k in range(8):
            nr = r + _DR[k]
            nc = c + _DC[k]
            if nr < 0 or nr >= h or nc < 0 or nc >= w:
                continue
            ncost = cell_cost[nr, nc]
            if not np.isfinite(ncost):
                continue
            if k >= 4 and (not np.isfinite(cell_cost[r, nc]) or not np.isfinite(cell_cost[nr, c])):
                continue
            j = nr * w + nc
            ng = g[idx] + _DL[k] * res * 0.5 * (cc + ncost)
            if ng < g[j]:
                g[j] = ng
                parent[j] = idx
                dr = abs(nr - goal_row)
                dc = abs(nc - goal_col)
                hh = (max(dr, dc) + (math.sqrt(2) - 1) * min(dr, dc)) * res * min_cost
                if size[0] >= keys.shape[0]:
                    keys, items = heap_grow(keys, items)
                heap_push(keys, items, size, ng + hh, j)
    if not found:
        return np.empty((0, 2), dtype=np.int64), expansions
    n = 1
    j = goal
    while j != s:
        j = parent[j]
        n += 1
    out = np.empty((n, 2), dtype=np.int64)
    j = goal
    for i in range(n - 1, -1, -1):
        out[i, 0] = j // w
        out[i, 1] = j - (j // w) * w
        j = parent[j]
    return out, expansions
