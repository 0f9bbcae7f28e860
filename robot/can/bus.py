"""CAN bus configuration: python-can interface, channel and bitrate, from the environment.

The default is python-can's ``virtual`` interface (the simulated drives listen there); a real
adapter is a matter of configuration alone, e.g. ``FORKLIFT_CAN_INTERFACE=pcan
FORKLIFT_CAN_CHANNEL=PCAN_USBBUS1`` (the thesis' PEAK PCAN-USB) or ``socketcan`` / ``can0``.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass

import can

KNOWN_INTERFACES = frozenset(can.interfaces.VALID_INTERFACES)
DEFAULT_BITRATE = 500_000


@dataclass(frozen=True)
class CanBusConfig:
    interface: str = "virtual"
    channel: str = "forklift"
    bitrate: int = DEFAULT_BITRATE

    def __post_init__(self) -> None:
        if not self.interface:
            raise ValueError("CAN interface must not be empty")
        if self.interface not in KNOWN_INTERFACES:
            known = ", ".join(sorted(KNOWN_INTERFACES))
            raise ValueError(f"unknown CAN interface {self.interface!r}; python-can knows {known}")
        if not self.channel:
            raise ValueError("CAN channel must not be empty")
        if not 10_000 <= self.bitrate <= 1_000_000:
            raise ValueError(f"CAN bitrate must be within 10 kbit/s..1 Mbit/s, got {self.bitrate}")

    @property
    def is_virtual(self) -> bool:
        return self.interface == "virtual"

    @classmethod
    def from_env(cls, env: Mapping[str, str] | None = None) -> CanBusConfig:
        """Read FORKLIFT_CAN_INTERFACE / _CHANNEL / _BITRATE (defaults: virtual, forklift, 500000)."""
        env = os.environ if env is None else env
        raw_bitrate = env.get("FORKLIFT_CAN_BITRATE", str(DEFAULT_BITRATE))
        try:
            bitrate = int(raw_bitrate)
        except ValueError:
            raise ValueError(f"FORKLIFT_CAN_BITRATE must be an integer, got {raw_bitrate!r}") from None
        return cls(
            interface=env.get("FORKLIFT_CAN_INTERFACE", "virtual"),
            channel=env.get("FORKLIFT_CAN_CHANNEL", "forklift"),
            bitrate=bitrate,
        )

    def open(self) -> can.BusABC:
        """A python-can bus for this configuration (the virtual interface ignores the bitrate)."""
        if self.is_virtual:
            return can.Bus(interface="virtual", channel=self.channel)
        return can.Bus(interface=self.interface, channel=self.channel, bitrate=self.bitrate)
