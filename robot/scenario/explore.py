"""``forklift sim explore``: the robot explores a scenario's true world from scratch, judged by truth.

The scenario's map plus its obstacles is the simulated world; the robot is the full stack (the
CANopen drives on the virtual bus by default, the laser, the collision monitor). It starts at
the scenario's ``start`` knowing nothing: before its first cycle it drops the map and starts
exploring (``StartExploration``), in mapping mode, so the map it builds is in the frame of the
pose it was put down at, the scenario's start in the building frame (as an operator who sets the
robot down at a known place and tells it so). When exploration ends (no reachable frontier left,
the time limit, stuck) the map is saved (``StopMapping``) and judged against the truth
(``robot.scenario.map_score``): ``coverage``, ``occupied_f1`` and the trajectory's ``ate_rmse_m``
(the map's nodes against the true poses of the same instants). A collision of the true footprint
with the world ends the run (``outcome`` "collision").
"""

from __future__ import annotations

import math
import shutil
import tempfile
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from robot.geometry import Pose2D
from robot.grid import OccupancyGrid
from robot.mapfile import load_map
from robot.navstate import ACTIVE
from robot.runtime import interface as ri
from robot.scenario import map_score
from robot.scenario.runner import DEFAULT_CONTROLLER, DEFAULT_PLANNER, FRAME_SUFFIX, make_config
from robot.scenario.scenario import Scenario

DEFAULT_TIME_LIMIT_S = 900.0
SETTLE_S = 1.0  # the robot stands this long before exploring (scans, drive start-up)
MARGIN_S = 60.0  # a goal still running at the time limit is cancelled; the run ends this much later at most


@dataclass
class ExploreResult:
    scenario: str
    seed: int
    backend: str
    outcome: str  # complete | time_limit | stuck | collision | not_saved
    reason: str
    coverage: float
    occupied_f1: float
    occupied_precision: float
    occupied_recall: float
    ate_rmse_m: float
    coverage_in_frame: float  # the same scores without the alignment: the map as the robot uses it
    occupied_f1_in_frame: float
    ate_in_frame_m: float
    alignment: dict  # the rigid alignment of the trajectory to the truth: dx, dy (m), dyaw_deg
    collisions: int
    duration_s: float  # robot (simulated) time
    wall_time_s: float
    goals: int
    goals_failed: int
    scans: int
    nodes: int
    loop_closures: int
    path_length_m: float
    true_free_m2: float
    built_free_m2: float
    map_yaml: str

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        for k, v in d.items():
            if isinstance(v, float):
                d[k] = None if not math.isfinite(v) else round(v, 4)
            elif isinstance(v, dict):
                d[k] = {a: None if isinstance(b, float) and not math.isfinite(b) else b for a, b in v.items()}
        return d


@dataclass
class ExploreRecord:
    scenario: Scenario
    result: ExploreResult
    truth: np.ndarray  # (N, 3) per control cycle
    times: np.ndarray
    built: OccupancyGrid | None
    nodes: np.ndarray  # (M, 3) the map's trajectory
    goals: list[Pose2D] = field(default_factory=list)
    history: list[list] = field(default_factory=list)  # ExplorationSession.history
    truth_grid: OccupancyGrid | None = None


def _truth_at(times: np.ndarray, truth: np.ndarray, t: np.ndarray) -> np.ndarray:
    return np.column_stack([np.interp(t, times, truth[:, 0]), np.interp(t, times, truth[:, 1])])


def read_trajectory(path: Path) -> np.ndarray:
    """``trajectory.tsv`` as (N, 4): timestamp x y theta."""
    rows = [line.split() for line in path.read_text(encoding="utf-8").splitlines()
            if line.strip() and not line.startswith("#")]
    return np.array([[float(v) for v in r[:4]] for r in rows], dtype=float).reshape(-1, 4)


