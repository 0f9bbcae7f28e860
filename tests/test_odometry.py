"""Wheel odometry: exact arcs from drive feedback, covariance growth, and agreement with the simulator."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robot.geometry import Pose2D, integrate_arc, wrap_angle, yaw_from_quaternion
from robot.messages import DriveFeedback
from robot.odometry import WheelOdometry, orientation_quaternion
from robot.params import DEFAULT_PARAMS
from robot.runtime.clock import SteppedClock
from robot.sim.physics import IDEAL
from robot.sim.simulator import ForkliftSimulator
from robot.sim.world import World, make_hall_grid
from robot.testdrive import OdometryDriver

L = DEFAULT_PARAMS.wheelbase_m


def feed(odo, speed, phi, t0, t1, n):
    out = None
    for t in np.linspace(t0, t1, n + 1):
        out = odo.update(DriveFeedback(float(t), phi, speed))
    return out


@given(st.floats(-1.0, 1.0), st.floats(-math.pi / 2, math.pi / 2), st.integers(1, 50))
@settings(max_examples=60, deadline=None)
def test_constant_wheel_state_integrates_exactly_at_any_rate(speed, phi, n):
    odo = WheelOdometry(DEFAULT_PARAMS)
    msg = feed(odo, speed, phi, 0.0, 2.0, n)
    v, w = speed * math.cos(phi), -speed * math.sin(phi) / L
    ref = integrate_arc(Pose2D(), v, w, 2.0)
    assert msg.pose.x == pytest.approx(ref.x, abs=1e-9)
    assert msg.pose.y == pytest.approx(ref.y, abs=1e-9)
    assert abs(wrap_angle(msg.pose.yaw - ref.yaw)) < 1e-9
    assert (msg.v, msg.w) == pytest.approx((v, w))
    assert odo.distance_m == pytest.approx(abs(v) * 2.0)


def test_pivot_turns_in_place():
    odo = WheelOdometry(DEFAULT_PARAMS, start_pose=Pose2D(1.0, 2.0, 0.0))
    msg = feed(odo, 0.35, math.pi / 2, 0.0, 1.0, 10)
    assert msg.pose.x == pytest.approx(1.0, abs=1e-12) and msg.pose.y == pytest.approx(2.0, abs=1e-12)
    assert msg.pose.yaw == pytest.approx(-0.35 / L)
    assert msg.frame_id == "odom" and msg.child_frame_id == "base_link"


def test_covariance_grows_with_distance_and_rotation_only():
    odo = WheelOdometry(DEFAULT_PARAMS)
    still = feed(odo, 0.0, 0.0, 0.0, 5.0, 10)
    assert np.all(still.covariance == 0.0)
    a = feed(odo, 0.5, 0.0, 5.0, 7.0, 20).covariance
    b = feed(odo, 0.5, 0.0, 7.0, 9.0, 20).covariance
    for c in (a, b):
        assert np.allclose(c, c.T) and np.all(np.linalg.eigvalsh(c) >= -1e-15)
    assert b[0, 0] > a[0, 0] > 0 and b[1, 1] > a[1, 1] > 0 and b[2, 2] > a[2, 2] > 0
    assert b[1, 1] / a[1, 1] > 2.0  # lateral uncertainty grows faster than linearly (heading error)
    yaw_before = b[2, 2]
    c = feed(odo, 0.35, math.pi / 2, 9.0, 10.0, 10).covariance
    assert c[2, 2] > yaw_before


def test_quaternion_and_messages():
    odo = WheelOdometry(DEFAULT_PARAMS)
    msg = feed(odo, 0.5, 0.4, 0.0, 1.0, 5)
    q = orientation_quaternion(msg)
    assert yaw_from_quaternion(q) == pytest.approx(msg.pose.yaw)
    assert math.isclose(sum(x * x for x in q), 1.0)
    assert msg.stamp == 1.0


def test_bad_feedback_refused():
    odo = WheelOdometry(DEFAULT_PARAMS)
    odo.update(DriveFeedback(1.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="backwards"):
        odo.update(DriveFeedback(0.5, 0.0, 0.0))
    with pytest.raises(ValueError, match="finite"):
        odo.update(DriveFeedback(2.0, math.nan, 0.0))


def test_gap_does_not_extrapolate_the_old_state():
    odo = WheelOdometry(DEFAULT_PARAMS, max_gap_s=0.5)
    odo.update(DriveFeedback(0.0, 0.0, 1.0))
    msg = odo.update(DriveFeedback(2.0, 0.0, 0.0))  # a 2 s gap, now standing
    assert msg.pose.x == 0.0


def sim_run(wheel_radius=None, zero_error_deg=0.0):
    sim = ForkliftSimulator(World(make_hall_grid()), slip=IDEAL, laser=False, depth=False)
    clock = SteppedClock(0.005)
    sim.attach(clock)
    configured = DEFAULT_PARAMS if wheel_radius is None else DEFAULT_PARAMS.with_(wheel_radius_m=wheel_radius)
    dt = sim.make_direct_drivetrain(params=configured, clock=clock,
                                    steering_zero_error_rad=math.radians(zero_error_deg))
    drv = OdometryDriver(dt, clock, configured)
    return sim, drv


def test_odometry_follows_the_simulated_robot_through_arcs_and_pivots():
    """Drive feedback (noisy whole rpm, encoder increments) integrated: within 1 cm of the truth."""
    sim, drv = sim_run()
    errs = []
    drv.on_tick = lambda m: errs.append(m.pose.distance_to(sim.ground_truth()))
    drv.drive_line((0.0, 0.0), (2.0, 0.3))  # steers onto the line (arcs), then straight
    drv.pivot_to(math.pi / 2)
    drv.drive_straight(1.5)
    truth = sim.ground_truth()
    assert truth.distance_to(Pose2D(2.0, 1.8)) < 0.05  # it really went there
    assert max(errs) < 0.01
    assert abs(wrap_angle(drv.pose.yaw - truth.yaw)) < 0.005


def test_wrong_wheel_radius_shows_in_the_odometry():
    sim, drv = sim_run(wheel_radius=0.060)
    drv.drive_straight(3.0)
    true_d = sim.ground_truth().x
    assert drv.pose.x == pytest.approx(3.0, abs=0.01)
    assert true_d / drv.pose.x == pytest.approx(0.0625 / 0.060, rel=0.003)
