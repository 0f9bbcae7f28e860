"""The mission executor takes a navigation result only from its own command (no robot process:
states are fed by hand, as the supervisor's state thread would)."""

from __future__ import annotations

import dataclasses

import numpy as np

from robot.geometry import Pose2D
from robot.runtime.interface import EStop, NavigateTo, RobotState
from server.db import Store
from server.missions import MissionExecutor
from server.runs import RunRecorder

GOAL = {"x": 4.0, "y": 7.5, "yaw": 0.0}
STEP = {"type": "navigate", "goal": GOAL, "xy_tolerance": 0.05, "yaw_tolerance": 0.035}


def status(store: Store, mid: int) -> tuple[str, str]:
    m = store.get("missions", mid)
    return m["status"], m["reason"]


def test_a_resumed_navigation_to_the_same_pose_ignores_the_e_stopped_ones_outcome(tmp_path):
    store = Store(tmp_path / "s.sqlite")
    sent: list = []
    ex = MissionExecutor(store, send=sent.append, recorder=RunRecorder(store))
    ready = RobotState(0.0, Pose2D(3.0, 7.5, 0.0), np.eye(3) * 1e-4, True, 0.99, 0.0, 0.0, 0.0, 0.0,
                       True, True, False, "idle")
    t = iter(np.arange(0.0, 100.0, 0.1))

    def feed(**kw) -> None:
        ex.on_state(dataclasses.replace(ready, stamp=float(next(t)), **kw))

    first = ex.submit([STEP], who="t")
    feed()
    nav1 = sent[-1]
    assert isinstance(nav1, NavigateTo) and nav1.command_id != 0
    goal = nav1.goal
    feed(nav_state="following", goal=goal, nav_command_id=nav1.command_id)
    # the e-stop: the robot cancels that navigation and the mission fails
    feed(estop=True, nav_state="canceled", nav_reason="e-stop", goal=goal, nav_command_id=nav1.command_id)
    assert status(store, first)[0] == "failed"
    stale = {"nav_state": "canceled", "nav_reason": "e-stop", "goal": goal, "nav_command_id": nav1.command_id}
    feed(**stale)  # released
    assert ex.resume_queue()
    second = ex.submit([STEP], who="t")  # the resumed leg: the same pose
    feed(**stale)
    nav2 = sent[-1]
    assert isinstance(nav2, NavigateTo) and nav2.goal == goal and nav2.command_id != nav1.command_id
    for _ in range(30):  # the robot has not taken the new command yet: it still shows the old outcome
        feed(**stale)
    assert status(store, second) == ("running", "")
    feed(nav_state="following", goal=goal, nav_command_id=nav2.command_id)
    feed(nav_state="succeeded", goal=goal, nav_command_id=nav2.command_id)
    assert status(store, second)[0] == "succeeded"
    assert not any(isinstance(c, EStop) for c in sent)
    store.close()


def test_a_refused_navigation_is_this_steps_failure_with_the_robots_reason(tmp_path):
    store = Store(tmp_path / "s.sqlite")
    sent: list = []
    ex = MissionExecutor(store, send=sent.append, recorder=RunRecorder(store))
    ready = RobotState(0.0, Pose2D(3.0, 7.5, 0.0), np.eye(3) * 1e-4, True, 0.99, 0.0, 0.0, 0.0, 0.0,
                       True, True, False, "idle")
    mid = ex.submit([STEP], who="t")
    ex.on_state(ready)
    nav = sent[-1]
    # an older command's success never counts; the refusal of this one does
    ex.on_state(dataclasses.replace(ready, stamp=0.1, nav_state="succeeded", goal=nav.goal,
                                    nav_command_id=nav.command_id - 1))
    assert status(store, mid)[0] == "running"
    ex.on_state(dataclasses.replace(ready, stamp=0.2, nav_state="aborted", goal=nav.goal,
                                    nav_reason="navigation refused: e-stop is active",
                                    nav_command_id=nav.command_id))
    s, why = status(store, mid)
    assert s == "failed" and "navigation refused: e-stop is active" in why
    store.close()
