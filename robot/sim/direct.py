"""The direct drive-train backend: the simulated drive models driven without a CAN bus.

For fast deterministic runs (scenarios, benchmarks) the bus is replaced by plain calls into the
very same dynamics (``robot.sim.drives``) the simulated CANopen slaves run, with the very same
unit conversions the host side uses (``robot.can.units.DriveUnits``). The models are stepped by
whoever owns the simulated world (the physics); this class only sets set points and reads.
"""

from __future__ import annotations

from robot.can.units import DriveUnits, check_lift_command, check_wheel_command
from robot.messages import DriveFeedback
from robot.params import DEFAULT_PARAMS, RobotParams
from robot.runtime.clock import Clock
from robot.sim.drives import LiftDriveModel, SteeringDriveModel, TractionDriveModel


class DirectDriveTrain:
    """``robot.drivetrain.DriveTrain`` over the drive models; enables all drives on creation.

    ``steering_offset_increments`` is the encoder reading at straight ahead, i.e. what homing
    found (``steering.offset_increments_true`` for a perfect homing); a wrong value is exactly
    the steering zero error imprecise homing leaves behind.
    """

    def __init__(self, traction: TractionDriveModel, steering: SteeringDriveModel, lift: LiftDriveModel,
                 params: RobotParams = DEFAULT_PARAMS, steering_offset_increments: int = 0,
                 clock: Clock | None = None, steering_increments_per_rad: float | None = None,
                 homed: bool = True, lift_offset_increments: int | None = None) -> None:
        self.traction = traction
        self.steering = steering
        self.lift = lift
        self.params = params
        self.clock = clock
        self.units = DriveUnits(params, int(steering_offset_increments), steering_increments_per_rad)
        self.homed = homed
        # the lift's encoder reading at the stroke's bottom: a perfect homing unless given
        self.lift_offset = (lift.offset_increments_true if lift_offset_increments is None
                            else int(lift_offset_increments))
        self._stopped = False
        steering.mode = "position"
        steering.set_target_increments(self.units.angle_to_increments(0.0))
        lift.set_target_increments(lift.position_increments)
        self._enable_all()

    def _enable_all(self) -> None:
        for d in (self.traction, self.steering, self.lift):
            d.enabled = True

    def command(self, wheel_speed_mps: float, steering_angle_rad: float) -> None:
        speed, angle = check_wheel_command(self.params, wheel_speed_mps, steering_angle_rad)
        if self._stopped:
            return
        self.traction.set_velocity_rpm(self.units.speed_to_rpm(speed))
        self.steering.set_target_increments(self.units.angle_to_increments(angle))

    def command_lift(self, height_m: float) -> None:
        height = check_lift_command(self.params, height_m)
        if self._stopped:
            return
        self.lift.set_target_increments(self.units.height_to_increments(height) + self.lift_offset)

    def quick_stop(self) -> None:
        self._stopped = True
        self.traction.set_velocity_rpm(0.0)
        for d in (self.traction, self.steering, self.lift):
            d.quick_stop()

    def reset(self) -> None:
        self._stopped = False
        self.traction.set_velocity_rpm(0.0)
        self.steering.set_target_increments(self.steering.position_increments)
        self.lift.set_target_increments(self.lift.position_increments)
        self._enable_all()

    def feedback(self) -> DriveFeedback:
        faults = ["quick stop active"] if self._stopped else []
        ok = not self._stopped and all(d.enabled and not d.quick_stopped
                                       for d in (self.traction, self.steering, self.lift))
        return DriveFeedback(
            stamp=self.clock.now() if self.clock is not None else 0.0,
            steering_angle_rad=self.units.increments_to_angle(self.steering.position_increments),
            wheel_speed_mps=self.units.rpm_to_speed(self.traction.measured_rpm),
            lift_height_m=self.units.increments_to_height(self.lift.position_increments - self.lift_offset),
            ok=ok,
            faults=faults,
            homed=self.homed,
            lift_current_a=round(self.lift.current_a * 1000.0) / 1000.0,  # mA, as 0x6078 reports it
            lift_homed=self.homed,
        )
