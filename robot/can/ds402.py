"""DSP-402 power state machine: statusword decoding and the controlwords that walk it.

Plain functions, no I/O: the host side asks ``next_controlword(state)`` for the command that moves
a drive one step towards Operation Enabled (the thesis' fig. 5.9), and the simulated controllers
use the same state names and bit masks so both sides speak one language.
"""

from __future__ import annotations

from enum import StrEnum


class State(StrEnum):
    NOT_READY_TO_SWITCH_ON = "NOT READY TO SWITCH ON"
    SWITCH_ON_DISABLED = "SWITCH ON DISABLED"
    READY_TO_SWITCH_ON = "READY TO SWITCH ON"
    SWITCHED_ON = "SWITCHED ON"
    OPERATION_ENABLED = "OPERATION ENABLED"
    QUICK_STOP_ACTIVE = "QUICK STOP ACTIVE"
    FAULT_REACTION_ACTIVE = "FAULT REACTION ACTIVE"
    FAULT = "FAULT"


# Statusword bits
SW_READY_TO_SWITCH_ON = 1 << 0
SW_SWITCHED_ON = 1 << 1
SW_OPERATION_ENABLED = 1 << 2
SW_FAULT = 1 << 3
SW_VOLTAGE_ENABLED = 1 << 4
SW_QUICK_STOP = 1 << 5  # 1 = quick stop NOT active
SW_SWITCH_ON_DISABLED = 1 << 6
SW_WARNING = 1 << 7
SW_REMOTE = 1 << 9
SW_TARGET_REACHED = 1 << 10
SW_INTERNAL_LIMIT = 1 << 11
SW_FOLLOWING_ERROR = 1 << 13

# (mask, value) -> state, as in DSP-402
_PATTERNS = [
    (0x4F, 0x00, State.NOT_READY_TO_SWITCH_ON),
    (0x4F, 0x40, State.SWITCH_ON_DISABLED),
    (0x6F, 0x21, State.READY_TO_SWITCH_ON),
    (0x6F, 0x23, State.SWITCHED_ON),
    (0x6F, 0x27, State.OPERATION_ENABLED),
    (0x6F, 0x07, State.QUICK_STOP_ACTIVE),
    (0x4F, 0x0F, State.FAULT_REACTION_ACTIVE),
    (0x4F, 0x08, State.FAULT),
]

STATE_BITS = {
    State.NOT_READY_TO_SWITCH_ON: 0x00,
    State.SWITCH_ON_DISABLED: 0x40,
    State.READY_TO_SWITCH_ON: 0x21,
    State.SWITCHED_ON: 0x23,
    State.OPERATION_ENABLED: 0x27,
    State.QUICK_STOP_ACTIVE: 0x07,
    State.FAULT_REACTION_ACTIVE: 0x0F,
    State.FAULT: 0x08,
}

# Controlword commands (bits 0..3 and 7)
CW_SHUTDOWN = 0x06
CW_SWITCH_ON = 0x07
CW_ENABLE_OPERATION = 0x0F
CW_DISABLE_VOLTAGE = 0x00
CW_QUICK_STOP = 0x02
CW_DISABLE_OPERATION = 0x07
CW_FAULT_RESET = 0x80


def decode_state(statusword: int) -> State:
    for mask, value, state in _PATTERNS:
        if statusword & mask == value:
            return state
    raise ValueError(f"statusword 0x{statusword:04X} matches no DSP-402 state")


def next_controlword(state: State) -> int | None:
    """The controlword that moves a drive one step towards Operation Enabled (None: already there).

    From FAULT the step is a fault reset (bit 7; the caller must send it as a rising edge, i.e.
    after a controlword without bit 7). A drive in FAULT REACTION ACTIVE or NOT READY must be
    waited for: that returns 0 (disable voltage), which changes nothing in those states.
    """
    return {
        State.NOT_READY_TO_SWITCH_ON: CW_DISABLE_VOLTAGE,
        State.SWITCH_ON_DISABLED: CW_SHUTDOWN,
        State.READY_TO_SWITCH_ON: CW_SWITCH_ON,
        State.SWITCHED_ON: CW_ENABLE_OPERATION,
        State.OPERATION_ENABLED: None,
        State.QUICK_STOP_ACTIVE: CW_ENABLE_OPERATION,
        State.FAULT_REACTION_ACTIVE: CW_DISABLE_VOLTAGE,
        State.FAULT: CW_FAULT_RESET,
    }[state]


def command_name(controlword: int) -> str:
    """Which DSP-402 command a controlword carries (for logs and the simulated drive)."""
    if controlword & CW_FAULT_RESET:
        return "fault reset"
    low = controlword & 0x0F
    if low & 0x02 == 0:
        return "disable voltage"
    if low & 0x06 == 0x02:
        return "quick stop"
    if low & 0x07 == 0x06:
        return "shutdown"
    if low == 0x07:
        return "switch on"
    if low == 0x0F:
        return "enable operation"
    return "unknown"
