"""CANopen winch driver: CPU per SYNC cycle, highest sustained SYNC rate, computed bus load.

Set-up: ``WinchDriver`` and three emulated EPOS4 drives (``sam_sim.epos4.Epos4Bank``, wall-clock
thread) in this process on a python-can ``virtual`` bus, drives enabled and tracking a slow
sine command streamed at 100 Hz, as the node would run (GIL switch interval as the node sets
it; start-up objects collected and frozen after enabling, as the node does, ``FREEZE_GC``).

Two host configurations, both with the SYNC thread at SCHED_FIFO ``RT_PRIORITY``:

- **tuned** (the main keys; what ``sam_description/config/robot.params.yaml`` sets on sam-winch-driver, and
  what cyclictest does for its own measurements): every thread of the process on one CPU
  (``cpu_affinity``, the last CPU) and the machine's CPU wake-up latency held at 0 us
  (``cpu_dma_latency_us``, PM QoS). Here that also puts the emulated drives' threads on the
  driver's CPU: they compete with it for that CPU (on the robot they are on the wire), but a
  frame to them no longer wakes a thread on the other CPU.
- **untuned** (``*_untuned`` keys): no affinity, no latency request; the SYNC thread FIFO only.

Figures:

- ``driver_cycle_cpu_*_us``: CPU per SYNC cycle for 3 drives: the SYNC thread's CPU time of one
  whole turn of its loop, read once per cycle by the driver (``CycleStats.cpu``): the sleep to
  the slot (its system call), the reception before the cycle (3 TPDO1, every 10th cycle 3
  TPDO2, heartbeats, EMCY, incl. python-can's ``recv``), ``cycle()`` (supervision, 3
  controlwords/targets, 3 RPDO + SYNC sends through the virtual backend, which copies every
  frame for the emulated drives' bus) and the bookkeeping; median / p99 of the per-cycle
  samples, + the mean per cycle of any receive thread of the driver (canopen's notifier runs
  only before and after cyclic operation: 0). The note says what a bare sleep to a 1 kHz
  schedule costs on this machine in the same configuration.
- ``driver_cpu_per_cycle_mean_us``: everything the driver's threads used over the run / cycles.
- ``driver_cycle_cpu_nullbus_median_us``: ``cycle()`` alone with a bus whose ``send`` does
  nothing: the driver's own logic, without the virtual backend.
- ``driver_max_sync_hz``: highest SYNC rate (of 1000, 500, 250, 100 Hz) at which fewer than
  0.1 % of the cycles started more than half a period late (``WinchDriver.LATE_FRACTION``).
  A cycle starts after the reception that precedes it (the frames since the last cycle): its
  lateness includes that. With ``--quick`` (2 s) 0.1 % at 1 kHz is 2 cycles; the full run has
  6000. The notes give a bare sleep loop's late % in the same configuration and run: no driver
  can be better than it. ``driver_max_sync_hz_scripted_peer``: the same (tuned) with the tests'
  frame-scripted drives (a far lighter peer than the emulator).
- ``can_bus_load_*_pct``: the computed load of the chosen mapping (SYNC + RPDO1 6 B + TPDO1 6 B
  per drive per cycle, TPDO2 8 B every 10th cycle, heartbeats at 10 Hz) at 1 Mbit/s, worst-case
  bit stuffing.

What the two knobs do (the figures of each run are in ``docs/performance.md``, beside the bare
sleep loop measured in the same run):

- On a virtual machine most late wake-ups are the way back of a halted virtual CPU, not the
  scheduler: a normally scheduled busy-wait loop is never late where a sleep-to-schedule loop
  is. Held at 0 us of wake-up latency (PM QoS), idle CPUs poll instead of halting, which shortens
  the sleep's way back and cuts its CPU.
- Pinning every thread of the process to one CPU removes the cross-CPU wake-up of the emulated
  drives' receive thread (an inter-processor interrupt, which a VM exits for) and the
  interpreter lock's trips between CPUs.
- The late cycles left when tuned are stalls of the host's wake-up timer: a bare sleep loop in
  the same configuration has as many, and only a loop that never sleeps has none. So the
  < 0.1 % criterion at 1 kHz is at the machine's floor: ``driver_late_pct_1khz`` is reported
  beside ``sleep_loop_late_pct_1khz`` of the same run.
- Untuned, a spin before each SYNC (``sync_spin_s``) or the process's other threads at
  SCHED_FIFO trade CPU for fewer late cycles; neither is needed with the two knobs.
"""

