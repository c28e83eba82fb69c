"""CANopen winch driver: CPU per SYNC cycle, highest sustained SYNC rate, computed bus load.

Set-up: ``WinchDriver`` and three emulated EPOS4 drives (``sam_sim.epos4.Epos4Bank``, wall-clock
thread) in this process on a python-can ``virtual`` bus, drives enabled and tracking a slow
sine command streamed at 100 Hz, as the node would run (GIL switch interval as the node sets
it; start-up objects collected and frozen after enabling, as the node does, ``FREEZE_GC``).

- ``driver_cycle_cpu_*_us``: CPU per SYNC cycle for 3 drives: the SYNC thread's CPU time of one
  whole turn of its loop, read once per cycle by the driver (``CycleStats.cpu``): the sleep to
  the slot (its system call), the reception before the cycle (3 TPDO1, every 10th cycle 3
  TPDO2, heartbeats, EMCY, incl. python-can's ``recv``), ``cycle()`` (supervision, 3
  controlwords/targets, 3 RPDO + SYNC sends through the virtual backend, which copies every
  frame for the emulated drives' bus) and the bookkeeping; median / p99 of the per-cycle
  samples, + the mean per cycle of any receive thread of the driver (canopen's notifier runs
  only before and after cyclic operation: 0). The note says where the time goes: what a bare
  sleep to a 1 kHz schedule costs on this machine, the wall time of the one send per cycle that
  wakes the emulated drives' receive thread (blocked in the virtual bus's queue) and of the
  other sends (a diagnostic run with ``bus.send`` wrapped, ``time_sends``).
- ``driver_cpu_per_cycle_mean_us``: everything the driver's threads used over the run / cycles.
- ``driver_cycle_cpu_nullbus_median_us``: ``cycle()`` alone with a bus whose ``send`` does
  nothing: the driver's own logic, without the virtual backend.
- ``driver_max_sync_hz``: highest SYNC rate (of 1000, 500, 250, 100 Hz) at which fewer than
  0.1 % of the cycles started more than half a period late (``WinchDriver.LATE_FRACTION``), with
  the SYNC thread at SCHED_FIFO priority ``RT_PRIORITY`` (the robot set-up, ``realtime_priority``).
  A cycle starts after the reception that precedes it (the frames since the last cycle): its
  lateness includes that. With ``--quick`` (2 s) 0.1 % at 1 kHz is 2 cycles; the full run has 6000.
  The notes give a bare sleep loop's late % in the same run: on a shared machine it moves
  between 0.00 % and over 1 %, and no driver can be better than it.
  ``driver_max_sync_hz_scripted_peer``: the same with the tests' frame-scripted drives;
  ``driver_max_sync_hz_spin``: 1000 / 500 Hz with ``sync_spin_s = SPIN_S`` (the driver's
  default is 0: the spin is CPU every cycle, see the note's CPU medians);
  ``driver_max_sync_hz_process_rt``: 1000 / 500 Hz with every other thread of the process (the
  emulated drives') at SCHED_FIFO ``PEER_PRIORITY``, as ``process_realtime_priority`` would.
  A run whose driver cannot start or enable (starved by the machine) is reported with its
  reason as the fault, not as an error of the whole bench.
- ``can_bus_load_*_pct``: the computed load of the chosen mapping (SYNC + RPDO1 6 B + TPDO1 6 B
  per drive per cycle, TPDO2 8 B every 10th cycle, heartbeats at 10 Hz) at 1 Mbit/s, worst-case
  bit stuffing.

Measured on the shared 2-core test machine (a VM; others' test suites and ROS graphs, some
at SCHED_FIFO 20, ran on and off), the full run (6 s per rate):

- Before (the driver with plain ``can.Message`` frames, CPU read around ``cycle()``, old figure
  = ``cycle()`` median + the rest of the thread's CPU averaged): on an idle machine median 137
  us (61.8 + 75.6), p99 235 us, mean 146 us, logic alone 5.4 us, 1000 Hz 0.51 % late, 500 Hz
  sustained; the same code rerun at load average 1.9: median 123 us (59.0 + 64.0), p99 271 us,
  mean 132 us, late 0.17 % (1000 Hz) / 0.13 % (500 Hz) / 0.07 % (250 Hz).
- After (``CyclicFrame``, one CPU read per cycle, whole-turn figure) at load average 0.3, bare
  sleep loop 0.00 % late at FIFO: median 104 us, p99 299 us, mean 119 us, logic alone 6.5 us,
  late 0.15 % (1000 Hz) / 0.13 % (500 Hz) / 0.00 % (250 Hz): 250 Hz sustained. Spin variant
  (200 us): 0.18 % / 0.23 % late for 255 / 241 us CPU per cycle. Process real time: 0.48 % /
  0.07 % (500 Hz sustained). Scripted peer: 0.12 % / 0.27 %.
- Old and new alternately, same harness, 1 kHz, load average 0.4-0.5: CPU mean per cycle
  154.7 / 152.1 / 143.6 us before, 146.2 / 133.0 / 134.5 us after (-8 %); at load 1.0-1.3:
  131.6 / 168.3 / 164.4 / 150.3 before, 132.8 / 139.3 / 153.0 / 133.0 after.
- Where the ~104 us go (quiet machine): a bare sleep to a 1 kHz slot costs 20-40 us of CPU per
  cycle on this VM by itself (33 us in that run; it varies with the machine's state); the one
  send per cycle that wakes the emulated drives' receive thread 12-32 us wall (futex wake of a
  thread on the other core), each other send 3-4 us (python-can's copy and queue); the
  reception of ~3.3 frames 15-25 us; the driver's own logic 5-7 us. The wake-up and the other
  core's share of the interpreter lock are the in-process emulator's, not the driver's: on the
  robot the drives are on the wire.
- The late cycles on a quiet machine (0.5-6 ms stalls, 0.1-0.6 % at 1 kHz) are not the
  collector (its long collections all fall in the start-up, before the timed window) nor the
  machine's scheduling alone (the bare FIFO loop is late 0.00 % in the same run); most likely
  they are waits for the interpreter lock held by the emulated drives' threads sharing the
  process (not proven: the lighter scripted peer is late about as often at 1 kHz).
"""

