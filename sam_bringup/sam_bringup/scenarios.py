"""Scenarios for the in-process closed loop (no ROS): EE moves, the paper's experiment 1, metrics.

A scenario drives a :class:`~sam_bringup.closed_loop.ClosedLoop` through EE targets (the WBC's
task 1, frame ``hook``) and summarises its :class:`~sam_bringup.closed_loop.Trace`:

- :class:`EeMove`: a one-way minimum-jerk move of the EE by a fixed offset, then hold — "the arm
  motion that shifts the COM sideways";
- :func:`experiment1`: ``sam_wbc.trajectory``'s ``lateral`` path (the paper's experiment 1:
  sideways and back) from the current EE pose;
- :func:`summarize`: the horizontal COM offset (rigging frame and world), platform tilt and EE
  error over a window.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import pinocchio as pin

from .closed_loop import ClosedLoop, Trace

#: COM-task gains of a lightly damped, small-lag COM task (K = 5000 N/m, D = 50 N s/m: D/K = 0.01 s).
#: Under the regulation law (``target_velocity_feedforward`` off) the COM lags a moving EE by
#: p_2 = (D/K)·c·v_1: the COM task's damping acts on its null-space velocity v_2 = J̄_2 γ̇, while its
#: error moves with ṗ_2 = v_2 + c·v_1 (the EE task's motion shifts the COM), so holding ṗ_2 = 0
#: needs v_2 = −c·v_1, which the damping resists. These gains shrink that lag (experiment 1 stays
#: within 1 mm in the CAN closed loop, tested) but ring once the platform reference is 20 ms late;
#: sam_wbc tracks the target's velocity instead and keeps its stiff, well-damped defaults.
TRACKING_COM_GAINS = {'com_stiffness': np.full(3, 5000.0), 'com_damping': np.full(3, 50.0)}


def tracking_wbc_config(**overrides: object) -> object:
    """``WbcConfig.from_description()`` with :data:`TRACKING_COM_GAINS` under the regulation law
    (``target_velocity_feedforward`` off), and any overrides."""
    from dataclasses import replace

    from sam_wbc.config import WbcConfig

    return replace(WbcConfig.from_description(),
                   **{**TRACKING_COM_GAINS, 'target_velocity_feedforward': False, **overrides})


class _Pose(NamedTuple):
    position: np.ndarray
    orientation: np.ndarray  #: x, y, z, w


class _Sample(NamedTuple):
    pose: _Pose
    velocity: np.ndarray  #: (3,) [m/s], frame ``hook``


@dataclass(frozen=True)
class EeMove:
    """EE target moving from ``start`` by ``offset`` [m] (frame ``hook``) in ``duration_s``, then held.

    Minimum-jerk timing (zero velocity and acceleration at both ends); orientation held.
    Has the ``sample(t)`` interface of ``sam_wbc.trajectory.Trajectory`` (for :meth:`ClosedLoop.follow`).
    """

    start: np.ndarray
    orientation: np.ndarray  #: x, y, z, w
    offset: np.ndarray
    duration_s: float

    def sample(self, t: float) -> _Sample:
        r = min(max(t / self.duration_s, 0.0), 1.0)
        s = r * r * r * (10.0 - 15.0 * r + 6.0 * r * r)
        ds = 30.0 * r * r * (1.0 - r) * (1.0 - r) / self.duration_s  # d s / d t (0 outside the move)
        offset = np.asarray(self.offset, dtype=float)
        return _Sample(_Pose(self.start + s * offset, self.orientation), ds * offset)


def ee_anchor(loop: ClosedLoop) -> tuple[np.ndarray, np.ndarray]:
    """The measured EE pose: position [m] and quaternion (x, y, z, w), frame ``hook``."""
    p, rot = loop.ee_pose()
    q = pin.Quaternion(rot)
    return p, np.array([q.x, q.y, q.z, q.w])


def move_ee(loop: ClosedLoop, offset: np.ndarray, duration_s: float) -> EeMove:
    """Start a minimum-jerk EE move by ``offset`` [m] from the current pose (returns the move)."""
    p, quat = ee_anchor(loop)
    move = EeMove(p, quat, np.asarray(offset, dtype=float), float(duration_s))
    loop.follow(move)
    return move


def experiment1(loop: ClosedLoop, **config: object) -> object:
    """Start the paper's experiment 1 (``sam_wbc.trajectory`` 'lateral', defaults unless overridden).

    Returns the ``Trajectory`` (its ``total_s`` is the run time).
    """
    from sam_wbc.teleop import Pose
    from sam_wbc.trajectory import Trajectory, TrajectoryConfig

    p, quat = ee_anchor(loop)
    traj = Trajectory(TrajectoryConfig(shape='lateral', **config), Pose(p, quat))  # type: ignore[arg-type]
    loop.follow(traj)
    return traj


class Summary(NamedTuple):
    """Metrics of a trace window (lengths in mm, angles in degrees)."""

    com_max_mm: float  #: max horizontal COM offset from A, rigging frame (the controlled quantity)
    com_rmse_mm: float
    com_final_mm: float
    com_world_max_mm: float  #: max horizontal COM offset from the vertical through A
    tilt_max_deg: float
    tilt_final_deg: float
    ee_error_max_mm: float


def summarize(trace: Trace, t_from: float = -math.inf, t_to: float = math.inf) -> Summary:
    """Metrics of the samples with ``t_from <= t <= t_to`` [s]."""
    t = trace.array('t')
    sel = (t >= t_from) & (t <= t_to)
    if not sel.any():
        msg = f'no trace samples in [{t_from}, {t_to}] s'
        raise ValueError(msg)
    h = trace.horizontal_com('rigging')[sel] * 1e3
    hw = trace.horizontal_com('world')[sel] * 1e3
    tilt = np.degrees(trace.array('tilt')[sel])
    ee = trace.array('ee_error')[sel][:, :3] * 1e3
    return Summary(float(h.max()), float(np.sqrt(np.mean(h * h))), float(h[-1]), float(hw.max()),
                   float(tilt.max()), float(tilt[-1]), float(np.linalg.norm(ee, axis=1).max()))
