"""Local controllers behind one interface, chosen by name (``make_controller("rpp", params)``).

- ``rpp`` (default): regulated pure pursuit with steering-lag regulation.
- ``dwa``: the dynamic window approach over wheel set points reachable within the acceleration,
  steering-angle and steering-rate limits, rolled out with the lagging tricycle model.
- ``mppi``: model predictive path integral control over the same model (steering angle as state).

Which is better for this robot, pure pursuit or MPPI? Pure pursuit, as the default. The lattice
planner already hands over kinematically feasible paths (real footprint, cusps, pivots, steering
time), so the local job is precise, repeatable tracking to +-5 cm, not re-planning. base_link
moves like a unicycle, so the pursuit arc is exact for it in both directions, and the wheel angle
of an arc is the same forward and reverse. Deterministic output matters on a wheel that needs
1.5 s for 90 deg: MPPI's sampling noise becomes steering jitter the drive has to chase. Pure
pursuit costs well under a millisecond; MPPI costs ~10x more for equal or slightly worse final
errors (see ``tests/test_controllers.py``, ``benchmarks/bench_controllers.py``). MPPI is kept for
what sampling does well: bending around small unmapped obstacles inside the planner's corridor
without a replan. DWA is kept because the thesis' robot ran it (SBPL lattice + DWA was the best
combination in 6.2.1); TrajectoryPlannerROS failed there because it sampled twists without the
steering state, so the wheel could not follow its commands in time, which this DWA fixes.

Every controller shares the leg logic in ``base``: stop at every cusp and let the wheel swing
before moving on, pivot with the wheel at +-90 deg and zero speed, slow down towards every stop,
and fix the final yaw with a pivot (base_link stays put). The output is a wheel set point
(``wheel_speed``, ``steering_rad``) plus the twist it produces.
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
