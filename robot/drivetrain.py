"""The drive-train interface: what everything above the drives sees of them.

Two implementations exist: ``robot.can.drivetrain.CanDriveTrain`` (CANopen over python-can; the
default, also against the simulated drives on the virtual bus) and
``robot.sim.direct.DirectDriveTrain`` (the same simulated drive dynamics called directly, for fast
deterministic runs). Odometry, controllers and the runtime only use this protocol.
"""

from __future__ import annotations

from typing import Protocol

from robot.messages import DriveFeedback


class DriveTrain(Protocol):
    def command(self, wheel_speed_mps: float, steering_angle_rad: float) -> None:
        """Set points for the rear wheel: signed speed (m/s) and steering angle (rad, within +-90 deg)."""

    def command_lift(self, height_m: float) -> None:
        """Target height of the lift (m, within its stroke)."""

    def quick_stop(self) -> None:
        """Stop traction at once (e-stop); further commands are ignored until ``reset``."""

    def reset(self) -> None:
        """Clear a quick stop or fault and return to operation enabled."""

    def feedback(self) -> DriveFeedback:
        """Latest measured state of all drives."""
