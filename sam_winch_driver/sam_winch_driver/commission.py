"""Commissioning of the EPOS4 drives on a bus: scan, check against the driver, write and store.

:func:`commission` opens a canopen network on a python-can bus (no ROS), listens to the bus and
scans it (an SDO read of 0x1000 to every node id), then checks each drive the driver expects
(``DriverConfig.node_ids``) and reports every other node that answers. An expected node that does
not answer is named with what to check: absent or unpowered, on another node id (the unexpected
ids that answer), or at another bit rate (such a node never answers; on a real bus it makes
error frames, which the report counts where the interface delivers them, as SocketCAN does):

- identity 0x1018, device type 0x1000 (CiA 402), device name 0x1008, the firmware version (the
  revision number 0x1018:03, whose upper 16 bits the EPOS4 uses for it), the hardware and
  software versions 0x1009 / 0x100A where the drive has them (the report names the ones it
  lacks: the EPOS4's published object list has neither), supported modes 0x6502 (CSP needed);
- every object the driver relies on (:func:`.commission_expect.relied_on_objects`): present,
  readable, the expected size (the data type's; SDO shows sizes, not signedness); the settings
  the driver writes are written back with the value read (a no-op on the drive, nothing is
  stored) to check their write access, unless ``probe_access=False``;
- the values the driver writes at start-up (:func:`.drive_setup.drive_settings`), the
  PDO mapping (RPDO1-4, TPDO1-4) against the driver's, the producer heartbeat as configured and
  as measured on the bus, the NMT state (heartbeat), the CiA 402 state, 0x603F, and the error
  history 0x1003 with names.

``write=True`` applies the driver's configuration to each expected drive that answers (NMT
PRE-OPERATIONAL first; the same SDO writes and PDO mapping procedure as the driver), then checks
again; ``save=True`` also stores it (0x1010:01 = "save"), so that the drive boots with it. Writing
is refused while another master's heartbeat is on the bus, and for a drive that is OPERATION
ENABLED.

The result is a :class:`CommissionReport`: findings with a severity (``error``: the driver
cannot run as configured, e.g. a drive missing or on another node id, a missing object, no CSP;
``warning``: the drive differs from what the driver writes or expects, e.g. the mapping or the
heartbeat; ``info``), per-drive readings, and :meth:`CommissionReport.to_dict` for JSON.
"""

from __future__ import annotations

import itertools
import logging
import statistics
import struct
import threading
import time

import can
import canopen
from canopen.objectdictionary import ObjectDictionaryError
from canopen.sdo.exceptions import SdoAbortedError, SdoCommunicationError

from . import objects as obj
from . import pdo
from .cia402 import DriveState, decode_state, is_faulted
from .commission_expect import (
    ABORT_NO_DATA,
    ABORT_NO_SUBINDEX,
    ABORT_NOT_IN_OD,
    ABORT_READ_ONLY,
    CAN_BIT_RATE,
    CAN_BIT_RATE_CODES,
    DEVICE_NAME,
    HARDWARE_VERSION,
    IDENTITY,
    MAXON_VENDOR_ID,
    NODE_ID_OBJECT,
    SAVE_SIGNATURE,
    SOFTWARE_VERSION,
    STORE_PARAMETERS,
    SUPPORTED_DRIVE_MODES,
    TYPE_NAMES,
    access_probed,
    describe_layout,
    expected_pdos,
    relied_on_objects,
)
from .commission_report import (
    ERROR,
    INFO,
    WARNING,
    CommissionError,
    CommissionReport,
    DriveReport,
    Finding,
    ObjectCheck,
    PdoReading,
)
from .config import DriverConfig
from .drive_setup import drive_settings
from .emcy import error_name
from .errors import abort_meaning
from .nmt import nmt_state_name
from .sdo import SdoConfigurator

logger = logging.getLogger(__name__)

