"""The navigator in closed loop with the simulated forklift (ground truth).

Set-up of every run: ``ForkliftSimulator`` (drive models, tricycle body with slip, SICK laser ray
cast against the TRUE world) stepped by a ``SteppedClock`` at 20 Hz control; the navigator gets
the drives' feedback through the direct drive train, the laser scans, and the simulator's TRUE
pose as ``pose_map`` (no AMCL in the loop: closing the loop with AMCL is the runtime's test).
Tests where scans play no role run without the laser (faster); then the costmap is the map.
All final errors are measured on the TRUE pose; "no collision" is the simulator's own footprint
check against the true world. Planning is synchronous (deterministic) unless a test says so.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path as FsPath

import numpy as np
import pytest

from robot.geometry import Pose2D, wrap_angle
from robot.grid import OCCUPIED, OccupancyGrid
from robot.kinematics import wheel_to_twist
from robot.mapfile import load_map
from robot.nav.collision_monitor import CollisionMonitor
from robot.nav.costmap import Costmap, CostmapConfig
from robot.nav.navigator import Navigator, NavigatorConfig, WallHaloFilter
from robot.nav.planners import make_planner
from robot.navstate import NavState
from robot.params import DEFAULT_PARAMS
from robot.runtime.clock import SteppedClock
from robot.sim.simulator import ForkliftSimulator
from robot.sim.world import Box, World, make_hall_grid

pytestmark = pytest.mark.integration

MAPS = FsPath(__file__).resolve().parents[1] / "maps"
DT = 0.05


def corridor_grid() -> OccupancyGrid:
    """A 10 m x 2.4 m corridor (walls 0.1 m) from x = -1 to 9, centred on y = 0."""
    grid = OccupancyGrid.empty(10.0, 2.4, 0.05, origin=Pose2D(-1.0, -1.2, 0.0))
    for y0, y1 in ((-1.2, -1.1), (1.1, 1.2)):
        grid.fill_polygon(np.array([[-1, y0], [9, y0], [9, y1], [-1, y1]]), OCCUPIED)
    for x0, x1 in ((-1.0, -0.9), (8.9, 9.0)):
        grid.fill_polygon(np.array([[x0, -1.2], [x1, -1.2], [x1, 1.2], [x0, 1.2]]), OCCUPIED)
    return grid


class Run:
    """Closed loop: simulator + navigator; ``hook(run)`` may act on the navigator every cycle."""

    def __init__(self, world_map, start: Pose2D, *, obstacles=(), controller: str = "rpp",
                 config: NavigatorConfig | None = None, monitor=None, planner="lattice",
                 costmap=None, laser: bool = True) -> None:
        grid = getattr(world_map, "grid", world_map)
        self.sim = ForkliftSimulator(World(grid, list(obstacles)), start_pose=start, depth=False, laser=laser)
        self.clock = SteppedClock(0.005)
        self.sim.attach(self.clock)
        self.drv = self.sim.make_direct_drivetrain(clock=self.clock)
        self.nav = Navigator(self.sim.params, world_map, planner=planner, controller=controller,
                             config=config or NavigatorConfig(synchronous=True), collision_monitor=monitor,
                             costmap=costmap)
        self.trace: list[tuple] = []
        self.outputs: list = []
        self.localized = True
        self.estop = False

    def go(self, goal: Pose2D, t_max: float, hook: Callable[[Run], None] | None = None,
           docking: bool = False, **tol: float) -> str:
        self.goal = goal
        self.nav.set_goal(goal, docking=docking, **tol)
        t_end = self.clock.now() + t_max
        while self.clock.now() < t_end:
            if hook is not None:
                hook(self)
            fb = self.drv.feedback()
            v, w = wheel_to_twist(fb.wheel_speed_mps, fb.steering_angle_rad)
            scan = self.sim.latest_scan("laser") if "laser" in self.sim.sensors else None
            out = self.nav.update(self.clock.now(), self.sim.ground_truth(), v, w, fb.steering_angle_rad,
                                  scan, localized=self.localized, estop=self.estop)
            p = self.sim.ground_truth()
            self.trace.append((self.clock.now(), p.x, p.y, p.yaw, fb.wheel_speed_mps, fb.steering_angle_rad,
                               out.wheel_speed))
            self.outputs.append(out)
            if out.state in (NavState.SUCCEEDED, NavState.ABORTED, NavState.CANCELED):
                break
            self.drv.command(out.wheel_speed, out.steering_rad)
            self.clock.sleep(DT)
        return self.nav.state

    @property
    def t(self) -> float:
        return self.clock.now()

    def errors(self) -> tuple[float, float]:
        p = self.sim.ground_truth()
        return p.distance_to(self.goal), abs(wrap_angle(p.yaw - self.goal.yaw))

    def tr(self) -> np.ndarray:
        return np.array(self.trace, dtype=float)


@pytest.mark.parametrize("controller", ["rpp", "dwa", "mppi"])
def test_straight_corridor(controller: str) -> None:
    """6 m down a 2.2 m corridor: succeeded, within 5 cm / 2 deg of the goal, no contact.

    No laser here (the costmap is the map): the corridor is about tracking, not perception.
    """
    run = Run(corridor_grid(), Pose2D(0.0, 0.0, 0.0), controller=controller, laser=False)
    assert run.go(Pose2D(6.0, 0.2, 0.0), t_max=40.0) == NavState.SUCCEEDED
    dxy, dyaw = run.errors()
    assert dxy < 0.05 and dyaw < math.radians(2.0)
    assert not run.sim.ever_collided
    assert run.nav.recoveries_used == 0


@pytest.mark.parametrize("controller", ["rpp", "dwa"])
def test_turn_that_needs_reversing(controller: str) -> None:
    """Thesis 6.2.1.5 on the tracked room map: forks first in a dead-end lane too narrow to pivot.

    The robot has to back out before it can turn north; the goal is met within 5 cm / 2 deg
    (tighter than the scenario's 10 cm), it really drove in reverse, and it touched nothing.
    """
    bundle = load_map(MAPS / "test_room.yaml")
    run = Run(bundle, Pose2D(-0.1, -1.35, math.pi), controller=controller)
    assert run.go(Pose2D(2.9, 1.2, math.pi / 2), t_max=60.0) == NavState.SUCCEEDED
    dxy, dyaw = run.errors()
    assert dxy < 0.05 and dyaw < math.radians(2.0)
    assert not run.sim.ever_collided
    tr = run.tr()
    assert np.min(tr[:, 4]) < -0.1  # reversed (measured wheel speed)
    path = run.nav.global_path
    assert path is not None and (path.cusps >= 1 or np.any(path.poses[1:, 3] < 0))


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["rpp", "dwa"])
def test_door_challenge_90cm_at_an_acute_angle(controller: str) -> None:
    """Thesis 6.2.1.2 on the institute floor: corridor to the lab through the 90 cm door.

    The thesis' best combination (SBPL lattice + DWA) managed 6 of 8; here lattice + rpp / dwa
    must get through without touching the door frame and stop within 5 cm / 2 deg.
    """
    bundle = load_map(MAPS / "institute_floor.yaml")
    run = Run(bundle, Pose2D(8.5, 1.3, math.pi), controller=controller)
    assert run.go(bundle.station("lab_goal"), t_max=90.0) == NavState.SUCCEEDED
    dxy, dyaw = run.errors()
    assert dxy < 0.05 and dyaw < math.radians(2.0)
    assert not run.sim.ever_collided


def test_a_goal_given_before_the_first_scan_waits_for_it() -> None:
    """Right after start-up no scan has reached the costmap yet: the navigator waits for one, so
    the first plan already goes around the box the map does not have (no replan needed)."""
    grid = make_hall_grid(0.05)
    box = Box(3.2, 0.0, 0.0, 0.4, 1.2)
    run = Run(grid, Pose2D(0.0, 0.0, 0.0), obstacles=[box])
    plans: list = []

    def first_plan(r: Run) -> None:
        if not plans and r.nav.global_path is not None:
            plans.append(r.nav.global_path.poses)

    assert run.go(Pose2D(6.0, 0.0, 0.0), t_max=90.0, hook=first_plan) == NavState.SUCCEEDED
    assert not run.sim.ever_collided
    first = plans[0]
    beside = np.abs(first[:, 0] - 3.2) < 0.3
    assert np.abs(first[beside, 1]).min() > 0.6  # around the box's end, not through it


@pytest.mark.parametrize("controller", ["rpp", "dwa", "mppi"])
def test_goal_behind_a_box_that_is_not_on_the_map(controller: str) -> None:
    """A 1.2 m wide box stands on the straight line to the goal but not on the map.

    The first plan is made blind (no wait for a scan) and goes straight through it; the laser
    puts it in the costmap, the navigator sees the plan ahead blocked and replans around it
    (DWA and MPPI would otherwise try to squeeze past on their own) and reaches the goal
    without touching it.
    """
    grid = make_hall_grid(0.05)
    box = Box(3.2, 0.0, 0.0, 0.4, 1.2)
    run = Run(grid, Pose2D(0.0, 0.0, 0.0), obstacles=[box], controller=controller,
              config=NavigatorConfig(synchronous=True, first_scan_wait_s=0.0))
    assert run.go(Pose2D(6.0, 0.0, 0.0), t_max=90.0) == NavState.SUCCEEDED
    assert not run.sim.ever_collided
    assert run.nav.replans >= 1
    dxy, dyaw = run.errors()
    assert dxy < 0.05 and dyaw < math.radians(2.0)
    final = run.nav.global_path.poses
    poly = box.polygon()
    assert not np.any((final[:, 0] > poly[:, 0].min()) & (final[:, 0] < poly[:, 0].max())
                      & (np.abs(final[:, 1]) < 0.6))  # the final plan avoids the box


def test_docking_pose_reached_within_5cm_and_2deg() -> None:
    """Service station, van bay 2: the final docking approach (straight, slow, no overshoot)."""
    bundle = load_map(MAPS / "service_station.yaml")
    start = bundle.station("bay_2")
    dock = bundle.station("bay_2_dock")
    run = Run(bundle, start)
    state = run.go(dock, t_max=60.0, docking=True, xy_tol=0.05, yaw_tol=math.radians(2.0))
    assert state == NavState.SUCCEEDED
    dxy, dyaw = run.errors()
    assert dxy < 0.05 and dyaw < math.radians(2.0)
    assert not run.sim.ever_collided
    tr = run.tr()
    along = (tr[:, 1] - dock.x) * math.cos(dock.yaw) + (tr[:, 2] - dock.y) * math.sin(dock.yaw)
    assert along.max() < 0.01  # never beyond the dock by more than 1 cm
    near = along > -0.5
    assert np.max(np.abs(tr[near, 4])) <= run.nav.controller.cfg["docking_speed"] + 0.02


def test_pause_resume_and_cancel() -> None:
    """Pause stops the robot and holds it; resume finishes the goal; cancel stops for good."""
    run = Run(corridor_grid(), Pose2D(0.0, 0.0, 0.0), laser=False)
    marks: dict[str, float] = {}

    def hook(r: Run) -> None:
        if "paused" not in marks and r.t >= 4.0:
            r.nav.pause()
            marks["paused"] = r.t
        if "paused" in marks and "resumed" not in marks and r.t >= marks["paused"] + 3.0:
            marks["held_x"] = r.sim.ground_truth().x
            r.nav.resume()
            marks["resumed"] = r.t

    assert run.go(Pose2D(6.0, 0.0, 0.0), t_max=60.0, hook=hook) == NavState.SUCCEEDED
    tr = run.tr()
    t = tr[:, 0]
    during = (t > marks["paused"]) & (t < marks["resumed"])
    states = [o.state for o, m in zip(run.outputs, during, strict=True) if m]
    assert all(s == NavState.PAUSED for s in states)
    assert all(o.wheel_speed == 0.0 for o, m in zip(run.outputs, during, strict=True) if m)
    held = (t > marks["paused"] + 1.5) & (t < marks["resumed"])
    assert np.ptp(tr[held, 1]) < 0.005  # standing while paused
    assert abs(tr[held, 4]).max() < 0.01
    assert run.errors()[0] < 0.05

    run2 = Run(corridor_grid(), Pose2D(0.0, 0.0, 0.0), laser=False)

    def cancel_at_3s(r: Run) -> None:
        if r.t >= 3.0 and r.nav.state not in (NavState.CANCELED,):
            r.nav.cancel()

    assert run2.go(Pose2D(6.0, 0.0, 0.0), t_max=20.0, hook=cancel_at_3s) == NavState.CANCELED
    assert run2.outputs[-1].wheel_speed == 0.0
    assert run2.sim.ground_truth().x < 3.0


def test_estop_wins_over_everything() -> None:
    """While the e-stop is held every output is zero and the robot stops; afterwards it finishes."""
    run = Run(corridor_grid(), Pose2D(0.0, 0.0, 0.0), laser=False)

    def hook(r: Run) -> None:
        r.estop = 3.0 <= r.t < 6.0

    assert run.go(Pose2D(6.0, 0.0, 0.0), t_max=60.0, hook=hook) == NavState.SUCCEEDED
    tr = run.tr()
    held = (tr[:, 0] >= 3.0) & (tr[:, 0] < 6.0)
    assert all(o.wheel_speed == 0.0 for o, m in zip(run.outputs, held, strict=True) if m)
    late = (tr[:, 0] >= 5.0) & (tr[:, 0] < 6.0)
    assert np.abs(tr[late, 4]).max() < 0.01  # standing by the end of the hold
    assert run.errors()[0] < 0.05


def test_collision_monitor_stops_for_a_sudden_obstacle() -> None:
    """A box appears 1.2 m ahead of the moving robot; the costmap here marks nothing (its
    obstacle range is 1 cm), so only the collision monitor sees it: it brakes, no contact, and
    when it keeps holding the robot the navigator gives up with "collision risk"."""
    grid = corridor_grid()
    blind = Costmap(grid, config=CostmapConfig(obstacle_max_range_m=0.01))
    run = Run(grid, Pose2D(0.0, 0.0, 0.0), monitor=CollisionMonitor(), costmap=blind,
              config=NavigatorConfig(synchronous=True, max_recoveries=0, monitor_stop_abort_s=2.0))
    box = {}

    def hook(r: Run) -> None:
        p = r.sim.ground_truth()
        if not box and p.x > 2.0:
            box["x"] = p.x + r.sim.params.tine_x_m[1] + 1.2
            r.sim.world.add_obstacle(Box(box["x"] + 0.1, 0.0, 0.0, 0.2, 2.0))

    assert run.go(Pose2D(7.0, 0.0, 0.0), t_max=30.0, hook=hook) == NavState.ABORTED
    assert run.nav.reason.startswith("collision risk")
    assert not run.sim.ever_collided
    assert not blind.lethal_mask()[grid.world_to_cell(box["x"] + 0.1, 0.0)[::-1]]  # costmap never saw it
    actions = [str(o.info.get("monitor")) for o in run.outputs if "monitor" in o.info]
    assert "stop" in actions
    tip = run.sim.ground_truth().x + run.sim.params.tine_x_m[1]
    assert tip < box["x"]


def test_unreachable_goal_aborts_with_no_plan_after_bounded_recoveries() -> None:
    cfg = NavigatorConfig(synchronous=True, max_recoveries=2, wait_s=0.5)
    run = Run(corridor_grid(), Pose2D(0.0, 0.0, 0.0), config=cfg, laser=False)
    assert run.go(Pose2D(3.0, 1.15, 0.0), t_max=20.0) == NavState.ABORTED  # inside the wall
    assert run.nav.reason.startswith("no plan")
    assert run.nav.recoveries_used == 2
    assert not run.sim.ever_collided


def test_localization_lost_aborts() -> None:
    run = Run(corridor_grid(), Pose2D(0.0, 0.0, 0.0), laser=False)

    def hook(r: Run) -> None:
        r.localized = r.t < 2.0

    assert run.go(Pose2D(6.0, 0.0, 0.0), t_max=20.0, hook=hook) == NavState.ABORTED
    assert run.nav.reason == "localization lost"
    lost = run.tr()[:, 0] >= 2.0
    assert all(o.wheel_speed == 0.0 for o, m in zip(run.outputs, lost, strict=True) if m)


class SlowPlanner:
    """The real lattice planner behind a fixed extra delay (stands in for a hard problem)."""

    def __init__(self, delay_s: float) -> None:
        self.inner = make_planner("lattice")
        self.delay_s = delay_s
        self.calls = 0

    def plan(self, start, goal, world, **kw):
        self.calls += 1
        time.sleep(self.delay_s)
        return self.inner.plan(start, goal, world, **kw)


def test_planning_in_the_worker_does_not_block_the_loop() -> None:
    """Async mode: while the worker plans, update() keeps answering 'planning' with zero speed."""
    planner = SlowPlanner(0.3)
    run = Run(corridor_grid(), Pose2D(0.0, 0.0, 0.0), planner=planner,
              config=NavigatorConfig(synchronous=False, plan_budget_s=5.0), laser=False)

    def pace(r: Run) -> None:
        time.sleep(0.01)  # let the worker run; the loop itself keeps cycling

    state = run.go(Pose2D(4.0, 0.0, 0.0), t_max=60.0, hook=pace)
    run.nav.close()
    assert state == NavState.SUCCEEDED
    planning = [o for o in run.outputs if o.state == NavState.PLANNING]
    assert len(planning) >= 5  # several control cycles passed during the first plan
    assert all(o.wheel_speed == 0.0 for o in planning)


def test_a_plan_over_budget_is_abandoned_with_a_reason() -> None:
    planner = SlowPlanner(1.5)
    cfg = NavigatorConfig(synchronous=False, plan_budget_s=0.2, max_recoveries=0)
    run = Run(corridor_grid(), Pose2D(0.0, 0.0, 0.0), planner=planner, config=cfg, laser=False)

    def pace(r: Run) -> None:
        time.sleep(0.02)

    assert run.go(Pose2D(4.0, 0.0, 0.0), t_max=30.0, hook=pace) == NavState.ABORTED
    run.nav.close()
    assert "longer than" in run.nav.reason


class ClockRecordingPlanner:
    """The lattice planner, noting which clock measures its time budget."""

    def __init__(self) -> None:
        self.inner = make_planner("lattice")
        self.clocks: list = []

    def plan(self, start, goal, world, **kw):
        self.clocks.append(kw.get("clock"))
        return self.inner.plan(start, goal, world, **kw)


def test_synchronous_plans_are_budgeted_in_cpu_time_not_wall_time() -> None:
    """On a stepped clock (simulation, evaluation) a loaded machine must not make a plan "take too
    long": the budget counts the planning thread's CPU time, which a pause (the thread descheduled)
    does not advance; the same seed then gives the same trial whatever else runs."""
    planner = ClockRecordingPlanner()
    run = Run(corridor_grid(), Pose2D(0.0, 0.0, 0.0), planner=planner, laser=False)
    assert run.go(Pose2D(4.0, 0.0, 0.0), t_max=30.0) == NavState.SUCCEEDED
    assert planner.clocks and all(c is not None for c in planner.clocks)
    clock = planner.clocks[0]
    t0 = clock()
    time.sleep(0.3)
    assert clock() - t0 < 0.1


def test_bad_input_is_refused() -> None:
    with pytest.raises(ValueError, match="OccupancyGrid"):
        Navigator(DEFAULT_PARAMS, "map")
    nav = Navigator(DEFAULT_PARAMS, corridor_grid(), config=NavigatorConfig(synchronous=True))
    with pytest.raises(ValueError, match="finite Pose2D"):
        nav.set_goal(Pose2D(math.inf, 0, 0))
    with pytest.raises(ValueError, match="tolerances"):
        nav.set_goal(Pose2D(1, 0, 0), xy_tol=0.0)
    with pytest.raises(ValueError, match="not finite"):
        nav.update(0.0, Pose2D(math.nan, 0, 0), 0, 0, 0)
    with pytest.raises(ValueError, match="plan_budget_s"):
        NavigatorConfig(plan_budget_s=0.0)
    with pytest.raises(ValueError, match="unknown controller"):
        Navigator(DEFAULT_PARAMS, corridor_grid(), controller="teb")


def test_wall_halo_filter_drops_marks_on_walls_only() -> None:
    """Marks one cell in front of a mapped wall are dropped; a box in the open stays; the window
    view agrees with the full view."""
    grid = corridor_grid()
    cm = Costmap(grid)
    wall_face = np.array([[x, -1.08] for x in np.arange(1.0, 3.0, 0.05)])  # cell next to the wall
    box = np.array([[4.0 + dx, 0.0 + dy] for dx in (0.0, 0.05) for dy in (0.0, 0.05)])
    cm.mark_points(np.vstack([wall_face, box]), 0.0)
    view = WallHaloFilter(cm, grid, 1)
    full = view.lethal_mask()
    col, row = grid.world_to_cell(wall_face[:, 0], wall_face[:, 1])
    assert cm.lethal_mask()[row, col].all() and not full[row, col].any()
    col, row = grid.world_to_cell(box[:, 0], box[:, 1])
    assert full[row, col].all()
    win = view.window((3.5, 0.0), 3.0)
    g = OccupancyGrid(np.zeros(win.lethal.shape, np.int8), win.resolution, win.origin)
    cc, rr = np.meshgrid(np.arange(g.width), np.arange(g.height))
    wx, wy = g.cell_to_world(cc, rr)
    fc, fr = grid.world_to_cell(wx, wy)
    inside = grid.in_bounds(fc, fr)
    np.testing.assert_array_equal(win.lethal[inside], full[fr[inside], fc[inside]])


def test_scans_go_to_the_costmap_only_when_marking_is_allowed() -> None:
    """With an uncertain pose the stack passes mark_obstacles=False: the scan reaches the
    collision monitor (it still stops the robot) but paints nothing into the costmap."""
    from robot.nav.collision_monitor import CollisionMonitor

    grid = make_hall_grid(0.05)
    box = Box(1.3, 0.0, 0.0, 0.4, 1.2)  # 0.4 m ahead of the fork tips
    run = Run(grid, Pose2D(0.0, 0.0, 0.0), obstacles=[box], monitor=CollisionMonitor())
    run.nav.set_goal(Pose2D(6.0, 0.0, 0.0))
    run.sim.step(0.0, 0.05)
    scan = run.sim.latest_scan("laser")
    assert scan is not None
    out = run.nav.update(0.1, run.sim.ground_truth(), 0.0, 0.0, 0.0, scan, mark_obstacles=False)
    assert not np.asarray(run.nav.costmap.obstacles).any()
    assert run.nav.monitor.limit(0.5, 0.0, scan, scan.stamp).action != "none"  # it sees the box
    assert out.state == "planning"
    run.nav.update(0.15, run.sim.ground_truth(), 0.0, 0.0, 0.0, scan, mark_obstacles=True)
    assert np.asarray(run.nav.costmap.obstacles).any()