from __future__ import annotations

import collections
import contextlib
import gc
import math
import os
import time
import uuid
from collections.abc import Iterator

import can
import numpy as np
from sam_winch_driver.config import DriverConfig, bus_load_of
from sam_winch_driver.driver import WinchDriver
from sam_winch_driver.timing import GIL_SWITCH_INTERVAL_S, freeze_gc
from sam_winch_driver.errors import WinchError

RATES_HZ = (1000, 500, 250, 100)
#: SCHED_FIFO priority of the SYNC thread in the timing runs, as on the robot
#: (``realtime_priority``). On a shared machine a normally scheduled thread that sleeps to a
#: 1 ms schedule is itself late several % of the time (see the baseline in the notes).
RT_PRIORITY = 10
#: The tuned configuration's wake-up latency request [us] (``cpu_dma_latency_us``).
TUNED_LATENCY_US = 0
#: Collect and freeze the start-up objects once the drives are enabled, as sam-winch-driver does.
FREEZE_GC = os.environ.get('SAM_BENCH_DRIVER_FREEZE_GC', '1') != '0'


@contextlib.contextmanager
def _host(tuned: bool) -> Iterator[str]:
    """The tuned configuration for the duration of the block (every thread of this process on
    the last CPU, the wake-up latency request held), or nothing; yields what was applied or refused."""
    from sam_node.realtime import CpuLatencyRequest, available_cpus, process_affinity, set_process_affinity

    if not tuned:
        yield 'untuned (all CPUs, no wake-up latency request)'
        return
    cpu = max(available_cpus())
    before = sorted(set().union(*process_affinity()))
    why = set_process_affinity([cpu])
    request, why_latency = CpuLatencyRequest.open(TUNED_LATENCY_US)
    try:
        yield (f'tuned: {why or f"every thread on CPU {cpu}"}; '
               f'{why_latency or f"wake-up latency held at {TUNED_LATENCY_US} us"}')
    finally:
        if request is not None:
            request.close()
        set_process_affinity(before)


def _sleep_baseline(priority: int, duration: float, period: float = 1e-3) -> tuple[float, float]:
    """(% of slots a bare sleep-to-schedule loop (no work) starts more than half a period late,
    its thread CPU per slot [us]: what one sleep to the next slot costs on this machine).

    Counted as the driver counts (``WinchDriver._loop``): after a stall the slots already past
    are dropped, not each counted late, so that one stall is one late cycle in both figures.
    """
    import os
    import threading

    out: list[float] = []
    n = max(1, round(duration / period))

    def loop() -> None:
        if priority:
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            except OSError:
                pass
        late, slot = 0, time.monotonic() + period
        c0 = time.thread_time()
        for _ in range(n):
            d = slot - time.monotonic()
            if d > 0:
                time.sleep(d)
            now = time.monotonic()
            late += now - slot > 0.5 * period
            slot += period
            if now - slot > period:
                slot += int((now - slot) / period) * period
        out.extend((100.0 * late / n, (time.thread_time() - c0) / n * 1e6))

    t = threading.Thread(target=loop)
    t.start()
    t.join()
    return out[0], out[1]


class _NullBus(can.BusABC):
    """A bus that accepts every frame and receives nothing."""

    def __init__(self) -> None:
        super().__init__(channel='null')

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        pass

    def _recv_internal(self, timeout: float | None) -> tuple[None, bool]:
        time.sleep(min(timeout or 0.0, 0.05))
        return None, False


def _thread_cpu(thread_ident: int) -> float:
    """CPU time [s] of another thread of this process."""
    return time.clock_gettime(time.pthread_getcpuclockid(thread_ident))