#: 0x6502 bit of each mode (CiA 402: bit n - 1 for mode n) and its short name
MODE_NAMES = {1: 'PP', 2: 'VL', 3: 'PV', 4: 'TQ', 6: 'HM', 7: 'IP', 8: 'CSP', 9: 'CSV', 10: 'CST'}
#: The classes of a SocketCAN error frame (its CAN id bits, linux/can/error.h), as the report names them
ERROR_FRAME_CLASSES = {0x001: 'TX timeout', 0x002: 'lost arbitration', 0x004: 'controller problem',
                       0x008: 'protocol violation', 0x010: 'transceiver status', 0x020: 'no acknowledgement',
                       0x040: 'bus off', 0x080: 'bus error', 0x100: 'controller restarted'}


class _BusListener(can.Listener):
    """Heartbeat times per node id (the drives' and a master's) and error frames while the report
    is taken."""

    def __init__(self) -> None:
        self.heartbeats: dict[int, list[tuple[float, int]]] = {}
        self.error_frames = 0
        self.error_classes = 0  #: the CAN id bits of every error frame heard, or-ed
        self._lock = threading.Lock()

    def on_message_received(self, msg: can.Message) -> None:
        if msg.is_error_frame:
            with self._lock:
                self.error_frames += 1
                self.error_classes |= msg.arbitration_id
            return
        if msg.is_remote_frame or msg.is_extended_id:
            return
        if 0x701 <= msg.arbitration_id <= 0x77F and len(msg.data) >= 1:
            with self._lock:
                self.heartbeats.setdefault(msg.arbitration_id - 0x700, []).append(
                    (time.monotonic(), msg.data[0] & 0x7F))

    def of(self, node_id: int, since: float = -1.0) -> list[tuple[float, int]]:
        with self._lock:
            return [h for h in self.heartbeats.get(node_id, []) if h[0] > since]

    def stop(self) -> None:
        """can.Listener API."""


class _Sdo:
    """Raw SDO reads and writes of one node: bytes, or the abort code, or no answer (None)."""

    def __init__(self, node: canopen.RemoteNode, timeout: float) -> None:
        self.node = node
        node.sdo.RESPONSE_TIMEOUT = timeout
        node.sdo.MAX_RETRIES = 1

    def upload(self, index: int, sub: int) -> bytes | int | None:
        try:
            return bytes(self.node.sdo.upload(index, sub))
        except SdoAbortedError as exc:
            return exc.code
        except SdoCommunicationError:
            return None

    def download(self, index: int, sub: int, data: bytes) -> int | None:
        """0 when written, the abort code, or None without an answer."""
        try:
            self.node.sdo.download(index, sub, data)
        except SdoAbortedError as exc:
            return exc.code
        except SdoCommunicationError:
            return None
        return 0

    def u32(self, index: int, sub: int = 0) -> int | None:
        data = self.upload(index, sub)
        return int.from_bytes(data[:4].ljust(4, b'\0'), 'little') if isinstance(data, bytes) else None

    def text(self, index: int) -> str:
        data = self.upload(index, 0)
        return data.rstrip(b'\0').decode('ascii', 'replace') if isinstance(data, bytes) else ''


def _abort_text(code: int) -> str:
    return f'SDO abort 0x{code:08X} ({abort_meaning(code)})'


def _add(report: CommissionReport, severity: str, node_id: int | None, check: str, message: str,
         expected: object = '', actual: object = '') -> None:
    report.findings.append(Finding(severity, node_id, check, message, str(expected), str(actual)))


def _signed(data: bytes, var: canopen.objectdictionary.ODVariable) -> int:
    try:
        return int(var.decode_raw(data))
    except (ObjectDictionaryError, struct.error, ValueError, TypeError):  # another size: flagged by the object check
        return int.from_bytes(data, 'little')


