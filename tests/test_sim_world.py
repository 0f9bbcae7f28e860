"""The simulated world: tricycle body physics, obstacles, footprint collisions, the simulator's wiring."""

import math

import numpy as np
import pytest

from robot.footprint import sample_footprint_points
from robot.geometry import Pose2D, integrate_arc, wrap_angle
from robot.grid import OCCUPIED, OccupancyGrid
from robot.params import DEFAULT_PARAMS
from robot.runtime.clock import RealTimeClock, SteppedClock
from robot.sim.physics import IDEAL, ForkliftBody, SlipModel
from robot.sim.simulator import ForkliftSimulator
from robot.sim.world import Box, Circle, World

L = DEFAULT_PARAMS.wheelbase_m


def rect(x0, y0, x1, y1):
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)


def room(res=0.05, origin=None):
    """10 m x 8 m room with 0.2 m walls, origin at (-2, -4) unless given."""
    origin = origin or Pose2D(-2.0, -4.0, 0.0)
    g = OccupancyGrid.empty(10.0, 8.0, res, origin=origin)
    o = origin
    for r in (rect(0, 0, 10, 0.2), rect(0, 7.8, 10, 8), rect(0, 0, 0.2, 8), rect(9.8, 0, 10, 8)):
        g.fill_polygon(o.transform_points(r), OCCUPIED)
    return g


# --- physics ----------------------------------------------------------------------------------
def test_straight_motion_is_exact():
    b = ForkliftBody(DEFAULT_PARAMS, slip=IDEAL, start_pose=Pose2D(1.0, 2.0, 0.5))
    for _ in range(100):
        b.step(0.01, 0.8, 0.0)
    assert b.pose.x == pytest.approx(1.0 + 0.8 * math.cos(0.5), abs=1e-12)
    assert b.pose.y == pytest.approx(2.0 + 0.8 * math.sin(0.5), abs=1e-12)
    assert b.distance_m == pytest.approx(0.8)


@pytest.mark.parametrize("phi_deg", [-60.0, -20.0, 10.0, 45.0])
def test_constant_steering_drives_a_circle_about_the_front_axle_icr(phi_deg):
    """Base_link circles the ICR (0, R) with R = -l / tan(phi); after one period it is back home."""
    phi = math.radians(phi_deg)
    s = 0.5
    v, w = s * math.cos(phi), -s * math.sin(phi) / L
    radius = v / w
    b = ForkliftBody(DEFAULT_PARAMS, slip=IDEAL)
    period = 2 * math.pi / abs(w)
    n = 400
    for i in range(n):
        b.step(period / n, s, phi)
        if i == n // 4:  # a quarter of the way round: still on the circle about (0, R)
            assert math.hypot(b.pose.x, b.pose.y - radius) == pytest.approx(abs(radius), rel=1e-9)
    assert b.pose.x == pytest.approx(0.0, abs=1e-9)
    assert b.pose.y == pytest.approx(0.0, abs=1e-9)
    assert abs(wrap_angle(b.pose.yaw)) < 1e-9
    assert radius == pytest.approx(-L / math.tan(phi))


def test_pivot_turns_about_base_link():
    b = ForkliftBody(DEFAULT_PARAMS, slip=IDEAL, start_pose=Pose2D(3.0, -1.0, 0.2))
    for _ in range(50):
        b.step(0.02, 0.35, math.pi / 2)
    assert b.pose.x == pytest.approx(3.0, abs=1e-12) and b.pose.y == pytest.approx(-1.0, abs=1e-12)
    assert wrap_angle(b.pose.yaw - 0.2) == pytest.approx(-0.35 / L * 1.0)


def test_integration_does_not_depend_on_step_size():
    a = ForkliftBody(DEFAULT_PARAMS, slip=IDEAL)
    b = ForkliftBody(DEFAULT_PARAMS, slip=IDEAL)
    a.step(2.0, 0.7, 0.3)
    for _ in range(2000):
        b.step(0.001, 0.7, 0.3)
    assert a.pose.x == pytest.approx(b.pose.x, abs=1e-9)
    assert a.pose.y == pytest.approx(b.pose.y, abs=1e-9)
    assert a.pose.yaw == pytest.approx(b.pose.yaw, abs=1e-9)
    v, w = 0.7 * math.cos(0.3), -0.7 * math.sin(0.3) / L
    ref = integrate_arc(Pose2D(), v, w, 2.0)
    assert a.pose.x == pytest.approx(ref.x) and a.pose.y == pytest.approx(ref.y)


