"""Motor-side dynamics of the simulated Ott drives (traction, steering, lift), without CANopen.

Why a separate module: the CANopen slaves (``robot.sim.canopen_drives``) and the direct
drive-train backend (``robot.sim.direct``) must drive the very same dynamics, so a run on the
fast direct path and a run over the virtual CAN bus differ only in the transport.

Each model is a plain class stepped with ``step(dt)``; randomness comes from a seeded
``numpy.random.Generator``. Properties ending in ``_true`` are ground truth for the physics;
everything else is what the motor controller itself could measure and report.
"""

from __future__ import annotations

import math

import numpy as np

from robot.params import DEFAULT_PARAMS, RobotParams
from robot.steering import SteeringModel

# Assumed controller figures (not in the thesis): loop lag, ramps and currents.
TRACTION_LAG_S = 0.05  # first-order lag of the velocity loop
TRACTION_ACCEL_LIMIT_MPS2 = 1.0  # acceleration ramp of the drive (the planner asks for 0.5)
TRACTION_QUICK_STOP_DECEL_MPS2 = 4.0  # quick-stop ramp
TRACTION_DISABLED_DECEL_MPS2 = 1.5  # coasting + motor brake when disabled
TRACTION_NOISE_RPM = 2.0  # std of the measured motor speed
TRACTION_FRICTION_A = 0.8  # current needed to keep rolling
TRACTION_A_PER_MPS2 = 5.0  # current per m/s^2 of acceleration (75 kg robot on a 46:1 gearbox)
STEERING_LAG_S = 0.03
STEERING_IDLE_A = 0.3
STEERING_MOVING_A = 1.5
SWITCH_HYSTERESIS_INC = 20.0
SWITCH_JITTER_MIN_INC = 10.0  # half-width of the switch's detection jitter when crawling
SWITCH_JITTER_MAX_INC = 75.0  # ... and at full steering rate (150 increments total, as the thesis)
SWITCH_FLEX_S = 0.004  # the switch blade lags behind the encoder by rate * this (lack of stiffness)
SWITCH_PLATE_DEG = 4.0  # the metal plate is this wide: beyond 97.2 + 4 deg the switch is dark again
# Lift (*assumed*): a screw axis whose motor current holds the load. 600 kg (5.9 kN) on the forks
# through the screw and gearbox take 5.0 A of holding current, on top of the 1.0 A the enabled
# axis draws empty; moving adds 2.0 A of friction and acceleration. Loaded and moving: 8.0 A,
# within the 8.5 A limit.
LIFT_IDLE_A = 1.0
LIFT_MOVING_A = 2.0
LIFT_A_PER_KG = 5.0 / 600.0
LIFT_NOISE_A = 0.05  # std of the measured current
LIFT_SWITCH_M = 0.002  # the lower end switch is made within 2 mm of the stroke's bottom


def _check_dt(dt: float) -> None:
    if not dt >= 0 or not math.isfinite(dt):
        raise ValueError(f"dt must be a finite non-negative number of seconds, got {dt!r}")


def _check_finite(name: str, value: float) -> float:
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return value


def _approach(value: float, target: float, max_step: float) -> float:
    return value + min(max(target - value, -max_step), max_step)


class _DriveState:
    """Enable and quick-stop flags every simulated drive has; the DS402 layer above sets them.

    Enabling a drive clears a quick stop; a quick stop holds until the drive is enabled again.
    """

    _enabled = False
    _quick_stopped = False

    @property
    def enabled(self) -> bool:
        return self._enabled

    @enabled.setter
    def enabled(self, value: bool) -> None:
        self._enabled = bool(value)
        if value:
            self._quick_stopped = False

    @property
    def quick_stopped(self) -> bool:
        return self._quick_stopped

    def quick_stop(self) -> None:
        self._quick_stopped = True


