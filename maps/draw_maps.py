"""Draw the project's maps (ROS map_server files plus station side files) into ``maps/``.

Why a script: the maps are drawn to the thesis' figures and sizes (chapter 6) and to the
forklift's footprint, and every figure lives here in one readable place; re-running the script
reproduces the committed files byte for byte (``python3 maps/draw_maps.py``).

Maps (map frame = building frame; x east, y north; metres):
- ``institute_floor``: the test part of the institute floor, about 15 m x 11 m (fig. 6.2), with
  the L-shaped corridor (2.4 m wide, "not squared"), the laboratory and its 90 cm door
  (section 6.2.1.2), and two offices. 0.05 m cells.
- ``test_room``: the Vicon room (section 6.2.2): a 4 m x 4 m tracked square inside a slightly
  bigger room (5.4 m x 5.0 m), map origin = Vicon origin = the robot's start; a partition makes
  the course turn. 0.05 m cells.
- ``service_station``: the product's station hall (the default map): three van bays with
  docking poses, a battery rack and a charging shelf whose slots are 1.0 m wide narrow aisles the
  forklift enters forks first, hall columns, the robot's own charger. 0.05 m cells.
- ``warehouse``: 30 m x 50 m racks and aisles at 0.03 m cells, for planner benchmarks.
- ``turning_bays``: two dead-end 0.9 m aisles off a small hall, one ending in a round and one in a
  square turning bay just larger than the forklift's pivot circle (0.905 m), for the pivot-aware
  planner (the lattice's 0.3 m steps alone rarely land on the one spot where the pivot fits).
  0.05 m cells.

Unknown space is outside the walls (as in a gmapping map); walls and furniture are occupied.
"""

from __future__ import annotations

import itertools
import math
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from robot.geometry import Pose2D
from robot.grid import FREE, OCCUPIED, UNKNOWN, OccupancyGrid
from robot.mapfile import MapBundle, MapMeta, Zone, save_map

HERE = Path(__file__).resolve().parent
WALL = 0.20  # outer wall thickness
INNER = 0.15  # interior wall thickness
N, S, E, W = math.pi / 2, -math.pi / 2, 0.0, math.pi  # headings
Gaps = Sequence[tuple[float, float]]  # wall openings as (centre, width)


class Canvas:
    """A grid in building coordinates with rectangle painting (cells whose centre is inside)."""

    def __init__(self, x0: float, y0: float, x1: float, y1: float, resolution: float):
        self.res = resolution
        w = round((x1 - x0) / resolution)
        h = round((y1 - y0) / resolution)
        self.grid = OccupancyGrid(np.full((h, w), UNKNOWN, dtype=np.int8), resolution, Pose2D(x0, y0, 0.0))

    def rect(self, x0: float, y0: float, x1: float, y1: float, value: int) -> None:
        g = self.grid
        cx = g.origin.x + (np.arange(g.width) + 0.5) * self.res
        cy = g.origin.y + (np.arange(g.height) + 0.5) * self.res
        cols = np.nonzero((cx >= min(x0, x1)) & (cx <= max(x0, x1)))[0]
        rows = np.nonzero((cy >= min(y0, y1)) & (cy <= max(y0, y1)))[0]
        if cols.size and rows.size:
            g.data[rows[0]:rows[-1] + 1, cols[0]:cols[-1] + 1] = value

    def disc(self, x: float, y: float, r: float, value: int) -> None:
        """Cells whose centre is within ``r`` of (x, y)."""
        g = self.grid
        cx = g.origin.x + (np.arange(g.width) + 0.5) * self.res
        cy = g.origin.y + (np.arange(g.height) + 0.5) * self.res
        inside = np.hypot(cx[None, :] - x, cy[:, None] - y) <= r
        g.data[inside] = value

    def free(self, x0: float, y0: float, x1: float, y1: float) -> None:
        self.rect(x0, y0, x1, y1, FREE)

    def wall(self, x0: float, y0: float, x1: float, y1: float) -> None:
        self.rect(x0, y0, x1, y1, OCCUPIED)

    def hall(self, x0: float, y0: float, x1: float, y1: float, t: float = WALL) -> None:
        """Free interior [x0, x1] x [y0, y1] enclosed by walls of thickness t outside it."""
        self.wall(x0 - t, y0 - t, x1 + t, y1 + t)
        self.free(x0, y0, x1, y1)

    def hwall(self, y: float, x0: float, x1: float, gaps: Gaps = (), t: float = INNER) -> None:
        """A wall along x from x0 to x1 with its south face at y, openings given as (centre, width)."""
        self.wall(x0, y, x1, y + t)
        for c, w in gaps:
            self.free(c - w / 2, y, c + w / 2, y + t)

    def vwall(self, x: float, y0: float, y1: float, gaps: Gaps = (), t: float = INNER) -> None:
        """A wall along y from y0 to y1 with its west face at x, openings given as (centre, width)."""
        self.wall(x, y0, x + t, y1)
        for c, w in gaps:
            self.free(x, c - w / 2, x + t, c + w / 2)


