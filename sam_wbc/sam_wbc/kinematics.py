"""One Pinocchio pass per control step: every kinematic quantity the tasks read.

:class:`Kinematics` wraps the reduced model (``gamma = [x_c, y_c, z_c, q_1..q_7]``, root frame
``hook``) and fills a :class:`RobotState` with the EE pose, its Jacobian and Jacobian time
variation (``LOCAL_WORLD_ALIGNED``: linear velocity of the ``ee`` origin and angular velocity,
both in ``hook``), and the system COM with its Jacobian and time variation (from the centroidal
map: ``A_g[:3] = m J_com``, ``dA_g[:3] = m dJ_com``). Tasks never call Pinocchio themselves.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from sam_description.model import SamModel

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


@dataclass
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


class Kinematics:
    """Evaluates :class:`RobotState` for the reduced model (two Data objects, no allocation of models)."""

    def __init__(self, sam: SamModel) -> None:
        self.sam = sam
        self.model = sam.model
        self.data = self.model.createData()
        self.data_com = self.model.createData()
        self.ee_frame = sam.ee_frame
        self.shoulder_joint = self.model.getJointId(sam.config.arm.joint_names[1])
        self.mass = float(sum(inertia.mass for inertia in self.model.inertias))
        self.inv_mass = 1.0 / self.mass

    def update(self, gamma: np.ndarray, gamma_dot: np.ndarray) -> RobotState:
        m, d, dc = self.model, self.data, self.data_com
        pin.computeJointJacobiansTimeVariation(m, d, gamma, gamma_dot)
        pin.updateFramePlacement(m, d, self.ee_frame)
        J_ee = pin.getFrameJacobian(m, d, self.ee_frame, _LWA)
        J_ee_dot = pin.getFrameJacobianTimeVariation(m, d, self.ee_frame, _LWA)
        pin.computeCentroidalMapTimeVariation(m, dc, gamma, gamma_dot)
        inv_mass = self.inv_mass
        oMf = d.oMf[self.ee_frame]
        return RobotState(gamma=gamma.copy(), gamma_dot=gamma_dot.copy(), ee_position=oMf.translation.copy(),
                          ee_rotation=oMf.rotation.copy(), J_ee=J_ee, J_ee_dot=J_ee_dot,
                          com=dc.com[0].copy(), J_com=dc.Ag[:3] * inv_mass, J_com_dot=dc.dAg[:3] * inv_mass,
                          shoulder=d.oMi[self.shoulder_joint].translation.copy())
