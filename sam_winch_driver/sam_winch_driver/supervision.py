"""Supervision: the checks that latch a drive's fault (heartbeat, NMT state, TPDO1 age, CiA 402
fault, limit sensor plausibility) and quick-stop the others."""

from __future__ import annotations

import logging

import numpy as np

from . import objects as obj
from .cia402 import is_faulted
from .emcy import COMMUNICATION_ERRORS, error_name
from .nmt import STATE_BOOTUP, STATE_OPERATIONAL, nmt_state_name
from .status import Drive, Mode

logger = logging.getLogger(__name__)


class Supervision:
    """The fault supervision of :class:`~.driver.WinchDriver` (a base class of it); the cycle calls
    :meth:`_supervise` under the driver's lock."""

    LIMIT_PLAUSIBILITY: float = 0.02  #: a limit sensor active farther than this inside its trip point is stuck [m]

    def _plausible_limit_windows(self) -> list[tuple[int, int]]:
        """Per drive, (highest position where the negative sensor may be active, lowest for the positive) [inc].

        The optical sensors trip ``limit_sensor_margin`` inside the cable range; one that reports
        active well away from its end of the range is stuck (a real failure: the drive would
        refuse to move that way).
        """
        rig = self.rigging
        margin = abs(self.config.limit_sensor_margin) + self.LIMIT_PLAUSIBILITY
        lo = rig.lengths_to_increments(np.full(3, rig.length_min + margin))
        hi = rig.lengths_to_increments(np.full(3, rig.length_max - margin))
        # drive coordinates: 'negative' is the low-increment end whatever the cable direction
        return [(int(min(a, b)), int(max(a, b))) for a, b in zip(lo, hi, strict=True)]
    def _supervise(self, t: float, mode: Mode) -> Mode:
        """Latch a fault if a drive is lost, not OPERATIONAL, or in FAULT, or the bus is down (caller
        holds the lock); while FAULTED, recover by itself where that is safe (:meth:`_auto_recover`)."""
        timeout = self.config.heartbeat_timeout_s
        bus = self._bus_error
        new: list[Drive] = []
        for d in self.drives:
            if d.inherited_fault and not is_faulted(d.state):
                d.inherited_fault = False  # reset by the enable sequence, and with it the drive's error
                d.error_code = 0
            if d.fault:
                continue
            reason = ''
            comm = True
            hb = d.heartbeat
            age = hb.age(t)
            if bus:
                reason = 'unreachable: the CAN bus is down'
            elif age > timeout:
                reason = f'heartbeat lost (none for {age:.2f} s, timeout {timeout:g} s)'
            elif hb.state == STATE_BOOTUP:
                reason, comm = 'drive rebooted (boot-up message)', False
            elif hb.state != STATE_OPERATIONAL:
                reason, comm = f'NMT state {nmt_state_name(hb.state)}', False
            elif t - d.tpdo1_time > timeout:
                # Alive (heartbeats) but mute on the cycle: positions would be stale.
                reason = (f'no TPDO1 (statusword, position) for {t - d.tpdo1_time:.2f} s although its '
                          'heartbeat is fine')
            elif is_faulted(d.state) and mode is not Mode.RECOVERING and not d.inherited_fault:
                code = d.error_code
                comm = code in COMMUNICATION_ERRORS
                reason = (f'{d.state.label}: {error_name(code)} (EMCY 0x{code:04X})' if code
                          else f'{d.state.label} (no EMCY received)')
            elif d.digital_inputs & (obj.DI_NEGATIVE_LIMIT | obj.DI_POSITIVE_LIMIT):
                idx = self.drives.index(d)
                neg_max, pos_min = self._limit_windows[idx]
                if d.limit_negative and d.position > neg_max or d.limit_positive and d.position < pos_min:
                    # EPOS4's code for a limit-switch error, raised by the master's plausibility check
                    d.error_code = 0x8A80 if d.limit_negative else 0x8A81
                    length = float(self.rigging.increments_to_lengths(np.full(3, d.position))[idx])
                    reason = (f'{error_name(d.error_code)}: {"negative" if d.limit_negative else "positive"} '
                              f'limit sensor active at {length:.3f} m, far from its end of the range '
                              '(sensor stuck?)')
                    comm = False
            if reason:
                d.fault = reason
                d.fault_comm = comm
                new.append(d)
        if not new:
            return self._auto_recover(t) if mode is Mode.FAULTED else mode
        if mode is not Mode.FAULTED:
            self._fault_time = t
            self._fault_from = mode
            self._healthy_since = None
            self._auto_note = ''
        parts = [f'{d.name} (node {d.node_id}): {d.fault}' for d in self.drives if d.fault]
        others = [d.name for d in self.drives if not d.fault]
        if bus:
            head = (f'CAN bus down ({bus}): no drive is reachable; each stops by itself when it misses the '
                    f"master's heartbeat (0x1016, {timeout:g} s)")
            parts = [head] + [p for p in parts if not p.endswith('the CAN bus is down')]
        self._fault_message = '; '.join(parts) + (f' -> quick stop of {", ".join(others)}' if others else '')
        if bus:
            logger.error('the winches stopped: %s', self._fault_message)
        else:
            for d in new:
                logger.error('drive %s (node %d) stopped the winches: %s', d.name, d.node_id, d.fault)
        self._set_mode(Mode.FAULTED)
        return Mode.FAULTED

    # ------------------------------------------------------------------ automatic recovery
    def _auto_recover(self, t: float) -> Mode:
        """While FAULTED: re-enable every drive without a human when that is safe (caller holds the lock).

        Safe means: the driver was enabled (or enabling) when the fault latched; every latched
        fault is a communication one (heartbeat lost, TPDO1 silence, the bus down, a drive's own
        :data:`~.emcy.COMMUNICATION_ERRORS` such as 0x8130) and no drive sent another EMCY since;
        the outage (from the fault to every drive answering again) is within
        ``auto_recover_max_outage_s``; every drive has answered for :meth:`_settle_s` (heartbeats,
        OPERATIONAL, TPDO1 and two fresh TPDO2s, so that its limit sensors are current); and
        fewer than ``auto_recover_max`` automatic recoveries happened in the last
        ``auto_recover_window_s``. Then the cycle resets the faults and re-enables every drive as
        ``recover()`` does (RECOVERING), the targets starting at the measured positions.
        Otherwise the fault stays latched, and why is logged once.
        """
        c = self.config
        if c.auto_recover_max == 0 or self._power_off or self._fault_from not in (
                Mode.ENABLED, Mode.ENABLING, Mode.RECOVERING):
            return Mode.FAULTED
        why = self._not_automatic(t)
        if not why:
            if not all(self._answers(d, t) for d in self.drives):
                self._healthy_since = None
                return Mode.FAULTED
            if self._healthy_since is None:
                self._healthy_since = t
                self._healthy_tpdo2 = [d.tpdo2_count for d in self.drives]
                return Mode.FAULTED
            if t - self._healthy_since < self._settle_s() or any(
                    d.tpdo2_count < n + 2 for d, n in zip(self.drives, self._healthy_tpdo2, strict=True)):
                return Mode.FAULTED
            done = self._auto_recovered
            while done and t - done[0] > c.auto_recover_window_s:
                done.popleft()
            if len(done) >= c.auto_recover_max:
                why = (f'{len(done)} automatic recoveries within auto_recover_window_s '
                       f'({c.auto_recover_window_s:g} s) already (auto_recover_max)')
        if why:
            if why != self._auto_note:
                self._auto_note = why
                logger.error('no automatic recovery: %s; call recover', why)
            return Mode.FAULTED
        done.append(t)
        self.auto_recoveries += 1
        logger.warning('communication back %.2f s after the fault (%s): resetting and re-enabling every drive, '
                       'targets at the measured positions (automatic recovery, %d of %d per %g s)',
                       t - self._fault_time, self._fault_message, len(done), c.auto_recover_max,
                       c.auto_recover_window_s)
        for d in self.drives:
            d.fault = ''
            d.fault_comm = False
            d.error_code = 0
            d._reset_edge = 0
        self._fault_message = ''
        self._healthy_since = None
        self._set_mode(Mode.RECOVERING, self.ENABLE_TIMEOUT)
        return Mode.RECOVERING

    def _settle_s(self) -> float:
        """How long every drive must have answered before an automatic recovery [s]: two heartbeats."""
        return 2.0 * self.config.heartbeat_period_s

    def _not_automatic(self, t: float) -> str:
        """Why the latched fault may not be recovered automatically ('' = it may)."""
        for d in self.drives:
            if d.fault and not d.fault_comm:
                return f'{d.name}: {d.fault} (not a communication fault)'
            if is_faulted(d.state) and d.error_code and d.error_code not in COMMUNICATION_ERRORS:
                return f'{d.name} in {d.state.label}: {error_name(d.error_code)} (0x{d.error_code:04X})'
            since = self._fault_time - self.config.heartbeat_timeout_s
            for e in reversed(d.emcy_log):  # newest first: only those since the fault (each cycle)
                if e.time < since:
                    break
                if not e.is_reset and e.code not in COMMUNICATION_ERRORS:
                    return f'{d.name} sent EMCY 0x{e.code:04X} ({e.name})'
        outage = self.config.auto_recover_max_outage_s
        if self._healthy_since is None and t - self._fault_time > outage:
            return f'the drives have not all answered for more than auto_recover_max_outage_s ({outage:g} s)'
        return ''

    def _answers(self, d: Drive, t: float) -> bool:
        """Whether drive ``d`` answers now: fresh heartbeat, OPERATIONAL, TPDO1 within a heartbeat period."""
        c = self.config
        hb = d.heartbeat
        return (not self._bus_error and hb.age(t) <= 1.5 * c.heartbeat_period_s and hb.state == STATE_OPERATIONAL
                and t - d.tpdo1_time <= c.heartbeat_period_s)
