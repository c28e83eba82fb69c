"""The drive's SDO server and object-dictionary writes: the node whose process objects live in the
drive, the validation of every write, and the cache of the parameters the hot paths use."""

from __future__ import annotations

import copy
import logging
import math
from typing import TYPE_CHECKING, Any

import canopen
from canopen.objectdictionary import datatypes
from canopen.sdo import SdoAbortedError

from . import od

if TYPE_CHECKING:
    from .drive import Epos4Drive

logger = logging.getLogger(__name__)


def _abort(code: int, why: str) -> SdoAbortedError:
    logger.info('SDO abort 0x%08X: %s', code, why)
    return SdoAbortedError(code)


class _Epos4Node(canopen.LocalNode):
    """LocalNode whose process objects live in the drive and whose writes the drive validates.

    canopen's own NMT slave / heartbeat (a python-can periodic task) and PDO machinery are not
    used: the drive subscribes its handlers itself so that it can honour NMT states, leave the
    bus and service timers on its own clock.
    """

    def __init__(self, drive: Epos4Drive, node_id: int, dictionary: canopen.ObjectDictionary) -> None:
        super().__init__(node_id, dictionary)
        self._drive = drive
        self._write_callbacks.clear()  # NmtSlave.on_write would start a bus-thread heartbeat on 0x1017

    def associate_network(self, network: canopen.Network) -> None:
        if self.has_network():
            msg = 'Node is already associated with a network'
            raise RuntimeError(msg)
        self.network = network
        for part in (self.sdo, self.tpdo, self.rpdo, self.nmt, self.emcy):
            part.network = network

    def remove_network(self) -> None:
        self._drive._unsubscribe_all()
        self.network = canopen.network._UNINITIALIZED_NETWORK
        for part in (self.sdo, self.tpdo, self.rpdo, self.nmt, self.emcy):
            part.network = canopen.network._UNINITIALIZED_NETWORK

    def get_data(self, index: int, subindex: int, check_readable: bool = False) -> bytes:
        proc = self._drive._process.get((index, subindex))
        if proc is None:
            return super().get_data(index, subindex, check_readable)
        obj = self._find_object(index, subindex)
        if check_readable and not obj.readable:
            raise SdoAbortedError(0x06010001)
        return obj.encode_raw(proc[0]())

    def set_data(self, index: int, subindex: int, data: bytes, check_writable: bool = False) -> None:
        obj = self._find_object(index, subindex)
        if check_writable and not obj.writable:
            raise SdoAbortedError(0x06010002)
        if obj.data_type in datatypes.NUMBER_TYPES and 8 * len(data) != len(obj):
            raise SdoAbortedError(od.ABORT_LENGTH_MISMATCH)
        value = obj.decode_raw(data)
        if self._drive._write_object(index, subindex, value):
            return
        self.data_store.setdefault(index, {})[subindex] = bytes(data)
        self._drive._object_written(index)

    def stored_value(self, index: int, subindex: int) -> Any:
        """Decoded value of a configuration object (bypassing the process objects)."""
        return self._find_object(index, subindex).decode_raw(canopen.LocalNode.get_data(self, index, subindex))


