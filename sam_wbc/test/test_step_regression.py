"""The control step against a straightforward implementation of the same law.

``reference_step`` below is the control law written plainly, without the hot path's shortcuts:
separate Pinocchio passes for the EE and the COM quantities, the explicit stacking of the tasks,
``reference_decouple`` (one Cholesky, one triangular inverse, every matrix of docs/design.md §7 formed
explicitly: J_bar, Lambda, mu, tau_mu) and the coupling compensation. It is the guard that the
hot path changes the arithmetic, not the law: on seeded random states the
controller's torques, platform force and task forces must agree with it to 1e-9.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from sam_description import load_config
from sam_wbc.config import WbcConfig
from sam_wbc.controller import WholeBodyController
from sam_wbc.hierarchy import decouple, task_layout

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
TOL = 1e-9
#: States whose J_bar has a singular value below this are not compared at 1e-9: there the round-off
#: of either implementation is amplified by the condition number (at sigma_min = 5.6e-4 with the
#: platform locked they differ by 1e-9 of the torque). The singular neighbourhood has its own test below.
MIN_SIGMA = 2e-3


def reference_decouple(J, J_dot, M_inv, C, qd, layout, *, pivot_threshold=1e-5, regularization=1e-4):
    """J_bar, Lambda, mu, v, tau_mu, min_pivot, damping, formed explicitly."""
    W = J @ M_inv @ J.T
    damping = 0.0
    try:
        R = np.linalg.cholesky(W)
        min_pivot = float(R.diagonal().min()) ** 2
    except np.linalg.LinAlgError:
        R, min_pivot = None, 0.0
    if min_pivot < pivot_threshold:
        damping = regularization * (1.0 - min_pivot / pivot_threshold) ** 2
        R = np.linalg.cholesky(W + damping * np.eye(layout.n))
    T = np.linalg.inv(R)
    L_inv = (R * layout.block_diag) @ T
    J_bar = L_inv @ J
    K = L_inv @ J_dot
    Td = T * layout.block_diag
    Lam = Td.T @ Td
    Y = J_bar @ M_inv
    E = Y @ C @ Y.T
    S = K @ Y.T - E
    lower_X = (S + S.T) * layout.strict_lower
    mu = Lam @ (lower_X - S) @ Lam
    v = J_bar @ qd
    tau_mu = J_bar.T @ ((mu * layout.off_diag) @ v)
    return J_bar, Lam, mu, v, tau_mu, min_pivot, damping


def reference_step(wbc: WholeBodyController, q, dq, x_p, dx_p, ddx_p=None) -> dict[str, np.ndarray | float]:
    """The control law at the controller's current targets (not mutated), computed the long way."""
    cfg = wbc.config
    model = wbc.model
    g, gd = np.concatenate((x_p, q)), np.concatenate((dx_p, dq))
    # kinematics: two Pinocchio passes (EE frame Jacobians; centroidal map for the COM)
    d, dc = model.createData(), model.createData()
    pin.computeJointJacobiansTimeVariation(model, d, g, gd)
    pin.updateFramePlacement(model, d, wbc.kin.ee_frame)
    J_ee = pin.getFrameJacobian(model, d, wbc.kin.ee_frame, _LWA)
    J_ee_dot = pin.getFrameJacobianTimeVariation(model, d, wbc.kin.ee_frame, _LWA)
    pin.computeCentroidalMapTimeVariation(model, dc, g, gd)
    mass = sum(inertia.mass for inertia in model.inertias)
    com, J_com, J_com_dot = dc.com[0].copy(), dc.Ag[:3] / mass, dc.dAg[:3] / mass
    ee_p, ee_R = d.oMf[wbc.kin.ee_frame].translation.copy(), d.oMf[wbc.kin.ee_frame].rotation.copy()
    # fixed-base arm: M_aa^-1 and C_0
    ad = wbc.arm.createData()
    M_aa = pin.crba(wbc.arm, ad, np.asarray(q, dtype=float))
    M_aa = np.triu(M_aa) + np.triu(M_aa, 1).T
    C_0 = pin.computeCoriolisMatrix(wbc.arm, ad, np.asarray(q, dtype=float), np.asarray(dq, dtype=float))
    # task errors
    c = pin.Quaternion(ee_R @ wbc.ee_task.target_rotation.T).coeffs()
    if c[3] < 0.0:
        c = -c
    p1 = np.concatenate((ee_p - wbc.ee_task.target_position, 2.0 * c[:3]))
    p2 = com - wbc.com_task.target
    el = wbc.elbow_task
    p3 = np.zeros(1) if math.isnan(el.target) else np.array([g[el.index] - el.target])
    e_el = np.zeros((1, 10))
    e_el[0, el.index] = 1.0
    acc = np.zeros(10)
    if cfg.com_task_enabled:
        J = np.vstack((J_ee, J_com, e_el))
        Jd = np.vstack((J_ee_dot, J_com_dot, np.zeros((1, 10))))
        M_inv = np.zeros((10, 10))
        M_inv[:3, :3] = np.diag(1.0 / cfg.admittance_mass)
        M_inv[3:, 3:] = np.linalg.inv(M_aa)
        Ct = np.zeros((10, 10))
        Ct[3:, 3:] = C_0
        J_bar, _, _, v, tau_mu, min_pivot, damping = reference_decouple(
            J, Jd, M_inv, Ct, gd, task_layout((6, 3, 1)),
            pivot_threshold=cfg.pivot_threshold, regularization=cfg.regularization)
        K = np.concatenate((wbc.ee_task.stiffness, wbc.com_task.stiffness, el.stiffness))
        D = np.concatenate((wbc.ee_task.damping, wbc.com_task.damping, el.damping))
        F = -K * np.concatenate((p1, p2, p3)) - D * v
        tau = tau_mu + J_bar.T @ F
        tau_p = tau[:3]
        acc[:3] = np.linalg.solve(np.diag(cfg.admittance_mass), tau_p - cfg.admittance_damping * gd[:3])
        tau_a = tau[3:]
        forces = (F[:6], F[6:9], F[9])
    else:
        J = np.vstack((J_ee[:, 3:], e_el[:, 3:]))
        Jd = np.vstack((J_ee_dot[:, 3:], np.zeros((1, 7))))
        J_bar, _, _, v, tau_mu, min_pivot, damping = reference_decouple(
            J, Jd, np.linalg.inv(M_aa), C_0, gd[3:], task_layout((6, 1)),
            pivot_threshold=cfg.pivot_threshold, regularization=cfg.regularization)
        K = np.concatenate((wbc.ee_task.stiffness, el.stiffness))
        D = np.concatenate((wbc.ee_task.damping, el.damping))
        F = -K * np.concatenate((p1, p3)) - D * v
        tau_a = tau_mu + J_bar.T @ F
        tau_p = np.zeros(3)
        acc[:3] = 0.0 if ddx_p is None else ddx_p
        forces = (F[:6], np.zeros(3), F[6])
    rnea = pin.rnea(model, model.createData(), g, gd, acc)
    tau_m = tau_a + rnea[3:] - C_0 @ gd[3:]
    saturated = bool(np.any(np.abs(tau_m) > cfg.torque_limit))
    tau_m = np.clip(tau_m, -cfg.torque_limit, cfg.torque_limit)
    ee_err = p1.copy()
    ee_err[3:] = pin.log3(ee_R @ wbc.ee_task.target_rotation.T)
    return {'arm_torque': tau_m, 'platform_force': tau_p, 'platform_acceleration': acc[:3],
            'ee_force': forces[0], 'com_force': forces[1], 'elbow_force': float(forces[2]),
            'ee_position': ee_p, 'ee_rotation': ee_R, 'ee_error': ee_err, 'com': com, 'com_error': p2,
            'min_pivot': min_pivot, 'damping': damping, 'saturated': saturated,
            'J_bar': J_bar, 'v': v, 'tau_mu': tau_mu,
            'J_ee': J_ee, 'J_ee_dot': J_ee_dot, 'J_com': J_com, 'J_com_dot': J_com_dot}