def pose(x: float, y: float, yaw: float) -> Pose2D:
    return Pose2D(round(x, 4), round(y, 4), round(yaw, 6))


def box(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)


# Fork tips are 0.70 m ahead of base_link; docking poses leave this gap in front of them.
FORK_REACH, DOCK_GAP = 0.70, 0.10


# --- institute floor -------------------------------------------------------------------------
DOOR_WIDTH = 0.90  # section 6.2.1.2: "the unoccupied space of the door consists of 90 cm"
LAB_DOOR_X = 4.50
CORRIDOR_TOP = 2.60  # corridor interior y in [0, 2.6] (2.4 m wide plus 0.2 m of door niche)


def institute_floor() -> MapBundle:
    c = Canvas(-0.6, -0.6, 15.6, 11.6, 0.05)
    c.hall(0.0, 0.0, 15.0, 11.0)
    # Bottom corridor y in [0, 2.4] along the whole floor; right corridor x in [12.6, 15].
    lab_wall_y = CORRIDOR_TOP - INNER  # south face of the lab/office wall, y = 2.45
    c.hwall(lab_wall_y, 0.0, 12.6, gaps=[(LAB_DOOR_X, DOOR_WIDTH), (10.0, 1.2)])
    c.vwall(12.45, lab_wall_y, 11.0, gaps=[(4.6, 1.2), (8.8, 1.2)])
    # Laboratory x in [0, 6.5]; offices room_a (south) and room_b (north) x in [6.65, 12.45].
    c.vwall(6.5, lab_wall_y, 11.0)
    c.hwall(6.6, 6.5, 12.45)
    # Corridor features so the long corridor is not one featureless tube: niches, a cabinet, a pillar.
    c.wall(0.0, 0.0, 1.0, 0.6)  # fire-hose cabinet at the corridor's west end
    c.wall(8.0, 0.0, 8.6, 0.35)  # radiator
    c.wall(12.6, 6.0, 12.95, 6.8)  # notice board / cabinet in the right corridor
    c.wall(14.6, 9.6, 15.0, 11.0)  # shaft at the right corridor's north end
    # Laboratory furniture: workbench along the north wall, cabinets on the west wall, a table
    # and a pillar; the part behind the door is kept clear so the forklift can turn there.
    c.wall(0.6, 10.1, 5.6, 11.0)  # workbench
    c.wall(0.0, 4.6, 0.6, 8.4)  # cabinets
    c.wall(2.2, 7.2, 3.4, 8.0)  # table
    c.wall(5.8, 9.2, 6.5, 10.0)  # rack
    # Office furniture (desks) to make the rooms distinguishable for localization.
    c.wall(6.65, 5.6, 8.4, 6.6)  # room_a desk, NW corner
    c.wall(10.8, 2.6, 12.45, 3.3)  # room_a cupboard, SE corner
    c.wall(6.65, 9.6, 9.0, 11.0)  # room_b desks, NW
    c.wall(11.2, 6.75, 12.45, 7.4)  # room_b cupboard
    door_y = lab_wall_y + INNER / 2
    stations = {
        "start": pose(13.8, 1.3, W),  # lower right end of the path (fig. 6.2)
        "corridor_east": pose(13.8, 1.3, W),
        "corridor_west": pose(2.6, 1.3, E),
        "corridor_corner": pose(13.8, 3.4, N),
        "corridor_north": pose(13.8, 8.4, N),
        # The door challenge: aligned with the 90 cm door, 1.25 m and 1.45 m from its centre.
        "door_south": pose(LAB_DOOR_X, door_y - 1.25, N),
        "door_north": pose(LAB_DOOR_X, door_y + 1.45, N),
        "lab_start": pose(4.5, 6.2, S),
        "lab_goal": pose(2.2, 5.0, W),
        "lab_center": pose(3.6, 5.6, E),
        "room_a": pose(9.6, 4.4, E),
        "room_b": pose(10.0, 8.8, W),
    }
    # No zones: the thesis' experiments had none (the service station shows both kinds).
    return MapBundle(c.grid, stations, [], MapMeta(), "institute_floor")


