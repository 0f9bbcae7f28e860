"""AMCL acceptance against the simulator's ground truth on the thesis' institute floor map.

The rig drives the simulated forklift (robot.sim.simulator: drive models, tricycle body with
slip, LMS100 / Xtion ray casting) along scripted polylines. The test's *driver* steers on the true
pose (closing the loop with the real controllers is the runtime's business); AMCL only ever sees
what the robot sees: wheel odometry integrated from the drives' measured feedback (robot.odometry,
in its own odom frame that starts at the origin) and the simulated scans.

Figures are printed (run with ``-s``) so the report can quote them:
    python3 -m pytest tests/test_amcl_sim.py -q -s
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from scipy.ndimage import binary_dilation, binary_erosion

from robot.geometry import Pose2D, wrap_angle
from robot.grid import OccupancyGrid
from robot.kinematics import twist_to_limited_wheel
from robot.mapfile import load_map
from robot.messages import LaserScan, Odometry
from robot.nav.amcl import Amcl, AmclConfig
from robot.odometry import WheelOdometry
from robot.params import DEFAULT_PARAMS
from robot.sim.simulator import ForkliftSimulator
from robot.sim.world import Box, World

MAP = Path(__file__).resolve().parents[1] / "maps" / "institute_floor.yaml"

# A lap of the institute floor: west along the corridor, north through the 90 cm lab door, round
# the laboratory, back out through the door, east along the corridor, up the east corridor and back.
LAP = [(10.0, 1.3), (4.55, 1.3), (4.55, 5.0), (1.5, 5.0), (1.5, 9.0), (5.0, 9.0), (5.0, 6.0),
       (4.55, 5.0), (4.55, 1.3), (10.0, 1.3), (13.8, 1.3), (13.8, 8.4), (13.8, 1.3)]
CONFIG = AmclConfig(min_particles=1000, max_particles=2000, max_beams=60)
SCAN_DECIMATION = 3  # laser 25 Hz -> 8.3 Hz, depth 30 Hz -> 10 Hz into AMCL


@pytest.fixture(scope="module")
def bundle():
    return load_map(MAP)


class Rig:
    """The simulated forklift plus a scripted driver; yields what the robot would see."""

    def __init__(self, world: World, start: Pose2D, seed: int, sensor: str = "laser") -> None:
        self.sim = ForkliftSimulator(world, seed=seed, start_pose=start, laser=(sensor == "laser"),
                                     depth=(sensor == "depth"))
        self.kind = sensor
        self.drive = self.sim.make_direct_drivetrain()
        self.odometry = WheelOdometry(self.sim.params)  # odom frame = where the robot woke up
        self.odom = self.odometry.update(self.drive.feedback())
        self.dt = 0.01
        self._phi = 0.0
        self._last_scan: LaserScan | None = None
        self._count = 0

    def _tick(self, speed: float, steer: float) -> LaserScan | None:
        # Hold the wheel while the steering swings (up to 1.5 s): rolling meanwhile would drive a
        # different curve than commanded (the forklift's steering lag).
        if abs(self.drive.feedback().steering_angle_rad - steer) > math.radians(3.0):
            speed = 0.0
        self.drive.command(speed, steer)
        self.sim.step(self.sim.now(), self.dt)
        self.odom = self.odometry.update(self.drive.feedback())
        scan = self.sim.latest_scan(self.kind)
        if scan is None or scan is self._last_scan:
            return None
        self._last_scan = scan
        self._count += 1
        return scan if self._count % SCAN_DECIMATION == 0 else None

    def follow(self, waypoints, speed: float = 0.5, lookahead: float = 0.5,
               t_max: float = 400.0) -> Iterator[tuple[Odometry, LaserScan, Pose2D]]:
        """Pivot onto each segment, then pure pursuit of a carrot on it (steering on the truth)."""
        tp = self.sim.ground_truth()
        pts = [(tp.x, tp.y), *waypoints]
        t_end = self.sim.now() + t_max
        for (ax, ay), (bx, by) in itertools.pairwise(pts):
            seg = math.hypot(bx - ax, by - ay)
            ux, uy = (bx - ax) / seg, (by - ay) / seg
            heading = math.atan2(uy, ux)
            aligned = False
            while self.sim.now() < t_end:
                tp = self.sim.ground_truth()
                along = (tp.x - ax) * ux + (tp.y - ay) * uy
                if along >= seg - 0.01:
                    break
                err = wrap_angle(heading - tp.yaw)
                if not aligned and abs(err) > math.radians(1.0):
                    v, w = 0.0, math.copysign(min(0.5, 2.0 * abs(err) + 0.02), err)
                else:
                    aligned = True
                    la = min(lookahead, seg - along)
                    cx, cy = ax + ux * (along + la), ay + uy * (along + la)
                    c, s = math.cos(tp.yaw), math.sin(tp.yaw)
                    lx = c * (cx - tp.x) + s * (cy - tp.y)
                    ly = -s * (cx - tp.x) + c * (cy - tp.y)
                    v = min(speed, (seg - along) + 0.08)
                    w = v * 2.0 * ly / max(lx * lx + ly * ly, 1e-4)
                cmd = twist_to_limited_wheel(v, w, self.sim.params, self._phi)
                self._phi = cmd.steering_rad
                scan = self._tick(cmd.speed_mps, cmd.steering_rad)
                if scan is not None:
                    yield self.odom, scan, self.sim.ground_truth()


@dataclass
class Track:
    t: np.ndarray
    pos_err: np.ndarray
    yaw_err: np.ndarray
    n_particles: np.ndarray
    score: np.ndarray
    random_fraction: np.ndarray

    @property
    def rmse(self) -> float:
        return float(np.sqrt(np.mean(self.pos_err**2)))

    @property
    def yaw_rmse_deg(self) -> float:
        return math.degrees(float(np.sqrt(np.mean(self.yaw_err**2))))

    def settled_after(self, t0: float, pos: float = 0.05, yaw: float = math.radians(2.0)) -> float | None:
        """Seconds after ``t0`` from which the error stays within (pos, yaw) to the end; None: never."""
        m = self.t >= t0
        ok = (self.pos_err[m] <= pos) & (self.yaw_err[m] <= yaw)
        bad = np.flatnonzero(~ok)
        if len(bad) == 0:
            return 0.0
        if bad[-1] + 1 >= len(ok):
            return None
        return float(self.t[m][bad[-1] + 1] - t0)


def _s(seconds: float | None) -> str:
    return "never" if seconds is None else f"{seconds:.1f} s"


def run(amcl: Amcl, stream, rows: list) -> None:
    for odom, scan, truth in stream:
        est = amcl.update(odom, scan, scan.stamp)
        assert est is not None
        rows.append((scan.stamp, truth.distance_to(est.pose), abs(wrap_angle(est.pose.yaw - truth.yaw)),
                     est.n_particles, est.score, est.random_fraction))


def track(rows: list) -> Track:
    a = np.array(rows)
    return Track(a[:, 0], a[:, 1], a[:, 2], a[:, 3], a[:, 4], a[:, 5])


def lap(bundle, sensor: str, seed: int, world: World | None = None) -> tuple[Track, Rig]:
    start = bundle.stations["start"]
    rig = Rig(world or World(bundle.grid), start, seed, sensor)
    amcl = Amcl(bundle.grid, config=CONFIG, seed=seed)
    amcl.set_initial_pose(start, np.diag([0.02**2, 0.02**2, math.radians(1.0) ** 2]))
    rows: list = []
    run(amcl, rig.follow(LAP), rows)
    return track(rows), rig


def _odometry_drift(rig: Rig, bundle) -> float:
    """How far pure odometry (anchored at the true start) ends up from the truth."""
    dead_reckoned = bundle.stations["start"].compose(rig.odom.pose)
    return dead_reckoned.distance_to(rig.sim.ground_truth())


@pytest.mark.slow
def test_laser_tracks_a_lap_of_the_institute_floor(bundle):
    tr, rig = lap(bundle, "laser", seed=0)
    drift = _odometry_drift(rig, bundle)
    print(f"\n[amcl laser lap] {tr.t[-1]:.0f} s, {len(tr.t)} scans: RMSE {tr.rmse * 100:.2f} cm "
          f"(max {tr.pos_err.max() * 100:.2f} cm), heading RMSE {tr.yaw_rmse_deg:.2f} deg "
          f"(max {math.degrees(tr.yaw_err.max()):.2f}); odometry alone drifted {drift * 100:.1f} cm; "
          f"particles {int(tr.n_particles.min())}-{int(tr.n_particles.max())}")
    assert rig.sim.collision_count == 0  # the scripted lap itself is clean (door included)
    assert tr.t[-1] > 150.0  # the whole lap was driven
    assert rig.sim.ground_truth().distance_to(Pose2D(13.8, 1.3)) < 0.1
    assert tr.rmse <= 0.05
    assert tr.yaw_rmse_deg <= 2.0
    assert tr.pos_err.max() < 0.10
    assert drift > 3 * tr.pos_err[-1]  # AMCL corrected something odometry alone got wrong
    assert np.median(tr.score) > 0.8


@pytest.mark.slow
def test_depth_sensor_tracks_the_same_lap(bundle):
    """The Xtion's 58 deg / 4.5 m pseudo scan sees far less; the figure is reported as measured."""
    tr, _ = lap(bundle, "depth", seed=0)
    print(f"\n[amcl depth lap] {tr.t[-1]:.0f} s, {len(tr.t)} scans: RMSE {tr.rmse * 100:.2f} cm "
          f"(max {tr.pos_err.max() * 100:.2f} cm), heading RMSE {tr.yaw_rmse_deg:.2f} deg "
          f"(max {math.degrees(tr.yaw_err.max()):.2f})")
    assert tr.t[-1] > 150.0
    assert tr.rmse <= 0.05
    assert tr.yaw_rmse_deg <= 2.0


