"""Real-time tuning of a whole node process: scheduling, CPU affinity, CPU wake-up latency.

On a loaded machine the control loop's latency is the scheduler's: a normally scheduled
process that wakes for its cycle waits behind whatever else runs (in the simulated graph, five
busy processes share the cores). ``SCHED_FIFO`` for the processes on the loop's critical
path — the plant (simulator or robot interface) and the controller — makes them run as soon as
their message or timer is due, as ros2_control's controller manager does with its own thread.

Every thread of the process is switched, not only the caller: the DDS threads that receive
the messages must be as prompt as the executor that handles them. Threads created afterwards
inherit the policy. Linux only; needs root or ``CAP_SYS_NICE`` (or an ``rtprio`` limit in
``/etc/security/limits.conf``); without them the node keeps normal scheduling and says why.
The kernel's RT throttling (``/proc/sys/kernel/sched_rt_runtime_us``, 95 % by default) keeps a
runaway real-time process from locking the machine.

Two more knobs, as ``cyclictest -a CPU -m`` and real-time Linux guides use them:

- :func:`set_process_affinity` (``cpu_affinity``): every thread of the process on the given
  CPUs, as ``taskset -a -c`` does. Threads that wake each other (a cycle thread and the
  receive threads it hands frames to) then never cross CPUs: no inter-processor wake-up, and
  the interpreter lock passes between threads on one CPU.
- :class:`CpuLatencyRequest` (``cpu_dma_latency_us``): the kernel's PM QoS request
  (``/dev/cpu_dma_latency``): while it is held, no CPU enters an idle state whose exit latency
  is above the limit; 0 keeps idle CPUs polling instead of halting. A thread that sleeps to a
  1 ms schedule then wakes in microseconds, not after the CPU's (or, in a VM, the hypervisor's)
  way back from a halt. The request is machine-wide and ends when its file is closed (also
  when the process dies); it costs power on an idle machine.
"""

from __future__ import annotations

import os
from typing import Any, Self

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


# ---------------------------------------------------------------------------- CPU affinity
def available_cpus() -> set[int]:
    """The machine's online CPUs (``/sys/devices/system/cpu/online``; else 0 .. cpu_count - 1)."""
    try:
        with open('/sys/devices/system/cpu/online') as f:
            text = f.read().strip()
        out: set[int] = set()
        for part in text.split(','):
            lo, _, hi = part.partition('-')
            out.update(range(int(lo), int(hi or lo) + 1))
        return out
    except (OSError, ValueError):
        return set(range(os.cpu_count() or 1))


def validate_cpus(cpus: object) -> set[int] | None:
    """``cpus`` (a sequence of CPU numbers; empty = no change) as a set, or None for empty;
    ValueError naming the CPUs this machine offers otherwise."""
    if cpus is None:
        return None
    try:
        items = list(cpus)  # type: ignore[call-overload]
    except TypeError:
        raise ValueError(f'cpu_affinity must be a list of CPU numbers, got {cpus!r}') from None
    if not items:
        return None
    if any(isinstance(c, bool) or not isinstance(c, int) for c in items):
        raise ValueError(f'cpu_affinity must be a list of CPU numbers (integers), got {items!r}')
    wanted, have = set(items), available_cpus()
    if not wanted <= have:
        raise ValueError(f'cpu_affinity {sorted(wanted)}: CPU {sorted(wanted - have)} not on this machine '
                         f'(CPUs {sorted(have)})')
    return wanted


def set_process_affinity(cpus: object, pid: int | None = None) -> str:
    """Every thread of process ``pid`` (None: this one) on the CPUs ``cpus``; '' or why not.

    Threads created later inherit the mask of the thread that creates them. An empty ``cpus``
    does nothing. Invalid CPU numbers raise ValueError (a configuration error); a refusal by
    the kernel returns a one-line explanation (threads already moved are moved back).
    """
    wanted = validate_cpus(cpus)
    if wanted is None:
        return ''
    done: list[tuple[int, set[int]]] = []
    for tid in thread_ids(pid):
        try:
            old = set(os.sched_getaffinity(tid))
            os.sched_setaffinity(tid, wanted)
            done.append((tid, old))
        except ProcessLookupError:
            continue  # the thread ended meanwhile
        except OSError as exc:
            for t, mask in done:
                try:
                    os.sched_setaffinity(t, mask)
                except OSError:
                    pass
            return f'CPU affinity {sorted(wanted)} refused ({exc.strerror}): keeping the CPUs it had'
    return ''


