"""Motion of the drive: the limit sensor inputs, the interpolated CSP reference (or the profile
position demand, :mod:`.profile_modes`) and one step of the motor (following, quick stop, fault
reaction, brake) with the following-error supervision."""

from __future__ import annotations

from . import od
from .cia402 import Action, Cia402State


class Motion:
    """The motion step of :class:`~.drive.Epos4Drive` (a base class of it)."""

    def _update_inputs(self) -> int:
        pos = self.motor.position
        stuck = self._limit_stuck
        if stuck is None:
            di = (od.DI_NEGATIVE_LIMIT if pos <= self.negative_limit_at else 0) | \
                 (od.DI_POSITIVE_LIMIT if pos >= self.positive_limit_at else 0)
        elif stuck == 'off':
            di = 0
        else:
            di = od.DI_NEGATIVE_LIMIT if stuck == 'negative' else od.DI_POSITIVE_LIMIT
        self._digital_inputs = di
        return di

    def _reference(self, t: float) -> float:
        if t >= self._seg_period:
            return self._ref_to
        return self._ref_from + (self._ref_to - self._ref_from) * (t / self._seg_period)

    def _step_motion(self, dt: float) -> None:
        m = self.motor
        di = self._update_inputs()
        block_neg = bool(di & od.DI_NEGATIVE_LIMIT)
        block_pos = bool(di & od.DI_POSITIVE_LIMIT)
        st = self._state
        if st == Cia402State.OPERATION_ENABLED:
            profile = self._mode == od.MODE_PP
            if profile:
                ref_start, ref_end = self._profile_step(dt)
            elif self._sync_queue is not None and self._mode == od.MODE_CSP and not self._sync_locked:
                ref_start, ref_end = self._queued_reference(dt)
            else:
                if self._mode == od.MODE_CSP and self._latched_target is not None:
                    # New set-point from the last SYNC: interpolate from the current demand over 0x60C2.
                    self._ref_from = self._reference(self._ref_t)
                    self._ref_to = float(self._latched_target)
                    self._ref_t = 0.0
                    self._latched_target = None
                ref_start = self._reference(self._ref_t)
                self._ref_t += dt
                ref_end = self._reference(self._ref_t)
            if self._catch_up is not None:
                ref_start, ref_end = self._catch_up_step(dt, ref_start, ref_end)
            self._demand_rate = (ref_end - ref_start) / dt
            # An active limit sensor holds the demand at the actual position on its side.
            if block_neg:
                ref_start, ref_end = max(ref_start, m.position), max(ref_end, m.position)
            if block_pos:
                ref_start, ref_end = min(ref_start, m.position), min(ref_end, m.position)
            if profile and (block_neg or block_pos) and ref_end != self._pp_pos:
                self._pp_pos, self._pp_vel = ref_end, 0.0  # the profile waits at the sensor too
            if self._jammed:
                m.jammed(dt, ref_end)
            else:
                m.track(dt, ref_start, ref_end, block_negative=block_neg, block_positive=block_pos)
            self._demand = ref_end
            if self._fe_window != 0xFFFFFFFF and abs(ref_end - m.position) > self._fe_window:
                self.fault_context = (
                    f'demand {ref_end:.0f} inc, actual {m.position:.0f} inc (window {self._fe_window}), '
                    f'velocity {m.velocity:.0f} inc/s, demand step {ref_end - ref_start:.0f} inc in {dt * 1e3:.2f} ms'
                    + (f', queued set-points {len(self._sync_queue)}, reference held {1e3 * self._held_s:.1f} ms '
                       'for want of a SYNC' + (', catching up after a resync' if self._catch_up else '')
                       if self._sync_queue is not None else ''))
                self._following_error = True
                self._raise_fault(od.ERR_FOLLOWING_ERROR, ramp=False)
        elif st in (Cia402State.QUICK_STOP_ACTIVE, Cia402State.FAULT_REACTION_ACTIVE):
            if not m.at_rest:
                if self._jammed:
                    m.jammed(dt, m.position)
                else:
                    m.decelerate(dt, self._qs_deceleration, block_negative=block_neg, block_positive=block_pos)
            self._demand = m.position
            if m.at_rest:
                if st == Cia402State.FAULT_REACTION_ACTIVE:
                    self._enter(Cia402State.FAULT, Action.BRAKE)
                elif self._after_stop == Cia402State.SWITCH_ON_DISABLED:
                    self._enter(Cia402State.SWITCH_ON_DISABLED, Action.BRAKE)
                else:
                    m.track(dt, m.position, m.position)  # option 5/6: hold the position, powered
        else:
            m.brake()  # brake on: the position is frozen
            self._demand = m.position
