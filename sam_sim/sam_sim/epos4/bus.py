"""The drive's bus traffic: SYNC (RPDOs applied, set-point latched or queued, TPDOs sent), the master's
heartbeat, the bus timers (producer and consumer heartbeat, event-driven TPDOs), EMCY, and the
outgoing frame queue and subscriptions."""

from __future__ import annotations

import logging
import struct
import time
from collections.abc import Callable

import can

from . import od
from .bus_guard import CanBusLost
from .cia402 import Cia402State

logger = logging.getLogger(__name__)

_EMCY = struct.Struct('<HB5s')
#: a drive logs at most one send error per this period [s] (a dead bus fails every frame)
SEND_ERROR_LOG_PERIOD_S = 2.0


class BusTraffic:
    """The frames of :class:`~.drive.Epos4Drive` (a base class of it)."""

    def _on_sync(self, can_id: int, data: bytes, timestamp: float) -> None:
        # Hot path (every control cycle): no allocation beyond the TPDO payloads.
        if not self._on_bus or self._nmt != od.NMT_OPERATIONAL:
            return
        with self._lock:
            if self._pending_rpdo:
                for cob, payload in self._pending_rpdo.items():
                    self._apply_rpdo(self._rpdos[cob], payload)
                self._pending_rpdo.clear()
            csp = self._mode == od.MODE_CSP and self._state is Cia402State.OPERATION_ENABLED
            if csp:
                q = self._sync_queue
                if q is None or self._sync_locked:
                    self._latched_target = self._target - self._pos_shift
                else:
                    q.append(self._target - self._pos_shift)
                    if len(q) * self._ref_period > self._max_backlog_s:
                        self.sync_overflows += 1
                        self._resync()
                    if self.setpoint_event is not None:
                        self.setpoint_event.set()
            out = self._outbox
            for pdo in self._tpdos:
                tt = pdo.trans_type
                if tt == 0:  # acyclic synchronous: at the SYNC, if the data changed
                    payload = pdo.payload()
                    if payload != pdo.last_payload:
                        pdo.last_payload = payload
                        out.append((pdo.cob_id, payload))
                elif tt <= 240:
                    pdo.sync_counter += 1
                    if pdo.sync_counter >= tt:
                        pdo.sync_counter = 0
                        out.append((pdo.cob_id, pdo.payload()))
            if csp and self._sync_locked and self._powered:
                # after sampling the TPDOs: they report the state at the SYNC, as on the drive
                self._step_motion(self._ref_period)
                self._last_sync_step = self._clock()
            self.sync_count += 1
        self._flush()
        listener = self.sync_listener
        if listener is not None:
            listener()

    def _on_master_heartbeat(self, can_id: int, data: bytes, timestamp: float) -> None:
        if self._on_bus:
            self._consumer_last = self._clock()

    #: Queued mode: a gap between two ``advance`` calls longer than this [s] is the caller's stall.
    STALL_S: float = 0.05

    def _service_timers(self, now: float) -> None:
        if self._sync_queue is not None:
            # The caller (the simulator process) stalled: its receive thread did not run either,
            # so the master's heartbeats of that time are still unread. A real drive does not
            # stall; the consumer supervision does not count the stall.
            gap = now - self._last_service
            if gap > self.STALL_S and self._consumer_last is not None:
                self._consumer_last += gap
                self.stall_credit_s += gap
            self._last_service = now
        if self._hb_period > 0 and self._heartbeat_enabled and now >= self._hb_next:
            self._queue(0x700 + self.node_id, bytes((self._nmt,)))
            self._hb_next += self._hb_period
            if self._hb_next < now:  # late (stalled caller): resynchronise instead of bursting
                self._hb_next = now + self._hb_period
        if self._consumer_timeout > 0 and self._consumer_last is not None \
                and now - self._consumer_last > self._consumer_timeout:
            self._consumer_last = None
            logger.warning('node %d: heartbeat of node %d lost', self.node_id, self._consumer_id)
            self._raise_fault(od.ERR_CAN_HEARTBEAT, ramp=True)
        if self._nmt == od.NMT_OPERATIONAL:
            for pdo in self._tpdos:
                if pdo.trans_type >= 254 and now - pdo.last_sent >= pdo.inhibit_s - 1e-7:  # 0.1 us: clock round-off
                    payload = pdo.payload()
                    if payload != pdo.last_payload:
                        pdo.last_payload = payload
                        pdo.last_sent = now
                        self._queue(pdo.cob_id, payload)

    def _emcy(self, code: int) -> None:
        if self._emcy_cob is not None and self._nmt in (od.NMT_PRE_OPERATIONAL, od.NMT_OPERATIONAL):
            self._queue(self._emcy_cob, _EMCY.pack(code, self._error_register, bytes(5)))

    def _queue(self, cob_id: int, data: bytes) -> None:
        self._outbox.append((cob_id, data))

    def _flush(self) -> None:
        """Send the queued frames, in the order they were queued, whichever threads flush.

        The send lock is taken before the state lock is let go: a thread that took an older
        outbox sends it before a newer one goes out (e.g. the heartbeat timer's PRE-OPERATIONAL
        heartbeat would otherwise follow the OPERATIONAL one an NMT start sends at once, and the
        master would see the drive leave OPERATIONAL).
        """
        with self._lock:
            if not self._outbox:
                return
            frames, self._outbox = self._outbox, []
            self._send_lock.acquire()
        try:
            if self._on_bus:
                self._send(frames)
        finally:
            self._send_lock.release()

    def _send(self, frames: list[tuple[int, bytes]]) -> None:
        net = self.network
        for cob_id, data in frames:
            # canopen's send_message, with the payload kept as immutable bytes: python-can's
            # Message would make it a bytearray, and the virtual backend's deep copy of a
            # bytearray costs more than the rest of the copy (a fresh Message per frame: a
            # backend may keep the object, e.g. an in-process pair bus).
            msg = can.Message(arbitration_id=cob_id, is_extended_id=False, dlc=len(data))
            msg.data = bytes(data)
            try:
                with net.send_lock:
                    net.bus.send(msg)
            except Exception as exc:  # noqa: BLE001 - a bus error must never kill the caller's thread
                self.send_errors += 1
                now = time.monotonic()
                if isinstance(exc, CanBusLost):  # named once by the bus guard; counted here
                    continue
                if now - self._send_error_logged >= SEND_ERROR_LOG_PERIOD_S:
                    self._send_error_logged = now
                    logger.warning('node %d: could not send 0x%03X: %s (%d send errors so far; at most one '
                                   'line per %g s)', self.node_id, cob_id, exc, self.send_errors,
                                   SEND_ERROR_LOG_PERIOD_S)

    def _subscribe(self, cob_id: int, callback: Callable[..., None]) -> None:
        self.network.subscribe(cob_id, callback)
        self._subscriptions[cob_id] = callback

    def _unsubscribe(self, cob_id: int) -> None:
        callback = self._subscriptions.pop(cob_id, None)
        if callback is not None and callback in self.network.subscribers.get(cob_id, ()):
            self.network.unsubscribe(cob_id, callback)

    def _unsubscribe_all(self) -> None:
        for cob_id in list(self._subscriptions):
            self._unsubscribe(cob_id)
