"""Property tests of the move controller (robot.kinematics) against the rigid-body derivation.

Base_link is the midpoint of the front axle; the rear wheel sits at (-l, 0). A rigid body moving
with (v, w) at base_link has, at a point p, the velocity (v - w*p_y, w*p_x). These tests check the
conversions against that, not against the code's own formulas.
"""

import math

import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from robot.kinematics import (
    KinematicLimitError,
    WheelCommand,
    curvature_to_steering,
    limit_wheel_command,
    steering_to_curvature,
    twist_to_limited_wheel,
    twist_to_wheel,
    wheel_to_twist,
)
from robot.params import DEFAULT_PARAMS

P = DEFAULT_PARAMS
L = P.wheelbase_m
HALF_PI = math.pi / 2

vs = st.floats(-3.0, 3.0, allow_nan=False)
ws = st.floats(-5.0, 5.0, allow_nan=False)
phis = st.floats(-HALF_PI, HALF_PI, allow_nan=False)
speeds = st.floats(-3.0, 3.0, allow_nan=False)
prev = st.floats(-HALF_PI, HALF_PI, allow_nan=False)


def rear_wheel_velocity(v: float, w: float) -> tuple[float, float]:
    """Rigid-body velocity of the rear wheel contact (-l, 0) for base_link twist (v, w)."""
    px, py = -L, 0.0
    return (v - w * py, w * px)


@given(vs, ws, prev)
def test_twist_wheel_round_trip(v, w, p):
    cmd = twist_to_wheel(v, w, P, previous_steering_rad=p)
    v2, w2 = wheel_to_twist(cmd.speed_mps, cmd.steering_rad, P)
    assert math.isclose(v2, v, abs_tol=1e-9)
    assert math.isclose(w2, w, abs_tol=1e-9)


@given(speeds, phis)
def test_wheel_twist_round_trip(s, phi):
    """Wheel -> twist -> wheel gives the same wheel state (up to the equivalent pivot sign)."""
    assume(abs(s) > 1e-6)
    v, w = wheel_to_twist(s, phi, P)
    cmd = twist_to_wheel(v, w, P, previous_steering_rad=phi)
    # The wheel's velocity vector is what must agree; at exactly +-90 deg the sign of
    # (speed, angle) may be swapped together, which is the same physical state.
    assert math.isclose(cmd.speed_mps * math.cos(cmd.steering_rad), s * math.cos(phi), abs_tol=1e-9)
    assert math.isclose(cmd.speed_mps * math.sin(cmd.steering_rad), s * math.sin(phi), abs_tol=1e-9)
    if abs(abs(phi) - HALF_PI) > 1e-6:
        assert math.isclose(cmd.steering_rad, phi, abs_tol=1e-7)
        assert math.isclose(cmd.speed_mps, s, abs_tol=1e-9)


@given(vs, ws, prev)
def test_rear_wheel_velocity_is_along_the_wheel(v, w, p):
    """No side slip: the rigid-body velocity of the wheel contact equals speed * heading of the wheel."""
    cmd = twist_to_wheel(v, w, P, previous_steering_rad=p)
    vx, vy = rear_wheel_velocity(v, w)
    hx, hy = math.cos(cmd.steering_rad), math.sin(cmd.steering_rad)
    assert abs(vx * hy - vy * hx) < 1e-9  # parallel
    assert math.isclose(vx * hx + vy * hy, cmd.speed_mps, abs_tol=1e-9)  # with the commanded speed


@given(vs, ws, prev)
def test_steering_within_working_range(v, w, p):
    cmd = twist_to_wheel(v, w, P, previous_steering_rad=p)
    assert abs(cmd.steering_rad) <= HALF_PI + 1e-12


@given(speeds, phis)
def test_icr_lies_on_front_axle_line(s, phi):
    """The wheel's normal line meets the front axle line (x = 0) at the ICR of the body's twist."""
    assume(abs(s) > 1e-6 and abs(math.sin(phi)) > 1e-6)
    v, w = wheel_to_twist(s, phi, P)
    # ICR of the rigid body: the point with zero velocity, (-v_y/w, v_x/w) of base_link's velocity.
    icr_x, icr_y = 0.0 / w, v / w
    assert icr_x == 0.0  # base_link never moves sideways, so the ICR is on x = 0
    # The wheel's normal line through (-l, 0): (-l, 0) + t * (-sin phi, cos phi); it reaches x = 0 at
    t = -L / math.sin(phi)
    normal_y = t * math.cos(phi)
    assert math.isclose(normal_y, icr_y, rel_tol=1e-9, abs_tol=1e-9)
    # and every point's velocity is perpendicular to its radius from the ICR (wheel included)
    vx, vy = rear_wheel_velocity(v, w)
    rx, ry = -L - icr_x, 0.0 - icr_y
    assert abs(vx * rx + vy * ry) < 1e-6 * max(1.0, math.hypot(rx, ry))


