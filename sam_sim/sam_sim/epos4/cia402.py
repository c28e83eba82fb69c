"""CiA 402 power state machine of the EPOS4, as pure functions (no CAN, no time).

The drive (:mod:`.device_control`) owns the state and calls :func:`decode_command` /
:func:`transition` on every controlword write, and :func:`statusword` to publish the state.
Transition numbers in the comments are those of CiA 402 (IEC 61800-7-201) Figure "State
machine": 2 shutdown, 3 switch on, 4 enable operation, 5 disable operation, 6 shutdown,
7 disable voltage / quick stop, 8 shutdown, 9 disable voltage, 10 disable voltage / quick
stop, 11 quick stop, 12 disable voltage (or end of a 1/2 quick stop), 13/14 fault
(reaction), 15 fault reset, 16 enable operation out of quick stop active (options 5..8).
"""

from __future__ import annotations

import enum
from typing import NamedTuple

from . import od


class Cia402State(enum.IntEnum):
    """Power states of a CiA 402 drive."""

    NOT_READY_TO_SWITCH_ON = 0
    SWITCH_ON_DISABLED = 1
    READY_TO_SWITCH_ON = 2
    SWITCHED_ON = 3
    OPERATION_ENABLED = 4
    QUICK_STOP_ACTIVE = 5
    FAULT_REACTION_ACTIVE = 6
    FAULT = 7


#: Statusword bits 0..6 of each state (EPOS4 values; bit 4 "voltage enabled" = power stage on).
STATE_BITS: dict[Cia402State, int] = {
    Cia402State.NOT_READY_TO_SWITCH_ON: 0x0000,
    Cia402State.SWITCH_ON_DISABLED: od.SW_SWITCH_ON_DISABLED,
    Cia402State.READY_TO_SWITCH_ON: od.SW_QUICK_STOP | od.SW_READY_TO_SWITCH_ON,
    Cia402State.SWITCHED_ON: od.SW_QUICK_STOP | od.SW_SWITCHED_ON | od.SW_READY_TO_SWITCH_ON,
    Cia402State.OPERATION_ENABLED: (od.SW_QUICK_STOP | od.SW_VOLTAGE_ENABLED | od.SW_OPERATION_ENABLED
                                    | od.SW_SWITCHED_ON | od.SW_READY_TO_SWITCH_ON),
    Cia402State.QUICK_STOP_ACTIVE: (od.SW_VOLTAGE_ENABLED | od.SW_OPERATION_ENABLED | od.SW_SWITCHED_ON
                                    | od.SW_READY_TO_SWITCH_ON),
    Cia402State.FAULT_REACTION_ACTIVE: (od.SW_VOLTAGE_ENABLED | od.SW_FAULT | od.SW_OPERATION_ENABLED
                                        | od.SW_SWITCHED_ON | od.SW_READY_TO_SWITCH_ON),
    Cia402State.FAULT: od.SW_FAULT,
}

#: (mask, value) of the statusword that identifies each state (CiA 402 table).
STATE_PATTERNS: dict[Cia402State, tuple[int, int]] = {
    Cia402State.NOT_READY_TO_SWITCH_ON: (0x4F, 0x00),
    Cia402State.SWITCH_ON_DISABLED: (0x4F, 0x40),
    Cia402State.READY_TO_SWITCH_ON: (0x6F, 0x21),
    Cia402State.SWITCHED_ON: (0x6F, 0x23),
    Cia402State.OPERATION_ENABLED: (0x6F, 0x27),
    Cia402State.QUICK_STOP_ACTIVE: (0x6F, 0x07),
    Cia402State.FAULT_REACTION_ACTIVE: (0x4F, 0x0F),
    Cia402State.FAULT: (0x4F, 0x08),
}

#: States in which the power stage is on and the brake released (the motor is controlled).
POWERED_STATES = frozenset({Cia402State.OPERATION_ENABLED, Cia402State.QUICK_STOP_ACTIVE,
                            Cia402State.FAULT_REACTION_ACTIVE})


def state_from_statusword(statusword: int) -> Cia402State | None:
    """The state a statusword encodes (what a master decodes), or None if it matches none."""
    for state, (mask, value) in STATE_PATTERNS.items():
        if statusword & mask == value:
            return state
    return None


class Command(enum.Enum):
    """Device control commands encoded in controlword bits 0..3 (bit 7 handled separately)."""

    SHUTDOWN = 'shutdown'  # 0bx110
    SWITCH_ON = 'switch on'  # 0b0111 (= disable operation from OPERATION_ENABLED)
    ENABLE_OPERATION = 'enable operation'  # 0b1111 (= switch on + enable operation)
    DISABLE_VOLTAGE = 'disable voltage'  # 0bxx0x
    QUICK_STOP = 'quick stop'  # 0bx01x


