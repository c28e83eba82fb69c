"""The velocity of a streamed EE target: finite differences of consecutive stamped poses.

``geometry_msgs/PoseStamped`` carries no velocity, but a stream of them (sam-trajectory's samples,
sam-teleop's integrated twist) moves at one, and the whole-body controller tracks it
(:meth:`sam_wbc.controller.WholeBodyController.set_ee_target_velocity`): without it the COM lags a
moving EE by ``~0.9 v D/K`` of the COM task. The twist of target ``k`` is

    v_k = (p_k - p_{k-1}) / (t_k - t_{k-1}),   w_k = log(R_k R_{k-1}^T) / (t_k - t_{k-1})

in ``hook`` (``w`` the angular velocity of the frame ``ee``, as the rows of the EE Jacobian), from
the targets' own stamps (their sample times), not from their arrival. A pose is taken as part of
a stream only when it follows the previous one by at most ``max_interval_s`` at a plausible speed;
anything else (a first target, a one-shot target, a jump, an unstamped or out-of-order pose) is a
target at rest. A stream that stops (the teleop's operator lets go, a trajectory ends) is at rest
once no pose came for ``expiry_periods`` of its own period.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin


@dataclass(frozen=True)
class TargetVelocityLimits:
    """When consecutive targets form a stream (all > 0)."""

    #: longest interval between two stamps of one stream [s] (sam-teleop 20 ms, sam-trajectory <= 10 ms)
    max_interval_s: float = 0.1
    #: faster than this the pair is a jump, not a stream [m/s] (the arm's own limit is ~1 m/s)
    max_speed_mps: float = 1.0
    #: and [rad/s]
    max_angular_speed_rps: float = 3.0
    #: the stream is at rest after this many of its periods without a pose [-]
    expiry_periods: float = 2.5

    def __post_init__(self) -> None:
        for name in ('max_interval_s', 'max_speed_mps', 'max_angular_speed_rps', 'expiry_periods'):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0.0):
                msg = f'{name} must be a finite number > 0, got {v!r}'
                raise ValueError(msg)


class TargetVelocity:
    """Estimates the twist of a stamped EE target stream (module doc)."""

    def __init__(self, limits: TargetVelocityLimits | None = None) -> None:
        self.limits = limits if limits is not None else TargetVelocityLimits()
        self._last: tuple[float, np.ndarray, np.ndarray] | None = None
        self._valid_until = -math.inf
        #: pairs of targets taken as a jump (too fast) rather than a stream
        self.jumps = 0

    def reset(self) -> None:
        """Forget the stream (a hold, a restart): the next target is at rest."""
        self._last = None
        self._valid_until = -math.inf

    def update(self, stamp_s: float, position: np.ndarray, rotation: np.ndarray) -> np.ndarray | None:
        """The twist (6,) [m/s; rad/s] of the target stamped ``stamp_s`` [s], or None (at rest).

        ``stamp_s <= 0`` is an unstamped target: at rest, and it starts no stream.
        """
        lim = self.limits
        p = np.array(position, dtype=float)
        R = np.array(rotation, dtype=float)
        last = self._last
        if not (stamp_s > 0.0 and math.isfinite(stamp_s)):
            self.reset()
            return None
        self._last = (stamp_s, p, R)
        if last is None:
            return None
        dt = stamp_s - last[0]
        if not (0.0 < dt <= lim.max_interval_s):
            self._valid_until = -math.inf
            return None
        v = (p - last[1]) / dt
        w = pin.log3(R @ last[2].T) / dt
        if float(np.linalg.norm(v)) > lim.max_speed_mps or float(np.linalg.norm(w)) > lim.max_angular_speed_rps:
            self.jumps += 1
            self._valid_until = -math.inf
            return None
        self._valid_until = stamp_s + lim.expiry_periods * dt
        return np.concatenate((v, w))

    def expired(self, now_s: float) -> bool:
        """Whether a stream's last twist no longer holds at ``now_s`` [s] (no pose came in time)."""
        return now_s > self._valid_until
