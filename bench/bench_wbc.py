"""Whole-body controller step and admittance + IK step (docs/design.md §13), with computeAllTerms as reference.

The WBC step is timed inside a running closed loop (reduced dynamics + admittance, the states
change every step, as on the robot), exactly as ``sam-wbc`` calls it: sigma_min of J_bar on every
10th step, the default ``state_decimation``. The same run times Pinocchio's
``computeAllTerms`` on the reduced model as the reference for "how fast can Python call Pinocchio".

Notes (issue #3). At ~10 DOF the step's cost is the number of Python -> C calls (each numpy or
Pinocchio call on a 10x10 array costs 0.3-1 us, the arithmetic itself is negligible), so the step
was rewritten to make fewer of them, with the law unchanged (``sam_wbc/test/test_step_regression``
compares it with the former straightforward implementation to 1e-9): three Pinocchio passes (the
centroidal-map time variation of the reduced model, which also yields the frame Jacobians and their
derivatives; M_aa^-1 and C_0 of the fixed-base arm) instead of five; the coupling compensation in
closed form, ``m J_com,a^T (xdd_p - g)``, instead of an RNEA pass; the decoupling in the coordinates
whitened by the Cholesky factor (Eigen's LLT through eigenpy, one broadcast product for
``R^-1 [J, dJ, J M^-1]``, no explicit mu, Lambda or J_bar in the step); task errors and the small
vectors on Python floats. The admittance step runs on floats (3 axes, a 3x3 IK Jacobian from
``Rigging.ik_jacobian_single``); only a cable-range correction takes the array path.

Measured before/after in alternating runs on the shared 2-CPU machine (1-min load average 6.4-6.9
from other work; full runs, 10000 steps; the former code's median was 91.8 us on the idle machine
too): WBC step median 90.7-101 -> 51.1-52.6 us, p99 230-263 -> 130-144 us (goals 50 / 150; one
run disturbed by the other work: 75.8 / 949 us); admittance + IK 21.9-22.8 -> 7.7-8.0 us (goal
10). The same step timed alone (one state repeated) takes ~43 us: the loop (plant and admittance
between the steps) costs it ~20 % in cache misses, and the SVD steps (every 10th) ~+20 us each.

Second pass (issue #3, margin on the 50 us goal), law unchanged (same regression test, 1e-9; the
torques of the two versions agree to ~1e-13 in the loop). What the per-call costs at 10x10 showed:
``np.dot`` goes through a Python dispatch function (``ndarray.dot`` 0.37 us against 0.52 us) and
``@``/``np.matmul`` is a gufunc (0.7 us, 1.0 us for a stacked (3, n, n) product); an element-wise
operation on a strided view or on operands of mixed memory order takes NumPy's slow iterator
(0.7 us against 0.26 us), and so does a matrix-vector product with a strided matrix (0.5 against
0.3 us); scaling an array by a Python float costs 0.4 us more than by a 0-d array (NumPy 2's
weak-scalar promotion). Hence: ``ndarray.dot`` everywhere; the whitened blocks kept transposed,
``[J^T; dJ^T; M^-1 J^T] R^-T``, so that every block the law then multiplies, subtracts and masks
is a contiguous row block of one product (and ``M^-1 J^T`` is written straight into it); 1/m as a
0-d array; no symmetrisation of M_aa^-1 (the Pinocchio 4.1 pinned here returns the full matrix;
probed once at construction, the copy stays for an older one); the state concatenated without
``dtype=`` (converted only when not float64); sigma_min from Eigen's self-adjoint eigensolver on
``J_bar J_bar^T`` (~5 us, against ~8 us for LAPACK's SVD gufunc); the coupling term as
``J_a^T e`` over the contiguous ``J^T`` storage (``e`` = m (xdd_p - g) in the COM rows) instead of a
product with the strided ``J_com,a`` view. Three alternating pairs of full runs, former / this
code, 1-min load average 0.44-0.48: median 50.3-51.1 -> 42.4-42.6 us, p99 112-132 -> 99-105 us,
thread-CPU median 51.0-51.7 -> 43.0-43.2 us, best 50-step batch 51.4-52.2 -> 43.1-43.4 us
(admittance + IK unchanged, 7.5-8.5 us); over all the quieter runs (load 0.4-1.5) the former code
read 50.3-54.1 us and this one 42.3-45.4 us (the other work on the machine moves both by a few us
from run to run). Where the ~43 us go (closed loop; the step alone on the same
recorded states takes ~38 us, the plant and admittance between the steps cost it ~7 us in cache
misses): kinematics ~8 (computeCentroidalMapTimeVariation 2.2 of it when warm), the
fixed-base arm's M_aa^-1 and C_0 ~7 (1.4 + 2.3 warm) with the stack writes, the decoupling ~14
(Eigen's LLT, its check, L and the two triangular solves ~3.5; twelve small products and
element-wise operations; the result object), the rest ~14 (task errors, forces, J_bar^T F,
xdd_p, the coupling term, the torque-limit check, the output objects, and ~1.1 us to free the
previous step's output). At nv = 10 that is ~85 Python -> C calls and ~1250 bytecodes a step:
what is left is the count itself, not any one of them.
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