@pytest.mark.slow
def test_laser_tracks_with_unmapped_obstacles(bundle):
    """As the thesis' section 6.2.2.2: objects placed after mapping (here boxes along the lap)."""
    world = World(bundle.grid, [Box(8.0, 0.35, 0.0, 0.8, 0.5), Box(2.8, 6.5, 0.3, 0.6, 0.6),
                                Box(14.7, 5.0, 0.0, 0.4, 0.8), Box(11.5, 2.3, 0.0, 1.0, 0.4)])
    tr, rig = lap(bundle, "laser", seed=1, world=world)
    print(f"\n[amcl laser lap, unmapped boxes] RMSE {tr.rmse * 100:.2f} cm "
          f"(max {tr.pos_err.max() * 100:.2f}), heading RMSE {tr.yaw_rmse_deg:.2f} deg; "
          f"median score {np.median(tr.score):.2f}")
    assert rig.sim.collision_count == 0
    assert tr.rmse <= 0.05
    assert tr.yaw_rmse_deg <= 2.0


@pytest.mark.slow
def test_beam_model_tracks_too(bundle):
    """The ray-casting beam model (the option): 500 particles, corridor and the door into the lab."""
    start = bundle.stations["start"]
    rig = Rig(World(bundle.grid), start, seed=5)
    amcl = Amcl(bundle.grid, config=AmclConfig(min_particles=500, max_particles=500, laser_model="beam"),
                seed=5)
    amcl.set_initial_pose(start, np.diag([0.02**2, 0.02**2, math.radians(1.0) ** 2]))
    rows: list = []
    run(amcl, rig.follow(LAP[:3]), rows)
    tr = track(rows)
    print(f"\n[amcl beam model] {tr.t[-1]:.0f} s: RMSE {tr.rmse * 100:.2f} cm "
          f"(max {tr.pos_err.max() * 100:.2f}), heading RMSE {tr.yaw_rmse_deg:.2f} deg")
    assert tr.t[-1] > 30.0
    assert tr.rmse <= 0.05
    assert tr.yaw_rmse_deg <= 2.0


