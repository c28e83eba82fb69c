"""Exceptions of the emulated EPOS4 drives: one root, subclasses carry the offending values."""

from __future__ import annotations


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