def _check_objects(rep: CommissionReport, d: DriveReport, sdo: _Sdo, cfg: DriverConfig, probe: bool) -> None:
    probed = access_probed(drive_settings(cfg)) if probe else frozenset()
    for var in relied_on_objects(d.node_id):
        c = ObjectCheck(f'0x{var.index:04X}:{var.subindex:02X}', var.name, TYPE_NAMES.get(var.data_type, '?'),
                        var.access_type)
        d.objects.append(c)
        data = sdo.upload(var.index, var.subindex)
        if data is None:
            c.note = 'no SDO answer'
            _add(rep, ERROR, d.node_id, 'object', f'{c.key} {var.name}: no SDO answer')
            continue
        if isinstance(data, int):
            if data == ABORT_NO_DATA:  # e.g. an empty error history entry: it exists
                c.present = c.size_ok = True
                c.note = 'exists, no data'
                continue
            c.note = _abort_text(data)
            missing = data in (ABORT_NOT_IN_OD, ABORT_NO_SUBINDEX)
            _add(rep, ERROR, d.node_id, 'object',
                 f'{c.key} {var.name} is {"missing" if missing else "not readable"}: {c.note}',
                 f'{c.data_type} {c.access}', 'missing' if missing else c.note)
            continue
        c.present = True
        c.size = len(data)
        c.size_ok = len(data) == len(var) // 8
        if not c.size_ok:
            _add(rep, ERROR, d.node_id, 'object',
                 f'{c.key} {var.name}: {len(data)} bytes, the driver expects {c.data_type} ({len(var) // 8} bytes)',
                 c.data_type, f'{len(data)} bytes')
            continue
        if (var.index, var.subindex) in probed:
            c.write_checked = True
            code = sdo.download(var.index, var.subindex, data)
            c.writable = code == 0
            if code != 0:
                c.note = 'no SDO answer to the write' if code is None else _abort_text(code)
                read_only = code == ABORT_READ_ONLY
                _add(rep, ERROR, d.node_id, 'object',
                     f'{c.key} {var.name}: {"read-only" if read_only else "the write-back failed"} ({c.note}); '
                     'the driver writes it', 'rw', 'ro' if read_only else c.note)


def _check_settings(rep: CommissionReport, d: DriveReport, sdo: _Sdo, cfg: DriverConfig) -> None:
    od = obj.master_object_dictionary(d.node_id)
    for s in drive_settings(cfg):
        var = od.get_variable(s.verify_index or s.index, 0 if s.verify_index else s.subindex)
        data = sdo.upload(var.index, var.subindex)
        actual = _signed(data, var) if isinstance(data, bytes) else None
        ok = actual == s.value
        d.settings.append({'key': s.key, 'name': s.name, 'expected': s.value, 'actual': actual, 'ok': ok})
        if ok or actual is None:  # an unreadable object is reported by the object check
            continue
        what = f'{s.key} {s.name} is {actual}, the driver writes {s.value}'
        if s.index == obj.PRODUCER_HEARTBEAT and actual == 0:
            what += ' (no heartbeat: nothing supervises the drive until the driver starts)'
        if not s.stored:
            _add(rep, INFO, d.node_id, 'setting', what + ' at every start-up', s.value, actual)
            continue
        _add(rep, WARNING, d.node_id, 'heartbeat' if s.index in (obj.PRODUCER_HEARTBEAT, obj.CONSUMER_HEARTBEAT)
             else 'setting', what + ' at start-up (--write --save stores it)', s.value, actual)
    hb = sdo.u32(obj.PRODUCER_HEARTBEAT)
    d.heartbeat_ms = None if hb is None else hb & 0xFFFF


