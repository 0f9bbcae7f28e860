"""A simulated drive for the SLAM tests: a ring corridor ray-cast with robot.sim, drifting odometry.

The world is drawn here (no shared data): a 26 m x 16 m ring corridor around a block, with
pillars, recesses and a side room so that places differ. The robot drives once round and on past
its start (so the loop must be closed), scanning every ~0.8 m with a 181-beam, 180 deg laser
(CARMEN's FLASER layout); odometry drifts like a real wheeled robot (scale error, heading bias per
metre, noise), so the odometry alone ends metres off and only scan matching plus the loop closure
can bring the trajectory back.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from robot.geometry import Pose2D
from robot.grid import OCCUPIED, OccupancyGrid
from robot.sim.sensors import cast_rays
from robot.sim.world import World
from robot.slam.logs import ScanRecord, carmen_beam_geometry

RANGE_MAX = 20.0


def _rect(ax, ay, bx, by):
    return np.array([[ax, ay], [bx, ay], [bx, by], [ax, by]], dtype=float)


def ring_world() -> World:
    grid = OccupancyGrid.empty(30.0, 20.0, 0.05, origin=Pose2D(-2.0, -2.0, 0.0))
    t = 0.15
    x0, y0, x1, y1 = -1.0, -1.0, 27.0, 17.0  # outer wall
    for w in (_rect(x0, y0, x1, y0 + t), _rect(x0, y1 - t, x1, y1), _rect(x0, y0, x0 + t, y1),
              _rect(x1 - t, y0, x1, y1)):
        grid.fill_polygon(w, OCCUPIED)
    grid.fill_polygon(_rect(2.0, 2.0, 24.0, 14.0), OCCUPIED)  # the inner block
    # features: pillars on the outer side, recesses in the block, a side room's door frame
    for px, py, s in ((5.0, -0.2, 0.4), (11.0, 0.1, 0.3), (18.5, -0.3, 0.5), (26.0, 6.0, 0.4),
                      (25.8, 11.0, 0.3), (20.0, 16.0, 0.5), (13.0, 15.6, 0.3), (7.5, 16.2, 0.4),
                      (0.0, 12.0, 0.4), (-0.2, 5.0, 0.3), (23.0, 0.5, 0.3), (1.0, 15.0, 0.3)):
        grid.fill_polygon(_rect(px - s / 2, py - s / 2, px + s / 2, py + s / 2), OCCUPIED)
    for ax, ay, bx, by in ((8.0, 2.0, 9.5, 2.8), (15.0, 13.3, 17.0, 14.0), (23.3, 6.0, 24.0, 8.0),
                           (2.0, 9.0, 2.6, 10.5)):
        grid.fill_polygon(_rect(ax, ay, bx, by), 0)
    grid.fill_polygon(_rect(13.0, -1.0, 13.3, -0.3), OCCUPIED)  # a door frame stub
    return World(grid, raster_factor=1)


def ring_path(step: float = 0.8, laps: float = 1.25) -> list[Pose2D]:
    """Poses along the ring's centre line (y = 0.5 .. 15.5, x = 0.5 .. 25.5), corners turned in place."""
    corners = [(0.5, 0.5), (25.5, 0.5), (25.5, 15.5), (0.5, 15.5)]
    total = 2 * (25.0 + 15.0) * laps
    poses: list[Pose2D] = []
    dist = 0.0
    k = 0
    while dist < total:
        a = corners[k % 4]
        b = corners[(k + 1) % 4]
        seg = math.hypot(b[0] - a[0], b[1] - a[1])
        yaw = math.atan2(b[1] - a[1], b[0] - a[0])
        if poses:  # turn in place at the corner, two scans
            prev = poses[-1].yaw
            d = math.atan2(math.sin(yaw - prev), math.cos(yaw - prev))
            poses.append(Pose2D(a[0], a[1], prev + d / 2))
        n = max(1, round(seg / step))
        for s in range(n):
            if dist >= total:
                break
            f = s / n
            poses.append(Pose2D(a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1]), yaw))
            dist += seg / n
        k += 1
    return poses


