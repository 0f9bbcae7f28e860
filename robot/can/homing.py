"""Steering homing with the two inductive end switches, after the thesis' fig. 5.10.

The steering encoder is relative: at power-up it counts 0 wherever the wheel happens to be. The
routine, in velocity mode: a coarse search towards the +97.2 deg switch (0x60FD bit 0); if the
wheel started out of bounds (beyond the switch plate) it meets the mechanical stop instead, seen
as no increment change, the current limit, or more than 210 deg of travel, and turns back. Then a
refined search: back off, approach again slowly (the switch's detection jitter grows with speed),
note the increments. The same for the other switch (bit 1). The centre between the two is the
straight-ahead zero, the two known switch angles give the increments per degree; the drive is put
back into position mode and turned to zero.

Every step is one PDO exchange plus a sleep on the master's clock, so the routine runs in
simulated time as fast as the machine allows, or in real time against real drives.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

from robot.can import od as odx
from robot.can.master import DriveMaster


class HomingError(RuntimeError):
    """Homing failed (a switch was not found): the user has to check the hardware and restart."""


@dataclass(frozen=True)
class HomingConfig:
    coarse_deg_s: float = 30.0  # fast enough to be quick, slow enough to spare the switch plate
    fine_deg_s: float = 2.0
    backoff_deg: float = 1.5  # how far inside the switch the refined approach starts
    poll_s: float = 0.01
    stall_time_s: float = 0.25  # no increment change this long while turning: a mechanical stop
    stall_increments: int = 3
    max_travel_deg: float = 210.0
    settle_timeout_s: float = 5.0
    total_timeout_s: float = 120.0

    def __post_init__(self) -> None:
        for name in ("coarse_deg_s", "fine_deg_s", "backoff_deg", "poll_s", "stall_time_s", "max_travel_deg"):
            if not getattr(self, name) > 0:
                raise ValueError(f"homing {name} must be positive")
        if self.fine_deg_s > self.coarse_deg_s:
            raise ValueError("homing fine speed must not exceed the coarse speed")


@dataclass
class HomingResult:
    ok: bool
    offset_increments: int = 0
    increments_per_degree: float = 0.0
    plus_switch_increments: int = 0
    minus_switch_increments: int = 0
    out_of_bounds: bool = False
    out_of_bounds_reason: str = ""
    duration_s: float = 0.0
    phases: list[str] = field(default_factory=list)
    error: str = ""

    def to_dict(self) -> dict:
        return asdict(self)


class _Homing:
    def __init__(self, master: DriveMaster, config: HomingConfig) -> None:
        if master.steering is None:
            raise ValueError("the master has no steering drive (call start() first)")
        self.m = master
        self.st = master.steering
        self.cfg = config
        p = master.params
        self.nominal_inc_per_deg = p.steering_increments_per_180deg / 180.0
        self.rpm_per_deg_s = self.nominal_inc_per_deg * 60.0 / p.steering_increments_per_motor_rev
        self.switch_deg = math.degrees(p.steering_switch_rad)
        self.t0 = master.clock.now()
        self.result = HomingResult(ok=False)

    # --- primitives ----------------------------------------------------------------------
    def poll(self) -> None:
        self.m.exchange()
        if self.m.clock.now() - self.t0 > self.cfg.total_timeout_s:
            raise HomingError(f"homing took longer than {self.cfg.total_timeout_s} s")
        if "steering" in self.m.faulted():
            raise HomingError(f"steering drive fault during homing: {self.m.active_faults()}")

    def bit(self, mask: int) -> bool:
        return bool(self.st.digital_inputs & mask)

    def turn(self, deg_s: float, until, max_travel_deg: float | None = None) -> str:
        """Turn at ``deg_s`` until ``until()`` holds ("done") or a stop is met (stall, current, travel)."""
        self.st.set_velocity_rpm(deg_s * self.rpm_per_deg_s)
        self.poll()
        start = self.st.position_increments
        last_change_pos, last_change_t = start, self.m.clock.now()
        max_travel = (max_travel_deg or self.cfg.max_travel_deg) * self.nominal_inc_per_deg
        while True:
            if until():
                return "done"
            pos = self.st.position_increments
            now = self.m.clock.now()
            if abs(pos - last_change_pos) >= self.cfg.stall_increments:
                last_change_pos, last_change_t = pos, now
            elif now - last_change_t >= self.cfg.stall_time_s:
                return "stall"
            if self.st.current_a >= 0.95 * self.m.params.max_motor_current_a:
                return "current"
            if abs(pos - start) > max_travel:
                return "travel"
            self.m.sleep(self.cfg.poll_s)
            self.poll()

    def halt(self) -> None:
        """Velocity 0 and wait until the encoder stands still."""
        self.st.set_velocity_rpm(0)
        self.poll()
        still_since = self.m.clock.now()
        last = self.st.position_increments
        deadline = self.m.clock.now() + self.cfg.settle_timeout_s
        while self.m.clock.now() < deadline:
            self.m.sleep(self.cfg.poll_s)
            self.poll()
            if self.st.position_increments != last:
                last = self.st.position_increments
                still_since = self.m.clock.now()
            elif self.m.clock.now() - still_since >= 3 * self.cfg.poll_s:
                return

    def phase(self, name: str) -> None:
        self.result.phases.append(f"{self.m.clock.now() - self.t0:.2f}s {name}")

    # --- the routine --------------------------------------------------------------------
    def find_switch(self, sign: int, mask: int, first: bool) -> int:
        """Coarse search, (out-of-bounds turn-back), back-off and refined search for one switch."""
        name = "+" if sign > 0 else "-"
        c, f = self.cfg.coarse_deg_s * sign, self.cfg.fine_deg_s * sign
        if self.bit(mask):
            self.phase(f"start on the {name} switch")
        else:
            self.phase(f"coarse search {name}")
            travel = self.cfg.max_travel_deg if first else self.cfg.max_travel_deg + 20
            reason = self.turn(c, lambda: self.bit(mask), max_travel_deg=travel)
            if reason != "done":
                if not first:
                    raise HomingError(f"{name} end switch not found ({reason})")
                # Out of bounds: beyond the switch plate, against the mechanical stop. Turn back.
                self.result.out_of_bounds = True
                self.result.out_of_bounds_reason = reason
                self.phase(f"out of bounds ({reason}), turning back")
                self.halt()
                reason = self.turn(-c, lambda: self.bit(mask), max_travel_deg=30.0)
                if reason != "done":
                    raise HomingError(f"{name} end switch not found after turning back ({reason})")
        # Now on the switch: leave it inwards, then back off a little further.
        self.phase(f"back off {name}")
        self.turn(-c, lambda: not self.bit(mask), max_travel_deg=30.0)
        if self.bit(mask):
            raise HomingError(f"could not leave the {name} end switch")
        edge = self.st.position_increments
        self.turn(-c, lambda: abs(self.st.position_increments - edge) >= self.cfg.backoff_deg
                  * self.nominal_inc_per_deg, max_travel_deg=30.0)
        self.halt()
        self.phase(f"refined search {name}")
        reason = self.turn(f, lambda: self.bit(mask), max_travel_deg=self.cfg.backoff_deg + 5.0)
        if reason != "done":
            raise HomingError(f"{name} end switch lost in the refined search ({reason})")
        found = self.st.position_increments
        self.halt()
        return found

    def run(self) -> HomingResult:
        r = self.result
        st = self.st
        try:
            self.poll()
            st.set_mode(odx.MODE_VELOCITY)
            r.plus_switch_increments = self.find_switch(+1, 1, first=True)
            r.minus_switch_increments = self.find_switch(-1, 2, first=False)
            span = r.plus_switch_increments - r.minus_switch_increments
            if span <= 0:
                raise HomingError(f"switch positions are inverted (+{r.plus_switch_increments}, "
                                  f"-{r.minus_switch_increments})")
            r.increments_per_degree = span / (2.0 * self.switch_deg)
            r.offset_increments = round((r.plus_switch_increments + r.minus_switch_increments) / 2)
            self.phase("to zero in position mode")
            st.set_mode(odx.MODE_POSITION)
            st.set_homing_result(r.offset_increments, r.increments_per_degree * 180.0 / math.pi)
            st.target_increments = r.offset_increments
            deadline = self.m.clock.now() + self.cfg.settle_timeout_s
            while abs(st.position_increments - r.offset_increments) > 2:
                if self.m.clock.now() > deadline:
                    raise HomingError("steering did not reach zero after homing")
                self.m.sleep(self.cfg.poll_s)
                self.poll()
            r.ok = True
        except HomingError as exc:
            r.error = str(exc)
            st.set_velocity_rpm(0)
        r.duration_s = self.m.clock.now() - self.t0
        return r


def home_steering(master: DriveMaster, config: HomingConfig | None = None) -> HomingResult:
    """Home the steering drive of a started master; on success the drive's units use the result."""
    return _Homing(master, config or HomingConfig()).run()