@given(st.floats(0.01, 5.0), prev)
def test_pivot_special_case(w_abs, p):
    """v = 0: the wheel stands at +-90 deg and the body turns about base_link."""
    for w in (w_abs, -w_abs):
        cmd = twist_to_wheel(0.0, w, P, previous_steering_rad=p)
        assert math.isclose(abs(cmd.steering_rad), HALF_PI)
        assert math.isclose(abs(cmd.speed_mps), L * abs(w))
        v2, w2 = wheel_to_twist(cmd.speed_mps, cmd.steering_rad, P)
        assert abs(v2) < 1e-12 and math.isclose(w2, w)
        if p != 0.0:  # the pivot sign nearer the previous angle (no 180 deg swing)
            assert math.copysign(1.0, cmd.steering_rad) == math.copysign(1.0, p)


@given(st.floats(0.001, 3.0), prev)
def test_straight_special_case_forward_and_reverse(v_abs, p):
    for v in (v_abs, -v_abs):
        cmd = twist_to_wheel(v, 0.0, P, previous_steering_rad=p)
        assert cmd.steering_rad == 0.0
        assert cmd.speed_mps == v  # reverse flips the speed, not the wheel


@given(st.floats(0.01, 3.0), st.floats(-5.0, 5.0))
def test_reverse_mirrors_forward(v_abs, w):
    """Driving (-v, -w) traces the same arc backwards: same wheel angle, negated speed."""
    fwd = twist_to_wheel(v_abs, w, P)
    rev = twist_to_wheel(-v_abs, -w, P)
    assert math.isclose(rev.steering_rad, fwd.steering_rad, abs_tol=1e-12)
    assert math.isclose(rev.speed_mps, -fwd.speed_mps, abs_tol=1e-12)


def test_standstill_keeps_previous_angle():
    assert twist_to_wheel(0.0, 0.0, P, previous_steering_rad=0.3) == WheelCommand(0.0, 0.3)


@given(st.floats(-50.0, 50.0), st.floats(-50.0, 50.0), st.floats(-3.0, 3.0))
def test_limited_wheel_never_exceeds_limits(v, w, p):
    cmd = twist_to_limited_wheel(v, w, P, previous_steering_rad=p)
    assert abs(cmd.steering_rad) <= P.steering_limit_rad + 1e-12
    assert abs(cmd.speed_mps) <= P.max_speed_mps + 1e-12


@given(st.floats(-50.0, 50.0), st.floats(-50.0, 50.0))
def test_limited_wheel_keeps_curvature(v, w):
    """Scaling the speed down keeps the wheel angle, hence the path's curvature and direction."""
    assume(abs(v) > 1e-3)
    raw = twist_to_wheel(v, w, P)
    lim = twist_to_limited_wheel(v, w, P)
    assert lim.steering_rad == raw.steering_rad
    assert math.copysign(1.0, lim.speed_mps) == math.copysign(1.0, raw.speed_mps)
    v2, w2 = wheel_to_twist(lim.speed_mps, lim.steering_rad, P)
    assert math.isclose(w2 / v2, w / v, rel_tol=1e-9, abs_tol=1e-9)


@given(st.floats(-10.0, 10.0), st.floats(-10.0, 10.0))
def test_limit_clamps_out_of_range_commands(s, phi):
    lim = limit_wheel_command(WheelCommand(s, phi), P)
    assert abs(lim.steering_rad) <= P.steering_limit_rad
    assert abs(lim.speed_mps) <= P.max_speed_mps
    if abs(phi) <= P.steering_limit_rad and abs(s) <= P.max_speed_mps:
        assert lim == WheelCommand(s, phi)


@pytest.mark.parametrize("bad", [(math.nan, 0.0), (0.0, math.inf), (-math.inf, 1.0)])
def test_non_finite_twist_refused(bad):
    with pytest.raises(KinematicLimitError, match="not finite"):
        twist_to_limited_wheel(*bad, P)


def test_non_finite_wheel_command_refused():
    with pytest.raises(ValueError):
        limit_wheel_command(WheelCommand(math.nan, 0.0), P)


@given(st.floats(-20.0, 20.0))
def test_curvature_steering_round_trip(kappa):
    phi = curvature_to_steering(kappa, P)
    assert abs(phi) < HALF_PI
    assert math.isclose(steering_to_curvature(phi, P), kappa, rel_tol=1e-9, abs_tol=1e-9)
    # and it agrees with the twist conversion for forward driving at v = 1
    assert math.isclose(twist_to_wheel(1.0, kappa, P).steering_rad, phi, abs_tol=1e-12)


def test_pivot_curvature_is_infinite():
    assert steering_to_curvature(HALF_PI, P) == -math.inf
    assert steering_to_curvature(-HALF_PI, P) == math.inf