from __future__ import annotations

import collections
import gc
import math
import os
import time
import uuid

import can
import numpy as np
from sam_winch_driver.driver import (
    GIL_SWITCH_INTERVAL_S,
    DriverConfig,
    WinchDriver,
    bus_load_of,
    freeze_gc,
)
from sam_winch_driver.errors import WinchError

RATES_HZ = (1000, 500, 250, 100)
#: SCHED_FIFO priority of the SYNC thread in the timing runs, as on the robot
#: (``realtime_priority``). On a shared machine a normally scheduled thread that sleeps to a
#: 1 ms schedule is itself late several % of the time (see the baseline in the notes).
RT_PRIORITY = 10
#: ``sync_spin_s`` of the spin variant (the driver's default is 0: sleep to the slot).
SPIN_S = 2e-4
#: SCHED_FIFO priority of every other thread in the process-real-time variant (below the SYNC
#: thread's, as sam-winch-driver's ``process_realtime_priority`` would be set).
PEER_PRIORITY = 5
#: Collect and freeze the start-up objects once the drives are enabled, as sam-winch-driver does.
FREEZE_GC = os.environ.get('SAM_BENCH_DRIVER_FREEZE_GC', '1') != '0'


def _sleep_baseline(priority: int, n: int = 3000, period: float = 1e-3) -> tuple[float, float]:
    """(% of slots a bare sleep-to-schedule loop (no work) starts more than half a period late,
    its thread CPU per slot [us]: what one sleep to the next slot costs on this machine)."""
    import os
    import threading

    out: list[float] = []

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
            late += time.monotonic() - slot > 0.5 * period
            slot += period
        out.extend((100.0 * late / n, (time.thread_time() - c0) / n * 1e6))

    t = threading.Thread(target=loop)
    t.start()
    t.join()
    return out[0], out[1]


def _set_other_threads_fifo(priority: int, keep: set[int]) -> list[int]:
    """Every thread of this process but ``keep`` (native ids) to SCHED_FIFO ``priority``; the ids switched.

    As ``process_realtime_priority`` does in sam-winch-driver: here it also covers the emulated
    drives' threads, which share the process (and its interpreter lock) with the driver.
    """
    import os

    done = []
    for tid in (int(t) for t in os.listdir('/proc/self/task')):
        if tid in keep:
            continue
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
            done.append(tid)
        except OSError:
            pass
    return done


def _restore_threads(tids: list[int]) -> None:
    import os

    for tid in tids:
        try:
            os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
        except OSError:
            pass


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
        import importlib.util
        import sys
        from pathlib import Path

        # by file path: 'test' is also the standard library's package name
        path = Path(__file__).resolve().parents[1] / 'sam_winch_driver' / 'test' / 'scripted.py'
        spec = importlib.util.spec_from_file_location('sam_winch_driver_scripted_drives', path)
        module = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
        sys.modules[spec.name] = module  # type: ignore[union-attr]
        spec.loader.exec_module(module)  # type: ignore[union-attr]
        self.drives = module.ScriptedDrives(channel)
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


