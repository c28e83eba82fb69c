"""Clocks and timing of the SYNC thread: the simulated clock, the cycle statistics, and the
process and thread settings that keep the SYNC schedule tight (GIL switch interval, frozen
garbage collector, timer slack)."""

from __future__ import annotations

import ctypes
import gc
import threading

import numpy as np

#: GIL switch interval for a process that hosts the driver [s] (sam-winch-driver sets it). CPython
#: lets a running thread keep the GIL for up to 5 ms before a waiting one gets it: the SYNC thread
#: waking for its slot would start that late whenever another thread is busy in Python.
GIL_SWITCH_INTERVAL_S = 2.5e-4


def freeze_gc() -> None:
    """Collect now and move every surviving object to the collector's permanent generation.

    For a process that hosts the driver (sam-winch-driver calls it). Start-up leaves tens of
    thousands of objects (object dictionaries, canopen, rclpy) that every full collection of the
    cyclic collector would traverse again while the SYNC thread waits for the interpreter lock
    (tens of milliseconds with rclpy imported); after the freeze a full collection sees only what
    was made since. Called before
    ``driver.start()`` (the node's own objects) and right after it (the driver's, while the
    drives are still disabled: that one collection is the only long pause).
    """
    gc.collect()
    gc.freeze()

class SimClock:
    """A simulated clock (ROS time on ``/clock``) that the cycle waits on; thread-safe.

    The node sets it from every ``/clock`` message; the driver's cycle then runs one SYNC per
    ``sync_period_s`` of this clock instead of the wall clock, and every timeout of the driver
    (heartbeat, TPDO, command, enable) counts this time. :attr:`cv` is also notified when a TPDO1
    or a command arrives: the cycle waits on it for the inputs of its period.
    """

    def __init__(self, t: float = 0.0) -> None:
        self._t = float(t)
        self.cv = threading.Condition()

    def now(self) -> float:
        """The current simulated time [s]."""
        return self._t

    def set(self, t: float) -> None:
        """The clock reads ``t`` [s] from now on (a time behind the current one is ignored)."""
        with self.cv:
            if t > self._t:
                self._t = t
                self.cv.notify_all()

class CycleStats:
    """Timing of the cycle thread over the last ``size`` cycles (ring buffers).

    ``cpu`` is the thread's CPU time of one whole turn of its loop: the wait for the slot (the
    sleep's system call, any ``sync_spin_s`` spin), the reception before the cycle and the
    cycle itself, with one CPU-clock read per cycle (a system call, unlike the monotonic
    clock). ``busy`` is the wall time of ``cycle()`` alone (the monotonic clock).
    """

    def __init__(self, size: int = 1 << 16) -> None:
        self.size = size
        self.lateness = np.zeros(size)  #: [s] start of cycle minus its slot
        self.cpu = np.zeros(size)  #: [s] thread CPU of the loop turn that ended with this cycle
        self.busy = np.zeros(size)  #: [s] wall time of cycle()
        self.count = 0
        self.late = 0
        self.skipped = 0  #: slots dropped after falling more than a period behind

    def samples(self) -> tuple[np.ndarray, np.ndarray]:
        """(lateness, cpu) of the recorded cycles, oldest first while the ring has not wrapped."""
        n = min(self.count, self.size)
        return self.lateness[:n].copy(), self.cpu[:n].copy()


def reduce_timer_slack() -> None:
    # Linux rounds sleeps up by the thread's timer slack (50 us by default); 1 us keeps the SYNC
    # schedule tight. Best effort: not available outside Linux.
    try:
        libc = ctypes.CDLL(None)
        libc.prctl(29, 1000, 0, 0, 0)  # PR_SET_TIMERSLACK, ns
    except (OSError, AttributeError):
        pass