# --- Vicon test room -------------------------------------------------------------------------
def test_room() -> MapBundle:
    # Room interior x in [-1.3, 4.1], y in [-2.5, 2.5]; the map origin (0, 0) is the Vicon origin
    # marked on the floor, where the robot starts (section 6.2.2). Tracked square: x in [-0.8, 3.2].
    c = Canvas(-1.8, -3.0, 4.6, 3.0, 0.05)
    c.hall(-1.3, -2.5, 4.1, 2.5)
    c.wall(-1.3, -0.65, 1.8, -0.5)  # partition: outbound lane north of it, return lane south
    c.wall(-1.3, 1.9, -0.6, 2.5)  # Vicon equipment table in the NW corner
    c.wall(3.6, 2.0, 4.1, 2.5)  # camera tripod base in the NE corner
    stations = {
        "start": pose(0.0, 0.0, E),
        "room_turn": pose(2.9, 0.0, S),
        "room_goal": pose(0.2, -1.55, W),
        "room_west": pose(-0.3, 1.2, E),
    }
    zones = [Zone("keepout", box(-1.3, -2.5, -0.9, -1.9), name="vicon_rack")]
    return MapBundle(c.grid, stations, zones, MapMeta(), "test_room")


# --- service station (default) ----------------------------------------------------------------
HALL_W, HALL_H = 24.0, 16.0
BAY_X = (6.0, 10.0, 14.0)  # van bay centres
VAN_Y0 = 9.8  # vans park north of this line, nose to the north wall
VAN_WIDTH = 2.4  # van (2.0 m) plus clearance: the keep-out zone
SLOT_WIDTH, SLOT_DEPTH = 1.0, 1.5  # rack and shelf slots: narrow aisles entered forks first
RACK_X = (4.5, 7.5, 10.5, 13.5)
RACK_Y1 = 2.25  # battery rack block y in [0, 2.25] along the south wall
SHELF_X0 = 21.75  # charging shelf block x in [21.75, 24] along the east wall
SHELF_Y = (4.5, 7.0, 9.5)


