"""The start-up configuration of each drive: the SDO settings the driver writes (also what
``sam-winch-commission`` checks and writes), and :class:`DriveSetup`, which writes them in
PRE-OPERATIONAL, maps the PDOs and reads the drive's state and any fault it already has."""

from __future__ import annotations

import logging
from dataclasses import dataclass

import canopen

from . import objects as obj
from . import pdo
from .cia402 import decode_state, is_faulted
from .config import DriverConfig
from .cycle import CyclicFrame
from .emcy import CAN_HEARTBEAT, error_name
from .errors import WinchError
from .sdo import SdoConfigurator
from .status import Drive, Mode

logger = logging.getLogger(__name__)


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


def drive_settings(cfg: DriverConfig) -> tuple[Setting, ...]:
    """The driver's SDO configuration of one drive (before the PDO mapping), in the order it writes it.

    The SYNC is consumed on the standard COB-ID (the master produces it). The mode of operation is
    read back from 0x6061: canopen's own ``op_mode`` setter only warns when the drive refuses it.
    """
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


class DriveSetup:
    """The drive configuration of :class:`~.driver.WinchDriver` (a base class of it)."""

    def _object_dictionary(self, node_id: int) -> canopen.ObjectDictionary:
        if self.config.eds_path:
            return canopen.import_od(self.config.eds_path, node_id)
        return obj.master_object_dictionary(node_id)

    def _configure(self, d: Drive) -> None:
        """SDO configuration of one drive in PRE-OPERATIONAL (order: comms, mode, PDOs)."""
        c = self.config
        sdo = SdoConfigurator(d.node)
        device_type = sdo.read(obj.DEVICE_TYPE)
        if device_type & 0xFFFF != obj.PROFILE_402:
            logger.warning('node %d: device type 0x%08X is not a CiA 402 drive', d.node_id, device_type)
        for s in drive_settings(c):
            if s.verify_index is None:
                sdo.write(s.index, s.subindex, s.value)
            else:
                sdo.write_verified(s.index, s.subindex, s.value, read_index=s.verify_index)
        pdo.write_mapping(sdo, d.node_id, [pdo.rpdo1()], [pdo.tpdo1(), pdo.tpdo2(c.tpdo2_divider)])
        d.position = sdo.read(obj.POSITION_ACTUAL)
        d.target = d.position
        d.statusword = sdo.read(obj.STATUSWORD)
        d.state = decode_state(d.statusword)
        d.inherited_fault = False
        if is_faulted(d.state):
            d.error_code = sdo.read(obj.ERROR_CODE)
            d._reset_edge = 0
            if d.error_code == CAN_HEARTBEAT and self._mode is Mode.OFF and self._newest_error(sdo) in (
                    None, CAN_HEARTBEAT):
                # At start-up: the previous master stopped sending heartbeats (killed, crashed)
                # and the drive stopped itself, as 0x1016 asks. Nothing is wrong with the drive
                # or this master: the enable sequence resets it (the target then starts at the
                # measured position, as in every enable).
                d.inherited_fault = True
                logger.warning('node %d (%s) is in %s: %s (0x603F = 0x%04X) from before this master started '
                               '(the previous one stopped sending heartbeats); the enable sequence resets it',
                               d.node_id, d.name, d.state.label, error_name(d.error_code), d.error_code)
            else:
                # Any other fault from before this master: the supervision latches it and
                # recover() resets it.
                logger.error('node %d (%s) is in %s: %s (0x603F = 0x%04X); call recover', d.node_id, d.name,
                             d.state.label, error_name(d.error_code), d.error_code)

    @staticmethod
    def _newest_error(sdo: SdoConfigurator) -> int | None:
        """The newest entry of the drive's error history (0x1003:01, error code bits), None if it
        keeps none: an error raised while already in FAULT leaves 0x603F as it was and shows there."""
        try:
            if sdo.read(obj.ERROR_HISTORY, 0) == 0:
                return None
            return sdo.read(obj.ERROR_HISTORY, 1) & 0xFFFF
        except WinchError:  # not kept by this drive (an SDO abort): 0x603F alone decides
            return None

    def _install_pdos(self, d: Drive) -> None:
        # The TPDO maps give the COB-IDs and the codec; reception is FrameDispatch's, not canopen's.
        rmap = pdo.install_local_map(d.node, pdo.rpdo1(), tpdo=False)
        t1 = pdo.install_local_map(d.node, pdo.tpdo1(), tpdo=True, subscribe=False)
        t2 = pdo.install_local_map(d.node, pdo.tpdo2(self.config.tpdo2_divider), tpdo=True, subscribe=False)
        self._rpdo_struct = pdo.map_struct(rmap)
        self._tpdo1_struct = pdo.map_struct(t1)
        self._tpdo2_struct = pdo.map_struct(t2)
        self._rpdo_maps.append(rmap)
        msg = CyclicFrame(arbitration_id=rmap.cob_id, dlc=len(rmap.data), is_extended_id=False)
        msg.data = bytes(len(rmap.data))  # immutable payload: cycle() puts in a new one (see __init__)
        self._rpdo_msgs.append(msg)
        assert self.dispatch is not None
        self.dispatch.handlers[t1.cob_id] = self._tpdo1_handler(d)
        self.dispatch.handlers[t2.cob_id] = self._tpdo2_handler(d)
