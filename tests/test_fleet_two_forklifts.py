"""Two forklifts, two robot processes, one simulated world over a real MQTT broker (end to end).

FL-2 drives past FL-1; FL-1's laser then sees FL-2 where FL-2 truly stands (scan points, placed
with FL-1's true pose, on FL-2's true outline) and no longer where it started. Then FL-1 is
driven by hand straight at FL-2: its collision monitor stops it short, judged by truth (no
simulator step with the two touching, and a gap between their true outlines).
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from robot.footprint import footprint_parts
from robot.geometry import Pose2D
from robot.grid import points_in_polygon
from robot.params import DEFAULT_PARAMS
from robot.runtime.interface import NavigateTo, Teleop
from tests.fleet_support import fleet_world
from tests.test_stack import make_room

pytestmark = pytest.mark.integration

FL1_START = Pose2D(2.0, 2.0, 0.0)
FL2_START = Pose2D(9.0, 4.3, math.pi)
FL2_GOAL = Pose2D(5.3, 2.0, math.pi)  # straight ahead of FL-1, facing it


def outline_parts(pose: Pose2D) -> list[np.ndarray]:
    return [pose.transform_points(p) for p in footprint_parts(DEFAULT_PARAMS)]


def distance_to_outline(p: np.ndarray, poly: np.ndarray) -> float:
    a, b = poly, np.roll(poly, -1, axis=0)
    ab = b - a
    t = np.clip(((p - a) * ab).sum(axis=1) / (ab * ab).sum(axis=1), 0.0, 1.0)
    return float(np.min(np.hypot(*(a + t[:, None] * ab - p).T)))


def scan_in_map(scan, truth: Pose2D) -> np.ndarray:
    """The scan's returns placed with the TRUE pose of the robot that took it."""
    pts = scan.points_in_base()
    return truth.transform_points(pts)


def gap(a: Pose2D, b: Pose2D) -> float:
    """Smallest distance between two forklifts' true outlines (0 when touching)."""
    best = math.inf
    for pa in outline_parts(a):
        for pb in outline_parts(b):
            best = min(best, *(distance_to_outline(p, pb) for p in pa),
                       *(distance_to_outline(p, pa) for p in pb))
    return best


@pytest.mark.slow
def test_two_forklifts_see_each_other_and_the_monitor_stops_a_drive_into_the_other(tmp_path):
    room = make_room(tmp_path, 12.0, 6.0)
    with fleet_world(room, [FL1_START, FL2_START], vda=False, publish_scans=True, seed=3,
                     restart_delay_s=3.0) as fleet:
        # --- FL-2 drives past FL-1 ---------------------------------------------------------
        fleet.send("FL-2", NavigateTo(FL2_GOAL, 0.08, 0.1, command_id=1))
        s2 = fleet.wait("FL-2", lambda s: s.nav_command_id == 1 and s.nav_state in ("succeeded", "aborted"),
                        120.0, "FL-2 at its goal")
        assert s2.nav_state == "succeeded", s2.nav_reason
        fl2 = s2.sim_truth
        assert math.hypot(fl2.x - FL2_GOAL.x, fl2.y - FL2_GOAL.y) < 0.15
        # simulated time in step: neither process ran ahead of the other by more than a period
        s1 = fleet.state("FL-1")
        assert abs(s1.stamp - s2.stamp) < 1.0  # (states are sampled at different wall instants)
        # FL-1's next scans, taken after FL-2 stopped
        t_stop = s2.stamp
        s1 = fleet.wait("FL-1", lambda s: any(sc.stamp > t_stop + 0.1 for sc in s.scans), 30.0,
                        "a later scan")
        scan = next(sc for sc in s1.scans if sc.stamp > t_stop + 0.1)
        pts = scan_in_map(scan, s1.sim_truth)
        on_fl2 = [p for p in pts if min(distance_to_outline(p, part) for part in outline_parts(fl2)) < 0.04]
        assert len(on_fl2) >= 10, "FL-1's laser does not see FL-2 where it truly stands"
        for part in outline_parts(FL2_START):  # nothing left where FL-2 started
            inside = points_in_polygon(pts, part)
            assert not inside.any(), "FL-1 still sees FL-2 where it started"
        assert fleet.collisions("FL-1")["robots"] == 0 and fleet.collisions("FL-2")["robots"] == 0

        # --- FL-1 driven by hand straight at FL-2 -------------------------------------------
        before = fleet.state("FL-1").sim_truth
        assert gap(before, fl2) > 1.0
        fleet.send("FL-1", Teleop(0.3, 0.0, deadman_s=60.0))
        t0 = fleet.state("FL-1").stamp
        # until it has stood still for a while (or 25 s of robot time)
        last_move = [t0, before]

        def stopped(s):
            if math.hypot(s.sim_truth.x - last_move[1].x, s.sim_truth.y - last_move[1].y) > 0.005:
                last_move[:] = [s.stamp, s.sim_truth]
            return s.stamp - last_move[0] > 3.0 or s.stamp - t0 > 25.0
        s1 = fleet.wait("FL-1", stopped, 120.0, "FL-1 standing")
        fleet.send("FL-1", Teleop(0.0, 0.0, deadman_s=0.5))
        after = s1.sim_truth
        assert after.x - before.x > 0.5, "FL-1 did not drive towards FL-2"
        assert s1.stamp - last_move[0] > 3.0, "FL-1 never stopped"
        # judged by truth: the two never touched and stand apart
        time.sleep(0.5)
        for serial in ("FL-1", "FL-2"):
            c = fleet.collisions(serial)
            assert c["robots"] == 0 and c["touching"] == [], (serial, c)
            assert c["walls"] == 0, (serial, c)
        fl2 = fleet.state("FL-2").sim_truth
        assert gap(after, fl2) > 0.02

        # --- FL-2's process killed: FL-1 goes on, FL-2's body stays; restarted, FL-2 continues --
        sup2 = fleet.supervisor("FL-2")
        old_pid = sup2.pid
        t_kill = fleet.state("FL-1").stamp
        sup2._proc.kill()
        s1 = fleet.wait("FL-1", lambda s: s.stamp > t_kill + 1.0 and any(sc.stamp > t_kill + 0.5
                                                                          for sc in s.scans),
                        30.0, "FL-1 going on without FL-2")
        scan = next(sc for sc in s1.scans if sc.stamp > t_kill + 0.5)
        pts = scan_in_map(scan, s1.sim_truth)
        near = [p for p in pts if min(distance_to_outline(p, part) for part in outline_parts(fl2)) < 0.04]
        assert len(near) >= 10, "FL-2's body left FL-1's world when its process died"
        s2 = fleet.wait("FL-2", lambda s: sup2.pid != old_pid and sup2.has_current_state, 120.0,
                        "FL-2 restarted")
        assert s2.sim_truth.distance_to(fl2) < 0.01  # from where its body stood, not its start