def test_longitudinal_slip_loses_distance():
    b = ForkliftBody(DEFAULT_PARAMS, slip=SlipModel(longitudinal_slip=0.05))
    for _ in range(100):
        b.step(0.02, 1.0, 0.0)
    assert b.pose.x == pytest.approx(2.0 * 0.95)
    assert b.wheel_distance_m == pytest.approx(2.0)


def drive_noisy(seed, slip, metres=1.0, dt=0.01):
    b = ForkliftBody(DEFAULT_PARAMS, np.random.default_rng(seed), slip=slip)
    for _ in range(round(metres / (0.5 * dt))):
        b.step(dt, 0.5, 0.0)
    return b.pose


def test_noise_is_seeded_and_scales_with_distance():
    slip = SlipModel(distance_noise=0.01, heading_noise=0.01)
    assert drive_noisy(3, slip) == drive_noisy(3, slip)
    assert drive_noisy(3, slip) != drive_noisy(4, slip)
    errs = np.array([[p.x - 1.0, p.yaw] for p in (drive_noisy(s, slip) for s in range(300))])
    # the distance error's std per sqrt(metre) is the configured density (1 m driven)
    assert np.std(errs[:, 0]) == pytest.approx(0.01, rel=0.2)
    assert np.std(errs[:, 1]) == pytest.approx(0.01, rel=0.2)
    # and does not depend on the step size
    coarse = np.array([drive_noisy(s, slip, dt=0.05).x - 1.0 for s in range(300)])
    assert np.std(coarse) == pytest.approx(0.01, rel=0.2)


def test_ideal_body_ignores_rng():
    a = drive_noisy(1, IDEAL)
    assert a.x == pytest.approx(1.0, abs=1e-12) and a.y == 0.0 and a.yaw == 0.0


@pytest.mark.parametrize("kwargs", [dict(longitudinal_slip=1.0), dict(distance_noise=-1.0),
                                    dict(slip_correlation_m=0.0)])
def test_bad_slip_model_refused(kwargs):
    with pytest.raises(ValueError):
        SlipModel(**kwargs)


def test_bad_step_refused():
    b = ForkliftBody()
    with pytest.raises(ValueError, match="dt"):
        b.step(-0.1, 1.0, 0.0)
    with pytest.raises(ValueError, match="finite"):
        b.step(0.1, math.nan, 0.0)


# --- world ------------------------------------------------------------------------------------
def test_obstacles_burn_into_truth_not_into_map():
    g = room()
    before = g.data.copy()
    w = World(g, [Box(3.0, 0.0, 0.4, 1.0, 0.5), Circle(5.0, 1.0, 0.3)])
    assert np.array_equal(g.data, before)
    assert w.truth.resolution == pytest.approx(g.resolution / 2)
    assert w.occupied_at(3.0, 0.0) and w.occupied_at(5.0, 1.0) and w.occupied_at(5.25, 1.0)
    assert not w.occupied_at(5.35, 1.0) and not w.occupied_at(1.0, 0.0)
    assert w.occupied_at(-1.9, 0.0)  # the wall


def test_footprint_against_box_is_exact():
    # chassis rear edge at x = -0.85; a box whose front face is 2 cm behind it
    w = World(OccupancyGrid.empty(10, 10, 0.05, origin=Pose2D(-5, -5)), [Box(-0.97, 0.0, 0.0, 0.2, 0.4)])
    assert not w.in_collision(Pose2D(0.0, 0.0, 0.0))
    assert w.in_collision(Pose2D(-0.03, 0.0, 0.0))
    # rotated box corner poking at the chassis side (y = 0.31)
    half_diag = 0.1 * math.sqrt(2)
    w2 = World(OccupancyGrid.empty(10, 10, 0.05, origin=Pose2D(-5, -5)),
               [Box(-0.4, 0.31 + half_diag + 0.01, math.pi / 4, 0.2, 0.2)])
    assert not w2.in_collision(Pose2D())
    assert w2.in_collision(Pose2D(0.0, 0.02, 0.0))


