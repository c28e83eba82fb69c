"""Closed loop on the reduced dynamics with the admittance in the loop (paper eq. 12; no ROS).

Platform: ``sam_admittance.Admittance`` integrates ``M_adm xdd + D_adm xd = tau_p`` and its
reference is the platform motion (ideal winches). Arm: ``M_aa qdd = tau_m - M_ap xdd_p - h_a``
from the full reduced model (``ArmOnAdmittancePlatform``). Controller: ``WholeBodyController``.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from sam_admittance import Admittance, AdmittanceConfig
from sam_description import load_config
from sam_wbc.config import WbcConfig
from sam_wbc.controller import WholeBodyController
from sam_wbc.reduced_dynamics import ArmOnAdmittancePlatform

DT = 1e-3
#: A displaced start: the arm reaching out sideways puts the COM 86 mm off the hook axis at the
#: nominal platform position (sam.yaml's home pose has it within 0.2 mm).
REACHING_OUT = np.array([0.0, 0.5, 0.0, -1.2, 0.0, -0.6, 0.0])


def run(com_task_enabled: bool, seconds: float = 5.0, offset=(0.05, -0.05, 0.04), rpy=(0.1, -0.1, 0.15)):
    cfg = load_config()
    wbc = WholeBodyController(WbcConfig.from_description(cfg, com_task_enabled=com_task_enabled))
    adm = Admittance(AdmittanceConfig.from_description(cfg, rate_hz=1.0 / DT))
    plant = ArmOnAdmittancePlatform(REACHING_OUT, dt=DT)
    first = wbc.step(plant.q, plant.dq, adm.x, adm.v)
    assert first.holding  # no target yet: holds the measured pose
    target_p = first.ee_position + np.asarray(offset)
    target_R = first.ee_rotation @ pin.rpy.rpyToMatrix(*rpy)
    wbc.set_ee_target(target_p, target_R)
    log = []
    for _ in range(round(seconds / DT)):
        out = wbc.step(plant.q, plant.dq, adm.x, adm.v)
        ref = adm.step(out.platform_force) if com_task_enabled else adm.hold()
        plant.step(out.arm_torque, ref.position, ref.velocity, ref.acceleration)
        log.append((out, ref))
    final = wbc.step(plant.q, plant.dq, adm.x, adm.v)
    pos_err = np.linalg.norm(final.ee_position - target_p)
    rot_err = np.degrees(np.linalg.norm(pin.log3(final.ee_rotation @ target_R.T)))
    return first, final, pos_err, rot_err, log


@pytest.fixture(scope='module')
def winches_on():
    return run(True)


@pytest.fixture(scope='module')
def winches_off():
    return run(False)


def test_ee_converges_and_com_goes_under_the_hook_within_5_s(winches_on):
    first, final, pos_err, rot_err, log = winches_on
    assert np.linalg.norm(first.com[:2]) > 0.05  # the start pose puts the COM ~86 mm off the axis
    assert pos_err < 1e-3
    assert rot_err < 0.5
    assert np.linalg.norm(final.com[:2]) < 1e-3
    assert abs(final.com[2] - first.com[2]) < 1e-3  # COM height held at its start value
    assert not any(o.saturated for o, _ in log)
    # the platform did the work: it moved under the hook's vertical to re-centre the COM
    assert np.linalg.norm(final.state.gamma[:2]) > 0.05


def test_winches_off_the_horizontal_com_offset_stays(winches_off):
    first, final, pos_err, rot_err, log = winches_off
    assert pos_err < 1e-3 and rot_err < 0.5  # the arm alone still reaches the EE target
    assert np.allclose(final.state.gamma[:3], first.state.gamma[:3])  # platform locked
    assert np.linalg.norm(final.com[:2]) > 0.05
    assert all(np.all(o.platform_force == 0.0) for o, _ in log)


def test_coupling_compensation_makes_the_closed_loop_the_designed_one():
    """Plant accelerations equal M~^-1 (tau~ - C~ gd - D~ gd - g~) exactly; without the term they do not."""
    cfg = load_config()
    wbc = WholeBodyController()
    arm = wbc.arm
    arm_data = arm.createData()
    rng = np.random.default_rng(20)
    Mv, Dv = np.diag(cfg.admittance.mass), np.diag(cfg.admittance.damping)
    worst, effect = 0.0, 0.0
    for _ in range(20):
        q = cfg.arm.home_position + rng.normal(size=7) * 0.3
        dq, dx_p = rng.normal(size=7) * 0.3, rng.normal(size=3) * 0.05
        x_p = cfg.platform.nominal_position + rng.normal(size=3) * 0.05
        # a fresh controller per state: its first step latches every target (EE, COM, elbow) there,
        # then a small EE step away from it (a COM target left at another random state would ask
        # hundreds of newtons of the stiff COM task and saturate the arm)
        wbc = WholeBodyController(wbc.config, wbc.sam)
        wbc.step(q, dq, x_p, dx_p)
        wbc.set_ee_target(wbc.ee_task.target_position + rng.normal(size=3) * 0.01, wbc.ee_task.target_rotation)
        out = wbc.step(q, dq, x_p, dx_p)
        assert not out.saturated
        plant = ArmOnAdmittancePlatform(q)
        plant.dq = dq.copy()
        ddx_p = np.linalg.solve(Mv, out.platform_force - Dv @ dx_p)  # what the admittance does
        qdd = plant.acceleration(out.arm_torque, x_p, dx_p, ddx_p)
        # designed closed loop: M~ gdd + C~ gd + D~ gd + g~ = g~ + tau_mu + J_bar^T F
        M_aa = pin.crba(arm, arm_data, q)
        M_aa = np.triu(M_aa) + np.triu(M_aa, 1).T
        C0 = pin.computeCoriolisMatrix(arm, arm_data, q, dq)
        F = np.concatenate((out.ee_force, out.com_force, [out.elbow_force]))
        tau_task = out.decoupling.tau_mu + out.decoupling.J_bar.T @ F
        qdd_designed = np.linalg.solve(M_aa, tau_task[3:] - C0 @ dq)
        assert np.allclose(ddx_p, np.linalg.solve(Mv, tau_task[:3] - Dv @ dx_p))
        worst = max(worst, np.abs(qdd - qdd_designed).max())
        # the compensation is not negligible: leaving out M_ap xdd_p + c_a changes qdd
        data = wbc.model.createData()
        g, gd = np.concatenate((x_p, q)), np.concatenate((dx_p, dq))
        comp = (pin.rnea(wbc.model, data, g, gd, np.concatenate((ddx_p, np.zeros(7))))[3:]
                - pin.rnea(arm, arm_data, q, dq, np.zeros(7)))
        qdd_uncompensated = plant.acceleration(out.arm_torque - comp, x_p, dx_p, ddx_p)
        effect = max(effect, np.abs(qdd_uncompensated - qdd_designed).max())
    assert worst < 1e-8
    assert effect > 1e-2


def test_gravity_hold_is_the_arm_gravity_torque():
    cfg = load_config()
    wbc = WholeBodyController()
    plant = ArmOnAdmittancePlatform(cfg.arm.home_position)
    tau = wbc.gravity_torque(plant.q)
    qdd = plant.acceleration(tau, cfg.platform.nominal_position, np.zeros(3), np.zeros(3))
    assert np.abs(qdd).max() < 1e-9  # at rest, gravity compensation holds the arm still
    assert np.abs(tau).max() > 1.0


def test_non_finite_state_never_yields_a_command():
    from sam_wbc.errors import WbcError

    cfg = load_config()
    wbc = WholeBodyController()
    q = cfg.arm.home_position.copy()
    q[3] = np.nan
    with pytest.raises(WbcError):
        wbc.step(q, np.zeros(7), cfg.platform.nominal_position, np.zeros(3))
