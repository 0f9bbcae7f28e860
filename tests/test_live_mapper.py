"""LiveMapper (robot.slam.live), pure: a drive fed scan by scan against the simulator's truth, the
incremental grid against one built from scratch, the motion filter, the frame, too few scans."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from slam_support import ate, ring_world, simulate, wall_distances

from robot.geometry import Pose2D
from robot.grid import FREE, OCCUPIED
from robot.slam.live import LiveMapper, TooFewScans, known_part
from robot.slam.occupancy import build_grid


@pytest.fixture(scope="module")
def drive():
    return simulate(seed=3)


@pytest.fixture(scope="module")
def live(drive):
    """The whole ring fed to a LiveMapper, the grid asked for every 10 scans as the console does."""
    recs, truth = drive
    m = LiveMapper(map_to_odom=truth[0].compose(recs[0].odom.inverse()))
    grids, live_poses = [], []
    for k, r in enumerate(recs):
        assert m.add(r), "scans 0.8 m apart all become nodes"
        live_poses.append(m.pose_of(r.odom))  # where the robot is, as the mapper says while driving
        if k % 10 == 0:
            grids.append((k, m.grid()))
    return m, grids, live_poses


def _cells(grid, value):
    rows, cols = np.nonzero(grid.data == value)
    x, y = grid.cell_to_world(cols, rows)
    i = np.floor(np.asarray(x) / grid.resolution).astype(int)  # cell centres: floor is exact
    j = np.floor(np.asarray(y) / grid.resolution).astype(int)
    return set(zip(i.tolist(), j.tolist(), strict=True))


def test_poses_follow_the_truth_in_the_start_frame_and_the_loop_closes(drive, live):
    recs, truth = drive
    m, _, live_poses = live
    # the map frame is the frame given at the start (here: the true one), no alignment needed
    errs = [p.distance_to(t) for p, t in zip(live_poses, truth, strict=True)]
    assert errs[0] < 1e-9
    assert max(errs[-20:]) < 0.15, "after the loop closure the drive's end is back on the truth"
    st = m.stats()
    assert st["scans"] == st["nodes"] == len(recs) and st["loop_closures"] >= 1
    grid, poses = m.finish()
    assert len(poses) == len(recs)
    assert ate(poses, truth) < 0.08  # as the offline mapper (tests/test_slam.py)
    # and unaligned, in the frame given at the start
    assert float(np.sqrt(np.mean([p.distance_to(t) ** 2 for p, t in zip(poses, truth, strict=True)]))) < 0.12
    # the finished map's walls lie on the true walls, as the offline test judges it but without the
    # alignment (tests/test_slam.py), and almost no free cell lies on a true wall
    world = ring_world().grid
    d = wall_distances(grid, world)
    assert len(d) > 1000 and np.mean(d < 0.15) > 0.9
    assert np.mean(wall_distances(grid, world, FREE, into_walls=True) > 0.1) < 0.005


def test_incremental_grid_equals_one_built_from_scratch(live):
    m, grids, _ = live
    assert all(g is not None for _, g in grids)
    # the area grows with the drive; once poses moved (a closure was solved) the canvas was recast
    areas = [int(np.count_nonzero(g.data == FREE)) for _, g in grids]
    assert areas[-1] > 3 * areas[0]
    g = m.grid()
    scratch = build_grid(m.records(), m.slam.poses, resolution=m.resolution)
    for value in (FREE, OCCUPIED):
        assert _cells(g, value) == _cells(scratch, value)
    assert m.stats()["free_area_m2"] == pytest.approx(np.count_nonzero(g.data == FREE) * 0.05**2, abs=0.01)


def test_a_standing_robot_adds_no_nodes_and_too_few_scans_is_refused(drive):
    recs, _ = drive
    m = LiveMapper()
    assert m.grid() is None
    assert m.add(recs[0])
    for k in range(50):  # the laser keeps scanning while the robot stands
        assert not m.add(replace(recs[0], timestamp=recs[0].timestamp + 0.04 * (k + 1)))
    assert m.stats()["scans"] == 51 and m.nodes == 1
    with pytest.raises(TooFewScans, match="too few scans"):
        m.finish()
    # a turn of more than 10 deg makes a node though the robot did not travel
    turned = replace(recs[0], odom=recs[0].odom.compose(Pose2D(0.0, 0.0, math.radians(12))))
    assert m.add(turned) and m.nodes == 2


def test_bad_resolution_is_refused():
    with pytest.raises(ValueError, match="resolution"):
        LiveMapper(resolution=0.0)


def test_known_part_keeps_every_seen_cell_and_drops_the_unknown_margins(live):
    m, _, _ = live
    g = m.grid()
    k = known_part(g)
    assert k.width < g.width and k.height < g.height
    for value in (FREE, OCCUPIED):
        assert _cells(k, value) == _cells(g, value)
    # one metre of unknown at most around what was seen
    seen_rows = np.nonzero((k.data != -1).any(axis=1))[0]
    assert seen_rows.min() <= 20 and k.height - 1 - seen_rows.max() <= 20