def _run(rate_hz: int, duration: float, peer: str = 'emulated', *, spin_s: float | None = None,
         peer_priority: int = 0, time_sends: bool = False) -> dict:
    """One timed run; ``spin_s`` None = the driver's default ``sync_spin_s``; ``peer_priority`` > 0:
    every other thread of the process at that SCHED_FIFO priority; ``time_sends``: wall time of
    each send of the SYNC thread (a wrapper around ``bus.send``: a diagnostic run, not a figure's)."""
    channel = f'bench-{uuid.uuid4().hex[:8]}'
    switched: list[int] = []
    sends: list[tuple[int, int]] = []
    with _peer(peer, channel) as bank:
        extra = {} if spin_s is None else {'sync_spin_s': spin_s}
        cfg = DriverConfig.from_sam_config(sync_period_s=1.0 / rate_hz, max_rate=0.05, realtime_priority=RT_PRIORITY,
                                           **extra)
        drv = WinchDriver(cfg, can.Bus(interface='virtual', channel=channel), own_bus=True)
        try:
            drv.start()
        except WinchError as exc:  # e.g. starved at start-up on a loaded machine: say so, go on
            return _failed(f'start failed: {exc}')
        try:
            if time_sends:
                real_send, clock_ns = drv.network.bus.send, time.perf_counter_ns

                def timed_send(msg: can.Message, timeout: float | None = None) -> None:
                    a = clock_ns()
                    real_send(msg, timeout)
                    sends.append((msg.arbitration_id, clock_ns() - a))

                drv.network.bus.send = timed_send
            if peer_priority:
                switched = _set_other_threads_fifo(peer_priority, {drv._thread.native_id})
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
            if rate_hz == RATES_HZ[0] and peer == 'emulated':
                drv._stop.set()
                drv._thread.join()
                real, drv.network.bus = drv.network.bus, _NullBus()
                for _ in range(5000):
                    a = time.thread_time_ns()
                    drv.cycle()
                    null_cpu.append((time.thread_time_ns() - a) * 1e-3)
                drv.network.bus = real
                drv._thread = None
            return {'cycles': n, 'late': late, 'rx_thread_per_cycle_s': rx / max(n, 1), 'sends': sends,
                    'all_per_cycle_s': (sy + rx) / max(n, 1), 'cpu': cpu, 'busy': busy, 'lateness': lateness,
                    'skipped': drv.stats.skipped, 'faults': faults, 'null_cpu_us': np.array(null_cpu),
                    'c0': n0}
        finally:
            _restore_threads(switched)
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


