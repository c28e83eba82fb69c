"""PDOs of the drive: the checks of PDO communication and mapping writes, the compiled PDO tables,
and the reception of RPDOs."""

from __future__ import annotations

import logging
import math
import struct
from collections.abc import Callable
from dataclasses import dataclass, field

from canopen.objectdictionary import ODVariable, datatypes
from canopen.sdo import SdoAbortedError

from . import od
from .sdo import _abort

logger = logging.getLogger(__name__)

_STRUCT_CODES = {datatypes.UNSIGNED8: 'B', datatypes.INTEGER8: 'b', datatypes.UNSIGNED16: 'H',
                 datatypes.INTEGER16: 'h', datatypes.UNSIGNED32: 'I', datatypes.INTEGER32: 'i'}


@dataclass
class _Pdo:
    """A compiled PDO: COB-ID, transmission type and the struct that packs its mapped objects."""

    number: int  #: 1..4
    cob_id: int
    trans_type: int
    codec: struct.Struct
    getters: list[Callable[[], int]] = field(default_factory=list)
    setters: list[Callable[[int], None]] = field(default_factory=list)
    #: RPDO: the order the mapped values are applied in (the controlword last: a new set-point edge
    #: in it takes the target of the same PDO, as the drive applies a PDO as a whole)
    order: tuple[int, ...] = ()
    inhibit_s: float = 0.0
    sync_counter: int = 0
    last_payload: bytes | None = None
    last_sent: float = -math.inf

    @property
    def synchronous(self) -> bool:
        return self.trans_type <= 240

    def payload(self) -> bytes:
        return self.codec.pack(*[g() for g in self.getters])


class PdoMapping:
    """The PDO side of :class:`~.drive.Epos4Drive` (a base class of it)."""

    def _check_pdo_comm(self, index: int, sub: int, value: int) -> None:
        receive = index < od.TPDO_COMM
        if sub == 1:
            if value & od.PDO_EXTENDED:
                raise _abort(od.ABORT_VALUE_RANGE, 'the EPOS4 supports 11-bit PDO COB-IDs only')
            old = self._stored(index, 1)
            if not value & od.PDO_INVALID:
                if not 0x001 <= value & 0x7FF <= 0x7FF:
                    raise _abort(od.ABORT_VALUE_RANGE, f'PDO COB-ID 0x{value:X}')
                if not old & od.PDO_INVALID and (old & 0x7FF) != (value & 0x7FF):
                    raise _abort(od.ABORT_VALUE_RANGE, 'set bit 31 before changing a valid PDO COB-ID')
        elif sub == 2:
            ok = value <= 240 or value in (254, 255)
            if not ok:
                what = 'RPDO' if receive else 'TPDO'
                raise _abort(od.ABORT_VALUE_RANGE, f'{what} transmission type {value} (0..240, 254, 255)')

    def _check_pdo_map(self, index: int, sub: int, value: int) -> None:
        receive = index < od.TPDO_MAP
        comm = index - (od.RPDO_MAP if receive else od.TPDO_MAP) + (od.RPDO_COMM if receive else od.TPDO_COMM)
        if not self._stored(comm, 1) & od.PDO_INVALID:
            raise _abort(od.ABORT_UNSUPPORTED_ACCESS, f'0x{index:04X}: invalidate the PDO (COB-ID bit 31) first')
        if sub == 0:
            if not 0 <= value <= 8:
                raise _abort(od.ABORT_VALUE_RANGE, f'{value} mapped objects (0..8)')
            bits = sum(self._mapped_entry(self._stored(index, k), receive).__len__() for k in range(1, value + 1))
            if bits > 64:
                raise _abort(od.ABORT_PDO_LENGTH, f'{bits} bits mapped (max 64)')
            return
        if self._stored(index, 0) != 0:
            raise _abort(od.ABORT_UNSUPPORTED_ACCESS, f'0x{index:04X}: set sub-index 0 to 0 before changing entries')
        if value != 0:
            self._mapped_entry(value, receive)

    def _mapped_entry(self, entry: int, receive: bool) -> ODVariable:
        index, sub, bits = entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF
        try:
            obj = self.node._find_object(index, sub)
        except SdoAbortedError:
            raise _abort(od.ABORT_NOT_IN_OD, f'mapped object 0x{index:04X}:{sub:02X} does not exist') from None
        if not obj.pdo_mappable or obj.data_type not in _STRUCT_CODES or len(obj) != bits \
                or (receive and not obj.writable) or (not receive and not obj.readable):
            raise _abort(od.ABORT_NOT_MAPPABLE, f'0x{index:04X}:{sub:02X} ({bits} bits) cannot be mapped here')
        return obj

    def _compile_pdos(self) -> None:
        """Build the PDO tables from the OD as configured (called after every PDO write/reset)."""
        rpdos: dict[int, _Pdo] = {}
        tpdos: list[_Pdo] = []
        for n in range(od.N_PDO):
            for receive in (True, False):
                comm = (od.RPDO_COMM if receive else od.TPDO_COMM) + n
                mapping = (od.RPDO_MAP if receive else od.TPDO_MAP) + n
                cob = self._stored(comm, 1)
                count = self._stored(mapping, 0)
                if cob & od.PDO_INVALID or count == 0:
                    continue
                objs = [self._mapped_entry(self._stored(mapping, k), receive) for k in range(1, count + 1)]
                pdo = _Pdo(n + 1, cob & 0x7FF, self._stored(comm, 2),
                           struct.Struct('<' + ''.join(_STRUCT_CODES[o.data_type] for o in objs)))
                for o in objs:
                    getter, setter = self._process.get((o.index, o.subindex), (None, None))
                    if receive:
                        pdo.setters.append(setter)  # type: ignore[arg-type]  # writable mappables are process objects
                    else:
                        pdo.getters.append(getter if getter is not None else
                                           (lambda o=o: int(self.node.stored_value(o.index, o.subindex))))
                if receive:
                    pdo.order = tuple(sorted(range(count), key=lambda k: objs[k].index == od.CONTROLWORD))
                    rpdos[pdo.cob_id] = pdo
                else:
                    pdo.inhibit_s = self._stored(comm, 3) * 100e-6
                    tpdos.append(pdo)
        for cob in set(self._rpdos) - set(rpdos):
            self._unsubscribe(cob)
        for cob in set(rpdos) - set(self._rpdos):
            self._subscribe(cob, self._on_rpdo)
        self._rpdos = rpdos
        self._tpdos = tpdos
        self._pending_rpdo = {cob: d for cob, d in self._pending_rpdo.items() if cob in rpdos}

    def _on_rpdo(self, can_id: int, data: bytes, timestamp: float) -> None:
        if not self._on_bus or self._nmt != od.NMT_OPERATIONAL:
            return
        with self._lock:
            pdo = self._rpdos.get(can_id)
            if pdo is None or len(data) < pdo.codec.size:
                return  # not ours any more, or too short (the EPOS4 would flag a PDO length error)
            if pdo.synchronous:
                self._pending_rpdo[can_id] = bytes(data)
            else:
                self._apply_rpdo(pdo, data)
        self._flush()

    def _apply_rpdo(self, pdo: _Pdo, data: bytes) -> None:
        values = pdo.codec.unpack_from(data)
        for k in pdo.order:
            value = values[k]
            try:
                pdo.setters[k](value)
            except SdoAbortedError as exc:
                logger.warning('node %d: RPDO%d value %r rejected (0x%08X)', self.node_id, pdo.number, value,
                               exc.code)