def _check_pdos(rep: CommissionReport, d: DriveReport, sdo: _Sdo, cfg: DriverConfig) -> None:
    for (tpdo, n), layout in expected_pdos(cfg).items():
        name = f'{"T" if tpdo else "R"}PDO{n}'
        comm, mapping = (obj.TPDO_COMM if tpdo else obj.RPDO_COMM) + n - 1, (obj.TPDO_MAP if tpdo else obj.RPDO_MAP) + n - 1
        r = PdoReading(name, expected=describe_layout(layout))
        d.pdos.append(r)
        cob = sdo.u32(comm, 1)
        tt = sdo.upload(comm, 2)
        count = sdo.upload(mapping, 0)
        if cob is None or not isinstance(tt, bytes) or not isinstance(count, bytes):
            continue  # reported by the object check
        r.cob_id, r.valid, r.trans_type = cob & 0x7FF, not cob & obj.PDO_NOT_VALID, tt[0]
        entries: list[tuple[int, int, int]] = []
        for k in range(1, count[0] + 1):
            e = sdo.u32(mapping, k) or 0
            entries.append((e >> 16, (e >> 8) & 0xFF, e & 0xFF))
        r.entries = [f'0x{i:04X}:{s:02X}/{b}' for i, s, b in entries]
        if layout is None:
            r.matches = not r.valid
            if r.valid:
                _add(rep, WARNING, d.node_id, 'pdo', f'{name} is valid ({", ".join(r.entries) or "nothing mapped"}, '
                     f'type {r.trans_type}); the driver switches it off', 'not valid', 'valid')
            continue
        problems = []
        if not r.valid:
            problems.append('not valid')
        if r.cob_id != pdo.cob_id(d.node_id, n, tpdo):
            problems.append(f'COB-ID 0x{r.cob_id:03X}, the driver uses 0x{pdo.cob_id(d.node_id, n, tpdo):03X}')
        if r.trans_type != layout.trans_type:
            problems.append(f'transmission type {r.trans_type}, the driver uses {layout.trans_type}')
        if tuple(entries) != layout.entries:
            problems.append(f'maps {", ".join(r.entries) or "nothing"}')
        r.matches = not problems
        if problems:
            _add(rep, WARNING, d.node_id, 'pdo', f'{name}: {"; ".join(problems)} (the driver maps '
                 f'{describe_layout(layout)} at start-up)', describe_layout(layout),
                 f'{"valid" if r.valid else "not valid"}, {", ".join(r.entries)}, type {r.trans_type}')


def _identify(rep: CommissionReport, d: DriveReport, sdo: _Sdo) -> bool:
    """Device type, identity, names, modes, state, error history; False if SDO is silent."""
    d.device_type = sdo.u32(obj.DEVICE_TYPE)
    if d.device_type is None:
        return False
    d.answers_sdo = True
    d.vendor_id, d.product_code, d.revision, d.serial = (sdo.u32(IDENTITY, k) for k in (1, 2, 3, 4))
    if d.revision is not None:
        d.firmware_version = f'0x{d.revision >> 16:04X}'
    d.device_name = sdo.text(DEVICE_NAME)
    for index, what in ((HARDWARE_VERSION, 'hardware version'), (SOFTWARE_VERSION, 'software version')):
        data = sdo.upload(index, 0)
        if isinstance(data, bytes):
            text = data.rstrip(b'\0').decode('ascii', 'replace')
            if index == HARDWARE_VERSION:
                d.hardware_version = text
            else:
                d.software_version = text
        else:
            why = ('no SDO answer' if data is None else f'the drive does not have it ({_abort_text(data)})'
                   if data in (ABORT_NOT_IN_OD, ABORT_NO_SUBINDEX) else _abort_text(data))
            d.versions_missing.append(f'0x{index:04X} {what}: {why}')
    d.supported_modes = sdo.u32(SUPPORTED_DRIVE_MODES)
    d.statusword = sdo.u32(obj.STATUSWORD)
    d.state = decode_state(d.statusword).label if d.statusword is not None else ''
    d.error_code = sdo.u32(obj.ERROR_CODE)
    n_hist = sdo.upload(obj.ERROR_HISTORY, 0)
    if isinstance(n_hist, bytes):
        for k in range(1, min(n_hist[0], 254) + 1):
            e = sdo.u32(obj.ERROR_HISTORY, k)
            if e is None:
                break
            d.error_history.append(f'0x{e & 0xFFFF:04X} {error_name(e & 0xFFFF)}')
    if not d.expected:
        return True
    if d.device_type & 0xFFFF != obj.PROFILE_402:
        _add(rep, ERROR, d.node_id, 'identity', f'device type 0x{d.device_type:08X} is not a CiA 402 drive',
             f'0x....{obj.PROFILE_402:04X}', f'0x{d.device_type:08X}')
    if d.vendor_id is not None and d.vendor_id != MAXON_VENDOR_ID:
        _add(rep, WARNING, d.node_id, 'identity', f'vendor id 0x{d.vendor_id:08X} is not maxon\'s '
             f'(0x{MAXON_VENDOR_ID:08X}): the driver is written for the EPOS4', f'0x{MAXON_VENDOR_ID:08X}',
             f'0x{d.vendor_id:08X}')
    if d.supported_modes is None:
        _add(rep, ERROR, d.node_id, 'identity', '0x6502 supported drive modes cannot be read', 'CSP', 'unknown')
    elif not d.supported_modes >> (obj.MODE_CSP - 1) & 1:
        _add(rep, ERROR, d.node_id, 'identity', f'0x6502 = 0x{d.supported_modes:08X}: no cyclic synchronous '
             'position mode, which the driver uses', 'CSP', _modes(d.supported_modes))
    state = decode_state(d.statusword) if d.statusword is not None else DriveState.UNKNOWN
    if is_faulted(state):
        code = d.error_code or 0
        _add(rep, WARNING, d.node_id, 'state', f'in {state.label}: 0x{code:04X} {error_name(code)} '
             '(the driver resets a 0x8130 from a previous master; any other fault waits for recover)',
             'no fault', f'0x{code:04X}')
    elif state is DriveState.OPERATION_ENABLED:
        _add(rep, WARNING, d.node_id, 'state', 'OPERATION ENABLED without the driver: another master drives it')
    if d.error_history:
        _add(rep, INFO, d.node_id, 'error history', f'0x1003 holds {len(d.error_history)} error(s), newest '
             f'first: {", ".join(d.error_history)}')
    return True