@pytest.mark.slow
def test_laser_tracks_on_an_imperfect_map(bundle):
    """The robot's map is not the world: 30 % of the wall edge cells are off by one cell (5 cm),
    as a map built by SLAM would be; the simulator keeps the true walls."""
    rng = np.random.default_rng(11)
    occ = bundle.grid.data >= 65
    grow = binary_dilation(occ) & ~occ & (bundle.grid.data == 0)
    shrink = occ & ~binary_erosion(occ)
    data = bundle.grid.data.copy()
    data[grow & (rng.random(occ.shape) < 0.3)] = 100
    data[shrink & (rng.random(occ.shape) < 0.3)] = 0
    robot_map = OccupancyGrid(data, bundle.grid.resolution, bundle.grid.origin)
    assert np.mean(data != bundle.grid.data) > 0.01
    start = bundle.stations["start"]
    rig = Rig(World(bundle.grid), start, seed=2)
    amcl = Amcl(robot_map, config=CONFIG, seed=2)
    amcl.set_initial_pose(start, np.diag([0.02**2, 0.02**2, math.radians(1.0) ** 2]))
    rows: list = []
    run(amcl, rig.follow(LAP), rows)
    tr = track(rows)
    print(f"\n[amcl laser lap, imperfect map] RMSE {tr.rmse * 100:.2f} cm "
          f"(max {tr.pos_err.max() * 100:.2f}), heading RMSE {tr.yaw_rmse_deg:.2f} deg")
    assert tr.rmse <= 0.05
    assert tr.yaw_rmse_deg <= 2.0