class TractionDriveModel(_DriveState):
    """DC motor, 46:1 gearbox and 0.0625 m wheel behind a velocity loop.

    The loop follows the motor-rpm set point with a first-order lag, an acceleration ramp and
    the 8.5 A current limit. Disabled, the motor brakes to standstill; after ``quick_stop`` it
    decelerates hard and stays stopped until ``enabled`` is set True again.
    """

    def __init__(self, params: RobotParams = DEFAULT_PARAMS, rng: np.random.Generator | None = None) -> None:
        self.params = params
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self._enabled = False
        self._quick_stopped = False
        self._set_rpm = 0.0
        self._rpm = 0.0
        self._measured_rpm = 0.0
        self._current = 0.0
        rpm_per_mps = params.wheel_speed_to_motor_rpm(1.0)
        self._accel_rpm_s = TRACTION_ACCEL_LIMIT_MPS2 * rpm_per_mps
        self._qs_rpm_s = TRACTION_QUICK_STOP_DECEL_MPS2 * rpm_per_mps
        self._brake_rpm_s = TRACTION_DISABLED_DECEL_MPS2 * rpm_per_mps
        self._rpm_per_mps = rpm_per_mps

    @property
    def set_point_rpm(self) -> float:
        return self._set_rpm

    def set_velocity_rpm(self, rpm: float) -> None:
        self._set_rpm = _check_finite("traction set point (rpm)", rpm)

    def step(self, dt: float) -> None:
        _check_dt(dt)
        if dt == 0:
            return
        before = self._rpm
        if self._quick_stopped:
            self._rpm = _approach(self._rpm, 0.0, self._qs_rpm_s * dt)
        elif not self._enabled:
            self._rpm = _approach(self._rpm, 0.0, self._brake_rpm_s * dt)
        else:
            # Lag towards the set point, then the acceleration ramp and the current limit.
            wanted_rate = (self._set_rpm - self._rpm) / max(TRACTION_LAG_S, dt)
            spare_a = self.params.max_motor_current_a - TRACTION_FRICTION_A
            max_current_accel = spare_a / TRACTION_A_PER_MPS2 * self._rpm_per_mps
            limit = min(self._accel_rpm_s, max_current_accel)
            rate = min(max(wanted_rate, -limit), limit)
            self._rpm += rate * dt
        accel_mps2 = (self._rpm - before) / dt / self._rpm_per_mps
        moving = abs(self._rpm) > 1.0
        current = TRACTION_A_PER_MPS2 * abs(accel_mps2) + (TRACTION_FRICTION_A if moving else 0.0)
        self._current = min(current, self.params.max_motor_current_a)
        noisy = self._rpm + (self.rng.normal(0.0, TRACTION_NOISE_RPM) if moving else 0.0)
        self._measured_rpm = float(round(noisy))

    @property
    def motor_rpm_true(self) -> float:
        return self._rpm

    @property
    def wheel_speed_mps_true(self) -> float:
        return self.params.motor_rpm_to_wheel_speed(self._rpm)

    @property
    def measured_rpm(self) -> float:
        """Motor speed as the controller reports it in 0x3A04: noisy, whole rpm."""
        return self._measured_rpm

    @property
    def current_a(self) -> float:
        return self._current


