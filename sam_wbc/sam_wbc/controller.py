r"""The whole-body controller step: reduced model + tasks + hierarchy + admittance coupling.

Plant (docs/design.md §7, the seed paper's Fig. 4). The platform is not torque driven: the winches make
it follow the admittance reference, so with ``x_p := x_p^des``

    (P)  M_v xdd_p + D_v xd_p = tau_p                            (sam_admittance, M_v = M_adm)
    (A)  M_ap xdd_p + M_aa qdd + h_a(gamma, gammad) = tau_m      (the torque-controlled arm)

with ``M = [[M_pp, M_pa], [M_ap, M_aa]]`` and ``h = C gammad + g`` of the reduced model. The
platform joints are pure translations, so ``M`` does not depend on ``x_p``, ``M_pp = m I`` is
constant and ``M_aa(q)`` is the inertia of the arm on a fixed base. Split
``h_a(gamma, gammad) = h_a^0(q, qd) + c_a(q, qd, xd_p)`` where ``h_a^0 = C_0(q, qd) qd + g_a(q)``
is the fixed-base arm's own Coriolis/centrifugal + gravity term and ``c_a`` collects every term
containing a platform velocity (terms quadratic in ``xd_p`` vanish because ``M_pp`` is
constant).

Coupling compensation (Dietrich et al. 2016, Auton. Robots 40, admittance-driven mobile base;
the seed paper's eq. 12). The admittance replaces the platform row of the model by (P), so the
model's own coupling no longer holds; the arm instead feels the platform's motion through
``M_ap xdd_p + c_a``. Commanding

    tau_m = tau~_a + M_ap xdd_p + c_a
          = tau~_a - g_a + RNEA(gamma, gammad, [xdd_p; 0])_a - C_0(q, qd) qd

turns (A) into ``M_aa qdd + C_0 qd + g_a = tau~_a``. The step evaluates the compensation in
closed form. The platform only translates, so its generalized momentum is the system's linear
momentum: ``M_pa = m J_com,a`` (``m`` the total mass), and ``c_a = 0`` (the terms
``m dJ_com,a^T xd_p`` and ``-d/dq (m xd_p^T J_com,a qd)`` cancel, the COM Hessian being
symmetric: Galilean invariance); uniform gravity acts through the COM, ``g_a = -m J_com,a^T g``.
Hence ``RNEA(gamma, gammad, [xdd_p; 0])_a - C_0 qd = M_ap xdd_p + g_a = m J_com,a^T (xdd_p - g)``,
equal to round-off (the regression test checks it against the RNEA form) and without a
Pinocchio pass. Together with (P) the closed loop is the
mechanical system

    M~ gammadd + C~ gammad + D~ gammad + g~ = tau~,
    M~ = diag(M_v, M_aa), C~ = diag(0, C_0), D~ = diag(D_v, 0), g~ = [0; g_a]

with ``dM~ = C~ + C~^T`` (``C_0`` is the arm's Christoffel matrix). The hierarchy is designed on
exactly this system: ``J_bar``, ``Lambda``, ``mu`` use ``M~`` and ``C~`` (the task Jacobians are
the true kinematics), and ``tau~ = g~ + tau_mu + J_bar^T F``. So the closed loop is the designed
one, ``Lambda_i dv_i + mu_ii v_i + [J_bar^-T D~ J_bar^-1 v]_i = F_i``: decoupled tasks plus the
admittance's passive damping. ``tau_p = tau~_p`` is the task part only (``g~_p = 0``: the cables
carry the weight). ``xdd_p`` is the admittance's own acceleration ``M_v^-1 (tau_p - D_v xd_p)``
evaluated in the same step for the ``tau_p`` being sent (both nodes use M_adm, D_adm of sam.yaml),
instead of the published ``xdd_p^des`` of the previous cycle.

"Winches off" (COM task disabled): the platform is locked, the hierarchy runs on the arm alone
(EE 6D + elbow 1D, square 7x7, ``M~ = M_aa``, ``C~ = C_0``) and ``tau_p = 0``; the compensation
then uses the reference's ``xd_p``, ``xdd_p`` (zero when the winches are really off, and the
term vanishes).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import pinocchio as pin

from sam_description.model import SamModel, load_reduced_model

from .config import WbcConfig
from .errors import InputShapeError, NonFiniteInputError, QuaternionNormError, WorkspaceError
from .hierarchy import Decoupler, Decoupling, HierarchyError, smallest_singular_value, task_layout
from .kinematics import Kinematics, RobotState
from .tasks import ComTask, EePoseTask, JointDampingTask

_minverse = pin.computeMinverse
_coriolis_matrix = pin.computeCoriolisMatrix

_FLOAT = np.dtype(float)

#: Arm joint carrying the damping task (joint 3, the elbow roll of the LWR), 0-based in q.
ELBOW_JOINT = 2


@dataclass
class ClosedLoopTerms:
    """What the hierarchy is computed from (frame ``hook``): see the module doc."""

    J: np.ndarray  #: stacked task Jacobians, priority order
    J_dot: np.ndarray  #: their time derivatives
    M_inv: np.ndarray  #: inverse of M~ = diag(M_adm, M_aa) (or M_aa with the platform locked)
    C: np.ndarray  #: C~ = diag(0, C_0) (or C_0), with dM~ = C~ + C~^T


class CheckedTarget(NamedTuple):
    """An accepted EE target (frame ``hook``): see :meth:`WholeBodyController.check_target`."""

    position: np.ndarray  #: (3,) [m], on the reach sphere if ``projected``
    rotation: np.ndarray  #: (3, 3) hook <- ee
    projected: bool  #: the requested position was beyond ``ee_max_reach`` and was projected
    distance: float  #: requested distance from the shoulder [m] (NaN if not checked)


@dataclass(slots=True)
class WbcOutput:
    """One control step's result (frame ``hook``, SI units)."""

    arm_torque: np.ndarray  #: (7,) tau_m [N m], clipped to the torque limits
    platform_force: np.ndarray  #: (3,) tau_p for the admittance [N]
    platform_acceleration: np.ndarray  #: (3,) xdd_p the admittance will apply [m/s^2]
    ee_position: np.ndarray  #: (3,) [m]
    ee_rotation: np.ndarray  #: (3, 3)
    com: np.ndarray  #: (3,) [m]
    com_target: np.ndarray  #: (3,) [m]
    saturated: bool  #: a joint torque hit its limit
    sigma_min: float  #: smallest singular value of J_bar (NaN unless asked for)
    holding: bool  #: targets frozen at a measured pose (start-up or hold())
    decoupling: Decoupling = field(repr=False)
    state: RobotState = field(repr=False)
    #: EE error terms (p_1 as floats, error quaternion) until :attr:`ee_error` forms the array
    _ee_error: tuple | np.ndarray = field(repr=False)
    _F: np.ndarray = field(repr=False)  #: the stacked task forces [F_1; F_2; F_3] (F_2 only with the COM task)
    _com_error: np.ndarray = field(repr=False)  #: (3,) COM error [m]

    # the task forces and the decoupling's figures, as views of the arrays the step made
    @property
    def ee_force(self) -> np.ndarray:
        """(6,) F_1 [N, N m]."""
        return self._F[:6]

    @property
    def com_force(self) -> np.ndarray:
        """(3,) F_2 [N] (0 when the COM task is off)."""
        return self._F[6:9] if self._F.shape[0] == 10 else np.zeros(3)

    @property
    def elbow_force(self) -> float:
        """F_3 [N m]."""
        return float(self._F[-1])

    @property
    def com_error(self) -> np.ndarray:
        """(3,) [m]."""
        return self._com_error

    @property
    def min_pivot(self) -> float:
        """Smallest Cholesky pivot of J M~^-1 J^T."""
        return self.decoupling.min_pivot

    @property
    def damping(self) -> float:
        """Regularisation added (0 = exact decoupling)."""
        return self.decoupling.damping

    @property
    def ee_error(self) -> np.ndarray:
        """(6,) EE error: position [m], rotation vector [rad] (for reporting; formed on first access)."""
        e = self._ee_error
        if type(e) is tuple:
            p_ee, quaternion = e
            e = np.array((*p_ee[:3], *EePoseTask.rotation_vector(quaternion)))
            self._ee_error = e
        return e