def _modes(bits: int) -> str:
    return ', '.join(MODE_NAMES.get(n + 1, str(n + 1)) for n in range(32) if bits >> n & 1) or 'none'


def _heartbeat(rep: CommissionReport, d: DriveReport, heard: list[tuple[float, int]], listened_s: float) -> None:
    if heard:
        d.nmt_state = nmt_state_name(heard[-1][1])
    gaps = [b[0] - a[0] for a, b in itertools.pairwise(heard) if b[1] != 0 and a[1] != 0]
    if gaps:
        d.heartbeat_measured_ms = round(1e3 * statistics.median(gaps), 1)
    if not d.expected or d.heartbeat_ms in (None, 0):
        return
    if listened_s >= 2.5e-3 * d.heartbeat_ms and not heard:
        _add(rep, WARNING, d.node_id, 'heartbeat', f'0x1017 = {d.heartbeat_ms} ms but no heartbeat heard in '
             f'{listened_s:.1f} s', f'{d.heartbeat_ms} ms', 'none')
    elif d.heartbeat_measured_ms is not None and abs(d.heartbeat_measured_ms - d.heartbeat_ms) > 0.5 * d.heartbeat_ms:
        _add(rep, WARNING, d.node_id, 'heartbeat', f'heartbeats every {d.heartbeat_measured_ms} ms on the bus, '
             f'0x1017 says {d.heartbeat_ms} ms', f'{d.heartbeat_ms} ms', f'{d.heartbeat_measured_ms} ms')


def write_configuration(node: canopen.RemoteNode, cfg: DriverConfig, *, save: bool) -> list[str]:
    """The driver's configuration of one drive (its SDO writes and PDO mapping), optionally stored.

    Raises:
        SdoConfigError, DriveNotRespondingError: the drive refused or did not answer (names the object).
    """
    sdo = SdoConfigurator(node)
    node.nmt.state = 'PRE-OPERATIONAL'
    done: list[str] = ['NMT PRE-OPERATIONAL']
    for s in drive_settings(cfg):
        if s.verify_index is not None:
            sdo.write_verified(s.index, s.subindex, s.value, read_index=s.verify_index)
        else:
            sdo.write(s.index, s.subindex, s.value)
        done.append(f'{s.key} {s.name} = {s.value}')
    pdo.write_mapping(sdo, node.id, [pdo.rpdo1()], [pdo.tpdo1(), pdo.tpdo2(cfg.tpdo2_divider)])
    done.append('PDO mapping: ' + '; '.join(f'{"T" if t else "R"}PDO{n} {describe_layout(lay)}'
                                            for (t, n), lay in expected_pdos(cfg).items()))
    if save:
        code = _Sdo(node, SdoConfigurator.RESPONSE_TIMEOUT).download(STORE_PARAMETERS, 1,
                                                                   struct.pack('<I', SAVE_SIGNATURE))
        if code != 0:
            msg = (f'node {node.id}: storing the parameters (0x1010:01 = "save") failed: '
                   + ('no SDO answer' if code is None else _abort_text(code)))
            raise CommissionError(msg)
        done.append('0x1010:01 store parameters = "save"')
    return done