def test_circle_between_the_fork_tines_is_free():
    """The full footprint counts, not its bounding box: the gap between the tines is free."""
    g = OccupancyGrid.empty(10, 10, 0.05, origin=Pose2D(-5, -5))
    assert not World(g, [Circle(0.5, 0.0, 0.12)]).in_collision(Pose2D())
    assert World(g, [Circle(0.5, 0.0, 0.16)]).in_collision(Pose2D())
    assert World(g, [Circle(0.5, 0.0, 0.12)]).in_collision(Pose2D(0.0, 0.06, 0.0))
    c = Circle(0.5, 0.0, 0.12)
    assert World(g, [c]).colliding_obstacles(Pose2D(0.0, 0.06, 0.0)) == [c]


@pytest.mark.parametrize("origin", [Pose2D(-2.0, -4.0, 0.0), Pose2D(-1.0, -5.0, 0.3)])
def test_wall_cells_collide_consistently_with_dense_footprint_samples(origin):
    """Any pose where a footprint point lies in a wall cell must collide; poses with clearance must not."""
    g = room(origin=origin)
    w = World(g)
    rng = np.random.default_rng(7)
    pts = sample_footprint_points(DEFAULT_PARAMS, 0.02)
    hits = frees = 0
    for _ in range(300):
        local = Pose2D(rng.uniform(0.0, 10.0), rng.uniform(0.0, 8.0), rng.uniform(-math.pi, math.pi))
        pose = origin.compose(local)
        wp = pose.transform_points(pts)
        col, row = g.world_to_cell(wp[:, 0], wp[:, 1])
        inside = g.in_bounds(col, row)
        sampled_hit = bool(np.any(g.data[row[inside], col[inside]] >= 65))
        got = w.in_collision(pose)
        if sampled_hit:
            assert got, pose
            hits += 1
        # a pose whose footprint keeps a full cell away from every wall must be free
        margin_ok = (0.95 + 0.3 < local.x < 10 - 0.95 - 0.3) and (0.95 + 0.3 < local.y < 8 - 0.95 - 0.3)
        if margin_ok:
            assert not got, pose
            frees += 1
    assert hits > 20 and frees > 20


def test_collision_fast_path_agrees_with_exact_tests():
    w = World(room(), [Box(3.0, 0.0, 0.4, 1.0, 0.5), Circle(5.0, 1.0, 0.3)])
    rng = np.random.default_rng(1)
    for _ in range(300):
        p = Pose2D(rng.uniform(-2, 8), rng.uniform(-4, 4), rng.uniform(-3, 3))
        exact = bool(w.colliding_obstacles(p)) or len(w.colliding_cells(p)) > 0
        assert w.in_collision(p) == exact


def test_bad_obstacles_refused():
    with pytest.raises(ValueError, match="positive"):
        Box(0, 0, 0, -1.0, 1.0)
    with pytest.raises(ValueError, match="radius"):
        Circle(0, 0, 0.0)
    with pytest.raises(ValueError, match="Box or Circle"):
        World(room(), [(1.0, 2.0)])
    with pytest.raises(ValueError, match="raster_factor"):
        World(room(), raster_factor=0)


# --- simulator --------------------------------------------------------------------------------
def test_simulator_drives_with_true_wheel_state_and_keeps_truth_apart():
    sim = ForkliftSimulator(World(room()), seed=3, slip=IDEAL, depth=False)
    clock = SteppedClock(0.005)
    sim.attach(clock)
    dt = sim.make_direct_drivetrain(clock=clock)
    dt.command(0.5, 0.0)
    clock.sleep(4.0)
    dt.command(0.0, 0.0)
    clock.sleep(1.5)
    truth = sim.ground_truth()
    # the traction ramps up and down, so less than 0.5 m/s * 4 s; the steering held straight
    assert 1.6 < truth.x < 2.2 and abs(truth.y) < 1e-9 and truth.yaw == 0.0
    assert truth.x == pytest.approx(sim.body.distance_m)
    fb = dt.feedback()
    assert fb.stamp == pytest.approx(5.5) and fb.wheel_speed_mps == 0.0
    scan = sim.latest_scan("laser")
    assert scan is not None and scan.stamp == pytest.approx(5.48, abs=0.041)
    assert sim.latest_scan("depth") is None
    with pytest.raises(ValueError, match="depth"):
        sim.scan_source("depth")
    assert not sim.in_collision and not sim.ever_collided