@pytest.mark.slow
def test_laser_tracks_despite_the_thesis_wheel_radius_bug(bundle):
    """The host configured with the thesis' hard-coded 0.060 m wheel (the real one is 0.0625 m):
    odometry runs 4 % short; AMCL's alpha3 (7 % distance noise) has to absorb it."""
    wrong = DEFAULT_PARAMS.with_(wheel_radius_m=0.060)
    start = bundle.stations["start"]
    rig = Rig(World(bundle.grid), start, seed=3)
    rig.drive = rig.sim.make_direct_drivetrain(params=wrong)
    rig.odometry = WheelOdometry(wrong)
    rig.odom = rig.odometry.update(rig.drive.feedback())
    amcl = Amcl(bundle.grid, params=wrong, config=CONFIG, seed=3)
    amcl.set_initial_pose(start, np.diag([0.02**2, 0.02**2, math.radians(1.0) ** 2]))
    rows: list = []
    run(amcl, rig.follow(LAP), rows)
    tr = track(rows)
    drift = _odometry_drift(rig, bundle)
    print(f"\n[amcl laser lap, 0.060 m wheel radius] RMSE {tr.rmse * 100:.2f} cm "
          f"(max {tr.pos_err.max() * 100:.2f}), heading RMSE {tr.yaw_rmse_deg:.2f} deg; "
          f"odometry alone drifted {drift:.2f} m")
    assert drift > 1.0
    assert tr.rmse <= 0.05
    assert tr.yaw_rmse_deg <= 2.0