def commission(bus: can.BusABC, cfg: DriverConfig, *, interface: str = '', channel: str = '', write: bool = False,
               save: bool = False, probe_access: bool = True, listen_s: float = 1.0,
               sdo_timeout: float = 0.3) -> CommissionReport:
    """Scan the bus, check every drive against ``cfg`` (optionally write and store), report.

    ``bus`` is shut down on return (by canopen's ``Network.disconnect``). ``listen_s``: how long
    the bus is listened to for SDO answers to the scan and for heartbeats [s]; ``sdo_timeout``:
    per SDO request [s] (no retries: a drive that does not answer its device type is skipped).

    Raises:
        CommissionError: ``write`` while another master's heartbeat is on the bus.
    """
    rep = CommissionReport(interface, channel, cfg.bitrate, list(cfg.node_ids))
    net = canopen.Network(bus)
    listener = _BusListener()
    net.listeners.append(listener)
    net.connect()
    try:
        cfg = cfg.validate()
        if save and not write:
            msg = 'save stores what write applies: pass write=True (--write --save)'
            raise CommissionError(msg)
        t0 = time.monotonic()
        net.scanner.search()
        time.sleep(listen_s)
        listened = time.monotonic() - t0
        master = cfg.master_node_id
        _error_frames(rep, listener)
        rep.master_heard = bool(listener.of(master))
        rep.answering_node_ids = sorted(set(net.scanner.nodes) - {master})
        if rep.master_heard:
            _add(rep, ERROR, None, 'master', f'a heartbeat of node {master} (the master id) is on the bus: a '
                 'winch driver is running; stop it before commissioning')
            if write:
                raise CommissionError(f'{rep.findings[-1].message}; nothing was written')
        _check_ids(rep, cfg)
        names = dict(zip(cfg.node_ids, cfg.names, strict=True))
        for node_id in sorted(set(cfg.node_ids) | set(rep.answering_node_ids)):
            node = canopen.RemoteNode(node_id, obj.master_object_dictionary(node_id))
            net.add_node(node)
            d = _check_drive(rep, node, cfg, names.get(node_id, ''), probe_access, listener.of(node_id), listened,
                             sdo_timeout)
            if write and d.expected and d.answers_sdo:
                if d.state == DriveState.OPERATION_ENABLED.label:
                    _add(rep, ERROR, node_id, 'write', 'OPERATION ENABLED: not written (disable it first)')
                    continue
                d.written = write_configuration(node, cfg, save=save)
                d.saved = save
                rep.wrote, rep.saved = True, rep.saved or save
        if rep.wrote:  # the report is of the drives as written: checked again, heartbeats heard anew
            t_written = time.monotonic()
            time.sleep(listen_s)
            rep.findings = [f for f in rep.findings if f.check in ('master', 'write', 'bus errors')]
            drives, rep.drives = rep.drives, []
            _check_ids(rep, cfg)
            for old in drives:
                d = _check_drive(rep, net[old.node_id], cfg, old.name, probe_access,
                                 listener.of(old.node_id, since=t_written), time.monotonic() - t_written, sdo_timeout)
                d.written, d.saved = old.written, old.saved
    finally:
        net.disconnect()
    return rep


