"""Supervision: the checks that latch a drive's fault (heartbeat, NMT state, TPDO1 age, CiA 402
fault, limit sensor plausibility) and quick-stop the others."""

from __future__ import annotations

import logging

import numpy as np

from . import objects as obj
from .cia402 import is_faulted
from .emcy import error_name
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
        """Latch a fault if a drive is lost, not OPERATIONAL, or in FAULT (caller holds the lock)."""
        timeout = self.config.heartbeat_timeout_s
        new: list[Drive] = []
        for d in self.drives:
            if d.fault:
                continue
            reason = ''
            hb = d.heartbeat
            age = hb.age(t)
            if age > timeout:
                reason = f'heartbeat lost (none for {age:.2f} s, timeout {timeout:g} s)'
            elif hb.state == STATE_BOOTUP:
                reason = 'drive rebooted (boot-up message)'
            elif hb.state != STATE_OPERATIONAL:
                reason = f'NMT state {nmt_state_name(hb.state)}'
            elif t - d.tpdo1_time > timeout:
                # Alive (heartbeats) but mute on the cycle: positions would be stale.
                reason = (f'no TPDO1 (statusword, position) for {t - d.tpdo1_time:.2f} s although its '
                          'heartbeat is fine')
            elif is_faulted(d.state) and mode is not Mode.RECOVERING:
                code = d.error_code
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
            if reason:
                d.fault = reason
                new.append(d)
        if not new:
            return mode
        parts = [f'{d.name} (node {d.node_id}): {d.fault}' for d in self.drives if d.fault]
        others = [d.name for d in self.drives if not d.fault]
        self._fault_message = '; '.join(parts) + (f' -> quick stop of {", ".join(others)}' if others else '')
        for d in new:
            logger.error('drive %s (node %d) stopped the winches: %s', d.name, d.node_id, d.fault)
        self._set_mode(Mode.FAULTED)
        return Mode.FAULTED