def _figures(quick: bool) -> dict[str, dict]:
    import os

    duration = 2.0 if quick else 6.0
    (base_normal, sleep_cpu_normal), (base_rt, sleep_cpu_rt) = _sleep_baseline(0), _sleep_baseline(RT_PRIORITY)
    results = {rate: _run(rate, duration) for rate in RATES_HZ}
    light = {rate: _run(rate, duration, 'scripted') for rate in RATES_HZ[:2]}
    spin = {rate: _run(rate, duration, spin_s=SPIN_S) for rate in RATES_HZ[:2]}
    prt = {rate: _run(rate, duration, peer_priority=PEER_PRIORITY) for rate in RATES_HZ[:2]}
    timed = _run(RATES_HZ[0], min(duration, 2.0), time_sends=True)
    r1k = results[RATES_HZ[0]]
    cpu_med = float(np.median(r1k['cpu'])) * 1e6
    cpu_p99 = float(np.percentile(r1k['cpu'], 99)) * 1e6
    busy_med = float(np.median(r1k['busy'])) * 1e6
    rx_us = r1k['rx_thread_per_cycle_s'] * 1e6  # a receive thread of the driver's, if any (none now)
    # wall time of each send by COB-ID: the first RPDO of a cycle wakes the emulated drives'
    # receive thread (blocked in the virtual bus's queue), the others find it awake
    by_id: dict[int, list[int]] = collections.defaultdict(list)
    for cob, ns in timed['sends'][len(timed['sends']) // 4:]:
        by_id[cob].append(ns)
    first_cob = 0x200 + DriverConfig.from_sam_config().node_ids[0]
    first_us = float(np.median(by_id.get(first_cob, [0]))) * 1e-3
    other_us = float(np.median([ns for cob, v in by_id.items() if cob != first_cob and cob < 0x600 for ns in v]
                               or [0])) * 1e-3

    def pct(r: dict) -> float:
        return 100.0 * r['late'] / max(r['cycles'], 1)

    def sustained_of(runs: dict[int, dict]) -> int:
        ok = [rate for rate, r in runs.items() if pct(r) < 0.1 and not r['faults']]
        return max(ok) if ok else 0

    def notes_of(runs: dict[int, dict], cpu: bool = False) -> str:
        return ', '.join(f'{rate} Hz: {pct(r):.2f} % late of {r["cycles"]}'
                         + (f' (CPU median {float(np.median(r["cpu"])) * 1e6:.0f} us/cycle)' if cpu else '')
                         + (f' (FAULT {r["faults"]})' if r['faults'] else '') for rate, r in runs.items())

    max_hz = sustained_of(results)
    load_note = (f'; SYNC thread SCHED_FIFO {RT_PRIORITY}; baseline: a bare 1 kHz sleep loop is late '
                 f'{base_normal:.2f} % (normal) / {base_rt:.2f} % (FIFO) here; machine load average '
                 f'{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores')
    notes = notes_of(results)
    light_notes = notes_of(light)
    l1k = bus_load_of(DriverConfig.from_sam_config(sync_period_s=1e-3))
    l500 = bus_load_of(DriverConfig.from_sam_config(sync_period_s=2e-3))
    jitter_p99 = float(np.percentile(r1k['lateness'], 99)) * 1e6
    return {
        'driver_cycle_cpu_median_us': {
            'value': cpu_med + rx_us, 'unit': 'us', 'goal': 100, 'better': 'lower',
            'note': f'3 emulated drives, virtual bus, 1 kHz, {r1k["cycles"]} cycles: median CPU of the SYNC '
                    f'thread per cycle, all of it (wait, reception, cycle(), bookkeeping) {cpu_med:.1f} us '
                    f'(+ a separate receive thread {rx_us:.1f} us/cycle); cycle() wall median {busy_med:.1f} us. '
                    f'Where it goes: one sleep to the slot costs {sleep_cpu_rt:.0f} us CPU here (bare loop, FIFO; '
                    f'{sleep_cpu_normal:.0f} us normal); a send that wakes the emulated drives\' receive thread '
                    f'(the first RPDO of each cycle) {first_us:.1f} us wall median, every other send '
                    f'{other_us:.1f} us; the driver\'s own logic: driver_cycle_cpu_nullbus_median_us{load_note}'},
        'driver_cycle_cpu_p99_us': {
            'value': cpu_p99 + rx_us, 'unit': 'us', 'goal': 100, 'better': 'lower',
            'note': f'p99 of the same per-cycle CPU {cpu_p99:.1f} us (+ receive thread {rx_us:.1f} us/cycle mean)'},
        'driver_cpu_per_cycle_mean_us': {
            'value': r1k['all_per_cycle_s'] * 1e6, 'unit': 'us', 'goal': 100, 'better': 'lower',
            'note': 'all CPU of the driver\'s threads (cycle thread whole, receive thread if any) over the 1 kHz '
                    'run / cycles'},
        'driver_cycle_cpu_nullbus_median_us': {
            'value': float(np.median(r1k['null_cpu_us'])), 'unit': 'us', 'goal': 100, 'better': 'lower',
            'note': 'cycle() alone with a no-op bus send (the driver\'s own share, no virtual-backend copies); '
                    f'p99 {float(np.percentile(r1k["null_cpu_us"], 99)):.1f} us'},
        'driver_max_sync_hz': {
            'value': max_hz, 'unit': 'Hz', 'goal': 1000, 'better': 'higher',
            'note': f'< 0.1 % of cycles later than half a period, in-process with the emulated drives; '
                    f'{notes}{load_note}'},
        'driver_max_sync_hz_spin': {
            'value': sustained_of(spin), 'unit': 'Hz', 'goal': 1000, 'better': 'higher',
            'note': f'as driver_max_sync_hz (1000, 500 Hz) with sync_spin_s = {SPIN_S * 1e6:.0f} us (sleep to '
                    f'{SPIN_S * 1e6:.0f} us before the slot, receive, spin to it; the spin is in the CPU figures '
                    f'given here); {notes_of(spin, cpu=True)}{load_note}'},
        'driver_max_sync_hz_process_rt': {
            'value': sustained_of(prt), 'unit': 'Hz', 'goal': 1000, 'better': 'higher',
            'note': f'as driver_max_sync_hz (1000, 500 Hz) with every other thread of the process (the emulated '
                    f'drives\', the command stream) at SCHED_FIFO {PEER_PRIORITY}, as process_realtime_priority '
                    f'sets them in sam-winch-driver: no thread holding the interpreter lock is preempted by the '
                    f'machine\'s other processes; {notes_of(prt, cpu=True)}{load_note}'},
        'driver_max_sync_hz_scripted_peer': {
            'value': sustained_of(light), 'unit': 'Hz', 'goal': 1000, 'better': 'higher',
            'note': 'as driver_max_sync_hz with the frame-scripted drives of the tests instead of the emulator '
                    f'(isolates the driver from the emulator\'s share of the interpreter); {light_notes}{load_note}'},
        'driver_sync_lateness_p99_us': {
            'value': jitter_p99, 'unit': 'us', 'goal': 500, 'better': 'lower',
            'note': 'SYNC start minus its slot at 1 kHz (late = more than 500 us)'},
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
