"""The commissioning report's types: what ``sam-winch-commission`` found on the bus, per drive
and in all, as :func:`~.commission.commission` returns it and ``--json`` prints it."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

from .errors import WinchError

ERROR, WARNING, INFO = 'error', 'warning', 'info'


class CommissionError(WinchError):
    """Commissioning cannot go on (e.g. ``--write`` while a master runs on the bus)."""


@dataclass
class Finding:
    """One thing that differs from what the driver expects (or is worth knowing)."""

    severity: str  #: 'error', 'warning' or 'info'
    node_id: int | None  #: None: the bus as a whole
    check: str  #: e.g. 'node id', 'object', 'setting', 'pdo', 'heartbeat', 'identity', 'state'
    message: str
    expected: str = ''
    actual: str = ''


@dataclass
class ObjectCheck:
    """One object the driver relies on, as found on the drive."""

    key: str  #: '0x6041:00'
    name: str
    data_type: str  #: the driver's (e.g. 'UNSIGNED16')
    access: str  #: the driver's ('rw', 'ro', 'const')
    present: bool = False
    size: int | None = None  #: bytes the drive answered with
    size_ok: bool = False
    write_checked: bool = False  #: written back with the value read
    writable: bool | None = None  #: result of that write (None: not probed)
    note: str = ''


@dataclass
class PdoReading:
    """One PDO as configured on the drive, beside the driver's."""

    name: str  #: 'RPDO1' .. 'TPDO4'
    cob_id: int | None = None
    valid: bool = False
    trans_type: int | None = None
    entries: list[str] = field(default_factory=list)  #: '0x6041:00/16'
    expected: str = ''
    matches: bool = False


@dataclass
class DriveReport:
    node_id: int
    name: str  #: 'winch_1', or '' for a node the driver does not expect
    expected: bool
    answers_sdo: bool = False
    nmt_state: str = 'LOST'  #: from its heartbeat during the scan
    heartbeat_ms: int | None = None  #: 0x1017
    heartbeat_measured_ms: float | None = None  #: median gap of its heartbeats during the scan
    vendor_id: int | None = None
    product_code: int | None = None
    revision: int | None = None
    serial: int | None = None
    firmware_version: str = ''  #: from the revision number's upper 16 bits
    device_type: int | None = None
    device_name: str = ''
    hardware_version: str = ''  #: 0x1009, '' when the drive lacks it (versions_missing says why)
    software_version: str = ''  #: 0x100A, likewise
    versions_missing: list[str] = field(default_factory=list)  #: '0x1009 hardware version: SDO abort ...'
    supported_modes: int | None = None
    statusword: int | None = None
    state: str = ''
    error_code: int | None = None
    error_history: list[str] = field(default_factory=list)  #: '0x8611 following error', newest first
    settings: list[dict[str, Any]] = field(default_factory=list)  #: key, name, expected, actual, ok
    pdos: list[PdoReading] = field(default_factory=list)
    objects: list[ObjectCheck] = field(default_factory=list)
    written: list[str] = field(default_factory=list)  #: what --write wrote
    saved: bool = False


@dataclass
class CommissionReport:
    interface: str
    channel: str
    bitrate: int
    expected_node_ids: list[int]
    answering_node_ids: list[int] = field(default_factory=list)
    master_heard: bool = False  #: a heartbeat of DriverConfig.master_node_id was on the bus
    error_frames: int = 0  #: CAN error frames heard during the scan (SocketCAN delivers them)
    error_frame_classes: list[str] = field(default_factory=list)  #: e.g. 'bus error', 'no acknowledgement'
    drives: list[DriveReport] = field(default_factory=list)
    findings: list[Finding] = field(default_factory=list)
    wrote: bool = False
    saved: bool = False

    def of(self, severity: str) -> list[Finding]:
        return [f for f in self.findings if f.severity == severity]

    @property
    def ok(self) -> bool:
        """Nothing differs from what the driver expects (no error, no warning)."""
        return not self.of(ERROR) and not self.of(WARNING)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d['ok'] = self.ok
        d['errors'], d['warnings'] = len(self.of(ERROR)), len(self.of(WARNING))
        return d
