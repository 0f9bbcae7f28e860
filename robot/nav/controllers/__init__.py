"""Local controllers behind one interface, chosen by name (``make_controller("rpp", params)``).

- ``rpp``: regulated pure pursuit with steering-lag regulation (default: precise, deterministic).
- ``dwa``: the dynamic window approach over wheel set points reachable within the acceleration,
  steering-angle and steering-rate limits, rolled out with the lagging tricycle model.
- ``mppi``: model predictive path integral control over the same model (steering angle as state).
"""

from robot.nav.controllers import dwa, mppi, rpp  # noqa: F401  (register the controllers)
from robot.nav.controllers.base import (
    Controller,
    ControlOutput,
    available_controllers,
    make_controller,
    register,
)

__all__ = ["ControlOutput", "Controller", "available_controllers", "make_controller", "register"]
