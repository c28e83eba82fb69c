"""PDO mapping (written by SDO) and the cyclic payload codec derived from canopen's PdoMap.

Mapping: RPDO1 = controlword 0x6040 + target position 0x607A, applied at each SYNC; TPDO1 =
statusword 0x6041 + position actual 0x6064, sent after every SYNC; TPDO2 = current actual 0x30D1:02
[mA] + digital inputs 0x60FD, sent every ``divider``-th SYNC (it is not needed at the control rate and
would push 1 kHz over the bus budget). Every other PDO of the drive is switched off: the EPOS4
ships with RPDO2-4 / TPDO2-4 valid, and an unused event-driven TPDO would eat the bus budget.

The mapping is written with :class:`~sam_winch_driver.sdo.SdoConfigurator` (retries, errors
naming the object) rather than ``PdoMap.save()``; the same layout is then installed in the local
``canopen`` PdoMap (no SDO), which gives the COB-IDs and the codec. The codec packs/unpacks the
map's bytes with one precompiled ``struct`` built from the map's variables: canopen's
per-variable ``.raw`` path costs several times more, which matters at 1 kHz x 3 drives. The driver
receives its TPDOs itself (``subscribe=False``, see ``driver.FrameDispatch``); a subscribed map
is fed by canopen as usual.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from canopen import RemoteNode
from canopen.pdo.base import PdoMap

from . import objects as obj
from .sdo import SdoConfigurator


@dataclass(frozen=True)
class PdoLayout:
    """One PDO: number (1..4), mapped (index, subindex, bits) and transmission type."""

    number: int
    entries: tuple[tuple[int, int, int], ...]
    trans_type: int

    @property
    def n_bytes(self) -> int:
        return sum(bits for _, _, bits in self.entries) // 8


def rpdo1() -> PdoLayout:
    # Transmission type 1: synchronous, the drive applies the data at the next SYNC.
    return PdoLayout(1, ((obj.CONTROLWORD, 0, 16), (obj.TARGET_POSITION, 0, 32)), 1)


def tpdo1() -> PdoLayout:
    return PdoLayout(1, ((obj.STATUSWORD, 0, 16), (obj.POSITION_ACTUAL, 0, 32)), 1)


def tpdo2(divider: int) -> PdoLayout:
    return PdoLayout(2, ((obj.CURRENT_ACTUAL_VALUES, obj.CURRENT_ACTUAL_SUB, 32), (obj.DIGITAL_INPUTS, 0, 32)), divider)


def cob_id(node_id: int, number: int, tpdo: bool) -> int:
    """Pre-defined connection set COB-ID of PDO ``number`` (CiA 301 §7.3.5)."""
    return (0x180 if tpdo else 0x200) + 0x100 * (number - 1) + node_id


def write_mapping(sdo: SdoConfigurator, node_id: int, rpdos: list[PdoLayout], tpdos: list[PdoLayout]) -> None:
    """Write the PDO mapping by SDO (CiA 301 §7.3.5 procedure); PDOs not listed are disabled.

    Per PDO: invalidate (COB-ID bit 31), transmission type, mapping count 0, entries, count,
    then the valid COB-ID.
    """
    for tpdo, layouts, comm, mapping in ((False, rpdos, obj.RPDO_COMM, obj.RPDO_MAP),
                                         (True, tpdos, obj.TPDO_COMM, obj.TPDO_MAP)):
        by_number = {p.number: p for p in layouts}
        for n in range(1, obj.NUM_PDOS + 1):
            cid = cob_id(node_id, n, tpdo)
            sdo.write(comm + n - 1, 1, cid | obj.PDO_NOT_VALID)
            layout = by_number.get(n)
            if layout is None:
                continue
            sdo.write(comm + n - 1, 2, layout.trans_type)
            sdo.write(mapping + n - 1, 0, 0)
            for sub, (index, subindex, bits) in enumerate(layout.entries, start=1):
                sdo.write(mapping + n - 1, sub, index << 16 | subindex << 8 | bits)
            sdo.write(mapping + n - 1, 0, len(layout.entries))
            sdo.write(comm + n - 1, 1, cid)


def install_local_map(node: RemoteNode, layout: PdoLayout, *, tpdo: bool, subscribe: bool = True) -> PdoMap:
    """Mirror a layout already written to the drive into canopen's local PdoMap (no SDO).

    ``subscribe``: a TPDO map is fed by canopen's reception (``PdoMap.on_message``); False leaves
    reception to the caller (the map then only describes the layout and COB-ID).
    """
    pdo_map = (node.tpdo if tpdo else node.rpdo)[layout.number]
    pdo_map.clear()
    for index, subindex, bits in layout.entries:
        pdo_map.add_variable(index, subindex, bits)
    pdo_map.cob_id = cob_id(node.id, layout.number, tpdo)
    pdo_map.trans_type = layout.trans_type
    pdo_map.enabled = True
    if tpdo and subscribe:
        pdo_map.subscribe()
    return pdo_map


def map_struct(pdo_map: PdoMap) -> struct.Struct:
    """A struct that packs/unpacks the whole payload of ``pdo_map`` (byte-aligned variables only)."""
    fmt = '<'
    offset = 0
    for var in pdo_map.map:
        if var.offset != offset or var.length % 8:
            msg = f'{pdo_map.name}: {var.name} is not byte aligned (offset {var.offset}, {var.length} bits)'
            raise ValueError(msg)
        code = var.od.STRUCT_TYPES[var.od.data_type].format.lstrip('<')
        if struct.calcsize('<' + code) * 8 != var.length:
            msg = f'{pdo_map.name}: {var.name} maps {var.length} bits of a {len(var.od)}-bit object'
            raise ValueError(msg)
        fmt += code
        offset += var.length
    return struct.Struct(fmt)