def run_exploration(scenario: Scenario, *, time_limit_s: float = DEFAULT_TIME_LIMIT_S, seed: int = 0,
                    backend: str = "can", planner: str | None = None, controller: str | None = None,
                    out_dir: str | Path | None = None) -> ExploreRecord:
    """Explore ``scenario``'s world once; the saved map goes to ``out_dir`` (a temporary directory,
    removed afterwards, when None)."""
    from robot.runtime.simbuild import world_obstacles
    from robot.runtime.stack import RobotStack
    from robot.sim.world import World

    planner = planner or scenario.planner or DEFAULT_PLANNER
    controller = controller or scenario.controller or DEFAULT_CONTROLLER
    bundle = load_map(scenario.map_path)
    start = scenario.start.resolve(bundle.stations)
    config = make_config(scenario, planner=planner, controller=controller, sensor="laser", seed=seed,
                         stations=bundle.stations)
    config = replace(config, backend=backend, initial_estimate=start, initial_sigma_xy=0.02,
                     initial_sigma_yaw=0.02)
    tmp = None
    if out_dir is None:
        tmp = tempfile.mkdtemp(prefix="explore-")
        out = Path(tmp) / "map"
    else:
        out = Path(out_dir)
    wall0 = time.perf_counter()
    stack = RobotStack(config)
    truth_log: list[tuple[float, float, float]] = []
    t_log: list[float] = []
    goals: list[Pose2D] = []
    outcome, reason = "", ""
    built = None
    nodes = np.zeros((0, 4))
    try:
        stack.handle(ri.StartExploration(command_id=1, time_limit_s=time_limit_s))
        t0 = stack.now
        last_goal = None
        while True:
            stack.tick()
            now = stack.now
            truth = stack.sim_truth()
            truth_log.append(truth.as_tuple())
            t_log.append(now)
            if stack.sim_collision():
                outcome, reason = "collision", f"footprint touched the world at t={now - t0:.1f} s"
                break
            ex = stack.exploration
            g = ex.explorer.goal
            if g is not None and g is not last_goal:
                goals.append(g)
                last_goal = g
            if not ex.active and stack.nav_state not in ACTIVE:
                outcome, reason = ex.outcome, ex.reason
                break
            if now - t0 > time_limit_s + MARGIN_S:
                outcome, reason = "time_limit", f"still driving {MARGIN_S:g} s after the time limit"
                stack.handle(ri.StopExploration())
                break
        duration = stack.now - t0
        live = stack.live_mapper
        stats = live.stats() if live is not None else {"scans": 0, "nodes": 0, "loop_closures": 0}
        explorer = stack.exploration.explorer
        history = list(stack.exploration.history)
        if stack.nav_state in ACTIVE:
            stack.handle(ri.CancelNavigation())
        try:
            stack.handle(ri.StopMapping(command_id=2, out_dir=str(out)))
        except ValueError as exc:
            if outcome != "collision":
                outcome, reason = "not_saved", f"{outcome}: {reason}; the map was not saved: {exc}"
        else:
            built = load_map(out / "map.yaml").grid
            nodes = read_trajectory(out / "trajectory.tsv")
    finally:
        stack.close()
    times = np.asarray(t_log)
    truth_a = np.asarray(truth_log, dtype=float).reshape(-1, 3)
    polys = [World._obstacle_polygon(o, bundle.grid.resolution) for o in world_obstacles(config)]
    truth_grid = map_score.true_world_grid(bundle.grid, polys)
    align = {"dx": math.nan, "dy": math.nan, "dyaw_deg": math.nan}
    if built is not None:
        ref = _truth_at(times, truth_a, nodes[:, 0])
        ate = map_score.ate_rmse(nodes[:, 1:3], ref)
        ate_frame = float(np.sqrt(np.mean(np.sum((nodes[:, 1:3] - ref) ** 2, axis=1))))
        moved = map_score.rigid_transform(nodes[:, 1:3], ref) if len(nodes) >= 3 else Pose2D()
        align = {"dx": moved.x, "dy": moved.y, "dyaw_deg": math.degrees(moved.yaw)}
        aligned = OccupancyGrid(built.data, built.resolution, moved.compose(built.origin))
        if tmp is None:  # what teaching the stations on the new map amounts to, for `sim run --robot-map`
            (out / "map.yaml").with_suffix(FRAME_SUFFIX).write_text(
                "# simulation only: this map's frame in the true world (the rigid alignment of the\n"
                "# trajectory to the truth); `forklift sim run --robot-map` gives goals in this frame\n"
                + yaml.safe_dump({"x": moved.x, "y": moved.y, "yaw": moved.yaw}))
        score = map_score.score_map(aligned, truth_grid, start)
        frame_score = map_score.score_map(built, truth_grid, start)
    else:
        score = map_score.MapScore(0.0, 0.0, 0.0, 0.0, float(np.count_nonzero(
            map_score.reachable_free(truth_grid, start)) * bundle.grid.resolution**2), 0.0)
        frame_score = score
        ate = ate_frame = math.nan
    steps = np.diff(truth_a[:, :2], axis=0) if len(truth_a) > 1 else np.zeros((0, 2))
    result = ExploreResult(
        scenario=scenario.name, seed=seed, backend=backend, outcome=outcome, reason=reason,
        coverage=score.coverage, occupied_f1=score.occupied_f1,
        occupied_precision=score.occupied_precision, occupied_recall=score.occupied_recall,
        ate_rmse_m=ate, coverage_in_frame=frame_score.coverage, occupied_f1_in_frame=frame_score.occupied_f1,
        ate_in_frame_m=ate_frame, alignment={k: round(v, 4) for k, v in align.items()},
        collisions=int(outcome == "collision"), duration_s=duration,
        wall_time_s=time.perf_counter() - wall0, goals=explorer.goals,
        goals_failed=len(explorer.blacklist), scans=int(stats["scans"]), nodes=int(stats["nodes"]),
        loop_closures=int(stats["loop_closures"]),
        path_length_m=float(np.hypot(steps[:, 0], steps[:, 1]).sum()),
        true_free_m2=score.true_free_m2, built_free_m2=score.built_free_m2,
        map_yaml="" if tmp is not None or built is None else str(out / "map.yaml"))
    if tmp is not None:
        shutil.rmtree(tmp, ignore_errors=True)
    return ExploreRecord(scenario, result, truth_a, times, built, nodes[:, 1:], goals, history, truth_grid)


