"""NMT (CiA 301 §7.2.8): boot sequence and a master-side heartbeat consumer with a watchdog.

canopen's ``NmtMaster`` records the last heartbeat (``nmt.timestamp``, in the bus's wall-clock
time base) but never times out, and ``wait_for_bootup`` misses a boot-up that arrives before it
starts waiting. :class:`HeartbeatMonitor` hooks the heartbeat callback instead: it stamps every
heartbeat with a monotonic clock and latches boot-ups in an Event, so a reset followed by a fast
boot-up cannot be lost.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

from canopen import RemoteNode
from canopen.nmt import NMT_STATES

from .errors import DriveNotRespondingError

NMT_RESET_COMMUNICATION = 0x82
NMT_START = 0x01
NMT_ENTER_PRE_OPERATIONAL = 0x80
STATE_BOOTUP = 0
STATE_OPERATIONAL = 5
STATE_PRE_OPERATIONAL = 127


def nmt_state_name(state: int | None) -> str:
    """Readable NMT state of a heartbeat state byte; None (never heard) -> 'LOST'."""
    if state is None:
        return 'LOST'
    if state == STATE_BOOTUP:
        return 'BOOT-UP'
    return NMT_STATES.get(state, f'UNKNOWN 0x{state:02X}')


class HeartbeatMonitor:
    """Heartbeat consumer for one remote node: last state, monotonic age, boot-up latch."""

    def __init__(self, node: RemoteNode, clock: Callable[[], float] = time.monotonic) -> None:
        self.node_id = node.id
        self._clock = clock
        self.last: float | None = None  #: monotonic time of the last heartbeat / boot-up [s]
        self.state: int | None = None  #: last NMT state byte (toggle bit masked), None = never heard
        self.bootups = 0  #: boot-up messages seen since construction
        self.bootup = threading.Event()
        self.heard = threading.Condition()
        node.nmt.add_heartbeat_callback(self._on_heartbeat)

    def _on_heartbeat(self, state: int) -> None:
        # Runs in the python-can notifier thread: keep it to plain assignments.
        with self.heard:
            self.last = self._clock()
            self.state = state
            if state == STATE_BOOTUP:
                self.bootups += 1
                self.bootup.set()
            self.heard.notify_all()

    def age(self, now: float) -> float:
        """Time since the last heartbeat [s]; inf if none was ever received."""
        return float('inf') if self.last is None else now - self.last

    def wait_for_state(self, state: int, timeout: float) -> bool:
        """Wait until a heartbeat reports ``state``; False after ``timeout`` [s] of wall time.

        Wall time, not the monitor's clock: on a simulated clock that is paused (a simulator
        waiting for this master at start-up) a silent node must still be noticed.
        """
        deadline = time.monotonic() + timeout
        with self.heard:
            while self.state != state:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self.heard.wait(left)
        return True


def reset_and_wait_bootup(nodes: list[tuple[RemoteNode, HeartbeatMonitor]], timeout: float) -> None:
    """NMT reset communication to each node, then wait for every boot-up (they boot in parallel).

    Raises:
        DriveNotRespondingError: naming each node whose boot-up did not arrive within ``timeout``.
    """
    for node, mon in nodes:
        mon.bootup.clear()
        node.nmt.send_command(NMT_RESET_COMMUNICATION)
    deadline = time.monotonic() + timeout
    silent = [node.id for node, mon in nodes if not mon.bootup.wait(max(0.0, deadline - time.monotonic()))]
    if silent:
        what = (f'no boot-up message within {timeout} s after NMT reset communication '
                f'(silent: {", ".join(f"node {n}" for n in silent)})')
        raise DriveNotRespondingError(silent[0], what)


def start_and_wait_operational(node: RemoteNode, mon: HeartbeatMonitor, timeout: float) -> None:
    """NMT start, then wait for a heartbeat that reports OPERATIONAL."""
    node.nmt.send_command(NMT_START)
    if not mon.wait_for_state(STATE_OPERATIONAL, timeout):
        what = (f'no OPERATIONAL heartbeat within {timeout} s after NMT start '
                f'(last state {nmt_state_name(mon.state)})')
        raise DriveNotRespondingError(node.id, what)
