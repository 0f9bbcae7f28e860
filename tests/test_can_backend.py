"""The CANopen backend around the forklift simulator's own drive models, stepped and in real time."""

from __future__ import annotations

import math
import time
import uuid

import pytest

from robot.runtime.clock import RealTimeClock, SteppedClock
from robot.sim.canopen_drives import attach_can_drivetrain, start_simulated_can_drivetrain
from robot.sim.simulator import ForkliftSimulator
from robot.sim.world import World, make_hall_grid

pytestmark = pytest.mark.integration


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


def test_can_start_up_passes_on_a_host_slower_than_the_simulated_clock(tmp_path, monkeypatch):
    """The served simulation's CANopen start-up waits on the simulated clock: the drives answering
    the first SYNC 0.4 s late in wall time (beyond the real bus' 0.25 s) and a 0.5 s host stall in
    the middle of homing (5 s of robot time at 10x) change nothing: no fallback to the direct
    backend, and the homing is the very one an undisturbed start finds."""
    from robot.can.drivetrain import CanDriveTrain
    from robot.can.master import DriveMaster
    from robot.mapfile import load_map
    from robot.runtime.config import RuntimeConfig
    from robot.runtime.simbuild import build_simulation
    from robot.sim.canopen_drives import SimulatedDrives
    from tests.test_stack import make_room

    room = make_room(tmp_path)
    cfg = RuntimeConfig(str(room), sim=True, backend="auto", sim_speed=10.0, seed=2)

    def start(disturbed: bool):
        if disturbed:
            dispatch, exchange = SimulatedDrives._dispatch, DriveMaster.exchange
            late, calls = [True], [0]

            def late_dispatch(self, msg):
                if msg.arbitration_id == 0x80 and late[0]:  # the first SYNC: the start-up check
                    late[0] = False
                    time.sleep(0.4)
                dispatch(self, msg)

            def stalling_exchange(self):
                calls[0] += 1
                if calls[0] == 60:  # homing's coarse search, the wheel turning
                    time.sleep(0.5)
                exchange(self)

            monkeypatch.setattr(SimulatedDrives, "_dispatch", late_dispatch)
            monkeypatch.setattr(DriveMaster, "exchange", stalling_exchange)
        h = build_simulation(cfg, load_map(str(room)))
        monkeypatch.undo()
        try:
            assert h.warnings == []
            assert isinstance(h.drivetrain, CanDriveTrain)
            homing = h.drivetrain.homing
            assert homing.ok and not homing.out_of_bounds, homing
            return homing, h.clock.now(), h.simulator.steering.angle_rad_true
        finally:
            h.drivetrain.close()
            h.close()

    disturbed, undisturbed = start(True), start(False)
    assert disturbed == undisturbed
