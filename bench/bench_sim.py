"""Simulator speed: one physics step without CAN, and the full in-process closed loop (DESIGN §13).

``sim_step_median_us``: median wall time of one ``SamPhysics.step`` (crba + rnea + an 11x11 solve
+ rigging FK of lengths that change every step), arm torques from the gravity-compensating hold,
cables following a scripted sinusoid (no winch model cost). Goal <= 50 us (>= 20x real time at
1 kHz). ``sim_step_frozen_median_us``: the same with the brakes on (FK skipped).

``closed_loop_rtf``: simulated seconds per wall second of :class:`sam_sim.closed_loop.ClosedLoop`
(physics + WBC + admittance + driver + 3 emulated EPOS4 drives on a virtual bus) at 1 kHz.
"""

from __future__ import annotations

import time

import numpy as np

from sam_description import Rigging, load_config
from sam_sim.physics import SamPhysics
from sam_sim.winches import FrozenWinches


class _ScriptedWinches:
    """Cable lengths from a precomputed table (the cheapest moving back-end)."""

    def __init__(self, table: np.ndarray) -> None:
        self.table, self.k = table, 0

    def advance(self, dt: float) -> None:  # noqa: ARG002 - the table is sampled at the physics dt
        self.k = min(self.k + 1, len(self.table) - 1)

    def cable_lengths(self) -> np.ndarray:
        return self.table[self.k]


def _step_times(sim: SamPhysics, n: int) -> np.ndarray:
    times = np.empty(n)
    clock = time.perf_counter_ns
    q_hold = sim.q_arm.copy()
    for k in range(n):
        tau = sim.hold_torque(q_hold, 100.0, 10.0)
        t0 = clock()
        sim.step(tau)
        times[k] = clock() - t0
    return times * 1e-3


def run(args) -> dict[str, dict]:
    cfg = load_config()
    rig = Rigging.from_config(cfg)
    n = 3000 if getattr(args, 'quick', False) else 20000
    t = np.arange(n + 2) * 1e-3
    x = cfg.platform.nominal_position + 0.05 * np.stack([np.sin(t), np.cos(0.7 * t) - 1.0, 0.3 * np.sin(0.5 * t)], 1)
    moving = SamPhysics(_ScriptedWinches(rig.ik(x).lengths))
    frozen = SamPhysics(FrozenWinches(rig.ik(cfg.platform.nominal_position).lengths))
    _step_times(moving, 500)  # warm-up
    tm = _step_times(moving, n)
    tf = _step_times(frozen, n)
    out = {
        'sim_step_median_us': {'value': float(np.median(tm)), 'unit': 'us', 'goal': 50.0, 'better': 'lower',
                               'note': f'moving cables (FK every step), p99 {np.percentile(tm, 99):.1f} us, '
                                       f'{n} steps'},
        'sim_step_frozen_median_us': {'value': float(np.median(tf)), 'unit': 'us', 'goal': 50.0, 'better': 'lower',
                                      'note': 'brakes on (no FK)'},
    }
    try:
        from sam_sim.closed_loop import ClosedLoop
    except ImportError as exc:  # the closed loop needs the other packages' cores
        print(f'[bench] sim: closed loop unavailable: {exc}')
        return out
    seconds = 2.0 if getattr(args, 'quick', False) else 10.0
    with ClosedLoop() as loop:
        loop.run(0.2)  # warm-up (drives booted, controller settled)
        t0 = time.perf_counter()
        loop.run(seconds)
        wall = time.perf_counter() - t0
    out['closed_loop_rtf'] = {'value': seconds / wall, 'unit': 'x', 'goal': 2.0, 'better': 'higher',
                              'note': f'{seconds:g} s simulated at 1 kHz in {wall:.2f} s wall'}
    return out
