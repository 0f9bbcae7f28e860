"""The lattice search's obstacle-aware 2-D heuristic.

Dijkstra from the goal over a coarse grid (``cell_m``, about 10 cm) for the *chassis centre*
(``chassis_centre_offset``: 0.375 m behind base_link), not base_link: the chassis' inscribed disc
(radius 0.31 m, half its width) lies inside the footprint, so in every collision-free pose the
chassis centre has at least that clearance. Cells are passable when some fine cell inside has it
(minus the quantisation): a relaxation of "the footprint fits" that never declares a reachable
place unreachable, yet closes every gap narrower than the forklift (base_link's own inscribed
radius is only 0.10 m, between the tines, and would let the heuristic lead into 0.3 m gaps).
Distances are shortened by one coarse cell diagonal so they stay a lower bound on base_link's
travel from anywhere in a cell. Unreachable cells are ``inf``: the search prunes them, and a start
in such a cell is "no path" at once.
"""

from __future__ import annotations

import math

import numpy as np

from robot.nav.collision import FootprintChecker
from robot.nav.planners.gridsearch import dijkstra
from robot.params import RobotParams


def chassis_centre(params: RobotParams) -> tuple[float, float]:
    """(x offset of the chassis centre in base_link, radius of the chassis' inscribed disc)."""
    x0, x1 = params.chassis_x_m
    y0, y1 = params.chassis_y_m
    return (x0 + x1) / 2, min(x1 - x0, y1 - y0) / 2


def obstacle_heuristic(checker: FootprintChecker, gx: float, gy: float, cell_m: float,
                       proximity_weight: float = 0.0,
                       proximity_m: float = 1.0) -> tuple[np.ndarray, np.ndarray, float]:
    """(distance grid in metres, downhill bearing grid, 1 / coarse cell size) for the grid-frame
    goal chassis-centre point (gx, gy).

    Distances are in metres of driving, including ``proximity_weight`` per metre closer than
    ``proximity_m`` to obstacles (as the search charges). The bearing is the direction of the
    obstacle-aware shortest path leaving each cell: the search
    adds the turn needed to line up with it (forwards or backwards) to the heading term."""
    res = checker.resolution
    f = max(1, round(cell_m / res))
    clr = checker.clearance
    h, w = clr.shape
    hh, ww = math.ceil(h / f), math.ceil(w / f)
    pad = np.zeros((hh * f, ww * f))
    pad[:h, :w] = clr
    block = pad.reshape(hh, f, ww, f).max(axis=(1, 3))
    _, radius = chassis_centre(checker.params)
    passable = block >= radius - 1.5 * res
    # the search's proximity cost (per metre, from the clearance) priced in here too, so that the
    # heuristic's geodesic keeps off walls like the search does instead of hugging rack corners
    near = proximity_weight * np.clip(1.0 - block / proximity_m, 0.0, None) if proximity_m > 0 else 0.0
    cost = np.where(passable, 1.0 + near, np.inf)
    hres = f * res
    dist = dijkstra(cost, math.floor(gy / hres), math.floor(gx / hres), hres)
    bearing = downhill_bearing(dist)
    dist = np.maximum(dist - math.sqrt(2.0) * hres, 0.0)
    return dist, bearing, 1.0 / hres


def downhill_bearing(dist: np.ndarray) -> np.ndarray:
    """Direction (grid frame, rad) from each cell to its neighbour nearest the goal (NaN if none)."""
    h, w = dist.shape
    pad = np.full((h + 2, w + 2), np.inf)
    pad[1:-1, 1:-1] = dist
    best = np.full((h, w), np.inf)
    ang = np.full((h, w), np.nan)
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            if dr == 0 and dc == 0:
                continue
            nb = pad[1 + dr: 1 + dr + h, 1 + dc: 1 + dc + w]
            better = nb < best
            best = np.where(better, nb, best)
            ang = np.where(better, math.atan2(dr, dc), ang)
    ang[~(best < dist)] = np.nan  # the goal cell and unreachable cells
    return ang
