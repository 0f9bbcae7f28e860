"""Small synthetic maps for the route-graph and traffic tests (built in memory, no files)."""

from __future__ import annotations

import numpy as np

from robot.geometry import Pose2D
from robot.grid import FREE, OCCUPIED, OccupancyGrid
from robot.mapfile import MapBundle


def _box(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])


def twin_rooms(aisle_width_m: float = 1.3) -> MapBundle:
    """Two 6.7 m x 7.4 m rooms joined by a 6 m long corridor ``aisle_width_m`` wide (1.3 m: one
    forklift at a time), stations ``west``/``east`` in the rooms, ``west_n``/``east_n`` beside, ``start``."""
    g = OccupancyGrid.empty(20.0, 8.0, 0.05, value=OCCUPIED)
    g.fill_polygon(_box(0.3, 0.3, 7.0, 7.7), FREE)
    g.fill_polygon(_box(13.0, 0.3, 19.7, 7.7), FREE)
    half = aisle_width_m / 2
    g.fill_polygon(_box(6.9, 4.0 - half, 13.1, 4.0 + half), FREE)
    stations = {"start": Pose2D(2.0, 1.5, 0.0), "west": Pose2D(2.0, 4.0, 0.0), "east": Pose2D(18.0, 4.0, np.pi),
                "west_n": Pose2D(2.0, 6.5, 0.0), "east_n": Pose2D(18.0, 6.5, 0.0)}
    return MapBundle(g, stations, [], name="twin")
