"""TEST-ONLY stand-in for the robot process (``robot.runtime.process.run_robot_process``).

It speaks the real command/state interface over the real multiprocessing queues, but its world
is trivial: the pose moves straight toward a NavigateTo goal at a fixed speed (times the sim
speed), then turns to the goal heading and reports ``succeeded``. The supervisor, the mission
queue and the kill/restart paths are tested against it where the real stack adds nothing but
run time. A goal with x or y below 0.3 m (the test map's walls) is refused (``aborted``), and so
is a goal within 0.1 m of UNMAPPED_OBSTACLE (an obstacle its sensors see that the map lacks, which
only the robot can judge: the server's submission check passes it).
Its battery starts at 80 % and loses BATTERY_DRAIN_PCT_S per robot second while driving; while the
e-stop is pressed its drives report the quick stop as the real drive train does (a ``drive_fault``
warning "quick stop active", ``drives_ok`` false). Every NavigateTo's ``command_id`` is
echoed as ``nav_command_id`` with its outcome (a refused one too, ``aborted``), as the real stack
does. A SetMap is loaded with the real map
loader and answered like the real robot does (``map_command_id``, ``map_refused``, ``map_yaml``);
a map whose ``start`` station lies in the test map's walls (x or y below 0.3 m) is refused.
An initial pose in those walls cannot be matched (as the real robot's scan matching refuses a pose
its scan fits nowhere near): it reports ``cannot_localize`` and is lost until a pose elsewhere or
a GlobalLocalization (which this fake answers at once, localized where it stands).
Like the real loop it moves its world by
one step per cycle and reports the speed-up it achieved; ``FAKE_ROBOT_EXTRA_CYCLE_S`` in the
environment adds that much wall time to every cycle (a host too slow for the requested speed-up).
Its odometry (``odom_pose``) integrates its motion from the origin; its localization level is
"localized" or "lost". tests/test_fake_robot_contract.py holds its states and error codes to the
real robot process's. Battery packs (``SimSpawnPack``/``SimRemovePack``) are points: a pack
rides with the forks when they are lifted past ``ENGAGE_HEIGHT_M`` within PACK_CATCH_M of it, and
stays where it is set down; the load is "sensed" exactly while a pack rides (no current model: the
real one is robot.sim's).
"""

from __future__ import annotations

import math
import os
import queue
import time

import numpy as np

from robot.geometry import Pose2D, wrap_angle
from robot.mapfile import load_map
from robot.params import GOAL_XY_TOLERANCE_M, GOAL_YAW_TOLERANCE_RAD
from robot.payload import ENGAGE_HEIGHT_M, pack_pose_for_dock
from robot.runtime import interface as I
from robot.runtime.pacing import SpeedMeter

SPEED_MPS = 0.5
TURN_RAD_S = 1.0
LIFT_MPS = 0.05
RATE_HZ = 50.0
BATTERY_DRAIN_PCT_S = 0.05
UNMAPPED_OBSTACLE = (7.0, 4.0)
PACK_CATCH_M = 0.08


