"""Exceptions of sam_admittance: one root (:class:`AdmittanceError`), subclasses carry the values."""

from __future__ import annotations

import numpy as np


class AdmittanceError(Exception):
    """Root of every error raised by sam_admittance."""


class AdmittanceConfigError(AdmittanceError, ValueError):
    """A configuration value (ROS parameter) is out of its valid range."""

    def __init__(self, name: str, value: object, valid: str) -> None:
        self.name, self.value, self.valid = name, value, valid
        super().__init__(f'parameter {name!r} = {value!r} is invalid: expected {valid}')


class NonFiniteForceError(AdmittanceError, ValueError):
    """The platform force is not three finite numbers."""

    def __init__(self, force: np.ndarray) -> None:
        self.force = np.asarray(force)
        super().__init__(f'platform force must be 3 finite numbers [N], got {self.force.tolist()}')