def process_cpu_s(pid: int | None = None) -> float:
    """User + system CPU time of process ``pid`` (None: this one) so far [s], from /proc; 0 if it is gone."""
    try:
        with open(f'/proc/{pid if pid is not None else os.getpid()}/stat') as f:
            fields = f.read().rsplit(')', 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def process_affinity(pid: int | None = None) -> list[set[int]]:
    """The CPU mask of every thread of process ``pid`` (None: this one)."""
    out = []
    for tid in thread_ids(pid):
        try:
            out.append(set(os.sched_getaffinity(tid)))
        except OSError:
            pass
    return out


# ---------------------------------------------------------------------------- CPU wake-up latency
class CpuLatencyRequest:
    """A held PM QoS request: no CPU of the machine idles in a state slower to leave than
    ``latency_us`` while this object is open (``close()``, ``with``, or the process ends).

    Reading the device gives the machine's current limit, the lowest of all held requests
    (:meth:`current`). Opening needs write access to ``/dev/cpu_dma_latency`` (root, or a udev
    rule giving a group access): :meth:`open` returns the refusal instead of raising.
    """

    PATH = '/dev/cpu_dma_latency'
    #: the largest request the kernel accepts (its "no constraint" default is 2000 s)
    MAX_US = 2_000_000_000

    def __init__(self, latency_us: int, *, path: str | None = None) -> None:
        self._fd: int | None = None
        self.latency_us = validate_latency(latency_us)
        self.path = path or self.PATH
        self._fd = os.open(self.path, os.O_WRONLY)
        try:
            os.write(self._fd, self.latency_us.to_bytes(4, 'little', signed=True))
        except OSError:
            self.close()
            raise

    @classmethod
    def open(cls, latency_us: int, *, path: str | None = None) -> tuple[CpuLatencyRequest | None, str]:
        """(the request, '') or (None, why not); -1 = no request: (None, '')."""
        if validate_latency(latency_us, allow_none=True) < 0:
            return None, ''
        try:
            return cls(latency_us, path=path), ''
        except OSError as exc:
            return None, (f'CPU wake-up latency request of {latency_us} us refused ({path or cls.PATH}: '
                          f'{exc.strerror}; needs root or write access to it): CPUs may idle deeply')

    @classmethod
    def current(cls, path: str | None = None) -> int:
        """The machine's current limit [us] (the lowest held request, or the kernel's default)."""
        with open(path or cls.PATH, 'rb') as f:
            return int.from_bytes(f.read(4), 'little', signed=True)

    @property
    def held(self) -> bool:
        return self._fd is not None

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        if getattr(self, '_fd', None) is not None:
            self.close()


def validate_latency(latency_us: object, *, allow_none: bool = False) -> int:
    """``latency_us`` as an int in 0 .. :attr:`CpuLatencyRequest.MAX_US` (-1 too with
    ``allow_none``: no request); ValueError otherwise."""
    low = -1 if allow_none else 0
    if (isinstance(latency_us, bool) or not isinstance(latency_us, int)
            or not low <= latency_us <= CpuLatencyRequest.MAX_US):
        raise ValueError(f'cpu_dma_latency_us must be {"-1 (no request) or " if allow_none else ""}'
                         f'0..{CpuLatencyRequest.MAX_US} [us], got {latency_us!r}')
    return latency_us


def tune_node_cpus(node: Any, cpus: object, latency_us: int) -> CpuLatencyRequest | None:
    """``cpu_affinity`` and ``cpu_dma_latency_us`` for a ROS node's process, logged on the
    node's logger (a warning when refused, one info line when applied). Returns the held
    latency request (keep it for the node's lifetime) or None. ValueError on invalid values."""
    wanted = validate_cpus(cpus)
    why = set_process_affinity(cpus)
    log = node.get_logger()
    if why:
        log.warning(f'cpu_affinity: {why}')
    elif wanted:
        log.info(f'every thread of {node.get_name()} on CPU {sorted(wanted)}')
    request, why = CpuLatencyRequest.open(latency_us)
    if why:
        log.warning(f'cpu_dma_latency_us: {why}')
    elif request is not None:
        log.info(f'CPU wake-up latency held at {latency_us} us (machine-wide, while {node.get_name()} runs)')
    return request