class ObjectWrites:
    """The SDO side of :class:`~.drive.Epos4Drive` (a base class of it)."""

    def _on_sdo(self, can_id: int, data: bytes, timestamp: float) -> None:
        # SDO is served in PRE-OPERATIONAL and OPERATIONAL only (CiA 301).
        if not self._on_bus or self._nmt not in (od.NMT_PRE_OPERATIONAL, od.NMT_OPERATIONAL):
            return
        with self._lock:
            self.node.sdo.on_request(can_id, data, timestamp)
        self._flush()

    def _write_object(self, index: int, sub: int, value: Any) -> bool:
        """Validate an OD write; return True if the drive consumed it (process object / command)."""
        proc = self._process.get((index, sub))
        if proc is not None:
            setter = proc[1]
            if setter is None:
                raise SdoAbortedError(0x06010002)
            setter(value)
            return True
        if index == od.STORE_PARAMETERS:
            if value != od.SAVE_SIGNATURE:
                raise _abort(od.ABORT_CANNOT_STORE, 'store parameters needs the signature "save"')
            self._saved_store = copy.deepcopy(self.node.data_store)
            return True
        if index == od.RESTORE_DEFAULTS:
            if value != od.LOAD_SIGNATURE:
                raise _abort(od.ABORT_CANNOT_STORE, 'restore defaults needs the signature "load"')
            self._saved_store = {od.IDENTITY: copy.deepcopy(self.node.data_store.get(od.IDENTITY, {}))}
            return True
        if index == od.COB_ID_SYNC and value & ((1 << 30) | od.PDO_EXTENDED):
            raise _abort(od.ABORT_VALUE_RANGE, 'the EPOS4 is a SYNC consumer with an 11-bit COB-ID')
        if index == od.COB_ID_EMCY and value & od.PDO_EXTENDED:
            raise _abort(od.ABORT_VALUE_RANGE, 'EMCY COB-ID must be an 11-bit id')
        if index == od.QUICK_STOP_OPTION and value not in od.QUICK_STOP_OPTIONS:
            raise _abort(od.ABORT_VALUE_RANGE, f'quick stop option {value} (EPOS4: 0, 1, 2, 5, 6)')
        if index == od.QUICK_STOP_DECELERATION and value <= 0:
            raise _abort(od.ABORT_VALUE_RANGE, 'quick stop deceleration must be > 0 rpm/s')
        if index in (od.PROFILE_VELOCITY, od.PROFILE_ACCELERATION, od.PROFILE_DECELERATION) and value <= 0:
            raise _abort(od.ABORT_VALUE_RANGE, f'0x{index:04X} must be > 0')
        if index == od.HOMING_METHOD and value not in od.HOMING_METHODS:
            raise _abort(od.ABORT_VALUE_RANGE, f'homing method {value} is not emulated (37: actual position)')
        if index == od.INTERPOLATION_PERIOD and sub == 2 and not -6 <= value <= 0:
            raise _abort(od.ABORT_VALUE_RANGE, f'interpolation time index {value} (-6..0)')
        if od.RPDO_COMM <= index < od.RPDO_COMM + od.N_PDO or od.TPDO_COMM <= index < od.TPDO_COMM + od.N_PDO:
            self._check_pdo_comm(index, sub, value)
        elif od.RPDO_MAP <= index < od.RPDO_MAP + od.N_PDO or od.TPDO_MAP <= index < od.TPDO_MAP + od.N_PDO:
            self._check_pdo_map(index, sub, value)
        return False

    def _object_written(self, index: int) -> None:
        self._refresh_config()
        if 0x1400 <= index < 0x1C00:
            self._compile_pdos()

    def _stored(self, index: int, sub: int) -> int:
        return int(self.node.stored_value(index, sub))

    def _refresh_config(self) -> None:
        """Cache the communication / drive parameters the hot paths use."""
        s = self._stored
        sync = s(od.COB_ID_SYNC, 0) & 0x7FF
        if sync != self._sync_cob or sync not in self._subscriptions:
            self._unsubscribe(self._sync_cob)
            self._sync_cob = sync
            self._subscribe(sync, self._on_sync)
        emcy = s(od.COB_ID_EMCY, 0)
        self._emcy_cob = None if emcy & od.EMCY_INVALID else emcy & 0x7FF
        period = s(od.PRODUCER_HEARTBEAT, 0) / 1000.0
        if period != self._hb_period:
            self._hb_period = period
            self._hb_next = self._clock() if period > 0 else math.inf
        consumer = s(od.CONSUMER_HEARTBEAT, 1)
        cid, timeout = (consumer >> 16) & 0x7F, (consumer & 0xFFFF) / 1000.0
        if cid != self._consumer_id:
            if self._consumer_id:
                self._unsubscribe(0x700 + self._consumer_id)
            if cid:
                self._subscribe(0x700 + cid, self._on_master_heartbeat)
            self._consumer_id = cid
            self._consumer_last = None
        self._consumer_timeout = timeout if cid else 0.0
        self._fe_window = s(od.FOLLOWING_ERROR_WINDOW, 0)
        self._qs_option = s(od.QUICK_STOP_OPTION, 0)
        self._qs_deceleration = self.params.rpm_per_s_to_inc(s(od.QUICK_STOP_DECELERATION, 0))
        p = self.params
        # rpm and rpm/s to inc/s and inc/s^2 (the same factor), clipped to the motor's limits
        self._pp_velocity = min(p.rpm_per_s_to_inc(s(od.PROFILE_VELOCITY, 0)), p.max_speed)
        self._pp_acceleration = min(p.rpm_per_s_to_inc(s(od.PROFILE_ACCELERATION, 0)), p.max_acceleration)
        self._pp_deceleration = min(p.rpm_per_s_to_inc(s(od.PROFILE_DECELERATION, 0)), p.max_acceleration)
        value, exponent = s(od.INTERPOLATION_PERIOD, 1), s(od.INTERPOLATION_PERIOD, 2)
        self._ref_period = max(value * 10.0 ** exponent, 1e-6)  # 0 = no interpolation: take the target at once
        self._seg_period = self._ref_period
