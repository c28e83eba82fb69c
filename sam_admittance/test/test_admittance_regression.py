"""The scalar admittance step against a straightforward array implementation of the same step.

``reference_step`` is ``Admittance.step`` written with numpy arrays throughout: on
seeded random force sequences that drive the platform into every limit (speed, box, cable range)
the scalar step must publish the same reference to 1e-9 and report the same limits.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from sam_admittance import Admittance, AdmittanceConfig
from sam_description import Rigging, load_config

TOL = 1e-9


def reference_step(adm: Admittance, x: np.ndarray, v_prev: np.ndarray, tau: np.ndarray):
    """(x, v, acc, lengths, rates, reasons) of one step from (x, v_prev), the array way."""
    c = adm.config
    a = c.damping / c.mass
    e = np.exp(-a * c.dt)
    pos_v = (1.0 - e) / a
    v_inf = tau / c.damping
    dv = v_prev - v_inf
    x = x + v_inf * c.dt + dv * pos_v
    v = v_inf + dv * e
    reasons: list[str] = []
    speed = math.sqrt(float(v @ v))
    if speed > c.max_speed:
        v = v * (c.max_speed / speed)
        reasons.append('speed')
    lo, hi = c.workspace_min, c.workspace_max
    if (x < lo).any() or (x > hi).any():
        x = np.clip(x, lo, hi)
        v = np.where(((x <= lo) & (v < 0.0)) | ((x >= hi) & (v > 0.0)), 0.0, v)
        reasons.append('workspace')
    ik = adm.rigging.ik(x)
    if not ik.ok.all():
        x, v, ik = adm._correct_cables(x, v, ik)  # (its fallback holds adm.x, still the previous position)
        reasons.append('cable')
    J = adm.rigging.ik_jacobian(x)
    acc = (v - v_prev) / c.dt
    return x, v, acc, ik.lengths, J @ v, tuple(reasons)


@pytest.mark.parametrize('seed', [0, 1])
def test_scalar_step_equals_the_array_step_through_every_limit(seed):
    cfg = load_config()
    adm = Admittance(AdmittanceConfig.from_description(cfg, max_speed=0.3), Rigging.from_config(cfg))
    rng = np.random.default_rng(seed)
    seen: set[str] = set()
    # pushes towards the cable range (up), the box (sideways, down) and random ones, 1.5 s each
    pushes = [np.array(f) for f in ([0.0, 0.0, 3.0], [3.0, 0.0, 0.0], [0.0, -3.0, -3.0], [0.0, 0.0, -3.0])]
    pushes += [rng.normal(size=3) * rng.choice([0.05, 1.0, 5.0]) for _ in range(4)]
    for k in range(12000):
        tau = pushes[k // 1500]
        x_prev, v_prev = adm.x.copy(), adm.v.copy()
        want = reference_step(adm, x_prev, v_prev, tau)
        s = adm.step(tau)
        for got, ref in zip((s.position, s.velocity, s.acceleration, s.lengths, s.length_rates), want[:5],
                            strict=True):
            assert got.shape == (3,) and got.dtype == np.float64
            assert np.abs(got - ref).max() <= TOL * max(1.0, float(np.abs(ref).max())), (k, got, ref)
        assert s.reasons == want[5] and s.clamped == bool(want[5]), k
        assert np.array_equal(adm.x, s.position) and np.array_equal(adm.v, s.velocity)
        seen.update(s.reasons)
    assert seen == {'speed', 'workspace', 'cable'}  # every limit was exercised


def test_forces_as_lists_and_integer_arrays_are_accepted():
    cfg = load_config()
    a, b, c = (Admittance(AdmittanceConfig.from_description(cfg)) for _ in range(3))
    sa, sb, sc = a.step([1, 0, 0]), b.step(np.array([1, 0, 0])), c.step(np.array([1.0, 0.0, 0.0]))
    assert np.array_equal(sa.position, sc.position) and np.array_equal(sb.velocity, sc.velocity)
