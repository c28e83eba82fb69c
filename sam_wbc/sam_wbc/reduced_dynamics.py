"""The arm's dynamics on the admittance-driven platform, for closed-loop tests and benchmarks.

The platform follows the admittance reference exactly (``x_p, xd_p, xdd_p`` are prescribed, as
with ideal winches); the arm obeys the reduced model's arm rows

    M_aa(q) qdd = tau_m - M_ap(q) xdd_p - h_a(gamma, gammad),   h = C gammad + g,

evaluated with the full reduced model (CRBA + RNEA, independent of the controller's code path)
and integrated semi-implicitly (velocity first) at a fixed step. No ROS, no rigging.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from sam_description.model import SamModel, load_reduced_model


class ArmOnAdmittancePlatform:
    """State ``q, dq`` of the arm; the platform motion is an input of every step.

    Args:
        q0: initial arm joint positions [rad] (7,).
        dt: integration step [s].
        sam: reduced model (default :func:`load_reduced_model`).
    """

    def __init__(self, q0: np.ndarray, dt: float = 1e-3, sam: SamModel | None = None) -> None:
        self.sam = sam if sam is not None else load_reduced_model()
        self.model = self.sam.model
        self.data = self.model.createData()
        self.dt = float(dt)
        self.q = np.array(q0, dtype=float)
        self.dq = np.zeros(7)
        self.t = 0.0

    def acceleration(self, tau_m: np.ndarray, x_p: np.ndarray, dx_p: np.ndarray,
                     ddx_p: np.ndarray) -> np.ndarray:
        """Arm joint accelerations [rad/s^2] for torques ``tau_m`` and the given platform motion."""
        gamma = np.concatenate((x_p, self.q))
        gamma_dot = np.concatenate((dx_p, self.dq))
        M = pin.crba(self.model, self.data, gamma)
        M = np.triu(M) + np.triu(M, 1).T
        h = pin.nonLinearEffects(self.model, self.data, gamma, gamma_dot)
        rhs = tau_m - M[3:, :3] @ ddx_p - h[3:]
        return np.linalg.solve(M[3:, 3:], rhs)

    def step(self, tau_m: np.ndarray, x_p: np.ndarray, dx_p: np.ndarray, ddx_p: np.ndarray) -> None:
        qdd = self.acceleration(tau_m, x_p, dx_p, ddx_p)
        self.dq = self.dq + self.dt * qdd
        self.q = self.q + self.dt * self.dq
        self.t += self.dt
