"""What the winch driver expects of each EPOS4, as values to check and write (``sam-winch-commission``).

Everything here is derived from the driver's own definitions, never restated: the objects it
accesses are :func:`~sam_winch_driver.objects.master_object_dictionary`; the values it writes at
start-up come from :class:`~sam_winch_driver.config.DriverConfig` and the constants of
:mod:`~sam_winch_driver.objects`; the PDO layouts are :mod:`~sam_winch_driver.pdo`'s. The list of
settings is the sequence of ``WinchDriver._configure`` (SYNC COB-ID, producer and consumer
heartbeat, mode of operation, interpolation period, quick-stop option, following-error window,
then the PDO mapping); ``test_commission.py`` checks it against the values a started driver left
on the emulated drives.
"""

from __future__ import annotations

from dataclasses import dataclass

from canopen.objectdictionary import ODVariable, datatypes

from . import objects as obj
from . import pdo
from .config import DriverConfig

#: CiA 301 0x1010:01 signature "save" (little-endian UNSIGNED32).
STORE_PARAMETERS = 0x1010
SAVE_SIGNATURE = 0x65766173
IDENTITY = 0x1018
DEVICE_NAME, HARDWARE_VERSION, SOFTWARE_VERSION = 0x1008, 0x1009, 0x100A
SUPPORTED_DRIVE_MODES = 0x6502
#: maxon motor ag's CiA vendor id (0x1018:01).
MAXON_VENDOR_ID = 0x000000FB
#: SDO abort codes the report names (CiA 301 §7.2.4.3.17)
ABORT_NOT_IN_OD = 0x06020000
ABORT_NO_SUBINDEX = 0x06090011
ABORT_READ_ONLY = 0x06010002
ABORT_NO_DATA = 0x08000024

#: canopen's data type codes by name, for the report
TYPE_NAMES: dict[int, str] = {getattr(datatypes, n): n for n in dir(datatypes) if n.isupper()
                              and isinstance(getattr(datatypes, n), int) and not n.endswith('_TYPES')}


@dataclass(frozen=True)
class Setting:
    """One value the driver writes at start-up (and ``--write`` writes and may store)."""

    index: int
    subindex: int
    value: int
    name: str
    #: read back from this object instead (0x6061 for 0x6060), or None
    verify_index: int | None = None
    #: a configuration parameter the drive stores (0x1010); False: a run-time value the driver
    #: sets at every start (the mode of operation), so a difference is only worth knowing
    stored: bool = True

    @property
    def key(self) -> str:
        return f'0x{self.index:04X}:{self.subindex:02X}'


def expected_settings(cfg: DriverConfig) -> tuple[Setting, ...]:
    """The driver's SDO configuration of one drive (before the PDO mapping), in its order."""
    value, index = obj.interpolation_period(cfg.sync_period_s)
    return (
        Setting(obj.COB_ID_SYNC, 0, 0x80, 'COB-ID SYNC'),
        Setting(obj.PRODUCER_HEARTBEAT, 0, round(1e3 * cfg.heartbeat_period_s), 'producer heartbeat time [ms]'),
        Setting(obj.CONSUMER_HEARTBEAT, 1, cfg.master_node_id << 16 | round(1e3 * cfg.heartbeat_timeout_s),
                'consumer heartbeat time (master id << 16 | ms)'),
        Setting(obj.MODES_OF_OPERATION, 0, obj.MODE_CSP, 'modes of operation (8 = CSP)',
                verify_index=obj.MODES_OF_OPERATION_DISPLAY, stored=False),
        Setting(obj.INTERPOLATION_PERIOD, 1, value, 'interpolation time period value'),
        Setting(obj.INTERPOLATION_PERIOD, 2, index, 'interpolation time index'),
        Setting(obj.QUICK_STOP_OPTION, 0, obj.QUICK_STOP_STAY, 'quick stop option code'),
        Setting(obj.FOLLOWING_ERROR_WINDOW, 0, cfg.following_error_window, 'following error window [inc]'),
    )


def expected_pdos(cfg: DriverConfig) -> dict[tuple[bool, int], pdo.PdoLayout | None]:
    """(is TPDO, number 1..4) -> the driver's layout, or None for a PDO it switches off."""
    layouts = {(False, 1): pdo.rpdo1(), (True, 1): pdo.tpdo1(), (True, 2): pdo.tpdo2(cfg.tpdo2_divider)}
    return {(tpdo, n): layouts.get((tpdo, n)) for tpdo in (False, True) for n in range(1, obj.NUM_PDOS + 1)}


def relied_on_objects(node_id: int) -> list[ODVariable]:
    """Every object (variable, record and array member) the driver reads, writes or maps."""
    out: list[ODVariable] = []
    for entry in obj.master_object_dictionary(node_id).values():
        if isinstance(entry, ODVariable):
            out.append(entry)
        else:
            out.extend(entry.values())
    return sorted(out, key=lambda v: (v.index, v.subindex))


def access_probed(settings: tuple[Setting, ...]) -> frozenset[tuple[int, int]]:
    """The objects whose write access the check probes by writing back the value it read: the
    driver's settings (a PDO's records are checked by ``--write``: a valid PDO refuses writes)."""
    return frozenset((s.index, s.subindex) for s in settings)


def describe_layout(layout: pdo.PdoLayout | None) -> str:
    if layout is None:
        return 'not valid (switched off)'
    entries = ' + '.join(f'0x{i:04X}:{s:02X}' for i, s, _ in layout.entries)
    return f'{entries}, transmission type {layout.trans_type}'
