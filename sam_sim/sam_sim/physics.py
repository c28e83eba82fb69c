"""Physics core of the SAM simulator (no rclpy): suspended double pendulum + platform + LWR arm.

Model (docs/design.md §10, ``sam_description.model.load_full_model``), q = v order of the full model:

    crane_roll, crane_pitch   passive joint at the jib tip O (viscous damping)
    hook_roll, hook_pitch     passive joint at the hook A (viscous damping)
    platform_x, y, z          prescribed: x_p = Rigging.fk(actual cable lengths), in frame ``rigging``
    lwr_joint_1..7            driven by the commanded torques, clamped to ``cfg.arm.torque_limit``

The three cables all meet at A, so the rigging is a rigid tripod hinged at A: its orientation
is the hook joints', and the platform's position inside it is the trilateration of the cable
lengths. The cables are kinematic constraints (prescribed motion), not springs: with
u = pendulum + arm (unknown) and p = platform (prescribed) the dynamics are partitioned as

    M_uu q̈_u = τ_u − h_u − M_up q̈_p,

which one ``pin.rnea(q, v, [0_u, q̈_p])`` (= h + M_·p q̈_p) and one ``pin.crba`` give, then an
11×11 solve (:meth:`SamPhysics.partitioned_accelerations`, the reference). The step computes the
same with a single articulated-body pass (``pin.aba``, O(n), no matrix): the platform joints get
an armature K = 1e15 kg and the force K q̈_p, which makes their rows impose q̈_p (the ABA limit
of a locked joint moving as prescribed; relative error ~|M|/K, which a test bounds at 1e-9
against the partitioned solve); the other rows
are exactly the equation above. The reaction forces the winches feel are not needed.

Integrator: semi-implicit (symplectic) Euler at a fixed step,
``v_{k+1} = v_k + dt·q̈(q_k, v_k)``, ``q_{k+1} = q_k + dt·v_{k+1}``, with the viscous pendulum
damping taken at v_{k+1} ((M_uu + dt·C) q̈ = τ − h − C v_k: stable for any damping). The
prescribed coordinates follow the *same* discrete scheme: the winches are advanced to t_{k+1}
first, then
``q_p,k+1 = FK(l_{k+1})``, ``v_p,k+1 = (q_p,k+1 − q_p,k)/dt`` and
``q̈_p,k = (v_p,k+1 − v_p,k)/dt`` ("consistent differentiation"). The platform is then exactly
at FK of the actual lengths at every step (no constraint drift), and its acceleration is the
one the free coordinates see. With frozen cables and no damping the energy error stays bounded,
O(dt), without drift: within 1 J over 10 s at dt = 1 ms for an arm falling freely (peak kinetic
energy ~30 J), the bound ``test_physics.py`` asserts.

Energy ``E = ½ vᵀ M(q) v + V(q)`` uses the same mass matrix as the dynamics, so the joint
armature (reflected rotor inertia of the arm) counts as kinetic energy (the end stops' spring is
not in V: the energy bound is stated for the arm inside its limits, ``joint_limits=False``).

Arm position limits (``arm.position_limit``, the LWR's mechanical range): beyond a limit an
end stop acts, a spring-damper on the penetration that only pushes
(``JOINT_STOP_STIFFNESS``/``JOINT_STOP_DAMPING`` scaled by the joint's armature and dt, so it is
as stiff as the explicit integrator safely allows at any step: omega·dt ≈ 0.32, damping ratio
≈ 0.8). Its torque is not the motor's: it is not clamped by ``torque_limit`` and not reported in
``tau_arm`` (``tau_stop`` has it). ``PhysicsParams(joint_limits=False)`` switches the stops off.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import pinocchio as pin
from sam_description.model import SamModel, load_full_model

from sam_description import NoIntersectionError, Rigging, SamConfig

from .errors import SimConfigError, SimDivergedError, SimInputError
from .winches import FrozenWinches, WinchBackend

#: Default integration step [s] (docs/design.md §10: 1 kHz).
DEFAULT_DT = 1e-3
#: Armature [kg] given to the prescribed platform joints in the ABA model: their rows then impose
#: q̈_p with a relative error ~|M|/K (a test bounds it at 1e-9 against the partitioned solve).
PRESCRIBED_ARMATURE = 1e15


#: Arm end stops: stiffness = this x joint armature / dt^2 [N m/rad] (at 1 kHz: 20 000 N m/rad at
#: joints 1-2, 2000 at 6-7; a joint pushed at its torque limit penetrates ~0.5-1.1 deg).
JOINT_STOP_STIFFNESS = 0.1
#: Arm end stops: damping = this x joint armature / dt [N m s/rad] (damping ratio ~0.8).
JOINT_STOP_DAMPING = 0.5


@dataclass(frozen=True)
class PhysicsParams:
    """Parameters of :class:`SamPhysics` (SI units). ``None`` means "the value from sam.yaml".

    Attributes:
        dt: integration step [s], in (0, 0.01].
        crane_damping: viscous damping of the two joints at O [N m s/rad], >= 0.
        hook_damping: viscous damping of the two joints at A [N m s/rad], >= 0.
        torque_limit: (7,) arm torque limits [N m], > 0.
        joint_limits: enforce the arm's position limits (``arm.position_limit``) with a stiff,
            damped end stop (:data:`JOINT_STOP_STIFFNESS`, :data:`JOINT_STOP_DAMPING`).
    """

    dt: float = DEFAULT_DT
    crane_damping: float | None = None
    hook_damping: float | None = None
    torque_limit: np.ndarray | None = None
    joint_limits: bool = True

    def resolved(self, cfg: SamConfig) -> PhysicsParams:
        p = PhysicsParams(
            dt=float(self.dt),
            crane_damping=float(cfg.crane.crane_damping if self.crane_damping is None else self.crane_damping),
            hook_damping=float(cfg.crane.hook_damping if self.hook_damping is None else self.hook_damping),
            torque_limit=np.array(cfg.arm.torque_limit if self.torque_limit is None else self.torque_limit,
                                  dtype=float), joint_limits=bool(self.joint_limits))
        if not (np.isfinite(p.dt) and 0.0 < p.dt <= 0.01):
            raise SimConfigError('dt', self.dt, 'a step in (0, 0.01] s')
        for name in ('crane_damping', 'hook_damping'):
            val = getattr(p, name)
            if not (np.isfinite(val) and val >= 0.0):
                raise SimConfigError(name, val, 'a finite damping >= 0 N m s/rad')
        tl = p.torque_limit
        if tl.shape != (7,) or not np.all(np.isfinite(tl)) or np.any(tl <= 0.0):
            raise SimConfigError('torque_limit', tl.tolist(), 'seven finite limits > 0 N m')
        return p


class ImuReading(NamedTuple):
    """What a perfect IMU on the platform (frame ``platform``, at C) reads."""

    orientation: np.ndarray  #: (4,) quaternion x, y, z, w of ``platform`` in ``world``
    angular_velocity: np.ndarray  #: (3,) [rad/s] in ``platform``
    linear_acceleration: np.ndarray  #: (3,) specific force (a − g) [m/s^2] in ``platform``


@dataclass(frozen=True)
class GroundTruth:
    """Everything ``sam_msgs/SimGroundTruth`` carries, in frame ``world`` unless stated."""

    t: float  #: simulation time [s]
    platform_position: np.ndarray  #: C [m]
    platform_quaternion: np.ndarray  #: x, y, z, w
    hook_position: np.ndarray  #: A [m]
    ee_position: np.ndarray  #: [m]
    ee_quaternion: np.ndarray  #: x, y, z, w
    crane_angles: np.ndarray  #: roll, pitch at O [rad]
    hook_angles: np.ndarray  #: roll, pitch at A [rad]
    platform_tilt: float  #: angle between platform z and world z [rad]
    com: np.ndarray  #: COM of platform + arm + payload [m]
    com_offset_hook: np.ndarray  #: com − A, gravity-aligned axes [m]
    cable_lengths: np.ndarray  #: actual lengths [m]
    platform_translation: np.ndarray  #: x_p = FK(lengths), in the platform (rigging) frame [m]
    energy: float  #: total mechanical energy [J]


def _as_vector(name: str, x: object, n: int) -> np.ndarray:
    try:
        a = np.asarray(x, dtype=float)
    except (TypeError, ValueError) as exc:
        raise SimInputError(name, [], f'{n} finite numbers') from exc
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise SimInputError(name, a, f'{n} finite numbers')
    return a


def _quat(rot: np.ndarray) -> np.ndarray:
    return pin.Quaternion(rot).coeffs().copy()  # x, y, z, w (ROS order)


class SamPhysics:
    """Fixed-step simulation of the full SAM model with winches from a :class:`WinchBackend`.

    Args:
        winches: source of the actual cable lengths; default: frozen at the lengths of
            ``cfg.platform.nominal_position``.
        model: the full model (default ``load_full_model()``); the simulator works on a copy.
        params: step, damping, torque limits.
        q_arm: initial arm configuration (7,) [rad] (default ``cfg.arm.home_position``).
        pendulum: initial pendulum angles (4,) crane roll, pitch, hook roll, pitch [rad];
            default: the static equilibrium of the initial arm configuration.
    """

    def __init__(self, winches: WinchBackend | None = None, *, model: SamModel | None = None,
                 params: PhysicsParams | None = None, q_arm: np.ndarray | None = None,
                 pendulum: np.ndarray | None = None) -> None:
        sm = model if model is not None else load_full_model()
        if len(sm.pendulum_idx) != 4:
            raise SimConfigError('model', sm.urdf_path.name, 'the full model (load_full_model())')
        self.sam_model = sm
        self.cfg = sm.config
        self.model = pin.Model(sm.model)  # private copy: payloads change its inertias
        self.data = self.model.createData()
        self._scratch = self.model.createData()  # for queries that must not touch self.data
        self.params = (params or PhysicsParams()).resolved(self.cfg)
        self.dt = self.params.dt
        self.rigging = Rigging.from_config(self.cfg)
        self.pend_idx = np.asarray(sm.pendulum_idx, dtype=int)
        self.plat_idx = np.asarray(sm.platform_idx, dtype=int)
        self.arm_idx = np.asarray(sm.arm_idx, dtype=int)
        self.u_idx = np.concatenate([self.pend_idx, self.arm_idx])
        # position of the arm coordinates inside u (for the reference partitioned solve)
        self._u_arm = np.arange(len(self.pend_idx), len(self.u_idx))
        nv = self.model.nv
        self._damping = np.zeros(len(self.u_idx))
        self._damping[:2] = self.params.crane_damping
        self._damping[2:4] = self.params.hook_damping
        self._aba_model = pin.Model(self.model)  # same bodies, armature for the prescribed rows
        self._aba_data = self._aba_model.createData()
        self._tau_full = np.zeros(nv)
        self._update_aba_armature()
        self._tau_max = self.params.torque_limit
        self._tau_min = -self._tau_max
        # Arm end stops (module doc): gains per joint from its armature, a lower bound of the
        # joint's inertia, so that the explicit spring-damper stays well inside the integrator's
        # stability limits (omega dt = sqrt(0.1), D dt / I = 0.5) at any dt: critically damped-ish.
        self._q_limit = np.asarray(self.cfg.arm.position_limit, dtype=float)
        inertia = np.maximum(np.asarray(self.model.armature)[self.arm_idx], 1e-3)
        self.joint_stop_stiffness = JOINT_STOP_STIFFNESS * inertia / self.dt ** 2  #: [N m/rad] per joint
        self.joint_stop_damping = JOINT_STOP_DAMPING * inertia / self.dt  #: [N m s/rad] per joint
        self.tau_stop = np.zeros(7)  #: end-stop torques of the last step [N m] (0 inside the limits)
        self.stop_steps = 0  #: steps in which an arm joint was beyond a position limit
        self._sel_arm = np.zeros((len(self.u_idx), 7))  # arm torques into the u rows
        self._sel_arm[self._u_arm, np.arange(7)] = 1.0
        self.ee_frame = sm.ee_frame
        self.platform_frame = sm.platform_frame
        self._hook_joint = self.model.getJointId('hook_roll')  # subtree = rigging + platform + arm
        self._rigging_joint = self.model.getJointId('hook_pitch')  # its frame is `rigging` (at A)
        self._ee_joint = self.model.frames[self.ee_frame].parentJoint
        self._ee_inertia0 = self.model.inertias[self._ee_joint].copy()
        self.payload_mass = 0.0
        self._wrench = np.zeros(6)
        self.winches: WinchBackend = winches if winches is not None else FrozenWinches(
            self.rigging.ik(self.cfg.platform.nominal_position).lengths)
        # state
        self.q = pin.neutral(self.model)
        self.v = np.zeros(nv)
        self.a = np.zeros(nv)  #: accelerations of the last step [SI]
        self.tau_arm = np.zeros(7)  #: torques applied in the last step (after clamping) [N m]
        self.steps = 0
        self._lengths = np.array(self.winches.cable_lengths(), dtype=float)
        self.q[self.plat_idx] = self._fk(self._lengths, None)
        self.q[self.arm_idx] = _as_vector('q_arm', self.cfg.arm.home_position if q_arm is None else q_arm, 7)
        self.q[self.pend_idx] = (self.equilibrium_pendulum() if pendulum is None
                                 else _as_vector('pendulum', pendulum, 4))
        self.fk_failures = 0  #: steps where the lengths had no FK solution (platform held)

    # ------------------------------------------------------------------ state access
    @property
    def t(self) -> float:
        """Simulation time [s] (steps × dt, no accumulated round-off)."""
        return self.steps * self.dt

    @property
    def q_arm(self) -> np.ndarray:
        return self.q[self.arm_idx]

    @property
    def v_arm(self) -> np.ndarray:
        return self.v[self.arm_idx]

    @property
    def x_p(self) -> np.ndarray:
        """Platform translation in the rigging frame = FK(actual lengths) [m]."""
        return self.q[self.plat_idx]

    @property
    def cable_lengths(self) -> np.ndarray:
        return self._lengths

    def _fk(self, lengths: np.ndarray, fallback: np.ndarray | None) -> np.ndarray:
        try:
            return self.rigging.fk(lengths)
        except NoIntersectionError:
            if fallback is None:
                raise
            # physically impossible lengths (a broken emulator): keep the platform where it was
            self.fk_failures += 1
            return fallback

    # ------------------------------------------------------------------ inputs
    def set_damping(self, crane_damping: float, hook_damping: float) -> None:
        """Change the pendulum damping [N m s/rad] (>= 0) at run time."""
        for name, val in (('crane_damping', crane_damping), ('hook_damping', hook_damping)):
            if not (np.isfinite(val) and val >= 0.0):
                raise SimConfigError(name, val, 'a finite damping >= 0 N m s/rad')
        self._damping[:2] = crane_damping
        self._damping[2:4] = hook_damping
        self._update_aba_armature()

    def _update_aba_armature(self) -> None:
        arm = np.array(self.model.armature, dtype=float)
        arm[self.plat_idx] = PRESCRIBED_ARMATURE
        arm[self.pend_idx] += self._damping[:4] * self.dt
        self._aba_model.armature = arm

    def set_external_wrench(self, wrench: np.ndarray) -> None:
        """External wrench at the EE origin (6,) [N, N m]: force then torque, axes of ``world``."""
        self._wrench = _as_vector('wrench', wrench, 6).copy()

    def add_payload(self, mass: float, com_ee: np.ndarray | None = None) -> None:
        """Attach a point payload of ``mass`` [kg] at ``com_ee`` (3,) [m] in frame ``ee`` (gripped)."""
        m = float(mass)
        if not (np.isfinite(m) and m >= 0.0):
            raise SimInputError('payload mass', m, 'a finite mass >= 0 kg')
        c = np.zeros(3) if com_ee is None else _as_vector('payload com', com_ee, 3)
        placement = self.model.frames[self.ee_frame].placement
        lever = placement.rotation @ c + placement.translation
        inertia = self.model.inertias[self._ee_joint] + pin.Inertia(m, lever, np.eye(3) * 1e-6 * m)
        self.model.inertias[self._ee_joint] = inertia
        self._aba_model.inertias[self._ee_joint] = inertia.copy()
        self.payload_mass += m

    def remove_payload(self) -> None:
        """Drop every payload (restores the gripper-only EE inertia)."""
        self.model.inertias[self._ee_joint] = self._ee_inertia0.copy()
        self._aba_model.inertias[self._ee_joint] = self._ee_inertia0.copy()
        self.payload_mass = 0.0

    # ------------------------------------------------------------------ dynamics
    def step(self, tau_arm: np.ndarray) -> None:
        """Advance one step ``dt`` with the arm torques ``tau_arm`` (7,) [N m] (clamped to the limits).

        Raises:
            SimInputError: ``tau_arm`` is not 7 finite numbers (state unchanged).
            SimDivergedError: the accelerations are not finite (state unchanged).
        """
        tau = np.asarray(tau_arm, dtype=float)
        if tau.shape != (7,) or not np.isfinite(tau).all():
            raise SimInputError('tau_arm', tau, '7 finite torques [N m]')
        dt = self.dt
        q, v = self.q, self.v
        pi, ui = self.plat_idx, self.u_idx
        # prescribed platform motion over [t, t + dt] (consistent differentiation, module doc)
        self.winches.advance(dt)
        lengths = self.winches.cable_lengths()
        xp = q[pi]
        if lengths.tobytes() == self._lengths.tobytes():  # brakes on: skip the FK (hot path)
            xp_next = xp
        else:
            lengths = np.array(lengths, dtype=float)
            xp_next = self._fk(lengths, xp)
        vp_next = (xp_next - xp) * (1.0 / dt)
        ap = (vp_next - v[pi]) * (1.0 / dt)
        tau_c = np.minimum(np.maximum(tau, self._tau_min), self._tau_max)
        # Partitioned dynamics by one ABA on the model whose platform joints carry a huge
        # armature K and the force K q̈_p: their rows force q̈_p (to 1e-12 relative), the other
        # rows are M_uu q̈_u = τ_u − h_u − M_up q̈_p (see partitioned_accelerations()). The
        # pendulum armature holds dt·C: the damping acts on v_{k+1}.
        f = self._tau_full
        f[self.arm_idx] = tau_c
        if self.params.joint_limits:
            qa = q[self.arm_idx]
            if (np.abs(qa) > self._q_limit).any():
                f[self.arm_idx] += self._end_stop(qa, v[self.arm_idx])
            elif self.tau_stop.any():
                self.tau_stop = np.zeros(7)
        f[self.pend_idx] = -self._damping[:4] * v[self.pend_idx]
        f[pi] = PRESCRIBED_ARMATURE * ap
        if self._wrench.any():
            f += self._wrench_torques()
        a = pin.aba(self._aba_model, self._aba_data, q, v, f)
        a[pi] = ap
        if not np.isfinite(a).all():
            raise SimDivergedError(self.t, q.copy(), v.copy())
        a_u = a[ui]
        v_u = v[ui] + dt * a_u
        v[ui] = v_u
        q[ui] += dt * v_u
        v[pi] = vp_next
        q[pi] = xp_next
        self.a = a.copy()
        self.tau_arm = tau_c
        self._lengths = lengths
        self.steps += 1

    def _end_stop(self, qa: np.ndarray, va: np.ndarray) -> np.ndarray:
        """Torques (7,) [N m] of the arm's end stops: spring-damper on the penetration beyond
        ``arm.position_limit``, pushing only (a stop never pulls the joint back in)."""
        lim = self._q_limit
        pen = np.where(qa > lim, qa - lim, np.where(qa < -lim, qa + lim, 0.0))
        inside = pen == 0.0
        t = -self.joint_stop_stiffness * pen - self.joint_stop_damping * va
        t = np.where(pen > 0.0, np.minimum(t, 0.0), np.maximum(t, 0.0))
        t[inside] = 0.0
        self.tau_stop = t
        self.stop_steps += 1
        return t

    def partitioned_accelerations(self, tau_arm: np.ndarray, a_p: np.ndarray) -> np.ndarray:
        """Reference (textbook) solution of the step's dynamics at the current state [SI].

        ``M_uu q̈_u = τ_u − h_u − M_up q̈_p − C v_u`` (damping at v_k+1: ``M_uu + dt C``) from one
        ``rnea`` + one ``crba`` + an 11×11 solve; :meth:`step` gets the same from one ABA.
        """
        model, data, q, v = self.model, self._scratch, self.q, self.v
        a = np.zeros(model.nv)
        a[self.plat_idx] = _as_vector('a_p', a_p, 3)
        b = pin.rnea(model, data, q, v, a)  # h + M_·p q̈_p
        M = pin.crba(model, data, q)
        M = np.triu(M) + np.triu(M, 1).T
        ui = self.u_idx
        Muu = M[np.ix_(ui, ui)] + np.diag(self._damping * self.dt)
        tau = np.clip(_as_vector('tau_arm', tau_arm, 7), self._tau_min, self._tau_max)
        rhs = self._sel_arm @ tau - b[ui] - self._damping * v[ui]
        if self._wrench.any():
            rhs += self._wrench_torques()[ui]
        a[ui] = np.linalg.solve(Muu, rhs)
        return a

    def _wrench_torques(self) -> np.ndarray:
        J = pin.computeFrameJacobian(self.model, self.data, self.q, self.ee_frame, pin.LOCAL_WORLD_ALIGNED)
        return J.T @ self._wrench

    # ------------------------------------------------------------------ derived quantities
    def gravity_torque(self) -> np.ndarray:
        """Arm joint torques (7,) [N m] that hold the arm against gravity at the current q."""
        g = pin.computeGeneralizedGravity(self.model, self.data, self.q)
        return g[self.arm_idx].copy()

    def hold_torque(self, q_hold: np.ndarray, stiffness: np.ndarray | float,
                    damping: np.ndarray | float) -> np.ndarray:
        """Gravity compensation + joint impedance around ``q_hold`` (the LWR's own hold) [N m]."""
        return (self.gravity_torque() + np.asarray(stiffness) * (np.asarray(q_hold) - self.q_arm)
                - np.asarray(damping) * self.v_arm)

    def energy(self) -> float:
        """Total mechanical energy ½ vᵀ M v + V [J] at the current state (armature included)."""
        M = pin.crba(self.model, self.data, self.q)
        M = np.triu(M) + np.triu(M, 1).T
        return float(0.5 * self.v @ M @ self.v + pin.computePotentialEnergy(self.model, self.data, self.q))

    def _suspended_com(self, data: pin.Data, q: np.ndarray) -> np.ndarray:
        # total COM minus the bodies above A (chain and hook mass): Pinocchio's subtree COMs
        # are not used because their frame convention differs between versions
        pin.centerOfMass(self.model, data, q, False)
        first = data.com[0] * data.mass[0]
        for j in range(1, self._hook_joint):
            inertia = self.model.inertias[j]
            first = first - inertia.mass * data.oMi[j].act(inertia.lever)
        return first / self.suspended_mass()

    def suspended_mass(self) -> float:
        """Mass of platform + arm + payload [kg]."""
        return float(sum(self.model.inertias[j].mass for j in range(self._hook_joint, self.model.njoints)))

    def suspended_com(self) -> np.ndarray:
        """COM of the suspended body (platform + arm + payload) in ``world`` [m]."""
        return self._suspended_com(self.data, self.q)

    def com_in_rigging(self, q_arm: np.ndarray | None = None, x_p: np.ndarray | None = None) -> np.ndarray:
        """COM of platform + arm + payload relative to A, in frame ``rigging`` [m].

        Independent of the pendulum angles (the body below A is rigid for a given q_arm, x_p).
        """
        q = self.q.copy()
        q[self.pend_idx] = 0.0
        if q_arm is not None:
            q[self.arm_idx] = _as_vector('q_arm', q_arm, 7)
        if x_p is not None:
            q[self.plat_idx] = _as_vector('x_p', x_p, 3)
        data = self._scratch
        com = self._suspended_com(data, q)  # runs the forward kinematics too
        oMa = data.oMi[self._rigging_joint]
        return oMa.rotation.T @ (com - oMa.translation)

    def com_summary(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """Cheap per-step metrics (one COM pass): suspended COM [m] in ``world``, A [m], COM − A in
        frame ``rigging`` [m], platform tilt [rad]."""
        d = self._scratch
        com = self._suspended_com(d, self.q)
        oMa = d.oMi[self._rigging_joint]
        rot_p = pin.updateFramePlacement(self.model, d, self.platform_frame).rotation
        tilt = float(np.arccos(min(1.0, max(-1.0, rot_p[2, 2]))))
        return com, oMa.translation.copy(), oMa.rotation.T @ (com - oMa.translation), tilt

    def balanced_platform_position(self, q_arm: np.ndarray | None = None,
                                   height: float | None = None) -> np.ndarray:
        """Platform position x_p [m] that puts the suspended COM under A with the platform level.

        The COM moves rigidly with the platform, so x_p = x_p0 − (d_x, d_y, 0) for the A→COM
        offset d at any x_p0 of the given ``height`` (z_c, default the nominal one).
        """
        x0 = np.array(self.cfg.platform.nominal_position, dtype=float)
        if height is not None:
            x0[2] = float(height)
        d = self.com_in_rigging(q_arm, x0)
        return x0 - np.array([d[0], d[1], 0.0])

    def equilibrium_pendulum(self, q_arm: np.ndarray | None = None, x_p: np.ndarray | None = None) -> np.ndarray:
        """Static equilibrium angles (4,) [rad]: chain vertical, COM of the suspended body under A.

        hook R = R_x(roll) R_y(pitch) (the joint order of the full model) rotates the
        A→COM vector d of frame ``rigging`` onto −z: pitch = atan2(d_x, −d_z),
        roll = atan2(−d_y, √(d_x² + d_z²)). The hook mass sits at A and the chain is massless,
        so the total COM is then under A and A under O: the crane angles are 0.
        """
        d = self.com_in_rigging(q_arm, x_p)
        pitch = np.arctan2(d[0], -d[2])
        roll = np.arctan2(-d[1], np.hypot(d[0], d[2]))
        return np.array([0.0, 0.0, roll, pitch])

    def _kinematics(self) -> None:
        pin.forwardKinematics(self.model, self.data, self.q, self.v, self.a)
        pin.updateFramePlacements(self.model, self.data)

    def imu(self) -> ImuReading:
        """Perfect IMU at the platform centre C (orientation in ``world``; rates, specific force in ``platform``)."""
        self._kinematics()
        oMp = self.data.oMf[self.platform_frame]
        vel = pin.getFrameVelocity(self.model, self.data, self.platform_frame, pin.LOCAL)
        acc = pin.getFrameClassicalAcceleration(self.model, self.data, self.platform_frame, pin.LOCAL)
        g_local = oMp.rotation.T @ self.model.gravity.linear
        return ImuReading(_quat(oMp.rotation), vel.angular.copy(), acc.linear - g_local)

    def platform_tilt(self) -> float:
        """Angle between the platform z axis and the world vertical [rad]."""
        pin.forwardKinematics(self.model, self.data, self.q)
        pin.updateFramePlacements(self.model, self.data)
        return float(np.arccos(np.clip(self.data.oMf[self.platform_frame].rotation[2, 2], -1.0, 1.0)))

    def ground_truth(self) -> GroundTruth:
        """Every field of ``sam_msgs/SimGroundTruth`` at the current state."""
        self._kinematics()
        d = self.data
        oMp = d.oMf[self.platform_frame]
        oMe = d.oMf[self.ee_frame]
        hook = d.oMi[self._hook_joint].translation.copy()
        com = self._suspended_com(d, self.q)
        return GroundTruth(
            t=self.t,
            platform_position=oMp.translation.copy(), platform_quaternion=_quat(oMp.rotation),
            hook_position=hook, ee_position=oMe.translation.copy(), ee_quaternion=_quat(oMe.rotation),
            crane_angles=self.q[self.pend_idx[:2]].copy(), hook_angles=self.q[self.pend_idx[2:]].copy(),
            platform_tilt=float(np.arccos(np.clip(oMp.rotation[2, 2], -1.0, 1.0))),
            com=com, com_offset_hook=com - hook, cable_lengths=self._lengths.copy(),
            platform_translation=self.x_p.copy(), energy=self.energy())
