"""Joystick teleoperation of the EE pose target (no rclpy): Joy axes/buttons -> twist -> pose.

The operator commands a *velocity* with a deadman-protected joystick, in the style of
``teleop_twist_joy`` (enable button, optional turbo button, one axis per twist component, a
scale per component). :class:`Teleop` integrates that twist into a pose target in frame
``hook`` that starts at the measured EE pose (the anchor), so the arm never jumps when teleop
starts. The target is kept inside a workspace (a box in ``hook``, a reach sphere around the
arm base, a leash around the measured EE). Without the deadman, with a stale joystick, or with a
rejected message the target holds still.

The pose maths (:mod:`sam_wbc.pose`), the workspace (:mod:`sam_wbc.workspace`) and the errors
(:mod:`sam_wbc.errors`) are shared with the trajectory generator; their names are importable
from here too.

Times are seconds on any monotonic clock the caller chooses (the node uses its ROS clock, so
``use_sim_time`` works); positions in [m]; angles in [rad].
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .errors import InputRejected, ParameterError, TeleopError  # noqa: F401 - also importable from here
from .pose import (  # noqa: F401 - also importable from here
    QUAT_NORM_TOLERANCE,
    Pose,
    quat_angle,
    quat_from_rotvec,
    quat_multiply,
    quat_normalize,
    quat_to_matrix,
)
from .workspace import Workspace, arm_reach, shoulder_offset  # noqa: F401 - also importable from here

#: Twist component names in the order of :attr:`Twist.vector` (linear x y z, angular roll pitch yaw).
LINEAR_AXES = ('x', 'y', 'z')
ANGULAR_AXES = ('roll', 'pitch', 'yaw')
#: ``velocity_frame`` values: operator velocities in ``hook`` (gravity aligned) or in ``ee``.
VELOCITY_FRAMES = ('hook', 'ee')


# --------------------------------------------------------------------------------------------
# Teleop configuration and core


@dataclass(frozen=True)
class TeleopConfig:
    """Joystick mapping, scales, timing and limits of :class:`Teleop`.

    Names follow ``teleop_twist_joy`` (``enable_button``, ``enable_turbo_button``,
    ``axis_linear.x``, ``scale_linear.x``, ``scale_linear_turbo.x``, ``axis_angular.yaw``, ...);
    an axis index of -1 leaves that twist component unused. Defaults suit an Xbox-style pad on
    the Linux joystick driver (``sam-joy`` / ``joy_linux`` layout): left stick moves x/y, right
    stick vertical moves z, right stick horizontal yaws; hold LB (button 4) to move, add RB
    (button 5) for turbo. Unlike ``teleop_twist_joy``, turbo is a modifier: the enable button
    is a deadman and is always required.
    """

    enable_button: int = 4
    enable_turbo_button: int = 5
    axis_linear: tuple[int, int, int] = (1, 0, 4)
    scale_linear: tuple[float, float, float] = (0.05, 0.05, 0.05)  #: [m/s] at full deflection
    scale_linear_turbo: tuple[float, float, float] = (0.15, 0.15, 0.15)  #: [m/s]
    axis_angular: tuple[int, int, int] = (-1, -1, 3)
    scale_angular: tuple[float, float, float] = (0.2, 0.2, 0.2)  #: [rad/s] at full deflection
    scale_angular_turbo: tuple[float, float, float] = (0.5, 0.5, 0.5)  #: [rad/s]
    velocity_frame: str = 'hook'  #: frame of the commanded twist: 'hook' or 'ee'
    timeout_s: float = 0.5  #: no valid Joy for this long -> hold [s]
    state_timeout_s: float = 1.0  #: no measured EE pose for this long -> hold [s]; 0 = never
    max_step_s: float = 0.1  #: longest integration step [s]; a stalled timer never causes a jump
    max_lead_m: float = 0.2  #: leash: target at most this far from the measured EE [m]; 0 = off
    workspace: Workspace = field(default_factory=lambda: Workspace(np.array([-1.0, -1.0, -2.3]),
                                                                   np.array([1.0, 1.0, -1.05])))

    #: Upper bounds that catch unit mistakes (a scale in mm/s, a timeout in ms).
    MAX_LINEAR_SPEED = 1.0  # [m/s]
    MAX_ANGULAR_SPEED = 3.0  # [rad/s]

    def __post_init__(self) -> None:
        _check_index('enable_button', self.enable_button, allow_unused=False)
        _check_index('enable_turbo_button', self.enable_turbo_button)
        for group, names in (('axis_linear', LINEAR_AXES), ('axis_angular', ANGULAR_AXES)):
            values = getattr(self, group)
            _check_len(group, values, 3)
            for n, v in zip(names, values):
                _check_index(f'{group}.{n}', v)
        for group, names, top, unit in (
                ('scale_linear', LINEAR_AXES, self.MAX_LINEAR_SPEED, 'm/s'),
                ('scale_linear_turbo', LINEAR_AXES, self.MAX_LINEAR_SPEED, 'm/s'),
                ('scale_angular', ANGULAR_AXES, self.MAX_ANGULAR_SPEED, 'rad/s'),
                ('scale_angular_turbo', ANGULAR_AXES, self.MAX_ANGULAR_SPEED, 'rad/s')):
            values = getattr(self, group)
            _check_len(group, values, 3)
            for n, v in zip(names, values):
                # Negative scales are allowed: they flip an axis, as in teleop_twist_joy.
                if not (isinstance(v, (int, float)) and math.isfinite(v) and abs(v) <= top):
                    raise ParameterError(f'{group}.{n}', v, f'a finite number in [-{top}, {top}] {unit}')
        if self.velocity_frame not in VELOCITY_FRAMES:
            raise ParameterError('velocity_frame', self.velocity_frame, f'one of {list(VELOCITY_FRAMES)}')
        _check_range('timeout_s', self.timeout_s, 0.0, 60.0, lo_open=True, unit='s')
        _check_range('state_timeout_s', self.state_timeout_s, 0.0, 60.0, unit='s (0 disables)')
        _check_range('max_step_s', self.max_step_s, 0.0, 1.0, lo_open=True, unit='s')
        _check_range('max_lead_m', self.max_lead_m, 0.0, 2.0, unit='m (0 disables the leash)')
        if not isinstance(self.workspace, Workspace):
            raise ParameterError('workspace', self.workspace, 'a Workspace')

    @property
    def axes_needed(self) -> int:
        """Smallest ``len(Joy.axes)`` the mapping can read."""
        return max((*self.axis_linear, *self.axis_angular, -1)) + 1

    @property
    def buttons_needed(self) -> int:
        """Smallest ``len(Joy.buttons)`` the mapping can read."""
        return max(self.enable_button, self.enable_turbo_button) + 1


def _check_index(name: str, v: Any, *, allow_unused: bool = True) -> None:
    lo = -1 if allow_unused else 0
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not lo <= v <= 63:
        valid = 'an integer in [-1, 63] (-1 = unused)' if allow_unused else 'an integer in [0, 63]'
        raise ParameterError(name, v, valid)


def _check_len(name: str, v: Any, n: int) -> None:
    if len(v) != n:
        raise ParameterError(name, v, f'{n} values')


def _check_range(name: str, v: Any, lo: float, hi: float, *, lo_open: bool = False,
                 hi_open: bool = False, unit: str = '') -> None:
    ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
    if ok:
        ok = (v > lo if lo_open else v >= lo) and (v < hi if hi_open else v <= hi)
    if not ok:
        lb, rb = '(' if lo_open else '[', ')' if hi_open else ']'
        raise ParameterError(name, v, f'{lb}{lo:g}, {hi:g}{rb} {unit}'.rstrip())


@dataclass(frozen=True)
class JoyCommand:
    """What one Joy message commands: the twist in ``velocity_frame`` and why.

    ``twist``: (6,) linear [m/s] then angular [rad/s]; zero unless ``enabled``.
    ``clipped``: indices of mapped axes that were outside [-1, 1] and were clipped.
    """

    twist: np.ndarray
    enabled: bool
    turbo: bool
    clipped: tuple[int, ...] = ()


@dataclass(frozen=True)
class TeleopStep:
    """Result of :meth:`Teleop.step`.

    ``target``: the pose to publish (None until anchored); ``moving``: the target changed this
    step; ``hold_reason``: why it is holding ('' when moving or simply not enabled);
    ``clamped``: workspace/leash violations the raw step would have caused (for the warning).
    """

    target: Pose | None
    moving: bool
    hold_reason: str = ''
    clamped: tuple[str, ...] = ()


class Teleop:
    """Integrates joystick twists into an EE pose target anchored on the measured EE pose.

    Feed it :meth:`on_joy` (each Joy message), :meth:`on_measured` (each measured EE pose) and
    call :meth:`step` at the publish rate; every method takes the current time ``now`` [s].
    Nothing moves before the first measured pose (the anchor), without the enable button,
    after ``timeout_s`` without a valid Joy, or after ``state_timeout_s`` without a measured
    pose.
    """

    def __init__(self, config: TeleopConfig) -> None:
        self.config = config
        self._target: Pose | None = None
        self._measured: Pose | None = None
        self._measured_time = -math.inf
        self._command = JoyCommand(np.zeros(6), enabled=False, turbo=False)
        self._joy_time = -math.inf
        self._last_step: float | None = None
        self._clamped: tuple[str, ...] = ()  # clamp reasons since the last step()
        self._workspace = config.workspace
        self._stepped_target: Pose | None = None  # the target returned by the previous step()

    # -- inputs ----------------------------------------------------------------------------

    @property
    def target(self) -> Pose | None:
        return self._target

    @property
    def anchored(self) -> bool:
        return self._target is not None

    @property
    def workspace(self) -> Workspace:
        """The workspace in force: the configured one, its reach sphere on the latest shoulder."""
        return self._workspace

    def reconfigure(self, config: TeleopConfig) -> None:
        """Swap the configuration (parameters changed at run time); the target is kept."""
        self.config = config
        self._workspace = config.workspace.recentred(self._workspace.reach_center)

    def on_measured(self, pose: Pose, now: float, shoulder: np.ndarray | None = None) -> bool:
        """Record the measured EE pose; the first one anchors the target. True if it anchored.

        ``shoulder`` [m] (hook), when given, re-centres the workspace's reach sphere: the arm's
        shoulder moves with the platform, and a target out of reach would be refused downstream.
        """
        self._advance(now)
        self._measured, self._measured_time = pose, now
        if shoulder is not None:
            self._workspace = self.config.workspace.recentred(shoulder)
        if self._target is None:
            self._target = pose
            # Integrate only from the anchor on: a twist commanded before it moved nothing.
            self._last_step = now
            return True
        return False

    def reanchor(self) -> bool:
        """Move the target to the last measured EE pose (drops any lead). False if none yet."""
        if self._measured is None:
            return False
        self._target = self._measured
        return True

    def on_joy(self, axes: Sequence[float], buttons: Sequence[int], now: float) -> JoyCommand:
        """Interpret one Joy message; raises :class:`InputRejected` (and stops motion) if unusable.

        Only the mapped axes and buttons are read. A message with too few axes/buttons for the
        mapping, or NaN/Inf on a mapped axis, is rejected; the commanded twist drops to zero so
        the target holds (holding the previous *velocity* would keep the arm moving).
        """
        self._advance(now)  # the previous twist holds until this message's arrival
        try:
            command = self._interpret(axes, buttons)
        except InputRejected:
            self._command = JoyCommand(np.zeros(6), enabled=False, turbo=False)
            raise
        self._command, self._joy_time = command, now
        return command

    def _interpret(self, axes: Sequence[float], buttons: Sequence[int]) -> JoyCommand:
        cfg = self.config
        a = np.asarray(axes, dtype=float).reshape(-1)
        b = np.asarray(buttons).reshape(-1)
        if a.size < cfg.axes_needed:
            worst = _worst_mapping(cfg)
            raise InputRejected('joy', f'{a.size} axes, the mapping needs {cfg.axes_needed} ({worst})')
        if b.size < cfg.buttons_needed:
            name = ('enable_turbo_button' if cfg.enable_turbo_button > cfg.enable_button else 'enable_button')
            raise InputRejected('joy', f'{b.size} buttons, the mapping needs {cfg.buttons_needed} '
                                       f'({name} = {max(cfg.enable_button, cfg.enable_turbo_button)})')
        mapped = [i for i in (*cfg.axis_linear, *cfg.axis_angular) if i >= 0]
        bad = [i for i in mapped if not math.isfinite(a[i])]
        if bad:
            raise InputRejected('joy', f'non-finite value on mapped axes {sorted(set(bad))}: '
                                       f'{[float(a[i]) for i in sorted(set(bad))]}')
        clipped = tuple(sorted({i for i in mapped if abs(a[i]) > 1.0}))
        a = np.clip(a, -1.0, 1.0)
        enabled = bool(b[cfg.enable_button])
        turbo = enabled and cfg.enable_turbo_button >= 0 and bool(b[cfg.enable_turbo_button])
        twist = np.zeros(6)
        if enabled:
            lin = cfg.scale_linear_turbo if turbo else cfg.scale_linear
            ang = cfg.scale_angular_turbo if turbo else cfg.scale_angular
            for k, (idx, s) in enumerate(zip(cfg.axis_linear, lin)):
                if idx >= 0:
                    twist[k] = a[idx] * s
            for k, (idx, s) in enumerate(zip(cfg.axis_angular, ang)):
                if idx >= 0:
                    twist[3 + k] = a[idx] * s
        return JoyCommand(twist, enabled=enabled, turbo=turbo, clipped=clipped)

    # -- integration -----------------------------------------------------------------------

    def step(self, now: float) -> TeleopStep:
        """Advance the target to time ``now`` [s] and return it with the reason it holds, if any.

        The twist is integrated exactly as a piecewise-constant signal: each Joy message takes
        effect at its arrival time (:meth:`on_joy` first advances to it with the previous
        twist), and motion ends exactly ``timeout_s`` after the last valid Joy, whatever the
        phase of the caller's timer.
        """
        cfg = self.config
        _, clamped = self._advance(now)
        self._clamped = ()
        if self._target is None:
            return TeleopStep(None, moving=False, hold_reason='waiting for the measured EE pose')
        # "Moving" since the previous step(), including advances made by on_joy/on_measured in
        # between (the last increment before a deadman release happens there).
        moved = self._target is not self._stepped_target
        self._stepped_target = self._target
        reason = ''
        if now - self._joy_time > cfg.timeout_s:
            reason = ('no Joy message yet' if self._joy_time == -math.inf else
                      f'joystick timeout: no valid Joy for {now - self._joy_time:.2f} s '
                      f'(> timeout_s = {cfg.timeout_s:g} s)')
        elif cfg.state_timeout_s > 0.0 and now - self._measured_time > cfg.state_timeout_s:
            reason = (f'measured EE pose is {now - self._measured_time:.2f} s old '
                      f'(> state_timeout_s = {cfg.state_timeout_s:g} s)')
        return TeleopStep(self._target, moving=moved, hold_reason=reason, clamped=clamped)

    def _advance(self, now: float) -> tuple[bool, tuple[str, ...]]:
        """Integrate the current twist from the last advance up to ``now``; (moved, clamp reasons)."""
        cfg = self.config
        # A clock that jumps back (a looping bag with use_sim_time) just restarts the integration.
        last, self._last_step = self._last_step, now
        if self._target is None or last is None:
            return False, self._clamped
        end = min(now, self._joy_time + cfg.timeout_s)
        if cfg.state_timeout_s > 0.0:
            end = min(end, self._measured_time + cfg.state_timeout_s)
        dt = min(end - last, cfg.max_step_s)
        twist = self._command.twist
        if dt <= 0.0 or not self._command.enabled or not np.any(twist):
            return False, self._clamped
        p, q = self._target.position, self._target.orientation
        v, w = twist[:3], twist[3:]
        if cfg.velocity_frame == 'ee':
            # Body-frame twist: rotate the linear part into hook, compose the rotation on the right.
            p_raw = p + quat_to_matrix(q) @ v * dt
            q_new = quat_normalize(quat_multiply(q, quat_from_rotvec(w * dt)))
        else:
            p_raw = p + v * dt
            q_new = quat_normalize(quat_multiply(quat_from_rotvec(w * dt), q))
        leash = self._measured.position if (self._measured is not None and cfg.max_lead_m > 0.0) else None
        ws = self.workspace
        p_new = ws.clamp(p_raw, previous=p, leash_center=leash, leash_radius=cfg.max_lead_m)
        if not np.allclose(p_new, p_raw, atol=1e-12, rtol=0.0):
            reasons = ws.violations(p_raw)
            if leash is not None:
                lead = float(np.linalg.norm(p_raw - leash))
                if lead > cfg.max_lead_m:
                    reasons.append(f'{lead:.3f} m ahead of the measured EE > max_lead_m {cfg.max_lead_m:g} m')
            self._clamped = tuple(reasons) or ('workspace limit',)
        moved = not (np.array_equal(p_new, p) and np.array_equal(q_new, q))
        if moved:  # identity of the Pose object marks a change (see step())
            self._target = Pose(p_new, q_new)
        return moved, self._clamped


def _worst_mapping(cfg: TeleopConfig) -> str:
    pairs = [(f'axis_linear.{n}', i) for n, i in zip(LINEAR_AXES, cfg.axis_linear)]
    pairs += [(f'axis_angular.{n}', i) for n, i in zip(ANGULAR_AXES, cfg.axis_angular)]
    name, idx = max(pairs, key=lambda t: t[1])
    return f'{name} = {idx}'
