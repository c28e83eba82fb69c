"""Pose maths of the EE targets (no rclpy): ROS-order quaternions (``[x, y, z, w]``) and
:class:`Pose` (a validated pose in frame ``hook``), shared by teleop and the trajectory generator."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .errors import InputRejected

#: Quaternions whose norm is within this of 1 are renormalised silently; others are rejected.
QUAT_NORM_TOLERANCE = 0.01


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a ⊗ b`` of ROS-order quaternions (rotation b first, then a)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array([aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw,
                     aw * bw - ax * bx - ay * by - az * bz])


def quat_from_rotvec(v: np.ndarray) -> np.ndarray:
    """Unit quaternion of the rotation vector ``v`` [rad] (axis times angle)."""
    angle = float(np.linalg.norm(v))
    if angle < 1e-12:
        # Second-order series: keeps the result unit-norm to machine precision for tiny steps.
        return quat_normalize(np.array([0.5 * v[0], 0.5 * v[1], 0.5 * v[2], 1.0]))
    s = math.sin(0.5 * angle) / angle
    return np.array([s * v[0], s * v[1], s * v[2], math.cos(0.5 * angle)])


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a unit ROS-order quaternion."""
    x, y, z, w = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def quat_normalize(q: np.ndarray) -> np.ndarray:
    """``q / |q|`` with the sign chosen so that ``w >= 0`` (one representative per rotation)."""
    q = np.asarray(q, dtype=float) / float(np.linalg.norm(q))
    return -q if q[3] < 0 else q


def quat_angle(a: np.ndarray, b: np.ndarray) -> float:
    """Rotation angle [rad] between two unit quaternions, in [0, pi]."""
    d = min(1.0, abs(float(np.dot(a, b))))
    return 2.0 * math.acos(d)


@dataclass(frozen=True)
class Pose:
    """A pose in frame ``hook``: ``position`` [m] (3,), ``orientation`` unit quaternion (x, y, z, w)."""

    position: np.ndarray
    orientation: np.ndarray

    @classmethod
    def validated(cls, position: Sequence[float], orientation: Sequence[float], *,
                  source: str = 'pose') -> Pose:
        """Build a pose from untrusted numbers, or raise :class:`InputRejected` saying why.

        Rejects NaN/Inf and quaternions whose norm is off 1 by more than
        :data:`QUAT_NORM_TOLERANCE` (a producer bug worth surfacing, not a rounding error);
        renormalises the rest so downstream rotation maths stays exact.
        """
        p = np.asarray(position, dtype=float)
        q = np.asarray(orientation, dtype=float)
        if p.shape != (3,) or q.shape != (4,):
            raise InputRejected(source, f'position/orientation shapes {p.shape}/{q.shape}, expected (3,)/(4,)')
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(q))):
            raise InputRejected(source, f'non-finite values: position {p.tolist()}, orientation {q.tolist()}')
        n = float(np.linalg.norm(q))
        if abs(n - 1.0) > QUAT_NORM_TOLERANCE:
            raise InputRejected(source, f'quaternion norm {n:.6g} is not 1 ± {QUAT_NORM_TOLERANCE} '
                                        f'(orientation {q.tolist()})')
        return cls(p.copy(), quat_normalize(q))