@dataclass(frozen=True)
class LiftHomingConfig:
    step_m: float = 0.01  # the target is kept this far below the axis while it searches down
    clear_m: float = 0.02  # starting on the switch: first up this far, then down onto it again
    switch_height_m: float = 0.002  # the switch is made this far above the stroke's bottom *assumed*
    poll_s: float = 0.01
    timeout_s: float = 20.0  # the full 0.30 m stroke takes 6 s at 0.05 m/s

    def __post_init__(self) -> None:
        for name in ("step_m", "clear_m", "poll_s", "timeout_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"lift homing {name} must be positive")


@dataclass
class LiftHomingResult:
    ok: bool
    offset_increments: int = 0
    started_on_switch: bool = False
    duration_s: float = 0.0
    error: str = ""


def home_lift(master: DriveMaster, config: LiftHomingConfig | None = None) -> LiftHomingResult:
    """Home the lift on its lower end switch (0x60FD bit 0, read by SDO): its encoder is relative.

    In position mode the target is kept ``step_m`` below the axis until the switch is made (from on
    the switch: up ``clear_m`` first, so the switch is always met from above). The increments there,
    less the switch's height, are the bottom of the stroke: lift height 0. The axis then goes to 0.
    """
    cfg = config or LiftHomingConfig()
    lift = master.lift
    if lift is None:
        raise ValueError("the master has no lift drive (call start() first)")
    k = master.params.lift_increments_per_m
    t0 = master.clock.now()
    r = LiftHomingResult(ok=False)

    def poll() -> bool:
        master.sleep(cfg.poll_s)
        master.exchange()
        if master.clock.now() - t0 > cfg.timeout_s:
            raise HomingError(f"lift homing took longer than {cfg.timeout_s} s")
        if "lift" in master.faulted():
            raise HomingError(f"lift drive fault during homing: {master.active_faults()}")
        return bool(lift.read_digital_inputs() & 1)

    try:
        master.exchange()
        on = bool(lift.read_digital_inputs() & 1)
        r.started_on_switch = on
        if on:
            start = lift.position_increments
            lift.target_increments = start + round(cfg.clear_m * k)
            while on or lift.position_increments < start + round(0.9 * cfg.clear_m * k):
                on = poll()
        while not on:
            lift.target_increments = lift.position_increments - round(cfg.step_m * k)
            on = poll()
        r.offset_increments = lift.position_increments - round(cfg.switch_height_m * k)
        lift.set_homing_result(r.offset_increments)
        lift.set_height_m(0.0)
        while abs(lift.position_increments - lift.target_increments) > 2:
            poll()
        r.ok = True
    except HomingError as exc:
        r.error = str(exc)
        lift.target_increments = lift.position_increments
    r.duration_s = master.clock.now() - t0
    return r