def _random_state(rng: np.random.Generator, cfg):
    q = rng.uniform(-0.9, 0.9, 7) * cfg.arm.position_limit
    dq = rng.uniform(-0.8, 0.8, 7)
    x_p = cfg.platform.nominal_position + rng.uniform(-0.1, 0.1, 3)
    dx_p = rng.uniform(-0.1, 0.1, 3)
    return q, dq, x_p, dx_p


def _assert_same(out, ref: dict, what: str) -> None:
    for key in ('arm_torque', 'platform_force', 'platform_acceleration', 'ee_force', 'com_force', 'elbow_force',
                'ee_position', 'ee_rotation', 'ee_error', 'com', 'com_error', 'min_pivot', 'damping'):
        got, want = np.asarray(getattr(out, key), dtype=float), np.asarray(ref[key], dtype=float)
        scale = max(1.0, float(np.abs(want).max()))
        assert got.shape == want.shape, (what, key)
        assert np.abs(got - want).max() <= TOL * scale, (what, key, got, want)
    assert out.saturated == ref['saturated'], what
    dec, st = out.decoupling, out.state
    for key, got in (('J_bar', dec.J_bar), ('v', dec.v), ('tau_mu', dec.tau_mu), ('J_ee', st.J_ee),
                     ('J_ee_dot', st.J_ee_dot), ('J_com', st.J_com), ('J_com_dot', st.J_com_dot)):
        want = ref[key]
        assert np.abs(got - want).max() <= TOL * max(1.0, float(np.abs(want).max())), (what, key)