def test_simulator_laser_rate_and_listeners():
    sim = ForkliftSimulator(World(room()), seed=3)
    clock = SteppedClock(0.005)
    sim.attach(clock)
    got = {"laser": [], "depth": []}
    sim.add_scan_listener("laser", got["laser"].append)
    sim.add_scan_listener("depth", got["depth"].append)
    clock.sleep(2.0)
    assert len(got["laser"]) in (50, 51)  # 25 Hz
    assert len(got["depth"]) in (60, 61)  # 30 Hz
    assert sim.scan_source("laser")() is got["laser"][-1]


def test_simulator_detects_driving_into_a_wall():
    sim = ForkliftSimulator(World(room()), seed=0, start_pose=Pose2D(6.0, 0.0, 0.0), laser=False, depth=False)
    clock = SteppedClock(0.01)
    sim.attach(clock)
    dt = sim.make_direct_drivetrain(clock=clock)
    dt.command(0.5, 0.0)
    t = 0.0
    while not sim.in_collision and t < 10.0:
        clock.sleep(0.01)
        t += 0.01
    assert sim.in_collision
    # the tines' tips (x = 0.70) reached the wall face at x = 7.8 (within a step of 5 mm travel)
    assert 0.0 <= sim.ground_truth().x + 0.70 - 7.8 < 0.006


def test_steering_zero_error_curves_the_true_path_but_not_the_feedback():
    sim = ForkliftSimulator(World(room()), slip=IDEAL, laser=False, depth=False)
    clock = SteppedClock(0.005)
    sim.attach(clock)
    dt = sim.make_direct_drivetrain(clock=clock, steering_zero_error_rad=math.radians(2.0))
    clock.sleep(0.2)
    assert dt.feedback().steering_angle_rad == pytest.approx(0.0, abs=1e-4)
    assert sim.steering.angle_rad_true == pytest.approx(math.radians(2.0), abs=1e-4)
    dt.command(0.5, 0.0)
    clock.sleep(3.0)
    assert sim.ground_truth().yaw < -0.03  # wheel to the left turns base_link clockwise


def test_run_realtime_thread_follows_the_clock():
    sim = ForkliftSimulator(World(room()), laser=True, depth=False)
    clock = RealTimeClock(speed=5.0)
    sim.run_realtime(clock)
    try:
        dt = sim.make_direct_drivetrain(clock=clock)
        dt.command(0.5, 0.0)
        clock.sleep(1.0)  # 0.2 s of wall time
        with pytest.raises(RuntimeError):
            sim.run_realtime(clock)
    finally:
        sim.stop()
    assert sim.now() == pytest.approx(clock.now(), abs=0.3)
    assert sim.now() > 0.8 and sim.ground_truth().x > 0.1
    assert sim.latest_scan("laser") is not None


def test_fast_footprint_collision_agrees_with_the_cell_list() -> None:
    """``in_collision`` (compiled, first hit) says yes exactly when ``colliding_cells`` lists a cell."""
    rng = np.random.default_rng(5)
    g = room(origin=Pose2D(-2.0, -4.0, 0.3))
    data = g.data.copy()
    data[rng.random(data.shape) < 0.0005] = OCCUPIED  # scattered wall cells as well as the walls
    w = World(OccupancyGrid(data, g.resolution, g.origin))
    hits = 0
    for _ in range(3000):
        pose = Pose2D(*g.origin.transform_points(np.array([[rng.uniform(0, 10), rng.uniform(0, 8)]]))[0],
                      rng.uniform(-math.pi, math.pi))
        touching = len(w.colliding_cells(pose)) > 0
        hits += touching
        assert w.in_collision(pose) == touching
    assert 100 < hits < 2900, hits  # both answers were exercised
