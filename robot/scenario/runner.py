"""Run a scenario headless and fast: the whole robot stack against the simulated world, judged by truth.

One trial = one seed: the seed drives the sensor noise, the wheel slip, AMCL's sampling and the
initial estimate, which is drawn around the scenario's ``initial_estimate`` with its sigmas. The
stack runs on a stepped clock (no waiting), goals are sent in order as the operator would, and
the outcome is decided from the simulator's ground truth, never from what the robot believes:

- ``collision``: the true footprint touched a wall or an obstacle (the trial stops there);
- ``timeout``: the scenario's ``time_limit_s`` of simulated time ran out;
- ``goal_not_reached``: the navigator gave up, or claimed success while the TRUE pose was outside
  the goal's tolerance;
- ``succeeded``: every goal reached within tolerance by ground truth.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from robot.geometry import Pose2D, wrap_angle
from robot.mapfile import load_map
from robot.navstate import NavState
from robot.runtime import interface as ri
from robot.runtime.config import RuntimeConfig
from robot.scenario import metrics
from robot.scenario.scenario import Scenario
from robot.scenario.thesis import PLANNER_NAMES

OUTCOMES = ("succeeded", "collision", "goal_not_reached", "timeout")
DEFAULT_PLANNER = "lattice"
DEFAULT_CONTROLLER = "rpp"
SETTLE_S = 1.0  # after "succeeded", the robot stands still this long before the truth is judged


@dataclass
class TrialResult:
    scenario: str
    planner: str
    controller: str
    sensor: str
    seed: int
    outcome: str
    reason: str
    final_error_xy_m: float
    final_error_yaw_rad: float
    localization_rmse_m: float
    path_length_m: float
    duration_s: float
    plan_time_ms: list[float]
    reversals: int
    goals_reached: int
    wall_time_s: float
    cpu_time_s: float  # of this process during the trial: what the trial costs, whatever the load
    error_covariance_m2: list[list[float]]  # 2x2, estimate about truth (thesis eq. 6.1 to 6.3)

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        for k, v in d.items():
            if isinstance(v, float) and not math.isfinite(v):
                d[k] = None
        d["error_covariance_m2"] = [[None if not math.isfinite(x) else x for x in row]
                                    for row in self.error_covariance_m2]
        return d


@dataclass
class TrialRecord:
    """Everything needed to draw a trial: trajectories, plans, the world, the goals."""

    scenario: Scenario
    result: TrialResult
    truth: np.ndarray  # (N, 3)
    estimate: np.ndarray  # (N, 3)
    times: np.ndarray  # (N,)
    plans: list[np.ndarray] = field(default_factory=list)  # each (M, 4)
    goals: list[Pose2D] = field(default_factory=list)
    start: Pose2D = field(default_factory=Pose2D)


def draw_initial_estimate(scenario: Scenario, start: Pose2D, stations: dict[str, Pose2D],
                          rng: np.random.Generator) -> Pose2D:
    """The pose the robot is told it starts at: the scenario's estimate plus Gaussian error."""
    est = scenario.initial_estimate
    base = est.pose.resolve(stations) if est.pose is not None else start
    dx, dy = rng.normal(0.0, est.sigma_xy, 2) if est.sigma_xy > 0 else (0.0, 0.0)
    dyaw = rng.normal(0.0, est.sigma_yaw) if est.sigma_yaw > 0 else 0.0
    return Pose2D(base.x + dx, base.y + dy, wrap_angle(base.yaw + dyaw))


FRAME_SUFFIX = ".world_frame.yaml"  # beside a map built in simulation: its frame in the true world


