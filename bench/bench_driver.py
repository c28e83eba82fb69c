"""CANopen winch driver: CPU per SYNC cycle, highest sustained SYNC rate, computed bus load.

Set-up: ``WinchDriver`` and three emulated EPOS4 drives (``sam_sim.epos4.Epos4Bank``, wall-clock
thread) in this process on a python-can ``virtual`` bus, drives enabled and tracking a slow
sine command streamed at 100 Hz, as the node would run.

- ``driver_cycle_cpu_*_us``: CPU per SYNC cycle for 3 drives = CPU time of the cycle thread's
  ``cycle()`` (per cycle: supervision, 3 controlwords/targets, 3 RPDO + SYNC sends through the
  virtual backend, which deep-copies every frame) + the driver's receive thread CPU averaged
  per cycle (3 TPDO1, TPDO2, heartbeats, EMCY decoding incl. python-can's dispatch).
- ``driver_cycle_cpu_nullbus_median_us``: the same ``cycle()`` with a bus whose ``send`` does
  nothing: the driver's own share, without the virtual backend's copies.
- ``driver_max_sync_hz``: highest SYNC rate (of 1000, 500, 250, 100 Hz) at which fewer than
  0.1 % of the cycles started more than half a period late (``WinchDriver.LATE_FRACTION``).
- ``can_bus_load_*_pct``: the computed load of the chosen mapping (SYNC + RPDO1 6 B + TPDO1 6 B
  per drive per cycle, TPDO2 8 B every 10th cycle, heartbeats at 10 Hz) at 1 Mbit/s, worst-case
  bit stuffing.
"""

from __future__ import annotations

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


def _run(rate_hz: int, duration: float) -> dict:
    from sam_sim.epos4 import Epos4Bank

    channel = f'bench-{uuid.uuid4().hex[:8]}'
    with Epos4Bank.open(interface='virtual', channel=channel, initial_lengths=[0.83, 0.83, 0.83]) as bank:
        bank.start_realtime(1e-3)
        cfg = DriverConfig.from_sam_config(sync_period_s=1.0 / rate_hz, max_rate=0.05)
        drv = WinchDriver(cfg, can.Bus(interface='virtual', channel=channel), own_bus=True)
        drv.start()
        try:
            drv.enable()
            start = bank.cable_lengths()
            reader = drv.network.notifier._readers[0]  # the driver's receive thread
            rx0, c0, n0, late0 = _thread_cpu(reader.ident), drv.stats.count, drv.stats.count, drv.stats.late
            t0 = time.monotonic()
            while (t := time.monotonic() - t0) < duration:
                drv.command(start + 0.01 * np.sin(2 * np.pi * 0.5 * t))
                time.sleep(0.01)
            rx = _thread_cpu(reader.ident) - rx0
            n = drv.stats.count - n0
            late = drv.stats.late - late0
            lateness, cpu = drv.stats.samples()
            k = min(n, drv.stats.size)
            lateness, cpu = lateness[-k:], cpu[-k:]  # ring buffer order does not matter for percentiles
            faults = drv.status().message if drv.mode.value != 'enabled' else ''
            # a cheap null-bus figure on the same driver (after the timed run)
            null_cpu: list[float] = []
            if rate_hz == RATES_HZ[0]:
                drv._stop.set()
                drv._thread.join()
                real, drv.network.bus = drv.network.bus, _NullBus()
                for _ in range(5000):
                    a = time.thread_time_ns()
                    drv.cycle()
                    null_cpu.append((time.thread_time_ns() - a) * 1e-3)
                drv.network.bus = real
                drv._thread = None
            return {'cycles': n, 'late': late, 'rx_per_cycle_s': rx / max(n, 1), 'cpu': cpu, 'lateness': lateness,
                    'skipped': drv.stats.skipped, 'faults': faults, 'null_cpu_us': np.array(null_cpu),
                    'c0': c0}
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
    results = {rate: _run(rate, duration) for rate in RATES_HZ}
    r1k = results[RATES_HZ[0]]
    tx_med = float(np.median(r1k['cpu'])) * 1e6
    tx_p99 = float(np.percentile(r1k['cpu'], 99)) * 1e6
    rx_us = r1k['rx_per_cycle_s'] * 1e6
    late_pct = {rate: 100.0 * r['late'] / max(r['cycles'], 1) for rate, r in results.items()}
    sustained = [rate for rate in RATES_HZ if late_pct[rate] < 0.1 and not results[rate]['faults']]
    max_hz = max(sustained) if sustained else 0
    load_note = f'; machine load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores'
    notes = ', '.join(f'{rate} Hz: {late_pct[rate]:.2f} % late of {results[rate]["cycles"]}'
                      + (f' (FAULT {results[rate]["faults"]})' if results[rate]['faults'] else '')
                      for rate in RATES_HZ)
    l1k = bus_load_of(DriverConfig.from_sam_config(sync_period_s=1e-3))
    l500 = bus_load_of(DriverConfig.from_sam_config(sync_period_s=2e-3))
    jitter_p99 = float(np.percentile(r1k['lateness'], 99)) * 1e6
    return {
        'driver_cycle_cpu_median_us': {
            'value': tx_med + rx_us, 'unit': 'us', 'goal': 100, 'better': 'lower',
            'note': f'3 emulated drives, virtual bus, 1 kHz, {r1k["cycles"]} cycles: cycle thread median '
                    f'{tx_med:.1f} us + receive thread {rx_us:.1f} us per cycle (mean){load_note}'},
        'driver_cycle_cpu_p99_us': {
            'value': tx_p99 + rx_us, 'unit': 'us', 'goal': 100, 'better': 'lower',
            'note': f'cycle thread p99 {tx_p99:.1f} us + receive thread mean {rx_us:.1f} us per cycle'},
        'driver_cycle_cpu_nullbus_median_us': {
            'value': float(np.median(r1k['null_cpu_us'])), 'unit': 'us', 'goal': 100, 'better': 'lower',
            'note': 'cycle() alone with a no-op bus send (the driver\'s own share, no virtual-backend copies); '
                    f'p99 {float(np.percentile(r1k["null_cpu_us"], 99)):.1f} us'},
        'driver_max_sync_hz': {
            'value': max_hz, 'unit': 'Hz', 'goal': 1000, 'better': 'higher',
            'note': f'< 0.1 % of cycles later than half a period, in-process with the emulated drives; '
                    f'{notes}{load_note}'},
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
