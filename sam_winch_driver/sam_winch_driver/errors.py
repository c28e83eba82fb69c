"""Exceptions of sam_winch_driver: one root, subclasses carry the node and the object at fault.

The core raises these; only the node turns them into logs, status messages or service failures.
"""

from __future__ import annotations

from canopen.sdo.exceptions import SdoAbortedError


class WinchError(Exception):
    """Root of every error raised by sam_winch_driver."""


class ConfigurationError(WinchError, ValueError):
    """A driver setting is invalid (names the setting and its valid range)."""

    def __init__(self, name: str, value: object, valid: str) -> None:
        self.name, self.value, self.valid = name, value, valid
        super().__init__(f'{name} = {value!r} is invalid: {valid}')


class BusOpenError(WinchError):
    """The CAN interface could not be opened (device down, hub not running, ...)."""


class BusLoadError(WinchError):
    """The configured cycle needs more of the bus than ``max_bus_load`` allows."""

    def __init__(self, load: float, limit: float, detail: str) -> None:
        self.load, self.limit, self.detail = load, limit, detail
        super().__init__(
            f'computed CAN bus load {100 * load:.1f} % exceeds max_bus_load {100 * limit:.1f} %: {detail}. '
            'Lengthen sync_period_s, raise the bitrate or the TPDO2 divider, or lengthen heartbeat_period_s')


def abort_meaning(code: int) -> str:
    """Readable meaning of an SDO abort code (CiA 301 §7.2.4.3.17), or 'unknown abort code'."""
    return SdoAbortedError.CODES.get(code, 'unknown abort code')


class SdoConfigError(WinchError):
    """An SDO transfer to configure a drive failed; names the node, object and reason.

    ``abort_code`` is the SDO abort code the drive answered with, or None when the drive did not
    answer at all (then :class:`DriveNotRespondingError` is raised instead).
    """

    def __init__(self, node_id: int, index: int, subindex: int, name: str, action: str,
                 abort_code: int | None, reason: str) -> None:
        self.node_id, self.index, self.subindex, self.object_name = node_id, index, subindex, name
        self.action, self.abort_code, self.reason = action, abort_code, reason
        code = f' (abort code 0x{abort_code:08X})' if abort_code is not None else ''
        super().__init__(f'node {node_id}: SDO {action} of 0x{index:04X}:{subindex:02X} {name} failed{code}: {reason}')


class DriveNotRespondingError(SdoConfigError):
    """A drive never answered (no boot-up, no SDO response, no heartbeat) within the timeout."""

    def __init__(self, node_id: int, what: str, *, index: int = 0, subindex: int = 0,
                 name: str = '', action: str = '') -> None:
        self.what = what
        WinchError.__init__(self, f'node {node_id} does not respond: {what}')
        self.node_id, self.index, self.subindex, self.object_name = node_id, index, subindex, name
        self.action, self.abort_code, self.reason = action, None, what


class VerificationError(SdoConfigError):
    """A value read back after writing it differs (e.g. 0x6061 after writing 0x6060)."""

    def __init__(self, node_id: int, index: int, subindex: int, name: str, expected: int, actual: int) -> None:
        self.expected, self.actual = expected, actual
        super().__init__(node_id, index, subindex, name, 'verification', None,
                         f'expected {expected}, read back {actual}')


class StateTransitionError(WinchError):
    """A CiA 402 transition (enable, fault reset) did not complete in time; names each late drive."""

    def __init__(self, goal: str, stuck: dict[int, str], timeout: float) -> None:
        self.goal, self.stuck, self.timeout = goal, stuck, timeout
        where = ', '.join(f'node {n} in {s}' for n, s in stuck.items())
        super().__init__(f'{goal} not reached within {timeout:.2f} s: {where}')


class DriverStateError(WinchError):
    """An operation is not possible in the driver's current state (e.g. enable while faulted)."""


class CommandError(WinchError, ValueError):
    """A winch command was rejected (wrong length, NaN/Inf); the last good command is held."""
