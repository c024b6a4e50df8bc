"""CiA 402 device profile: power states, controlword commands and their transitions.

The drive state machine of CiA 402 (IEC 61800-7-201) as data: `State` carries the statusword
bit pattern of each power state, `decode_command` reads a controlword with the Beckhoff SSC
command masks, and `TRANSITIONS` maps (state, command) to the next state with the standard's
transition numbers. Also the statusword / controlword bits the profile-position mode uses.
"""

from __future__ import annotations

from enum import Enum


class State(Enum):
    """CiA 402 power states with their statusword bits (mask 0x6F / 0x4F patterns)."""

    NOT_READY = 0x00
    SWITCH_ON_DISABLED = 0x40
    READY_TO_SWITCH_ON = 0x21
    SWITCHED_ON = 0x23
    OPERATION_ENABLED = 0x27
    QUICK_STOP_ACTIVE = 0x07
    FAULT_REACTION_ACTIVE = 0x0F
    FAULT = 0x08


class Command(Enum):
    """Controlword commands, decoded with the Beckhoff SSC masks."""

    DISABLE_VOLTAGE = "disable voltage"
    QUICK_STOP = "quick stop"
    SHUTDOWN = "shutdown"
    SWITCH_ON = "switch on / disable operation"
    ENABLE_OPERATION = "enable operation"


def decode_command(cw: int) -> Command | None:
    """The command in a controlword (None for bit patterns that are no command)."""
    if cw & 0x82 == 0x00:
        return Command.DISABLE_VOLTAGE
    if cw & 0x86 == 0x02:
        return Command.QUICK_STOP
    if cw & 0x87 == 0x06:
        return Command.SHUTDOWN
    if cw & 0x8F == 0x07:
        return Command.SWITCH_ON
    if cw & 0x8F == 0x0F:
        return Command.ENABLE_OPERATION
    return None


S, C = State, Command
#: (state, command) -> new state, with the CiA 402 transition numbers.
TRANSITIONS: dict[tuple[State, Command], State] = {
    (S.SWITCH_ON_DISABLED, C.SHUTDOWN): S.READY_TO_SWITCH_ON,  # 2
    (S.READY_TO_SWITCH_ON, C.SWITCH_ON): S.SWITCHED_ON,  # 3
    (S.READY_TO_SWITCH_ON, C.ENABLE_OPERATION): S.OPERATION_ENABLED,  # 3 + 4
    (S.SWITCHED_ON, C.ENABLE_OPERATION): S.OPERATION_ENABLED,  # 4
    (S.OPERATION_ENABLED, C.SWITCH_ON): S.SWITCHED_ON,  # 5
    (S.SWITCHED_ON, C.SHUTDOWN): S.READY_TO_SWITCH_ON,  # 6
    (S.READY_TO_SWITCH_ON, C.DISABLE_VOLTAGE): S.SWITCH_ON_DISABLED,  # 7
    (S.READY_TO_SWITCH_ON, C.QUICK_STOP): S.SWITCH_ON_DISABLED,  # 7
    (S.OPERATION_ENABLED, C.SHUTDOWN): S.READY_TO_SWITCH_ON,  # 8
    (S.OPERATION_ENABLED, C.DISABLE_VOLTAGE): S.SWITCH_ON_DISABLED,  # 9
    (S.SWITCHED_ON, C.DISABLE_VOLTAGE): S.SWITCH_ON_DISABLED,  # 10
    (S.SWITCHED_ON, C.QUICK_STOP): S.SWITCH_ON_DISABLED,  # 10
    (S.OPERATION_ENABLED, C.QUICK_STOP): S.QUICK_STOP_ACTIVE,  # 11
    (S.QUICK_STOP_ACTIVE, C.DISABLE_VOLTAGE): S.SWITCH_ON_DISABLED,  # 12
    (S.QUICK_STOP_ACTIVE, C.ENABLE_OPERATION): S.OPERATION_ENABLED,  # 16
}
#: Commands that leave the state as it is without being an error.
NO_OPS: set[tuple[State, Command]] = {
    (S.SWITCH_ON_DISABLED, C.DISABLE_VOLTAGE), (S.SWITCH_ON_DISABLED, C.QUICK_STOP),
    (S.READY_TO_SWITCH_ON, C.SHUTDOWN), (S.SWITCHED_ON, C.SWITCH_ON),
    (S.OPERATION_ENABLED, C.ENABLE_OPERATION), (S.QUICK_STOP_ACTIVE, C.QUICK_STOP),
}
#: A tuple, not a set: membership by identity, no Enum hash in the 1 kHz hot path.
POWERED = (S.OPERATION_ENABLED, S.QUICK_STOP_ACTIVE, S.FAULT_REACTION_ACTIVE)

# statusword bits
SW_VOLTAGE = 1 << 4
SW_REMOTE = 1 << 9
SW_TARGET_REACHED = 1 << 10
SW_LIMIT = 1 << 11
SW_SETPOINT_ACK = 1 << 12
SW_FOLLOWING_ERROR = 1 << 13
# controlword bits
CW_NEW_SETPOINT = 1 << 4
CW_IMMEDIATE = 1 << 5
CW_RELATIVE = 1 << 6
CW_FAULT_RESET = 1 << 7
CW_HALT = 1 << 8