def decode_command(controlword: int) -> Command:
    """The device control command of controlword bits 0..3 (CiA 402 Table "Command coding")."""
    if not controlword & od.CW_ENABLE_VOLTAGE:
        return Command.DISABLE_VOLTAGE
    if not controlword & od.CW_QUICK_STOP:
        return Command.QUICK_STOP
    if not controlword & od.CW_SWITCH_ON:
        return Command.SHUTDOWN
    if controlword & od.CW_ENABLE_OPERATION:
        return Command.ENABLE_OPERATION
    return Command.SWITCH_ON


class Action(enum.Enum):
    """What the drive must do physically on a transition."""

    NONE = 'none'
    ENABLE = 'enable'  # release the brake, demand = actual position, start controlling
    BRAKE = 'brake'  # power stage off, brake engaged: the position is frozen
    QUICK_STOP = 'quick stop'  # decelerate with 0x6085 (the state says where to go afterwards)


class Transition(NamedTuple):
    state: Cia402State
    action: Action


def transition(state: Cia402State, command: Command, quick_stop_option: int) -> Transition:
    """Next state and action for ``command`` in ``state`` (fault handling is the drive's).

    Commands that are not allowed in a state leave it unchanged (CiA 402: ignored).
    ``quick_stop_option`` is 0x605A; 0 disables the drive at once (no ramp).
    """
    S, C = Cia402State, Command
    keep = Transition(state, Action.NONE)
    if state == S.SWITCH_ON_DISABLED:
        if command == C.SHUTDOWN:  # 2
            return Transition(S.READY_TO_SWITCH_ON, Action.NONE)
        return keep
    if state == S.READY_TO_SWITCH_ON:
        if command == C.SWITCH_ON:  # 3
            return Transition(S.SWITCHED_ON, Action.NONE)
        if command == C.ENABLE_OPERATION:  # 3 + 4 in one write, as the EPOS4 accepts
            return Transition(S.OPERATION_ENABLED, Action.ENABLE)
        if command in (C.DISABLE_VOLTAGE, C.QUICK_STOP):  # 7
            return Transition(S.SWITCH_ON_DISABLED, Action.NONE)
        return keep
    if state == S.SWITCHED_ON:
        if command == C.ENABLE_OPERATION:  # 4
            return Transition(S.OPERATION_ENABLED, Action.ENABLE)
        if command == C.SHUTDOWN:  # 6
            return Transition(S.READY_TO_SWITCH_ON, Action.NONE)
        if command in (C.DISABLE_VOLTAGE, C.QUICK_STOP):  # 10
            return Transition(S.SWITCH_ON_DISABLED, Action.NONE)
        return keep
    if state == S.OPERATION_ENABLED:
        if command == C.SWITCH_ON:  # 5 disable operation
            return Transition(S.SWITCHED_ON, Action.BRAKE)
        if command == C.SHUTDOWN:  # 8
            return Transition(S.READY_TO_SWITCH_ON, Action.BRAKE)
        if command == C.DISABLE_VOLTAGE:  # 9
            return Transition(S.SWITCH_ON_DISABLED, Action.BRAKE)
        if command == C.QUICK_STOP:  # 11
            if quick_stop_option == 0:  # disable drive function: straight to 12
                return Transition(S.SWITCH_ON_DISABLED, Action.BRAKE)
            return Transition(S.QUICK_STOP_ACTIVE, Action.QUICK_STOP)
        return keep
    if state == S.QUICK_STOP_ACTIVE:
        if command == C.DISABLE_VOLTAGE:  # 12
            return Transition(S.SWITCH_ON_DISABLED, Action.BRAKE)
        if command == C.ENABLE_OPERATION and quick_stop_option in (5, 6, 7, 8):  # 16
            return Transition(S.OPERATION_ENABLED, Action.ENABLE)
        return keep
    # NOT_READY_TO_SWITCH_ON, FAULT_REACTION_ACTIVE, FAULT: no controlword transitions
    # (FAULT leaves only by a fault reset edge, handled by the drive).
    return keep


def statusword(state: Cia402State, *, remote: bool = True, warning: bool = False, target_reached: bool = False,
               internal_limit: bool = False, drive_follows: bool = False, following_error: bool = False,
               homed: bool = True) -> int:
    """Compose 0x6041 from the state and the mode-specific flags."""
    sw = STATE_BITS[state]
    if remote and state != Cia402State.NOT_READY_TO_SWITCH_ON:
        sw |= od.SW_REMOTE
    if warning:
        sw |= od.SW_WARNING
    if target_reached:
        sw |= od.SW_TARGET_REACHED
    if internal_limit:
        sw |= od.SW_INTERNAL_LIMIT
    if drive_follows:
        sw |= od.SW_DRIVE_FOLLOWS
    if following_error:
        sw |= od.SW_FOLLOWING_ERROR
    if homed:
        sw |= od.SW_HOMED
    return sw
