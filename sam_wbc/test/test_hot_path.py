"""The shortcuts the control step takes for speed, each against the long way round."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from sam_description import load_config
from sam_wbc.controller import WholeBodyController, _minverse_fills_both_triangles
from sam_wbc.hierarchy import smallest_singular_value


def test_sigma_min_from_the_gram_matrix_equals_the_svd():
    rng = np.random.default_rng(41)
    for scale in (1.0, 1e-2, 1e-4):
        for _ in range(20):
            A = rng.normal(size=(10, 10))
            U, s, Vt = np.linalg.svd(A)
            s[-1] = scale * s[-2]  # from well conditioned to nearly singular
            A = (U * s) @ Vt
            want = np.linalg.svd(A, compute_uv=False)[-1]
            assert abs(smallest_singular_value(A) - want) <= 1e-12 * s[0] ** 2 / want + 1e-15
    assert smallest_singular_value(np.zeros((10, 10))) == 0.0
    assert np.isnan(smallest_singular_value(np.full((10, 10), np.nan)))


def test_minverse_probe_matches_what_pinocchio_returns():
    wbc = WholeBodyController()
    q = np.random.default_rng(42).uniform(-1.0, 1.0, 7)
    Mi = pin.computeMinverse(wbc.arm, wbc.arm.createData(), q)
    assert _minverse_fills_both_triangles(wbc.arm, wbc.arm.createData()) == bool(np.array_equal(Mi, Mi.T))


def _states(n: int):
    cfg = load_config()
    rng = np.random.default_rng(43)
    for _ in range(n):
        yield (rng.uniform(-0.9, 0.9, 7) * cfg.arm.position_limit, rng.uniform(-0.5, 0.5, 7),
               cfg.platform.nominal_position + rng.uniform(-0.1, 0.1, 3), rng.uniform(-0.1, 0.1, 3))


def test_step_is_the_same_with_the_upper_triangle_path_of_older_pinocchio():
    """With the symmetrisation forced on (as for a Pinocchio that fills one triangle) nothing changes."""
    fast, sym = WholeBodyController(), WholeBodyController()
    sym._minv_is_full = False
    for q, dq, x_p, dx_p in _states(10):
        a, b = fast.step(q, dq, x_p, dx_p), sym.step(q, dq, x_p, dx_p)
        assert np.array_equal(a.arm_torque, b.arm_torque) and np.array_equal(a.platform_force, b.platform_force)


def test_integer_and_list_inputs_give_the_float_step():
    """The state is concatenated without a dtype and converted only when it is not float64."""
    cfg = load_config()
    a, b = WholeBodyController(), WholeBodyController()
    q = np.zeros(7, dtype=int)
    x_p = cfg.platform.nominal_position
    out_int = a.step(q, [0, 0, 0, 0, 0, 0, 0], np.round(x_p).astype(int), [0, 0, 0])
    out_float = b.step(q.astype(float), np.zeros(7), np.round(x_p), np.zeros(3))
    assert out_int.state.gamma.dtype == np.float64
    assert np.array_equal(out_int.arm_torque, out_float.arm_torque)
