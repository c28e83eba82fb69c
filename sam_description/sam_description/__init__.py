"""SAM model description: physical constants, URDFs, Pinocchio loaders and rigging kinematics."""

from .config import SamConfig, load_config
from .errors import (CableRangeError, ConfigError, ModelError, NoIntersectionError, NonFiniteInputError,
                     RiggingError, RiggingShapeError, SamDescriptionError)
from .rigging import IkResult, Rigging, Tilt, as_vectors

__all__ = [
    'CableRangeError', 'ConfigError', 'IkResult', 'ModelError', 'NoIntersectionError', 'NonFiniteInputError',
    'Rigging', 'RiggingError', 'RiggingShapeError', 'SamConfig', 'SamDescriptionError', 'Tilt', 'as_vectors',
    'load_config',
]
