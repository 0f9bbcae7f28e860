"""Local controllers (``rpp``, ``dwa``) in closed loop with the simulated forklift.

The simulator (``robot.sim``: drive models with the 60 deg/s steering rate, tricycle body with
slip) is stepped by a ``SteppedClock``; the controller reads the drives' feedback through the
direct drive train and is fed the simulator's TRUE pose (no localization in the loop here: that is
the runtime's job). Every error below is measured on the TRUE pose.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from robot.geometry import Pose2D, wrap_angle
from robot.grid import OCCUPIED, OccupancyGrid
from robot.kinematics import wheel_to_twist
from robot.nav.controllers import available_controllers, make_controller
from robot.nav.controllers.clearance import FootprintProbe, ObstacleField, outline_points
from robot.nav.controllers.model import rollout
from robot.nav.controllers.tracking import split_legs
from robot.params import DEFAULT_PARAMS
from robot.runtime.clock import SteppedClock
from robot.sim.simulator import ForkliftSimulator
from robot.sim.world import World

pytestmark = pytest.mark.integration

CONTROLLERS = ["rpp", "dwa", "mppi"]


def line(x0: float, y0: float, x1: float, y1: float, direction: float, n: int = 40) -> np.ndarray:
    yaw = math.atan2(y1 - y0, x1 - x0) if direction > 0 else math.atan2(y0 - y1, x0 - x1)
    return np.column_stack([np.linspace(x0, x1, n), np.linspace(y0, y1, n), np.full(n, yaw),
                            np.full(n, direction)])


def free_grid() -> OccupancyGrid:
    return OccupancyGrid.empty(12.0, 8.0, 0.05, origin=Pose2D(-3.0, -4.0, 0.0))


def drive(name: str, grid: OccupancyGrid, start: Pose2D, path: np.ndarray, t_max: float = 40.0,
          **cfg: float) -> dict:
    """Closed loop at 20 Hz; returns the trace and the final TRUE pose."""
    sim = ForkliftSimulator(World(grid), start_pose=start, laser=False, depth=False)
    clock = SteppedClock(0.005)
    sim.attach(clock)
    drv = sim.make_direct_drivetrain(clock=clock)
    ctrl = make_controller(name, DEFAULT_PARAMS, **cfg)
    ctrl.set_path(path)
    trace = []
    out = None
    while clock.now() < t_max:
        fb = drv.feedback()
        v, w = wheel_to_twist(fb.wheel_speed_mps, fb.steering_angle_rad)
        out = ctrl.compute(sim.ground_truth(), v, w, fb.steering_angle_rad, grid, clock.now())
        truth = sim.ground_truth()
        trace.append((clock.now(), truth.x, truth.y, truth.yaw, fb.wheel_speed_mps, fb.steering_angle_rad,
                      out.wheel_speed, out.steering_rad, out.blocked))
        if out.at_goal:
            break
        drv.command(out.wheel_speed, out.steering_rad)
        clock.sleep(0.05)
    truth = sim.ground_truth()
    g = path[-1]
    return {"out": out, "trace": np.array(trace, dtype=float), "truth": truth, "sim": sim,
            "xy_err": math.hypot(truth.x - g[0], truth.y - g[1]),
            "yaw_err": abs(wrap_angle(truth.yaw - g[2]))}


@pytest.mark.parametrize("name", CONTROLLERS)
def test_straight_corridor_from_an_offset_start(name: str) -> None:
    """Start 10 cm beside and 6 deg off a 4 m straight path: goal met within 5 cm and 2 deg."""
    r = drive(name, free_grid(), Pose2D(0.0, 0.10, 0.1), line(0, 0, 4, 0, +1))
    assert r["out"].at_goal
    assert r["xy_err"] < 0.05
    assert r["yaw_err"] < math.radians(2.0)
    assert not r["sim"].ever_collided


def s_curve() -> np.ndarray:
    t = np.linspace(0.0, 1.0, 200)
    xs, ys = 5.0 * t, 0.6 * (1.0 - np.cos(np.pi * t))
    yaw = np.arctan2(np.gradient(ys), np.gradient(xs))
    return np.column_stack([xs, ys, yaw, np.ones_like(xs)])


@pytest.mark.parametrize("name", CONTROLLERS)
def test_s_curve_is_tracked_closely(name: str) -> None:
    """A smooth S (0.6 m lateral shift over 5 m): the TRUE pose stays within 10 cm of the path."""
    path = s_curve()
    r = drive(name, free_grid(), Pose2D(0.0, 0.0, 0.0), path)
    assert r["out"].at_goal and r["xy_err"] < 0.05 and r["yaw_err"] < math.radians(2.0)
    xy = r["trace"][:, 1:3]
    d = np.min(np.hypot(xy[:, None, 0] - path[None, :, 0], xy[:, None, 1] - path[None, :, 1]), axis=1)
    assert d.max() < 0.10


def cusp_path() -> np.ndarray:
    """2 m forward, then a reverse quarter circle (r = 1 m) to (1, 1), ending heading -y."""
    fw = line(0, 0, 2, 0, +1)
    th = np.linspace(0.0, np.pi / 2, 40)
    rv = np.column_stack([2.0 - np.sin(th), 1.0 - np.cos(th), -th, -np.ones_like(th)])
    return np.vstack([fw, rv[1:]])


@pytest.mark.parametrize("name", CONTROLLERS)
def test_cusp_stops_before_changing_gear(name: str) -> None:
    """Forward, stop, reverse on an arc: the wheel speed never changes sign while moving.

    Only drive commands count (wheel within 85 deg): a pivot's speed sign is a turning sense.
    """
    path = cusp_path()
    r = drive(name, free_grid(), Pose2D(0.0, 0.0, 0.0), path)
    assert r["out"].at_goal
    assert r["xy_err"] < 0.05 and r["yaw_err"] < math.radians(2.0)
    tr = r["trace"]
    cmd = tr[:, 6]
    driving = np.abs(tr[:, 7]) < math.radians(85.0)  # pivots (final yaw fix) turn either way
    nz = np.flatnonzero((np.abs(cmd) > 1e-9) & driving)
    flips = nz[1:][np.sign(cmd[nz[1:]]) != np.sign(cmd[nz[:-1]])]
    assert len(flips) == 1  # exactly one gear change
    i = flips[0]
    assert abs(tr[i, 4]) < 0.02  # measured wheel speed at the flip: standing
    cusp = path[39, :2]
    assert math.hypot(tr[i, 1] - cusp[0], tr[i, 2] - cusp[1]) < 0.05  # stopped at the cusp
    assert np.any(tr[:, 4] < -0.1) and np.any(tr[:, 4] > 0.1)  # really drove both ways


@pytest.mark.parametrize("name", CONTROLLERS)
def test_pivot_turns_in_place_with_the_wheel_across(name: str) -> None:
    """A 90 deg pivot, then 2 m straight: base_link stays put while the robot turns."""
    piv = np.array([[0, 0, 0, 1], [0, 0, math.pi / 4, 0], [0, 0, math.pi / 2, 0]], dtype=float)
    path = np.vstack([piv, line(0, 0, 0, 2, +1)[1:]])
    r = drive(name, free_grid(), Pose2D(0.0, 0.0, 0.0), path)
    assert r["out"].at_goal and r["xy_err"] < 0.05 and r["yaw_err"] < math.radians(2.0)
    tr = r["trace"]
    turning = tr[np.unwrap(tr[:, 3]) < math.pi / 2 - 0.05]
    assert np.max(np.hypot(turning[:, 1], turning[:, 2])) < 0.02  # base_link did not wander
    moving = turning[np.abs(turning[:, 4]) > 0.02]
    assert len(moving) > 10
    assert np.all(np.abs(np.abs(moving[:, 5]) - math.pi / 2) < math.radians(4.0))  # wheel across


@pytest.mark.parametrize("name", CONTROLLERS)
def test_stops_in_front_of_an_unmapped_box_and_reports_blocked(name: str) -> None:
    """A box across the path in the costmap: the robot stops short, never touches it, says blocked."""
    grid = free_grid()
    box = np.array([[3.0, -0.6], [3.3, -0.6], [3.3, 0.6], [3.0, 0.6]])
    grid.fill_polygon(box, OCCUPIED)
    r = drive(name, grid, Pose2D(0.0, 0.0, 0.0), line(0, 0, 5, 0, +1), t_max=20.0)
    assert not r["sim"].ever_collided
    assert not r["out"].at_goal
    assert r["out"].blocked
    tip = r["truth"].x + DEFAULT_PARAMS.tine_x_m[1]
    assert 2.6 < tip < 3.0  # stopped within 40 cm of the box, not in it


def test_docking_mode_slows_the_final_approach() -> None:
    """With docking=True the last metre is driven at no more than the docking speed."""
    path = line(0, 0, 3, 0, +1)
    ctrl = make_controller("rpp")
    ctrl.set_path(path, docking=True)
    out = ctrl.compute(Pose2D(2.4, 0.0, 0.0), 0.12, 0.0, 0.0, None, 0.0)
    assert out.info["v_ref"] <= ctrl.cfg["docking_speed"] + 1e-9
    assert 0 < out.wheel_speed <= ctrl.cfg["docking_speed"] + 1e-9
    ctrl.set_path(path, docking=False)
    out = ctrl.compute(Pose2D(2.4, 0.0, 0.0), 0.12, 0.0, 0.0, None, 0.0)
    assert out.info["v_ref"] > 2 * ctrl.cfg["docking_speed"]
    assert out.wheel_speed > ctrl.cfg["docking_speed"]


def test_rollout_respects_the_steering_rate() -> None:
    """Commanding 90 deg from straight: after 0.5 s the wheel is at 30 deg (60 deg/s), not 90."""
    traj = rollout((0.0, 0.0, 0.0, 0.0, 0.3), np.full((1, 10), 0.3), np.full((1, 10), math.pi / 2),
                   0.05, DEFAULT_PARAMS)
    assert traj[0, -1, 3] == pytest.approx(math.radians(30.0), abs=1e-9)
    assert traj[0, -1, 0] > 0.1  # it kept rolling forward while the wheel swung


def test_outline_clearance_matches_geometry() -> None:
    """A wall 0.30 m beyond the fork tips: clearance about 0.30 m (within a cell)."""
    grid = free_grid()
    tip = DEFAULT_PARAMS.tine_x_m[1]
    grid.fill_polygon(np.array([[tip + 0.3, -2], [tip + 0.6, -2], [tip + 0.6, 2], [tip + 0.3, 2]]), OCCUPIED)
    f = ObstacleField.from_any(grid).local(0.0, 0.0, 2.0)
    c = f.clearance(np.array([[0.0, 0.0, 0.0]]), outline_points(DEFAULT_PARAMS))[0]
    assert abs(c - 0.30) < 0.05
    c2 = f.clearance(np.array([[0.32, 0.0, 0.0]]), outline_points(DEFAULT_PARAMS))[0]
    assert c2 < 0.0  # tips inside the wall


def test_legs_split_at_cusps_and_pivots() -> None:
    """Forward, reverse (a cusp), then a +90 deg pivot at the end: three legs in that order."""
    end = cusp_path()[-1]
    piv = np.array([[end[0], end[1], -math.pi / 4, 0.0], [end[0], end[1], 0.0, 0.0]])
    legs = split_legs(np.vstack([cusp_path(), piv]))
    assert [lg.kind for lg in legs] == ["drive", "drive", "pivot"]
    assert legs[0].direction == 1.0 and legs[1].direction == -1.0
    assert legs[0].length == pytest.approx(2.0, abs=1e-6)
    assert legs[2].rotation == pytest.approx(math.pi / 2, abs=1e-9)


def test_bad_input_is_refused_with_a_clear_error() -> None:
    assert set(CONTROLLERS) <= set(available_controllers())
    with pytest.raises(ValueError, match="unknown controller"):
        make_controller("teb")
    with pytest.raises(ValueError, match="unknown rpp controller option"):
        make_controller("rpp", lookahed=1.0)
    ctrl = make_controller("rpp")
    with pytest.raises(ValueError, match="N, 4"):
        ctrl.set_path(np.zeros((3, 3)))
    ctrl.set_path(line(0, 0, 1, 0, +1))
    with pytest.raises(ValueError, match="not finite"):
        ctrl.compute(Pose2D(math.nan, 0, 0), 0, 0, 0, None, 0.0)
    with pytest.raises(ValueError, match="cannot read obstacles"):
        ctrl.compute(Pose2D(), 0, 0, 0, "map", 0.0)


def test_grouped_probe_equals_checking_every_outline_point() -> None:
    """The grouped early-out is exact: same clearance as the brute force over all points."""
    grid = OccupancyGrid.empty(6.0, 6.0, 0.05, origin=Pose2D(-3.0, -3.0, 0.3))
    rng = np.random.default_rng(3)
    for _ in range(25):
        x, y = rng.uniform(-2.5, 2.5, 2)
        s = rng.uniform(0.05, 0.6)
        grid.fill_polygon(np.array([[x, y], [x + s, y], [x + s, y + s], [x, y + s]]), OCCUPIED)
    pts = outline_points(DEFAULT_PARAMS, 0.04)
    probe = FootprintProbe.build(pts, DEFAULT_PARAMS)
    f = ObstacleField.from_any(grid).local(0.0, 0.0, 2.2)
    poses = np.column_stack([rng.uniform(-3.5, 3.5, 3000), rng.uniform(-3.5, 3.5, 3000),
                             rng.uniform(-math.pi, math.pi, 3000)])
    np.testing.assert_array_equal(f.clearance(poses, probe), f.clearance(poses, pts))


def test_local_clearance_field_equals_scipy_distance_transform() -> None:
    """The compiled capped field is scipy's EDT (less half a cell, capped) to the last bit or so."""
    from scipy.ndimage import distance_transform_edt

    from robot.nav.controllers.clearance import FIELD_CAP_M

    rng = np.random.default_rng(3)
    for res in (0.05, 0.025, 0.1):
        for density in (0.0, 0.002, 0.02, 0.2, 1.0):
            lethal = rng.random((int(rng.integers(1, 90)), int(rng.integers(1, 90)))) < density
            lethal[rng.integers(lethal.shape[0]), :] |= density > 0.01  # a wall across
            got = ObstacleField(lethal, res).local(0.5 * lethal.shape[1] * res, 0.5 * lethal.shape[0] * res,
                                                   10.0).field
            want = np.full(lethal.shape, FIELD_CAP_M)
            if lethal.any():
                want = np.minimum(distance_transform_edt(~lethal, sampling=res) - 0.5 * res, FIELD_CAP_M)
            assert got.shape == want.shape
            assert np.abs(got - want).max() < 1e-15
