"""A bounded-speed approach of the EE target after a start or a hold.

sam-wbc starts (and resumes after a hold) with its EE target at the measured EE pose. The first
target that arrives then may be far from it: a sam-wbc restarted while sam-trajectory runs gets
the trajectory's current target, tens of millimetres away. Taken as a step, the EE task's
stiffness turns the distance into a force step that tilts the platform. Instead the node tracks
the target offset by the gap between the hold pose and the first target, and closes that gap at
no more than ``speed`` [m/s] and ``angular_speed`` [rad/s]. The tracked target therefore moves
with the target stream (a running trajectory or teleoperation) plus the bounded closing
speed, and reaches a moving stream in about ``gap / speed + RAMP_RISE_S`` whatever the stream's
own speed. The closing speed rises from zero to ``speed`` in :data:`RAMP_RISE_S` and falls back
to zero at the end the same way (a constant acceleration ``speed / RAMP_RISE_S``): a closing
speed that started as a step would be a step of the velocity the controller's feed-forward
tracks. Once the gap is within one step at ``speed`` the node tracks the targets themselves
(:attr:`TargetRamp.engaged`), until the next hold. A first target within one such step of the
hold pose is tracked at once, exactly as it is.

The tracked target's velocity (the stream's plus the closing speed) is what the controller's
velocity feed-forward tracks. Plain numpy; the rotations are 3x3 matrices ``hook <- ee``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

#: default ``speed`` [m/s]: above the paths' own speeds (experiment 1 moves 0.15 m in 15 s), so
#: the ramp catches a running trajectory; 46 mm take about a second
RAMP_SPEED_MPS = 0.05
#: default ``angular_speed`` [rad/s]
RAMP_ANGULAR_SPEED_RPS = 0.2
#: time [s] in which the closing speeds rise to their bounds (and fall from them at the end)
RAMP_RISE_S = 0.5


class RampTarget(NamedTuple):
    """The target to track this step."""

    position: np.ndarray  #: (3,) [m]
    rotation: np.ndarray  #: (3, 3) hook <- ee
    velocity: np.ndarray | None  #: (6,) twist [m/s; rad/s], None = at rest
    engaged: bool  #: the target itself (the ramp has reached it)


def _rotvec(R: np.ndarray) -> np.ndarray:
    """The rotation vector [rad] of the rotation matrix ``R``."""
    c = (np.trace(R) - 1.0) / 2.0
    angle = math.acos(min(1.0, max(-1.0, c)))
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    s = math.sin(angle)
    if s < 1e-9:
        if angle < 1e-6:
            return 0.5 * w  # small angle: R - R^T = 2 [w]x
        # near pi: the axis from the symmetric part
        B = (R + np.eye(3)) / 2.0
        axis = np.sqrt(np.clip(np.diag(B), 0.0, None))
        i = int(np.argmax(axis))
        axis = B[i] / axis[i]
        return angle * axis / np.linalg.norm(axis)
    return angle / (2.0 * s) * w


def _exp(w: np.ndarray) -> np.ndarray:
    """The rotation matrix of the rotation vector ``w`` [rad] (Rodrigues)."""
    angle = float(np.linalg.norm(w))
    if angle < 1e-12:
        return np.eye(3)
    k = w / angle
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * (K @ K)


def _closing_speed(u: float, gap: float, bound: float, dt: float) -> float:
    """The next closing speed: up by ``bound / RAMP_RISE_S * dt``, at most ``bound``, and no more
    than stops within ``gap`` at that deceleration."""
    a = bound / RAMP_RISE_S
    return min(bound, u + a * dt, math.sqrt(2.0 * a * gap) + a * dt)


@dataclass
class TargetRamp:
    """The tracked target between a hold pose and the targets (module doc)."""

    speed: float = RAMP_SPEED_MPS  #: closing speed of the position gap [m/s] > 0
    angular_speed: float = RAMP_ANGULAR_SPEED_RPS  #: closing speed of the orientation gap [rad/s] > 0
    engaged: bool = False  #: tracking the targets directly
    ramps: int = 0  #: approaches that needed more than one step
    _start: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False)
    _gap: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False)  # position [m], rotation vector [rad]
    _closing: tuple[float, float] = field(default=(0.0, 0.0), repr=False)  # closing speeds [m/s], [rad/s]

    def __post_init__(self) -> None:
        for name in ('speed', 'angular_speed'):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f'{name} = {v}: expected a finite value > 0')

    def hold(self) -> None:
        """A start or a hold: the next targets are approached from :meth:`start`'s pose."""
        self.engaged = False
        self._start = self._gap = None
        self._closing = (0.0, 0.0)

    @property
    def started(self) -> bool:
        """Whether the approach has its start pose (or is engaged)."""
        return self.engaged or self._start is not None or self._gap is not None

    @property
    def gap(self) -> tuple[float, float]:
        """The gap still to close: distance [m] and angle [rad] (0, 0 when engaged or not started)."""
        if self._gap is None:
            return 0.0, 0.0
        return float(np.linalg.norm(self._gap[0])), float(np.linalg.norm(self._gap[1]))

    def start(self, position: np.ndarray, rotation: np.ndarray) -> None:
        """The pose the approach starts from (the hold target: the measured EE pose)."""
        self._start = (np.array(position, dtype=float), np.array(rotation, dtype=float))

    def advance(self, position: np.ndarray, rotation: np.ndarray, velocity: np.ndarray | None,
                dt: float) -> RampTarget:
        """The target to track after ``dt`` [s], for the target (``position``, ``rotation``, its
        stream ``velocity``). Engaged, or the gap closed within this step: the target itself."""
        if self.engaged:
            return RampTarget(position, rotation, velocity, True)
        p = np.asarray(position, dtype=float)
        R = np.asarray(rotation, dtype=float)
        new = self._gap is None
        if new:
            if self._start is None:
                raise RuntimeError('TargetRamp.advance before start()')
            p0, R0 = self._start
            self._gap = (p0 - p, _rotvec(R0 @ R.T))  # tracked = target + gap, exp(gap_w) R
            self._start = None
        gp, gw = self._gap
        dt = max(float(dt), 0.0)
        dist, angle = float(np.linalg.norm(gp)), float(np.linalg.norm(gw))
        if new:  # a first target within one step at the bounds: taken at once
            step, turn = self.speed * dt, self.angular_speed * dt
        else:  # later: within this step's closing (the closing speed has come down at the end)
            up = _closing_speed(self._closing[0], dist, self.speed, dt)
            uw = _closing_speed(self._closing[1], angle, self.angular_speed, dt)
            self._closing = (up, uw)
            step, turn = up * dt, uw * dt
        if dist <= step and angle <= turn:
            self.engaged = True
            self._gap = None
            self._closing = (0.0, 0.0)
            return RampTarget(position, rotation, velocity, True)
        if new:
            self.ramps += 1
            up = _closing_speed(0.0, dist, self.speed, dt)
            uw = _closing_speed(0.0, angle, self.angular_speed, dt)
            self._closing = (up, uw)
            step, turn = up * dt, uw * dt
        new_p = np.zeros(3) if dist <= step else gp * (1.0 - step / dist)
        new_w = np.zeros(3) if angle <= turn else gw * (1.0 - turn / angle)
        self._gap = (new_p, new_w)
        closing = np.concatenate((new_p - gp, new_w - gw)) / dt if dt > 0.0 else np.zeros(6)
        twist = closing if velocity is None else np.asarray(velocity, dtype=float) + closing
        return RampTarget(p + new_p, _exp(new_w) @ R, twist, False)
