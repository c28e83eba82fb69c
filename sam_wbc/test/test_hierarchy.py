"""The decoupling (J_bar, Lambda, mu, tau_mu) on seeded random configurations of the reduced model."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from sam_description.model import load_reduced_model
from sam_wbc.config import WbcConfig
from sam_wbc.controller import WholeBodyController
from sam_wbc.hierarchy import HierarchyError, decouple, task_layout

SIZES = (6, 3, 1)
LAYOUT = task_layout(SIZES)


@pytest.fixture(scope='module')
def wbc() -> WholeBodyController:
    return WholeBodyController()


def random_states(n: int, seed: int = 0, *, min_pivot: float = 1e-4):
    """Seeded random (q, dq, x_p, dx_p) inside the joint and platform limits.

    States whose task stack is within ``min_pivot`` of singular (smallest Cholesky pivot of
    J M~^-1 J^T, ~2 % of uniform samples) are skipped: there the finite-difference and explicit
    inversion references themselves lose the digits the assertions need; the singular neighbourhood
    has its own test.
    """
    sam = load_reduced_model()
    cfg = sam.config
    wbc = WholeBodyController(sam=sam)
    rng = np.random.default_rng(seed)
    produced = 0
    while produced < n:
        q = rng.uniform(-0.9, 0.9, 7) * cfg.arm.position_limit
        dq = rng.uniform(-0.5, 0.5, 7)
        x_p = rng.uniform(cfg.platform.workspace_min * 0.5, cfg.platform.workspace_max * 0.5)
        x_p[2] = rng.uniform(-1.0, -0.8)
        dx_p = rng.uniform(-0.1, 0.1, 3)
        t = wbc.closed_loop_terms(q, dq, x_p, dx_p)
        if min_pivot > 0.0 and np.linalg.cholesky(t.J @ t.M_inv @ t.J.T).diagonal().min() ** 2 < min_pivot:
            continue
        produced += 1
        yield q, dq, x_p, dx_p


def projector_reference(J: np.ndarray, M_inv: np.ndarray, sizes=SIZES) -> np.ndarray:
    """J_bar from the textbook augmented projectors N_i = I - J_a^T (J_a M^-1 J_a^T)^-1 J_a M^-1."""
    n = J.shape[1]
    rows, start = [], 0
    for m in sizes:
        Ji = J[start:start + m]
        if start == 0:
            rows.append(Ji)
        else:
            Ja = J[:start]
            N = np.eye(n) - Ja.T @ np.linalg.solve(Ja @ M_inv @ Ja.T, Ja @ M_inv)
            rows.append(Ji @ N.T)
        start += m
    return np.vstack(rows)


def off_blocks(A: np.ndarray) -> np.ndarray:
    return A * LAYOUT.off_diag


def test_J_bar_invertible_and_Lambda_block_diagonal_on_100_random_configurations(wbc):
    worst_off, worst_inv = 0.0, 0.0
    for q, dq, x_p, dx_p in random_states(100, seed=1):
        t = wbc.closed_loop_terms(q, dq, x_p, dx_p)
        # regularisation off: this checks the exact decoupling, even close to singular poses
        d = decouple(t.J, t.J_dot, t.M_inv, t.C, np.concatenate((dx_p, dq)), LAYOUT, pivot_threshold=1e-300)
        assert d.damping == 0.0
        Jb = d.J_bar
        assert np.linalg.matrix_rank(Jb) == 10
        assert np.allclose(Jb, projector_reference(t.J, t.M_inv), atol=1e-9, rtol=1e-9)
        Lam = np.linalg.inv(Jb @ t.M_inv @ Jb.T)
        worst_off = max(worst_off, np.abs(off_blocks(Lam)).max())
        assert np.allclose(Lam, d.Lambda, rtol=1e-9, atol=1e-9)
        worst_inv = max(worst_inv, np.abs(Jb @ d.J_bar_inv(t.M_inv) - np.eye(10)).max())
    assert worst_off < 1e-9
    assert worst_inv < 1e-9


def test_exact_decoupling_holds_relatively_close_to_singular_poses(wbc):
    """Without the skip: still invertible and block-diagonal relative to the size of Lambda."""
    for q, dq, x_p, dx_p in random_states(100, seed=1, min_pivot=0.0):
        t = wbc.closed_loop_terms(q, dq, x_p, dx_p)
        d = decouple(t.J, t.J_dot, t.M_inv, t.C, np.concatenate((dx_p, dq)), LAYOUT, pivot_threshold=1e-300)
        assert np.linalg.matrix_rank(d.J_bar) == 10
        Lam = np.linalg.inv(d.J_bar @ t.M_inv @ d.J_bar.T)
        assert np.abs(off_blocks(Lam)).max() < 1e-9 * np.abs(Lam).max()


def test_also_block_diagonal_with_the_rigid_reduced_model_inertia():
    """The hierarchy function is generic: the same holds with the reduced model's own M."""
    sam = load_reduced_model()
    wbc = WholeBodyController(sam=sam)
    data = sam.model.createData()
    for q, dq, x_p, dx_p in random_states(20, seed=2):
        g, gd = np.concatenate((x_p, q)), np.concatenate((dx_p, dq))
        t = wbc.closed_loop_terms(q, dq, x_p, dx_p)
        M = pin.crba(sam.model, data, g)
        M = np.triu(M) + np.triu(M, 1).T
        C = pin.computeCoriolisMatrix(sam.model, data, g, gd)
        d = decouple(t.J, t.J_dot, np.linalg.inv(M), C, gd, LAYOUT)
        Lam = np.linalg.inv(d.J_bar @ np.linalg.solve(M, d.J_bar.T))
        assert np.abs(off_blocks(Lam)).max() < 1e-9