def plot_exploration(record: ExploreRecord, path: str | Path) -> Path:
    """One PNG: the true world (left) and the built map (right), the true path (red), the
    view poses chosen (blue arrows; failed ones crossed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from robot.scenario.plots import _extent, _map_image, save_figure

    r = record.result
    fig, axes = plt.subplots(1, 2, figsize=(14, 6), dpi=100)
    for ax, grid, title in ((axes[0], record.truth_grid, "true world"),
                            (axes[1], record.built, f"built: coverage {r.coverage * 100:.1f} %, "
                                                    f"occupied F1 {r.occupied_f1:.3f}")):
        if grid is None:
            ax.set_title(f"{title}: none")
            continue
        ax.imshow(_map_image(grid), cmap="gray", vmin=0, vmax=1, origin="lower", extent=_extent(grid),
                  interpolation="nearest")
        ax.plot(record.truth[:, 0], record.truth[:, 1], "-", color="tab:red", lw=0.8, label="true path")
        for _t, g, _why, end, _reason in record.history:
            ok = end in ("succeeded", "seen", "")
            ax.arrow(g.x, g.y, 0.4 * math.cos(g.yaw), 0.4 * math.sin(g.yaw), color="tab:blue" if ok
                     else "tab:orange", width=0.03, head_width=0.15, length_includes_head=True)
            if not ok:
                ax.plot(g.x, g.y, "x", color="tab:orange", ms=8)
        ax.set_title(title)
        ax.set_aspect("equal")
    fig.suptitle(f"{r.scenario}: {r.outcome}, {r.duration_s:.0f} s, {r.goals} goals, ATE "
                 f"{r.ate_rmse_m * 100:.1f} cm, {r.collisions} collisions")
    return save_figure(fig, path)
