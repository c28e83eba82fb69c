"""The SYNC set-point queue of the drive (queued mode, :meth:`SyncQueue.set_sync_queue`): one CSP
set-point per SYNC, started one per interpolation period of the caller's time, with draining,
resynchronisation and the catch-up after a resync."""

from __future__ import annotations

import collections
import logging
import math

from . import od
from .cia402 import Cia402State
from .errors import Epos4InputError, _as_float

logger = logging.getLogger(__name__)


class SyncQueue:
    """The queued mode of :class:`~.drive.Epos4Drive` (a base class of it)."""

    #: Queued mode, after a resync (:meth:`resync_sync_queue`): the demand chases the live
    #: reference with at most these fractions of the motor's acceleration and speed (so the
    #: motor follows it and a real following error still shows), closing the gap on the braking
    #: curve of ``CATCH_UP_CLOSING`` of the motor's acceleration.
    CATCH_UP_ACCELERATION: float = 0.9
    CATCH_UP_SPEED: float = 0.98
    CATCH_UP_CLOSING: float = 0.4

    #: Queued mode, while draining (:meth:`set_sync_drain`): segments last this fraction of 0x60C2.
    DRAIN_FACTOR: float = 0.9

    @property
    def sync_queued(self) -> bool:
        """Whether CSP set-points are queued per SYNC (see :meth:`set_sync_queue`)."""
        return self._sync_queue is not None

    @property
    def sync_backlog(self) -> int:
        """Queued mode: set-points received but not yet started (0 otherwise)."""
        q = self._sync_queue
        return len(q) if q is not None else 0

    @property
    def setpoint_starved(self) -> bool:
        """Queued mode: enabled in CSP, the current segment played out and no set-point waiting
        (a step now would hold the reference)."""
        q = self._sync_queue
        return (q is not None and not q and self._state is Cia402State.OPERATION_ENABLED
                and self._mode == od.MODE_CSP and self._ref_t >= self._seg_period * (1.0 - 1e-9))

    @property
    def catching_up(self) -> bool:
        """Queued mode: the demand is converging back onto the set-points after a resync."""
        return self._catch_up is not None

    def set_sync_queue(self, max_backlog_s: float | None) -> None:
        """Queue one CSP set-point per SYNC and start one per interpolation period of ``advance`` time.

        For a simulator whose time (``advance(dt)``) may lag the wall-clock SYNCs of a master in
        another process (a stalled simulator process): the EPOS4 consumes one set-point per
        0x60C2 period of *its* time, so when the caller catches up after a stall (steps run
        back to back) the drive replays the set-points in their real sequence instead of
        jumping to the newest one, and no following error appears that a real-time drive
        would not show. With a caller that advances exactly one period per SYNC the motion is
        the same as without the queue (bit for bit).

        A backlog longer than ``max_backlog_s`` [s] of set-points (the caller is hopelessly
        behind) is dropped as by :meth:`resync_sync_queue` and counted in ``sync_overflows``.
        A set-point sequence the motor cannot follow (a jump, a jammed or braked spool) still
        faults with 0x8611: the queue changes *when* set-points are applied, never their values.
        ``None`` switches back to the default (only the last SYNC's set-point counts). Ignored
        while SYNC-locked (:meth:`set_sync_locked`), where each SYNC steps the motion itself.

        Raises:
            Epos4InputError: ``max_backlog_s`` is not a positive number (``math.inf`` allowed).
        """
        if max_backlog_s is not None:
            value = _as_float(max_backlog_s)
            if not (value > 0.0):
                raise Epos4InputError('max_backlog_s', max_backlog_s, 'a backlog bound > 0 [s], or None')
        with self._lock:
            if max_backlog_s is None:
                self._sync_queue = None
                self._max_backlog_s = math.inf
            else:
                if self._sync_queue is None:
                    self._sync_queue = collections.deque()
                self._max_backlog_s = value
            self._catch_up = None

    def set_sync_drain(self, keep: int | None) -> None:
        """Queued mode: while more than ``keep`` set-points wait, play segments 10 % faster.

        A caller that is on schedule (not catching up after a stall) has no reason for a
        backlog, yet one builds up whenever a step finds the queue empty because the SYNC was
        received a little late: each such step adds one period of latency for good. Draining
        removes it (one period per ten segments, the reference then runs at most 11 % faster;
        ``DRAIN_FACTOR``). ``None`` (default) stops draining: a catch-up replays set-points at
        their real pace.
        """
        if keep is not None and (not isinstance(keep, int) or keep < 0):
            raise Epos4InputError('keep', keep, 'a number of set-points >= 0, or None')
        self._drain_keep = keep

    def resync_sync_queue(self) -> int:
        """Queued mode: drop the backlog but for the newest set-point; return how many were dropped.

        The caller lost time it will not catch up (a simulator re-anchoring its schedule after
        a long stall). The drive then moves onto the live set-points with a demand within the
        motor's limits (``catching_up``, ``CATCH_UP_*``), under the usual following-error
        supervision, instead of jumping.
        """
        with self._lock:
            return self._resync()

    def _resync(self) -> int:
        q = self._sync_queue
        if q is None or len(q) <= 1:
            return 0
        dropped = len(q) - 1
        newest = q[-1]
        self.sync_resyncs += 1
        self.sync_targets_dropped += dropped
        if self._state is Cia402State.OPERATION_ENABLED and self._mode == od.MODE_CSP:
            # The newest set-point becomes the end of the current segment (the live reference
            # continues smoothly from it with the next SYNCs); the demand keeps its position as
            # an offset from that reference, removed with limited rate in _step_motion.
            q.clear()
            self._ref_from = self._ref_to = float(newest)
            self._ref_t = self._seg_period = self._ref_period
            self._ref_idle = False
            # the demand continues from where it is, at the motor's speed (no jump)
            self._catch_up = [self._demand, self.motor.velocity]
        else:
            q.clear()
            q.append(newest)
        logger.info('node %d: %d queued set-points dropped (caller behind by %.1f ms)', self.node_id, dropped,
                    1e3 * dropped * self._ref_period)
        return dropped

    def _clear_queue(self) -> None:
        if self._sync_queue is not None:
            self._sync_queue.clear()
        self._ref_idle = True
        self._catch_up = None

    def _catch_up_step(self, dt: float, live_start: float, live_end: float) -> tuple[float, float]:
        """After a resync: the demand over one step, a limited chaser of the live reference.

        The demand (position, velocity) starts where the motor is going and follows the live
        reference with its own acceleration within ``CATCH_UP_ACCELERATION`` and speed within
        ``CATCH_UP_SPEED`` of the motor's limits, whatever the reference does (a jump, a
        held segment): the motor follows it without lag, so supervision stays meaningful. The
        gap closes on the braking curve of ``CATCH_UP_CLOSING`` of the motor's acceleration.
        Once on the reference (within half an increment, at its speed) the reference is the
        demand again.
        """
        cu = self._catch_up
        assert cu is not None
        d, v = cu
        p = self.params
        v_live = (live_end - live_start) / dt
        e = live_end - (d + v * dt)  # gap at the end of this step if the demand coasted
        a_close = self.CATCH_UP_CLOSING * p.max_acceleration
        v_want = v_live + math.copysign(min(abs(e) / dt, math.sqrt(2.0 * a_close * abs(e))), e)
        dv = self.CATCH_UP_ACCELERATION * p.max_acceleration * dt
        v_cap = self.CATCH_UP_SPEED * p.max_speed
        v_new = min(max(v + min(max(v_want - v, -dv), dv), -v_cap), v_cap)
        d_new = d + v_new * dt
        if abs(d_new - live_end) < 0.5 and abs(v_new - v_live) <= dv:
            self._catch_up = None  # on the reference: it is the demand again
            return d, live_end
        cu[0], cu[1] = d_new, v_new
        return d, d_new

    def _queued_reference(self, dt: float) -> tuple[float, float]:
        """Queued mode: the reference at the start and end of a step of ``dt``, starting the queued
        set-points one per interpolation period (several if ``dt`` spans several periods)."""
        q = self._sync_queue
        ref_start = self._reference(self._ref_t)
        left = dt
        # a segment ending inside this step hands over to the next set-point (1e-9: float round-off
        # of accumulated steps must not push a set-point to the following step)
        while q and (self._ref_idle or self._ref_t + left > self._seg_period * (1.0 + 1e-9)):
            if not self._ref_idle:
                left -= max(self._seg_period - self._ref_t, 0.0)
            self._ref_from = self._reference(self._ref_t) if self._ref_idle else self._ref_to
            self._ref_to = float(q.popleft())
            self._ref_t = 0.0
            self._ref_idle = False
            keep = self._drain_keep
            self._seg_period = self._ref_period * (self.DRAIN_FACTOR if keep is not None and len(q) > keep else 1.0)
        if q or self._ref_t < self._seg_period:
            self._held_s = 0.0
        else:
            self._held_s += left
        self._ref_t += left
        return ref_start, self._reference(self._ref_t)
