"""sam-wbc's state messages (``wbc/state``, sam_msgs/WbcState) of a control step and of a hold."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time

from sam_msgs.msg import WbcState

#: the frame of the targets, the state and the platform force
TARGET_FRAME = 'hook'


def state_msg(out: Any, controller: Any, compute_time: float, stamp: tuple[int, int]) -> WbcState:
    """The wbc/state of a control step ``out`` of ``controller``, stamped ``stamp`` = (sec, nanosec)."""
    m = WbcState()
    m.header.stamp = Time(sec=stamp[0], nanosec=stamp[1])
    m.header.frame_id = TARGET_FRAME
    _pose(m.ee_pose, out.ee_position, out.ee_rotation)
    _pose(m.ee_target, controller.ee_task.target_position, controller.ee_task.target_rotation)
    m.ee_error = [float(v) for v in out.ee_error]
    _vec3(m.com, out.com)
    _vec3(m.com_target, out.com_target)
    _vec3(m.com_error, out.com_error)
    _vec3(m.platform_position, out.state.gamma[:3])
    m.ee_force = [float(v) for v in out.ee_force]
    m.com_force = [float(v) for v in out.com_force]
    m.elbow_force = float(out.elbow_force)
    m.platform_force = [float(v) for v in out.platform_force]
    m.arm_torque = [float(v) for v in out.arm_torque]
    m.sigma_min = float(out.sigma_min)
    m.compute_time = float(compute_time)
    m.holding = bool(out.holding)
    m.tasks_enabled = controller.tasks_enabled
    return m


def hold_state_msg(last: Any, tau_g: np.ndarray, stamp: tuple[int, int]) -> WbcState:
    """The wbc/state of a hold: the last measured pose (teleop/trajectory anchor on ee_pose), no
    task forces, the gravity torques ``tau_g``."""
    msg = WbcState()
    msg.header.stamp = Time(sec=stamp[0], nanosec=stamp[1])
    msg.header.frame_id = TARGET_FRAME
    _pose(msg.ee_pose, last.ee_position, last.ee_rotation)
    _pose(msg.ee_target, last.ee_position, last.ee_rotation)
    _vec3(msg.com, last.com)
    _vec3(msg.com_target, last.com_target)
    _vec3(msg.platform_position, last.state.gamma[:3])
    msg.arm_torque = [float(t) for t in tau_g]
    msg.holding = True
    msg.sigma_min = math.nan
    msg.tasks_enabled = []
    return msg


def _vec3(msg: Any, v: np.ndarray) -> None:
    msg.x, msg.y, msg.z = (float(a) for a in v)


def _pose(msg: Any, p: np.ndarray, R: np.ndarray) -> None:
    import pinocchio as pin

    msg.position.x, msg.position.y, msg.position.z = (float(a) for a in p)
    x, y, z, w = pin.Quaternion(np.asarray(R)).coeffs()
    msg.orientation.x, msg.orientation.y, msg.orientation.z, msg.orientation.w = float(x), float(y), float(z), float(w)
