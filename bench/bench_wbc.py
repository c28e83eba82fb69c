"""Whole-body controller step and admittance + IK step (docs/design.md §13), with computeAllTerms as reference.

The WBC step is timed inside a running closed loop (reduced dynamics + admittance, the states
change every step, as on the robot), exactly as ``sam-wbc`` calls it: sigma_min of J_bar on every
10th step, the default ``state_decimation``. The same run times Pinocchio's
``computeAllTerms`` on the reduced model as the reference for "how fast can Python call Pinocchio".

What the figures mean: at ~10 DOF the step's cost is the number of Python -> C calls (each numpy
or Pinocchio call on a 10x10 array costs 0.3-1 us; the arithmetic itself is negligible), which is
why :mod:`sam_wbc.controller` makes as few as it can (three Pinocchio passes, the coupling term in
closed form, the decoupling in the coordinates whitened by the Cholesky factor, contiguous blocks
of one product, ``ndarray.dot`` rather than ``@``; its docstrings say why each). The closed loop
around the step (plant and admittance between two steps) costs it a few us in cache misses, and
the sigma_min steps (every 10th) cost more than the others; both are part of what is timed, as on
the robot. ``sam_wbc/test/test_step_regression`` holds the law to a straightforward implementation
to 1e-9. The figures are in docs/performance.md.
"""

from __future__ import annotations

import gc
import os
import time

import numpy as np
import pinocchio as pin

from sam_admittance import Admittance, AdmittanceConfig
from sam_description import load_config
from sam_wbc.controller import WholeBodyController
from sam_wbc.reduced_dynamics import ArmOnAdmittancePlatform


def _percentiles(samples: list[float]) -> tuple[float, float]:
    a = np.asarray(samples) * 1e6
    return float(np.median(a)), float(np.percentile(a, 99))


def run(args) -> dict[str, dict]:
    n = 2000 if getattr(args, 'quick', False) else 10000
    cfg = load_config()
    wbc = WholeBodyController()
    adm = Admittance(AdmittanceConfig.from_description(cfg))
    plant = ArmOnAdmittancePlatform(cfg.arm.home_position)
    out = wbc.step(plant.q, plant.dq, adm.x, adm.v)
    wbc.set_ee_target(out.ee_position + [0.05, -0.05, 0.04], out.ee_rotation @ pin.rpy.rpyToMatrix(0.1, -0.1, 0.15))
    t_wbc, t_adm, cpu_wbc = [], [], []
    clock = time.perf_counter
    cpu = time.thread_time
    gc_was = gc.isenabled()
    gc.disable()  # the node runs with the GC on; disabling it here isolates the control law itself
    try:
        for k in range(n):
            c0 = cpu()
            t0 = clock()
            out = wbc.step(plant.q, plant.dq, adm.x, adm.v, with_sigma=(k % 10 == 0))
            t1 = clock()
            cpu_wbc.append(cpu() - c0)
            ref = adm.step(out.platform_force)
            t2 = clock()
            plant.step(out.arm_torque, ref.position, ref.velocity, ref.acceleration)
            t_wbc.append(t1 - t0)
            t_adm.append(t2 - t1)
        model = wbc.model
        data = model.createData()
        g = np.concatenate((adm.x, plant.q))
        gd = np.concatenate((adm.v, plant.dq))
        t_all = []
        for _ in range(n):
            t0 = clock()
            pin.computeAllTerms(model, data, g, gd)
            t_all.append(clock() - t0)
    finally:
        if gc_was:
            gc.enable()
    wbc_med, wbc_p99 = _percentiles(t_wbc)
    cpu_med, cpu_p99 = _percentiles(cpu_wbc)
    # least-disturbed estimate on a shared machine: the best mean over 50 consecutive steps
    batches = np.asarray(t_wbc[: len(t_wbc) // 50 * 50]).reshape(-1, 50).mean(axis=1) * 1e6
    adm_batches = np.asarray(t_adm[: len(t_adm) // 50 * 50]).reshape(-1, 50).mean(axis=1) * 1e6
    adm_med, adm_p99 = _percentiles(t_adm)
    all_med, _ = _percentiles(t_all)
    load = os.getloadavg()[0]
    note = (f'{n} steps of the closed loop (reduced dynamics + admittance); sigma_min every 10th step; '
            f'computeAllTerms {all_med:.1f} us in the same run; 1-min load average {load:.2f} on '
            f'{os.cpu_count()} CPUs')
    return {
        'wbc_step_median_us': {'value': wbc_med, 'unit': 'us', 'goal': 50.0, 'better': 'lower',
                               'reference': all_med, 'note': note},
        'wbc_step_p99_us': {'value': wbc_p99, 'unit': 'us', 'goal': 150.0, 'better': 'lower',
                            'reference': all_med, 'note': note},
        'wbc_step_cpu_median_us': {'value': cpu_med, 'unit': 'us', 'goal': 50.0, 'better': 'lower',
                                   'note': 'thread CPU time of the same steps: excludes the time the '
                                           'shared machine preempted the process (wall-clock keys above)'},
        'wbc_step_cpu_p99_us': {'value': cpu_p99, 'unit': 'us', 'goal': 150.0, 'better': 'lower',
                                'note': 'thread CPU time, see wbc_step_cpu_median_us'},
        'wbc_step_best_batch_us': {'value': float(batches.min()), 'unit': 'us', 'goal': 50.0, 'better': 'lower',
                                   'note': 'best mean over 50 consecutive closed-loop steps (least disturbed by '
                                           'the other processes of a shared machine)'},
        'admittance_ik_step_best_batch_us': {'value': float(adm_batches.min()), 'unit': 'us', 'goal': 10.0,
                                             'better': 'lower', 'note': 'best mean over 50 consecutive steps'},
        'pinocchio_all_terms_us': {'value': all_med, 'unit': 'us', 'goal': None, 'better': 'lower',
                                   'note': 'median of pinocchio.computeAllTerms on the reduced model (nv = 10)'},
        'admittance_ik_step_us': {'value': adm_med, 'unit': 'us', 'goal': 10.0, 'better': 'lower',
                                  'note': f'median of Admittance.step incl. Rigging.ik + ik_jacobian; '
                                          f'p99 {adm_p99:.1f} us'},
    }
