"""Small synthetic maps for the route-graph and traffic tests (built in memory, no files)."""

from __future__ import annotations

import functools

import numpy as np

from robot.geometry import Pose2D
from robot.grid import FREE, OCCUPIED, OccupancyGrid
from robot.mapfile import MapBundle


def _box(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])


def twin_rooms(aisle_width_m: float = 1.3, room_m: float = 6.7, aisle_m: float = 6.0) -> MapBundle:
    """Two ``room_m`` x 7.4 m rooms joined by a corridor ``aisle_m`` long and ``aisle_width_m`` wide
    (1.3 m: one forklift at a time); stations ``west``/``east`` 1.7 m from the rooms' far walls,
    ``west_n``/``east_n`` beside them, and ``start``."""
    x1 = 0.3 + room_m  # west room's east wall
    x2 = x1 + aisle_m  # east room's west wall
    x3 = x2 + room_m
    g = OccupancyGrid.empty(x3 + 0.3, 8.0, 0.05, value=OCCUPIED)
    g.fill_polygon(_box(0.3, 0.3, x1, 7.7), FREE)
    g.fill_polygon(_box(x2, 0.3, x3, 7.7), FREE)
    half = aisle_width_m / 2
    g.fill_polygon(_box(x1 - 0.1, 4.0 - half, x2 + 0.1, 4.0 + half), FREE)
    stations = {"start": Pose2D(2.0, 1.5, 0.0), "west": Pose2D(2.0, 4.0, 0.0),
                "east": Pose2D(x3 - 1.7, 4.0, np.pi), "west_n": Pose2D(2.0, 6.5, 0.0),
                "east_n": Pose2D(x3 - 1.7, 6.5, 0.0)}
    return MapBundle(g, stations, [], name="twin")


@functools.cache
def station_graph():
    """The service station's derived route graph, built once per test session (with its resources)."""
    from robot.mapfile import load_map
    from server.fleet.graph import derive
    from server.settings import REPO_ROOT

    g = derive(load_map(str(REPO_ROOT / "maps" / "service_station.yaml")))
    g.resources()
    return g
