"""The CANopen backend around the forklift simulator's own drive models, stepped and in real time."""

from __future__ import annotations

import math
import time
import uuid

import pytest

from robot.sim.canopen_drives import attach_can_drivetrain, start_simulated_can_drivetrain
from robot.sim.clock import RealTimeClock, SteppedClock
from robot.sim.simulator import ForkliftSimulator
from robot.sim.world import World, make_hall_grid


def test_can_backend_drives_the_simulated_forklift():
    sim = ForkliftSimulator(World(make_hall_grid()), seed=4, steering_start_angle_rad=math.radians(-30.0),
                            laser=False, depth=False, check_collisions=False)
    clock = SteppedClock(0.005)
    sim.attach(clock)  # the simulator steps the drive models and the body
    dt, drives = attach_can_drivetrain(sim, clock, channel=f"b-{uuid.uuid4().hex[:10]}")
    try:
        assert dt.homing.ok
        assert abs(math.degrees(sim.steering.angle_rad_true)) < 0.1
        p0 = sim.ground_truth()
        for _ in range(200):  # 2 s straight at 0.4 m/s (with the ramp)
            dt.command(0.4, 0.0)
            fb = dt.feedback()
            clock.sleep(0.01)
        p1 = sim.ground_truth()
        assert fb.ok
        assert fb.wheel_speed_mps == pytest.approx(0.4, abs=0.005)
        travelled = math.hypot(p1.x - p0.x, p1.y - p0.y)
        assert 0.55 < travelled < 0.8  # 2 s at 0.4 m/s minus the 0.4 s ramp
        assert abs(p1.yaw - p0.yaw) < math.radians(1.0)  # homed: straight means straight
    finally:
        dt.close()
        drives.stop()


def test_real_time_with_background_heartbeat():
    """Real (2x) time: the heartbeat thread keeps idle drives enabled; set points take effect."""
    clock = RealTimeClock(speed=2.0)
    dt, sim = start_simulated_can_drivetrain(f"r-{uuid.uuid4().hex[:10]}", clock, seed=9, home=False)
    try:
        m = dt.master
        assert m.background
        # Homing takes ~15 s simulated; here the true zero stands in for it (homing has its own tests).
        m.steering.set_homing_result(sim.steering.offset_increments_true,
                                     m.params.steering_increments_per_rad)
        time.sleep(0.25)  # 0.5 s simulated without any call from the host: only the heartbeat thread
        fb = dt.feedback()
        assert fb.ok, fb.faults
        t_end = clock.now() + 1.5
        while clock.now() < t_end:
            dt.command(0.3, math.radians(10.0))
            fb = dt.feedback()
            clock.sleep(0.05)
        assert fb.ok, fb.faults
        assert sim.traction.wheel_speed_mps_true == pytest.approx(0.3, abs=1e-3)
        assert math.degrees(sim.steering.angle_rad_true) == pytest.approx(10.0, abs=0.1)
    finally:
        dt.close()
        sim.stop()
