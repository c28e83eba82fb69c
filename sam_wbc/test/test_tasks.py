"""Task errors, Jacobians and Jacobian derivatives against finite differences (seeded, like pink)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from sam_description.model import load_reduced_model
from sam_wbc.kinematics import Kinematics
from sam_wbc.tasks import ComTask, EePoseTask, JointDampingTask, quaternion_error

H = 1e-6


@pytest.fixture(scope='module')
def kin() -> Kinematics:
    return Kinematics(load_reduced_model())


def states(n: int, seed: int):
    cfg = load_reduced_model().config
    rng = np.random.default_rng(seed)
    for _ in range(n):
        g = np.concatenate((rng.uniform(-0.2, 0.2, 3) + cfg.platform.nominal_position,
                            rng.uniform(-0.9, 0.9, 7) * cfg.arm.position_limit))
        gd = rng.uniform(-0.5, 0.5, 10)
        yield g, gd


def test_ee_jacobian_matches_finite_differences_of_the_pose(kin):
    for g, gd in states(20, seed=10):
        st = kin.update(g, gd)
        J = st.J_ee.copy()
        fd = np.zeros((6, 10))
        for i in range(10):
            e = np.zeros(10)
            e[i] = H
            sp = kin.update(g + e, gd)
            pp, Rp = sp.ee_position.copy(), sp.ee_rotation.copy()
            sm = kin.update(g - e, gd)
            fd[:3, i] = (pp - sm.ee_position) / (2 * H)
            # angular velocity in hook (LOCAL_WORLD_ALIGNED): log(R(g+e) R(g-e)^T) / 2h
            fd[3:, i] = pin.log3(Rp @ sm.ee_rotation.T) / (2 * H)
        assert np.abs(J - fd).max() < 1e-6


def test_com_jacobian_matches_finite_differences(kin):
    for g, gd in states(20, seed=11):
        J = kin.update(g, gd).J_com.copy()
        fd = np.zeros((3, 10))
        for i in range(10):
            e = np.zeros(10)
            e[i] = H
            fd[:, i] = (kin.update(g + e, gd).com - kin.update(g - e, gd).com) / (2 * H)
        assert np.abs(J - fd).max() < 1e-7
        assert np.allclose(J[:, :3], np.eye(3))  # translating the platform translates the COM


def test_jacobian_time_variations_match_finite_differences_along_the_motion(kin):
    for g, gd in states(20, seed=12):
        st = kin.update(g, gd)
        dJ_ee, dJ_com = st.J_ee_dot.copy(), st.J_com_dot.copy()
        sp = kin.update(g + H * gd, gd)
        Jp_ee, Jp_com = sp.J_ee.copy(), sp.J_com.copy()
        sm = kin.update(g - H * gd, gd)
        assert np.abs(dJ_ee - (Jp_ee - sm.J_ee) / (2 * H)).max() < 1e-6
        assert np.abs(dJ_com - (Jp_com - sm.J_com) / (2 * H)).max() < 1e-6


def test_task_objects_expose_error_jacobian_and_drift(kin):
    g, gd = next(states(1, seed=13))
    st = kin.update(g, gd)
    ee = EePoseTask(np.ones(6), np.ones(6))
    ee.set_target(st.ee_position, st.ee_rotation)
    assert np.allclose(ee.compute_error(st), 0.0, atol=1e-12)
    assert np.allclose(ee.compute_jdot_qdot(st), st.J_ee_dot @ gd)
    com = ComTask(np.ones(3), np.ones(3))
    com.hold_height(st)
    assert np.allclose(com.compute_error(st), [st.com[0], st.com[1], 0.0])
    elbow = JointDampingTask(0.0, 2.0, index=5, nv=10)
    assert elbow.compute_jacobian(st)[0].tolist() == [0, 0, 0, 0, 0, 1, 0, 0, 0, 0]
    assert np.allclose(elbow.compute_force(np.zeros(1), np.array([0.5])), [-1.0])


def test_quaternion_error_is_short_way_and_first_order_the_rotation_vector():
    rng = np.random.default_rng(14)
    for _ in range(50):
        Rt = pin.exp3(rng.normal(size=3))
        w = rng.normal(size=3) * 0.01
        eps, eta = quaternion_error(pin.exp3(w) @ Rt, Rt)  # R = exp(w) R_t: error exp(w) in hook
        assert eta >= 0.0
        assert np.allclose(2.0 * eps, w, atol=1e-5)
        # large errors: eta >= 0 picks the short way, |2 eps| = 2 sin(theta/2)
        big = rng.normal(size=3)
        big *= 3.0 / np.linalg.norm(big)
        eps, eta = quaternion_error(pin.exp3(big) @ Rt, Rt)
        assert eta >= 0.0
        assert np.isclose(np.linalg.norm(2 * eps), 2 * np.sin(3.0 / 2))


def test_orientation_spring_derives_from_the_potential_4k_1_minus_eta():
    """-2 k eps is minus the gradient of V = 4 k (1 - eta) w.r.t. a rotation in hook."""
    rng = np.random.default_rng(15)
    k = 3.0
    for _ in range(20):
        Rt = pin.exp3(rng.normal(size=3))
        R = pin.exp3(rng.normal(size=3) * 0.8) @ Rt
        eps, _ = quaternion_error(R, Rt)
        grad = np.zeros(3)
        for i in range(3):
            e = np.zeros(3)
            e[i] = H
            Vp = 4 * k * (1 - quaternion_error(pin.exp3(e) @ R, Rt)[1])
            Vm = 4 * k * (1 - quaternion_error(pin.exp3(-e) @ R, Rt)[1])
            grad[i] = (Vp - Vm) / (2 * H)
        assert np.allclose(-grad, -2 * k * eps, atol=1e-6)


def test_ee_error_from_the_state_quaternion_equals_the_matrix_error(kin):
    """The step's quaternion path (q(R) conj(q_d) on floats) against quaternion_error(R, R_d)."""
    import dataclasses

    rng = np.random.default_rng(14)
    ee = EePoseTask(np.ones(6), np.ones(6))
    for g, gd in states(30, seed=15):
        st = kin.update(g, gd)
        ee.set_target(st.ee_position + rng.normal(size=3) * 0.1,
                      st.ee_rotation @ pin.rpy.rpyToMatrix(*rng.uniform(-3.0, 3.0, 3)))
        eps, eta = quaternion_error(st.ee_rotation, ee.target_rotation)
        want = np.concatenate((st.ee_position - ee.target_position, 2.0 * eps))
        for state in (st, dataclasses.replace(st, ee_quaternion=())):  # with and without the state's quaternion
            values, quat = ee.error_with_quaternion(state)
            assert np.allclose(values, want, atol=1e-12)
            assert quat[3] >= 0.0 and abs(quat[3] - eta) < 1e-12
            assert np.allclose(EePoseTask.rotation_vector(quat), ee.rotation_vector_error(state), atol=1e-9)