def robot_map_frame(map_yaml: str | Path) -> Pose2D:
    """Where a map's frame lies in the simulated world: ``MAP.world_frame.yaml`` beside the map
    (``{x, y, yaw}``, written by ``forklift sim explore --save-map``), else the world's own frame."""
    path = Path(map_yaml).with_suffix(FRAME_SUFFIX)
    if not path.exists():
        return Pose2D()
    data = yaml.safe_load(path.read_text()) or {}
    try:
        return Pose2D(float(data["x"]), float(data["y"]), float(data["yaw"]))
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{path}: needs numbers x, y, yaw ({exc})") from exc


def make_config(scenario: Scenario, *, planner: str, controller: str, sensor: str, seed: int,
                stations: dict[str, Pose2D]) -> RuntimeConfig:
    start = scenario.start.resolve(stations)
    rng = np.random.default_rng([seed, 7919])
    estimate = draw_initial_estimate(scenario, start, stations, rng)
    est = scenario.initial_estimate
    return RuntimeConfig(
        map_yaml=str(scenario.map_path), sim=True, backend="direct", sim_speed=None, seed=seed,
        sensor=sensor, planner=planner, controller=controller, obstacles=scenario.obstacles,
        start_pose=start, initial_estimate=estimate,
        initial_sigma_xy=max(est.sigma_xy, 0.02), initial_sigma_yaw=max(est.sigma_yaw, 0.02),
        publish_particles=0, publish_scan_points=0,
    )


def _record_cycle(writer: Any, stack: Any, plan: Any) -> None:
    """One control cycle into the recording: the scan it took (if new), odometry, estimate, truth
    (all of the estimate's instant) and the plan when it changed."""
    scan = stack.last_scan
    if scan is not None:
        writer.scan(scan)
    odom = stack.odometry_now
    writer.state(odom.stamp, stack.pose, odom.pose, stack.sim_truth_of_estimate())
    if plan is not None:
        writer.plan(odom.stamp, np.asarray(plan.poses))


