"""Several simulated forklifts in one world: N robot processes, connected only through MQTT.

``forklift serve --robots N`` (and the headless ``forklift sim station --robots N``) start N robot
processes, ``FL-1`` .. ``FL-N`` (setting ``fleet_serial_prefix``), each a VDA 5050 vehicle on the
broker and each simulating its own forklift (CANopen drives, laser, AMCL, planner, controller,
collision monitor, as with one). They share one world through ``robot.runtime.world_link``: every
process sees the others' true bodies with its laser, its judge counts touching one as a
robot-robot collision, and simulated time stays in lockstep across them.

Start poses: setting ``fleet_starts`` (one entry per forklift, a station name or ``x,y,yaw``,
separated by ``;``), else the map's stations ``start`` (FL-1) and ``start_2`` .. ``start_N``. Two
forklifts that would start touching are refused with a message naming them.

Each process has its own supervisor (``server.supervisor``: restarted when it dies, never outliving
the server); the first is the station's own robot (the console's, the missions'), the others are
reachable as VDA 5050 vehicles. With N = 1 nothing of this runs: the server is as before.
"""

from __future__ import annotations

import dataclasses
import secrets
from typing import Any

from robot.geometry import Pose2D
from robot.mapfile import station_or_pose
from robot.runtime.config import CanBusConfig, RuntimeConfig, WorldConfig
from robot.sim.bodies import body_of, touching
from robot.vda5050.protocol import VdaConfig
from server.supervisor import DEFAULT_TARGET, RobotSupervisor

MAX_ROBOTS = 8


def fleet_serials(n: int, prefix: str = "FL-") -> list[str]:
    if not 1 <= n <= MAX_ROBOTS:
        raise ValueError(f"robots must be 1 to {MAX_ROBOTS}, got {n}")
    return [f"{prefix}{i}" for i in range(1, n + 1)]




def fleet_starts(n: int, stations: dict[str, Pose2D], starts: str = "") -> list[Pose2D]:
    """Where each of N forklifts starts (module docstring); ``ValueError`` naming what is missing."""
    given = [s for s in starts.split(";") if s.strip()] if starts else []
    if len(given) > n:
        raise ValueError(f"fleet_starts names {len(given)} poses for {n} forklifts")
    out = []
    for i in range(n):
        if i < len(given):
            out.append(station_or_pose(given[i], stations, f"fleet_starts entry {i + 1}"))
            continue
        name = "start" if i == 0 else f"start_{i + 1}"
        if name not in stations:
            raise ValueError(f"forklift {i + 1} has no start pose: the map has no station {name!r}; "
                             "add it or set fleet_starts (station names or x,y,yaw separated by ';')")
        out.append(stations[name])
    return out


def check_apart(serials: list[str], starts: list[Pose2D], params: Any) -> None:
    """Refuse starts where two forklifts' true footprints would touch."""
    bodies = [body_of(s, 0.0, p, params) for s, p in zip(serials, starts, strict=True)]
    for i, b in enumerate(bodies):
        hit = touching(list(b.parts), bodies[i + 1:])
        if hit:
            raise ValueError(f"forklifts {b.serial} and {hit[0]} would start touching each other "
                             f"({b.pose.x:.2f}, {b.pose.y:.2f}); give them other start poses")


def fleet_configs(base: RuntimeConfig, serials: list[str], starts: list[Pose2D], mqtt_url: str,
                  vda: VdaConfig | None, world: str = "", lag_periods: int = 1,
                  tls_ca_file: str = "", tls_insecure: bool = False) -> list[RuntimeConfig]:
    """One robot process' configuration per forklift: its start, seed, serial, own CAN channel,
    VDA 5050 vehicle (when ``vda``), and the shared world on ``mqtt_url``."""
    if not mqtt_url:
        raise ValueError("several forklifts share their world over MQTT: give a broker (an embedded "
                         "one needs mqtt_port > 0) or mqtt_url")
    check_apart(serials, starts, base.sim_params or base.params)
    world = world or secrets.token_hex(4)  # one world per start: a shared broker may hold old ones
    out = []
    for i, (serial, start) in enumerate(zip(serials, starts, strict=True)):
        out.append(base.with_(
            start_pose=start, initial_estimate=None, seed=base.seed + i,
            can=CanBusConfig(base.can.interface, f"{base.can.channel}-{serial}", base.can.bitrate),
            vda5050=None if vda is None else dataclasses.replace(vda, serial_number=serial),
            world=WorldConfig(mqtt_url=mqtt_url, serial=serial, peers=tuple(serials), world=world,
                              lag_periods=lag_periods, tls_ca_file=tls_ca_file, tls_insecure=tls_insecure)))
    return out


class FleetWorld:
    """The supervisors of N robot processes of one world; ``supervisors[0]`` is FL-1's."""

    def __init__(self, configs: list[RuntimeConfig], target: Any = DEFAULT_TARGET,
                 restart_delay_s: float = 1.0, lock_dir: Any = None) -> None:
        self.configs = configs
        # the first takes the data directory's robot.lock, as the single robot does
        self.supervisors = [RobotSupervisor(c, target, restart_delay_s=restart_delay_s,
                                            lock_dir=lock_dir if i == 0 else None)
                            for i, c in enumerate(configs)]
        self.serials = [c.world.serial if c.world is not None else f"FL-{i + 1}"
                        for i, c in enumerate(configs)]

    def by_serial(self, serial: str) -> RobotSupervisor:
        return self.supervisors[self.serials.index(serial)]

    def start(self, first: bool = True) -> None:
        """Start every process (``first=False``: all but FL-1's, which its owner starts)."""
        for sup in self.supervisors[0 if first else 1:]:
            sup.start()

    def stop(self, first: bool = True) -> None:
        for sup in reversed(self.supervisors[0 if first else 1:]):
            sup.stop()
