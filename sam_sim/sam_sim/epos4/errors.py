"""Exceptions of the emulated EPOS4 drives: one root, subclasses carry the offending values."""

from __future__ import annotations

import math


class Epos4Error(Exception):
    """Root of every error raised by :mod:`sam_sim.epos4` (not the CAN-side faults it emulates)."""


class Epos4ConfigError(Epos4Error, ValueError):
    """A constructor argument or runner option is outside its valid range."""

    def __init__(self, name: str, value: object, valid: str) -> None:
        self.name, self.value, self.valid = name, value, valid
        super().__init__(f'{name} = {value!r} is invalid: expected {valid}')


class Epos4InputError(Epos4Error, ValueError):
    """A call into the emulator (time step, tension, fault name) has an invalid value."""

    def __init__(self, name: str, value: object, expected: str) -> None:
        self.name, self.value, self.expected = name, value, expected
        super().__init__(f'{name} must be {expected}, got {value!r}')


def _as_float(x: object) -> float:
    """``x`` as a float for the input checks; NaN where it is not a number (the check rejects it)."""
    try:
        return float(x)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return math.nan
