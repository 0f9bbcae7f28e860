"""Test helpers for several forklifts in one simulated world (``server.fleet_world``).

``fleet_world(map_yaml, starts)`` starts an embedded MQTT broker on a free port and one real robot
process per start pose (spawned, supervised, the full stack on a simulated forklift), all sharing
one world over that broker, each a VDA 5050 vehicle (``FL-1`` ..). It yields a ``Fleet``: the broker
URL and port, the serials, each forklift's newest ``RobotState`` (``state``), its simulator truth
(``truth``) and collision flags (``collisions``: walls/obstacles/packs and other forklifts, counted
in simulator steps, and who it touches now), and ``send`` for robot commands.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

from robot.geometry import Pose2D
from robot.runtime.config import RuntimeConfig
from robot.runtime.interface import RobotState
from robot.vda5050.protocol import VdaConfig
from server.fleet_world import FleetWorld, fleet_configs, fleet_serials
from server.mqtt_broker import EmbeddedBroker
from tests.server_support import free_port, wait_until


@dataclass
class Fleet:
    url: str
    port: int
    serials: list[str]
    world: FleetWorld
    broker: EmbeddedBroker
    vda: VdaConfig | None

    def supervisor(self, serial: str):
        return self.world.by_serial(serial)

    def state(self, serial: str) -> RobotState | None:
        return self.world.by_serial(serial).latest()

    def truth(self, serial: str) -> Pose2D | None:
        s = self.state(serial)
        return None if s is None else s.sim_truth

    def collisions(self, serial: str) -> dict[str, Any]:
        """``walls``: simulator steps that ended touching a wall, an obstacle or a pack; ``robots``:
        steps touching another forklift; ``touching``: the serials it touches now."""
        s = self.state(serial)
        if s is None:
            return {"walls": 0, "robots": 0, "touching": []}
        return {"walls": s.sim_collision_steps, "robots": s.sim_robot_collision_steps,
                "touching": list(s.robot_contacts)}

    def send(self, serial: str, command: Any) -> None:
        self.world.by_serial(serial).send(command)

    def wait(self, serial: str, pred, timeout: float = 60.0, what: str = "state") -> RobotState:
        return wait_until(lambda: (s := self.state(serial)) is not None and pred(s) and s, timeout,
                          what=f"{serial}: {what}")

    def vda_config(self, serial: str) -> VdaConfig | None:
        """The VDA 5050 settings of one vehicle (for ``tests.vda_support.Master``)."""
        import dataclasses

        return None if self.vda is None else dataclasses.replace(self.vda, serial_number=serial)


@contextlib.contextmanager
def fleet_world(map_yaml: str, starts: list[Pose2D], *, sim_speed: float | None = None,
                backend: str = "direct", vda: bool = True, seed: int = 0, warm: bool = True,
                restart_delay_s: float = 0.5, lag_periods: int = 1, **runtime: Any) -> Iterator[Fleet]:
    """N = ``len(starts)`` forklifts in one world (module docstring). ``warm``: wait until every
    navigator has warmed up before yielding. ``lag_periods``: ``WorldConfig``'s. ``runtime``:
    further ``RuntimeConfig`` fields."""
    port = free_port()
    broker = EmbeddedBroker(port)
    broker.start()
    url = broker.url
    serials = fleet_serials(len(starts))
    cfg = VdaConfig(mqtt_url=url, visualization_interval_s=0.2) if vda else None
    base = RuntimeConfig(str(map_yaml), sim=True, backend=backend, sim_speed=sim_speed, seed=seed, **runtime)
    configs = fleet_configs(base, serials, list(starts), url, cfg, lag_periods=lag_periods)
    world = FleetWorld(configs, restart_delay_s=restart_delay_s)
    fleet = Fleet(url, port, serials, world, broker, cfg)
    try:
        world.start()
        for serial in serials:
            fleet.wait(serial, lambda s: not s.warming_up or not warm, 240.0, "navigator warm-up")
        yield fleet
    finally:
        world.stop()
        broker.stop()
