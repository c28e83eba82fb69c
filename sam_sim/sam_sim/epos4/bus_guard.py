"""The bank's CAN bus, guarded: a bus that dies (``sam-can-hub`` killed, a SocketCAN interface
gone) is named once and then stays quiet.

Without the guard, python-can's notifier thread ends on the first receive error with a
traceback, every frame the drives still queue fails with its own warning, and closing the dead
bus raises again (and once more when the bus object is collected). :class:`GuardedBus` wraps the
python-can bus the bank's network uses:

- a receive error marks the bus lost (:attr:`GuardedBus.lost`, one log line with the cause);
  from then on a receive waits its timeout and returns nothing, so the notifier thread idles
  instead of dying or spinning;
- a send on a lost bus raises :class:`CanBusLost` at once (the drives count it and log it at
  most once per period, :meth:`~.bus.BusTraffic._send`);
- ``shutdown`` of a dead bus logs one line instead of raising.

Everything else is the wrapped bus's.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any

import can

logger = logging.getLogger(__name__)


class CanBusLost(can.CanError):
    """The bank's CAN bus is gone; nothing is sent or received any more."""


class GuardedBus:
    """``bus`` (a python-can bus) with its failures turned into one state (module doc)."""

    def __init__(self, bus: Any) -> None:
        self._bus = bus
        self._lost_lock = threading.Lock()
        self.lost = ''  #: why the bus was lost ('' = it works)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._bus, name)

    def _mark_lost(self, exc: BaseException) -> None:
        with self._lost_lock:
            if self.lost:
                return
            self.lost = f'{type(exc).__name__}: {exc}'
        logger.error('CAN bus %s lost (%s): the emulated drives send and receive nothing from now on',
                     getattr(self._bus, 'channel_info', '?'), self.lost)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        if not self.lost:
            try:
                return self._bus.recv(timeout)
            except Exception as exc:  # noqa: BLE001 - any receive error is a dead bus here
                self._mark_lost(exc)
        time.sleep(0.1 if timeout is None else timeout)
        return None

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.lost:
            raise CanBusLost(f'the CAN bus is lost ({self.lost})')
        self._bus.send(msg, timeout)

    def shutdown(self) -> None:
        try:
            self._bus.shutdown()
        except Exception as exc:  # noqa: BLE001 - closing a dead bus: nothing more to do
            self._mark_lost(exc)
            logger.warning('CAN bus %s: closed with an error (%s: %s)', getattr(self._bus, 'channel_info', '?'),
                           type(exc).__name__, exc)
            # python-can's flag: its finaliser would otherwise try the same shutdown again
            self._bus._is_shutdown = True