def _error_frames(rep: CommissionReport, listener: _BusListener) -> None:
    """The error frames heard during the scan, as a finding of the bus."""
    rep.error_frames = listener.error_frames
    rep.error_frame_classes = [name for bit, name in ERROR_FRAME_CLASSES.items() if listener.error_classes & bit]
    if rep.error_frames:
        _add(rep, WARNING, None, 'bus errors', f'{rep.error_frames} CAN error frame(s) during the scan '
             f'({", ".join(rep.error_frame_classes) or "unclassified"}): a node at another bit rate, a missing '
             f'or extra 120 ohm termination or a wiring fault; with SocketCAN, {_link_stats(rep)} shows the '
             'controller\'s error counters and state', 'none', rep.error_frames)


def _link_stats(rep: CommissionReport) -> str:
    return f'`ip -details -statistics link show {rep.channel if rep.interface == "socketcan" else "can0"}`'


def _check_ids(rep: CommissionReport, cfg: DriverConfig) -> None:
    missing = [i for i in cfg.node_ids if i not in rep.answering_node_ids]
    extra = [i for i in rep.answering_node_ids if i not in cfg.node_ids]
    if not rep.answering_node_ids:
        _add(rep, ERROR, None, 'node id', f'no node answers on {rep.interface} {rep.channel}: check the wiring, '
             f'the 120 ohm termination at both ends, the bit rate ({rep.bitrate} bit/s) and the drives\' power')
        return
    code = CAN_BIT_RATE_CODES.get(rep.bitrate)
    bit_rate = f'0x{CAN_BIT_RATE:04X} CAN bit rate' + (f' = {code} for {rep.bitrate} bit/s' if code is not None else '')
    heard = f'; {rep.error_frames} error frame(s) were heard' if rep.error_frames else ''
    for i in missing:
        other_id = (f'node(s) {", ".join(map(str, extra))} answer instead: a drive on the wrong node id?' if extra
                    else 'no node id the driver does not expect answers')
        _add(rep, ERROR, i, 'node id',
             f'node {i} ({cfg.names[cfg.node_ids.index(i)]}) does not answer. Check: (1) absent or unpowered; '
             f'(2) on another node id: {other_id} (the EPOS4 Compact\'s DIP switch SW1, or '
             f'0x{NODE_ID_OBJECT:04X} Node-ID when SW1 is 0); (3) at another bit rate: a drive at another bit rate '
             f'never answers and makes error frames on a real bus{heard} (with SocketCAN, {_link_stats(rep)} '
             f'shows bus errors and ERROR-PASSIVE); the EPOS4 keeps its bit rate in {bit_rate} (set with EPOS '
             'Studio over USB, or by LSS)', 'answers', 'silent')
    for i in extra:
        _add(rep, ERROR if missing else WARNING, i, 'node id',
             f'node {i} answers but the driver expects node ids {list(cfg.node_ids)}', list(cfg.node_ids), i)


def _check_drive(rep: CommissionReport, node: canopen.RemoteNode, cfg: DriverConfig, name: str, probe: bool,
                 heard: list[tuple[float, int]], listened: float, timeout: float) -> DriveReport:
    """One node's readings and findings; ``heard``: its heartbeats over the last ``listened`` s."""
    d = DriveReport(node.id, name, expected=node.id in cfg.node_ids)
    rep.drives.append(d)
    sdo = _Sdo(node, timeout)
    if not _identify(rep, d, sdo):
        if heard:
            _add(rep, ERROR if d.expected else WARNING, node.id, 'node id',
                 f'node {node.id} sends heartbeats ({nmt_state_name(heard[-1][1])}) but does not answer SDO')
        _heartbeat(rep, d, heard, 0.0)
        return d
    if d.expected:
        _check_settings(rep, d, sdo, cfg)
        _check_objects(rep, d, sdo, cfg, probe)
        _check_pdos(rep, d, sdo, cfg)
    else:
        hb = sdo.u32(obj.PRODUCER_HEARTBEAT)
        d.heartbeat_ms = None if hb is None else hb & 0xFFFF
    _heartbeat(rep, d, heard, listened)
    return d
