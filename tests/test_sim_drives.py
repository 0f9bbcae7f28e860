"""The simulated drive dynamics: loops, limits, quantisation, switches and mechanical stops."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robot.params import DEFAULT_PARAMS
from robot.sim.drives import LiftDriveModel, SteeringDriveModel, TractionDriveModel

P = DEFAULT_PARAMS
INC_PER_DEG = P.steering_increments_per_180deg / 180.0


def run(model, seconds: float, dt: float = 0.005) -> None:
    for _ in range(round(seconds / dt)):
        model.step(dt)


def test_traction_follows_set_point_with_lag_and_ramp():
    d = TractionDriveModel(P, np.random.default_rng(1))
    d.enabled = True
    rpm = P.wheel_speed_to_motor_rpm(0.5)
    d.set_velocity_rpm(rpm)
    run(d, 0.1)
    # The ramp (1 m/s^2) cannot reach 0.5 m/s within 0.1 s.
    assert 0.05 < d.wheel_speed_mps_true < 0.15
    run(d, 1.5)
    assert d.wheel_speed_mps_true == pytest.approx(0.5, abs=1e-3)
    # Measured speed is whole rpm with noise, close to the truth.
    assert d.measured_rpm == round(d.measured_rpm)
    assert abs(d.measured_rpm - d.motor_rpm_true) < 10
    assert 0 < d.current_a <= P.max_motor_current_a


def test_traction_measured_rpm_is_noisy_but_unbiased():
    d = TractionDriveModel(P, np.random.default_rng(2))
    d.enabled = True
    d.set_velocity_rpm(3000.0)
    run(d, 2.0)
    samples = []
    for _ in range(400):
        d.step(0.005)
        samples.append(d.measured_rpm)
    samples = np.array(samples)
    assert samples.std() > 0.5
    assert abs(samples.mean() - 3000.0) < 0.5


def test_traction_current_never_exceeds_limit():
    d = TractionDriveModel(P, np.random.default_rng(3))
    d.enabled = True
    d.set_velocity_rpm(P.wheel_speed_to_motor_rpm(1.0))
    peak = 0.0
    for _ in range(400):
        d.step(0.005)
        peak = max(peak, d.current_a)
    assert 1.0 < peak <= P.max_motor_current_a


def test_traction_disabled_ignores_set_point_and_brakes():
    d = TractionDriveModel(P, np.random.default_rng(4))
    d.set_velocity_rpm(2000.0)
    run(d, 0.5)
    assert d.motor_rpm_true == 0.0
    d.enabled = True
    run(d, 1.0)
    assert d.motor_rpm_true == pytest.approx(2000.0, abs=1.0)
    d.enabled = False
    run(d, 1.0)
    assert d.motor_rpm_true == 0.0


def test_traction_quick_stop_latches_until_reenabled():
    d = TractionDriveModel(P, np.random.default_rng(5))
    d.enabled = True
    d.set_velocity_rpm(P.wheel_speed_to_motor_rpm(1.0))
    run(d, 2.0)
    d.quick_stop()
    run(d, 0.3)  # 4 m/s^2 ramp: 1 m/s gone in 0.25 s
    assert d.wheel_speed_mps_true == 0.0
    run(d, 1.0)
    assert d.wheel_speed_mps_true == 0.0  # still stopped, set point ignored
    d.enabled = True
    run(d, 2.0)
    assert d.wheel_speed_mps_true == pytest.approx(1.0, abs=1e-3)


def test_bad_input_is_refused():
    d = TractionDriveModel(P)
    with pytest.raises(ValueError, match="set point"):
        d.set_velocity_rpm(float("nan"))
    with pytest.raises(ValueError, match="dt"):
        d.step(-0.1)
    with pytest.raises(ValueError, match="mechanical stop"):
        SteeringDriveModel(P, start_angle_rad=math.radians(120))
    s = SteeringDriveModel(P)
    with pytest.raises(ValueError, match="mode"):
        s.mode = "torque"
    with pytest.raises(ValueError, match="stroke"):
        LiftDriveModel(P, start_height_m=0.5)


def test_steering_encoder_counts_from_power_up_angle():
    start = math.radians(30.0)
    s = SteeringDriveModel(P, np.random.default_rng(6), start_angle_rad=start)
    assert s.position_increments == 0
    assert s.offset_increments_true == round(-30.0 * INC_PER_DEG)
    s.enabled = True
    s.set_target_increments(s.offset_increments_true)  # drive to the true zero
    run(s, 1.0)
    assert s.angle_rad_true == pytest.approx(0.0, abs=1e-4)
    assert s.position_increments == s.offset_increments_true


def test_steering_position_mode_respects_rate_limit():
    s = SteeringDriveModel(P, np.random.default_rng(7))
    s.enabled = True
    s.set_target_increments(round(90 * INC_PER_DEG))
    run(s, 0.5)
    assert math.degrees(s.angle_rad_true) == pytest.approx(30.0, abs=0.5)  # 60 deg/s
    run(s, 1.2)
    assert math.degrees(s.angle_rad_true) == pytest.approx(90.0, abs=0.01)


def test_steering_disabled_or_quick_stopped_holds():
    s = SteeringDriveModel(P, np.random.default_rng(8))
    s.set_target_increments(5000)
    run(s, 0.5)
    assert s.position_increments == 0
    s.enabled = True
    run(s, 0.1)
    moved = s.position_increments
    assert moved > 0
    s.quick_stop()
    run(s, 0.5)
    assert s.position_increments == moved


def test_steering_velocity_mode_and_end_switches():
    s = SteeringDriveModel(P, np.random.default_rng(9))
    s.enabled = True
    s.mode = "velocity"
    rpm_per_deg_s = 60.0 * INC_PER_DEG / P.steering_increments_per_motor_rev
    s.set_velocity_rpm(20.0 * rpm_per_deg_s)  # 20 deg/s
    run(s, 1.0)
    assert math.degrees(s.rate_rad_s_true) == pytest.approx(20.0, rel=1e-3)
    assert s.digital_inputs == 0
    seen_at = None
    for _ in range(6000):
        s.step(0.001)
        if s.digital_inputs & 1:
            seen_at = math.degrees(s.angle_rad_true)
            break
    assert seen_at is not None
    assert abs(seen_at - 97.2) < 75 / INC_PER_DEG + 0.2
    assert not s.digital_inputs & 2
    # Back the other way to the negative switch.
    s.set_velocity_rpm(-40.0 * rpm_per_deg_s)
    for _ in range(8000):
        s.step(0.001)
        if s.digital_inputs & 2:
            break
    assert s.digital_inputs == 2
    assert math.degrees(s.angle_rad_true) == pytest.approx(-97.2, abs=0.6)


def test_switch_jitter_is_smaller_when_crawling():
    def detections(deg_s: float, n: int) -> np.ndarray:
        rpm = deg_s * 60.0 * INC_PER_DEG / P.steering_increments_per_motor_rev
        out = []
        for seed in range(n):
            s = SteeringDriveModel(P, np.random.default_rng(seed), start_angle_rad=math.radians(96.0))
            s.enabled = True
            s.mode = "velocity"
            s.set_velocity_rpm(rpm)
            for _ in range(20000):
                s.step(0.0005)
                if s.digital_inputs & 1:
                    break
            out.append(s.position_increments - round(1.2 * INC_PER_DEG))
        return np.array(out, dtype=float)

    slow = detections(1.0, 15)
    fast = detections(50.0, 15)
    assert np.ptp(slow) <= 2 * 10 + 4
    assert np.ptp(fast) > np.ptp(slow)
    assert np.ptp(fast) <= 160


def test_steering_mechanical_stop_raises_current_and_freezes_encoder():
    s = SteeringDriveModel(P, np.random.default_rng(10), start_angle_rad=math.radians(100.0))
    s.enabled = True
    s.mode = "velocity"
    s.set_velocity_rpm(100.0)
    run(s, 1.0)
    assert math.degrees(s.angle_rad_true) == pytest.approx(105.0)
    inc = s.position_increments
    run(s, 0.2)
    assert s.position_increments == inc
    assert s.current_a == P.max_motor_current_a
    assert s.digital_inputs == 0  # beyond the plate: out of bounds, the switch is dark
    s.set_velocity_rpm(-100.0)
    run(s, 0.2)
    assert s.current_a < P.max_motor_current_a
    assert s.position_increments < inc


def test_encoder_rezero_on_restart():
    s = SteeringDriveModel(P, np.random.default_rng(13), start_angle_rad=math.radians(10.0))
    s.enabled = True
    s.set_target_increments(round(20 * INC_PER_DEG))
    run(s, 1.0)
    s.rezero_encoder()
    assert s.position_increments == 0
    assert s.offset_increments_true == round(-30.0 * INC_PER_DEG)


def test_lift_moves_within_stroke_at_its_speed():
    lift = LiftDriveModel(P, np.random.default_rng(11))
    lift.enabled = True
    lift.set_target_increments(round(0.2 * P.lift_increments_per_m))
    run(lift, 1.0)
    assert lift.height_m_true == pytest.approx(P.lift_speed_mps * 1.0, abs=1e-6)
    run(lift, 5.0)
    assert lift.height_m_true == pytest.approx(0.2)
    assert lift.position_increments == round(0.2 * P.lift_increments_per_m)
    lift.set_target_increments(round(1.0 * P.lift_increments_per_m))  # beyond the stroke
    run(lift, 10.0)
    assert lift.height_m_true == pytest.approx(P.lift_stroke_m[1])


def test_same_seed_same_run():
    def trace(seed):
        d = TractionDriveModel(P, np.random.default_rng(seed))
        d.enabled = True
        d.set_velocity_rpm(1500.0)
        vals = []
        for _ in range(100):
            d.step(0.01)
            vals.append(d.measured_rpm)
        return vals

    assert trace(42) == trace(42)
    assert trace(42) != trace(43)


def test_direct_drive_train_converts_like_the_host():
    from robot.runtime.clock import SteppedClock
    from robot.sim.direct import DirectDriveTrain

    start = math.radians(-20.0)
    rng = np.random.default_rng(12)
    t, s, lift = TractionDriveModel(P, rng), SteeringDriveModel(P, rng, start), LiftDriveModel(P, rng)
    clock = SteppedClock(0.005)
    clock.add_listener(lambda _t, dt: [m.step(dt) for m in (t, s, lift)])
    dt_ = DirectDriveTrain(t, s, lift, P, steering_offset_increments=s.offset_increments_true, clock=clock)
    fb = dt_.feedback()
    assert fb.ok and fb.homed
    assert fb.steering_angle_rad == pytest.approx(start, abs=1e-4)
    dt_.command(0.4, math.radians(30.0))
    dt_.command_lift(0.1)
    clock.sleep(3.0)
    fb = dt_.feedback()
    assert fb.stamp == pytest.approx(3.0)
    assert s.angle_rad_true == pytest.approx(math.radians(30.0), abs=1e-4)
    assert fb.steering_angle_rad == pytest.approx(math.radians(30.0), abs=1e-4)
    assert t.wheel_speed_mps_true == pytest.approx(0.4, abs=1e-3)
    assert fb.wheel_speed_mps == pytest.approx(0.4, abs=0.003)
    assert fb.lift_height_m == pytest.approx(0.1, abs=1e-5)
    with pytest.raises(ValueError, match="working range"):
        dt_.command(0.1, math.radians(95.0))
    with pytest.raises(ValueError, match="stroke"):
        dt_.command_lift(0.4)
    dt_.quick_stop()
    dt_.command(0.5, 0.0)  # ignored until reset
    clock.sleep(0.3)
    assert t.wheel_speed_mps_true == 0.0
    assert not dt_.feedback().ok
    dt_.reset()
    dt_.command(0.2, 0.0)
    clock.sleep(2.0)
    assert dt_.feedback().ok
    assert t.wheel_speed_mps_true == pytest.approx(0.2, abs=1e-3)