@pytest.mark.slow
@pytest.mark.parametrize("direction_deg, yaw_sign", [(0, 1), (90, -1), (180, 1), (270, -1)])
def test_converges_from_one_metre_and_thirty_degrees_off(bundle, direction_deg, yaw_sign):
    start = bundle.stations["start"]
    a = math.radians(direction_deg)
    guess = Pose2D(start.x + math.cos(a), start.y + math.sin(a),
                   wrap_angle(start.yaw + yaw_sign * math.radians(30)))
    assert bundle.grid.value_at(guess.x, guess.y) == 0  # the guess is on the floor, not in a wall
    rig = Rig(World(bundle.grid), start, seed=direction_deg)
    amcl = Amcl(bundle.grid, config=CONFIG, seed=direction_deg)
    amcl.set_initial_pose(guess)  # with the default (ROS rviz) covariance: 0.5 m, 15 deg std
    rows: list = []
    run(amcl, rig.follow(LAP[:3]), rows)  # corridor west, through the door into the lab
    tr = track(rows)
    settled = tr.settled_after(0.0)
    rest = tr.pos_err[tr.t >= (settled or 0.0)]
    print(f"\n[amcl convergence] guess 1 m towards {direction_deg} deg, {yaw_sign * 30:+d} deg: first error "
          f"{tr.pos_err[0] * 100:.0f} cm; within 5 cm / 2 deg after {_s(settled)}, then RMSE "
          f"{np.sqrt(np.mean(rest**2)) * 100:.2f} cm")
    assert guess.distance_to(start) == pytest.approx(1.0)
    assert abs(wrap_angle(guess.yaw - start.yaw)) == pytest.approx(math.radians(30))
    assert settled is not None and settled <= 20.0


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1])
def test_recovers_after_a_kidnap_to_another_room(bundle, seed):
    start = bundle.stations["lab_center"]
    rig = Rig(World(bundle.grid), start, seed=seed)
    amcl = Amcl(bundle.grid, config=CONFIG, seed=seed)
    amcl.set_initial_pose(start, np.diag([0.05**2, 0.05**2, 0.03**2]))
    rows: list = []
    run(amcl, rig.follow([(5.0, 5.6), (5.0, 8.5), (2.0, 8.5)]), rows)
    assert track(rows).settled_after(0.0) is not None  # tracked in the lab
    # Carried into room B (north-east of the floor) without the robot knowing: odometry sees nothing.
    rig.sim.body.teleport(Pose2D(10.0, 8.4, math.pi))
    t_kidnap = rig.sim.now()
    run(amcl, rig.follow([(8.0, 8.4), (11.0, 8.4)] * 3), rows)
    tr = track(rows)
    after = tr.t > t_kidnap
    recovered = tr.settled_after(t_kidnap)
    print(f"\n[amcl kidnap seed {seed}] error right after {tr.pos_err[after][0]:.1f} m; within 5 cm / 2 deg "
          f"after {_s(recovered)}; max injected share {tr.random_fraction[after].max():.2f}")
    assert tr.pos_err[after][0] > 3.0  # the estimate really was in the wrong room
    assert rig.sim.collision_count == 0
    assert recovered is not None and recovered <= 45.0
    assert tr.random_fraction[after].max() > 0.05  # augmented MCL noticed and injected poses
    assert tr.random_fraction[: int(np.sum(~after))].max() < 0.05  # ... which it had no need to before


@pytest.mark.slow
@pytest.mark.parametrize("station", ["start", "room_a"])
def test_global_localization_finds_the_robot(bundle, station):
    start = bundle.stations[station]
    rig = Rig(World(bundle.grid), start, seed=7)
    amcl = Amcl(bundle.grid, config=AmclConfig(max_particles=5000), seed=7)  # default min 500
    amcl.global_localization()
    assert amcl.particles[:, 0].std() > 3.0  # really spread over the floor
    rows: list = []
    route = [(start.x + 2.0 * math.cos(start.yaw), start.y + 2.0 * math.sin(start.yaw))]
    run(amcl, rig.follow(route), rows)
    tr = track(rows)
    settled = tr.settled_after(0.0)
    print(f"\n[amcl global localization at {station}] within 5 cm / 2 deg after {_s(settled)}; particles "
          f"{int(tr.n_particles.max())} -> {int(tr.n_particles[-1])}")
    assert settled is not None and settled <= 3.0
    assert tr.n_particles[-1] < tr.n_particles.max()  # KLD shrank the set once localized
