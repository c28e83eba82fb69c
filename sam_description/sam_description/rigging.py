"""Kinematics of SAM's three-cable rigging: the one implementation every package uses (docs/design.md §6).

Notation. ``x_p = [x_c, y_c, z_c]`` is the platform centre C relative to the hook A, in frame
``hook`` (gravity aligned, z up; ``z_c < 0``). ``a_i`` are the cable attachment points on the
platform, in frame ``platform``. With the platform horizontal (R = I) cable i runs from A to
``x_p + a_i``, so ``l_i = ||x_p + a_i||`` (IK). FK trilaterates A in the platform frame from the
three lengths (spheres of radius l_i around a_i, solution above the attachment plane), and
``x_p = -A_platform``. Because the cables all meet at A, the platform with its arm is a rigid
pendulum hinged at A: in static equilibrium its COM hangs straight below A, which fixes the tilt.

Every function is vectorised over any leading sample dimensions: ``(..., 3)`` in, ``(..., 3)``
out, no Python loop per sample.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .config import SamConfig, load_config
from .errors import CableRangeError, NoIntersectionError, NonFiniteInputError, RiggingShapeError


def as_vectors(name: str, x: object, dim: int = 3) -> np.ndarray:
    """Return ``x`` as a float array of shape ``(..., dim)``; raise a RiggingError naming it if not.

    Rejects wrong trailing dimensions and NaN/Inf, reporting the offending samples.
    """
    try:
        a = np.asarray(x, dtype=float)
    except (TypeError, ValueError) as exc:
        raise RiggingShapeError(name, np.shape(x) if hasattr(x, '__len__') else (), f'(..., {dim})') from exc
    if a.ndim == 0 or a.shape[-1] != dim:
        raise RiggingShapeError(name, a.shape, f'(..., {dim})')
    if np.isfinite(a).all():  # the common case, checked cheaply (control-loop hot path)
        return a
    finite = np.isfinite(a).all(axis=-1)
    if not finite.all():
        bad = np.argwhere(~finite)
        idx = bad[:, 0] if a.ndim > 1 else np.array([0])
        raise NonFiniteInputError(name, idx, a[~finite] if a.ndim > 1 else a[None])
    return a


class IkResult(NamedTuple):
    """Cable lengths for platform positions, with a per-cable range flag."""

    lengths: np.ndarray  #: (..., 3) cable lengths l_i [m] (not clamped)
    in_range: np.ndarray  #: (..., 3) bool, l_i within [length_min, length_max]

    @property
    def ok(self) -> np.ndarray:
        """(...,) bool: every cable of the sample in range."""
        return self.in_range.all(axis=-1)


class Tilt(NamedTuple):
    """Static-equilibrium platform orientation, R = R_y(pitch) R_x(roll) (hook <- platform)."""

    roll: np.ndarray  #: (...,) rotation about x [rad]
    pitch: np.ndarray  #: (...,) rotation about y [rad]
    angle: np.ndarray  #: (...,) angle between platform z and the vertical [rad]


class Rigging:
    """IK / FK of the three cables, equilibrium tilt, and cable length <-> motor increments.

    Args:
        attachments: (3, 3) attachment points a_i in frame ``platform`` [m].
        length_min, length_max: allowed cable range [m].
        increments_per_meter: motor increments per metre of cable [inc/m].
        length_ref: cable length at 0 increments [m].
        direction: (3,) +1/-1: sign of the increments when paying out cable.
    """

    def __init__(self, attachments: np.ndarray, *, length_min: float, length_max: float,
                 increments_per_meter: float, length_ref: float,
                 direction: np.ndarray | None = None) -> None:
        a = np.asarray(attachments, dtype=float)
        if a.shape != (3, 3):
            raise RiggingShapeError('attachments', a.shape, '(3, 3)')
        self.attachments = a
        self._attachments_list = [tuple(float(c) for c in row) for row in a]
        self.length_min = float(length_min)
        self.length_max = float(length_max)
        self.increments_per_meter = float(increments_per_meter)
        self.length_ref = float(length_ref)
        self.direction = np.ones(3) if direction is None else np.asarray(direction, dtype=float)
        # Trilateration frame fixed by the attachment points (precomputed once).
        a1, a2, a3 = a
        d = np.linalg.norm(a2 - a1)
        ex = (a2 - a1) / d
        i = ex @ (a3 - a1)
        ey_raw = a3 - a1 - i * ex
        j = np.linalg.norm(ey_raw)
        if d < 1e-9 or j < 1e-9:
            msg = f'attachment points are collinear: {a.tolist()}'
            raise RiggingShapeError('attachments', a.shape, msg)
        ey = ey_raw / j
        ez = np.cross(ex, ey)
        if ez[2] < 0.0:  # "above the platform" = +z of the platform frame
            ez = -ez
        self._tri = (a1, ex, ey, ez, d, i, j)
        self._tri_scalar = (tuple(map(float, a1)), tuple(map(float, ex)), tuple(map(float, ey)),
                            tuple(map(float, ez)), float(d), float(i), float(j))

    @classmethod
    def from_config(cls, config: SamConfig | None = None) -> Rigging:
        cfg = config if config is not None else load_config()
        return cls(cfg.platform.attachments, length_min=cfg.cable.length_min,
                   length_max=cfg.cable.length_max,
                   increments_per_meter=cfg.winch.increments_per_meter,
                   length_ref=cfg.winch.length_ref, direction=cfg.winch.direction)

    # ---------------------------------------------------------------- IK / FK
    def ik(self, x_p: np.ndarray) -> IkResult:
        """Cable lengths for platform positions ``x_p`` (..., 3) [m] in ``hook``, platform horizontal."""
        x = as_vectors('x_p', x_p)
        lengths = np.linalg.norm(x[..., None, :] + self.attachments, axis=-1)
        return IkResult(lengths, self.in_range(lengths))

    def ik_with_jacobian(self, x_p: np.ndarray) -> tuple[IkResult, np.ndarray]:
        """``ik(x_p)`` and ``ik_jacobian(x_p)`` from one evaluation of the cable vectors (hot path).

        A single (3,) sample takes a scalar path (a control step must not pay numpy's per-call
        overhead for nine numbers); arrays of samples take the vectorised one.
        """
        if isinstance(x_p, np.ndarray) and x_p.shape == (3,):
            x0, x1, x2 = float(x_p[0]), float(x_p[1]), float(x_p[2])
            if math.isfinite(x0) and math.isfinite(x1) and math.isfinite(x2):
                l_list, rows = self.ik_jacobian_single(x0, x1, x2)
                lengths = np.array(l_list)
                ok = (lengths >= self.length_min) & (lengths <= self.length_max)
                return IkResult(lengths, ok), np.array(rows)
        x = as_vectors('x_p', x_p)
        v = x[..., None, :] + self.attachments
        lengths = np.sqrt(np.einsum('...ij,...ij->...i', v, v))
        ok = (lengths >= self.length_min) & (lengths <= self.length_max)
        return IkResult(lengths, ok), v / lengths[..., None]

    def ik_jacobian_single(self, x0: float, x1: float, x2: float) -> tuple[list[float], list[tuple[float, float, float]]]:
        """Scalar IK and IK Jacobian of one finite platform position (x0, x1, x2) [m] in ``hook``.

        Returns the three cable lengths [m] and the rows of ``dl/dx_p`` (unit vectors along the
        cables) as Python floats: the per-step path of a controller, which must not pay numpy's
        per-call overhead for nine numbers. The caller guarantees finite input; the values are
        those of :meth:`ik_with_jacobian`.
        """
        lengths: list[float] = []
        rows: list[tuple[float, float, float]] = []
        for a0, a1, a2 in self._attachments_list:
            v0, v1, v2 = x0 + a0, x1 + a1, x2 + a2
            n = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
            lengths.append(n)
            rows.append((v0 / n, v1 / n, v2 / n))
        return lengths, rows

    def ik_jacobian(self, x_p: np.ndarray) -> np.ndarray:
        """dl/dx_p (..., 3, 3): row i is the unit vector along cable i, l_dot = J x_dot."""
        x = as_vectors('x_p', x_p)
        v = x[..., None, :] + self.attachments
        return v / np.linalg.norm(v, axis=-1, keepdims=True)

    def fk(self, lengths: np.ndarray) -> np.ndarray:
        """Platform positions x_p (..., 3) [m] from cable lengths (..., 3) [m], by trilateration.

        Raises:
            NoIntersectionError: for samples whose three spheres do not meet.
        """
        return -self.anchor_in_platform(lengths)

    def anchor_in_platform(self, lengths: np.ndarray) -> np.ndarray:
        """Position of the hook A in frame ``platform`` (..., 3) [m] from the cable lengths."""
        if isinstance(lengths, np.ndarray) and lengths.shape == (3,):
            p = self._anchor_single(lengths)
            if p is not None:
                return p
        l = as_vectors('lengths', lengths)
        if np.any(l <= 0.0):
            idx = np.argwhere((l <= 0.0).any(axis=-1)).ravel() if l.ndim > 1 else np.array([0])
            raise NoIntersectionError(idx, l[idx] if l.ndim > 1 else l[None])
        a1, ex, ey, ez, d, i, j = self._tri
        l1, l2, l3 = l[..., 0] ** 2, l[..., 1] ** 2, l[..., 2] ** 2
        x = (l1 - l2 + d * d) / (2.0 * d)
        y = (l1 - l3 + i * i + j * j) / (2.0 * j) - (i / j) * x
        z2 = l1 - x * x - y * y
        tol = -1e-12 * l1  # round-off of an exactly planar solution
        bad = z2 < tol
        if np.any(bad):
            idx = np.argwhere(np.atleast_1d(bad)).ravel()
            raise NoIntersectionError(idx, l.reshape(-1, 3)[idx])
        z = np.sqrt(np.maximum(z2, 0.0))
        return a1 + x[..., None] * ex + y[..., None] * ey + z[..., None] * ez

    def _anchor_single(self, lengths: np.ndarray) -> np.ndarray | None:
        """Scalar trilateration of one sample (the simulator's per-step call); None = take the checked path."""
        l0, l1, l2 = float(lengths[0]), float(lengths[1]), float(lengths[2])
        if not (l0 > 0.0 and l1 > 0.0 and l2 > 0.0 and math.isfinite(l0 + l1 + l2)):
            return None
        a1, ex, ey, ez, d, i, j = self._tri_scalar
        s0, s1, s2 = l0 * l0, l1 * l1, l2 * l2
        x = (s0 - s1 + d * d) / (2.0 * d)
        y = (s0 - s2 + i * i + j * j) / (2.0 * j) - (i / j) * x
        z2 = s0 - x * x - y * y
        if z2 < -1e-12 * s0:
            return None
        z = math.sqrt(z2) if z2 > 0.0 else 0.0
        return np.array([a1[k] + x * ex[k] + y * ey[k] + z * ez[k] for k in range(3)])

    # ---------------------------------------------------------------- range
    def in_range(self, lengths: np.ndarray) -> np.ndarray:
        """(..., 3) bool: each length within [length_min, length_max]."""
        l = np.asarray(lengths, dtype=float)
        return (l >= self.length_min) & (l <= self.length_max)

    def clamp(self, lengths: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Clamp lengths into the cable range; return (clamped, was_clamped per cable)."""
        l = as_vectors('lengths', lengths)
        c = np.clip(l, self.length_min, self.length_max)
        return c, c != l

    def require_in_range(self, lengths: np.ndarray) -> np.ndarray:
        """Return the lengths, or raise CableRangeError naming the out-of-range samples."""
        l = as_vectors('lengths', lengths)
        ok = self.in_range(l).all(axis=-1)
        if not np.all(ok):
            idx = np.argwhere(np.atleast_1d(~ok)).ravel()
            raise CableRangeError(idx, l.reshape(-1, 3)[idx], self.length_min, self.length_max)
        return l

    # ---------------------------------------------------------------- equilibrium tilt
    def equilibrium_tilt(self, com_platform: np.ndarray, x_p: np.ndarray) -> Tilt:
        """Static platform tilt with the COM hanging under A.

        Args:
            com_platform: (..., 3) system COM (platform + arm) relative to C, in frame ``platform`` [m].
            x_p: (..., 3) platform position from FK (A is at ``-x_p`` in frame ``platform``) [m].

        Returns:
            Tilt with R = R_y(pitch) R_x(roll) mapping ``platform`` to the gravity-aligned frame at A.
            A COM offset towards +x of the platform gives a positive pitch (that side goes down).
        """
        c = as_vectors('com_platform', com_platform)
        x = as_vectors('x_p', x_p)
        d = c + x  # vector A -> COM in the platform frame
        n = np.linalg.norm(d, axis=-1)
        if np.any(n < 1e-12):
            msg = 'the COM coincides with the suspension point A: the tilt is undefined'
            raise RiggingShapeError('com_platform', c.shape, msg)
        u = d / n[..., None]
        pitch = np.arcsin(np.clip(u[..., 0], -1.0, 1.0))
        roll = np.arctan2(-u[..., 1], -u[..., 2])
        angle = np.arctan2(np.linalg.norm(d[..., :2], axis=-1), -d[..., 2])
        return Tilt(roll, pitch, angle)

    @staticmethod
    def tilt_rotation(tilt: Tilt) -> np.ndarray:
        """Rotation matrices (..., 3, 3) of a Tilt (R_y(pitch) R_x(roll))."""
        cr, sr = np.cos(tilt.roll), np.sin(tilt.roll)
        cp, sp = np.cos(tilt.pitch), np.sin(tilt.pitch)
        z, o = np.zeros_like(cr), np.ones_like(cr)
        rx = np.stack([o, z, z, z, cr, -sr, z, sr, cr], axis=-1).reshape(*cr.shape, 3, 3)
        ry = np.stack([cp, z, sp, z, o, z, -sp, z, cp], axis=-1).reshape(*cr.shape, 3, 3)
        return ry @ rx

    # ---------------------------------------------------------------- motor increments
    def lengths_to_increments(self, lengths: np.ndarray) -> np.ndarray:
        """Motor position [inc] (int64, rounded) for cable lengths [m]: (l - l_ref) * inc/m * sign."""
        l = as_vectors('lengths', lengths)
        return np.rint((l - self.length_ref) * self.increments_per_meter * self.direction).astype(np.int64)

    def increments_to_lengths(self, increments: np.ndarray) -> np.ndarray:
        """Cable lengths [m] for motor positions [inc]."""
        inc = as_vectors('increments', increments)
        return self.length_ref + inc * self.direction / self.increments_per_meter

    def rates_to_increments(self, rates: np.ndarray) -> np.ndarray:
        """Motor velocity [inc/s] (float) for cable rates [m/s]."""
        v = as_vectors('rates', rates)
        return v * self.increments_per_meter * self.direction

    def increments_to_rates(self, inc_rates: np.ndarray) -> np.ndarray:
        """Cable rates [m/s] for motor velocities [inc/s]."""
        v = as_vectors('inc_rates', inc_rates)
        return v * self.direction / self.increments_per_meter
