"""What the robot process is started with: one picklable dataclass, built by the server or a scenario.

The server hands a ``RuntimeConfig`` to a freshly spawned robot process, so everything in it is a
plain value (strings, numbers, tuples of small frozen dataclasses, ``Pose2D``, ``RobotParams``).
Simulation-only fields (obstacles, true start pose, noise) are ignored on hardware.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from robot.can.bus import CanBusConfig
from robot.geometry import Pose2D
from robot.params import DEFAULT_PARAMS, RobotParams
from robot.vda5050.protocol import VdaConfig

BACKENDS = ("auto", "direct", "can")
SENSORS = ("laser", "depth")


@dataclass(frozen=True)
class BoxObstacle:
    """A box in the true world only (not on the robot's map): centre, yaw, length along x, width."""

    x: float
    y: float
    length: float
    width: float
    yaw: float = 0.0

    def __post_init__(self) -> None:
        if not (self.length > 0 and self.width > 0):
            raise ValueError(f"box obstacle needs positive length and width, got {self.length}, {self.width}")


@dataclass(frozen=True)
class CircleObstacle:
    """A round obstacle (a post, a person) in the true world only."""

    x: float
    y: float
    radius: float

    def __post_init__(self) -> None:
        if not self.radius > 0:
            raise ValueError(f"circle obstacle needs a positive radius, got {self.radius}")


Obstacle = BoxObstacle | CircleObstacle


@dataclass(frozen=True)
class WorldConfig:
    """One simulated world shared by several robot processes over MQTT (``robot.runtime.world_link``).

    ``serial``: this forklift; ``peers``: the serials expected in the world at the start (simulated
    time waits until each has been heard, or ``join_timeout_s`` of wall time has passed); ``world``:
    the topic level that keeps one world's bodies apart from another's on a shared broker;
    ``lag_periods``: the sensors see the others this many control periods late, and a process may
    run that many periods ahead of the slowest (0: lockstep; 1, the default, lets two processes
    overlap their cycles instead of waiting on each message, about three times faster on a loaded
    host; robot-robot contact is judged at equal instants either way).
    """

    mqtt_url: str
    serial: str = "FL-1"
    peers: tuple[str, ...] = ()
    world: str = "default"
    root: str = "forklift-sim"  # not a VDA 5050 topic: the VDA topics carry only schema-valid messages
    lag_periods: int = 1
    join_timeout_s: float = 120.0
    tls_ca_file: str = ""
    tls_insecure: bool = False

    def __post_init__(self) -> None:
        from robot.vda5050.protocol import SERIAL_RE, parse_url

        for name, value in (("serial", self.serial), ("world", self.world), ("root", self.root),
                            *(("peer", p) for p in self.peers)):
            if not SERIAL_RE.match(value):
                raise ValueError(f"{name} {value!r} may only use A-Z a-z 0-9 _ . : - (a topic level)")
        if not (isinstance(self.lag_periods, int) and 0 <= self.lag_periods <= 20):
            raise ValueError(f"lag_periods must be an integer 0 to 20, got {self.lag_periods!r}")
        parse_url(self.mqtt_url)

    def topic(self, serial: str, name: str) -> str:
        return f"{self.root}/{self.world}/{serial}/{name}"


@dataclass(frozen=True)
class RuntimeConfig:
    map_yaml: str  # the ROS map YAML the robot is given (and, in simulation, the true world's base)
    fallback_map_yaml: str = ""  # a map the robot ran on before: loaded when map_yaml cannot be
    sim: bool = True
    backend: str = "auto"  # "direct" | "can" | "auto": can in real time, direct when as fast as possible
    can: CanBusConfig = field(default_factory=CanBusConfig)
    sim_speed: float | None = 1.0  # real time x N; None: as fast as the machine allows (stepped clock)
    seed: int = 0
    sensor: str = "laser"  # "laser" | "depth"
    planner: str = "lattice"
    controller: str = "rpp"
    control_rate_hz: float = 20.0
    obstacles: tuple[Obstacle, ...] = ()  # true world only
    start_pose: Pose2D | None = None  # true start in simulation; None: the map's ``start`` station
    initial_estimate: Pose2D | None = None  # where the robot believes it starts; None: the true start
    initial_sigma_xy: float = 0.05
    initial_sigma_yaw: float = 0.05
    sim_noise: bool = True  # sensor noise and wheel slip in the simulator
    params: RobotParams = DEFAULT_PARAMS  # what the robot side believes (calibrated figures)
    sim_params: RobotParams | None = None  # the simulated forklift's true figures; None: params
    publish_particles: int = 200  # particles subsampled into each RobotState (0: none)
    publish_scan_points: int = 270  # scan points subsampled into each RobotState (0: none)
    # the VDA 5050 vehicle side over MQTT (robot.vda5050.protocol.VdaConfig); None: off
    vda5050: VdaConfig | None = None
    publish_scans: bool = False  # raw scans in the states (RobotState.scans), for the server's recordings
    # simulation: simulated time leads the server's last acknowledged state (StateAck) by at most
    # this many seconds (robot.runtime.pacing.Lockstep); None: no server in the loop
    lockstep_s: float | None = None
    # simulation: the world shared with other robot processes over MQTT (WorldConfig); None: alone
    world: WorldConfig | None = None
    # simulation: the true world's map when it is not the robot's (a robot run on a map it built
    # itself, in the world that map was built in); "" : map_yaml
    world_map_yaml: str = ""

    def __post_init__(self) -> None:
        if not self.map_yaml:
            raise ValueError("map_yaml must name a map YAML file")
        if self.backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {self.backend!r}")
        if self.sensor not in SENSORS:
            raise ValueError(f"sensor must be one of {SENSORS}, got {self.sensor!r}")
        if self.sim_speed is not None and not (self.sim_speed > 0 and math.isfinite(self.sim_speed)):
            raise ValueError(f"sim_speed must be a positive number or None, got {self.sim_speed!r}")
        if self.lockstep_s is not None and not (self.lockstep_s > 0 and math.isfinite(self.lockstep_s)):
            raise ValueError(f"lockstep_s must be a positive number or None, got {self.lockstep_s!r}")
        if not (self.control_rate_hz > 0 and math.isfinite(self.control_rate_hz)):
            raise ValueError(f"control_rate_hz must be positive, got {self.control_rate_hz!r}")
        if self.initial_sigma_xy < 0 or self.initial_sigma_yaw < 0:
            raise ValueError("initial sigmas must not be negative")
        if not self.sim and self.backend == "direct":
            raise ValueError("backend 'direct' only exists in simulation")
        for ob in self.obstacles:
            if not isinstance(ob, BoxObstacle | CircleObstacle):
                raise ValueError(f"obstacle must be a BoxObstacle or CircleObstacle, got {ob!r}")

    @property
    def fast(self) -> bool:
        """True when the simulated world runs as fast as possible on a stepped clock."""
        return self.sim and self.sim_speed is None

    @property
    def resolved_backend(self) -> str:
        """The drive-train backend actually used: ``auto`` means CANopen in real time, direct when fast."""
        if self.backend != "auto":
            return self.backend
        return "direct" if self.fast else "can"

    @property
    def control_period_s(self) -> float:
        return 1.0 / self.control_rate_hz

    def with_(self, **changes: object) -> RuntimeConfig:
        return replace(self, **changes)
