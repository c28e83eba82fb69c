"""SAM admittance interface: platform force tau_p -> reference x_p^des -> cable lengths (docs/design.md §8)."""

from .admittance import Admittance, AdmittanceConfig, AdmittanceState
from .errors import AdmittanceConfigError, AdmittanceError, NonFiniteForceError

__all__ = ['Admittance', 'AdmittanceConfig', 'AdmittanceConfigError', 'AdmittanceError', 'AdmittanceState',
           'NonFiniteForceError']
