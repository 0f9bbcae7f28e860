"""The lattice search's obstacle-aware 2-D heuristic.

Dijkstra from the goal over a coarse grid (``cell_m``, about 10 cm) whose cells are passable when
some fine cell inside gives base_link at least the footprint's inscribed radius of clearance (a
relaxation of "the whole footprint fits", so it never declares a reachable place unreachable).
Distances are shortened by one coarse cell diagonal so they stay a lower bound on base_link's
travel from anywhere in a cell. Unreachable cells are ``inf``: the search prunes them, and a start
in such a cell is "no path" at once.
"""

from __future__ import annotations

import math

import numpy as np

from robot.nav.collision import FootprintChecker
from robot.nav.planners.gridsearch import dijkstra


def obstacle_heuristic(checker: FootprintChecker, gx: float, gy: float,
                       cell_m: float) -> tuple[np.ndarray, float]:
    """(distance grid in metres, 1 / coarse cell size) for grid-frame goal (gx, gy)."""
    res = checker.resolution
    f = max(1, round(cell_m / res))
    clr = checker.clearance
    h, w = clr.shape
    hh, ww = math.ceil(h / f), math.ceil(w / f)
    pad = np.zeros((hh * f, ww * f))
    pad[:h, :w] = clr
    block = pad.reshape(hh, f, ww, f).max(axis=(1, 3))
    passable = block >= checker.inscribed_m - 1.5 * res
    cost = np.where(passable, 1.0, np.inf)
    hres = f * res
    dist = dijkstra(cost, math.floor(gy / hres), math.floor(gx / hres), hres)
    dist = np.maximum(dist - math.sqrt(2.0) * hres, 0.0)
    return dist, 1.0 / hres
