"""Turning round in a bay just larger than the pivot circle (issue 16, item 1: pivot spots).

``maps/turning_bays``: two 0.9 m aisles off a hall, one ending in a round bay (radius 0.955 m to
the wall cells' faces), one in a square bay (half side 0.95 m); the footprint sweeps 0.905 m about
base_link, so a pivot fits only within a few cm of the bay's centre, which the lattice's 0.3 m
steps alone rarely hit. Every path is checked pose by pose by test_planners.check_lattice_path.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from robot.geometry import Pose2D, wrap_angle
from robot.grid import OCCUPIED
from robot.mapfile import load_map
from robot.nav.costmap import Costmap
from robot.nav.planners import make_planner
from robot.scenario.runner import run_trial
from robot.scenario.scenario import load_scenario
from tests.test_planners import check_lattice_path

MAPS = Path(__file__).resolve().parents[1] / "maps"
BAY_Y = {"round": 1.5, "square": 4.5}  # aisle and bay centre lines (maps/draw_maps.py)
BAY_X = 7.5  # bay centres
HALL_X1 = 3.5  # the aisles start here


@pytest.fixture(scope="module")
def bays():
    return load_map(MAPS / "turning_bays.yaml")


@pytest.fixture(scope="module")
def lattice():
    return make_planner("lattice")


def pivots_in_bay(p: np.ndarray) -> float:
    """Total heading change of the pivots made with base_link in the bay (within 0.3 m of its centre)."""
    d = np.diff(p[:, 2])
    d = (d + math.pi) % (2 * math.pi) - math.pi
    piv = (p[1:, 3] == 0) & (p[1:, 0] > BAY_X - 0.3)
    return float(np.abs(d[piv]).sum())


@pytest.mark.parametrize("bay", ["round", "square"])
def test_lattice_turns_round_in_a_dead_end_bay_from_any_start(bays, lattice, bay):
    """The aisle walled off from the hall: turning round in the bay is the only way. From starts
    spread along the aisle (forks towards the bay) to a pose near its mouth facing out, turning
    round on one spot. Before pivot spots the round bay was solved from 1 of these 10 starts; the
    square one from all, but from 4 by two partial pivots with an arc between them."""
    y = BAY_Y[bay]
    grid = bays.grid.copy()
    c0, _ = grid.world_to_cell(HALL_X1 - 0.5, y)
    c1, _ = grid.world_to_cell(HALL_X1, y)
    grid.data[:, c0:c1] = OCCUPIED
    goal = Pose2D(4.4, y, math.pi)
    for k in range(10):
        start = Pose2D(4.6 + 0.137 * k, y, 0.0)
        res = lattice.plan(start, goal, grid, time_budget_s=5.0)
        assert res.ok, f"{bay} bay from x = {start.x:.3f}: {res.reason}"
        p = check_lattice_path(res, goal, grid, start)
        # nearly all of the turn is pivots on the bay's centre (the exact collision decision lets the
        # search finish the last degrees on an arc where the masks refused it)
        assert pivots_in_bay(p) > math.radians(160), f"{bay} bay from x = {start.x:.3f}: no turn in the bay"


@pytest.mark.parametrize("bay", ["round", "square"])
def test_scenario_plan_turns_in_the_bay_instead_of_backing_out(bays, lattice, bay):
    """The scenarios' problem (hall open): driving on into the bay and turning there is cheaper
    than backing out into the hall and in again (cost 18 s against 27 s), which the lattice used to do."""
    start, goal = bays.station(f"{bay}_aisle_in"), bays.station(f"{bay}_aisle_out")
    res = lattice.plan(start, goal, bays.grid, time_budget_s=5.0)
    p = check_lattice_path(res, goal, bays.grid, start)
    assert not (p[1:, 3] < 0).any(), "the plan reverses"
    assert pivots_in_bay(p) > math.radians(160)  # as above: the last degrees may be an arc


def test_pivot_spots_leave_plans_in_open_space_alone():
    """Spot moves are only tried from nodes that cannot pivot where they are: on the station's
    docking problems the search expands exactly the same nodes with and without them."""
    bundle = load_map(MAPS / "service_station.yaml")
    cm = Costmap.from_bundle(bundle)
    on, off = make_planner("lattice"), make_planner("lattice", pivot_spots=False)
    for a, b in (("start", "bay_1_dock"), ("start", "rack_4"), ("bay_2", "charger")):
        s, g = bundle.station(a), bundle.station(b)
        r_on = on.plan(s, g, cm, time_budget_s=5.0, docking=True)
        r_off = off.plan(s, g, cm, time_budget_s=5.0, docking=True)
        assert r_on.ok and r_off.ok
        assert r_on.stats["expansions"] == r_off.stats["expansions"]
        np.testing.assert_array_equal(r_on.path.poses, r_off.path.poses)


@pytest.mark.integration  # a closed-loop simulated run
def test_simulated_round_bay_turns_round_by_ground_truth(tmp_path):
    """One end-to-end trial (AMCL, controller, collision monitor) of maps/scenarios/pivot_round_bay:
    succeeded by ground truth (no contact), and the true pose turned round inside the bay.

    The initial estimate is exact here: with the scenario's start-up error (3 cm, 0.02 rad) the
    first scans of the bay's curved wall, placed with the unconverged estimate, can leave marks a
    few cm inside the bay, and the first plan then backs out into the hall instead (2 of 10 seeds;
    also a success, but not what this test protects)."""
    doc = yaml.safe_load((MAPS / "scenarios" / "pivot_round_bay.yaml").read_text())
    doc["map"] = str(MAPS / "turning_bays.yaml")
    doc["initial_estimate"] = {"sigma_xy": 0.0, "sigma_yaw": 0.0}
    f = tmp_path / "round_bay.yaml"
    f.write_text(yaml.safe_dump(doc))
    rec = run_trial(load_scenario(f), planner="lattice", controller="rpp", seed=3)
    assert rec.result.outcome == "succeeded", rec.result.reason
    truth = np.asarray(rec.truth)
    assert truth[:, 0].max() > BAY_X - 0.1  # base_link went to the bay's centre
    yaw_in_bay = truth[truth[:, 0] > BAY_X - 0.3, 2]
    assert abs(wrap_angle(float(yaw_in_bay[0]))) < 0.2  # in facing the bay
    assert abs(wrap_angle(float(yaw_in_bay[-1]) - math.pi)) < 0.2  # out facing the hall
    assert rec.result.reversals == 0
