"""The vehicle side inside the robot process: the MQTT link, the ``Vehicle``, and the stack.

``VehicleRunner.cycle`` is called by the robot process' control loop with each state snapshot: it
hands the messages received to the ``Vehicle``, applies the commands it returns through the
stack's ``handle`` (the same path the server's commands take), and publishes what is due.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable

from robot.params import RobotParams
from robot.runtime import interface as ri
from robot.vda5050.link import MqttLink
from robot.vda5050.protocol import VdaConfig
from robot.vda5050.vehicle import Vehicle

log = logging.getLogger("forklift.vda5050")


class VehicleRunner:
    def __init__(self, cfg: VdaConfig, params: RobotParams) -> None:
        self.vehicle = Vehicle(cfg, params)
        self.link = MqttLink(cfg)
        self.link.start()
        self._faults: set[str] = set()

    def cycle(self, state: ri.RobotState, handle: Callable[[ri.Command], None]) -> None:
        now = time.time()
        cmds: list[ri.Command] = []
        self.vehicle.observe(state)  # orders are judged against the newest pose
        for event in self.link.poll():
            if event[0] == "connected":
                self.vehicle.on_connected()
            else:
                cmds += self.vehicle.receive(event[0], event[1], now)
        cmds += self.vehicle.step(state, now)
        for cmd in cmds:
            try:
                handle(cmd)
            except ValueError as exc:
                log.warning("VDA 5050: %s refused: %s", type(cmd).__name__, exc)
                self.vehicle.command_refused(cmd, str(exc), now)
        for out in self.vehicle.take_outbox():
            self.link.publish(out.topic, out.payload, out.qos, out.retain)

    def fault(self, exc: Exception, record: Callable[[str, str], None]) -> None:
        """A bug or bad input got through: report it once per kind, keep the robot running."""
        kind = type(exc).__name__
        if kind not in self._faults:
            self._faults.add(kind)
            log.exception("VDA 5050 vehicle fault")
            record("vda5050_fault", f"{kind}: {exc}")

    def close(self, clean: bool = True) -> None:
        self.link.close(clean)
