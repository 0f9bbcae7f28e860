"""Fault injection for the simulated forklift: the host's side of the CAN bus goes silent.

What a broken CAN transceiver, a pulled connector or a wedged host looks like to the drives: no
more frames from the host (heartbeat, RPDOs, SYNC), while the drives keep talking. The host's
python-can bus drops every frame it is asked to send; nothing else changes, so what follows is
the real path: the simulated controllers' heartbeat consumer (0x1016) trips and quick-stops
into FAULT ("host heartbeat lost"), the host's exchanges time out and the robot reports it.

Simulation only (``robot.runtime.process`` installs it only when ``config.sim``); triggered by
SIGUSR1 to the robot process, from ``benchmarks/fault_injection.py``.
"""

from __future__ import annotations

import signal
from typing import Any


def silence_host(drivetrain: Any) -> bool:
    """Make the host's CAN bus of ``drivetrain`` drop every frame it sends; False if it has none
    (the direct backend)."""
    master = getattr(drivetrain, "master", None)
    network = getattr(master, "network", None)
    bus = getattr(network, "bus", None)
    if bus is None:
        return False

    def send(msg: Any, timeout: float | None = None) -> None:
        return None  # the frame never reaches the wire

    bus.send = send
    return True


def install_silence_signal(drivetrain: Any, signum: int = signal.SIGUSR1) -> None:
    """On ``signum``, silence the host's side of the bus (for good: this is a fault, not a mode)."""
    signal.signal(signum, lambda *_: silence_host(drivetrain))
