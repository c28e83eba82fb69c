"""The controller's tasks, one class each (pink style): error, Jacobian, Jacobian derivative, force.

Every task reads a :class:`~sam_wbc.kinematics.RobotState` (computed once per step) and returns
numpy arrays in frame ``hook``. A task's impedance force is ``F = -K p - D (v - v_d)`` with ``p``
its error, ``v`` the task velocity the hierarchy assigns to it (``J_bar_i qd``, see
:mod:`sam_wbc.hierarchy`) and ``v_d`` that of the target's motion (zero for a target at rest; the
controller forms it, :meth:`sam_wbc.controller.WholeBodyController.set_ee_target_velocity`).

Priorities (docs/design.md §7): 1. :class:`EePoseTask` (6D), 2. :class:`ComTask` (3D),
3. :class:`JointDampingTask` on arm joint 3 (1D), which makes the stack square.
"""

from __future__ import annotations

import abc
import math

import numpy as np
import pinocchio as pin

from .kinematics import RobotState


def quaternion_error(R: np.ndarray, R_target: np.ndarray) -> tuple[np.ndarray, float]:
    """Vector part and scalar part of the error quaternion of ``R R_target^T`` (frame ``hook``).

    The hemisphere with ``eta >= 0`` is chosen, so the error is the short way round. ``2 eps``
    equals ``2 sin(theta/2) axis`` (= the rotation vector to first order).
    """
    c = pin.Quaternion(R @ R_target.T).coeffs()  # x, y, z, w
    if c[3] < 0.0:
        c = -c
    return c[:3], float(c[3])


class Task(abc.ABC):
    """A prioritised impedance task of dimension :attr:`dim` on the reduced model (nv = 10)."""

    name: str = 'task'
    dim: int = 0

    def __init__(self, stiffness: np.ndarray, damping: np.ndarray) -> None:
        self.stiffness = np.broadcast_to(np.asarray(stiffness, dtype=float), (self.dim,)).copy()
        self.damping = np.broadcast_to(np.asarray(damping, dtype=float), (self.dim,)).copy()

    @abc.abstractmethod
    def compute_error(self, state: RobotState) -> np.ndarray:
        """Task error ``p`` (dim,)."""

    @abc.abstractmethod
    def compute_jacobian(self, state: RobotState) -> np.ndarray:
        """Task Jacobian (dim, nv): task velocity = J gamma_dot."""

    @abc.abstractmethod
    def compute_jacobian_derivative(self, state: RobotState) -> np.ndarray:
        """Time derivative of the task Jacobian (dim, nv) along ``state.gamma_dot``."""

    def compute_jdot_qdot(self, state: RobotState) -> np.ndarray:
        """Drift acceleration ``dJ gamma_dot`` (dim,)."""
        return self.compute_jacobian_derivative(state) @ state.gamma_dot

    def error_values(self, state: RobotState) -> tuple[float, ...]:
        """The task error ``p`` as Python floats (the control step stacks all tasks' in one array)."""
        return tuple(self.compute_error(state).tolist())

    def compute_force(self, error: np.ndarray, velocity: np.ndarray) -> np.ndarray:
        """Impedance force ``-K p - D v`` (dim,)."""
        return -self.stiffness * error - self.damping * velocity


class EePoseTask(Task):
    """Task 1: EE pose in ``hook``; error [position [m]; 2 eps [-] of the error quaternion].

    With a diagonal orientation stiffness ``k`` the torque ``-2 k eps`` derives from the
    potential ``4 k (1 - eta)`` (``d eta/dt = -eps . omega / 2``), so the spring is conservative
    and has its only minimum at the target orientation (eta = 1).
    """

    name = 'ee_pose'
    dim = 6

    def __init__(self, stiffness: np.ndarray, damping: np.ndarray) -> None:
        super().__init__(stiffness, damping)
        self.target_position = np.zeros(3)
        self.target_rotation = np.eye(3)
        self._conj_of: np.ndarray | None = None  # the target_rotation _target_conj belongs to
        self._target_conj = (0.0, 0.0, 0.0, 1.0)  # conj(q_d) (x, y, z, w)

    def set_target(self, position: np.ndarray, rotation: np.ndarray) -> None:
        """Target pose: position [m] and rotation matrix hook <- ee."""
        self.target_position = np.array(position, dtype=float)
        self.target_rotation = np.array(rotation, dtype=float)
        self.target_rotation.setflags(write=False)  # replaced, never edited: its quaternion is kept

    def set_target_quaternion(self, position: np.ndarray, quaternion_xyzw: np.ndarray) -> None:
        x, y, z, w = (float(v) for v in quaternion_xyzw)
        self.set_target(position, pin.Quaternion(w, x, y, z).normalized().toRotationMatrix())

    def compute_error(self, state: RobotState) -> np.ndarray:
        return np.array(self.error_with_quaternion(state)[0])

    def error_values(self, state: RobotState) -> tuple[float, ...]:
        return self.error_with_quaternion(state)[0]

    def error_with_quaternion(self, state: RobotState) -> tuple[tuple[float, ...], tuple[float, float, float, float]]:
        """The error (6 floats) and the error quaternion (x, y, z, w) of ``R R_d^T``, ``w >= 0``."""
        Rt = self.target_rotation
        if self._conj_of is not Rt:  # conj(q_d), once per target
            xt, yt, zt, wt = pin.Quaternion(Rt).coeffs().tolist()
            self._target_conj = (-xt, -yt, -zt, wt)
            self._conj_of = Rt
        # quaternion of R R_d^T = q(R) conj(q(R_d)) (Hamilton product; the sign is fixed below)
        x1, y1, z1, w1 = state.ee_quaternion or pin.Quaternion(state.ee_rotation).coeffs().tolist()
        x2, y2, z2, w2 = self._target_conj
        x = w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2
        y = w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2
        z = w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2
        w = w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2
        if w < 0.0:
            x, y, z, w = -x, -y, -z, -w
        p0, p1, p2 = state.ee_position.tolist()
        t0, t1, t2 = self.target_position.tolist()
        return (p0 - t0, p1 - t1, p2 - t2, 2.0 * x, 2.0 * y, 2.0 * z), (x, y, z, w)

    def rotation_vector_error(self, state: RobotState) -> np.ndarray:
        """Orientation error as a rotation vector log(R R_d^T) [rad] (for reporting)."""
        return pin.log3(state.ee_rotation @ self.target_rotation.T)

    @staticmethod
    def rotation_vector(quaternion: tuple[float, float, float, float]) -> tuple[float, float, float]:
        """``log`` of a unit quaternion (x, y, z, w), ``w >= 0``, as a rotation vector [rad].

        The same as :meth:`rotation_vector_error` from the quaternion :meth:`error_with_quaternion` returns
        (angle ``2 atan2(|eps|, eta)`` about ``eps``), without a second matrix product.
        """
        x, y, z, w = quaternion
        s = math.sqrt(x * x + y * y + z * z)
        k = 2.0 * math.atan2(s, w) / s if s > 1e-12 else 2.0  # 2 eps to first order
        return k * x, k * y, k * z

    def compute_jacobian(self, state: RobotState) -> np.ndarray:
        return state.J_ee

    def compute_jacobian_derivative(self, state: RobotState) -> np.ndarray:
        return state.J_ee_dot