def simulate(seed: int = 3, n_beams: int = 181, **kw) -> tuple[list[ScanRecord], list[Pose2D]]:
    """Scans along ``ring_path`` with drifting odometry; returns (records, true poses)."""
    world = ring_world()
    rng = np.random.default_rng(seed)
    truth = ring_path(**kw)
    a0, inc = carmen_beam_geometry(n_beams)
    beams = a0 + inc * np.arange(n_beams)
    recs = []
    odo = truth[0]
    for k, p in enumerate(truth):
        if k:
            d = p.relative_to(truth[k - 1])
            dist = math.hypot(d.x, d.y)
            noisy = Pose2D(d.x * 1.015 + rng.normal(0, 0.02 * dist), d.y * 1.015 + rng.normal(0, 0.01 * dist),
                           d.yaw + math.radians(0.3) * dist
                           + rng.normal(0, 0.05 * abs(d.yaw) + math.radians(0.3) * dist))
            odo = odo.compose(noisy)
        # (rays exactly along cell boundaries are slow to trace in robot.sim: nudge them off)
        r = cast_rays(world, p.x + 1.3e-4, p.y + 1.7e-4, p.yaw + beams + 1.1e-5, RANGE_MAX)
        r = np.where(np.isfinite(r), r + rng.normal(0, 0.01, r.size), RANGE_MAX)
        recs.append(ScanRecord(float(k) * 0.5, r, a0, inc, RANGE_MAX, odo))
    return recs, truth


def carmen_lines(recs: list[ScanRecord]) -> list[str]:
    """The records as CARMEN FLASER lines (laser pose = odometry, as in a raw log)."""
    out = []
    for r in recs:
        p = f"{r.odom.x:.6f} {r.odom.y:.6f} {r.odom.yaw:.6f}"
        out.append(f"FLASER {len(r.ranges)} " + " ".join(f"{v:.3f}" for v in r.ranges)
                   + f" {p} {p} {r.timestamp:.6f} sim {r.timestamp:.6f}")
        out.append(f"ODOM {p} 0 0 0 {r.timestamp:.6f} sim {r.timestamp:.6f}")
    return out


def alignment(est: list[Pose2D], truth: list[Pose2D]):
    """The least-squares rigid transform (no scale) taking estimated positions onto the true ones:
    a function mapping (N, 2) points of the estimate's frame into the truth's."""
    e = np.array([[p.x, p.y] for p in est])
    r = np.array([[p.x, p.y] for p in truth])
    me, mr = e.mean(0), r.mean(0)
    u, _, vt = np.linalg.svd((e - me).T @ (r - mr))
    d = np.sign(np.linalg.det(vt.T @ u.T))
    rot = vt.T @ np.diag([1, d]) @ u.T
    return lambda pts: (rot @ (np.asarray(pts, dtype=float) - me).T).T + mr


def ate(est: list[Pose2D], truth: list[Pose2D]) -> float:
    """Position RMSE after the least-squares rigid alignment (as the CARMEN benchmark scores)."""
    err = alignment(est, truth)([[p.x, p.y] for p in est]) - np.array([[p.x, p.y] for p in truth])
    return float(np.sqrt((err**2).sum(axis=1).mean()))


def wall_distances(built: OccupancyGrid, truth: OccupancyGrid, value: int = OCCUPIED,
                   into_walls: bool = False) -> np.ndarray:
    """For every cell of ``built`` holding ``value``: the distance (m) from its centre to the nearest
    occupied cell of the true world ``truth``, or with ``into_walls`` how deep inside a true wall it
    lies (0 outside walls); cells outside the true grid count as 1 km away."""
    from scipy import ndimage

    walls = truth.data == OCCUPIED
    dist = ndimage.distance_transform_edt(walls if into_walls else ~walls) * truth.resolution
    rows, cols = np.nonzero(built.data == value)
    x, y = built.cell_to_world(cols, rows)
    c, r = truth.world_to_cell(np.asarray(x), np.asarray(y))
    inside = (c >= 0) & (c < truth.width) & (r >= 0) & (r < truth.height)
    return np.where(inside, dist[np.clip(r, 0, truth.height - 1), np.clip(c, 0, truth.width - 1)], 1e3)


ROOM_START = Pose2D(2.0, 2.0, 0.0)
ROOM_DRIVE = [((0.4, 0.0), 8.0), ((0.3, 0.3), 10.5), ((0.4, 0.0), 7.0)]  # (v, w), robot seconds


def mapping_room(folder: Path) -> Path:
    """A 10 m x 7 m walled room with a pillar, a wall stub and a box (places that differ), saved
    as a ROS map with ``start`` at ROOM_START: the true world of the live mapping tests.
    ``ROOM_DRIVE`` (along the room, half a turn, back) maps most of it without touching a wall."""
    from robot.mapfile import MapBundle, save_map

    grid = OccupancyGrid.empty(10.0, 7.0, 0.05)
    grid.data[:4, :] = OCCUPIED
    grid.data[-4:, :] = OCCUPIED
    grid.data[:, :4] = OCCUPIED
    grid.data[:, -4:] = OCCUPIED
    grid.data[60:70, 100:110] = OCCUPIED  # pillar, x 5.0..5.5, y 3.0..3.5
    grid.data[4:20, 150:154] = OCCUPIED  # stub from the south wall at x 7.5
    grid.data[120:136, 30:40] = OCCUPIED  # box in the north-west
    return save_map(MapBundle(grid, {"start": ROOM_START}, name="room"), folder / "room.yaml")
