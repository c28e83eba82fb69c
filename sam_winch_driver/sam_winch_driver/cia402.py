"""CiA 402 power state machine: statusword decoding and the controlword that moves a drive on.

The masks and command words come from ``canopen.profiles.p402.State402``; the state numbering
is ``sam_msgs/DriveStatus.STATE_*`` so the node can copy it into messages without a table.
"""

from __future__ import annotations

from enum import IntEnum

from canopen.profiles.p402 import State402


class DriveState(IntEnum):
    """CiA 402 states, numbered as ``sam_msgs/DriveStatus.STATE_*``."""

    UNKNOWN = 0
    NOT_READY_TO_SWITCH_ON = 1
    SWITCH_ON_DISABLED = 2
    READY_TO_SWITCH_ON = 3
    SWITCHED_ON = 4
    OPERATION_ENABLED = 5
    QUICK_STOP_ACTIVE = 6
    FAULT_REACTION_ACTIVE = 7
    FAULT = 8

    @property
    def label(self) -> str:
        """Readable name as CiA 402 writes it, e.g. 'OPERATION ENABLED'."""
        return self.name.replace('_', ' ')


# Decoding order matters only for clarity: the masks are mutually exclusive.
_DECODE: tuple[tuple[int, int, DriveState], ...] = tuple(
    (mask, value, DriveState[name.replace(' ', '_')]) for name, (mask, value) in State402.SW_MASK.items())

# Controlword commands (CiA 402 §6.2); bit 7 = fault reset (acts on its rising edge).
CW_DISABLE_VOLTAGE = State402.CW_DISABLE_VOLTAGE  # 0x0000
CW_QUICK_STOP = State402.CW_QUICK_STOP  # 0x0002
CW_SHUTDOWN = State402.CW_SHUTDOWN  # 0x0006
CW_SWITCH_ON = State402.CW_SWITCH_ON  # 0x0007
CW_ENABLE_OPERATION = State402.CW_OPERATION_ENABLED  # 0x000F
CW_FAULT_RESET = 0x0080

# Statusword bits used besides the state.
SW_VOLTAGE_ENABLED = 1 << 4
SW_WARNING = 1 << 7
SW_REMOTE = 1 << 9
SW_TARGET_REACHED = 1 << 10
SW_INTERNAL_LIMIT = 1 << 11
SW_FOLLOWING_ERROR = 1 << 13  # CSP: following error


def decode_state(statusword: int) -> DriveState:
    """CiA 402 state encoded in a statusword (0x6041)."""
    for mask, value, state in _DECODE:
        if statusword & mask == value:
            return state
    return DriveState.UNKNOWN


#: The controlword that takes a drive one transition closer to OPERATION ENABLED (CiA 402 Fig. 6.3).
_TOWARDS_ENABLED: dict[DriveState, int] = {
    DriveState.NOT_READY_TO_SWITCH_ON: CW_DISABLE_VOLTAGE,  # transition 1 is automatic
    DriveState.SWITCH_ON_DISABLED: CW_SHUTDOWN,  # 2
    DriveState.READY_TO_SWITCH_ON: CW_SWITCH_ON,  # 3
    DriveState.SWITCHED_ON: CW_ENABLE_OPERATION,  # 4
    DriveState.OPERATION_ENABLED: CW_ENABLE_OPERATION,  # stay
    # 12 (disable voltage) rather than 16: transition 16 is optional and depends on 0x605A,
    # so leaving quick stop through SWITCH ON DISABLED works on every drive.
    DriveState.QUICK_STOP_ACTIVE: CW_DISABLE_VOLTAGE,
    DriveState.FAULT_REACTION_ACTIVE: CW_DISABLE_VOLTAGE,  # 14 is automatic
    DriveState.FAULT: CW_DISABLE_VOLTAGE,  # fault reset is an explicit, edge-triggered step
    DriveState.UNKNOWN: CW_DISABLE_VOLTAGE,
}

#: The controlword that takes a drive towards READY TO SWITCH ON (power stage off, brake on).
_TOWARDS_DISABLED: dict[DriveState, int] = {
    DriveState.SWITCH_ON_DISABLED: CW_SHUTDOWN,
    DriveState.READY_TO_SWITCH_ON: CW_SHUTDOWN,
    DriveState.SWITCHED_ON: CW_SHUTDOWN,  # 6
    DriveState.OPERATION_ENABLED: CW_SHUTDOWN,  # 8
    DriveState.QUICK_STOP_ACTIVE: CW_DISABLE_VOLTAGE,  # 12
}


def controlword_towards_enabled(state: DriveState) -> int:
    """Controlword for the next step from ``state`` to OPERATION ENABLED (never a fault reset)."""
    return _TOWARDS_ENABLED[state]


def controlword_towards_disabled(state: DriveState) -> int:
    """Controlword for the next step from ``state`` to READY TO SWITCH ON."""
    return _TOWARDS_DISABLED.get(state, CW_DISABLE_VOLTAGE)


def controlword_quick_stop(state: DriveState) -> int:
    """Controlword that stops a drive: quick stop from OPERATION ENABLED, hold otherwise.

    Quick stop (transition 11) exists only from OPERATION ENABLED; a drive that is not moving
    is kept where it is (SWITCHED ON and below stay, QUICK STOP ACTIVE stays).
    """
    if state in (DriveState.OPERATION_ENABLED, DriveState.QUICK_STOP_ACTIVE):
        return CW_QUICK_STOP
    if state in (DriveState.SWITCHED_ON, DriveState.READY_TO_SWITCH_ON):
        return CW_SHUTDOWN  # 6 from SWITCHED ON: power stage off
    return CW_DISABLE_VOLTAGE


def is_faulted(state: DriveState) -> bool:
    return state in (DriveState.FAULT, DriveState.FAULT_REACTION_ACTIVE)