@pytest.mark.parametrize('com_task_enabled', [True, False])
def test_step_equals_the_straightforward_law_on_seeded_random_states(com_task_enabled):
    cfg = load_config()
    rng = np.random.default_rng(31 if com_task_enabled else 32)
    wcfg = WbcConfig.from_description(cfg, com_task_enabled=com_task_enabled)
    saturated = skipped = 0
    for k in range(60):
        q, dq, x_p, dx_p = _random_state(rng, cfg)
        ddx_p = rng.uniform(-0.5, 0.5, 3)
        wbc = WholeBodyController(wcfg)
        wbc.step(q, dq, x_p, dx_p, ddx_p)  # latches the targets at this state
        # targets a little away from the state: nonzero errors in every task
        wbc.set_ee_target(wbc.ee_task.target_position + rng.normal(size=3) * 0.02,
                          wbc.ee_task.target_rotation @ pin.rpy.rpyToMatrix(*(rng.normal(size=3) * 0.1)))
        wbc.com_task.goal[:] = wbc.com_task.target + rng.normal(size=3) * 0.01
        wbc.elbow_task.target += float(rng.normal()) * 0.1
        # the next states move on (as in the loop): the step must not depend on stale buffers
        for j in range(3):
            q2, dq2 = q + 0.01 * j * dq, dq + rng.normal(size=7) * 0.05
            x2, dx2 = x_p + 0.01 * j * dx_p, dx_p + rng.normal(size=3) * 0.01
            out = wbc.step(q2, dq2, x2, dx2, ddx_p, with_sigma=(j == 1))
            ref = reference_step(wbc, q2, dq2, x2, dx2, ddx_p)
            if np.linalg.svd(ref['J_bar'], compute_uv=False)[-1] < MIN_SIGMA:
                skipped += 1  # round-off of either implementation amplified by the condition number
                continue
            _assert_same(out, ref, f'state {k}.{j}')
            assert np.array_equal(out.com_target, wbc.com_task.target) and out.holding is False
            assert (out.sigma_min > 0.0) if j == 1 else math.isnan(out.sigma_min)
            assert out.state.gamma.tolist() == [*x2, *q2] and out.state.gamma_dot.tolist() == [*dx2, *dq2]
            saturated += out.saturated
    assert skipped <= 6
    assert saturated < 60  # the comparison is mostly on unclipped torques


def test_step_equals_the_straightforward_law_at_the_regularised_singular_pose():
    """q = 0 (arm straight down): the damping engages; still the same law."""
    cfg = load_config()
    wbc = WholeBodyController()
    x_p, dx_p = cfg.platform.nominal_position, np.array([0.01, -0.02, 0.0])
    for q in (np.zeros(7), np.array([0.0, 1e-4, 0.0, 1e-4, 0.0, 0.0, 0.0])):
        dq = np.full(7, 0.05)
        out = wbc.step(q, dq, x_p, dx_p)
        assert out.damping > 0.0
        _assert_same(out, reference_step(wbc, q, dq, x_p, dx_p), f'singular {q}')


