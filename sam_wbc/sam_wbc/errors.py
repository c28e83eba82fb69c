"""Exceptions of sam_wbc: one root (:class:`WbcError`), subclasses carry the offending values.

The core raises them; the node turns them into throttled logs (bad input) or a start-up failure
(bad configuration). Nothing in the core catches its own errors.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from sam_node.params import ParameterError


class WbcError(Exception):
    """Root of every error raised by sam_wbc."""


class WbcConfigError(WbcError, ParameterError):
    """A configuration value (ROS parameter) is out of its valid range (names it, its value and the range)."""


class WbcInputError(WbcError, ValueError):
    """Root of the rejected-input errors (the last good command is held)."""


class NonFiniteInputError(WbcInputError):
    """An input holds NaN or Inf."""

    def __init__(self, name: str, values: np.ndarray) -> None:
        self.name, self.values = name, np.asarray(values)
        bad = np.flatnonzero(~np.isfinite(self.values)).tolist()
        super().__init__(f'{name} has non-finite entries at indices {bad}: {self.values.tolist()}')


class InputShapeError(WbcInputError):
    """An input array has the wrong length."""

    def __init__(self, name: str, got: int, expected: int) -> None:
        self.name, self.got, self.expected = name, got, expected
        super().__init__(f'{name} has {got} entries, expected {expected}')


class JointNamesError(WbcInputError):
    """A JointState does not name exactly the expected joints."""

    def __init__(self, got: Sequence[str], expected: Sequence[str]) -> None:
        self.got, self.expected = list(got), list(expected)
        missing = sorted(set(expected) - set(got))
        extra = sorted(set(got) - set(expected))
        super().__init__(f'joint names {self.got} do not match {self.expected} '
                         f'(missing {missing}, unexpected {extra})')


class QuaternionNormError(WbcInputError):
    """A target orientation quaternion is not normalised (within the tolerance)."""

    def __init__(self, norm: float, tolerance: float) -> None:
        self.norm, self.tolerance = norm, tolerance
        super().__init__(f'target quaternion has norm {norm:.6g}, expected 1 +- {tolerance:g}')


class WorkspaceError(WbcInputError):
    """A target position lies outside the configured EE workspace."""

    def __init__(self, position: np.ndarray, reason: str) -> None:
        self.position, self.reason = np.asarray(position), reason
        super().__init__(f'target position {self.position.round(4).tolist()} m (frame hook) rejected: {reason}')


class FrameError(WbcInputError):
    """A stamped input is expressed in another frame than the expected one."""

    def __init__(self, got: str, expected: str) -> None:
        self.got, self.expected = got, expected
        super().__init__(f'input in frame {got!r}, expected {expected!r}')


# the teleop, joystick and trajectory modules


class TeleopError(WbcError, ValueError):
    """Root of the errors of the teleop, joystick and trajectory modules (under ``sam_wbc``'s ``WbcError``)."""


class ParameterError(TeleopError, WbcConfigError):
    """A configuration value is outside its valid range; names the parameter and the range.

    A :class:`WbcConfigError`, so one ``except WbcConfigError`` covers every sam_wbc node.
    """

    def __init__(self, name: str, value: object, valid: str) -> None:
        WbcConfigError.__init__(self, name, value, valid)


class InputRejected(TeleopError, WbcInputError):
    """An input message (Joy, measured pose) is unusable; ``reason`` says why, for the log."""

    def __init__(self, source: str, reason: str) -> None:
        self.source, self.reason = source, reason
        WbcError.__init__(self, f'{source}: {reason}')
