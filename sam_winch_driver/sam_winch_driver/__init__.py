"""CANopen master (CiA 301/402) for SAM's three EPOS4 winch drives, and a websocket CAN hub.

The core (no rclpy): :class:`~sam_winch_driver.driver.WinchDriver` with
:class:`~sam_winch_driver.config.DriverConfig`; errors derive from
:class:`~sam_winch_driver.errors.WinchError`. The ROS node is :mod:`sam_winch_driver.node`
(``sam-winch-driver``), the hub :mod:`sam_winch_driver.can_hub` (``sam-can-hub``: one way to
share the bus between processes on one host; python-can's ``udp_multicast`` is the other, with
no broker process, and the graph runner's default).
"""

from .busload import BusLoad, frame_bits
from .cia402 import DriveState
from .config import DriverConfig, bus_load_of
from .driver import WinchDriver
from .errors import (
                     BusLoadError,
                     BusOpenError,
                     CommandError,
                     ConfigurationError,
                     DriveNotRespondingError,
                     DriverStateError,
                     SdoConfigError,
                     StateTransitionError,
                     VerificationError,
                     WinchError,
)
from .status import DriverStatus, DriveStatus, Mode

__all__ = [
    'BusLoad', 'BusLoadError', 'BusOpenError', 'CommandError', 'ConfigurationError', 'DriveNotRespondingError',
    'DriveState', 'DriveStatus', 'DriverConfig', 'DriverStateError', 'DriverStatus', 'Mode', 'SdoConfigError',
    'StateTransitionError', 'VerificationError', 'WinchDriver', 'WinchError', 'bus_load_of', 'frame_bits',
]