class WholeBodyController:
    """The paper's hierarchical impedance WBC on the reduced model, with admittance coupling.

    Args:
        config: gains and switches (default :meth:`WbcConfig.from_description`).
        sam: reduced model (default :func:`load_reduced_model`).
    """

    def __init__(self, config: WbcConfig | None = None, sam: SamModel | None = None) -> None:
        self.sam = sam if sam is not None else load_reduced_model()
        self.config = config if config is not None else WbcConfig.from_description(self.sam.config)
        self.model = self.sam.model
        self.kin = Kinematics(self.sam)
        self.pidx, self.aidx = self.sam.platform_idx, self.sam.arm_idx
        if not (np.array_equal(self.pidx, [0, 1, 2]) and np.array_equal(self.aidx, np.arange(3, 10))):
            msg = f'expected gamma = [x_p; q]: platform {self.pidx}, arm {self.aidx}'
            raise ValueError(msg)
        # The fixed-base arm (platform joints locked): M_aa, C_0, g_a and M_aa^-1 directly.
        locked = [self.model.getJointId(n) for n in ('platform_x', 'platform_y', 'platform_z')]
        self.arm = pin.buildReducedModel(self.model, locked, pin.neutral(self.model))
        self.arm.armature = self.model.armature[self.aidx].copy()
        self.arm_data = self.arm.createData()
        self._lower7 = np.tril(np.ones((7, 7), dtype=bool), -1)
        self._minv_is_full = _minverse_fills_both_triangles(self.arm, self.arm_data)
        self.ee_task = EePoseTask(self.config.ee_stiffness, self.config.ee_damping)
        self.com_task = ComTask(self.config.com_stiffness, self.config.com_damping,
                                self.config.com_target_xy, self.config.com_height)
        self.elbow_task = JointDampingTask(self.config.elbow_stiffness, self.config.elbow_damping,
                                           index=3 + ELBOW_JOINT, nv=10)
        self.layout_full = task_layout((6, 3, 1))
        self.layout_locked = task_layout((6, 1))
        # Preallocated model of the closed loop (M~^-1, C~) and the task stacks (the decouplers'
        # workspaces): only the state-dependent blocks are written per step. The elbow rows are
        # constant (J: a unit row, dJ: zero).
        self._Minv = np.zeros((10, 10))
        self._Minv[:3, :3] = np.diag(1.0 / self.config.admittance_mass)
        self._C = np.zeros((10, 10))
        self._Minv_arm = np.zeros((7, 7))
        self._dec_full = Decoupler(self.layout_full)
        self._dec_full.J[9] = self.elbow_task.J[0]
        self._dec_locked = Decoupler(self.layout_locked)
        self._dec_locked.J[6] = self.elbow_task.J[0, 3:]
        # views of the blocks written per step
        self._Minv_aa, self._C_aa = self._Minv[3:, 3:], self._C[3:, 3:]
        dec = self._dec_full
        self._ee_rows, self._ee_dot_rows = dec.J[:6], dec.J_dot[:6]
        self._com_rows, self._com_dot_rows = dec.J[6:9], dec.J_dot[6:9]
        # the coupling compensation m J_com,a^T c as J_a^T e with e = m c in the COM rows: J_a^T
        # (the arm columns of the stack, rows 3: of J^T) is contiguous where J_com,a is a strided
        # view, which makes the product cheaper
        self._J_T_arm, self._e_com = dec.J_T[3:], np.zeros(10)
        dec = self._dec_locked
        self._ee_rows_locked, self._ee_dot_rows_locked = dec.J[:6], dec.J_dot[:6]
        self._gravity = tuple(self.model.gravity.linear.tolist())
        self._cache_config(self.config)
        self._has_target = False
        self._hold_requested = True
        # the EE target's twist (set_ee_target_velocity) and the stacked task velocities it asks,
        # [xd_1; 0] (the COM target's own motion is a slow ramp and the elbow task rests)
        self._xd_ee = np.zeros(6)
        self._xd_moving = False
        self._xd_full, self._xd_locked = np.zeros(10), np.zeros(7)
        self._started = False
        self._restart_com_ramp = False
        self._com_enabled = self.config.com_task_enabled
        self._stack_gains()

    def reconfigure(self, config: WbcConfig) -> None:
        """Apply new gains/switches (validated config) without touching the targets."""
        self.config = config
        for task, k, d in ((self.ee_task, config.ee_stiffness, config.ee_damping),
                           (self.com_task, config.com_stiffness, config.com_damping),
                           (self.elbow_task, [config.elbow_stiffness], [config.elbow_damping])):
            task.stiffness[:] = k
            task.damping[:] = d
        was_enabled = self._com_enabled
        self.com_task.set_goal(config.com_target_xy, config.com_height)
        if config.com_task_enabled and not was_enabled and self._started:
            self._restart_com_ramp = True  # winches back on: ramp from wherever the COM is now
        self._com_enabled = config.com_task_enabled
        self._Minv[:3, :3] = np.diag(1.0 / config.admittance_mass)
        self._cache_config(config)
        self._stack_gains()

    def _cache_config(self, config: WbcConfig) -> None:
        """Per-step constants of ``config`` as Python floats (xdd_p, the saturation check)."""
        self._inv_mv = 1.0 / config.admittance_mass
        self._adm_inv_mass = tuple(self._inv_mv.tolist())
        self._adm_damping = tuple(config.admittance_damping.tolist())
        self._torque_limit = tuple(config.torque_limit.tolist())

    def _stack_gains(self) -> None:
        """Task gains stacked in priority order (full stack and locked-platform stack)."""
        ee, com, el = self.ee_task, self.com_task, self.elbow_task
        self._K_full = np.concatenate((ee.stiffness, com.stiffness, el.stiffness))
        self._D_full = np.concatenate((ee.damping, com.damping, el.damping))
        self._K_locked = np.concatenate((ee.stiffness, el.stiffness))
        self._D_locked = np.concatenate((ee.damping, el.damping))
        # F = -K p - D v as (-K) p + (-D) v: the same numbers, two operations fewer
        self._neg_K_full, self._neg_D_full = -self._K_full, -self._D_full
        self._neg_K_locked, self._neg_D_locked = -self._K_locked, -self._D_locked

    # ------------------------------------------------------------------ targets
    @property
    def tasks_enabled(self) -> list[str]:
        names = [self.ee_task.name]
        if self.config.com_task_enabled:
            names.append(self.com_task.name)
        names.append(self.elbow_task.name)
        return names

    @property
    def holding(self) -> bool:
        return not self._has_target

    def set_ee_target(self, position: np.ndarray, rotation: np.ndarray,
                      velocity: np.ndarray | None = None) -> None:
        """New EE target (position [m], rotation hook <- ee); ends a hold.

        ``velocity``: the target's own twist (6,) in ``hook``, [linear [m/s]; angular [rad/s]]
        (``sam_wbc.target_velocity`` estimates it from a stamped target stream); None = at rest.
        See :meth:`set_ee_target_velocity`.
        """
        self.ee_task.set_target(position, rotation)
        self.set_ee_target_velocity(velocity)
        self._has_target = True
        self._hold_requested = False

    def set_ee_target_velocity(self, velocity: np.ndarray | None) -> None:
        """The EE target's twist (6,) [m/s; rad/s] in ``hook``; None = at rest.

        With ``config.target_velocity_feedforward`` the tasks track it (Dietrich & Ott 2019):
        the EE task damps ``v_1 - xd_1``, and the COM task damps its extended velocity against
        the one the EE's motion makes, ``-J_com M~^-1 J_1^T Lambda_1 xd_1`` (:meth:`Decoupling.
        extended_velocity`). Without it the COM lags a moving EE by ``~0.9 v D/K`` (the damping
        resists the COM motion that holds the COM under the hook). Raises NonFiniteInputError on
        NaN/Inf, InputShapeError on a wrong length.
        """
        if velocity is None:
            self._xd_ee[:] = 0.0
            self._xd_moving = False
            return
        v = _vector('target velocity', velocity, 6)
        self._xd_ee[:] = v
        self._xd_moving = bool(np.any(v != 0.0))

    @property
    def ee_target_moving(self) -> bool:
        """Whether the EE target has a non-zero twist (:meth:`set_ee_target_velocity`)."""
        return self._xd_moving

    @property
    def ee_target_velocity(self) -> np.ndarray:
        """The EE target twist (6,) the tasks track (zero: at rest); a copy."""
        return self._xd_ee.copy()

    def request_hold(self) -> None:
        """Freeze the EE target at the pose measured at the next step (``~/hold``), at rest."""
        self.set_ee_target_velocity(None)
        self._hold_requested = True
        self._has_target = False

    def check_target(self, position: np.ndarray, quaternion_xyzw: np.ndarray,
                     shoulder: np.ndarray | None = None) -> CheckedTarget:
        """Validate a target pose in ``hook``; return it (possibly projected) or raise a WbcInputError.

        Rejects NaN/Inf, a quaternion whose norm is off by more than ``quaternion_tolerance`` and
        positions outside the EE box (a gross error: wrong frame or units). A position inside the
        box but farther than ``ee_max_reach`` from ``shoulder`` (if given) is *projected* onto that
        sphere (``projected`` is set, ``distance`` is the requested distance): a streamed path that
        grazes the reach limit then slides along it instead of freezing and jumping back.
        """
        p = _vector('target position', position, 3)
        qv = _vector('target quaternion', quaternion_xyzw, 4)
        norm = float(np.linalg.norm(qv))
        if abs(norm - 1.0) > self.config.quaternion_tolerance:
            raise QuaternionNormError(norm, self.config.quaternion_tolerance)
        lo, hi = self.config.ee_workspace_min, self.config.ee_workspace_max
        if np.any(p < lo) or np.any(p > hi):
            raise WorkspaceError(p, f'outside the box {lo.tolist()} .. {hi.tolist()} m')
        x, y, z, w = qv / norm
        R = pin.Quaternion(w, x, y, z).toRotationMatrix()
        if shoulder is not None:
            d = p - shoulder
            reach = float(np.linalg.norm(d))
            if reach > self.config.ee_max_reach:
                return CheckedTarget(shoulder + d * (self.config.ee_max_reach / reach), R, True, reach)
            return CheckedTarget(p, R, False, reach)
        return CheckedTarget(p, R, False, math.nan)

    # ------------------------------------------------------------------ the step
    def _velocity_error(self, d: Decoupling, xd: np.ndarray, elbow: int) -> np.ndarray:
        """``v - v_d``: the tasks' extended velocities against those of the target's motion.

        ``v_d = L^-1 [xd_1; 0]`` with the elbow row zeroed (the damping task rests: the EE's motion
        asks no self-motion of the arm). At rest (or with the feed-forward off) ``v`` itself.
        """
        if not (self._xd_moving and self.config.target_velocity_feedforward):
            return d.v
        xd[:6] = self._xd_ee
        v_d = d.extended_velocity(xd)
        v_d[elbow] = 0.0
        return d.v - v_d

    def gravity_torque(self, q: np.ndarray) -> np.ndarray:
        """Arm gravity compensation g_a(q) [N m] (the safe hold on stale input)."""
        return pin.computeGeneralizedGravity(self.arm, self.arm_data, np.asarray(q, dtype=float)).copy()

    def _load_terms(self, st: RobotState) -> tuple[Decoupler, np.ndarray, np.ndarray, np.ndarray]:
        """Write the task stack and M~^-1, C~ of ``st`` into the workspace: (decoupler, M~^-1, C~, C_0)."""
        q_a, dq_a = st.gamma[3:], st.gamma_dot[3:]
        # Fixed-base arm: M_aa^-1 and C_0.
        arm, arm_data = self.arm, self.arm_data
        Mi_a = _minverse(arm, arm_data, q_a)
        C_a = _coriolis_matrix(arm, arm_data, q_a, dq_a)
        if self.config.com_task_enabled:
            dec = self._dec_full
            # J = [J_ee; J_com; e_elbow], dJ = [dJ_ee; dJ_com; 0]: the elbow rows are constant
            self._ee_rows[...] = st.J_ee
            self._com_rows[...] = st.J_com
            self._ee_dot_rows[...] = st.J_ee_dot
            self._com_dot_rows[...] = st.J_com_dot
            M_inv, C, M_aa_inv = self._Minv, self._C, self._Minv_aa
            self._C_aa[...] = C_a
        else:
            dec = self._dec_locked
            self._ee_rows_locked[...] = st.J_ee[:, 3:]
            self._ee_dot_rows_locked[...] = st.J_ee_dot[:, 3:]
            M_inv = M_aa_inv = self._Minv_arm
            C = C_a
        M_aa_inv[...] = Mi_a
        if not self._minv_is_full:  # an older Pinocchio fills the upper triangle only
            np.copyto(M_aa_inv, Mi_a.T, where=self._lower7)
        return dec, M_inv, C, C_a

    def closed_loop_terms(self, q: np.ndarray, dq: np.ndarray, x_p: np.ndarray,
                          dx_p: np.ndarray) -> ClosedLoopTerms:
        """Task stack and closed-loop model (M~^-1, C~) the hierarchy uses at this state (copies).

        10 generalized coordinates [x_p; q] with the COM task on, the 7 arm joints with it off.
        """
        st = self.kin.update(np.concatenate((x_p, q)), np.concatenate((dx_p, dq)))
        dec, M_inv, C, _ = self._load_terms(st)
        return ClosedLoopTerms(dec.J.copy(), dec.J_dot.copy(), M_inv.copy(), C.copy())

    def step(self, q: np.ndarray, dq: np.ndarray, x_p: np.ndarray, dx_p: np.ndarray,
             ddx_p: np.ndarray | None = None, *, with_sigma: bool = False, dt: float | None = None) -> WbcOutput:
        """One control step.

        Args:
            q, dq: measured arm joint positions [rad] and velocities [rad/s] (7,).
            x_p, dx_p: platform reference x_p^des [m], xd_p^des [m/s] from the admittance (3,).
            ddx_p: reference acceleration [m/s^2]; used only with the COM task off (locked platform).
            with_sigma: also compute sigma_min of J_bar (a 10x10 symmetric eigenvalue problem).
            dt: time since the previous step [s] (advances the COM target ramp); default
                ``config.control_period_s``.

        Raises:
            InputShapeError: the state does not have 3 + 7 coordinates.
            NonFiniteInputError: NaN/Inf in the state (or a non-finite torque computed from it).
            HierarchyError: the task stack cannot be decoupled even regularised.
        """
        cfg = self.config
        # one fresh array for [x_p; q; dx_p; dq]: the returned state keeps views of it. Without
        # ``dtype=float`` the call is cheaper; integer input is converted after it (rare).
        state = np.concatenate((x_p, q, dx_p, dq))
        if state.dtype != _FLOAT:
            state = state.astype(float)
        if state.shape != (20,) or len(x_p) != 3 or len(q) != 7 or len(dx_p) != 3:
            raise InputShapeError('state [x_p; q; dx_p; dq]', state.size, 20)
        g, gd = state[:10], state[10:]
        st = self.kin.update_owned(g, gd)
        if not self._started or self._hold_requested or self._restart_com_ramp:
            _require_finite(g, gd)  # never latch a target at a NaN state (these steps are rare)
        if not self._started:
            self.com_task.hold_height(st)
            if cfg.com_target_rate_mps > 0.0:
                self.com_task.start_ramp(st)
            self.elbow_task.hold(st)
            self._started = True
        elif self._restart_com_ramp:
            self._restart_com_ramp = False
            if cfg.com_target_rate_mps > 0.0:
                self.com_task.start_ramp(st)
        com_on = cfg.com_task_enabled
        if com_on:
            self.com_task.advance(cfg.control_period_s if dt is None else dt, cfg.com_target_rate_mps)
        if self._hold_requested:
            self.ee_task.set_target(st.ee_position, st.ee_rotation)
            self._hold_requested = False
        dec, M_inv, C, _ = self._load_terms(st)
        # the stacked task error [p_1; p_2; p_3] (p_2 only with the COM task on)
        p_ee, ee_quat = self.ee_task.error_with_quaternion(st)
        p_el = self.elbow_task.error_values(st)
        try:
            if com_on:
                p = np.array(p_ee + self.com_task.error_values(st) + p_el)
                d = dec.decouple(M_inv, C, gd, cfg.pivot_threshold, cfg.regularization)
                # stacked impedance forces F_i = -K_i p_i - D_i (v_i - v_d,i) of the three tasks in one go
                F = self._neg_K_full * p + self._neg_D_full * self._velocity_error(d, self._xd_full, 9)
                p2 = p[6:9]
                tau = d.task_torque(F)  # tau~ = tau_mu + J_bar^T F
                tau_p = tau[:3]
                # xdd_p = M_v^-1 (tau_p - D_v xd_p), per axis (diagonal M_v, D_v)
                t0, t1, t2 = tau_p.tolist()
                (m0, m1, m2), (b0, b1, b2) = self._adm_inv_mass, self._adm_damping
                v0, v1, v2 = gd[:3].tolist()
                a0, a1, a2 = (t0 - b0 * v0) * m0, (t1 - b1 * v1) * m1, (t2 - b2 * v2) * m2
                tau_task_a = tau[3:]
            else:
                p = np.array(p_ee + p_el)
                d = dec.decouple(M_inv, C, gd[3:], cfg.pivot_threshold, cfg.regularization)
                p2 = self.com_task.compute_error(st)
                F = self._neg_K_locked * p + self._neg_D_locked * self._velocity_error(d, self._xd_locked, 6)
                tau_task_a = d.task_torque(F)
                tau_p = np.zeros(3)
                a0, a1, a2 = (0.0, 0.0, 0.0) if ddx_p is None else _vector('ddx_p', ddx_p, 3).tolist()
        except HierarchyError:
            _require_finite(g, gd)  # a NaN state makes J M^-1 J^T "not positive definite": say so
            raise
        # Coupling compensation + gravity: RNEA(gamma, gammad, [xdd_p; 0])_a - C_0 qd
        # = M_ap xdd_p + g_a = m J_com,a^T (xdd_p - g) (module doc: c_a = 0, M_pa = m J_com,a)
        gx, gy, gz = self._gravity
        mass = self.kin.mass
        tau_m = tau_task_a  # a view of this step's fresh tau~: updated in place
        if com_on:  # from the stack this step wrote (see __init__)
            e = self._e_com
            e[6], e[7], e[8] = (a0 - gx) * mass, (a1 - gy) * mass, (a2 - gz) * mass
            tau_m += self._J_T_arm.dot(e)
        else:
            tau_m += np.array(((a0 - gx) * mass, (a1 - gy) * mass, (a2 - gz) * mass)).dot(st.J_com[:, 3:])
        saturated = False
        for t, lim_j in zip(tau_m.tolist(), self._torque_limit):  # 7 and 7 (checked shapes)
            if not -lim_j <= t <= lim_j:  # also true for NaN
                saturated = True
                break
        if saturated:
            lim = cfg.torque_limit
            if not np.isfinite(tau_m).all():  # never command NaN: the caller holds (node: gravity hold)
                raise NonFiniteInputError('arm torque computed from the inputs', tau_m)
            tau_m = np.clip(tau_m, -lim, lim)
        sigma = smallest_singular_value(d.J_bar) if with_sigma else math.nan
        return WbcOutput(tau_m, tau_p, np.array((a0, a1, a2)), st.ee_position, st.ee_rotation, st.com,
                         self.com_task.target.copy(), saturated, sigma, not self._has_target, d, st, (p_ee, ee_quat),
                         F, p2)


