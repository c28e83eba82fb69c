"""The EE target stream's velocity (sam_wbc.target_velocity) and the controller tracking it."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from sam_wbc.config import WbcConfig
from sam_wbc.controller import WholeBodyController
from sam_wbc.errors import InputShapeError, NonFiniteInputError
from sam_wbc.target_velocity import TargetVelocity, TargetVelocityLimits

R0 = pin.rpy.rpyToMatrix(0.1, -0.2, 0.3)


def stream(tv: TargetVelocity, v: np.ndarray, w: np.ndarray, t0: float, period: float, n: int):
    p0 = np.array([0.1, -0.2, -1.5])
    out = []
    for k in range(n):
        t = t0 + k * period
        out.append(tv.update(t, p0 + v * (t - t0), pin.exp3(w * (t - t0)) @ R0))
    return out


def test_a_constant_twist_stream_gives_its_twist_from_the_second_pose():
    tv = TargetVelocity()
    v, w = np.array([0.02, -0.01, 0.005]), np.array([0.0, 0.1, -0.2])
    out = stream(tv, v, w, 100.0, 0.01, 20)
    assert out[0] is None  # one pose is no stream
    for tw in out[1:]:
        assert np.allclose(tw[:3], v, atol=1e-9)
        assert np.allclose(tw[3:], w, atol=1e-9)  # angular velocity in hook (R_k = exp(w t) R_0)


def test_the_twist_expires_after_the_stream_stops():
    tv = TargetVelocity(TargetVelocityLimits(expiry_periods=2.5))
    stream(tv, np.array([0.01, 0.0, 0.0]), np.zeros(3), 10.0, 0.02, 5)  # last stamp 10.08
    assert not tv.expired(10.08 + 0.049)
    assert tv.expired(10.08 + 0.051)


@pytest.mark.parametrize(('what', 'stamps', 'positions'), [
    ('a gap longer than max_interval_s', (1.0, 1.2), (0.0, 0.001)),
    ('a jump (faster than max_speed_mps)', (1.0, 1.01), (0.0, 0.05)),
    ('a pose stamped before the previous one', (1.0, 0.99), (0.0, 0.001)),
    ('the same stamp twice', (1.0, 1.0), (0.0, 0.001)),
    ('an unstamped pose', (1.0, 0.0), (0.0, 0.001)),
    ('a NaN stamp', (1.0, math.nan), (0.0, 0.001)),
])
def test_what_is_not_a_stream_is_a_target_at_rest(what, stamps, positions):
    tv = TargetVelocity()
    tv.update(stamps[0], np.array([positions[0], 0.0, -1.5]), R0)
    assert tv.update(stamps[1], np.array([positions[1], 0.0, -1.5]), R0) is None, what
    assert tv.expired(stamps[0] + 1e-3)


def test_a_jump_is_counted_and_the_stream_resumes_after_it():
    tv = TargetVelocity()
    p = np.array([0.0, 0.0, -1.5])
    tv.update(1.00, p, R0)
    assert tv.update(1.01, p + [0.1, 0.0, 0.0], R0) is None
    assert tv.jumps == 1
    tw = tv.update(1.02, p + [0.1002, 0.0, 0.0], R0)
    assert tw is not None and np.allclose(tw[:3], [0.02, 0.0, 0.0])


def test_limits_validate():
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match='max_interval_s'):
            TargetVelocityLimits(max_interval_s=bad)


HOME_Q = np.array([0.0, -0.45, 0.0, -1.7, 0.0, -1.3, 0.0])
X_P = np.array([0.0, 0.0, -0.9])


def _step(wbc: WholeBodyController, dq: np.ndarray, dx_p: np.ndarray):
    return wbc.step(HOME_Q, dq, X_P, dx_p, dt=1e-3)


@pytest.mark.parametrize('com_on', [True, False])
def test_a_target_at_rest_gives_the_regulation_law_bit_for_bit(com_on):
    rng = np.random.default_rng(4)
    dq, dx_p = rng.normal(size=7) * 0.1, rng.normal(size=3) * 0.02
    a = WholeBodyController(WbcConfig.from_description(com_task_enabled=com_on))
    b = WholeBodyController(WbcConfig.from_description(com_task_enabled=com_on, target_velocity_feedforward=False))
    for wbc in (a, b):
        _step(wbc, dq, dx_p)  # latches the hold pose
        p, R = wbc.ee_task.target_position + [0.01, 0.0, 0.0], wbc.ee_task.target_rotation
        wbc.set_ee_target(p, R, np.zeros(6) if wbc is a else None)
    oa, ob = _step(a, dq, dx_p), _step(b, dq, dx_p)
    assert np.array_equal(oa.arm_torque, ob.arm_torque) and np.array_equal(oa.platform_force, ob.platform_force)


def test_moving_with_the_target_costs_no_damping_force():
    """The state moving exactly as the target asks: F = -K p only (no damping force, so no lag)."""
    wbc = WholeBodyController()
    _step(wbc, np.zeros(7), np.zeros(3))  # hold at this pose
    # a generalized velocity moving the EE at xd_1 with no COM motion and no self-motion
    xd = np.zeros(10)
    xd[:3] = [0.03, -0.02, 0.01]
    terms = wbc.closed_loop_terms(HOME_Q, np.zeros(7), X_P, np.zeros(3))
    gd = np.linalg.solve(terms.J, xd)
    wbc.set_ee_target(wbc.ee_task.target_position, wbc.ee_task.target_rotation, np.r_[xd[:3], np.zeros(3)])
    cfg = wbc.config

    def damping_part(out):
        return (np.abs(out.ee_force + cfg.ee_stiffness * out.ee_error).max(),
                np.abs(out.com_force + cfg.com_stiffness * out.com_error).max())

    ee, com = damping_part(wbc.step(HOME_Q, gd[3:], X_P, gd[:3], dt=1e-3))
    assert ee < 1e-9 and com < 1e-6
    # the regulation law resists exactly that motion: ~D v of both tasks
    wbc.reconfigure(cfg.with_changes(target_velocity_feedforward=False))
    ee, com = damping_part(wbc.step(HOME_Q, gd[3:], X_P, gd[:3], dt=1e-3))
    assert ee > 0.5 and com > 1.0


def test_bad_target_velocities_are_refused():
    wbc = WholeBodyController()
    with pytest.raises(NonFiniteInputError):
        wbc.set_ee_target_velocity([0.0, math.nan, 0.0, 0.0, 0.0, 0.0])
    with pytest.raises(InputShapeError):
        wbc.set_ee_target_velocity([0.0, 0.0, 0.0])
    wbc.set_ee_target_velocity([0.01, 0, 0, 0, 0, 0])
    assert wbc.ee_target_moving
    wbc.request_hold()
    assert not wbc.ee_target_moving and not wbc.ee_target_velocity.any()
