"""Scenarios for the in-process closed loop (no ROS): EE moves, the paper's experiment 1, metrics.

A scenario drives a :class:`~sam_sim.closed_loop.ClosedLoop` through EE targets (the WBC's
task 1, frame ``hook``) and summarises its :class:`~sam_sim.closed_loop.Trace`:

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

#: COM-task gains that keep the horizontal COM within 1 mm during experiment 1 (measured 0.63 mm,
#: RMSE 0.33 mm, in the CAN closed loop). Why sam_wbc's first defaults (K = 60 N/m, D = 50 N s/m) gave ~30 mm:
#: in the hierarchy the COM task's damping acts on its null-space velocity v_2 = J̄_2 γ̇, while its
#: error moves with ṗ_2 = v_2 + c·v_1 (the EE task's motion shifts the COM). Holding ṗ_2 = 0 needs
#: v_2 = −c·v_1, and the task's impedance K p_2 = −D v_2 then leaves a lag p_2 = (D/K)·c·v_1:
#: c·v_1 ≈ 60 mm/s on this path, so D/K must stay below ~1/60 s for 1 mm. K = 5000, D = 50 gives
#: D/K = 0.01 s (stable from an 86 mm start offset too, speed-limited by the admittance).
TRACKING_COM_GAINS = {'com_stiffness': np.full(3, 5000.0), 'com_damping': np.full(3, 50.0)}


def tracking_wbc_config(**overrides: object) -> object:
    """``WbcConfig.from_description()`` with :data:`TRACKING_COM_GAINS` (and any overrides)."""
    from dataclasses import replace

    from sam_wbc.config import WbcConfig

    return replace(WbcConfig.from_description(), **{**TRACKING_COM_GAINS, **overrides})


class _Pose(NamedTuple):
    position: np.ndarray
    orientation: np.ndarray  #: x, y, z, w


class _Sample(NamedTuple):
    pose: _Pose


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
        return _Sample(_Pose(self.start + s * np.asarray(self.offset, dtype=float), self.orientation))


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