class SteeringDriveModel(_DriveState):
    """Steering motor with a relative encoder, two inductive end switches and mechanical stops.

    The encoder counts 0 at the (unknown) angle the wheel had at power-up. Position mode
    follows ``set_target_increments`` with the steering rate limit (``SteeringModel``, but
    bounded by the mechanical stops at +-105 deg instead of the working range); velocity mode
    turns at a motor rpm. Against a mechanical stop the wheel does not move, the increments do
    not change and the current rises to the limit. The switches (0x60FD bit 0 at +97.2 deg, bit 1
    at -97.2 deg) trigger with a jitter that grows with the approach speed (about 150 increments
    at full rate, as the thesis measured), so a slow refined search pays off. They see a plate
    ``SWITCH_PLATE_DEG`` wide: a wheel parked beyond it (out of bounds) sees no switch at all.
    """

    def __init__(self, params: RobotParams = DEFAULT_PARAMS, rng: np.random.Generator | None = None,
                 start_angle_rad: float = 0.0) -> None:
        start_angle_rad = _check_finite("start angle", start_angle_rad)
        if abs(start_angle_rad) > params.steering_mechanical_limit_rad:
            raise ValueError(
                f"start angle {math.degrees(start_angle_rad):.1f} deg is beyond the mechanical stop "
                f"+-{math.degrees(params.steering_mechanical_limit_rad):.1f} deg"
            )
        self.params = params
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.start_angle_rad = start_angle_rad
        self._inc_per_rad = params.steering_increments_per_rad
        self._limit = params.steering_mechanical_limit_rad
        self._model = SteeringModel(start_angle_rad, params.steering_rate_rad_s, self._limit)
        self._enabled = False
        self._quick_stopped = False
        self.mode = "position"
        self._target_inc = 0
        self._set_rpm = 0.0
        self._rate = 0.0  # rad/s of the wheel
        self._current = 0.0
        self._switch_state = [False, False]
        self.switches_working = [True, True]  # a test can break a switch (cable, misalignment)
        self._switch_u = [float(self.rng.uniform(-1, 1)), float(self.rng.uniform(-1, 1))]
        self._update_switches()

    # --- configuration -------------------------------------------------------------------
    @property
    def mode(self) -> str:
        return self._mode

    @mode.setter
    def mode(self, value: str) -> None:
        if value not in ("position", "velocity"):
            raise ValueError(f"steering mode must be 'position' or 'velocity', got {value!r}")
        self._mode = value

    @property
    def target_increments(self) -> int:
        return self._target_inc

    def set_target_increments(self, inc: int) -> None:
        self._target_inc = int(inc)

    def set_velocity_rpm(self, rpm: float) -> None:
        self._set_rpm = _check_finite("steering velocity (rpm)", rpm)

    # --- dynamics ------------------------------------------------------------------------
    def _rpm_to_rad_s(self, rpm: float) -> float:
        return rpm * self.params.steering_increments_per_motor_rev / 60.0 / self._inc_per_rad

    def step(self, dt: float) -> None:
        _check_dt(dt)
        if dt == 0:
            return
        before = self._model.angle_rad
        rate_limit = self.params.steering_rate_rad_s
        pushing = False
        if not self._enabled or self._quick_stopped:
            self._rate = 0.0
        elif self._mode == "position":
            target = self.start_angle_rad + self._target_inc / self._inc_per_rad
            self._model.step(target, dt)
            self._rate = (self._model.angle_rad - before) / dt
            pushing = abs(target) > self._limit and abs(abs(self._model.angle_rad) - self._limit) < 1e-9
        else:
            wanted = min(max(self._rpm_to_rad_s(self._set_rpm), -rate_limit), rate_limit)
            self._rate += (wanted - self._rate) * min(1.0, dt / STEERING_LAG_S)
            new = before + self._rate * dt
            if abs(new) >= self._limit:
                new = math.copysign(self._limit, new)
                pushing = wanted != 0 and math.copysign(1.0, wanted) == math.copysign(1.0, new)
                self._rate = 0.0
            self._model.angle_rad = new
        if pushing:
            self._current = self.params.max_motor_current_a
        elif abs(self._model.angle_rad - before) > 1e-9:
            self._current = STEERING_MOVING_A
        else:
            self._current = STEERING_IDLE_A
        self._update_switches()

    def _update_switches(self) -> None:
        angle = self._model.angle_rad - self._rate * SWITCH_FLEX_S
        speed_frac = min(1.0, abs(self._rate) / self.params.steering_rate_rad_s)
        half_width = (SWITCH_JITTER_MIN_INC + (SWITCH_JITTER_MAX_INC - SWITCH_JITTER_MIN_INC) * speed_frac)
        for i, sign in enumerate((1.0, -1.0)):
            depth_inc = (sign * angle - self.params.steering_switch_rad) * self._inc_per_rad
            threshold = self._switch_u[i] * half_width
            plate_end = SWITCH_PLATE_DEG * math.pi / 180.0 * self._inc_per_rad
            if self._switch_state[i]:
                if depth_inc < threshold - SWITCH_HYSTERESIS_INC or depth_inc > plate_end:
                    self._switch_state[i] = False
                    self._switch_u[i] = float(self.rng.uniform(-1, 1))  # the next approach jitters anew
            elif threshold <= depth_inc <= plate_end - SWITCH_HYSTERESIS_INC:
                self._switch_state[i] = True

    def rezero_encoder(self) -> None:
        """A controller restart: the relative encoder counts 0 at the present angle again."""
        self.start_angle_rad = self._model.angle_rad
        self._target_inc = 0

    # --- readings ------------------------------------------------------------------------
    @property
    def angle_rad_true(self) -> float:
        return self._model.angle_rad

    @property
    def rate_rad_s_true(self) -> float:
        return self._rate

    @property
    def offset_increments_true(self) -> int:
        """What the encoder reads at the true straight-ahead angle (what homing must find)."""
        return round(-self.start_angle_rad * self._inc_per_rad)

    @property
    def position_increments(self) -> int:
        return round((self._model.angle_rad - self.start_angle_rad) * self._inc_per_rad)

    @property
    def digital_inputs(self) -> int:
        plus = self._switch_state[0] and self.switches_working[0]
        minus = self._switch_state[1] and self.switches_working[1]
        return (1 if plus else 0) | (2 if minus else 0)

    @property
    def current_a(self) -> float:
        return self._current


