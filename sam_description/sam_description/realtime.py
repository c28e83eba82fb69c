"""Real-time scheduling of a whole node process (``realtime_priority`` of sam-sim and sam-wbc).

On a loaded machine the control loop's latency is the scheduler's: a normally scheduled
process that wakes for its cycle waits behind whatever else runs (two cores, five busy
processes in the simulated graph). ``SCHED_FIFO`` for the processes on the loop's critical
path — the plant (simulator or robot interface) and the controller — makes them run as soon as
their message or timer is due, as ros2_control's controller manager does with its own thread.

Every thread of the process is switched, not only the caller: the DDS threads that receive
the messages must be as prompt as the executor that handles them. Threads created afterwards
inherit the policy. Linux only; needs root or ``CAP_SYS_NICE`` (or an ``rtprio`` limit in
``/etc/security/limits.conf``); without them the node keeps normal scheduling and says why.
The kernel's RT throttling (``/proc/sys/kernel/sched_rt_runtime_us``, 95 % by default) keeps a
runaway real-time process from locking the machine.
"""

from __future__ import annotations

import os
from typing import Any

#: Highest SCHED_FIFO priority accepted (the Linux range is 1..99; 99 belongs to the kernel's watchdogs).
MAX_PRIORITY = 98


def validate_priority(priority: int) -> int:
    """``priority`` as an int in 0 (normal scheduling) .. :data:`MAX_PRIORITY`; ValueError otherwise."""
    if isinstance(priority, bool) or not isinstance(priority, int) or not 0 <= priority <= MAX_PRIORITY:
        raise ValueError(f'realtime_priority must be 0 (normal scheduling) or 1..{MAX_PRIORITY} (SCHED_FIFO), '
                         f'got {priority!r}')
    return priority


def thread_ids(pid: int | None = None) -> list[int]:
    """Kernel thread ids of process ``pid`` (None: this one; ``/proc/<pid>/task``)."""
    try:
        return sorted(int(t) for t in os.listdir(f'/proc/{"self" if pid is None else pid}/task'))
    except OSError:
        return [0] if pid is None else [pid]


def make_process_realtime(priority: int, pid: int | None = None) -> str:
    """Put every thread of process ``pid`` (None: this one) under ``SCHED_FIFO`` at ``priority``;
    return '' or why not. Threads the process creates later inherit the policy.

    ``priority`` 0 does nothing and returns ''. A refusal (no permission, no such policy on this
    platform) returns a one-line explanation for the node to log; the process keeps its
    scheduling (threads switched before the refusal are switched back).
    """
    priority = validate_priority(priority)
    if priority == 0:
        return ''
    if not hasattr(os, 'sched_setscheduler'):
        return 'SCHED_FIFO is not available on this platform'
    param = os.sched_param(priority)
    done: list[tuple[int, int, int]] = []
    for tid in thread_ids(pid):
        try:
            old = (os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority)
            os.sched_setscheduler(tid, os.SCHED_FIFO, param)
            done.append((tid, *old))
        except ProcessLookupError:
            continue  # the thread ended meanwhile
        except PermissionError:
            for t, policy, prio in done:
                try:
                    os.sched_setscheduler(t, policy, os.sched_param(prio))
                except OSError:
                    pass
            return ('SCHED_FIFO refused (needs root, CAP_SYS_NICE or an rtprio limit): keeping normal '
                    'scheduling')
    return ''


def make_node_realtime(node: Any, priority: int, parameter: str = 'realtime_priority') -> bool:
    """:func:`make_process_realtime` for a ROS node's process, logged on ``node``'s logger: a
    warning naming ``parameter`` when refused, one info line when done. True if applied."""
    why = make_process_realtime(priority)
    if why:
        node.get_logger().warning(f'{parameter} {priority}: {why}')
    elif priority:
        node.get_logger().info(f'every thread of {node.get_name()} at SCHED_FIFO priority {priority}')
    return bool(priority) and not why


def process_policy() -> set[int]:
    """The scheduling policies of this process's threads (``os.SCHED_*`` values)."""
    out = set()
    for tid in thread_ids():
        try:
            out.add(os.sched_getscheduler(tid))
        except OSError:
            pass
    return out


def can_use_realtime() -> bool:
    """Whether this process may use SCHED_FIFO (tried on a throw-away thread, which is then ended)."""
    import threading

    ok: list[bool] = []

    def probe() -> None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
            ok.append(True)
        except (OSError, AttributeError):
            ok.append(False)

    t = threading.Thread(target=probe, name='rt-probe')
    t.start()
    t.join()
    return bool(ok and ok[0])
