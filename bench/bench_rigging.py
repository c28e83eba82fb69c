"""Rigging IK/FK throughput over 10^6 samples (vectorised numpy)."""

from __future__ import annotations

import time

import numpy as np

from sam_description import Rigging, load_config


def _best_of(fn, repeats: int) -> float:
    best = float('inf')
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def run(args) -> dict[str, dict]:
    cfg = load_config()
    rig = Rigging.from_config(cfg)
    n = 100_000 if getattr(args, 'quick', False) else 1_000_000
    rng = np.random.default_rng(0)
    x = cfg.platform.nominal_position + rng.uniform(-0.15, 0.15, size=(n, 3))
    lengths = rig.ik(x).lengths
    t_fk = _best_of(lambda: rig.fk(lengths), 5)
    t_ik = _best_of(lambda: rig.ik(x), 5)
    t_inc = _best_of(lambda: rig.lengths_to_increments(lengths), 5)
    err = float(np.max(np.abs(rig.fk(lengths) - x)))
    return {
        'rigging_fk_samples_per_s': {'value': n / t_fk, 'unit': 'samples/s', 'goal': 1e6, 'better': 'higher',
                                     'note': f'best of 5 over {n} samples; max |IK(FK)-x| = {err:.2e} m'},
        'rigging_ik_samples_per_s': {'value': n / t_ik, 'unit': 'samples/s', 'goal': 1e6, 'better': 'higher'},
        'rigging_increments_samples_per_s': {'value': n / t_inc, 'unit': 'samples/s', 'goal': 1e6,
                                             'better': 'higher'},
    }
