"""Physics core: energy, damping, equilibrium, static tilt with frozen cables, prescribed platform motion."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from sam_sim.errors import SimConfigError, SimInputError
from sam_sim.physics import PhysicsParams, SamPhysics
from sam_sim.winches import FrozenWinches, IdealWinches

from sam_description import Rigging, load_config

#: Stated bound of the semi-implicit Euler energy error at dt = 1 ms (README): over 10 s of the
#: zero-torque, zero-damping motion below the energy oscillates within this band, no drift.
ENERGY_BOUND_J = 1.0

CFG = load_config()
#: An elbow-bent arm pose whose COM is ~86 mm off the hook axis at the nominal platform position
#: (fixed here, not sam.yaml's home pose, so that the tests keep their meaning if that changes).
HOME = np.array([0.0, 0.5, 0.0, -1.2, 0.0, -0.6, 0.0])
#: arm motions that move the COM sideways (joint 1 swings the bent arm to the side; joint 2 reaches out)
ARM_MOTIONS = {
    'swing_j1': HOME + np.array([1.2, 0, 0, 0, 0, 0, 0]),
    'reach_j2_j4': HOME + np.array([0, 0.4, 0, 0.5, 0, 0, 0]),
}


def _physics(*args: object, **kwargs: object) -> SamPhysics:
    kwargs.setdefault('q_arm', HOME)
    return SamPhysics(*args, **kwargs)  # type: ignore[arg-type]


def _run(sim: SamPhysics, seconds: float, torque=None, every: int = 0) -> list[float]:
    energies = []
    for k in range(round(seconds / sim.dt)):
        sim.step(np.zeros(7) if torque is None else torque(sim))
        if every and k % every == 0:
            energies.append(sim.energy())
    return energies


def _platform_z(sim: SamPhysics) -> np.ndarray:
    return pin.Quaternion(sim.ground_truth().platform_quaternion).toRotationMatrix()[:, 2]


def _hold(q_target):
    return lambda s: s.hold_torque(q_target, 300.0, 30.0)


def _hold_trajectory(q0, q1, t_move):
    def torque(s: SamPhysics) -> np.ndarray:
        r = min(s.t / t_move, 1.0)
        r = 10 * r**3 - 15 * r**4 + 6 * r**5  # smooth (zero velocity, acceleration at both ends)
        return s.hold_torque(q0 + r * (q1 - q0), 300.0, 30.0)
    return torque


def test_energy_conserved_without_damping_and_input() -> None:
    sim = _physics(params=PhysicsParams(crane_damping=0.0, hook_damping=0.0, joint_limits=False),
                     pendulum=np.array([0.05, -0.03, 0.1, 0.05]))
    e0 = sim.energy()
    energies = np.array(_run(sim, 10.0, every=10))
    dev = np.abs(energies - e0)
    assert dev.max() < ENERGY_BOUND_J, f'energy error {dev.max():.3f} J > {ENERGY_BOUND_J} J'
    assert np.abs(sim.v).max() > 1.0  # the system really moved (no trivial pass)
    # no secular drift: the error of the last second is not systematically above the first one's
    n = len(energies) // 10
    assert abs(np.mean(energies[-n:] - e0)) < ENERGY_BOUND_J


def test_energy_error_is_first_order_in_dt() -> None:
    errs = []
    for dt in (2e-3, 1e-3):
        sim = _physics(params=PhysicsParams(dt=dt, crane_damping=0.0, hook_damping=0.0, joint_limits=False),
                         pendulum=np.array([0.05, -0.03, 0.1, 0.05]))
        e0 = sim.energy()
        errs.append(np.abs(np.array(_run(sim, 3.0, every=int(0.01 / dt))) - e0).max())
    assert errs[1] < 0.75 * errs[0]


def test_damping_dissipates_energy() -> None:
    sim = _physics(params=PhysicsParams(crane_damping=20.0, hook_damping=20.0),
                     pendulum=np.array([0.05, -0.03, 0.1, 0.05]))
    e0 = sim.energy()
    energies = np.array(_run(sim, 10.0, every=100))
    assert energies.max() < e0 + ENERGY_BOUND_J
    assert energies[-1] < e0 - 5.0
    # each second ends lower than it started (windowed, the integrator's band aside)
    per_s = energies[::10]
    assert np.all(np.diff(per_s) < ENERGY_BOUND_J)


@pytest.mark.parametrize('damping', [20.0, 0.0])
def test_equilibrium_is_at_rest_with_com_under_o_and_a(damping: float) -> None:
    sim = _physics(params=PhysicsParams(crane_damping=damping, hook_damping=damping))
    gt = sim.ground_truth()
    assert np.linalg.norm(gt.com_offset_hook[:2]) < 1e-9
    assert np.linalg.norm(gt.hook_position[:2]) < 1e-12  # A under O
    _run(sim, 2.0, torque=_hold(HOME))
    gt = sim.ground_truth()
    assert np.abs(sim.v).max() < 1e-6
    assert np.linalg.norm(gt.com_offset_hook[:2]) < 1e-6
    assert np.linalg.norm(gt.com[:2]) < 1e-6  # and the COM under O


def test_displaced_pendulum_settles_with_com_under_o_and_a() -> None:
    sim = _physics(params=PhysicsParams(crane_damping=400.0, hook_damping=150.0),
                     pendulum=np.array([0.08, -0.05, 0.1, -0.15]))
    assert np.linalg.norm(sim.ground_truth().com_offset_hook[:2]) > 0.05
    _run(sim, 25.0, torque=_hold(HOME))
    gt = sim.ground_truth()
    assert np.linalg.norm(gt.com_offset_hook[:2]) < 1e-3
    total_com = pin.centerOfMass(sim.model, sim.data, sim.q)
    assert np.linalg.norm(total_com[:2]) < 1e-3


@pytest.mark.parametrize('motion', sorted(ARM_MOTIONS))
def test_frozen_winches_arm_motion_tilts_platform_by_static_angle(motion: str) -> None:
    q1 = ARM_MOTIONS[motion]
    sim = _physics(params=PhysicsParams(crane_damping=400.0, hook_damping=150.0))
    lengths0 = sim.cable_lengths.copy()
    d0, d1 = sim.com_in_rigging(HOME), sim.com_in_rigging(q1)
    shift = np.linalg.norm(d1[:2] - d0[:2])
    assert shift > 0.02, 'the arm motion must shift the COM sideways'
    z0 = _platform_z(sim)
    _run(sim, 20.0, torque=_hold_trajectory(HOME, q1, 3.0))
    assert np.array_equal(sim.cable_lengths, lengths0)  # brakes on: cables never moved
    expected = np.arctan2(np.linalg.norm(d1[:2]), -d1[2])  # atan(horizontal COM offset / depth below A)
    tilt = sim.platform_tilt()
    assert abs(tilt - expected) < 0.05 * expected, f'tilt {np.degrees(tilt):.3f} deg vs {np.degrees(expected):.3f}'
    rig = Rigging.from_config(CFG)
    ref = rig.equilibrium_tilt(d1 - sim.x_p, sim.x_p)
    assert abs(tilt - float(ref.angle)) < 0.05 * float(ref.angle)
    # it really tilted by the motion (the swing keeps the tilt angle but turns its direction)
    assert np.arccos(np.clip(z0 @ _platform_z(sim), -1, 1)) > np.radians(1.0)
    assert np.linalg.norm(sim.ground_truth().com_offset_hook[:2]) < 1e-3


def test_prescribed_platform_follows_fk_of_the_actual_lengths() -> None:
    rig = Rigging.from_config(CFG)
    x0 = CFG.platform.nominal_position
    winches = IdealWinches(rig.ik(x0).lengths, config=CFG)
    sim = _physics(winches, params=PhysicsParams(crane_damping=400.0, hook_damping=150.0))
    target = x0 + np.array([0.08, -0.05, 0.05])
    winches.command(rig.ik(target).lengths)
    moved = False
    for _ in range(3000):
        sim.step(sim.hold_torque(HOME, 300.0, 30.0))
        assert np.array_equal(sim.x_p, rig.fk(sim.cable_lengths))  # exactly on the constraint, every step
        moved |= bool(np.abs(sim.v[sim.plat_idx]).max() > 0.01)
    assert moved
    assert np.allclose(sim.x_p, target, atol=1e-6)
    # the platform velocity is the derivative of the prescribed position (consistent differentiation)
    assert np.abs(sim.v[sim.plat_idx]).max() < 1e-6


def test_platform_shift_under_a_moves_the_com_back_under_a() -> None:
    """Shifting the platform by the COM offset brings the suspended COM under A with the platform level."""
    rig = Rigging.from_config(CFG)
    sim0 = _physics()
    d = sim0.com_in_rigging(HOME)
    x_level = CFG.platform.nominal_position - np.array([d[0], d[1], 0.0])
    winches = IdealWinches(rig.ik(CFG.platform.nominal_position).lengths, config=CFG)
    sim = _physics(winches, params=PhysicsParams(crane_damping=400.0, hook_damping=150.0))
    assert sim.platform_tilt() > np.radians(2.0)
    winches.command(rig.ik(x_level).lengths)
    _run(sim, 20.0, torque=_hold(HOME))
    assert sim.platform_tilt() < np.radians(0.05)
    assert np.linalg.norm(sim.ground_truth().com_offset_hook[:2]) < 1e-3


def test_torques_are_clamped_and_bad_input_rejected() -> None:
    sim = _physics()
    sim.step(np.full(7, 1e6))
    assert np.array_equal(sim.tau_arm, CFG.arm.torque_limit)
    q, v, t = sim.q.copy(), sim.v.copy(), sim.t
    for bad in (np.full(7, np.nan), np.zeros(6), [np.inf] + [0.0] * 6):
        with pytest.raises(SimInputError):
            sim.step(np.asarray(bad))
    assert np.array_equal(sim.q, q) and np.array_equal(sim.v, v) and sim.t == t
    with pytest.raises(SimConfigError):
        _physics(params=PhysicsParams(crane_damping=-1.0))
    with pytest.raises(SimConfigError):
        _physics(params=PhysicsParams(dt=0.0))
    with pytest.raises(SimInputError):
        FrozenWinches(np.array([0.8, np.nan, 0.8]))


def test_payload_shifts_the_equilibrium_and_wrench_pushes_the_platform() -> None:
    sim = _physics(pendulum=np.zeros(4))  # rigging axes = world axes
    m0 = sim.suspended_mass()
    d0 = sim.com_in_rigging()
    sim.add_payload(2.0)
    assert sim.suspended_mass() == pytest.approx(m0 + 2.0)
    d1 = sim.com_in_rigging()
    ee = sim.ground_truth().ee_position - sim.ground_truth().hook_position
    # the COM moves towards the EE by m/(M + m) of the way
    assert np.allclose(d1, d0 + 2.0 / (m0 + 2.0) * (ee - d0), atol=1e-6)
    sim.remove_payload()
    assert np.allclose(sim.com_in_rigging(), d0)
    # a sideways push at the EE swings the platform in the push direction
    sim = _physics(params=PhysicsParams(crane_damping=400.0, hook_damping=150.0))
    y0 = sim.ground_truth().platform_position[1]
    sim.set_external_wrench(np.array([0.0, 20.0, 0.0, 0.0, 0.0, 0.0]))
    _run(sim, 3.0, torque=_hold(HOME))
    assert sim.ground_truth().platform_position[1] > y0 + 0.01


def test_imu_reads_gravity_at_rest_and_matches_ground_truth() -> None:
    sim = _physics()
    _run(sim, 0.1, torque=_hold(HOME))
    imu, gt = sim.imu(), sim.ground_truth()
    assert np.allclose(imu.orientation, gt.platform_quaternion)
    assert np.linalg.norm(imu.linear_acceleration) == pytest.approx(CFG.gravity, rel=1e-6)
    assert np.allclose(imu.angular_velocity, 0.0, atol=1e-6)
    # the specific force points along world +z, expressed in the tilted platform frame
    rot = pin.Quaternion(np.array(imu.orientation)).toRotationMatrix()
    assert np.allclose(rot @ imu.linear_acceleration, [0, 0, CFG.gravity], atol=1e-6)
    assert gt.platform_tilt > 0.01


class _Scripted:
    """Cables at ``l0``, then at ``l1`` after the first advance."""

    def __init__(self, l0: np.ndarray, l1: np.ndarray) -> None:
        self.l, self.l1 = l0, l1

    def advance(self, dt: float) -> None:
        self.l = self.l1

    def cable_lengths(self) -> np.ndarray:
        return self.l


def test_step_dynamics_equal_the_partitioned_solve_on_random_states() -> None:
    """The one-ABA step equals M_uu q̈_u = τ_u − h_u − M_up q̈_p (crba + rnea + solve)."""
    rng = np.random.default_rng(7)
    rig = Rigging.from_config(CFG)
    for trial in range(20):
        x0 = CFG.platform.nominal_position + rng.uniform(-0.1, 0.1, 3)
        x1 = x0 + rng.uniform(-1e-4, 1e-4, 3)  # platform moving by up to 0.1 m/s
        sim = _physics(_Scripted(rig.ik(x0).lengths, rig.ik(x1).lengths), params=PhysicsParams(crane_damping=rng.uniform(0, 50),
                                                           hook_damping=rng.uniform(0, 50)),
                         q_arm=HOME + rng.normal(0, 0.4, 7), pendulum=rng.normal(0, 0.05, 4))
        sim.v[:] = rng.normal(0, 0.5, sim.model.nv)
        sim.v[sim.plat_idx] = 0.0
        if trial % 2:
            sim.set_external_wrench(rng.normal(0, 10, 6))
        if trial % 3 == 0:
            sim.add_payload(1.0)
        tau = rng.normal(0, 30, 7)
        a_p = (x1 - x0) / sim.dt**2  # what step() prescribes from the rest
        ref = sim.partitioned_accelerations(tau, a_p)
        sim.step(tau)
        scale = max(1.0, np.abs(ref).max())
        assert np.abs(sim.a - ref).max() < 1e-9 * scale


def test_com_summary_matches_the_ground_truth() -> None:
    sim = _physics(pendulum=np.array([0.03, -0.02, 0.05, 0.04]))
    com, hook, com_rig, tilt = sim.com_summary()
    gt = sim.ground_truth()
    assert np.allclose(com, gt.com) and np.allclose(hook, gt.hook_position)
    assert tilt == pytest.approx(gt.platform_tilt)
    assert np.allclose(com_rig, sim.com_in_rigging())  # rigid below A: independent of the angles


# ---------------------------------------------------------------------- arm end stops
LIMIT = np.asarray(CFG.arm.position_limit)


def test_end_stop_holds_a_joint_pushed_at_its_torque_limit() -> None:
    """Joint 2 (limit 120 deg) started at the limit and pushed outwards at 176 N m on top of
    gravity compensation: it settles just beyond the limit, penetration = push / stiffness."""
    q0 = HOME.copy()
    q0[1] = LIMIT[1] - 1e-3
    sim = _physics(q_arm=q0, params=PhysicsParams(crane_damping=400.0, hook_damping=150.0))
    push = np.zeros(7)
    push[1] = 150.0  # with gravity compensation below the 176 N m clamp
    peak = 0.0
    for _ in range(3000):
        sim.step(sim.gravity_torque() + push)
        peak = max(peak, sim.q_arm[1] - LIMIT[1])
    pen = sim.q_arm[1] - LIMIT[1]
    assert abs(sim.v_arm[1]) < 1e-3  # settled (damped)
    assert pen == pytest.approx(150.0 / sim.joint_stop_stiffness[1], rel=0.05)
    assert np.degrees(peak) < 1.0
    assert sim.tau_stop[1] == pytest.approx(-150.0, rel=0.05)
    assert np.all(sim.tau_stop[[0, 2, 3, 4, 5, 6]] == 0.0)


def test_end_stop_catches_a_falling_arm_and_only_pushes() -> None:
    """The free arm (zero torque) flails into its limits: each joint stays within a few degrees
    of its range, the stop torque always points back into the range; without stops it leaves it."""
    worst_pen = np.zeros(7)
    sim = _physics(params=PhysicsParams(crane_damping=0.0, hook_damping=0.0))
    for _ in range(4000):
        sim.step(np.zeros(7))
        q = sim.q_arm
        worst_pen = np.maximum(worst_pen, np.abs(q) - LIMIT)
        t = sim.tau_stop
        assert np.all(t[q > LIMIT] <= 0.0) and np.all(t[q < -LIMIT] >= 0.0)
        assert np.all(t[np.abs(q) <= LIMIT] == 0.0)
    assert sim.stop_steps > 0  # the stops were hit
    assert np.degrees(worst_pen.max()) < 5.0
    free = _physics(params=PhysicsParams(crane_damping=0.0, hook_damping=0.0, joint_limits=False))
    beyond = 0.0
    for _ in range(4000):
        free.step(np.zeros(7))
        beyond = max(beyond, float((np.abs(free.q_arm) - LIMIT).max()))
    assert np.degrees(beyond) > 10.0  # what the stops prevent
    assert free.stop_steps == 0
