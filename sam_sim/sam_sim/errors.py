"""Exceptions of sam_sim: one root, subclasses carry the offending values."""

from __future__ import annotations

import numpy as np


class SimError(Exception):
    """Root of every error raised by sam_sim (outside the emulated drives' own errors)."""


class SimConfigError(SimError, ValueError):
    """A simulator parameter is outside its valid range."""

    def __init__(self, name: str, value: object, valid: str) -> None:
        self.name, self.value, self.valid = name, value, valid
        super().__init__(f'parameter {name!r} = {value!r} is invalid: expected {valid}')


class SimInputError(SimError, ValueError):
    """A command to the simulator (torques, wrench, lengths) has the wrong shape or is not finite."""

    def __init__(self, name: str, value: object, expected: str) -> None:
        self.name, self.value, self.expected = name, value, expected
        shown = np.array2string(np.asarray(value, dtype=float).ravel()[:14], precision=4) \
            if np.size(value) else repr(value)
        super().__init__(f'{name} must be {expected}, got {shown}')


class SimDivergedError(SimError, RuntimeError):
    """The integration produced a non-finite state (the step is rejected, the state kept)."""

    def __init__(self, t: float, q: np.ndarray, v: np.ndarray) -> None:
        self.t, self.q, self.v = t, q, v
        super().__init__(f'the simulation diverged at t = {t:.6f} s (non-finite accelerations)')
