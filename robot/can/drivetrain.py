"""``CanDriveTrain``: the ``robot.drivetrain.DriveTrain`` protocol over the CANopen master.

The default backend, against real drives (socketcan/pcan) and against the simulated drives on
the virtual bus alike. ``command`` stores the rear-wheel set points and sends them at once in
the RPDOs; ``feedback`` runs one full exchange (RPDOs, SYNC, TPDOs) and converts what came back
to SI. A control cycle is therefore ``command`` + ``feedback``, and the host heartbeat is served
on every call, so a control loop that stops calling also stops the heartbeat (the drives then
quick-stop by themselves).
"""

from __future__ import annotations

import contextlib

from robot.can.homing import HomingConfig, HomingResult, LiftHomingResult, home_lift, home_steering
from robot.can.master import DriveError, DriveMaster, MasterConfig
from robot.can.units import check_lift_command, check_wheel_command
from robot.messages import DriveFeedback
from robot.params import DEFAULT_PARAMS, RobotParams


class CanDriveTrain:
    """Drive train over a started ``DriveMaster`` (homing done or to be done with ``home``)."""

    def __init__(self, master: DriveMaster) -> None:
        if master.network is None or None in (master.traction, master.steering, master.lift):
            raise ValueError("CanDriveTrain needs a started DriveMaster (call master.start())")
        self.master = master
        self.params = master.params
        self.homing: HomingResult | None = None
        self.lift_homing: LiftHomingResult | None = None
        self._stopped = False

    @classmethod
    def open(cls, clock, config: MasterConfig | None = None, params: RobotParams = DEFAULT_PARAMS,
             home: bool = True, background: bool = True,
             homing_config: HomingConfig | None = None) -> CanDriveTrain:
        """Connect to the bus of ``config`` (default: from the environment), start, and home."""
        if config is None:
            from robot.can.bus import CanBusConfig

            config = MasterConfig(bus=CanBusConfig.from_env())
        master = DriveMaster(config, clock, params, background=background)
        master.start()
        dt = cls(master)
        if home:
            dt.home(homing_config)
        return dt

    def home(self, config: HomingConfig | None = None) -> HomingResult:
        """Home the steering on its end switches, then the lift on its lower end switch; raises
        RuntimeError when either fails."""
        result = home_steering(self.master, config)
        self.homing = result
        if not result.ok:
            raise RuntimeError(f"steering homing failed: {result.error}")
        self.lift_homing = home_lift(self.master)
        if not self.lift_homing.ok:
            raise RuntimeError(f"lift homing failed: {self.lift_homing.error}")
        return result

    # --- DriveTrain ------------------------------------------------------------------------
    def command(self, wheel_speed_mps: float, steering_angle_rad: float) -> None:
        speed, angle = check_wheel_command(self.params, wheel_speed_mps, steering_angle_rad)
        m = self.master
        if self._stopped:
            m.service()
            return
        if not m.steering.homed:
            raise RuntimeError("steering is not homed: refusing a steering command")
        m.traction.set_speed_mps(speed)
        m.steering.set_angle_rad(angle)
        m.service()
        m.traction.send_rpdos()
        m.steering.send_rpdos()

    def command_lift(self, height_m: float) -> None:
        height = check_lift_command(self.params, height_m)
        if self._stopped:
            return
        self.master.lift.set_height_m(height)
        self.master.lift.send_rpdos()

    def quick_stop(self) -> None:
        self._stopped = True
        self.master.quick_stop()
        self.master.exchange()

    def reset(self) -> None:
        """Release a quick stop and recover faulted or silent drives (fault reset or re-initialisation)."""
        m = self.master
        m.traction.set_rpm = 0
        m.steering.target_increments = m.steering.position_increments
        m.lift.target_increments = m.lift.position_increments
        m.release_quick_stop()
        with contextlib.suppress(DriveError):  # a silent drive is re-initialised by recover()
            m.exchange()
        m.recover()
        self._stopped = False

    def feedback(self) -> DriveFeedback:
        m = self.master
        with contextlib.suppress(DriveError):  # reported below as "no feedback"; the last values stay
            m.exchange()
        faults = m.active_faults()
        if self._stopped:
            faults.append("quick stop active")
        return DriveFeedback(
            stamp=m.clock.now(),
            steering_angle_rad=m.steering.angle_rad,
            wheel_speed_mps=m.traction.speed_mps,
            lift_height_m=m.lift.height_m,
            ok=not faults,
            faults=faults,
            homed=m.steering.homed,
            lift_current_a=m.lift.current_a,
            lift_homed=m.lift.homed,
        )

    def close(self) -> None:
        self.master.close()
