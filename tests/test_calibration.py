"""``forklift calibrate``: recovering a wrong wheel radius and steering zero from laser and map.

The estimate only sees scans, the map and the odometry; the checks compare it with the
simulator's true values (0.0625 m wheel, the steering zero error the drive train was given).
"""

import json
import math

import numpy as np
import pytest
import yaml

from robot.calibration import MapMatcher, Stop, apply_calibration, estimate, load_calibration
from robot.geometry import Pose2D
from robot.params import DEFAULT_PARAMS
from robot.sim.sensors import SimLaser
from robot.sim.world import World, make_hall_grid
from server.cli import main

TRUE_RADIUS = DEFAULT_PARAMS.wheel_radius_m


def calibrate(capsys, tmp_path, *args):
    out = tmp_path / "cal.yaml"
    assert main(["calibrate", "--out", str(out), "--json", *args]) == 0
    return json.loads(capsys.readouterr().out), out


def test_recovers_the_thesis_wheel_radius_and_a_two_degree_offset(capsys, tmp_path):
    r, out = calibrate(capsys, tmp_path, "--wheel-radius", "0.060", "--steer-offset-deg", "2.0")
    assert r["configured_wheel_radius_m"] == 0.060
    assert r["wheel_radius_m"] == pytest.approx(TRUE_RADIUS, rel=0.005)  # 0.25 mm of 62.5
    assert r["steering_zero_offset_deg"] == pytest.approx(2.0, abs=0.15)
    assert r["steering_offset_increments"] == pytest.approx(
        math.radians(2.0) * DEFAULT_PARAMS.steering_increments_per_rad, abs=30)
    assert r["simulation"]["max_match_error_m"] < 0.02 and not r["simulation"]["collided"]
    doc = yaml.safe_load(out.read_text())
    assert doc["wheel_radius_m"] == pytest.approx(r["wheel_radius_m"], abs=1e-6)
    assert doc["steering_zero_offset_rad"] == pytest.approx(r["steering_zero_offset_rad"], abs=1e-6)
    assert apply_calibration(DEFAULT_PARAMS.with_(wheel_radius_m=0.060), str(out)).wheel_radius_m == \
        pytest.approx(TRUE_RADIUS, rel=0.005)


def test_recovers_a_negative_offset_and_a_too_large_radius(capsys, tmp_path):
    r, _ = calibrate(capsys, tmp_path, "--wheel-radius", "0.065", "--steer-offset-deg", "-1.5", "--seed", "3")
    assert r["wheel_radius_m"] == pytest.approx(TRUE_RADIUS, rel=0.005)
    assert r["steering_zero_offset_deg"] == pytest.approx(-1.5, abs=0.15)


def test_scan_matcher_finds_the_pose_from_a_poor_guess():
    grid = make_hall_grid()
    laser = SimLaser(World(grid), rng=np.random.default_rng(4))
    matcher = MapMatcher(grid)
    truth = Pose2D(6.3, -0.8, 2.9)
    scans = [laser.scan(truth, 0.0) for _ in range(3)]
    pose, rms = matcher.match(scans, Pose2D(6.45, -0.7, 2.83))  # 18 cm and 4 deg off
    assert pose.distance_to(truth) < 0.01 and pose.yaw_error_to(truth) < 0.003
    assert rms < 0.03


def stop(d, x, y, yaw, run=0):
    return Stop(d, Pose2D(x, y, yaw), 0.01, run)


def test_estimate_on_exact_geometry():
    """Stops on a known arc: curvature -> steering angle, arc length / odometry -> radius."""
    l = DEFAULT_PARAMS.wheelbase_m
    phi = math.radians(-1.0)
    kappa = -math.tan(phi) / l
    ratio = 1.03
    stops = []
    for k in range(6):
        s = 1.0 * k
        th = kappa * s
        stops.append(stop(s / ratio, math.sin(th) / kappa, (1 - math.cos(th)) / kappa, th))
    cal = estimate(stops, DEFAULT_PARAMS)
    assert cal.steering_zero_offset_rad == pytest.approx(phi, abs=1e-9)
    assert cal.wheel_radius_m == pytest.approx(TRUE_RADIUS * ratio / math.cos(phi), rel=1e-9)
    assert cal.distance_m == pytest.approx(5.0)


def test_estimate_refuses_too_little_data():
    with pytest.raises(ValueError, match="two segments"):
        estimate([stop(0, 0, 0, 0), stop(1, 1, 0, 0)], DEFAULT_PARAMS)
    with pytest.raises(ValueError, match="forward"):
        estimate([stop(0, 0, 0, 0), stop(1, 1, 0, 0), stop(1, 2, 0, 0)], DEFAULT_PARAMS)


def test_bad_calibration_input(capsys, tmp_path):
    assert main(["calibrate", "--out", str(tmp_path / "c.yaml"), "--distance", "40"]) == 2
    assert "distance" in capsys.readouterr().err
    bad = tmp_path / "bad.yaml"
    bad.write_text("hello: 1\n")
    with pytest.raises(ValueError, match="not a forklift calibration"):
        load_calibration(str(bad))


def test_the_server_applies_the_calibration_to_the_robot_not_to_the_simulated_world(tmp_path):
    """`forklift calibrate` writes <data_dir>/robot_calibration.yaml; the server's robot believes
    its wheel radius, while the simulated forklift keeps the true figures."""
    from server.settings import Settings
    from server.station import robot_figures

    settings = Settings(data_dir=tmp_path)
    assert robot_figures(settings)["params"] == DEFAULT_PARAMS  # no calibration: nominal
    cal = tmp_path / "robot_calibration.yaml"
    cal.write_text("wheel_radius_m: 0.06228\nsteering_zero_offset_rad: 0.0343\n")
    figures = robot_figures(settings)
    assert figures["params"].wheel_radius_m == pytest.approx(0.06228)
    assert figures["sim_params"] == DEFAULT_PARAMS
    assert "sim_params" not in robot_figures(Settings(data_dir=tmp_path, sim=False))
    cal.write_text("wheel_radius_m: [0.06\n")  # broken: refused, not half-applied
    with pytest.raises(ValueError, match="not valid YAML"):
        robot_figures(settings)
    with pytest.raises(ValueError, match="does not exist"):
        robot_figures(Settings(data_dir=tmp_path, calibration=tmp_path / "missing.yaml"))