class _ScriptedPeer:
    """The frame-scripted drives of the driver's tests (a far lighter peer than the emulator)."""

    def __init__(self, channel: str) -> None:
        from sam_winch_driver.scripted_drives import ScriptedDrives

        self.drives = ScriptedDrives(channel)
        # The tests' peer records every frame the master sends (for their assertions): over a
        # timing run that list grows by 5 frames a cycle and the interpreter's full collections,
        # which stop every thread, grow with it (tens of ms after a few s). Keep the last few only.
        self.drives.frames = collections.deque(maxlen=1000)
        for n in self.drives.nodes.values():
            n.position = 225000

    def __enter__(self) -> _ScriptedPeer:  # noqa: PYI034
        self.drives.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        self.drives.__exit__(*exc)

    def cable_lengths(self) -> np.ndarray:
        from sam_description import Rigging

        return Rigging.from_config().increments_to_lengths(
            np.array([n.position for n in self.drives.nodes.values()], dtype=float))


def _peer(kind: str, channel: str):  # type: ignore[no-untyped-def]
    if kind == 'scripted':
        return _ScriptedPeer(channel)
    from sam_sim.epos4 import Epos4Bank

    bank = Epos4Bank.open(interface='virtual', channel=channel, initial_lengths=[0.83, 0.83, 0.83])
    bank.start_realtime(1e-3)
    return bank


def _failed(why: str) -> dict:
    """A run that never cycled (its figures: 0 cycles, the reason as the fault)."""
    empty = np.zeros(1)
    return {'cycles': 0, 'late': 0, 'rx_thread_per_cycle_s': 0.0, 'sends': [], 'all_per_cycle_s': 0.0,
            'cpu': empty, 'busy': empty, 'lateness': empty, 'skipped': 0, 'faults': why,
            'null_cpu_us': empty, 'c0': 0}


def _run(rate_hz: int, duration: float, peer: str = 'emulated', *, tuned: bool = True) -> dict:
    """One timed run in the tuned or untuned host configuration (:func:`_host`)."""
    with _host(tuned) as host:
        return {**_timed(rate_hz, duration, peer, null_bus=rate_hz == RATES_HZ[0] and peer == 'emulated'),
                'host': host}


def _timed(rate_hz: int, duration: float, peer: str, *, null_bus: bool) -> dict:
    channel = f'bench-{uuid.uuid4().hex[:8]}'
    with _peer(peer, channel) as bank:
        cfg = DriverConfig.from_sam_config(sync_period_s=1.0 / rate_hz, max_rate=0.05, realtime_priority=RT_PRIORITY)
        drv = WinchDriver(cfg, can.Bus(interface='virtual', channel=channel), own_bus=True)
        try:
            drv.start()
        except WinchError as exc:  # e.g. starved at start-up on a loaded machine: say so, go on
            return _failed(f'start failed: {exc}')
        try:
            try:
                drv.enable()
            except WinchError as exc:
                return _failed(f'enable failed: {exc}')
            if FREEZE_GC:
                freeze_gc()  # as sam-winch-driver does after start()
            start = bank.cable_lengths()
            # Every thread of the driver: the cycle thread and canopen's notifier thread if it runs
            # (the driver receives in the cycle thread; an older one had a receive thread).
            notifier = drv.network.notifier
            rx_threads = [r.ident for r in notifier._readers] if notifier is not None else []
            sync_ident = drv._thread.ident
            n0, late0 = drv.stats.count, drv.stats.late
            sy0, rx0 = _thread_cpu(sync_ident), sum(_thread_cpu(i) for i in rx_threads)
            t0 = time.monotonic()
            while (t := time.monotonic() - t0) < duration:
                drv.command(start + 0.01 * np.sin(2 * np.pi * 0.5 * t))
                time.sleep(0.01)
            sy, rx = _thread_cpu(sync_ident) - sy0, sum(_thread_cpu(i) for i in rx_threads) - rx0
            n = drv.stats.count - n0
            late = drv.stats.late - late0
            lateness, cpu = drv.stats.samples()
            lateness, cpu = lateness[n0:n0 + n], cpu[n0:n0 + n]  # this run's cycles (n0 + n < ring size)
            busy = drv.stats.busy[n0:n0 + n].copy()
            faults = drv.status().message if drv.mode.value != 'enabled' else ''
            # a cheap null-bus figure on the same driver (after the timed run)
            null_cpu: list[float] = []
            if null_bus:
                drv._stop.set()
                drv._thread.join()
                real, drv.network.bus = drv.network.bus, _NullBus()
                for _ in range(5000):
                    a = time.thread_time_ns()
                    drv.cycle()
                    null_cpu.append((time.thread_time_ns() - a) * 1e-3)
                drv.network.bus = real
                drv._thread = None
            return {'cycles': n, 'late': late, 'rx_thread_per_cycle_s': rx / max(n, 1),
                    'all_per_cycle_s': (sy + rx) / max(n, 1), 'cpu': cpu, 'busy': busy, 'lateness': lateness,
                    'skipped': drv.stats.skipped, 'faults': faults, 'null_cpu_us': np.array(null_cpu),
                    'c0': n0}
        finally:
            drv.stop()
            if FREEZE_GC:
                gc.unfreeze()  # the next run's start-up objects are its own


