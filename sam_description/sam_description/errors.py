"""Exceptions of sam_description: one root per subsystem, subclasses carry the offending values."""

from __future__ import annotations

import numpy as np


class SamDescriptionError(Exception):
    """Root of every error raised by sam_description."""


class ConfigError(SamDescriptionError, ValueError):
    """The constants file is missing, malformed, or a value is out of its valid range."""


class ModelError(SamDescriptionError):
    """A URDF could not be generated or loaded."""


class RiggingError(SamDescriptionError, ValueError):
    """Root of the rigging kinematics errors."""


def _fmt(values: np.ndarray, limit: int = 5) -> str:
    flat = np.asarray(values).reshape(-1, np.asarray(values).shape[-1]) if np.ndim(values) > 1 else values
    rows = [np.array2string(np.asarray(v), precision=6, separator=', ') for v in flat[:limit]]
    more = f' ... (+{len(flat) - limit} more)' if len(flat) > limit else ''
    return '; '.join(rows) + more


class RiggingShapeError(RiggingError):
    """An input does not have the expected trailing dimension."""

    def __init__(self, name: str, shape: tuple[int, ...], expected: str) -> None:
        self.name, self.shape, self.expected = name, shape, expected
        super().__init__(f'{name} must have shape {expected}, got {shape}')


class NonFiniteInputError(RiggingError):
    """An input holds NaN or Inf; ``indices`` are the offending samples."""

    def __init__(self, name: str, indices: np.ndarray, values: np.ndarray) -> None:
        self.name, self.indices, self.values = name, indices, values
        super().__init__(f'{name} has non-finite values at samples {indices.tolist()[:10]}: {_fmt(values)}')


class NoIntersectionError(RiggingError):
    """Three cable lengths whose spheres do not meet: no real platform position exists."""

    def __init__(self, indices: np.ndarray, lengths: np.ndarray) -> None:
        self.indices, self.lengths = indices, lengths
        super().__init__(
            f'cable lengths have no real intersection (no platform position) at samples '
            f'{indices.tolist()[:10]}: lengths [m] {_fmt(lengths)}')


class CableRangeError(RiggingError):
    """Cable lengths outside the allowed range, where clamping was not asked for."""

    def __init__(self, indices: np.ndarray, lengths: np.ndarray, lo: float, hi: float) -> None:
        self.indices, self.lengths, self.lo, self.hi = indices, lengths, lo, hi
        super().__init__(
            f'cable lengths outside [{lo}, {hi}] m at samples {indices.tolist()[:10]}: {_fmt(lengths)}')
