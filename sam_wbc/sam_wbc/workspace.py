"""Where EE targets may go (no rclpy): :class:`Workspace` (a box in frame ``hook``, a reach
sphere around the arm shoulder, an optional leash) and the shoulder and reach of the arm from the
robot description (:func:`shoulder_offset`, :func:`arm_reach`), shared by teleop and the
trajectory generator."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .errors import InputRejected, ParameterError

#: axis names of the box limits, for the clamp warnings
AXES = ('x', 'y', 'z')


@dataclass(frozen=True)
class Workspace:
    """Where EE targets may go, in frame ``hook``.

    A box ``[lower, upper]`` [m] intersected with a reach sphere of ``reach_radius`` [m] around
    ``reach_center`` [m] (the arm base at the nominal platform position; ``reach_radius = 0``
    disables the sphere). :meth:`clamp` keeps a target inside; a target that is already outside
    (e.g. anchored on a measured pose outside the box) is never pulled in with a jump: it may
    only move towards the inside.
    """

    lower: np.ndarray
    upper: np.ndarray
    reach_center: np.ndarray = field(default_factory=lambda: np.zeros(3))
    reach_radius: float = 0.0

    #: Alternating-projection sweeps of :meth:`clamp` (each sweep is a few vector operations).
    PROJECTION_SWEEPS = 200

    def __post_init__(self) -> None:
        for name, v in (('workspace_min', self.lower), ('workspace_max', self.upper),
                        ('reach_center', self.reach_center)):
            a = np.asarray(v, dtype=float)
            if a.shape != (3,) or not np.all(np.isfinite(a)):
                raise ParameterError(name, _listify(v), 'three finite numbers [m] (x, y, z in hook)')
            object.__setattr__(self, {'workspace_min': 'lower', 'workspace_max': 'upper',
                                      'reach_center': 'reach_center'}[name], a)
        if not np.all(self.lower < self.upper):
            raise ParameterError('workspace_max', self.upper.tolist(),
                                 f'> workspace_min {self.lower.tolist()} on every axis')
        if not (math.isfinite(self.reach_radius) and self.reach_radius >= 0.0):
            raise ParameterError('reach_radius_m', self.reach_radius, '>= 0 m (0 disables the reach sphere)')

    def recentred(self, reach_center: np.ndarray) -> Workspace:
        """The same limits with the reach sphere around ``reach_center`` [m] (hook)."""
        c = np.asarray(reach_center, dtype=float)
        if c.shape != (3,) or not np.all(np.isfinite(c)):
            raise InputRejected('reach_center', f'not three finite numbers: {c.tolist()}')
        return Workspace(self.lower, self.upper, reach_center=c, reach_radius=self.reach_radius)

    def contains(self, p: np.ndarray, *, tol: float = 1e-9) -> bool:
        """True when ``p`` [m] is inside the box and the reach sphere."""
        inside = bool(np.all(p >= self.lower - tol) and np.all(p <= self.upper + tol))
        if self.reach_radius > 0.0:
            inside = inside and float(np.linalg.norm(p - self.reach_center)) <= self.reach_radius + tol
        return inside

    def violations(self, p: np.ndarray) -> list[str]:
        """Readable reasons why ``p`` is outside (empty when inside), for the clamp warning."""
        out = []
        for i, ax in enumerate(AXES):
            if p[i] < self.lower[i] - 1e-9:
                out.append(f'{ax} = {p[i]:.3f} < {self.lower[i]:.3f} m')
            elif p[i] > self.upper[i] + 1e-9:
                out.append(f'{ax} = {p[i]:.3f} > {self.upper[i]:.3f} m')
        if self.reach_radius > 0.0:
            r = float(np.linalg.norm(p - self.reach_center))
            if r > self.reach_radius + 1e-9:
                out.append(f'{r:.3f} m from the shoulder > reach {self.reach_radius:.3f} m')
        return out

    def clamp(self, p: np.ndarray, previous: np.ndarray | None = None, *,
              leash_center: np.ndarray | None = None, leash_radius: float = 0.0) -> np.ndarray:
        """Nearest-enough point of the allowed set to ``p`` [m].

        ``previous`` is the last published target: each limit is relaxed to include it, so a
        target outside the workspace can move inwards but never further out, and never jumps.
        ``leash_center``/``leash_radius`` add a sphere around the measured EE (0 = no leash).
        The sets are convex, so alternating projections converge to a point of their
        intersection; a few sweeps are enough at the step sizes of teleoperation.
        """
        lo, hi = self.lower, self.upper
        spheres: list[tuple[np.ndarray, float]] = []
        # Order matters when the sets barely intersect: the leash (a soft limit) first, then the
        # reach sphere, then the box last. Clipping to a box never moves a point away from a
        # centre inside the box, so box and reach limits hold exactly; the leash to ~1e-9 m.
        if leash_center is not None and leash_radius > 0.0:
            spheres.append((np.asarray(leash_center, dtype=float), leash_radius))
        if self.reach_radius > 0.0:
            spheres.append((self.reach_center, self.reach_radius))
        if previous is not None:
            lo, hi = np.minimum(lo, previous), np.maximum(hi, previous)
            spheres = [(c, max(r, float(np.linalg.norm(previous - c)))) for c, r in spheres]
        q = np.asarray(p, dtype=float)
        for _ in range(self.PROJECTION_SWEEPS):
            start = q
            for c, r in spheres:
                d = q - c
                n = float(np.linalg.norm(d))
                if n > r:
                    q = c + d * (r / n)
            q = np.clip(q, lo, hi)
            if np.allclose(q, start, atol=1e-12, rtol=0.0):
                break
        return q


def _listify(v: Any) -> Any:
    try:
        return np.asarray(v, dtype=float).tolist()
    except (TypeError, ValueError):
        return v


def _rpy_matrix(rpy: np.ndarray) -> np.ndarray:
    r, p, y = (float(v) for v in rpy)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def shoulder_offset(cfg: Any) -> np.ndarray:
    """The LWR shoulder (joints 1 and 2 intersect there) relative to the platform centre C [m], in ``hook``.

    Valid with the platform horizontal (the controller's assumption); from ``sam.yaml``
    (``cfg`` is a ``sam_description.SamConfig``).
    """
    offsets = np.asarray(cfg.arm.joint_offsets, dtype=float)
    mount = np.asarray(cfg.platform.arm_mount_xyz, dtype=float)
    return mount + _rpy_matrix(np.asarray(cfg.platform.arm_mount_rpy)) @ np.array([0.0, 0.0, offsets[:2].sum()])


def arm_reach(cfg: Any) -> tuple[np.ndarray, float]:
    """Shoulder point [m] in ``hook`` with the platform at its nominal position, and the arm's reach [m].

    The LWR's joints 1 and 2 intersect on the base axis, so every EE position lies within
    (upper arm + forearm + wrist + flange + tool) of that point: a much tighter bound than a
    sphere around the base. The platform moves under the COM task: the nodes re-centre the
    sphere on ``platform_position + shoulder_offset`` from each ``WbcState``.
    """
    offsets = np.asarray(cfg.arm.joint_offsets, dtype=float)
    shoulder = np.asarray(cfg.platform.nominal_position, dtype=float) + shoulder_offset(cfg)
    return shoulder, float(offsets[2:].sum() + float(cfg.arm.tool_length))
