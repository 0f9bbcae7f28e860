"""The runtime's typed command/state interface: the only way the server reaches the robot.

Commands go in, one ``RobotState`` snapshot comes out per control cycle. Everything here is a
plain dataclass of builtins, numpy arrays and ``Pose2D`` so it pickles across the process
boundary (``multiprocessing`` queues) between the server and the robot process.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from robot.geometry import Pose2D
from robot.grid import OccupancyGrid
from robot.messages import LaserScan
from robot.params import GOAL_XY_TOLERANCE_M, GOAL_YAW_TOLERANCE_RAD


# --- commands ---------------------------------------------------------------------------
@dataclass
class SetInitialPose:
    pose: Pose2D
    covariance: np.ndarray | None = None  # 3x3 (x, y, yaw); None: a default small spread


@dataclass
class GlobalLocalization:
    """Spread particles over the whole free map (relocalize from scratch)."""


@dataclass
class NavigateTo:
    goal: Pose2D
    xy_tolerance: float = GOAL_XY_TOLERANCE_M
    yaw_tolerance: float = GOAL_YAW_TOLERANCE_RAD
    docking: bool = False  # final approach: straight, slow, no overshoot
    # echoed as ``RobotState.nav_command_id``: tells whose outcome ``nav_state`` reports (0: unnumbered)
    command_id: int = 0


@dataclass
class CancelNavigation:
    pass


@dataclass
class PauseNavigation:
    pass


@dataclass
class ResumeNavigation:
    pass


@dataclass
class Teleop:
    v: float
    w: float
    deadman_s: float = 0.5  # the command expires after this long without a new one


@dataclass
class SetLift:
    height_m: float


@dataclass
class EStop:
    pass


@dataclass
class Reset:
    """Release the e-stop and clear drive faults."""


@dataclass
class SetMap:
    """Load another map. The robot answers in every following state: ``map_command_id`` is this
    command's id, ``map_refused`` empty (and ``map_yaml`` this path) or the reason it kept its map."""

    grid_yaml_path: str  # a ROS map YAML file on disk; the robot reloads its map from it
    command_id: int = 0


@dataclass
class SimSpawnPack:
    """Simulation only: put a battery pack on its stand (at fork height) into the simulated world.

    Refused (``CommandRefused``, code ``pack_refused``) if the id exists or the pack would overlap
    another pack, the robot, a wall or an obstacle; on hardware code ``not_simulated``."""

    pack_id: str
    pose: Pose2D  # the pack's centre and yaw in the map frame (``robot.payload.pack_pose_for_dock``)


@dataclass
class SimRemovePack:
    """Simulation only: take a pack out of the world (a van drives off with it). Unknown id:
    ``pack_refused``; on hardware ``not_simulated``."""

    pack_id: str


@dataclass
class StateAck:
    """Simulation only, for the robot process' loop (not the stack): the server has handled every
    state up to ``stamp`` (``RuntimeConfig.lockstep_s``; see ``robot.runtime.pacing.Lockstep``)."""

    stamp: float


@dataclass
class StartMapping:
    """Map as the robot drives (``robot.slam.live``): the robot drops its map and localizes by the
    map it builds, in the frame it is in now. Refused (``mapping.refused``) while navigating,
    e-stopped or already mapping."""

    command_id: int = 0
    resolution: float = 0.05  # map cell, m


@dataclass
class StopMapping:
    """End mapping. ``discard``: drop the map and go back to the map run on before. Else write it
    all-or-nothing into ``out_dir`` (map.yaml, map.pgm, map.stations.yaml, trajectory.tsv) and run
    localized on it; refused (nothing written, mapping goes on) with too few scans."""

    command_id: int = 0
    out_dir: str = ""
    discard: bool = False


@dataclass
class StartExploration:
    """Explore on its own (``robot.runtime.exploration_mode``): mapping mode (started if it is not
    on), frontier after frontier, until none reachable is left (``explore_outcome`` "complete"),
    ``time_limit_s`` of robot time ran out ("time_limit") or goals keep failing ("stuck").
    Refused (``mapping.refused``) while navigating, e-stopped or already exploring."""

    command_id: int = 0
    time_limit_s: float | None = None  # None: until no reachable frontier is left


@dataclass
class StopExploration:
    """Stop exploring ("stopped"); the current goal is cancelled, mapping goes on."""

    command_id: int = 0


Command = (SetInitialPose | GlobalLocalization | NavigateTo | CancelNavigation | PauseNavigation
           | ResumeNavigation | Teleop | SetLift | EStop | Reset | SetMap | SimSpawnPack | SimRemovePack
           | StartMapping | StopMapping | StartExploration | StopExploration)


class CommandRefused(ValueError):
    """A command the robot will not carry out; ``code`` is the ``RobotError`` code it reports."""

    def __init__(self, code: str, message: str) -> None:
        super().__init__(message)
        self.code = code


# --- state ------------------------------------------------------------------------------
@dataclass
class RobotError:
    code: str
    message: str
    level: str = "warning"  # "warning" | "fatal" (VDA 5050 error levels)


