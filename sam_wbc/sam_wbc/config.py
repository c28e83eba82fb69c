"""Configuration of the whole-body controller: gains, task switches, limits (all SI units).

Physical constants (admittance M/D, torque limits, arm geometry) come from
``sam_description.load_config()``; the rest are controller tunables with defaults chosen for
the reduced model of ``sam.yaml`` (see README). The node maps each field to a ROS parameter of
the same name; :meth:`WbcConfig.validate` is the one place the valid ranges live, so the node's
start-up check and its set-parameters callback report the same message.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, ClassVar

import numpy as np

from sam_description import SamConfig, load_config

from .errors import WbcConfigError


def _vec(x: Any, n: int) -> np.ndarray:
    a = np.array(x, dtype=float).reshape(-1)
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class WbcConfig:
    """Gains and switches of the three-task hierarchy (docs/design.md §7).

    Task 1 (EE pose, frame ``hook``): stiffness/damping per axis, linear [N/m], [N s/m] then
    angular [N m/rad], [N m s/rad]. Task 2 (system COM): [N/m], [N s/m]. Task 3 (damping of arm
    joint 3): [N m/rad], [N m s/rad] (stiffness 0 = pure damping, the paper's choice).

    The defaults are tuned for the closed loop the controller is designed on (see
    :mod:`sam_wbc.controller`): platform inertia M_adm = 0.8 kg, so the EE task inertia is
    ~0.7 kg (translation) and the COM task inertia ~7-22 kg at the home pose.

    Why the COM task is stiff (K = 8000 N/m, D = 300 N s/m, damping ratio ~0.4-0.6 over that
    inertia range). In the hierarchy the EE task's own motion moves the COM (with the light
    admittance platform the EE task moves mostly the platform: ~0.9 m of COM per m of EE). The
    tasks track the EE target's velocity (``target_velocity_feedforward``), so at a steady speed
    the COM task's damping force vanishes and the COM does not lag; what remains is the response
    to the target's accelerations, of order ``Lambda_2 a / K``, and that is what the stiffness
    keeps small (``sam_bringup/test/test_experiment1_closed_loop.py`` bounds experiment 1 at
    0.1 mm). Without the feed-forward (a target at rest, or the option off) the COM lags a moving EE by about
    ``0.9 v D/K``: D/K = 0.0375 s, ~0.6 mm at the default experiment 1's peak 0.019 m/s.
    Not stiffer, and not less damped: the platform reference reaches sam-wbc through two rclpy
    hops and can be tens of ms late on a loaded real-time machine. These gains stay stable with it
    20 ms late, where a lightly damped task (K = 5000, D = 50) rings (the same test checks both);
    no task this stiff is stable at 50 ms (K = 1000, D = 40 is, but takes > 5 s to re-centre the
    COM after a large EE step).

    ``com_target_rate_mps``: the COM target starts at the COM measured at the first step and
    moves towards (``com_target_xy``, height) at this speed, so a start-up offset (or a new
    ``com_target_xy``) is a ramp, not a step: with K = 8000 N/m an 86 mm step would ask 690 N
    of the platform and saturate its speed, which the coupling compensation does not model.
    """

    ee_stiffness: np.ndarray = field(default_factory=lambda: _vec([150.0, 150.0, 150.0, 10.0, 10.0, 10.0], 6))
    ee_damping: np.ndarray = field(default_factory=lambda: _vec([20.0, 20.0, 20.0, 1.5, 1.5, 1.5], 6))
    com_stiffness: np.ndarray = field(default_factory=lambda: _vec([8000.0, 8000.0, 8000.0], 3))
    com_damping: np.ndarray = field(default_factory=lambda: _vec([300.0, 300.0, 300.0], 3))
    #: 5 N m/rad, not the paper's pure damping: task 3 is the only task acting in the arm's
    #: self-motion when the COM task is off (winches off). There the platform tilts while the model
    #: assumes it level, the gravity-compensation error projects into the self-motion, and with
    #: damping only the arm drifts along it (in experiment 1 with the winches off, joints 1 and 7
    #: turn by radians); the stiffness holds the self-motion. With the COM task on the hierarchy
    #: keeps task 3 out of tasks 1 and 2.
    elbow_stiffness: float = 5.0
    elbow_damping: float = 2.0
    #: False = "winches off": no COM task, the platform is treated as locked (tau_p = 0).
    com_task_enabled: bool = True
    #: Track the EE target's velocity (the tracking form of the hierarchy, Dietrich & Ott 2019):
    #: the tasks' damping acts on the velocity error against the target's motion, so neither the
    #: EE nor the COM lags a moving target by ``D/K`` times its speed. False = pure regulation
    #: (damping on the task velocities), as for a target at rest.
    target_velocity_feedforward: bool = True
    #: Horizontal COM target relative to A [m] (0, 0 = under the hook).
    com_target_xy: np.ndarray = field(default_factory=lambda: _vec([0.0, 0.0], 2))
    #: COM height target [m] in ``hook``; NaN = hold the value at the first step.
    com_height: float = math.nan
    #: Speed of the COM target from the measured start COM towards its goal [m/s]; 0 = a step.
    com_target_rate_mps: float = 0.03
    #: Control period [s] used to advance the COM target ramp when ``step`` gets no ``dt``.
    control_period_s: float = 1e-3
    #: Admittance M_adm, D_adm the platform obeys (diagonals) [kg], [N s/m]; from sam.yaml.
    admittance_mass: np.ndarray = field(default_factory=lambda: _vec(load_config().admittance.mass, 3))
    admittance_damping: np.ndarray = field(default_factory=lambda: _vec(load_config().admittance.damping, 3))
    #: Joint torque limits [N m]; the command is clipped to them (from sam.yaml).
    torque_limit: np.ndarray = field(default_factory=lambda: _vec(load_config().arm.torque_limit, 7))
    #: Regularisation: when the smallest Cholesky pivot of J M^-1 J^T (a task-space inverse
    #: inertia [1/kg]-like quantity) falls below ``pivot_threshold``, ``regularization`` * (1 - p/p0)^2
    #: is added to its diagonal, which bounds J_bar, Lambda and tau_mu near singularities.
    pivot_threshold: float = 1e-5
    regularization: float = 1e-4
    #: EE targets: axis-aligned box in ``hook`` [m] (outside: rejected) and max distance from the
    #: shoulder (joint 2) [m] (beyond: projected onto that sphere). 0.94 m = the LWR's kinematic
    #: reach shoulder -> TCP (0.40 + 0.39 + 0.078 + tool 0.10 = 0.968 m) minus 28 mm, so that a
    #: projected target never asks for the stretched, singular arm.
    ee_workspace_min: np.ndarray = field(default_factory=lambda: _vec([-1.2, -1.2, -2.4], 3))
    ee_workspace_max: np.ndarray = field(default_factory=lambda: _vec([1.2, 1.2, -0.6], 3))
    ee_max_reach: float = 0.94
    #: Accepted deviation of a target quaternion's norm from 1 [-].
    quaternion_tolerance: float = 1e-3

    def __post_init__(self) -> None:
        for name, n in self._SHAPES.items():
            try:
                object.__setattr__(self, name, _vec(getattr(self, name), n))
            except (TypeError, ValueError) as exc:
                raise WbcConfigError(name, getattr(self, name), f'{n} finite numbers') from exc
        for name in ('elbow_stiffness', 'elbow_damping', 'com_height', 'com_target_rate_mps', 'control_period_s',
                     'pivot_threshold', 'regularization', 'ee_max_reach', 'quaternion_tolerance'):
            try:
                object.__setattr__(self, name, float(getattr(self, name)))
            except (TypeError, ValueError) as exc:
                raise WbcConfigError(name, getattr(self, name), 'a number') from exc
        object.__setattr__(self, 'com_task_enabled', bool(self.com_task_enabled))
        object.__setattr__(self, 'target_velocity_feedforward', bool(self.target_velocity_feedforward))
        self.validate()

    @classmethod
    def from_description(cls, cfg: SamConfig | None = None, **overrides: Any) -> WbcConfig:
        """Defaults with the physical constants of ``cfg`` (default: sam.yaml), then ``overrides``."""
        c = cfg if cfg is not None else load_config()
        base: dict[str, Any] = {'admittance_mass': c.admittance.mass,
                                'admittance_damping': c.admittance.damping, 'torque_limit': c.arm.torque_limit}
        base.update(overrides)
        return cls(**base)

    def with_changes(self, **changes: Any) -> WbcConfig:
        return replace(self, **changes)

    # ------------------------------------------------------------------ validation
    _SHAPES: ClassVar[dict[str, int]] = {'ee_stiffness': 6, 'ee_damping': 6, 'com_stiffness': 3, 'com_damping': 3,
               'com_target_xy': 2, 'admittance_mass': 3, 'admittance_damping': 3, 'torque_limit': 7,
               'ee_workspace_min': 3, 'ee_workspace_max': 3}

    def validate(self) -> None:
        """Raise :class:`WbcConfigError` naming the first invalid field and its valid range."""
        for name, n in self._SHAPES.items():
            v = getattr(self, name)
            if v.shape != (n,) or not np.all(np.isfinite(v)):
                raise WbcConfigError(name, v.tolist(), f'{n} finite numbers')
        for name in ('ee_stiffness', 'ee_damping', 'com_stiffness', 'com_damping'):
            v = getattr(self, name)
            if np.any(v < 0.0):
                raise WbcConfigError(name, v.tolist(), 'numbers >= 0')
        for name in ('admittance_mass', 'admittance_damping', 'torque_limit'):
            v = getattr(self, name)
            if np.any(v <= 0.0):
                raise WbcConfigError(name, v.tolist(), 'numbers > 0')
        for name in ('elbow_stiffness', 'elbow_damping', 'regularization'):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise WbcConfigError(name, v, 'a finite number >= 0')
        for name in ('pivot_threshold', 'ee_max_reach', 'quaternion_tolerance'):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise WbcConfigError(name, v, 'a finite number > 0')
        if not (math.isfinite(self.com_target_rate_mps) and 0.0 <= self.com_target_rate_mps <= 1.0):
            raise WbcConfigError('com_target_rate_mps', self.com_target_rate_mps, '[0, 1] m/s (0 = a step target)')
        if not (math.isfinite(self.control_period_s) and 0.0 < self.control_period_s <= 0.1):
            raise WbcConfigError('control_period_s', self.control_period_s, '(0, 0.1] s')
        if not (math.isnan(self.com_height) or (math.isfinite(self.com_height) and self.com_height < 0.0)):
            raise WbcConfigError('com_height', self.com_height, 'NaN (hold the start value) or a height < 0 m')
        if np.any(self.ee_workspace_min >= self.ee_workspace_max):
            raise WbcConfigError('ee_workspace_max', self.ee_workspace_max.tolist(),
                                 f'> ee_workspace_min {self.ee_workspace_min.tolist()} on every axis')
        if self.quaternion_tolerance >= 0.5:
            raise WbcConfigError('quaternion_tolerance', self.quaternion_tolerance, 'a number in (0, 0.5)')
