"""CiA 402 device control of the drive: controlword writes, state entries, faults, fault reset,
the error history (0x1001, 0x1003) and the mode of operation; the state machine itself is
:mod:`.cia402`, the profile position and homing bits of the controlword :mod:`.profile_modes`."""

from __future__ import annotations

import logging

from . import od
from .cia402 import POWERED_STATES, Action, Cia402State, decode_command, transition
from .sdo import _abort

logger = logging.getLogger(__name__)


class DeviceControl:
    """The CiA 402 side of :class:`~.drive.Epos4Drive` (a base class of it)."""

    def _set_controlword(self, value: int) -> None:
        if value == self._controlword and self._state is Cia402State.OPERATION_ENABLED:
            return  # the cyclic "enable operation" of every RPDO: nothing to evaluate
        with self._lock:
            old = self._controlword
            self._controlword = value
            if value & od.CW_FAULT_RESET and not old & od.CW_FAULT_RESET:
                # A fault reset edge is a command of its own: the other bits are evaluated on the next write.
                if self._state == Cia402State.FAULT:
                    self._fault_reset()
                return
            cmd = decode_command(value)
            new, action = transition(self._state, cmd, self._qs_option)
            if new != self._state or action != Action.NONE:
                self._enter(new, action)
            if (self._mode == od.MODE_PP or self._mode == od.MODE_HMM) \
                    and self._state is Cia402State.OPERATION_ENABLED:
                self._profile_control(old, value)

    def _enter(self, state: Cia402State, action: Action) -> None:
        m = self.motor
        if action == Action.ENABLE:
            # The EPOS4 starts from the actual position; the first SYNC then takes 0x607A.
            self._ref_from = self._ref_to = self._demand = m.position
            self._ref_t = 0.0
            self._latched_target = None
            self._clear_queue()
            self._reset_profile()
        elif action == Action.BRAKE:
            m.brake()
            self._demand = m.position
        elif action == Action.QUICK_STOP:
            self._after_stop = (Cia402State.SWITCH_ON_DISABLED if self._qs_option in (1, 2)
                                else Cia402State.QUICK_STOP_ACTIVE)
        logger.debug('node %d: %s -> %s (%s)', self.node_id, self._state.name, state.name, action.value)
        if state is not Cia402State.OPERATION_ENABLED:
            self._catch_up = None
        self._state = state

    def _history_entry(self, k: int) -> int:
        if k > len(self._error_history):
            raise _abort(od.ABORT_NO_DATA, f'error history has {len(self._error_history)} entries')
        return self._error_history[k - 1]

    def _clear_error_history(self, value: int) -> None:
        if value != 0:
            raise _abort(od.ABORT_VALUE_RANGE, 'only 0 may be written to 0x1003:00')
        self._error_history.clear()

    def _raise_fault(self, code: int, *, ramp: bool) -> None:
        self._error_history.insert(0, code)  # every error is logged, also one raised while in fault
        del self._error_history[8:]
        if self._state in (Cia402State.FAULT, Cia402State.FAULT_REACTION_ACTIVE):
            logger.info('node %d: error 0x%04X while already in fault 0x%04X', self.node_id, code, self._fault_code)
            return
        self._fault_code = code
        self._error_register = od.error_register_for(code)
        self._catch_up = None
        self._emcy(code)
        logger.info('node %d: fault 0x%04X (%s) in %s', self.node_id, code, od.ERROR_NAMES.get(code, 'unknown'),
                    self._state.name)
        if ramp and self._state in POWERED_STATES and not self.motor.at_rest:
            self._state = Cia402State.FAULT_REACTION_ACTIVE
        else:
            self.motor.brake()
            self._demand = self.motor.position
            self._state = Cia402State.FAULT

    def _fault_reset(self) -> None:
        self._fault_code = od.ERR_NONE
        self._error_register = 0
        self._following_error = False
        # the heartbeat consumer (CiA 301) is not reset: a master whose heartbeat was being
        # received stays supervised, and one that dies right after the reset still faults the drive
        self._state = Cia402State.SWITCH_ON_DISABLED
        self._emcy(od.ERR_NONE)
        logger.info('node %d: fault reset', self.node_id)

    def _set_mode(self, value: int) -> None:
        if value not in od.EMULATED_MODES:
            raise _abort(od.ABORT_VALUE_RANGE, f'mode of operation {value} is not emulated (0, 1 PP, 6 HMM, 8 CSP)')
        with self._lock:
            if value != self._mode:
                self._mode = value
                self._ref_from = self._ref_to = self._demand = self.motor.position
                self._ref_t = 0.0
                self._clear_queue()
                self._reset_profile()

    def _set_target(self, value: int) -> None:
        self._target = value
