"""What the winch driver expects of each EPOS4, as values to check and write (``sam-winch-commission``).

Everything here is derived from the driver's own definitions, never restated: the objects it
accesses are :func:`~sam_winch_driver.objects.master_object_dictionary`; the values it writes at
start-up are :func:`~sam_winch_driver.drive_setup.drive_settings`, the list the driver itself
writes; the PDO layouts are :mod:`~sam_winch_driver.pdo`'s. ``test_commission.py`` checks them
against the values a started driver left on the emulated drives.
"""

from __future__ import annotations


from canopen.objectdictionary import ODVariable, datatypes

from . import objects as obj
from . import pdo
from .config import DriverConfig
from .drive_setup import Setting

#: CiA 301 0x1010:01 signature "save" (little-endian UNSIGNED32).
STORE_PARAMETERS = 0x1010
SAVE_SIGNATURE = 0x65766173
IDENTITY = 0x1018
DEVICE_NAME, HARDWARE_VERSION, SOFTWARE_VERSION = 0x1008, 0x1009, 0x100A
SUPPORTED_DRIVE_MODES = 0x6502
#: The EPOS4's own node id and bit rate objects, named in the report's hints (never read: a
#: drive that answers is on the right id and bit rate). Per the EPOS4 Firmware Specification as
#: public third-party code transcribes it (not checked on a drive): 0x2000 Node-ID (UNSIGNED8,
#: 1..127, used when the Compact's DIP switch SW1 sets 0), 0x2001 CAN bit rate (a code).
NODE_ID_OBJECT, CAN_BIT_RATE = 0x2000, 0x2001
#: 0x2001's codes by bit rate [bit/s] (9: automatic bit rate detection; 5 and 8 unused).
CAN_BIT_RATE_CODES = {1_000_000: 0, 800_000: 1, 500_000: 2, 250_000: 3, 125_000: 4, 50_000: 6, 20_000: 7}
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
