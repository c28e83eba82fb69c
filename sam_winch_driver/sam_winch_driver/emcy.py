"""EMCY (CiA 301 §7.2.7) error codes of the EPOS4 as readable names.

Known EPOS4 codes get maxon's name; anything else is named by its CiA 301 error class so that no
EMCY is ever reported as a bare number.
"""

from __future__ import annotations

from typing import NamedTuple

#: EPOS4 error codes (EPOS4 firmware specification, "Error code" table; docs/design.md §9).
EPOS4_ERRORS: dict[int, str] = {
    0x0000: 'no error',
    0x1000: 'generic error',
    0x2310: 'overcurrent',
    0x3210: 'overvoltage',
    0x3220: 'undervoltage',
    0x4210: 'thermal overload',
    0x5113: 'supply voltage (+5 V) too low',
    0x6100: 'internal software error',
    0x6320: 'software parameter error',
    0x7320: 'position sensor error',
    0x8110: 'CAN overrun (objects lost)',
    0x8111: 'CAN overrun',
    0x8120: 'CAN passive mode',
    0x8130: 'CAN heartbeat / life guard error',
    0x8150: 'CAN transmit COB-ID collision',
    0x81FD: 'CAN bus off',
    0x81FE: 'CAN Rx queue overflow',
    0x81FF: 'CAN Tx queue overflow',
    0x8210: 'PDO length error',
    0x8250: 'RPDO timeout',
    0x8611: 'following error',
    0x8A80: 'negative limit switch',
    0x8A81: 'positive limit switch',
    0xFF02: 'watchdog',
}

#: The drive's error when it misses the master's heartbeat (its 0x1016 consumer timed out).
CAN_HEARTBEAT = 0x8130
#: Errors of the communication, not of the drive or the winch: a stall or an outage of the bus
#: raises them, and a drive that answers again may be reset and re-enabled without a human
#: (heartbeat, CAN passive, bus off, RPDO timeout). Every other code waits for ``recover()``.
COMMUNICATION_ERRORS = frozenset({CAN_HEARTBEAT, 0x8120, 0x81FD, 0x8250})

#: CiA 301 Table 21: error code classes (high byte, then high nibble).
_CLASSES: tuple[tuple[int, int, str], ...] = (
    (0xFF00, 0x0000, 'error reset / no error'),
    (0xFF00, 0x1000, 'generic error'),
    (0xF000, 0x2000, 'current error'),
    (0xF000, 0x3000, 'voltage error'),
    (0xF000, 0x4000, 'temperature error'),
    (0xFF00, 0x5000, 'device hardware error'),
    (0xF000, 0x6000, 'device software error'),
    (0xFF00, 0x7000, 'additional modules error'),
    (0xF000, 0x7000, 'additional modules error'),
    (0xFF00, 0x8100, 'communication error'),
    (0xFF00, 0x8200, 'protocol error'),
    (0xF000, 0x8000, 'monitoring error'),
    (0xFF00, 0x9000, 'external error'),
    (0xFF00, 0xF000, 'additional functions error'),
    (0xFF00, 0xFF00, 'device specific error'),
)


def error_name(code: int) -> str:
    """Readable name of an EMCY / 0x603F error code, e.g. 0x8611 -> 'following error'."""
    if code in EPOS4_ERRORS:
        return EPOS4_ERRORS[code]
    for mask, value, name in _CLASSES:
        if code & mask == value:
            return f'{name} 0x{code:04X}'
    return f'unknown error 0x{code:04X}'


class Emergency(NamedTuple):
    """One decoded EMCY frame."""

    node_id: int
    code: int  #: EMCY error code (u16)
    register: int  #: 0x1001 error register (u8)
    data: bytes  #: manufacturer-specific bytes
    name: str  #: readable name of ``code``
    time: float  #: monotonic reception time [s]

    @property
    def is_reset(self) -> bool:
        """An "error reset / no error" EMCY (code 0x00xx): the drive cleared its errors."""
        return self.code & 0xFF00 == 0
