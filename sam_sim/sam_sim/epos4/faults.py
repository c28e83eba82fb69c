"""Fault injection into the drive: leaving the bus, silencing the heartbeat, EPOS4 errors, a jammed
spool, stuck limit sensors."""

from __future__ import annotations

from typing import Literal

from . import od
from .errors import Epos4InputError

LimitStuck = Literal['negative', 'positive', 'off']


class FaultInjection:
    """The fault injection calls of :class:`~.drive.Epos4Drive` (a base class of it)."""

    def leave_bus(self) -> None:
        """The drive drops off the bus: it stops receiving and sending anything (cable cut)."""
        self._on_bus = False

    def rejoin_bus(self) -> None:
        """Reconnect. Timers that expired meanwhile (consumer heartbeat) have already acted."""
        with self._lock:
            self._on_bus = True
            self._hb_next = self._clock()

    def stop_heartbeat(self) -> None:
        """Stop producing heartbeats (everything else keeps working)."""
        self._heartbeat_enabled = False

    def resume_heartbeat(self) -> None:
        with self._lock:
            self._heartbeat_enabled = True
            self._hb_next = self._clock()

    def inject_fault(self, code: int, *, ramp: bool = False) -> None:
        """Raise EPOS4 error ``code``: 0x603F, 0x1001, EMCY frame, fault reaction.

        ``ramp`` selects the quick-stop ramp as fault reaction (else the power stage is
        switched off at once and the brake holds).
        """
        if not isinstance(code, int) or not 0x0001 <= code <= 0xFFFF:
            raise Epos4InputError('code', code, 'an error code in 0x0001..0xFFFF')
        with self._lock:
            self._raise_fault(code, ramp=ramp)
        self._flush()

    def inject_following_error(self) -> None:
        """Fault 0x8611 as if the following error had exceeded 0x6065."""
        with self._lock:
            self._following_error = True
            self._raise_fault(od.ERR_FOLLOWING_ERROR, ramp=False)
        self._flush()

    def inject_overcurrent(self) -> None:
        """Fault 0x2310 (power stage off at once)."""
        self.inject_fault(od.ERR_OVERCURRENT)

    def set_jammed(self, jammed: bool) -> None:
        """Block the spool mechanically: the motor stalls, the following error builds up."""
        self._jammed = bool(jammed)

    def set_limit_sensor_stuck(self, stuck: LimitStuck | None) -> None:
        """Force the limit sensors: 'negative' / 'positive' = that input stuck on, 'off' = both
        never trip, None = normal."""
        if stuck not in (None, 'negative', 'positive', 'off'):
            raise Epos4InputError('stuck', stuck, "None, 'negative', 'positive' or 'off'")
        with self._lock:
            self._limit_stuck = stuck
            self._update_inputs()
