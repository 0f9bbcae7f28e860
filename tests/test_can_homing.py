"""Steering homing (thesis fig. 5.10) over the real CANopen stack against the simulated drives.

The found zero is compared with the simulator's ground truth: the encoder reading at the true
straight-ahead angle, and the wheel's true angle after homing turned it to the found zero.
"""

from __future__ import annotations

import json
import math
import uuid

import pytest

from robot.can.bus import CanBusConfig
from robot.can.cli import main as can_main
from robot.can.homing import HomingConfig, home_steering
from robot.can.master import DriveMaster, MasterConfig
from robot.params import DEFAULT_PARAMS as P
from robot.runtime.clock import SteppedClock
from robot.sim.canopen_drives import start_simulated_drives

pytestmark = pytest.mark.integration

TRUE_INC_PER_DEG = P.steering_increments_per_180deg / 180.0


def _home(start_deg: float, seed: int = 0, break_switch: int | None = None):
    channel = f"h-{uuid.uuid4().hex[:10]}"
    clock = SteppedClock(0.005)
    sim = start_simulated_drives(channel, clock, start_angle_rad=math.radians(start_deg), seed=seed)
    if break_switch is not None:
        sim.steering.switches_working[break_switch] = False
    master = DriveMaster(MasterConfig(bus=CanBusConfig(channel=channel)), clock)
    try:
        master.start()
        result = home_steering(master)
        truth = sim.steering.offset_increments_true
        final_deg = math.degrees(sim.steering.angle_rad_true)
        return result, truth, final_deg, master.steering.homed
    finally:
        master.close()
        sim.stop()


@pytest.mark.parametrize("start_deg, seed", [(0.0, 1), (45.0, 2), (-80.0, 3), (99.0, 4)])
def test_homing_from_inside_the_switches(start_deg, seed):
    r, truth, final_deg, homed = _home(start_deg, seed)
    assert r.ok, r.error
    assert homed
    assert not r.out_of_bounds
    zero_error_deg = (r.offset_increments - truth) / TRUE_INC_PER_DEG
    assert abs(zero_error_deg) < 0.1
    assert abs(final_deg) < 0.1  # the wheel really points straight ahead
    assert r.increments_per_degree == pytest.approx(TRUE_INC_PER_DEG, rel=0.002)
    assert r.plus_switch_increments - truth == pytest.approx(97.2 * TRUE_INC_PER_DEG, abs=60)
    assert 5.0 < r.duration_s < 60.0


@pytest.mark.parametrize("start_deg, seed", [(102.5, 5), (-103.0, 6)])
def test_homing_from_out_of_bounds(start_deg, seed):
    r, truth, final_deg, _ = _home(start_deg, seed)
    assert r.ok, r.error
    assert abs((r.offset_increments - truth) / TRUE_INC_PER_DEG) < 0.1
    assert abs(final_deg) < 0.1
    if start_deg > 0:
        # Beyond the + switch plate: the coarse search meets the stop and must turn back.
        assert r.out_of_bounds
        assert r.out_of_bounds_reason in ("stall", "current", "travel")
        assert any("turning back" in p for p in r.phases)


def test_homing_reports_a_missing_switch():
    r, _, _, homed = _home(10.0, 7, break_switch=1)
    assert not r.ok
    assert "- end switch not found" in r.error
    assert not homed


def test_homing_config_is_validated():
    with pytest.raises(ValueError, match="fine speed"):
        HomingConfig(coarse_deg_s=5.0, fine_deg_s=10.0)
    with pytest.raises(ValueError, match="poll_s"):
        HomingConfig(poll_s=0.0)


def test_cli_home_json(capsys):
    assert can_main(["home", "--start-deg", "-60", "--seed", "2", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["ok"] is True
    for key in ("offset_increments", "increments_per_degree", "zero_error_deg", "duration_s"):
        assert key in out
    assert abs(out["zero_error_deg"]) < 0.1
    assert out["duration_s"] > 0


def test_cli_rejects_impossible_start(capsys):
    assert can_main(["home", "--start-deg", "130", "--json"]) == 2
    assert "mechanical stops" in capsys.readouterr().out


def test_homing_over_the_bus_is_deterministic():
    """Stepped clock + frames taken off the bus before every step: same seed, same run."""
    a = _home(33.0, seed=4)[0]
    b = _home(33.0, seed=4)[0]
    assert a.ok and b.ok
    assert (a.plus_switch_increments, a.minus_switch_increments, a.duration_s) == (
        b.plus_switch_increments, b.minus_switch_increments, b.duration_s)