def test_outputs_are_not_overwritten_by_the_next_step():
    """The node keeps the previous output (state message, shoulder): later steps must not alias it."""
    cfg = load_config()
    rng = np.random.default_rng(33)
    wbc = WholeBodyController()
    q, dq, x_p, dx_p = _random_state(rng, cfg)
    first = wbc.step(q, dq, x_p, dx_p)
    keep = {k: np.array(getattr(first, k), copy=True) for k in
            ('arm_torque', 'platform_force', 'platform_acceleration', 'ee_position', 'ee_rotation', 'ee_error',
             'ee_force', 'com', 'com_target', 'com_error', 'com_force')}
    keep_state = {k: np.array(getattr(first.state, k), copy=True) for k in
                  ('gamma', 'gamma_dot', 'ee_position', 'ee_rotation', 'J_ee', 'J_ee_dot', 'com', 'J_com',
                   'J_com_dot', 'shoulder')}
    keep_dec = {k: np.array(getattr(first.decoupling, k), copy=True) for k in ('J_bar', 'Lambda', 'v', 'tau_mu')}
    for _ in range(3):
        q2, dq2, x2, dx2 = _random_state(rng, cfg)
        wbc.step(q2, dq2, x2, dx2)
    for k, v in keep.items():
        assert np.array_equal(getattr(first, k), v), k
    for k, v in keep_state.items():
        assert np.array_equal(getattr(first.state, k), v), k
    for k, v in keep_dec.items():
        assert np.array_equal(getattr(first.decoupling, k), v), k


def test_decouple_equals_the_explicit_formulas_on_random_matrices():
    """The generic decoupling (any layout, any SPD M^-1, any C) against the explicit matrices."""
    rng = np.random.default_rng(34)
    for sizes in ((6, 3, 1), (6, 1), (2, 2, 2, 1)):
        layout = task_layout(sizes)
        n = layout.n
        for _ in range(20):
            A = rng.normal(size=(n, n))
            M_inv = np.linalg.inv(A @ A.T + n * np.eye(n))
            # a well-conditioned stack (a random normal one can be near singular: see MIN_SIGMA)
            J = 2.0 * np.eye(n) + 0.5 * rng.normal(size=(n, n))
            Jd, C, qd = rng.normal(size=(n, n)), rng.normal(size=(n, n)), rng.normal(size=n)
            d = decouple(J, Jd, M_inv, C, qd, layout)
            J_bar, Lam, mu, v, tau_mu, min_pivot, damping = reference_decouple(J, Jd, M_inv, C, qd, layout)
            for got, want in ((d.J_bar, J_bar), (d.Lambda, Lam), (d.mu, mu), (d.v, v), (d.tau_mu, tau_mu)):
                assert np.abs(got - want).max() <= TOL * max(1.0, float(np.abs(want).max()))
            assert d.min_pivot == pytest.approx(min_pivot, rel=1e-9)
            assert d.damping == pytest.approx(damping, rel=1e-9, abs=1e-18)


def test_bad_state_shapes_and_nan_are_rejected_with_wbc_errors():
    from sam_wbc.errors import InputShapeError, NonFiniteInputError

    cfg = load_config()
    wbc = WholeBodyController()
    q, dq, x_p = cfg.arm.home_position, np.zeros(7), cfg.platform.nominal_position
    for args in ((q[:6], np.zeros(8), x_p, np.zeros(3)), (q, dq, x_p[:2], np.zeros(4)), (q, dq[:6], x_p, np.zeros(3))):
        with pytest.raises(InputShapeError):
            wbc.step(*args)
    for i in range(4):
        args = [np.array(a, dtype=float) for a in (q, dq, x_p, np.zeros(3))]
        args[i][0] = np.nan
        with pytest.raises(NonFiniteInputError):
            wbc.step(*args)
    out = wbc.step(q, dq, x_p, np.zeros(3))  # and the controller still works afterwards
    assert np.all(np.isfinite(out.arm_torque))
