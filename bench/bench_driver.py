"""CANopen winch driver: CPU per SYNC cycle, highest sustained SYNC rate, computed bus load.

Set-up: ``WinchDriver`` and three emulated EPOS4 drives (``sam_sim.epos4.Epos4Bank``, wall-clock
thread) in this process on a python-can ``virtual`` bus, drives enabled and tracking a slow
sine command streamed at 100 Hz, as the node would run.

- ``driver_cycle_cpu_*_us``: CPU per SYNC cycle for 3 drives = CPU time of the cycle thread's
  ``cycle()`` (per cycle: supervision, 3 controlwords/targets, 3 RPDO + SYNC sends through the
  virtual backend, which deep-copies every frame; median / p99 of the per-cycle samples) + all
  the rest of the driver's CPU averaged per cycle: the cycle thread outside ``cycle()`` (its
  reception between cycles: 3 TPDO1, TPDO2, heartbeats, EMCY incl. python-can's recv; its
  waits and bookkeeping) and any receive thread of the driver (canopen's notifier, if running).
- ``driver_cpu_per_cycle_mean_us``: everything the driver's threads used over the run / cycles.
- ``driver_cycle_cpu_nullbus_median_us``: the same ``cycle()`` with a bus whose ``send`` does
  nothing: the driver's own share, without the virtual backend's copies.
- ``driver_max_sync_hz``: highest SYNC rate (of 1000, 500, 250, 100 Hz) at which fewer than
  0.1 % of the cycles started more than half a period late (``WinchDriver.LATE_FRACTION``), with
  the SYNC thread at SCHED_FIFO priority ``RT_PRIORITY`` (the robot set-up, ``realtime_priority``).
  A cycle starts after the reception that precedes it (the frames since the last cycle): its
  lateness includes that. With ``--quick`` (2 s) 0.1 % at 1 kHz is 2 cycles; the full run has 6000.
  ``driver_max_sync_hz_scripted_peer``: the same with the tests' frame-scripted drives.
- ``can_bus_load_*_pct``: the computed load of the chosen mapping (SYNC + RPDO1 6 B + TPDO1 6 B
  per drive per cycle, TPDO2 8 B every 10th cycle, heartbeats at 10 Hz) at 1 Mbit/s, worst-case
  bit stuffing.
"""

from __future__ import annotations

import collections
import math
import time
import uuid

import can
import numpy as np
from sam_winch_driver.driver import (
    GIL_SWITCH_INTERVAL_S,
    DriverConfig,
    WinchDriver,
    bus_load_of,
)

RATES_HZ = (1000, 500, 250, 100)
#: SCHED_FIFO priority of the SYNC thread in the timing runs, as on the robot
#: (``realtime_priority``). On a shared machine a normally scheduled thread that sleeps to a
#: 1 ms schedule is itself late several % of the time (see the baseline in the notes).
RT_PRIORITY = 10


def _sleep_baseline(priority: int, n: int = 3000, period: float = 1e-3) -> float:
    """% of slots a bare sleep-to-schedule loop (no work) starts more than half a period late."""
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
        for _ in range(n):
            d = slot - time.monotonic()
            if d > 0:
                time.sleep(d)
            late += time.monotonic() - slot > 0.5 * period
            slot += period
        out.append(100.0 * late / n)

    t = threading.Thread(target=loop)
    t.start()
    t.join()
    return out[0]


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


def _run(rate_hz: int, duration: float, peer: str = 'emulated') -> dict:
    channel = f'bench-{uuid.uuid4().hex[:8]}'
    with _peer(peer, channel) as bank:
        cfg = DriverConfig.from_sam_config(sync_period_s=1.0 / rate_hz, max_rate=0.05, realtime_priority=RT_PRIORITY)
        drv = WinchDriver(cfg, can.Bus(interface='virtual', channel=channel), own_bus=True)
        drv.start()
        try:
            drv.enable()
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
            return {'cycles': n, 'late': late, 'rx_thread_per_cycle_s': rx / max(n, 1),
                    'all_per_cycle_s': (sy + rx) / max(n, 1), 'cpu': cpu, 'busy': busy, 'lateness': lateness,
                    'skipped': drv.stats.skipped, 'faults': faults, 'null_cpu_us': np.array(null_cpu),
                    'c0': n0}
        finally:
            drv.stop()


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
    base_normal, base_rt = _sleep_baseline(0), _sleep_baseline(RT_PRIORITY)
    results = {rate: _run(rate, duration) for rate in RATES_HZ}
    light = {rate: _run(rate, duration, 'scripted') for rate in RATES_HZ[:2]}
    r1k = results[RATES_HZ[0]]
    cpu_med = float(np.median(r1k['cpu'])) * 1e6
    cpu_p99 = float(np.percentile(r1k['cpu'], 99)) * 1e6
    busy_med = float(np.median(r1k['busy'])) * 1e6
    rx_us = r1k['rx_thread_per_cycle_s'] * 1e6  # a receive thread of the driver's, if any (none now)
    late_pct = {rate: 100.0 * r['late'] / max(r['cycles'], 1) for rate, r in results.items()}
    sustained = [rate for rate in RATES_HZ if late_pct[rate] < 0.1 and not results[rate]['faults']]
    max_hz = max(sustained) if sustained else 0
    load_note = (f'; SYNC thread SCHED_FIFO {RT_PRIORITY}; baseline: a bare 1 kHz sleep loop is late '
                 f'{base_normal:.2f} % (normal) / {base_rt:.2f} % (FIFO) here; machine load average '
                 f'{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores')
    notes = ', '.join(f'{rate} Hz: {late_pct[rate]:.2f} % late of {results[rate]["cycles"]}'
                      + (f' (FAULT {results[rate]["faults"]})' if results[rate]['faults'] else '')
                      for rate in RATES_HZ)
    light_pct = {rate: 100.0 * r['late'] / max(r['cycles'], 1) for rate, r in light.items()}
    light_ok = [rate for rate in light if light_pct[rate] < 0.1 and not light[rate]['faults']]
    light_notes = ', '.join(f'{rate} Hz: {light_pct[rate]:.2f} % late of {light[rate]["cycles"]}' for rate in light)
    l1k = bus_load_of(DriverConfig.from_sam_config(sync_period_s=1e-3))
    l500 = bus_load_of(DriverConfig.from_sam_config(sync_period_s=2e-3))
    jitter_p99 = float(np.percentile(r1k['lateness'], 99)) * 1e6
    return {
        'driver_cycle_cpu_median_us': {
            'value': cpu_med + rx_us, 'unit': 'us', 'goal': 100, 'better': 'lower',
            'note': f'3 emulated drives, virtual bus, 1 kHz, {r1k["cycles"]} cycles: median CPU of the SYNC '
                    f'thread per cycle, all of it (wait, reception, cycle(), bookkeeping) {cpu_med:.1f} us '
                    f'(+ a separate receive thread {rx_us:.1f} us/cycle); cycle() wall median {busy_med:.1f} us'
                    f'{load_note}'},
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
        'driver_max_sync_hz_scripted_peer': {
            'value': max(light_ok) if light_ok else 0, 'unit': 'Hz', 'goal': 1000, 'better': 'higher',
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