def run(args) -> dict[str, dict]:
    import sys

    quick = getattr(args, 'quick', False)
    previous = sys.getswitchinterval()
    sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)  # as sam-winch-driver runs
    try:
        return _figures(quick)
    finally:
        sys.setswitchinterval(previous)


def _baseline(tuned: bool, duration: float) -> tuple[float, float]:
    with _host(tuned):
        return _sleep_baseline(RT_PRIORITY, duration)


def _figures(quick: bool) -> dict[str, dict]:
    import os

    duration = 2.0 if quick else 10.0
    (base_tuned, sleep_cpu_tuned) = _baseline(True, duration)
    (base_untuned, sleep_cpu_untuned) = _baseline(False, duration)
    results = {rate: _run(rate, duration) for rate in RATES_HZ}
    light = {rate: _run(rate, duration, 'scripted') for rate in RATES_HZ[:2]}
    untuned = {rate: _run(rate, duration, tuned=False) for rate in RATES_HZ[:2]}
    r1k, u1k = results[RATES_HZ[0]], untuned[RATES_HZ[0]]

    def us(x: np.ndarray, q: float) -> float:
        return float(np.percentile(x, q)) * 1e6

    def pct(r: dict) -> float:
        return 100.0 * r['late'] / max(r['cycles'], 1)

    def sustained_of(runs: dict[int, dict]) -> int:
        ok = [rate for rate, r in runs.items() if pct(r) < 0.1 and not r['faults']]
        return max(ok) if ok else 0

    def notes_of(runs: dict[int, dict]) -> str:
        return ', '.join(f'{rate} Hz: {pct(r):.2f} % late of {r["cycles"]} (CPU median {us(r["cpu"], 50):.0f} us)'
                         + (f' (FAULT {r["faults"]})' if r['faults'] else '') for rate, r in runs.items())

    machine = f'; machine load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores'
    tuned_note = (f'; {r1k["host"]}; SYNC thread SCHED_FIFO {RT_PRIORITY}; a bare 1 kHz sleep loop in the same '
                  f'configuration: {base_tuned:.2f} % late, {sleep_cpu_tuned:.0f} us CPU per sleep{machine}')
    untuned_note = (f'; {u1k["host"]}; SYNC thread SCHED_FIFO {RT_PRIORITY}; a bare 1 kHz sleep loop in the same '
                    f'configuration: {base_untuned:.2f} % late, {sleep_cpu_untuned:.0f} us CPU per sleep{machine}')
    l1k = bus_load_of(DriverConfig.from_sam_config(sync_period_s=1e-3))
    l500 = bus_load_of(DriverConfig.from_sam_config(sync_period_s=2e-3))
    rx_us = r1k['rx_thread_per_cycle_s'] * 1e6  # a receive thread of the driver's, if any (none now)

    def cpu_note(r: dict) -> str:
        return (f'3 emulated drives, virtual bus, 1 kHz, {r["cycles"]} cycles: CPU of the SYNC thread per cycle, all '
                f'of it (sleep, reception, cycle(), bookkeeping), median {us(r["cpu"], 50):.1f} us, p99 '
                f'{us(r["cpu"], 99):.1f} us (+ a separate receive thread {r["rx_thread_per_cycle_s"] * 1e6:.1f} '
                f'us/cycle); cycle() wall median {us(r["busy"], 50):.1f} us')

    return {
        'driver_cycle_cpu_median_us': {
            'value': us(r1k['cpu'], 50) + rx_us, 'unit': 'us', 'goal': 100, 'better': 'lower',
            'note': cpu_note(r1k) + "; the driver's own logic: driver_cycle_cpu_nullbus_median_us" + tuned_note},
        'driver_cycle_cpu_p99_us': {
            'value': us(r1k['cpu'], 99) + rx_us, 'unit': 'us', 'goal': 100, 'better': 'lower',
            'note': 'p99 of the per-cycle CPU of driver_cycle_cpu_median_us' + tuned_note},
        'driver_cpu_per_cycle_mean_us': {
            'value': r1k['all_per_cycle_s'] * 1e6, 'unit': 'us', 'goal': 100, 'better': 'lower',
            'note': "all CPU of the driver's threads (cycle thread whole, receive thread if any) over the 1 kHz "
                    'run / cycles' + tuned_note},
        'driver_cycle_cpu_nullbus_median_us': {
            'value': float(np.median(r1k['null_cpu_us'])), 'unit': 'us', 'goal': 100, 'better': 'lower',
            'note': "cycle() alone with a no-op bus send (the driver's own share, no virtual-backend copies); "
                    f'p99 {float(np.percentile(r1k["null_cpu_us"], 99)):.1f} us'},
        'driver_max_sync_hz': {
            'value': sustained_of(results), 'unit': 'Hz', 'goal': 1000, 'better': 'higher',
            'note': '< 0.1 % of cycles later than half a period, in-process with the emulated drives; '
                    f'{notes_of(results)}' + tuned_note},
        'driver_max_sync_hz_scripted_peer': {
            'value': sustained_of(light), 'unit': 'Hz', 'goal': 1000, 'better': 'higher',
            'note': 'as driver_max_sync_hz with the frame-scripted drives of the tests instead of the emulator; '
                    f'{notes_of(light)}' + tuned_note},
        'driver_late_pct_1khz': {
            'value': pct(r1k), 'unit': '%', 'goal': 0.1, 'better': 'lower',
            'note': f'cycles at 1 kHz starting more than half a period late, of {r1k["cycles"]}; compare '
                    'sleep_loop_late_pct_1khz, the floor of this machine' + tuned_note},
        'sleep_loop_late_pct_1khz': {
            'value': base_tuned, 'unit': '%', 'goal': None, 'better': 'lower',
            'note': f'a bare sleep-to-schedule loop (no work) at 1 kHz for {duration:g} s in the tuned configuration, '
                    'counted as the driver counts: what any thread that sleeps to a 1 kHz schedule gets here '
                    f'(untuned: {base_untuned:.2f} %){machine}'},
        'driver_sync_lateness_p99_us': {
            'value': us(r1k['lateness'], 99), 'unit': 'us', 'goal': 500, 'better': 'lower',
            'note': 'SYNC start minus its slot at 1 kHz (late = more than 500 us)' + tuned_note},
        'driver_cycle_cpu_median_us_untuned': {
            'value': us(u1k['cpu'], 50), 'unit': 'us', 'goal': None, 'better': 'lower',
            'note': cpu_note(u1k) + untuned_note},
        'driver_max_sync_hz_untuned': {
            'value': sustained_of(untuned), 'unit': 'Hz', 'goal': None, 'better': 'higher',
            'note': f'as driver_max_sync_hz (1000, 500 Hz), untuned; {notes_of(untuned)}' + untuned_note},
        'driver_sync_lateness_p99_us_untuned': {
            'value': us(u1k['lateness'], 99), 'unit': 'us', 'goal': None, 'better': 'lower',
            'note': 'SYNC start minus its slot at 1 kHz, untuned' + untuned_note},
        'can_bus_load_1khz_pct': {
            'value': 100 * l1k.load, 'unit': '%', 'goal': 80, 'better': 'lower', 'note': l1k.describe()},
        'can_bus_load_500hz_pct': {
            'value': 100 * l500.load, 'unit': '%', 'goal': 80, 'better': 'lower', 'note': l500.describe()},
    }


if __name__ == '__main__':
    import argparse
    import json

    ap = argparse.ArgumentParser()
    ap.add_argument('--quick', action='store_true')
    out = run(ap.parse_args())
    print(json.dumps({k: {kk: (round(vv, 2) if isinstance(vv, float) and math.isfinite(vv) else vv)
                          for kk, vv in v.items()} for k, v in out.items()}, indent=1))