@dataclass(frozen=True)
class SimPackState:
    """Simulation truth of one pack: its true pose (centre, yaw; map frame) and whether it rides
    on the forks."""

    pack_id: str
    pose: Pose2D
    on_forks: bool


# StartMapping refused because the robot process still loads its mapping kernels (seconds after a
# start): the server waits and asks again
MAPPING_WARMING_UP = "the robot still warms up (mapping kernels): try again in a few seconds"


@dataclass
class MappingStatus:
    """Live mapping's progress and the answer to the last StartMapping/StopMapping."""

    active: bool = False
    command_id: int = 0  # the last StartMapping/StopMapping answered
    scans: int = 0  # scans taken while mapping
    nodes: int = 0  # of them, scans that became pose-graph nodes (motion filter)
    loop_closures: int = 0
    free_area_m2: float = 0.0  # area the map marks free so far
    saved_yaml: str = ""  # the map a StopMapping wrote ("" until saved)
    refused: str = ""  # why the last StartMapping/StopMapping was refused ("" : it was not)
    grid_version: int = 0  # counts the growing maps published (``RobotState.mapping_grid``)
    exploring: bool = False  # a StartExploration runs
    explore_outcome: str = ""  # "" while running (or never run) | complete | time_limit | stuck | stopped
    explore_reason: str = ""  # why it ended, or what the current goal is for


@dataclass
class RobotState:
    stamp: float
    pose: Pose2D  # map frame estimate
    covariance: np.ndarray  # 3x3
    localized: bool
    localization_score: float  # 0..1
    v: float
    w: float
    steering_rad: float
    lift_height_m: float
    drives_ok: bool
    homed: bool
    estop: bool
    nav_state: str  # idle | planning | following | recovering | paused | succeeded | aborted | canceled
    nav_reason: str = ""
    goal: Pose2D | None = None
    errors: list[RobotError] = field(default_factory=list)
    global_path: np.ndarray | None = None  # (N, 4), see robot.nav.path
    local_path: np.ndarray | None = None  # (M, 3)
    scan_points: np.ndarray | None = None  # (K, 2) map frame
    particles: np.ndarray | None = None  # (P, 3) subsample
    sim_truth: Pose2D | None = None  # simulator ground truth at the estimate's instant; None on hardware
    collision: bool = False  # simulator only: the true footprint touches the world (or another forklift)
    # simulator only, a world shared with other forklifts: the serials this one touches now, and
    # the simulator steps so far that ended in contact (walls/obstacles/packs; other forklifts)
    robot_contacts: list[str] = field(default_factory=list)
    sim_collision_steps: int = 0
    sim_robot_collision_steps: int = 0
    battery_charge: float | None = None  # state of charge, percent 0..100 (VDA 5050); None: not measured
    charging: bool = False  # the battery is being charged (VDA 5050 batteryState.charging)
    map_yaml: str = ""  # the map YAML the robot runs on ("" : not reported)
    map_command_id: int = 0  # the last SetMap the robot answered (0: none yet)
    map_refused: str = ""  # why that SetMap was refused; "" : accepted
    # the NavigateTo (its ``command_id``) whose outcome ``nav_state``/``nav_reason`` report, also
    # when it was refused (then ``aborted`` with the reason): a result is never mistaken for another's
    nav_command_id: int = 0
    # robot.nav.localization's judgement, the one the navigator drives by ("localized" | "uncertain"
    # | "lost") and why; ``localized`` is False exactly when the level is "lost".
    localization_level: str = ""
    localization_reason: str = ""
    sim_speedup_actual: float | None = None  # simulated s per wall s over the last seconds; None: hardware
    sim_speedup_max: float | None = None  # the requested speed-up (a maximum); None: as fast as possible
    # the navigator still warms up (kernels, map) after a start: a navigation asked for waits for it
    warming_up: bool = False
    # the load on the forks, as the robot senses it (never from simulator truth)
    lift_current_a: float = 0.0  # the lift drive's current actual value (CiA 402 0x6078) over CANopen
    load_detected: bool = False  # the forks bear a load: from that current, with hysteresis and debounce
    loaded: bool = False  # loaded mode: loaded footprint, speed cap, loaded stopping distance
    lift_homed: bool = False  # the lift found its lower end switch at start (its zero)
    sim_packs: list[SimPackState] | None = None  # simulation only: every pack's true pose; None on hardware
    odom_pose: Pose2D | None = None  # wheel odometry: base_link in ``odom`` at the estimate's instant
    # Recording (``RuntimeConfig.publish_scans``): every scan the stack took since the previous
    # published state, raw (ranges in the laser frame), so the server's recorder misses none.
    scans: list[LaserScan] = field(default_factory=list)
    # live mapping: None until the first StartMapping; then progress and the last answer
    mapping: MappingStatus | None = None
    # the growing map, in the one state after each refresh (at most ~1 Hz robot time; the status's
    # grid_version counts them); None in the others and when not mapping
    mapping_grid: OccupancyGrid | None = None