def service_station() -> MapBundle:
    c = Canvas(-0.6, -0.6, HALL_W + 0.6, HALL_H + 0.6, 0.05)
    c.hall(0.0, 0.0, HALL_W, HALL_H)
    # Battery rack: a 2.25 m deep block with four 1.0 m slots, 1.5 m deep, open to the north.
    c.wall(3.0, 0.0, 15.0, RACK_Y1)
    for x in RACK_X:
        c.free(x - SLOT_WIDTH / 2, RACK_Y1 - SLOT_DEPTH, x + SLOT_WIDTH / 2, RACK_Y1)
    # Charging shelf: a 2.25 m deep block on the east wall, three slots open to the west.
    c.wall(SHELF_X0, 3.0, HALL_W, 11.0)
    for y in SHELF_Y:
        c.free(SHELF_X0, y - SLOT_WIDTH / 2, SHELF_X0 + SLOT_DEPTH, y + SLOT_WIDTH / 2)
    # Hall columns (0.4 m) in a row between the van bays and the rack; they also give AMCL features.
    for x in (2.0, 8.0, 12.0, 18.0):
        c.wall(x - 0.2, 5.3, x + 0.2, 5.7)
    # Bollards between the van bays, a workbench and an office in the west.
    for x in (4.0, 8.0, 12.0, 16.0):
        c.wall(x - 0.15, VAN_Y0 + 0.2, x + 0.15, VAN_Y0 + 0.5)
    c.wall(0.0, 11.0, 1.0, 15.0)  # workbench along the west wall
    c.wall(18.5, 13.0, HALL_W, HALL_H)  # office in the NE corner: walls, interior, a 1.0 m door
    c.free(18.5 + INNER, 13.0 + INNER, HALL_W, HALL_H)
    c.free(20.0, 13.0, 21.0, 13.0 + INNER)
    stations: dict[str, Pose2D] = {
        "start": pose(3.0, 7.5, E),
        "charger": pose(0.0 + 0.85 + 0.25, 7.5, E),  # the robot's own charger: backed against the wall
        # where further forklifts start (forklift serve --robots N: FL-2 at start_2, ...)
        "start_2": pose(17.0, 7.5, W),
        "start_3": pose(17.5, 9.8, W),
        "start_4": pose(6.0, 5.0, E),
    }
    zones: list[Zone] = []
    dock_y = VAN_Y0 - DOCK_GAP - FORK_REACH
    for i, x in enumerate(BAY_X, start=1):
        stations[f"bay_{i}"] = pose(x, dock_y - 1.8, N)
        stations[f"bay_{i}_dock"] = pose(x, dock_y, N)
        van = box(x - VAN_WIDTH / 2, VAN_Y0, x + VAN_WIDTH / 2, HALL_H)
        zones.append(Zone("keepout", van, name=f"van_{i}"))
    slot_end = RACK_Y1 - SLOT_DEPTH
    for i, x in enumerate(RACK_X, start=1):
        stations[f"rack_{i}_entry"] = pose(x, RACK_Y1 + 1.3, S)
        stations[f"rack_{i}"] = pose(x, slot_end + DOCK_GAP + FORK_REACH, S)
    shelf_end = SHELF_X0 + SLOT_DEPTH
    for i, y in enumerate(SHELF_Y, start=1):
        stations[f"shelf_{i}_entry"] = pose(SHELF_X0 - 1.3, y, E)
        stations[f"shelf_{i}"] = pose(shelf_end - DOCK_GAP - FORK_REACH, y, E)
    zones.append(Zone("speed", box(3.0, dock_y - 2.8, 16.0, VAN_Y0), name="bay_apron", max_speed_mps=0.3))
    zones.append(Zone("keepout", box(0.0, 12.0, 2.5, 16.0), name="pedestrian_door"))
    return MapBundle(c.grid, stations, zones, MapMeta(), "service_station")


# --- warehouse (planner benchmarks) -----------------------------------------------------------
WH_RACK_X = (3.0, 8.4, 13.8, 19.2, 24.6)  # west edges of 2.4 m double racks; aisles 3.0 m between
WH_RACK_Y = ((5.0, 23.5), (26.5, 45.0))  # two rack blocks with a 3 m cross aisle between them