def test_strict_hierarchy_lower_tasks_cause_no_higher_task_acceleration(wbc):
    rng = np.random.default_rng(3)
    for q, dq, x_p, dx_p in random_states(30, seed=3):
        t = wbc.closed_loop_terms(q, dq, x_p, dx_p)
        d = decouple(t.J, t.J_dot, t.M_inv, t.C, np.concatenate((dx_p, dq)), LAYOUT)
        J1, J2 = t.J[:6], t.J[6:9]
        Jb2, Jb3 = d.J_bar[6:9], d.J_bar[9:]
        assert np.abs(J1 @ t.M_inv @ Jb2.T).max() < 1e-9
        assert np.abs(J1 @ t.M_inv @ Jb3.T).max() < 1e-9
        assert np.abs(J2 @ t.M_inv @ Jb3.T).max() < 1e-9
        # and as accelerations: a task-2/3 force moves neither task 1 nor (for task 3) task 2
        F2, F3 = rng.normal(size=3) * 50.0, rng.normal(size=1) * 5.0
        acc2 = t.M_inv @ (Jb2.T @ F2)
        acc3 = t.M_inv @ (Jb3.T @ F3)
        assert np.linalg.norm(J1 @ acc2) < 1e-9 * max(1.0, np.linalg.norm(acc2))
        assert np.linalg.norm(J1 @ acc3) < 1e-9 * max(1.0, np.linalg.norm(acc3))
        assert np.linalg.norm(J2 @ acc3) < 1e-9 * max(1.0, np.linalg.norm(acc3))
        # a task-2 force does accelerate task 2 (the hierarchy is not just zero)
        assert np.linalg.norm(J2 @ acc2) > 1e-3


def _decoupling_along(wbc, q, dq, x_p, dx_p, h):
    """Decoupling at the state advanced by h along the velocity (the model is x_p-invariant)."""
    q2, x2 = q + h * dq, x_p + h * dx_p
    t = wbc.closed_loop_terms(q2, dq, x2, dx_p)
    return decouple(t.J, t.J_dot, t.M_inv, t.C, np.concatenate((dx_p, dq)), LAYOUT)


def test_mu_plus_mu_transpose_is_Lambda_dot_and_tau_mu_does_no_work(wbc):
    h = 1e-6
    for q, dq, x_p, dx_p in random_states(20, seed=4):
        d = _decoupling_along(wbc, q, dq, x_p, dx_p, 0.0)
        d_plus = _decoupling_along(wbc, q, dq, x_p, dx_p, h)
        d_minus = _decoupling_along(wbc, q, dq, x_p, dx_p, -h)
        Lam_dot = (d_plus.Lambda - d_minus.Lambda) / (2 * h)
        scale = max(1.0, np.abs(Lam_dot).max())
        assert np.abs(d.mu + d.mu.T - Lam_dot).max() < 1e-5 * scale
        mu_off = d.mu * LAYOUT.off_diag
        assert np.abs(mu_off + mu_off.T).max() < 1e-9 * max(1.0, np.abs(mu_off).max())
        gd = np.concatenate((dx_p, dq))
        power = gd @ d.tau_mu
        assert abs(power) < 1e-9 * max(1.0, np.abs(d.tau_mu).max() * np.abs(gd).max())
        assert np.abs(d.tau_mu).max() > 0.0  # the term exists at nonzero velocity


def test_J_bar_dot_matches_finite_differences(wbc):
    h = 1e-6
    for q, dq, x_p, dx_p in random_states(20, seed=5):
        d = _decoupling_along(wbc, q, dq, x_p, dx_p, 0.0)
        fd = (_decoupling_along(wbc, q, dq, x_p, dx_p, h).J_bar
              - _decoupling_along(wbc, q, dq, x_p, dx_p, -h).J_bar) / (2 * h)
        assert np.abs(d.J_bar_dot() - fd).max() < 1e-5 * max(1.0, np.abs(fd).max())


def test_locked_platform_stack_is_square_7x7():
    wbc = WholeBodyController(WbcConfig.from_description(com_task_enabled=False))
    layout = task_layout((6, 1))
    for q, dq, x_p, dx_p in random_states(20, seed=6):
        t = wbc.closed_loop_terms(q, dq, x_p, dx_p)
        assert t.J.shape == (7, 7)
        d = decouple(t.J, t.J_dot, t.M_inv, t.C, dq, layout)
        Lam = np.linalg.inv(d.J_bar @ t.M_inv @ d.J_bar.T)
        assert np.abs(Lam * layout.off_diag).max() < 1e-9


