"""One Pinocchio pass per control step: every kinematic quantity the tasks read.

:class:`Kinematics` wraps the reduced model (``gamma = [x_c, y_c, z_c, q_1..q_7]``, root frame
``hook``) and fills a :class:`RobotState`, from one Pinocchio pass, with the EE pose, its Jacobian and Jacobian time
variation (``LOCAL_WORLD_ALIGNED``: linear velocity of the ``ee`` origin and angular velocity,
both in ``hook``), and the system COM with its Jacobian and time variation (from the centroidal
map: ``A_g[:3] = m J_com``, ``dA_g[:3] = m dJ_com``). Tasks never call Pinocchio themselves.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from sam_description.model import SamModel

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
# the per-step Pinocchio calls, bound once
_centroidal_map_time_variation = pin.computeCentroidalMapTimeVariation
_update_frame_placement = pin.updateFramePlacement
_frame_jacobian = pin.getFrameJacobian
_frame_jacobian_time_variation = pin.getFrameJacobianTimeVariation
_se3_to_xyzquat = pin.SE3ToXYZQUAT


@dataclass(slots=True)
class RobotState:
    """Kinematics of the reduced model at one instant (frame ``hook``, SI units)."""

    gamma: np.ndarray  #: (10,) [x_p; q] [m, rad]
    gamma_dot: np.ndarray  #: (10,) [m/s, rad/s]
    ee_position: np.ndarray  #: (3,) [m]
    ee_rotation: np.ndarray  #: (3, 3) hook <- ee
    J_ee: np.ndarray  #: (6, 10) [linear; angular]
    J_ee_dot: np.ndarray  #: (6, 10)
    com: np.ndarray  #: (3,) system COM [m]
    J_com: np.ndarray  #: (3, 10)
    J_com_dot: np.ndarray  #: (3, 10)
    shoulder: np.ndarray  #: (3,) position of arm joint 2 [m] (reach checks)
    #: the EE quaternion hook <- ee (x, y, z, w) of ``ee_rotation`` as floats (empty: not given)
    ee_quaternion: Sequence[float] = ()


class Kinematics:
    """Evaluates :class:`RobotState` for the reduced model (one Data object, no allocation of models).

    One Pinocchio pass: ``computeCentroidalMapTimeVariation`` runs the forward kinematics with
    velocities and fills the joint Jacobians and their time variation as well as ``Ag``, ``dAg``
    and the COM, so the EE frame quantities are read from the same Data.
    """

    def __init__(self, sam: SamModel) -> None:
        self.sam = sam
        self.model = sam.model
        self.data = self.model.createData()
        self.ee_frame = sam.ee_frame
        self.shoulder_joint = self.model.getJointId(sam.config.arm.joint_names[1])
        self.mass = float(sum(inertia.mass for inertia in self.model.inertias))
        self.inv_mass = 1.0 / self.mass
        # 1/m as a 0-d array: NumPy 2 scales an array by a Python float more slowly (the weak-scalar
        # promotion rules) than by an array of its dtype
        self._inv_mass = np.array(self.inv_mass)
        # Views of the Data members read every step (Pinocchio's Data is allocated once and its
        # storage never moves): the per-step accessor calls are then saved. Copied before returning.
        d = self.data
        self._Ag, self._dAg, self._com = d.Ag, d.dAg, d.com[0]
        self._shoulder = d.oMi[self.shoulder_joint].translation

    def update(self, gamma: np.ndarray, gamma_dot: np.ndarray) -> RobotState:
        """Kinematics at (gamma, gamma_dot) (10,) each; the state holds copies of them."""
        return self.update_owned(np.array(gamma, dtype=float), np.array(gamma_dot, dtype=float))

    def update_owned(self, gamma: np.ndarray, gamma_dot: np.ndarray) -> RobotState:
        """:meth:`update` for fresh float arrays the state may keep (no copies: the control step)."""
        m, d, f = self.model, self.data, self.ee_frame
        _centroidal_map_time_variation(m, d, gamma, gamma_dot)
        oMf = _update_frame_placement(m, d, f)
        H = oMf.homogeneous  # a fresh 4x4: pose views need no copy
        quaternion = _se3_to_xyzquat(oMf).tolist()[3:]
        inv_mass = self._inv_mass
        # (A_g / m)[:3]: scaling the whole (column-major) A_g and slicing after is the cheaper order
        return RobotState(gamma, gamma_dot, H[:3, 3], H[:3, :3], _frame_jacobian(m, d, f, _LWA),
                          _frame_jacobian_time_variation(m, d, f, _LWA), self._com.copy(),
                          (self._Ag * inv_mass)[:3], (self._dAg * inv_mass)[:3], self._shoulder.copy(), quaternion)
