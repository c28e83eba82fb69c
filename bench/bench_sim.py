"""Simulator speed: one physics step without CAN, and the full in-process closed loop (docs/design.md §13).

``sim_step_median_us``: median wall time of one ``SamPhysics.step`` (crba + rnea + an 11x11 solve
+ rigging FK of lengths that change every step), arm torques from the gravity-compensating hold,
cables following a scripted sinusoid (no winch model cost). Goal <= 50 us (>= 20x real time at
1 kHz). ``sim_step_frozen_median_us``: the same with the brakes on (FK skipped).

``sim_node_step_cpu_us``: CPU of one step of the ``sam-sim`` node's physics thread
(``SimNode._step``: physics + the three emulated EPOS4 drives + publishing ``arm/joint_states`` and
``/clock`` every step, the IMU at 200 Hz and the ground truth at 100 Hz) at 500 Hz, in-process with
no subscriber; goal <= 200 us (10 % of a 500 Hz period).

``closed_loop_rtf``: simulated seconds per wall second of :class:`sam_bringup.closed_loop.ClosedLoop`
(physics + WBC + admittance + driver + 3 emulated EPOS4 drives on a virtual bus) at 1 kHz.
"""

from __future__ import annotations

import time

import numpy as np
from sam_sim.physics import SamPhysics
from sam_sim.winches import FrozenWinches

from sam_description import Rigging, load_config


class _ScriptedWinches:
    """Cable lengths from a precomputed table (the cheapest moving back-end)."""

    def __init__(self, table: np.ndarray) -> None:
        self.table, self.k = table, 0

    def advance(self, dt: float) -> None:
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
        out['sim_node_step_cpu_us'] = _node_step(3000 if getattr(args, 'quick', False) else 10000)
    except ImportError as exc:  # rclpy missing
        print(f'[bench] sim: node step unavailable: {exc}')
    from sam_bringup.closed_loop import ClosedLoop

    seconds = 2.0 if getattr(args, 'quick', False) else 10.0
    with ClosedLoop() as loop:
        loop.run(0.2)  # warm-up (drives booted, controller settled)
        t0 = time.perf_counter()
        loop.run(seconds)
        wall = time.perf_counter() - t0
        parts = _breakdown(loop, 1000)
    share = ', '.join(f'{k} {v:.0f} us' for k, v in parts.items())
    out['closed_loop_rtf'] = {'value': seconds / wall, 'unit': 'x', 'goal': 2.0, 'better': 'higher',
                              'note': f'{seconds:g} s simulated at 1 kHz in {wall:.2f} s wall; per step: {share}'}
    return out


def _node_step(n: int) -> dict:
    """CPU per step of SimNode._step (module doc) [us], median of 5 batches."""
    import rclpy
    from rclpy.context import Context
    from rclpy.parameter import Parameter
    from sam_sim.node import SimNode

    ctx = Context()
    rclpy.init(args=[], context=ctx)
    node = SimNode(context=ctx, parameter_overrides=[Parameter('rate_hz', value=500.0),
                                                     Parameter('winches', value='epos4')])
    try:
        cpu = time.thread_time_ns
        batches = []
        for _ in range(5):
            c0 = cpu()
            for _ in range(n // 5):
                node._step()
            batches.append((cpu() - c0) * 1e-3 / (n // 5))
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    return {'value': float(np.median(batches)), 'unit': 'us', 'goal': 200.0, 'better': 'lower',
            'note': f'500 Hz, epos4 drives (virtual bus, no master), publishing; batches '
                    f'{min(batches):.0f}..{max(batches):.0f} us'}


def _breakdown(loop, n: int) -> dict[str, float]:
    """Mean time per step of each stage of ClosedLoop.step, measured on ``n`` steps [us]."""
    clock = time.perf_counter
    ph, wbc, adm, drv = loop.physics, loop.wbc, loop.admittance, loop.driver
    acc = dict.fromkeys(('wbc', 'admittance', 'driver', 'drives (CAN in)', 'physics + drives motion',
                         'CAN out'), 0.0)
    for _ in range(n):
        ref = adm.state
        t0 = clock()
        out = wbc.step(ph.q_arm, ph.v_arm, ref.position, ref.velocity, ref.acceleration)
        t1 = clock()
        st = adm.step(out.platform_force)
        t2 = clock()
        drv.command(st.lengths, st.length_rates)
        drv.cycle(loop.clock())
        t3 = clock()
        loop._pump_all()
        t4 = clock()
        ph.step(out.arm_torque)
        t5 = clock()
        loop._pump_all()
        t6 = clock()
        for k, dt in zip(acc, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4, t6 - t5), strict=True):
            acc[k] += dt
    return {k: 1e6 * v / n for k, v in acc.items()}