def _minverse_fills_both_triangles(arm: pin.Model, arm_data: pin.Data) -> bool:
    """Whether ``computeMinverse`` returns the whole symmetric M^-1 or only its upper triangle.

    Older Pinocchio fills the upper triangle only, which the step must then symmetrise; the 4.1
    this project pins returns the full matrix. Probed once, at a generic configuration, so that
    the step skips the copy only where it is not needed.
    """
    q = np.linspace(0.3, 0.9, arm.nq)
    Mi = _minverse(arm, arm_data, q).copy()
    M = pin.crba(arm, arm_data, q)
    M = np.triu(M) + np.triu(M, 1).T
    return bool(np.array_equal(Mi, Mi.T) and np.allclose(Mi @ M, np.eye(arm.nv), atol=1e-9))


def _require_finite(gamma: np.ndarray, gamma_dot: np.ndarray) -> None:
    """Raise NonFiniteInputError if the state holds NaN/Inf (the slow path of a failed step)."""
    for name, a in (('state [x_p; q]', gamma), ('state [dx_p; dq]', gamma_dot)):
        if not np.isfinite(a).all():
            raise NonFiniteInputError(name, a)


def _vector(name: str, x: object, n: int) -> np.ndarray:
    try:
        a = np.asarray(x, dtype=float).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise InputShapeError(name, -1, n) from exc
    if a.shape != (n,):
        raise InputShapeError(name, a.size, n)
    if not np.all(np.isfinite(a)):
        raise NonFiniteInputError(name, a)
    return a