def run_trial(scenario: Scenario, *, planner: str | None = None, controller: str | None = None,
              sensor: str | None = None, seed: int = 0, record: str | Path | None = None,
              robot_map: str | Path | None = None) -> TrialRecord:
    """One trial of ``scenario`` with the whole stack; returns the result and the recorded run.

    ``record``: write the trial as an MCAP file there (``robot.recording.mcap_log``: every scan the
    stack took, odometry, the estimate, the frames, the plans and the ground truth of each cycle).
    ``robot_map``: give the robot this map instead of the scenario's (e.g. one it built by
    ``forklift sim explore``); the world, the start and the goals stay the scenario's. A map built
    in another frame says where it lies in the world (``robot_map_frame``): the robot is then given
    the goals and its initial estimate in its own map's frame, as stations taught on that map would
    be, and is judged where the goals are in the world.
    """
    from robot.runtime.stack import RobotStack

    planner = planner or scenario.planner or DEFAULT_PLANNER
    controller = controller or scenario.controller or DEFAULT_CONTROLLER
    sensor = sensor or scenario.sensor
    stations = load_map(scenario.map_path).stations
    goals = [g.target.resolve(stations) for g in scenario.goals]
    config = make_config(scenario, planner=planner, controller=controller, sensor=sensor, seed=seed,
                         stations=stations)
    frame = Pose2D()  # the robot's map frame in the world's
    if robot_map is not None:
        frame = robot_map_frame(robot_map)
        estimate = frame.inverse().compose(config.initial_estimate) if config.initial_estimate else None
        config = config.with_(map_yaml=str(robot_map), world_map_yaml=str(scenario.map_path),
                              initial_estimate=estimate)
    wall0, cpu0 = time.perf_counter(), time.process_time()
    stack = RobotStack(config)
    writer = None
    if record is not None:
        from robot.recording.mcap_log import McapRunWriter

        writer = McapRunWriter(record, metadata={"scenario": scenario.name, "seed": str(seed),
                                                 "planner": planner, "controller": controller,
                                                 "sensor": sensor, "map": str(scenario.map_path)})
        writer.map(0.0, stack.bundle.grid)
    truth_log: list[tuple[float, float, float]] = []
    est_log: list[tuple[float, float, float]] = []
    t_log: list[float] = []
    v_log: list[float] = []
    plans: list[np.ndarray] = []
    plan_times: list[float] = []
    outcome, reason = "", ""
    goals_reached = 0
    t0 = stack.now
    try:
        for gi, (goal, spec) in enumerate(zip(goals, scenario.goals, strict=True)):
            stack.handle(ri.NavigateTo(frame.inverse().compose(goal), spec.xy_tolerance, spec.yaw_tolerance,
                                       spec.docking))
            settle_until: float | None = None
            last_plan = None
            while True:
                stack.tick()
                now = stack.now
                truth = stack.sim_truth()
                est = frame.compose(stack.pose)  # in the world's frame, as the truth
                truth_log.append(truth.as_tuple())
                est_log.append(est.as_tuple())
                t_log.append(now - t0)
                v_log.append(stack.measured_twist[0])
                plan = stack.last_plan
                if writer is not None:
                    _record_cycle(writer, stack, plan)
                if plan is not None and plan is not last_plan:
                    last_plan = plan
                    plans.append(np.asarray(plan.poses))
                    if plan.planner in PLANNER_NAMES:  # not the navigator's own manoeuvres
                        plan_times.append(1000.0 * float(plan.plan_time_s))
                if stack.sim_collision():
                    outcome, reason = "collision", f"footprint touched the world on the way to goal {gi}"
                    break
                if now - t0 > scenario.time_limit_s:
                    outcome, reason = "timeout", f"time limit {scenario.time_limit_s:g} s on goal {gi}"
                    break
                state = stack.nav_state
                if state in (NavState.ABORTED, NavState.CANCELED):
                    outcome, reason = "goal_not_reached", f"goal {gi}: navigator {state}: {stack.nav_reason}"
                    break
                if state == NavState.SUCCEEDED:
                    if settle_until is None:
                        settle_until = now + SETTLE_S
                    elif now >= settle_until:
                        break
            if outcome:
                break
            dxy, dyaw = metrics.goal_error(stack.sim_truth(), goal)
            if dxy > spec.xy_tolerance or dyaw > spec.yaw_tolerance:
                outcome = "goal_not_reached"
                reason = (f"goal {gi}: navigator succeeded but the true pose is {dxy * 100:.1f} cm / "
                          f"{math.degrees(dyaw):.1f} deg off (tolerance {spec.xy_tolerance * 100:.1f} cm / "
                          f"{math.degrees(spec.yaw_tolerance):.1f} deg)")
                break
            goals_reached += 1
        if not outcome:
            outcome = "succeeded"
        final_truth = stack.sim_truth()
        duration = stack.now - t0
    finally:
        stack.close()
        if writer is not None:
            writer.close()
    target = goals[min(goals_reached, len(goals) - 1)]
    exy, eyaw = metrics.goal_error(final_truth, target)
    truth_a = np.asarray(truth_log, dtype=float).reshape(-1, 3)
    est_a = np.asarray(est_log, dtype=float).reshape(-1, 3)
    result = TrialResult(
        scenario=scenario.name, planner=planner, controller=controller, sensor=sensor, seed=seed,
        outcome=outcome, reason=reason, final_error_xy_m=exy, final_error_yaw_rad=eyaw,
        localization_rmse_m=metrics.localization_rmse(truth_a, est_a),
        path_length_m=metrics.path_length(truth_a), duration_s=duration, plan_time_ms=plan_times,
        reversals=metrics.count_reversals(np.asarray(v_log)), goals_reached=goals_reached,
        wall_time_s=time.perf_counter() - wall0, cpu_time_s=time.process_time() - cpu0,
        error_covariance_m2=metrics.error_covariance(truth_a, est_a).tolist(),
    )
    start = config.start_pose or Pose2D()
    return TrialRecord(scenario, result, truth_a, est_a, np.asarray(t_log), plans, goals, start)