class ComTask(Task):
    """Task 2: system COM in ``hook``; goal (x, y) (default 0, 0: under the hook) and height.

    :attr:`goal` is where the COM should end up; :attr:`target` is the set-point the impedance
    pulls towards this step. Without a ramp they are equal. :meth:`start_ramp` puts the target at
    the measured COM and :meth:`advance` moves it towards the goal at a bounded speed, so a
    start-up offset (the arm's pose puts the COM off the hook axis) is removed along a ramp
    instead of as a step. The goal height is NaN until :meth:`hold_height` (called on the first
    step) fixes it at the measured value, unless it was set explicitly.
    """

    name = 'com'
    dim = 3

    def __init__(self, stiffness: np.ndarray, damping: np.ndarray, target_xy: np.ndarray = (0.0, 0.0),
                 height: float = math.nan) -> None:
        super().__init__(stiffness, damping)
        self.goal = np.array([target_xy[0], target_xy[1], height], dtype=float)
        self.target = self.goal.copy()

    def hold_height(self, state: RobotState) -> None:
        if math.isnan(self.goal[2]):
            self.goal[2] = state.com[2]
        if math.isnan(self.target[2]):
            self.target[2] = self.goal[2]

    def set_goal(self, target_xy: np.ndarray, height: float = math.nan) -> None:
        """New goal (x, y [m]; height [m], NaN = keep the current goal height); the target ramps to it."""
        self.goal[:2] = target_xy
        if not math.isnan(height):
            self.goal[2] = height

    def start_ramp(self, state: RobotState) -> None:
        """Put the target at the measured COM (it then moves to the goal with :meth:`advance`)."""
        self.hold_height(state)
        self.target[:] = state.com

    def advance(self, dt: float, rate: float) -> None:
        """Move the target towards the goal by at most ``rate * dt`` [m] (``rate`` 0: jump to it)."""
        goal, target = self.goal.tolist(), self.target.tolist()
        if goal == target:
            return  # arrived (every step after the ramp)
        (g0, g1, g2), (t0, t1, t2) = goal, target
        d0, d1, d2 = g0 - t0, g1 - t1, g2 - t2
        dist = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        step = rate * dt
        if rate <= 0.0 or dist <= step:
            self.target[:] = self.goal
        else:
            k = step / dist
            self.target[:] = (t0 + d0 * k, t1 + d1 * k, t2 + d2 * k)

    def compute_error(self, state: RobotState) -> np.ndarray:
        return state.com - self.target

    def error_values(self, state: RobotState) -> tuple[float, ...]:
        c0, c1, c2 = state.com.tolist()
        t0, t1, t2 = self.target.tolist()
        return c0 - t0, c1 - t1, c2 - t2

    def compute_jacobian(self, state: RobotState) -> np.ndarray:
        return state.J_com

    def compute_jacobian_derivative(self, state: RobotState) -> np.ndarray:
        return state.J_com_dot


class JointDampingTask(Task):
    """Task 3: damping (and optional stiffness) on one joint; error q_j - q_j^d [rad]."""

    name = 'elbow_damping'
    dim = 1

    def __init__(self, stiffness: float, damping: float, index: int, nv: int) -> None:
        super().__init__(np.array([stiffness]), np.array([damping]))
        self.index = index
        self.J = np.zeros((1, nv))
        self.J[0, index] = 1.0
        self.J.setflags(write=False)
        self.J_dot = np.zeros((1, nv))
        self.J_dot.setflags(write=False)
        self.target = math.nan

    def hold(self, state: RobotState) -> None:
        self.target = float(state.gamma[self.index])

    def compute_error(self, state: RobotState) -> np.ndarray:
        if math.isnan(self.target):
            return np.zeros(1)
        return np.array([state.gamma[self.index] - self.target])

    def error_values(self, state: RobotState) -> tuple[float, ...]:
        t = self.target
        return (0.0,) if math.isnan(t) else (float(state.gamma[self.index]) - t,)

    def compute_jacobian(self, state: RobotState) -> np.ndarray:
        return self.J

    def compute_jacobian_derivative(self, state: RobotState) -> np.ndarray:
        return self.J_dot