class LiftDriveModel(_DriveState):
    """Linear lift axis in position mode: increments from the bottom of the stroke, speed-limited.

    ``load_kg`` is the weight the forks bear (the simulator sets it while a pack rides); the
    motor current the controller measures (0x6078) follows it (``LIFT_A_PER_KG``). ``floor_m``:
    something under the load stops the axis going lower (a pack that cannot be set down). The lower
    end switch (0x60FD bit 0) is made at the bottom of the stroke. The encoder is relative: it
    counts 0 at the height the axis had at power-up, so the host homes on the switch.
    """

    def __init__(self, params: RobotParams = DEFAULT_PARAMS, rng: np.random.Generator | None = None,
                 start_height_m: float = 0.0) -> None:
        lo, hi = params.lift_stroke_m
        start_height_m = _check_finite("lift start height", start_height_m)
        if not lo <= start_height_m <= hi:
            raise ValueError(f"lift start height {start_height_m} m outside the stroke [{lo}, {hi}] m")
        self.params = params
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self._h = start_height_m
        self._zero_h = start_height_m  # the encoder's 0
        self._target_inc = 0
        self._enabled = False
        self._quick_stopped = False
        self._current = 0.0
        self.load_kg = 0.0
        self.floor_m = lo

    @property
    def target_increments(self) -> int:
        return self._target_inc

    def set_target_increments(self, inc: int) -> None:
        self._target_inc = int(inc)

    def step(self, dt: float) -> None:
        _check_dt(dt)
        before = self._h
        if self._enabled and not self._quick_stopped:
            lo, hi = self.params.lift_stroke_m
            target = self._zero_h + self._target_inc / self.params.lift_increments_per_m
            target = min(max(target, lo, self.floor_m), hi)
            self._h = _approach(self._h, target, self.params.lift_speed_mps * dt)
        if self._enabled:
            current = LIFT_IDLE_A + LIFT_A_PER_KG * max(self.load_kg, 0.0)
            if self._h != before:
                current += LIFT_MOVING_A
            current += float(self.rng.normal(0.0, LIFT_NOISE_A))
            self._current = min(max(current, 0.0), self.params.max_motor_current_a)
        else:
            self._current = 0.0

    @property
    def height_m_true(self) -> float:
        return self._h

    @property
    def position_increments(self) -> int:
        return round((self._h - self._zero_h) * self.params.lift_increments_per_m)

    @property
    def offset_increments_true(self) -> int:
        """What the encoder reads at the bottom of the stroke (what homing must find)."""
        return round((self.params.lift_stroke_m[0] - self._zero_h) * self.params.lift_increments_per_m)

    @property
    def digital_inputs(self) -> int:
        """Bit 0: the lower end switch."""
        return 1 if self._h - self.params.lift_stroke_m[0] <= LIFT_SWITCH_M else 0

    @property
    def current_a(self) -> float:
        return self._current
