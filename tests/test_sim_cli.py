"""``forklift sim square|straight`` through the real command dispatch, against the simulator's truth."""

import json
import math

import pytest

from server.cli import main

pytestmark = pytest.mark.integration


def run_json(capsys, *args):
    assert main(["sim", *args, "--json"]) == 0
    out = capsys.readouterr().out.strip()
    return json.loads(out)


def test_square_with_good_calibration_closes(capsys):
    r = run_json(capsys, "square", "--side", "4", "--laps", "1", "--seed", "1")
    assert {"deviation_x_m", "deviation_y_m", "deviation_yaw_rad"} <= set(r)
    # closed loop on odometry: the odometry believes it is home ...
    assert math.hypot(r["odometry_pose"]["x"], r["odometry_pose"]["y"]) < 0.02
    # ... and with the right wheel radius and homing it nearly is (slip and noise only)
    assert math.hypot(r["deviation_x_m"], r["deviation_y_m"]) < 0.2
    assert abs(r["deviation_yaw_rad"]) < 0.06
    assert r["deviation_x_m"] == pytest.approx(r["odometry_pose"]["x"] - r["true_pose"]["x"])
    assert not r["collided"]


def test_square_with_a_two_degree_steering_offset_deviates_a_lot(capsys):
    good = run_json(capsys, "square", "--side", "4", "--laps", "1", "--seed", "1")
    bad = run_json(capsys, "square", "--side", "4", "--laps", "1", "--seed", "1", "--steer-offset-deg", "2")
    good_xy = math.hypot(good["deviation_x_m"], good["deviation_y_m"])
    bad_xy = math.hypot(bad["deviation_x_m"], bad["deviation_y_m"])
    assert bad_xy > 1.0 and bad_xy > 10 * good_xy
    # the wheel points 2 deg left of where the robot thinks: base_link curves clockwise on every leg
    assert abs(bad["deviation_yaw_rad"]) > 0.4
    assert bad["true_pose"]["yaw"] < 0


def test_clockwise_square_mirrors_the_offset_effect(capsys):
    """UMBmark drives both ways: the same steering error curves clockwise on every leg in both."""
    ccw = run_json(capsys, "square", "--side", "3", "--steer-offset-deg", "1", "--ideal")
    cw = run_json(capsys, "square", "--side", "3", "--steer-offset-deg", "1", "--ideal", "--cw")
    assert cw["direction"] == "cw" and not cw["collided"] and not ccw["collided"]
    assert ccw["true_pose"]["yaw"] < -0.2 and cw["true_pose"]["yaw"] < -0.2
    # ... but the end points land on different sides: that is how UMBmark tells errors apart
    apart = math.hypot(cw["deviation_x_m"] - ccw["deviation_x_m"], cw["deviation_y_m"] - ccw["deviation_y_m"])
    assert apart > 0.3


def test_square_with_the_wrong_wheel_radius_over_turns(capsys):
    """0.060 m configured, 0.0625 m true: every pivot turns 4 % too far (about 0.26 rad a lap)."""
    r = run_json(capsys, "square", "--side", "3", "--wheel-radius", "0.060", "--ideal")
    assert r["true_pose"]["yaw"] == pytest.approx(4 * (math.pi / 2) * (0.0625 / 0.060 - 1), rel=0.1)


def test_straight_shows_the_four_percent_wheel_radius_error(capsys):
    r = run_json(capsys, "straight", "--distance", "5", "--wheel-radius", "0.060", "--seed", "2")
    assert r["odometry_distance_m"] == pytest.approx(5.0, abs=0.02)
    ratio = r["true_distance_m"] / r["odometry_distance_m"]
    assert ratio == pytest.approx(0.0625 / 0.060, abs=0.006)  # 4.2 % (less the floor's slip)
    assert r["laser_distance_m"] == pytest.approx(r["true_distance_m"], abs=0.05)  # the thesis' way
    good = run_json(capsys, "straight", "--distance", "5", "--seed", "2")
    assert abs(good["relative_error"]) < 0.01


def test_repeated_square_prints_a_thesis_table(capsys):
    r = run_json(capsys, "square", "--side", "2", "--repeat", "2", "--seed", "5")
    assert [run["seed"] for run in r["runs"]] == [5, 6]
    xs = [run["deviation_x_m"] for run in r["runs"]]
    assert r["deviation_x_m"] == pytest.approx(sum(xs) / 2)
    assert r["runs"][0]["deviation_x_m"] != r["runs"][1]["deviation_x_m"]  # the seeds differ
    assert main(["sim", "square", "--side", "2", "--repeat", "2", "--ideal"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert "Deviation phi [rad]" in lines[1]
    assert lines[2].strip().startswith("1.") and lines[3].strip().startswith("2.")


def test_straight_in_a_map_file_like_the_thesis_corridor(capsys):
    """The thesis' wall test was in the institute corridor: drive it on the map drawn from the thesis."""
    import os

    path = os.path.join(os.path.dirname(__file__), "..", "maps", "institute_floor.yaml")
    if not os.path.exists(path):
        pytest.skip("maps/institute_floor.yaml not drawn yet")
    r = run_json(capsys, "straight", "--map", path, "--start", "corridor_east", "--distance", "6",
                 "--wheel-radius", "0.060")
    assert not r["collided"]
    assert r["true_distance_m"] / r["odometry_distance_m"] == pytest.approx(0.0625 / 0.060, abs=0.006)
    assert main(["sim", "straight", "--map", path, "--start", "nowhere"]) == 2
    assert "no station 'nowhere'" in capsys.readouterr().err


def test_text_output_and_bad_input(capsys):
    assert main(["sim", "square", "--side", "2", "--ideal"]) == 0
    out = capsys.readouterr().out
    assert "deviation" in out and "ground truth" in out
    assert main(["sim", "square", "--side", "50"]) == 2
    assert "side" in capsys.readouterr().err
    assert main(["sim", "straight", "--distance", "3", "--wheel-radius", "-1"]) == 2
    assert "wheel radius" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["sim", "circle"])