def test_singular_stack_is_regularised_not_blown_up():
    """[J_1; J_com] losing rank: the damping engages and everything stays finite and bounded."""
    rng = np.random.default_rng(7)
    A = rng.normal(size=(10, 10))
    M_inv = np.linalg.inv(A @ A.T + 10 * np.eye(10))
    J = rng.normal(size=(10, 10))
    J[6] = J[0] + 1e-12 * rng.normal(size=10)  # a COM row dependent on an EE row
    d = decouple(J, rng.normal(size=(10, 10)), M_inv, rng.normal(size=(10, 10)), rng.normal(size=10),
                 LAYOUT, pivot_threshold=1e-3, regularization=1e-2)
    assert d.damping > 0.0
    assert d.min_pivot < 1e-3
    for a in (d.J_bar, d.Lambda, d.mu, d.tau_mu):
        assert np.all(np.isfinite(a))
    assert np.abs(d.Lambda).max() < 1e4


def test_non_square_stack_is_rejected():
    with pytest.raises(HierarchyError, match='square'):
        decouple(np.zeros((9, 10)), np.zeros((9, 10)), np.eye(10), np.zeros((10, 10)), np.zeros(10), LAYOUT)


def test_stretched_arm_singular_pose_is_regularised_and_reported():
    """q = 0 hangs the arm straight down: [J_1; J_com] loses rank. Finite, bounded, flagged."""
    cfg = load_reduced_model().config
    wbc = WholeBodyController()
    for q in (np.zeros(7), np.array([0.0, 1e-4, 0.0, 1e-4, 0.0, 0.0, 0.0])):
        out = wbc.step(q, np.full(7, 0.05), cfg.platform.nominal_position, np.zeros(3), with_sigma=True)
        assert out.damping > 0.0 and out.min_pivot < wbc.config.pivot_threshold
        assert out.sigma_min < 1e-6
        assert np.all(np.isfinite(out.arm_torque)) and np.abs(out.arm_torque).max() < 50.0
        assert np.all(np.isfinite(out.platform_force)) and np.abs(out.platform_force).max() < 50.0


def test_task_space_closed_loop_is_decoupled(wbc):
    """With tau = tau_mu + J_bar^T F on M~ gdd + C~ gd = tau: Lambda dv + mu_diag v = F, per task."""
    rng = np.random.default_rng(8)
    for q, dq, x_p, dx_p in random_states(20, seed=8):
        gd = np.concatenate((dx_p, dq))
        t = wbc.closed_loop_terms(q, dq, x_p, dx_p)
        d = decouple(t.J, t.J_dot, t.M_inv, t.C, gd, LAYOUT)
        F = rng.normal(size=10)
        gdd = t.M_inv @ (d.tau_mu + d.J_bar.T @ F - t.C @ gd)
        v_dot = d.J_bar @ gdd + d.J_bar_dot() @ gd
        lhs = d.Lambda @ v_dot + (d.mu * LAYOUT.block_diag) @ d.v
        assert np.allclose(lhs, F, atol=1e-8 * max(1.0, np.abs(F).max()))
        # and without tau_mu the tasks are coupled through mu's off-diagonal blocks
        gdd0 = t.M_inv @ (d.J_bar.T @ F - t.C @ gd)
        lhs0 = d.Lambda @ (d.J_bar @ gdd0 + d.J_bar_dot() @ gd) + (d.mu * LAYOUT.block_diag) @ d.v
        assert not np.allclose(lhs0, F, atol=1e-6)


def test_extended_velocity_is_J_bar_J_inverse_and_subtracts_the_higher_tasks_motion(wbc):
    """v_d = J_bar J^-1 xd: the extended velocities of the motion that moves every task at xd."""
    rng = np.random.default_rng(7)
    for q, dq, x_p, dx_p in random_states(30, seed=7):
        t = wbc.closed_loop_terms(q, dq, x_p, dx_p)
        d = decouple(t.J, t.J_dot, t.M_inv, t.C, np.concatenate((dx_p, dq)), LAYOUT, pivot_threshold=1e-300)
        xd = rng.normal(size=10)
        v_d = d.extended_velocity(xd)
        gd_d = np.linalg.solve(t.J, xd)  # the generalized velocity moving the tasks at xd
        assert np.allclose(v_d, d.J_bar @ gd_d, rtol=1e-8, atol=1e-9)
        # task 1 has no higher task; the COM task's is xd_2 - J_2 M^-1 J_1^T Lambda_1 xd_1
        J1, J2 = t.J[:6], t.J[6:9]
        Lam1 = np.linalg.inv(J1 @ t.M_inv @ J1.T)
        assert np.allclose(v_d[:6], xd[:6], atol=1e-12)
        assert np.allclose(v_d[6:9], xd[6:9] - J2 @ t.M_inv @ J1.T @ Lam1 @ xd[:6], rtol=1e-8, atol=1e-9)
