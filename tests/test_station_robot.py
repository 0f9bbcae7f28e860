"""The robot side of the battery-exchange station (issue 13): packs in the simulated world, the load
sensed over CANopen, the loaded footprint and speed cap, lift homing, pick and place in a rack slot.

Every claim about the world is judged by the simulator's ground truth (pack poses, the true body
speed, the true collision flag), never by the robot's own estimate; the load is judged by the robot
from the lift drive's current read over CANopen, never from simulator truth.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from robot.can.bus import CanBusConfig
from robot.can.drivetrain import CanDriveTrain
from robot.can.master import DriveMaster, MasterConfig
from robot.footprint import footprint_parts
from robot.geometry import Pose2D
from robot.grid import OccupancyGrid, points_in_polygon
from robot.load import LoadDetector
from robot.mapfile import load_map
from robot.messages import LaserScan
from robot.nav.collision_monitor import CollisionMonitor, CollisionMonitorConfig
from robot.nav.navigator import Navigator, NavigatorConfig
from robot.params import DEFAULT_PARAMS
from robot.payload import (
    CARRY_HEIGHT_M,
    ENGAGE_HEIGHT_M,
    PACK_CENTRE_X_M,
    loaded_params,
    pack_face_offset,
    pack_polygon,
    pack_pose_for_dock,
)
from robot.runtime import interface as ri
from robot.runtime.clock import SteppedClock
from robot.runtime.config import RuntimeConfig
from robot.runtime.simbuild import build_simulation
from robot.runtime.stack import RobotStack
from robot.scenario.metrics import WindowTopSpeed
from robot.sim.canopen_drives import start_simulated_drives
from robot.sim.packs import PackRefused
from robot.sim.world import World, _polygons_overlap

MAP = str(Path(__file__).resolve().parents[1] / "maps" / "service_station.yaml")
BUNDLE = load_map(MAP)
SLOTS = [n for n in BUNDLE.stations if n.startswith(("rack_", "shelf_")) and not n.endswith("_entry")]
DOCKS = SLOTS + [n for n in BUNDLE.stations if n.startswith("bay_") and n.endswith("_dock")]


def approach_of(dock: str) -> str:
    return dock[:-len("_dock")] if dock.endswith("_dock") else f"{dock}_entry"


# --- geometry of the service station ----------------------------------------------------------
def test_every_station_holds_a_pack_and_its_docking_approach_is_drivable():
    """For every rack, shelf and bay dock: the pack at ``pack_pose_for_dock`` lies in free space, the
    docked chassis clears walls and pack, and the straight approach from the entry/bay pose is free
    for the empty and for the loaded footprint (truth world, exact polygon tests)."""
    world = World(BUNDLE.grid)
    assert len(SLOTS) == 7 and len(DOCKS) == 10
    for name in DOCKS:
        dock, entry = BUNDLE.station(name), BUNDLE.station(approach_of(name))
        pack = pack_polygon(pack_pose_for_dock(dock))
        assert not world.polygon_hits(pack), f"{name}: the pack overlaps a wall"
        chassis = dock.transform_points(footprint_parts()[0])
        assert not _polygons_overlap(chassis, pack), f"{name}: the docked chassis touches the pack"
        assert abs(math.remainder(entry.yaw - dock.yaw, 2 * math.pi)) < 1e-6
        for params in (DEFAULT_PARAMS, loaded_params()):
            for f in np.linspace(0.0, 1.0, 41):
                p = Pose2D(entry.x + f * (dock.x - entry.x), entry.y + f * (dock.y - entry.y), dock.yaw)
                assert not world.in_collision(p, params), f"{name}: approach blocked at {p}"


# --- the pack world (simulator level, direct drives) ---------------------------------------------
@pytest.fixture
def sim_at_rack():
    """The simulated forklift docked at rack_1 with a pack in the slot (direct drive backend)."""
    dock = BUNDLE.station("rack_1")
    handles = build_simulation(RuntimeConfig(MAP, sim=True, sim_speed=None, backend="direct", seed=2,
                                             start_pose=dock, sim_noise=False), BUNDLE)
    handles.simulator.spawn_pack("A", pack_pose_for_dock(dock))
    yield handles
    handles.close()


def advance(handles, seconds: float, speed: float | None = None) -> None:
    for _ in range(round(seconds / 0.05)):
        if speed is not None:
            handles.drivetrain.command(speed, 0.0)
        handles.clock.sleep(0.05)


def test_spawn_and_remove_refusals(sim_at_rack):
    sim = sim_at_rack.simulator
    free = Pose2D(3.0, 5.0, 0.0)
    with pytest.raises(PackRefused, match="already exists"):
        sim.spawn_pack("A", free)
    with pytest.raises(PackRefused, match="overlap pack 'A'"):
        sim.spawn_pack("B", pack_pose_for_dock(BUNDLE.station("rack_1"), PACK_CENTRE_X_M + 0.3))
    with pytest.raises(PackRefused, match="wall"):
        sim.spawn_pack("B", Pose2D(4.5, 0.1, 0.0))
    with pytest.raises(PackRefused, match="robot"):  # onto the chassis
        sim.spawn_pack("B", pack_pose_for_dock(BUNDLE.station("rack_1"), -0.45))
    with pytest.raises(PackRefused, match="no pack"):
        sim.remove_pack("nope")
    sim.spawn_pack("B", free)
    assert {s.pack_id for s in sim_at_rack.pack_states()} == {"A", "B"}
    laser = sim.sensors["laser"]
    seen = Pose2D(3.0 - 1.0 - PACK_CENTRE_X_M, 5.0, 0.0)  # base_link 1 m before the pack, facing it
    ahead = len(laser.beam_angles) // 2
    assert laser.true_ranges(seen)[ahead] == pytest.approx(1.0 - 0.27 + PACK_CENTRE_X_M - 0.12), \
        "the laser sees the pack's face exactly"
    sim.remove_pack("B")
    assert [s.pack_id for s in sim_at_rack.pack_states()] == ["A"]
    assert laser.true_ranges(seen)[ahead] > 2.0


def test_a_pack_rides_with_its_offset_and_stays_where_it_is_set_down(sim_at_rack):
    h = sim_at_rack
    sim = h.simulator
    start = sim.ground_truth()
    sim.remove_pack("A")  # put it 1.5 cm to the side and 1 deg turned: it must ride so, not snap
    off = Pose2D(PACK_CENTRE_X_M, 0.015, math.radians(1.0))
    sim.spawn_pack("A", start.compose(off))
    h.drivetrain.command_lift(ENGAGE_HEIGHT_M - 0.01)  # tines under it, not yet bearing it
    advance(h, 1.0)
    assert not h.pack_states()[0].on_forks and sim.lift.load_kg == 0.0
    h.drivetrain.command_lift(CARRY_HEIGHT_M)
    advance(h, 2.5)
    picked = h.pack_states()[0]
    assert picked.on_forks and sim.lift.load_kg == 600.0
    offset = picked.pose.relative_to(sim.ground_truth())
    assert offset.distance_to(off) < 1e-6 and offset.yaw == pytest.approx(off.yaw, abs=1e-6)
    advance(h, 3.0, speed=-0.2)  # back out of the slot with it
    h.drivetrain.command(0.0, 0.0)
    advance(h, 0.5)
    robot = sim.ground_truth()
    assert robot.distance_to(start) > 0.5
    riding = h.pack_states()[0].pose
    assert riding.distance_to(robot.compose(offset)) < 1e-9, "a riding pack keeps its pick offset"
    assert not sim.ever_collided
    h.drivetrain.command_lift(0.0)
    advance(h, 2.5)
    down = h.pack_states()[0]
    assert not down.on_forks and sim.lift.load_kg == 0.0
    set_down_at = sim.ground_truth().compose(offset)
    assert down.pose.distance_to(set_down_at) < 1e-5, "set down exactly where the forks held it"
    assert down.pose.distance_to(riding) < 1e-4
    advance(h, 3.0, speed=-0.2)  # drive away: it stays
    assert h.pack_states()[0].pose == down.pose
    assert not sim.ever_collided


def test_contact_rules_chassis_tines_and_carried_pack(sim_at_rack):
    h = sim_at_rack
    sim = h.simulator
    assert not sim.in_collision, "tines under a pack on its stand, lift low: no contact"
    sim.remove_pack("A")
    here = BUNDLE.station("start")  # open floor
    sim.body.teleport(here)
    # a pack whose centre is beside the forks (one tine under its edge): lifting is no pick, the
    # tine lifts into it
    sim.spawn_pack("A", here.compose(Pose2D(PACK_CENTRE_X_M, 0.35, 0.0)))
    advance(h, 0.1)
    assert not sim.in_collision
    h.drivetrain.command_lift(CARRY_HEIGHT_M)
    advance(h, 2.5)
    assert not h.pack_states()[0].on_forks, "a pack whose centre is off the forks is not picked"
    assert sim.in_collision, "a tine lifted into a pack on its stand touches it"
    h.drivetrain.command_lift(0.0)
    advance(h, 2.5)
    assert not sim.in_collision
    # the chassis: backing into a pack 2 cm behind it
    sim.ever_collided = False
    sim.remove_pack("A")
    sim.spawn_pack("C", here.compose(Pose2D(-0.85 - 0.02 - 0.27, 0.0, 0.0)))
    advance(h, 0.1)
    assert not sim.in_collision
    advance(h, 2.0, speed=-0.2)
    assert sim.ever_collided, "the chassis touching a pack is a collision"


def test_lowering_a_pack_onto_another_is_a_fault_and_it_stays_on_the_forks(sim_at_rack):
    h = sim_at_rack
    sim = h.simulator
    h.drivetrain.command_lift(CARRY_HEIGHT_M)
    advance(h, 2.5)
    assert h.pack_states()[0].on_forks
    carried = h.pack_states()[0].pose
    other = Pose2D(carried.x + 0.3, carried.y, carried.yaw)  # under the carried one (it is lifted)
    sim.packs.packs["B"] = type(sim.packs.packs["A"])("B", other)  # a pack the carried one hovers over
    h.drivetrain.command_lift(0.0)
    advance(h, 2.5)
    faults = h.take_pack_faults()
    assert len(faults) == 1 and "cannot be set down" in faults[0] and "'B'" in faults[0]
    a = next(s for s in h.pack_states() if s.pack_id == "A")
    assert a.on_forks and sim.lift.load_kg == 600.0, "the pack stays on the forks"
    assert sim.lift.height_m_true == pytest.approx(ENGAGE_HEIGHT_M, abs=1e-5), "the lift sits on the load"
    assert h.take_pack_faults() == [], "reported once"
    del sim.packs.packs["B"]  # the way clears: now it goes down
    advance(h, 1.0)
    assert not h.pack_states()[0].on_forks and sim.lift.height_m_true == pytest.approx(0.0, abs=1e-6)


# --- load sensing and lift homing over CANopen -------------------------------------------------
def test_lift_homes_on_its_switch_and_its_current_tells_the_load_over_canopen():
    clock = SteppedClock(max_step=0.005)
    drives = start_simulated_drives("station-lift", clock, start_height_m=0.12, seed=4)
    master = DriveMaster(MasterConfig(bus=CanBusConfig(channel="station-lift")), clock)
    try:
        master.start()
        dt = CanDriveTrain(master)
        dt.home()
        assert dt.lift_homing.ok and not dt.lift_homing.started_on_switch
        assert drives.lift.height_m_true == pytest.approx(0.0, abs=1e-4), "homed to the stroke's bottom"
        assert dt.feedback().lift_homed and dt.feedback().lift_height_m == pytest.approx(0.0, abs=1e-4)
        detector = LoadDetector()
        dt.command_lift(CARRY_HEIGHT_M)
        seen = []
        for _ in range(60):  # empty forks: lifting and standing never look like a load
            clock.sleep(0.05)
            fb = dt.feedback()
            seen.append(detector.update(fb.lift_current_a, fb.stamp, fb.ok))
        assert not any(seen) and drives.lift.height_m_true == pytest.approx(CARRY_HEIGHT_M)
        empty_a = dt.feedback().lift_current_a
        drives.lift.load_kg = 600.0  # a pack rests on the forks (the simulator sets this)
        t_on = None
        for _ in range(20):
            clock.sleep(0.05)
            fb = dt.feedback()
            if detector.update(fb.lift_current_a, fb.stamp, fb.ok) and t_on is None:
                t_on = fb.stamp
        loaded_a = dt.feedback().lift_current_a
        assert master.lift.current_a == loaded_a, "the value came in the lift's TPDO"
        assert empty_a == pytest.approx(1.0, abs=0.3) and loaded_a == pytest.approx(6.0, abs=0.3)
        assert t_on is not None and detector.detected
        drives.lift.load_kg = 0.0
        for _ in range(20):
            clock.sleep(0.05)
            fb = dt.feedback()
            detector.update(fb.lift_current_a, fb.stamp, fb.ok)
        assert not detector.detected
        dt.close()
    finally:
        master.close()
        drives.stop()


def test_pack_face_offset_measures_the_back_face_along_the_dock():
    dock = Pose2D(4.5, 1.55, -math.pi / 2)
    face = np.array([[0.135, y] for y in np.linspace(-0.18, 0.18, 15)])  # 5 mm beyond where it should be
    side = np.array([[x, 0.30] for x in np.linspace(0.15, 0.6, 10)])  # the side face is no back face
    assert pack_face_offset(dock.transform_points(np.vstack([face, side])), dock) == pytest.approx(0.005)
    assert pack_face_offset(dock.transform_points(face[:5]), dock) is None, "too few returns"
    assert pack_face_offset(np.zeros((0, 2)), dock) is None


def test_load_detector_hysteresis_and_debounce():
    d = LoadDetector()
    assert not d.update(9.0, 0.0) and not d.update(9.0, 0.1), "a spike shorter than the debounce"
    assert not d.update(3.0, 0.15) and not d.update(9.0, 0.2)
    assert d.update(9.0, 0.45), "above on_a for debounce_s"
    assert d.update(3.0, 0.5) and d.update(3.0, 2.0), "between the thresholds: no change"
    assert d.update(0.0, 2.1, valid=False), "no valid feedback: the judgement holds"
    d.update(1.0, 2.2)
    assert not d.update(1.0, 2.45)


# --- loaded footprint in the collision monitor ------------------------------------------------
def scan_with_points(points: np.ndarray, stamp: float = 0.0) -> LaserScan:
    """A laser scan (laser at x = 0.12 m) whose only returns are the given base_link points (each on
    its own beam: give them more than a beam step apart)."""
    p = DEFAULT_PARAMS
    n = round(p.laser_fov_rad / p.laser_step_rad) + 1
    a0 = -p.laser_fov_rad / 2
    ranges = np.full(n, np.inf)
    for x, y in points:
        ang = math.atan2(y, x - p.laser_x_m)
        i = round((ang - a0) / p.laser_step_rad)
        assert math.isinf(ranges[i]), "two points on one beam"
        ranges[i] = math.hypot(x - p.laser_x_m, y)
    return LaserScan(stamp, a0, p.laser_step_rad, ranges, 0.2, 8.0, Pose2D(p.laser_x_m, 0.0, 0.0))


def test_the_loaded_footprint_stops_where_the_empty_forks_pass():
    # a post just beside the tine tips: clear of the empty forks (tines end at |y| = 0.25, 3 cm
    # margin), inside the pack's width (0.30)
    scan = scan_with_points(np.array([[0.705, 0.29], [0.72, 0.29], [0.735, 0.29]]))
    empty = CollisionMonitor(DEFAULT_PARAMS)
    loaded = CollisionMonitor(loaded_params(),
                              CollisionMonitorConfig(decel_mps2=DEFAULT_PARAMS.loaded_decel_mps2))
    v, _, action = empty.limit(0.3, 0.0, scan, 0.0)
    assert v == pytest.approx(0.3) or (action == "slow" and v > 0)
    v, _, action = loaded.limit(0.3, 0.0, scan, 0.0)
    assert v == 0.0 and action == "stop"
    # the loaded mass brakes less: the same speed needs a longer stop zone
    assert loaded.stop_time(0.3, 0.0) > empty.stop_time(0.3, 0.0)
    ahead = scan_with_points(np.array([[1.05, 0.19], [1.05, 0.20], [1.05, 0.21]]))  # 35 cm before the tines
    assert empty.limit(0.3, 0.0, ahead, 0.0).v > loaded.limit(0.3, 0.0, ahead, 0.0).v


def test_docking_ignores_the_pack_space_only_and_never_before_the_chassis():
    """The pack's space at a docking goal (given as ``ignore``) does not stop the empty forks going
    under the pack; a point just before the chassis front, outside that space, still does."""
    monitor = CollisionMonitor(DEFAULT_PARAMS)
    space = pack_polygon(Pose2D(PACK_CENTRE_X_M, 0.0, 0.0), 0.54 + 0.04, 0.60 + 0.04)  # as the stack grows it
    # the corner of the pack's back face, 5 to 9 cm before the chassis (the laser, 1 to 7 cm from the
    # face, sees only its corners beyond its 0.2 m minimum range)
    face = scan_with_points(np.array([[0.15, 0.26], [0.17, 0.28], [0.19, 0.30]]))
    assert monitor.limit(0.12, 0.0, face, 0.0).v < 0.12, "seen as an obstacle without the exemption"
    assert monitor.limit(0.12, 0.0, face, 0.0, ignore=[space]).v == pytest.approx(0.12)
    # a few mm before the chassis front, beside the tine: outside the pack space
    close = scan_with_points(np.array([[0.103, 0.27], [0.105, 0.285], [0.108, 0.30]]))
    assert monitor.limit(0.12, 0.0, close, 0.0, ignore=[space]).v == 0.0


def test_the_navigator_takes_the_loaded_footprint_and_replans():
    grid = OccupancyGrid.empty(8.0, 4.0, 0.05)
    nav = Navigator(DEFAULT_PARAMS, grid, planner="navfn",
                    config=NavigatorConfig(synchronous=True, first_scan_wait_s=0.0))
    assert nav.costmap.inscribed_radius_m == pytest.approx(0.10)
    nav.set_goal(Pose2D(6.0, 2.0, 0.0))
    start = Pose2D(2.0, 2.0, 0.0)
    nav.update(0.0, start, 0.0, 0.0, 0.0)
    nav.update(0.05, start, 0.0, 0.0, 0.0)
    assert nav.state == "following"
    nav.set_params(loaded_params())
    assert nav.state == "planning" and "footprint" in nav.reason
    assert nav.costmap.inscribed_radius_m == pytest.approx(0.31), "inflation by the loaded footprint"
    assert nav.planner.params.payload_box_m is not None and nav.controller.params.payload_box_m is not None
    nav.update(0.1, start, 0.0, 0.0, 0.0)
    assert nav.state == "following"
    nav.close()


# --- the full stack: pick from a rack slot, carry, place in another ------------------------------
def test_commands_refused_on_hardware_and_for_bad_packs(tmp_path):
    handles = build_simulation(RuntimeConfig(MAP, sim=True, sim_speed=None, backend="direct"), BUNDLE)
    try:
        # a stack given its drives (as on hardware) has no simulated world to put packs into
        stack = RobotStack(RuntimeConfig(MAP, sim=True, sim_speed=None, planner="navfn"),
                           drivetrain=handles.drivetrain, scan_source=handles.scan_source,
                           clock=handles.clock)
        with pytest.raises(ri.CommandRefused) as exc:
            stack.handle(ri.SimSpawnPack("A", Pose2D(3.0, 5.0, 0.0)))
        assert exc.value.code == "not_simulated"
        assert stack.state().sim_packs is None
        stack.navigator.close()
    finally:
        handles.close()


@pytest.mark.integration  # the whole stack on a simulated run
def test_pick_and_place_in_rack_slots_on_the_canopen_stack():
    """Dock forks-first under a pack in rack_1, lift (load sensed over CANopen: loaded mode), carry
    it to rack_2 at the loaded speed cap, dock, lower, back out: the pack lies within 1 cm and 0.5 deg
    of rack_2's pack pose in truth, no collision, and the inventory truth moved with it."""
    entry1, dock1 = BUNDLE.station("rack_1_entry"), BUNDLE.station("rack_1")
    entry2, dock2 = BUNDLE.station("rack_2_entry"), BUNDLE.station("rack_2")
    stack = RobotStack(RuntimeConfig(MAP, sim=True, sim_speed=None, backend="can", seed=3, start_pose=entry1))
    assert isinstance(stack.drivetrain, CanDriveTrain)
    try:
        stack.handle(ri.SimSpawnPack("A", pack_pose_for_dock(dock1)))
        with pytest.raises(ri.CommandRefused) as exc:
            stack.handle(ri.SimSpawnPack("A", pack_pose_for_dock(dock2)))
        assert exc.value.code == "pack_refused"
        assert stack.state().lift_homed
        loaded_speed = WindowTopSpeed(0.5)  # true speed over 0.5 s windows while loaded

        def go(goal: Pose2D, docking: bool) -> ri.RobotState:
            xy, yaw = (0.01, math.radians(0.5)) if docking else (0.05, 0.035)
            stack.handle(ri.NavigateTo(goal, xy, yaw, docking=docking))
            for _ in range(120 * 20):
                stack.tick()
                s = stack.state()
                loaded_speed.add(s.stamp, s.sim_truth, s.loaded)
                if s.nav_state in ("succeeded", "aborted", "canceled"):
                    break
            assert s.nav_state == "succeeded", (goal, s.nav_reason)
            return s

        def lift(h: float) -> ri.RobotState:
            stack.handle(ri.SetLift(h))
            for _ in range(3 * 20):
                stack.tick()
            return stack.state()

        go(dock1, docking=True)
        s = stack.state()
        assert not s.load_detected and s.lift_current_a < 2.5
        s = lift(CARRY_HEIGHT_M)
        assert s.lift_current_a > 5.0 and s.load_detected and s.loaded
        assert s.sim_packs[0].on_forks
        go(entry1, docking=False)
        go(entry2, docking=False)
        # loaded, a docking goal's pack space is no exemption: a pack there stops the robot
        centre = pack_pose_for_dock(dock2)
        assert not any(points_in_polygon(np.array([[centre.x, centre.y]]), p)[0]
                       for p in stack._pack_spaces(dock2))
        go(dock2, docking=True)
        s = lift(0.0)
        assert not s.load_detected and not s.loaded and not s.sim_packs[0].on_forks
        s = go(entry2, docking=False)
        placed, want = s.sim_packs[0].pose, pack_pose_for_dock(dock2)
        err_m = placed.distance_to(want)
        err_deg = math.degrees(abs(math.remainder(placed.yaw - want.yaw, 2 * math.pi)))
        print(f"place error {err_m * 1000:.1f} mm, {err_deg:.2f} deg; "
              f"top loaded speed {loaded_speed.top:.3f}")
        assert err_m <= 0.01 and err_deg <= 0.5
        assert 0.2 < loaded_speed.top <= DEFAULT_PARAMS.loaded_max_speed_mps + 0.01
        assert not stack.sim_collision()
        # every navigation's outcome names its command, a refused one's too (the e-stop)
        assert stack.state().nav_command_id == 0  # go() sent unnumbered commands
        stack.handle(ri.NavigateTo(entry1, command_id=41))
        stack.tick()
        assert stack.state().nav_command_id == 41
        stack.handle(ri.EStop())
        with pytest.raises(ValueError):
            stack.handle(ri.NavigateTo(entry1, command_id=42))
        s = stack.state()
        assert s.nav_command_id == 42 and s.nav_state == "aborted" and "e-stop" in s.nav_reason
    finally:
        stack.close()
