"""Cost of the emulated drives, in the ``bench/run.py`` format (``run(args) -> dict`` of figures).

Wire it with a one-line ``bench/bench_epos4.py``: ``from sam_sim.epos4.bench import run``.

- ``epos4_sync_us_per_drive``: one drive's SYNC handling in OPERATION ENABLED / CSP with the
  driver's mapping (sync RPDO1 applied, target latched, TPDO1 sent every SYNC, TPDO2 every
  10th) on a ``virtual`` bus; most of it is python-can's copy of the sent frame.
- ``epos4_sync_nullbus_us_per_drive``: the same on a bus whose ``send`` does nothing (the
  emulator's own share).
- ``epos4_advance_us_per_drive``: one ``advance(1 ms)`` while tracking a moving set-point.
- ``epos4_lockstep_cycles_per_s``: master (RPDO1 x 3 + SYNC) -> three drives -> 3 TPDO1 back ->
  ``bank.advance``, in lockstep in one process: the rate a test or a lockstep simulator gets.
"""

from __future__ import annotations

import statistics
import time
import uuid
from collections.abc import Callable
from typing import Any

import can

from . import od
from .bank import Epos4Bank
from .drive import Epos4Drive
from .testing import TestMaster


class _NullBus(can.BusABC):
    """A bus that accepts every frame and never receives one."""

    def __init__(self) -> None:
        super().__init__(channel='null')

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        return None

    def _recv_internal(self, timeout: float | None) -> tuple[None, bool]:
        return None, False


def _median_us(fn: Callable[[], None], calls: int, batches: int = 5) -> float:
    per_call = []
    for _ in range(batches):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        per_call.append((time.perf_counter() - t0) / calls * 1e6)
    return statistics.median(per_call)


def _enable(master: TestMaster, bank: Epos4Bank) -> dict[int, int]:
    for n in bank.node_ids:
        master.configure_csp(n)
    master.network.nmt.send_command(od.NMT_CS_START)
    master.round_trip(bank.node_ids[-1])
    targets = {n: int(master[n].sdo[od.POSITION_ACTUAL].raw) for n in bank.node_ids}
    for cw in (0x06, 0x07, 0x0F, 0x0F):
        master.cycle(targets, bank.advance, controlword=cw)
    return targets


def _sync_cost(drive: Epos4Drive, calls: int) -> float:
    rpdo = drive._rpdos[0x200 + drive.node_id]
    payload = rpdo.codec.pack(0x0F, round(drive.position))

    def one() -> None:
        drive._on_rpdo(rpdo.cob_id, payload, 0.0)
        drive._on_sync(0x80, b'', 0.0)

    return _median_us(one, calls)


def run(args: Any) -> dict[str, dict]:
    quick = bool(getattr(args, 'quick', False))
    calls = 500 if quick else 3000
    channel = f'epos4-bench-{uuid.uuid4().hex}'
    with TestMaster(channel) as master, Epos4Bank.open(interface='virtual', channel=channel) as bank:
        targets = _enable(master, bank)
        drive = bank[bank.node_ids[0]]
        sync_us = _sync_cost(drive, calls)
        # the same drive state on a null bus (no copy, no receiver)
        saved, null = drive.network.bus, _NullBus()
        drive.network.bus = null
        try:
            null_us = _sync_cost(drive, calls)
        finally:
            drive.network.bus = saved
            null.shutdown()
        step = [0]

        def moving() -> None:
            step[0] += 1
            drive._latched_target = targets[drive.node_id] + 10 * (step[0] % 2000)
            drive.advance(1e-3)

        drive.set_limit_sensor_stuck('off')
        drive._fe_window = 0xFFFFFFFF  # the saw-tooth set-point is not meant to be followed
        advance_us = _median_us(moving, calls)
        drive.set_limit_sensor_stuck(None)
    with TestMaster(channel + 'b') as master, Epos4Bank.open(interface='virtual', channel=channel + 'b') as bank:
        targets = _enable(master, bank)
        n = 300 if quick else 2000
        t0 = time.perf_counter()
        for _ in range(n):
            master.cycle(targets, bank.advance)
        lockstep = n / (time.perf_counter() - t0)
    note = 'median of 5 batches; virtual bus in one process'
    return {
        'epos4_sync_us_per_drive': {'value': sync_us, 'unit': 'us', 'goal': 50.0, 'better': 'lower', 'note': note},
        'epos4_sync_nullbus_us_per_drive': {'value': null_us, 'unit': 'us', 'goal': 20.0, 'better': 'lower',
                                            'note': note},
        'epos4_advance_us_per_drive': {'value': advance_us, 'unit': 'us', 'goal': 20.0, 'better': 'lower',
                                       'note': note},
        'epos4_lockstep_cycles_per_s': {'value': lockstep, 'unit': 'cycles/s', 'goal': 1000.0, 'better': 'higher',
                                        'note': '3 drives + plain canopen master, RPDO/SYNC/TPDO handshake per cycle'},
    }


if __name__ == '__main__':
    import json

    print(json.dumps(run(None), indent=2))
