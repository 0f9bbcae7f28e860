"""Collision monitor: zones from the real footprint, swept with the commanded motion; stale scans.

Synthetic scans put single obstacles where the geometry says they must (or must not) matter; the
closed-loop tests drive the simulated forklift at a wall and a box with the monitor in the loop
and check against the simulator's ground truth that it stops in time, without touching.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from robot.geometry import Pose2D
from robot.grid import OccupancyGrid
from robot.kinematics import twist_to_limited_wheel
from robot.messages import LaserScan
from robot.nav.collision_monitor import CollisionMonitor, CollisionMonitorConfig, MonitorAction
from robot.sim.simulator import ForkliftSimulator
from robot.sim.world import Box, World

LASER = Pose2D(0.12, 0.0, 0.0)


def scan_with(points_base: list[tuple[float, float]], stamp: float = 10.0, mount: Pose2D = LASER,
              fov: float = math.radians(270), step: float = math.radians(0.5)) -> LaserScan:
    """An LMS100-like scan that sees nothing but the given base_link points."""
    n = round(fov / step) + 1
    angle_min = -fov / 2
    ranges = np.full(n, 8.0)
    for px, py in points_base:
        local = mount.inverse().transform_points(np.array([[px, py]]))[0]
        a = math.atan2(local[1], local[0])
        i = round((a - angle_min) / step)
        if 0 <= i < n:
            ranges[i] = math.hypot(local[0], local[1])
    return LaserScan(stamp, angle_min, step, ranges, 0.05, 8.0, mount)


def cluster(x: float, y: float) -> list[tuple[float, float]]:
    """A small object: three returns 1 cm apart (the monitor wants at least two points)."""
    return [(x, y - 0.01), (x, y), (x, y + 0.01)]


@pytest.fixture
def mon() -> CollisionMonitor:
    return CollisionMonitor()


def test_no_scan_or_old_scan_stops(mon):
    v, w, action = mon.limit(0.5, 0.1, None, 10.0)
    assert (v, w, action) == (0.0, 0.0, "stale_scan")
    v, w, action = mon.limit(0.5, 0.1, scan_with([], stamp=9.5), 10.0)
    assert (v, w) == (0.0, 0.0) and action == "stale_scan"
    assert "0.50 s old" in action.reason
    v, w, action = mon.limit(0.5, 0.1, scan_with([], stamp=9.9), 10.0)
    assert action == "none" and (v, w) == (0.5, 0.1)


def test_free_space_passes_the_command_unchanged(mon):
    assert mon.limit(0.8, -0.3, scan_with([]), 10.0) == (0.8, -0.3, "none")
    assert isinstance(mon.limit(0.8, -0.3, scan_with([]), 10.0).action, MonitorAction)


def test_obstacle_just_ahead_of_the_fork_tips_stops(mon):
    tip = 0.70
    v, w, action = mon.limit(0.3, 0.0, scan_with(cluster(tip + 0.03, 0.2)), 10.0)
    assert (v, w) == (0.0, 0.0) and action == "stop"
    assert "stop zone" in action.reason


def test_within_stopping_distance_the_speed_is_cut_and_curvature_kept(mon):
    # 0.30 m ahead of the tips: at 0.5 m/s the robot needs 0.25 s + 1 s of braking (0.62 m).
    v, w, action = mon.limit(0.5, 0.2, scan_with(cluster(0.70 + 0.30, 0.0)), 10.0)
    assert action == "slow"
    assert 0.0 < v < 0.25
    assert w / v == pytest.approx(0.2 / 0.5)
    # ... and at that reduced speed the stop zone really is clear.
    t = mon.stop_time(v, w)
    assert v * t + mon.config.stop_margin_m < 0.30


def test_zone_grows_with_speed(mon):
    obstacle = scan_with(cluster(0.70 + 1.0, 0.0))  # 1 m ahead of the tips
    slow = mon.limit(0.3, 0.0, obstacle, 10.0)
    fast = mon.limit(1.0, 0.0, obstacle, 10.0)
    assert slow == (0.3, 0.0, "none")
    assert fast.action == "slow" and fast.v < 1.0


def test_only_the_direction_of_travel_matters(mon):
    rear = Pose2D(-0.80, 0.0, math.pi)  # a sensor looking backwards
    inside = mon.config.stop_margin_m - 0.01  # within the stop margin, whatever its setting
    close = scan_with(cluster(-0.85 - inside, 0.0), mount=rear)
    assert mon.limit(0.5, 0.0, close, 10.0).action == "none"  # driving away from it
    assert mon.limit(-0.3, 0.0, close, 10.0) == (0.0, 0.0, "stop")  # reversing into it
    near = scan_with(cluster(-0.85 - 0.10, 0.0), mount=rear)
    crawl = mon.limit(-0.3, 0.0, near, 10.0)  # 10 cm: creeping on is safe, full speed is not
    assert crawl.action == "slow" and -0.3 < crawl.v < 0.0


def test_pivot_sweeps_the_rear_corners(mon):
    # Beside the chassis' rear part, 0.29 m clear of its side: harmless for straight driving,
    # but a pivot about base_link swings the rear corner (0.905 m out) through it.
    pts = cluster(-0.60, 0.60)
    side = scan_with(pts, mount=Pose2D(-0.30, 0.0, 0.0), fov=math.radians(360))
    assert mon.limit(0.3, 0.0, side, 10.0).action == "none"
    pivot = mon.limit(0.0, -0.5, side, 10.0)  # clockwise: the rear swings to the left (+y)
    assert pivot.action in ("stop", "slow")
    assert abs(pivot.w) < 0.5


def test_a_single_spurious_return_is_ignored(mon):
    x = 0.70 + mon.config.stop_margin_m - 0.01  # ahead of the tine tip, within the stop margin
    assert mon.limit(0.3, 0.0, scan_with([(x, 0.2)]), 10.0).action == "none"
    assert mon.limit(0.3, 0.0, scan_with(cluster(x, 0.2)), 10.0).action == "stop"


def test_reversing_blind_is_capped(mon):
    v, w, action = mon.limit(-0.5, 0.1, scan_with([]), 10.0)  # the front laser cannot see behind
    assert action == "slow" and "no scan looks" in action.reason
    assert v == pytest.approx(-0.2) and w == pytest.approx(0.04)
    rear = scan_with([], mount=Pose2D(-0.80, 0.0, math.pi))
    assert mon.limit(-0.5, 0.1, [scan_with([]), rear], 10.0) == (-0.5, 0.1, "none")


def test_bad_input_is_refused(mon):
    with pytest.raises(ValueError, match="finite"):
        mon.limit(math.nan, 0.0, scan_with([]), 10.0)
    with pytest.raises(ValueError, match="LaserScan"):
        mon.limit(0.1, 0.0, [object()], 10.0)  # type: ignore[list-item]
    with pytest.raises(ValueError, match="slow_margin_m"):
        CollisionMonitorConfig(stop_margin_m=0.3, slow_margin_m=0.1)
    with pytest.raises(ValueError, match="decel_mps2"):
        CollisionMonitorConfig(decel_mps2=0.0)
    with pytest.raises(ValueError, match="unknown monitor action"):
        MonitorAction("brake")


# --- closed loop with the simulator ------------------------------------------------------
def _drive_at(world: World, start: Pose2D, v_cmd: float, seconds: float, monitor: CollisionMonitor | None,
              w_cmd: float = 0.0):
    sim = ForkliftSimulator(world, seed=4, start_pose=start, depth=False)
    drive = sim.make_direct_drivetrain()
    dt, t_ctrl, phi = 0.01, 0.0, 0.0
    actions = []
    cmd_v = 0.0
    while sim.now() < seconds:
        if sim.now() >= t_ctrl - 1e-9:  # 20 Hz control
            t_ctrl += 0.05
            cmd_v, cmd_w = v_cmd, w_cmd
            if monitor is not None:
                cmd_v, cmd_w, action = monitor.limit(v_cmd, w_cmd, sim.latest_scan("laser"), sim.now())
                actions.append(str(action))
            cmd = twist_to_limited_wheel(cmd_v, cmd_w, sim.params, phi)
            phi = cmd.steering_rad
            drive.command(cmd.speed_mps, cmd.steering_rad)
        sim.step(sim.now(), dt)
    return sim, actions


def _room() -> OccupancyGrid:
    g = OccupancyGrid.empty(12.0, 6.0, 0.05, origin=Pose2D(-2.0, -3.0, 0.0))
    g.fill_polygon(np.array([[6.0, -3.0], [7.0, -3.0], [7.0, 3.0], [6.0, 3.0]]), 100)  # wall at x = 6
    return g


@pytest.mark.integration  # a closed-loop simulated run
def test_closed_loop_stops_before_a_wall():
    world = World(_room())
    sim, actions = _drive_at(world, Pose2D(0.0, 0.0, 0.0), 0.8, 25.0, CollisionMonitor())
    gap = 6.0 - (sim.ground_truth().x + 0.70)  # wall face to the fork tips
    assert not sim.ever_collided
    assert abs(sim.body.v) < 1e-3  # standing
    assert 0.0 < gap < 0.25
    assert "slow" in actions and actions[-1] == "stop"
    # Without the monitor the same command drives into the wall.
    sim2, _ = _drive_at(world, Pose2D(0.0, 0.0, 0.0), 0.8, 12.0, None)
    assert sim2.ever_collided


@pytest.mark.integration  # a closed-loop simulated run
def test_closed_loop_stops_for_an_object_not_on_the_map():
    world = World(_room(), [Box(4.0, 0.15, 0.0, 0.3, 0.3)])  # in front of the right tine
    sim, actions = _drive_at(world, Pose2D(0.0, 0.0, 0.0), 0.5, 20.0, CollisionMonitor())
    assert not sim.ever_collided
    assert 0.0 < 3.85 - (sim.ground_truth().x + 0.70) < 0.25
    assert actions[-1] == "stop"


def test_the_gap_between_the_tines_is_not_the_footprint(mon):
    """A post between the fork tines (a pallet's middle block) is 0.6 m from the chassis face."""
    x = 0.70 + mon.config.stop_margin_m - 0.01  # within the stop margin of the tine tips
    between = scan_with(cluster(x, 0.0))
    on_tine = scan_with(cluster(x, 0.2))
    assert mon.limit(0.2, 0.0, on_tine, 10.0).action == "stop"
    assert mon.limit(0.2, 0.0, between, 10.0).action != "stop"


def test_standing_inside_the_margin_it_may_move_away_but_not_closer(mon):
    """A box 1.5 cm beside the right tine (inside the 3 cm stop margin) — where the robot ends up
    when a box the plan did not know appears next to it. Driving parallel to it, either way,
    or turning away is allowed; turning towards it is not, nor is driving at the box."""
    side = scan_with([(0.40, -0.265), (0.42, -0.265), (0.44, -0.265)])
    for v, w in ((-0.15, 0.0), (0.15, 0.0), (-0.15, -1e-4), (0.1, 0.2)):
        v2, w2, action = mon.limit(v, w, side, 10.0)
        assert action != "stop" and v2 != 0.0, (v, w, action.reason)
    v2, w2, action = mon.limit(0.1, -0.2, side, 10.0)  # tines swing right, into the box
    assert (v2, w2, action) == (0.0, 0.0, "stop")
    ahead = scan_with(cluster(0.715, -0.2))  # 1.5 cm in front of the right tine's tip
    assert mon.limit(0.1, 0.0, ahead, 10.0)[2] == "stop"
    assert mon.limit(-0.1, 0.0, ahead, 10.0)[2] != "stop"


@pytest.mark.parametrize("w_cmd, may_move", [(0.0, True), (0.02, True), (-0.02, False)])
def test_backing_away_along_a_box_inside_the_margin_but_not_into_it(w_cmd, may_move):
    """Closed loop, reversing at creep speed with a box 2 cm beside the right tine (inside the
    3 cm stop margin: where the robot stands when a box no plan knew appears next to it).
    Straight back or turning the tines away it may go; turning them into the box (1.4 cm/s
    sideways at the tips) it is held, although each cycle would close in only 0.7 mm: a
    tolerance per cycle would let a slow robot creep into the box."""
    box = Box(0.45, -0.37, 0.0, 0.6, 0.2)  # face at y = -0.27 from x = 0.15 to 0.75
    world = World(_room(), [box])
    start = Pose2D(0.0, 0.0, 0.0)
    sim, actions = _drive_at(world, start, -0.05, 12.0, CollisionMonitor(), w_cmd=w_cmd)
    assert not sim.ever_collided
    travelled = sim.ground_truth().distance_to(start)
    if may_move:
        assert travelled > 0.3 and "stop" not in actions
    else:
        assert travelled < 0.05 and actions[-1] == "stop"