def run_fake_robot(config, commands, states) -> None:
    speed = float(config.sim_speed or 20.0)
    pose = config.start_pose or Pose2D(0.0, 0.0, 0.0)
    odom = Pose2D(0.0, 0.0, 0.0)  # base_link in odom: the motion integrated, not the pose set
    t = 0.0
    localized = True
    cannot = ""  # why an initial pose could not be matched ("" : it could)
    goal: Pose2D | None = None
    tol = (GOAL_XY_TOLERANCE_M, GOAL_YAW_TOLERANCE_RAD)
    nav_state, nav_reason = "idle", ""
    nav_id = 0  # the NavigateTo whose outcome nav_state reports (echoed as the real stack does)
    lift, lift_target = 0.0, 0.0
    estop = False
    teleop = (0.0, 0.0)
    teleop_until = -1.0
    dt = 1.0 / RATE_HZ
    battery = 80.0
    map_yaml = config.map_yaml  # reported back as a warning so tests see which map it runs with
    map_answer = (0, "")
    mapping = I.MappingStatus()  # live mapping: the fake answers Start/StopMapping, builds no map
    extra_cycle_s = float(os.environ.get("FAKE_ROBOT_EXTRA_CYCLE_S", "0"))
    meter = SpeedMeter()  # sampled once a cycle, at the same point: a whole cycle between samples
    packs: dict[str, list] = {}  # id -> [pose, on_forks]
    refused: list[tuple[float, str]] = []  # (until t, message) of refused pack commands
    while True:
        t0 = time.monotonic()
        while True:
            try:
                cmd = commands.get_nowait()
            except queue.Empty:
                break
            if cmd is None or type(cmd).__name__ == "Shutdown":
                return
            if isinstance(cmd, I.SetInitialPose):
                if cmd.pose.x < 0.3 or cmd.pose.y < 0.3:
                    localized = False
                    cannot = (f"cannot localize at the initial pose ({cmd.pose.x:.2f}, {cmd.pose.y:.2f}): "
                              "the scan matches the map nowhere near it; set the pose again, or start "
                              "global localization")
                else:
                    pose, localized, cannot = cmd.pose, True, ""
            elif isinstance(cmd, I.GlobalLocalization):
                localized, cannot = True, ""
            elif isinstance(cmd, I.NavigateTo):
                nav_id = cmd.command_id
                if estop:
                    nav_state, nav_reason = "aborted", "e-stop is active"
                    goal = cmd.goal
                elif cmd.goal.x < 0.3 or cmd.goal.y < 0.3 or math.hypot(
                    cmd.goal.x - UNMAPPED_OBSTACLE[0], cmd.goal.y - UNMAPPED_OBSTACLE[1]
                ) < 0.1:
                    goal, nav_state, nav_reason = cmd.goal, "aborted", "goal lies in an obstacle"
                else:
                    goal, tol = cmd.goal, (cmd.xy_tolerance, cmd.yaw_tolerance)
                    nav_state, nav_reason = "following", ""
            elif isinstance(cmd, I.CancelNavigation):
                if nav_state in ("following", "paused", "planning"):
                    nav_state, nav_reason = "canceled", "canceled by request"
            elif isinstance(cmd, I.PauseNavigation):
                if nav_state == "following":
                    nav_state = "paused"
            elif isinstance(cmd, I.ResumeNavigation):
                if nav_state == "paused":
                    nav_state = "following"
            elif isinstance(cmd, I.Teleop):
                teleop, teleop_until = (cmd.v, cmd.w), t + cmd.deadman_s
            elif isinstance(cmd, I.SetLift):
                lift_target = min(max(cmd.height_m, 0.0), 0.30)
            elif isinstance(cmd, I.EStop):
                estop = True
                if nav_state in ("following", "paused"):
                    nav_state, nav_reason = "aborted", "e-stop"
            elif isinstance(cmd, I.Reset):
                estop = False
            elif isinstance(cmd, I.SimSpawnPack):
                if cmd.pack_id in packs or any(q[0].distance_to(cmd.pose) < 0.5 for q in packs.values()):
                    refused.append((t + 1.0, f"pack {cmd.pack_id} refused"))
                else:
                    packs[cmd.pack_id] = [cmd.pose, False]
            elif isinstance(cmd, I.SimRemovePack):
                if packs.pop(cmd.pack_id, None) is None:
                    refused.append((t + 1.0, f"no pack {cmd.pack_id}"))
            elif isinstance(cmd, I.StartMapping):  # progress only: the fake builds no map
                if estop or mapping.active:
                    why = "e-stop is active" if estop else "mapping is already active"
                    mapping = I.MappingStatus(mapping.active, cmd.command_id, refused=why)
                else:
                    mapping = I.MappingStatus(True, cmd.command_id, scans=1, nodes=1)
            elif isinstance(cmd, I.StopMapping):
                if not mapping.active:
                    mapping = I.MappingStatus(False, cmd.command_id, refused="mapping is not active")
                elif cmd.discard:
                    mapping = I.MappingStatus(False, cmd.command_id)
                else:
                    why = "too few scans to save a map: the fake robot does not map"
                    mapping = I.MappingStatus(True, cmd.command_id, scans=1, nodes=1, refused=why)
            elif isinstance(cmd, I.SetMap):
                try:
                    start = load_map(cmd.grid_yaml_path).station("start")
                    if start.x < 0.3 or start.y < 0.3:
                        raise ValueError(f"start station ({start.x}, {start.y}) lies in a wall")
                except (ValueError, KeyError) as exc:
                    map_answer = (cmd.command_id, str(exc))
                else:
                    map_yaml, map_answer = cmd.grid_yaml_path, (cmd.command_id, "")
        step = dt * speed
        v = w = 0.0
        before = pose
        if not estop:
            if nav_state == "following" and goal is not None:
                d = pose.distance_to(goal)
                if d > tol[0] * 0.5:
                    heading = math.atan2(goal.y - pose.y, goal.x - pose.x)
                    move = min(d, SPEED_MPS * step)
                    pose = Pose2D(
                        pose.x + move * math.cos(heading), pose.y + move * math.sin(heading), heading
                    )
                    v = SPEED_MPS
                else:
                    err = wrap_angle(goal.yaw - pose.yaw)
                    if abs(err) > tol[1] * 0.5:
                        turn = math.copysign(min(abs(err), TURN_RAD_S * step), err)
                        pose = Pose2D(pose.x, pose.y, wrap_angle(pose.yaw + turn))
                        w = TURN_RAD_S
                    else:
                        nav_state = "succeeded"
            elif t < teleop_until:
                v, w = teleop
                pose = Pose2D(
                    pose.x + v * step * math.cos(pose.yaw),
                    pose.y + v * step * math.sin(pose.yaw),
                    wrap_angle(pose.yaw + w * step),
                )
            if lift != lift_target:
                lift += math.copysign(min(abs(lift_target - lift), LIFT_MPS * step), lift_target - lift)
        if v or w:
            odom = odom.compose(pose.relative_to(before))
        forks = pack_pose_for_dock(pose)
        riding = [k for k, q in packs.items() if q[1]]
        if lift >= ENGAGE_HEIGHT_M and not riding:
            near = [k for k, q in packs.items() if q[0].distance_to(forks) < PACK_CATCH_M]
            if near:
                packs[near[0]][1] = True
        elif lift < ENGAGE_HEIGHT_M:
            for k in riding:
                packs[k][1] = False
        for q in packs.values():
            if q[1]:
                q[0] = forks
        load = any(q[1] for q in packs.values())
        refused = [r for r in refused if r[0] > t]
        if v or w:
            battery = max(0.0, battery - BATTERY_DRAIN_PCT_S * step)
        t += step
        meter.sample(t)
        errors = [I.RobotError("fake_map", map_yaml, "warning")]
        if estop:  # the drive train's quick stop, as robot.sim.direct and robot.can.drivetrain report it
            errors.append(I.RobotError("drive_fault", "quick stop active", "warning"))
        if cannot:
            errors.append(I.RobotError("cannot_localize", cannot, "fatal"))
        errors += [I.RobotError("pack_refused", m, "warning") for _, m in refused[:1]]
        truth = Pose2D(pose.x + 0.01, pose.y - 0.01, pose.yaw)
        states.put(
            I.RobotState(
                stamp=t,
                pose=pose,
                covariance=np.eye(3) * 1e-3,
                localized=localized,
                localization_score=0.9 if localized else 0.0,
                localization_level="localized" if localized else "lost",
                localization_reason=cannot if cannot else ("" if localized else "not localized"),
                v=v,
                w=w,
                steering_rad=0.0,
                lift_height_m=lift,
                drives_ok=not estop,
                homed=True,
                errors=errors,
                estop=estop,
                nav_state=nav_state,
                nav_command_id=nav_id,
                nav_reason=nav_reason,
                goal=goal,
                scan_points=np.array([[pose.x + 1.0, pose.y], [pose.x, pose.y + 1.0]]),
                particles=np.array([[pose.x, pose.y, pose.yaw]] * 5),
                global_path=None
                if goal is None
                else np.array([[pose.x, pose.y, pose.yaw, 1.0], [goal.x, goal.y, goal.yaw, 1.0]]),
                sim_truth=truth,
                odom_pose=odom,
                battery_charge=battery,
                charging=False,
                map_yaml=map_yaml,
                map_command_id=map_answer[0],
                map_refused=map_answer[1],
                sim_speedup_actual=meter.speedup,
                sim_speedup_max=config.sim_speed,
                lift_current_a=12.0 if load else 2.0,
                load_detected=load,
                loaded=load,
                lift_homed=True,
                sim_packs=[I.SimPackState(k, q[0], q[1])
                           for k, q in packs.items()],
                mapping=mapping if mapping.command_id else None,
            )
        )
        time.sleep(max(0.0, dt - (time.monotonic() - t0)) + extra_cycle_s)
