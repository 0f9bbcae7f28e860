"""CC/CV charging of a battery pack in a slot: pure functions of the state of charge and robot time.

A lithium-ion pack charges at constant current (here: constant power, the charger's rating) up to
about 80 % and then at constant voltage, where the current tapers off as the pack fills. The taper
is modelled as a power proportional to the charge still missing, ``P = P_max * (100 - soc) /
(100 - cv_start)``, which is exponential in time; below ``floor`` of the rating the charger keeps
that floor so a pack reaches 100 % in finite time. All figures are *assumed* (the thesis gives
none): see ``ChargerModel``'s defaults and the station settings.

Everything here is closed form: ``advance`` moves a state of charge by any time step exactly (a
run at ``sim_speed max`` and one in real time give the same curve), and ``time_to`` gives the ETA
the swap jobs show while they wait for a charged pack.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class ChargerModel:
    power_kw: float = 50.0  # *assumed*: a DC charger per slot
    cv_start: float = 80.0  # % where constant voltage (the taper) begins, *assumed*
    floor: float = 0.05  # the smallest fraction of the rating the taper falls to, *assumed*

    def __post_init__(self) -> None:
        if not self.power_kw > 0:
            raise ValueError(f"charger power must be positive, got {self.power_kw} kW")
        if not 0 < self.cv_start < 100:
            raise ValueError(f"cv_start must lie in (0, 100) %, got {self.cv_start}")
        if not 0 < self.floor <= 1:
            raise ValueError(f"floor must lie in (0, 1], got {self.floor}")

    def cc_rate(self, capacity_kwh: float) -> float:
        """% per second at full power."""
        return self.power_kw / capacity_kwh * 100.0 / 3600.0

    @property
    def _span(self) -> float:
        return 100.0 - self.cv_start

    @property
    def _floor_soc(self) -> float:
        """Above this state of charge the taper has reached its floor (linear again)."""
        return 100.0 - self.floor * self._span

    def advance(self, soc: float, dt_s: float, capacity_kwh: float) -> float:
        """The state of charge after charging ``dt_s`` seconds from ``soc``."""
        if dt_s <= 0 or soc >= 100.0:
            return min(soc, 100.0)
        r = self.cc_rate(capacity_kwh)
        t = dt_s
        if soc < self.cv_start:  # constant power
            need = (self.cv_start - soc) / r
            if t <= need:
                return soc + r * t
            soc, t = self.cv_start, t - need
        if soc < self._floor_soc:  # taper: d(soc)/dt = r * (100 - soc) / span
            k = r / self._span
            need = math.log((100.0 - soc) / (100.0 - self._floor_soc)) / k
            if t <= need:
                return 100.0 - (100.0 - soc) * math.exp(-k * t)
            soc, t = self._floor_soc, t - need
        return min(100.0, soc + r * self.floor * t)

    def time_to(self, soc: float, target: float, capacity_kwh: float) -> float:
        """Seconds of charging from ``soc`` until ``target`` % (0 when already there)."""
        target = min(target, 100.0)
        if soc >= target:
            return 0.0
        r = self.cc_rate(capacity_kwh)
        total = 0.0
        if soc < self.cv_start:
            upto = min(target, self.cv_start)
            total += (upto - soc) / r
            soc = upto
        if soc >= target:
            return total
        if soc < self._floor_soc:
            upto = min(target, self._floor_soc)
            total += math.log((100.0 - soc) / (100.0 - upto)) / (r / self._span)
            soc = upto
        if soc < target:
            total += (target - soc) / (r * self.floor)
        return total

    def energy_kwh(self, soc_from: float, soc_to: float, capacity_kwh: float) -> float:
        """Energy put into the pack between two states of charge (for the cycle count)."""
        return max(0.0, soc_to - soc_from) / 100.0 * capacity_kwh
