"""The localization judgement (robot.nav.localization): a tight cluster is not enough, the scan must
match the map. A confident operator prior metres off read "localized" at a score of 0.12 (issue 11).

Scans come from the simulator's ray caster on the service-station map; AMCL and the stack are the
real ones. The wrong prior is judged while the robot stands still: then no filter step runs and the
particle cluster stays as tight as the operator set it, the case the old judgement got wrong.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from robot.geometry import Pose2D
from robot.mapfile import load_map
from robot.messages import Odometry
from robot.nav.amcl import Amcl, AmclConfig
from robot.nav.localization import judge_localization
from robot.runtime import interface as ri
from robot.runtime.config import RuntimeConfig
from robot.runtime.stack import RobotStack
from robot.sim.simulator import ForkliftSimulator
from robot.sim.world import World

MAP = Path(__file__).resolve().parents[1] / "maps" / "service_station.yaml"
TRUTH = Pose2D(3.0, 7.5, 0.0)  # the map's start station
CONFIDENT = np.diag([0.05**2, 0.05**2, 0.05**2])  # the console's default initial-pose covariance
# 16 m off (the review's case, along the aisle to the shelves), 3 m into the bay apron, 3 m south.
WRONG = [Pose2D(19.0, 7.5, 0.0), Pose2D(6.0, 7.5, 0.0), Pose2D(3.0, 4.5, 0.0), Pose2D(19.0, 9.5, 0.0)]


@pytest.fixture(scope="module")
def bundle():
    return load_map(MAP)


def judged_after_scans(bundle, prior: Pose2D, n_scans: int = 5):
    """AMCL given ``prior`` confidently while the robot stands at TRUTH; judged after ``n_scans``."""
    sim = ForkliftSimulator(World(bundle.grid), seed=2, start_pose=TRUTH, depth=False)
    amcl = Amcl(bundle.grid, config=AmclConfig(min_particles=500, max_particles=1000), seed=2)
    amcl.set_initial_pose(prior, CONFIDENT)
    odom = Odometry(0.0, Pose2D(), 0.0, 0.0)  # standing: odometry does not move
    last, scans, est = None, 0, None
    while scans < n_scans:
        sim.step(sim.now(), 0.01)
        scan = sim.latest_scan("laser")
        if scan is None or scan is last:
            continue
        last, scans = scan, scans + 1
        est = amcl.update(odom, scan, scan.stamp)
    return est, judge_localization(est)


@pytest.mark.parametrize("prior", WRONG, ids=["16m-east", "3m-east", "3m-south", "16m-shelf-3"])
def test_a_confident_prior_metres_off_is_not_localized(bundle, prior):
    est, judged = judged_after_scans(bundle, prior)
    cov = est.cluster_covariance
    assert math.sqrt(cov[0, 0] + cov[1, 1]) < 0.2 and est.cluster_weight > 0.9  # as tight as ever
    assert est.pose.distance_to(TRUTH) > 2.5  # ... and still believing the operator
    assert not judged.localized and judged.level == "lost", (est.score, judged)
    assert "does not match" in judged.reason


def test_the_true_prior_is_localized(bundle):
    est, judged = judged_after_scans(bundle, TRUTH)
    assert est.pose.distance_to(TRUTH) < 0.1
    assert judged.localized and judged.level == "localized", (est.score, judged)
    assert est.score > 0.9


def test_a_tight_cluster_with_a_partial_match_is_uncertain_and_a_spread_one_is_lost():
    tight = np.diag([0.02**2, 0.02**2, 0.01**2])
    est = SimpleNamespace(covariance=tight, cluster_covariance=tight, cluster_weight=1.0, score=0.6,
                          scored=True)
    assert judge_localization(est).level == "uncertain" and judge_localization(est).localized
    est.score = 0.12
    assert judge_localization(est).level == "lost"
    est.scored = False  # a pose just set, no scan yet: the operator's word, not a match
    assert judge_localization(est).level == "uncertain"
    est.scored, est.score, est.cluster_covariance = True, 0.95, np.diag([0.6**2, 0.6**2, 0.1])
    assert judge_localization(est).level == "lost"


def test_one_blocked_scan_does_not_make_the_robot_lost(bundle):
    """The score is averaged over scans: a passer-by covering the laser for one scan is no loss."""
    sim = ForkliftSimulator(World(bundle.grid), seed=3, start_pose=TRUTH, depth=False)
    amcl = Amcl(bundle.grid, config=AmclConfig(min_particles=500, max_particles=1000), seed=3)
    amcl.set_initial_pose(TRUTH, CONFIDENT)
    odom = Odometry(0.0, Pose2D(), 0.0, 0.0)
    last, levels = None, []
    while len(levels) < 8:
        sim.step(sim.now(), 0.01)
        scan = sim.latest_scan("laser")
        if scan is None or scan is last:
            continue
        last = scan
        if len(levels) == 4:  # everything 0.4 m ahead of the sensor: no beam on a mapped wall
            scan = dataclasses.replace(scan, ranges=np.minimum(np.asarray(scan.ranges), 0.4))
        levels.append(judge_localization(amcl.update(odom, scan, scan.stamp)).level)
    assert levels[3] == "localized" and levels[4] == "uncertain", levels  # the dip shows, honestly
    assert "lost" not in levels and levels[-1] == "localized", levels


def test_the_navigator_does_not_drive_on_a_prior_the_scan_contradicts():
    """Stack end to end: a prior 16 m off matches nowhere within the refinement's window, so the
    robot says it cannot localize (an error, level lost), a goal is aborted at once with that
    reason instead of driving, and a pose set right clears it."""
    cfg = RuntimeConfig(str(MAP), sim=True, sim_speed=None, seed=1, backend="direct",
                        initial_estimate=WRONG[0])
    stack = RobotStack(cfg)
    try:
        for _ in range(10):
            stack.tick()
        s = stack.state()
        assert not s.localized and s.localization_level == "lost", s.localization_score
        assert s.localization_score < 0.4 and "cannot localize" in s.localization_reason
        assert "global localization" in s.localization_reason
        assert [e.code for e in s.errors] == ["cannot_localize"]
        goal = Pose2D(WRONG[0].x + 1.5, WRONG[0].y, 0.0)  # free floor near where it believes it is
        stack.handle(ri.NavigateTo(goal))
        for _ in range(round(5.0 * cfg.control_rate_hz)):
            stack.tick()
        s = stack.state()
        assert s.nav_state == "aborted" and "cannot localize" in s.nav_reason
        assert s.sim_truth.distance_to(TRUTH) < 0.01  # it never moved
        stack.handle(ri.SetInitialPose(TRUTH, CONFIDENT))
        for _ in range(10):
            stack.tick()
        s = stack.state()
        assert s.localized and s.localization_level == "localized"
        assert not any(e.code == "cannot_localize" for e in s.errors)
    finally:
        stack.close()
