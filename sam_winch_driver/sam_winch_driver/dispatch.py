"""Reception: :class:`FrameDispatch`, the bus listener, and the handlers it calls, which decode
each drive's TPDOs (and canopen's EMCY callback) into its :class:`~.status.Drive` image."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable

import can
import canopen
from canopen.emcy import EmcyError

from .cia402 import decode_state
from .emcy import Emergency, error_name
from .status import Drive

logger = logging.getLogger(__name__)

_STATE_OF_STATUSWORD = [decode_state(sw) for sw in range(0x80)]  # state bits are in the low byte


class FrameDispatch(can.Listener):
    """The driver's receive listener: cyclic TPDOs decoded straight from the frame, the rest to canopen.

    It takes the place of canopen's ``MessageListener`` in ``network.listeners``: the cycle thread
    feeds it between cycles, canopen's notifier thread before and after, and a lock-stepped
    caller that pumps those listeners feeds it too. A data frame whose standard COB-ID has a
    handler goes to that handler with its payload and nothing else runs: canopen's generic path
    for a TPDO (listener -> ``Network.notify`` -> ``PdoMap.on_message``: a condition variable,
    the map's own copy, period bookkeeping, then the callbacks) costs several times the decode
    itself at 1 kHz x 3 drives. Every other frame (SDO, heartbeat,
    EMCY, NMT, a remote or extended frame) goes to canopen unchanged.

    A handler that raises (e.g. a TPDO of the wrong length) is counted and logged, rate-limited,
    and the frame dropped: as with canopen, one bad frame never stops reception.
    """

    def __init__(self, network: canopen.Network) -> None:
        self.network = network
        self._canopen = canopen.network.MessageListener(network)
        self.handlers: dict[int, Callable[[bytearray], None]] = {}  #: COB-ID -> payload handler
        self.errors = 0  #: frames a handler rejected
        #: called with the exception when the notifier's receive fails (the driver's bus health)
        self.on_bus_error: Callable[[Exception], None] | None = None

    def on_message_received(self, msg: can.Message) -> None:
        handler = self.handlers.get(msg.arbitration_id)
        if handler is None or msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
            self._canopen.on_message_received(msg)
            return
        try:
            handler(msg.data)
        except Exception as exc:  # noqa: BLE001  # the receive thread must go on
            self.errors += 1
            if self.errors < 10 or self.errors % 1000 == 0:
                logger.error('frame 0x%03X rejected (%d so far): %s', msg.arbitration_id, self.errors, exc)

    # python-can's Notifier calls listener(msg): skip Listener.__call__'s extra frame
    __call__ = on_message_received

    #: after a receive failure in canopen's notifier thread, wait this long before it receives again [s]
    ERROR_PAUSE_S: float = 0.05

    def on_error(self, exc: Exception) -> None:
        """python-can's Notifier: its receive failed (the bus is down). Reported to ``on_bus_error``
        (the driver's bus health: named and logged throttled), and the notifier goes on receiving
        after ``ERROR_PAUSE_S``: a dead transport raises at once on every receive, and without the
        pause its thread would spin."""
        if self.on_bus_error is not None:
            self.on_bus_error(exc)
        time.sleep(self.ERROR_PAUSE_S)

    def stop(self) -> None:
        """Nothing to release (Listener interface)."""


class Reception:
    """The receive handlers of :class:`~.driver.WinchDriver` (a base class of it): run in the thread
    that feeds :class:`FrameDispatch` (the cycle thread, or canopen's notifier thread)."""

    def _tpdo1_handler(self, d: Drive) -> Callable[[bytearray], None]:
        """TPDO1 payload -> statusword, state, position, reception time (FrameDispatch handler)."""
        unpack = self._tpdo1_struct.unpack_from  # type: ignore[union-attr]
        clock, states = self._clock, _STATE_OF_STATUSWORD

        def on_tpdo1(data: bytearray) -> None:
            sw, pos = unpack(data)
            d.statusword, d.position = sw, pos
            d.state = states[sw & 0x7F]
            d.tpdo1_time = clock()
            d.tpdo1_count += 1

        return self._notifying(on_tpdo1)

    def _notifying(self, handler: Callable[[bytearray], None]) -> Callable[[bytearray], None]:
        """On simulated time, ``handler`` notifying the cycle, which waits for the drives' answers to
        its last SYNC; else ``handler`` itself."""
        sc = self._sim_clock
        if sc is None:
            return handler

        def notifying(data: bytearray) -> None:
            with sc.cv:
                handler(data)
                sc.cv.notify_all()

        return notifying

    def _tpdo2_handler(self, d: Drive) -> Callable[[bytearray], None]:
        """TPDO2 payload -> motor current, digital inputs (FrameDispatch handler)."""
        unpack = self._tpdo2_struct.unpack_from  # type: ignore[union-attr]

        def on_tpdo2(data: bytearray) -> None:
            d.current_raw, d.digital_inputs = unpack(data)
            d.tpdo2_count += 1

        return self._notifying(on_tpdo2)

    def _emcy_callback(self, d: Drive) -> Callable[[EmcyError], None]:
        def on_emcy(err: EmcyError) -> None:
            e = Emergency(d.node_id, err.code, err.register, bytes(err.data), error_name(err.code), self._clock())
            d.emcy_log.append(e)
            del d.emcy_log[:-32]
            if not e.is_reset:
                d.error_code = err.code
                logger.error('node %d (%s) EMCY 0x%04X: %s', d.node_id, d.name, err.code, e.name)

        return on_emcy
