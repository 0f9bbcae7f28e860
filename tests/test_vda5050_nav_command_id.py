"""The VDA 5050 vehicle reads a navigation's outcome only from states echoing the command id it sent
(``RobotState.nav_command_id``), as the server's mission executor does."""

from __future__ import annotations

import json

from robot.geometry import Pose2D
from robot.params import DEFAULT_PARAMS
from robot.runtime import interface as ri
from robot.vda5050.vehicle import Vehicle
from tests.test_vda5050_order import V3, _hdr, _state, chain


def _driving_to_n2():
    veh = Vehicle(V3, DEFAULT_PARAMS)
    veh.step(_state(), 0.0)
    veh.receive("order", json.dumps({**_hdr(V3), **chain(V3, 0.0, 2.0, 4.0)}).encode(), 0.1)
    nav = [c for c in veh.step(_state(stamp=1.0), 0.2) if isinstance(c, ri.NavigateTo)]
    assert len(nav) == 1 and nav[0].command_id < 0  # its own ids: never one of the server's (> 0)
    return veh, nav[0]


def test_an_earlier_commands_success_at_the_same_node_is_not_taken_for_this_one():
    veh, nav = _driving_to_n2()
    at = Pose2D(2.0, 0.0, 0.0)
    # the robot still reports an earlier navigation (another id) to the same pose as succeeded
    for stale in (0, 4711, nav.command_id + 1):
        cmds = veh.step(_state(stamp=2.0, pose=at, nav_state="succeeded", goal=nav.goal,
                               nav_command_id=stale), 0.3)
        assert veh.book.last_node_id == "n0" and cmds == [] and veh.run_errors == []
    veh.step(_state(stamp=2.5, pose=Pose2D(1.0, 0.0, 0.0), v=0.4, nav_state="following", goal=nav.goal,
                    nav_command_id=nav.command_id), 0.4)
    assert veh.book.last_node_id == "n0"
    cmds = veh.step(_state(stamp=3.0, pose=at, nav_state="succeeded", goal=nav.goal,
                           nav_command_id=nav.command_id), 0.5)
    assert veh.book.last_node_id == "n2"  # its own outcome counts
    nxt = [c for c in cmds + veh.step(_state(stamp=3.1, pose=at, nav_state="succeeded", goal=nav.goal,
                                             nav_command_id=nav.command_id), 0.6)
           if isinstance(c, ri.NavigateTo)]
    assert len(nxt) == 1 and nxt[0].goal.x == 4.0 and nxt[0].command_id != nav.command_id


def test_another_command_after_ours_means_ours_was_replaced():
    veh, nav = _driving_to_n2()
    veh.step(_state(stamp=2.0, v=0.3, nav_state="following", goal=nav.goal, nav_command_id=nav.command_id),
             0.3)
    # someone else's goal to the very same pose: the id, not the goal, says whose it is
    veh.step(_state(stamp=2.5, v=0.3, nav_state="succeeded", goal=nav.goal, nav_command_id=99), 0.4)
    assert veh.book.last_node_id == "n0"
    assert [p.error_type for p in veh.run_errors] == [V3.dialect.node_unreachable]
    assert "replaced" in veh.run_errors[0].description