def warehouse() -> MapBundle:
    c = Canvas(-0.3, -0.3, 30.3, 50.3, 0.03)
    c.hall(0.0, 0.0, 30.0, 50.0, t=0.3)
    for x0 in WH_RACK_X:
        for y0, y1 in WH_RACK_Y:
            c.wall(x0, y0, x0 + 2.4, y1)
    for y0, y1 in WH_RACK_Y:
        c.wall(28.2, y0, 30.0, y1)  # single wall rack; a 1.2 m narrow aisle x in [27.0, 28.2]
    stations: dict[str, Pose2D] = {"start": pose(1.5, 2.0, E), "dock_out": pose(22.0, 2.5, E)}
    stations["aisle_0_south"] = pose(1.5, 6.5, N)  # the 3 m aisle along the west wall
    stations["aisle_0_north"] = pose(1.5, 43.5, N)
    for k, (xa, xb) in enumerate(itertools.pairwise(WH_RACK_X), start=1):
        ax = (xa + 2.4 + xb) / 2
        stations[f"aisle_{k}_south"] = pose(ax, 6.5, N)
        stations[f"aisle_{k}_north"] = pose(ax, 43.5, N)
    stations["narrow_south"] = pose(27.6, 3.5, N)
    stations["narrow_north"] = pose(27.6, 46.5, N)
    stations["cross_middle"] = pose(15.0, 25.0, E)
    stations["goal_far"] = pose(27.0, 48.0, W)
    return MapBundle(c.grid, stations, [], MapMeta(), "warehouse")


# --- turning bays (pivot-aware planning) --------------------------------------------------------
PIVOT_R = 0.905  # the footprint's sweep radius about base_link (chassis tail corners)
BAY_SPARE = 0.05  # free space beyond the pivot circle, measured to the faces of the wall cells
AISLE_W = 0.90
TB_HALL_X1 = 3.5  # hall x in [0, 3.5], y in [0, 6]; aisles east of it, bays at their ends
TB_BAY_X = 7.5  # bay centres (x)
TB_ROUND_Y, TB_SQUARE_Y = 1.5, 4.5  # aisle / bay centre lines (y)


def turning_bays() -> MapBundle:
    c = Canvas(-0.6, -0.6, 9.2, 6.6, 0.05)
    c.wall(-0.6, -0.6, 9.2, 6.6)
    c.hall(0.0, 0.0, TB_HALL_X1, 6.0)
    r = PIVOT_R + BAY_SPARE
    for y in (TB_ROUND_Y, TB_SQUARE_Y):
        c.free(TB_HALL_X1, y - AISLE_W / 2, TB_BAY_X, y + AISLE_W / 2)
    # cell centres within r + 0.6 cell: the nearest wall cell faces are then r (+1 mm) from the centre
    c.disc(TB_BAY_X, TB_ROUND_Y, r + 0.6 * c.res, FREE)
    c.free(TB_BAY_X - r, TB_SQUARE_Y - r, TB_BAY_X + r, TB_SQUARE_Y + r)
    # hall furniture, so AMCL has features besides the walls
    c.wall(0.0, 2.6, 0.6, 3.4)  # cabinet on the west wall
    c.wall(1.4, 5.5, 2.4, 6.0)  # bench on the north wall
    c.wall(1.6, 0.0, 2.0, 0.3)  # radiator on the south wall
    stations: dict[str, Pose2D] = {"start": pose(1.5, 3.0, E)}
    for name, y in (("round", TB_ROUND_Y), ("square", TB_SQUARE_Y)):
        stations[f"{name}_aisle_in"] = pose(5.85, y, E)  # in the aisle, forks towards the bay
        stations[f"{name}_aisle_out"] = pose(4.2, y, W)  # near the aisle's mouth, turned round
        stations[f"{name}_bay"] = pose(TB_BAY_X, y, W)  # pivot spot, facing out of the bay
    return MapBundle(c.grid, stations, [], MapMeta(), "turning_bays")


# name -> (drawing function, image format); the big warehouse is stored as PNG (map_server reads both).
MAKERS = {"institute_floor": (institute_floor, "pgm"), "test_room": (test_room, "pgm"),
          "service_station": (service_station, "pgm"), "warehouse": (warehouse, "png"),
          "turning_bays": (turning_bays, "pgm")}


def main(out_dir: Path = HERE) -> None:
    for name, (make, image_format) in MAKERS.items():
        bundle = make()
        save_map(bundle, out_dir / f"{name}.yaml", image_format=image_format)
        g = bundle.grid
        print(f"{name}: {g.width}x{g.height} cells, {g.size_m[0]:.1f} m x {g.size_m[1]:.1f} m, "
              f"stations {', '.join(bundle.stations)}")


if __name__ == "__main__":
    main()
