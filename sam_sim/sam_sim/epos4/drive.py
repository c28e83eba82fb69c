"""One emulated EPOS4: a CANopen slave (``canopen.LocalNode`` + ``epos4_sam.eds``) and its winch.

Threads. Frames from the bus (NMT, SYNC, RPDO, SDO, heartbeats) are handled in the
``canopen.Network``'s notifier thread; :meth:`Epos4Drive.advance` is called from the
simulator's (or the standalone runner's) thread. One re-entrant lock per drive serialises
both; frames are queued under the lock and sent after it is released.

Time. Motion happens only in :meth:`Epos4Drive.advance` (``dt`` of the caller's clock, e.g.
simulated time), except in SYNC-locked mode (:meth:`Epos4Drive.set_sync_locked`, used by the
real-time runner) where each SYNC steps CSP motion by one 0x60C2 period. Bus timers (producer heartbeat 0x1017, consumer heartbeat 0x1016, inhibit
time of event-driven TPDOs) are serviced in ``advance`` against ``clock`` (wall clock by
default), because the master on the other side measures them in wall-clock time.

What is not emulated (the master must not rely on it): modes other than CSP (0x6060 = 8; 0
= no mode, the motor holds its position), RTR, node guarding, LSS, SDO block transfer, the
0x6007 abort-connection reaction, RPDO timeout, the 0x1003 additional-information bits.
"""

from __future__ import annotations

import collections
import copy
import logging
import math
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal

import can
import canopen
import numpy as np
from canopen.objectdictionary import ODVariable, datatypes
from canopen.sdo import SdoAbortedError

from sam_description import Rigging, SamConfig, load_config

from . import od
from .cia402 import (
    POWERED_STATES,
    Action,
    Cia402State,
    decode_command,
    statusword,
    transition,
)
from .errors import Epos4ConfigError, Epos4InputError
from .motor import MotorModel, MotorParams

logger = logging.getLogger(__name__)

LimitStuck = Literal['negative', 'positive', 'off']

_STRUCT_CODES = {datatypes.UNSIGNED8: 'B', datatypes.INTEGER8: 'b', datatypes.UNSIGNED16: 'H',
                 datatypes.INTEGER16: 'h', datatypes.UNSIGNED32: 'I', datatypes.INTEGER32: 'i'}
_EMCY = struct.Struct('<HB5s')
#: Statusword of each state with the always-on bits (remote after T1, homed: SAM's winches keep their zero).
_STATE_WORDS = {st: statusword(st) for st in Cia402State}
_I32_MIN, _I32_MAX = -(1 << 31), (1 << 31) - 1


def _i32(x: float) -> int:
    """Round to the nearest increment and saturate to INTEGER32."""
    v = math.floor(x + 0.5)
    return max(_I32_MIN, min(v, _I32_MAX))


def _as_float(x: object) -> float:
    try:
        return float(x)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return math.nan


def _abort(code: int, why: str) -> SdoAbortedError:
    logger.info('SDO abort 0x%08X: %s', code, why)
    return SdoAbortedError(code)


@dataclass
class _Pdo:
    """A compiled PDO: COB-ID, transmission type and the struct that packs its mapped objects."""

    number: int  #: 1..4
    cob_id: int
    trans_type: int
    codec: struct.Struct
    getters: list[Callable[[], int]] = field(default_factory=list)
    setters: list[Callable[[int], None]] = field(default_factory=list)
    inhibit_s: float = 0.0
    sync_counter: int = 0
    last_payload: bytes | None = None
    last_sent: float = -math.inf

    @property
    def synchronous(self) -> bool:
        return self.trans_type <= 240

    def payload(self) -> bytes:
        return self.codec.pack(*[g() for g in self.getters])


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


class Epos4Drive:
    """An emulated maxon EPOS4 Compact 50/5 CAN driving one SAM winch.

    Args:
        network: the ``canopen.Network`` (on any python-can bus) the drive sits on.
        node_id: CANopen node id 1..127.
        config: SAM constants (default :func:`sam_description.load_config`).
        winch_index: which winch 0..2 (default: the position of ``node_id`` in
            ``cfg.can.node_ids``); selects the increment direction and the limit sensors.
        initial_position: motor position at power-up [inc].
        clock: wall clock for bus timers [s] (default ``time.monotonic``).
        power_on: boot at once (boot-up frame); otherwise call :meth:`power_on`.
    """

    #: Where the optical limit sensors trip: True = ``winch.limit_sensor_margin`` beyond the
    #: commanded cable range (normal operation never reaches them; over-travel does), False =
    #: that far inside it (commands at the range ends are then paused short of them).
    LIMIT_SENSORS_OUTSIDE_RANGE: bool = True

    #: In SYNC-locked mode, ``advance`` takes CSP motion back after this long without a SYNC
    #: [s] (the master stopped cycling); shorter gaps are taken as a late receive thread.
    SYNC_LOCK_TIMEOUT_S: float = 0.1

    def __init__(self, network: canopen.Network, node_id: int, *, config: SamConfig | None = None,
                 winch_index: int | None = None, initial_position: float = 0.0,
                 clock: Callable[[], float] = time.monotonic, power_on: bool = False) -> None:
        if not isinstance(node_id, int) or not 1 <= node_id <= 127:
            raise Epos4ConfigError('node_id', node_id, 'an integer in 1..127')
        cfg = config if config is not None else load_config()
        if winch_index is None:
            winch_index = cfg.can.node_ids.index(node_id) if node_id in cfg.can.node_ids else 0
        if winch_index not in (0, 1, 2):
            raise Epos4ConfigError('winch_index', winch_index, '0, 1 or 2')
        if not math.isfinite(initial_position):
            raise Epos4ConfigError('initial_position', initial_position, 'a finite position [inc]')
        self.node_id = node_id
        self.winch_index = winch_index
        self.config = cfg
        self.params = MotorParams.from_config(cfg, winch_index)
        self.motor = MotorModel(self.params, initial_position)
        self._clock = clock
        self._lock = threading.RLock()
        self._outbox: list[tuple[int, bytes]] = []

        # Optical cable-range sensors at length_min - margin / length_max + margin (or inside the
        # range, see LIMIT_SENSORS_OUTSIDE_RANGE); thresholds in increments via Rigging.
        rig = Rigging.from_config(cfg)
        margin = cfg.winch.limit_sensor_margin * (1.0 if self.LIMIT_SENSORS_OUTSIDE_RANGE else -1.0)
        ends = np.array([[cfg.cable.length_min - margin] * 3, [cfg.cable.length_max + margin] * 3])
        trip = rig.lengths_to_increments(ends)[:, winch_index]
        self.negative_limit_at = float(min(trip))  #: 0x60FD bit 0 is on at positions <= this [inc]
        self.positive_limit_at = float(max(trip))  #: 0x60FD bit 1 is on at positions >= this [inc]

        # CiA 402 / process state
        self._powered = False
        self._on_bus = True
        self._nmt = od.NMT_INITIALISING
        self._state = Cia402State.NOT_READY_TO_SWITCH_ON
        self._controlword = 0
        self._mode = od.MODE_NONE
        self._target = _i32(initial_position)
        self._latched_target: int | None = None
        self._ref_from = self._ref_to = self._demand = float(initial_position)
        self._ref_t = 0.0
        self._ref_period = 1e-3  #: 0x60C2 [s]
        self._seg_period = 1e-3  #: duration of the current interpolation segment [s] (= 0x60C2 but when draining)
        self._drain_keep: int | None = None  #: queued mode: shorten segments while more set-points wait
        # SYNC-queued CSP (set_sync_queue): targets latched per SYNC, consumed one per 0x60C2 of
        # the caller's time; None = the last SYNC's target only (the default).
        self._sync_queue: collections.deque[int] | None = None
        self._max_backlog_s = math.inf
        self._ref_idle = True  #: no interpolation segment running (queued mode)
        # after a resync (queued mode): demand = live reference + offset [inc], offset rate [inc/s]
        # (None: not catching up; NaN rate: set from the demand's rate at the next step)
        self._catch_up: list[float] | None = None
        self._demand_rate = 0.0  #: [inc/s] of the last CSP step
        self.sync_overflows = 0  #: queued mode: backlogs longer than max_backlog_s (dropped)
        self.sync_resyncs = 0  #: queued mode: backlogs dropped (overflows + resync_sync_queue calls)
        self.sync_targets_dropped = 0  #: queued mode: set-points skipped by those resyncs
        #: queued mode: set after each queued set-point (:meth:`Epos4Bank.wait_for_setpoints`)
        self.setpoint_event: threading.Event | None = None
        self.sync_count = 0  #: SYNCs received in NMT OPERATIONAL (the master's cycles this drive took part in)
        #: called (no arguments, outside the drive's lock) after each such SYNC has been handled
        self.sync_listener: Callable[[], None] | None = None
        self._after_stop = Cia402State.QUICK_STOP_ACTIVE
        self._fault_code = od.ERR_NONE
        self._error_register = 0
        self._error_history: list[int] = []  #: 0x1003, newest first
        self._following_error = False
        self._digital_inputs = 0
        self._jammed = False
        self._limit_stuck: LimitStuck | None = None
        self._heartbeat_enabled = True
        self._hb_next = math.inf
        self._consumer_last: float | None = None
        self._sync_locked = False
        self._last_sync_step = -math.inf
        self._last_service = math.nan  #: clock of the last advance [s] (queued mode: stall credit)
        self.stall_credit_s = 0.0  #: queued mode: caller stalls not counted by the heartbeat consumer [s]
        self._held_s = 0.0  #: queued mode: time the reference has been held for want of a set-point [s]
        self.fault_context = ''  #: what the motion looked like when the last fault was raised

        # Process objects: (getter, setter) live in the drive, not in the node's data store.
        m = self.motor
        self._process: dict[tuple[int, int], tuple[Callable[[], int], Callable[[int], None] | None]] = {
            (od.ERROR_REGISTER, 0): (lambda: self._error_register, None),
            (od.CURRENT_ACTUAL_VALUES, 1): (lambda: _i32(m.current_averaged * 1000.0), None),
            (od.CURRENT_ACTUAL_VALUES, 2): (lambda: _i32(m.current * 1000.0), None),
            (od.ERROR_CODE, 0): (lambda: self._fault_code, None),
            (od.CONTROLWORD, 0): (lambda: self._controlword, self._set_controlword),
            (od.STATUSWORD, 0): (lambda: self.statusword, None),
            (od.MODES_OF_OPERATION, 0): (lambda: self._mode, self._set_mode),
            (od.MODES_OF_OPERATION_DISPLAY, 0): (lambda: self._mode, None),
            (od.POSITION_DEMAND, 0): (lambda: _i32(self._demand), None),
            (od.POSITION_ACTUAL, 0): (lambda: _i32(m.position), None),
            (od.VELOCITY_ACTUAL, 0): (lambda: _i32(self.params.rpm(m.velocity)), None),
            (od.TARGET_POSITION, 0): (lambda: self._target, self._set_target),
            (od.FOLLOWING_ERROR_ACTUAL, 0): (lambda: _i32(self._demand) - _i32(m.position), None),
            (od.DIGITAL_INPUTS, 0): (lambda: self._digital_inputs, None),
            (od.ERROR_HISTORY, 0): (lambda: len(self._error_history), self._clear_error_history),
        }
        for k in range(1, 9):
            self._process[(od.ERROR_HISTORY, k)] = (lambda k=k: self._history_entry(k), None)

        # Communication objects (cached from the OD by _refresh_config)
        self._saved_store: dict[int, dict[int, bytes]] = {}
        self._subscriptions: dict[int, Callable[..., None]] = {}
        self._rpdos: dict[int, _Pdo] = {}
        self._tpdos: list[_Pdo] = []
        self._pending_rpdo: dict[int, bytes] = {}
        self._sync_cob = 0x80
        self._emcy_cob: int | None = 0x80 + node_id
        self._hb_period = 0.0
        self._consumer_id = 0
        self._consumer_timeout = 0.0
        self._fe_window = 2000
        self._qs_option = 6
        self._qs_deceleration = 1.0

        self.network = network
        self.node = _Epos4Node(self, node_id, od.load_object_dictionary(node_id))
        network[node_id] = self.node
        self.node.data_store[od.IDENTITY] = {4: struct.pack('<I', 0x5A4D0000 | node_id)}
        self._saved_store = copy.deepcopy(self.node.data_store)
        self._refresh_config()
        self._compile_pdos()
        self._subscribe(0x000, self._on_nmt)
        self._subscribe(0x600 + node_id, self._on_sdo)
        if power_on:
            self.power_on()

    # ================================================================ public API
    def power_on(self) -> None:
        """Switch the drive on: boot-up frame, NMT PRE-OPERATIONAL, CiA 402 SWITCH ON DISABLED."""
        with self._lock:
            if self._powered:
                return
            self._powered = True
            self._reset(application=True)
        self._flush()

    def advance(self, dt: float) -> None:
        """Advance the drive by ``dt`` [s]: motion, CiA 402 reactions, supervision, bus timers.

        Raises:
            Epos4InputError: ``dt`` is not a finite positive number.
        """
        step = _as_float(dt)
        if not (math.isfinite(step) and step > 0.0):
            raise Epos4InputError('dt', dt, 'a finite time step > 0 [s]')
        with self._lock:
            if self._powered:
                now = self._clock()
                if not (self._sync_locked and self._state is Cia402State.OPERATION_ENABLED
                        and now - self._last_sync_step < self.SYNC_LOCK_TIMEOUT_S):
                    self._step_motion(step)
                self._service_timers(now)
        self._flush()

    @property
    def sync_locked(self) -> bool:
        """Whether CSP motion is stepped by the SYNCs (see :meth:`set_sync_locked`)."""
        return self._sync_locked

    def set_sync_locked(self, locked: bool) -> None:
        """Step CSP motion by one interpolation period (0x60C2) at every SYNC instead of in ``advance``.

        For wall-clock operation (the real-time thread): the drive's control loop is then locked
        to the master's SYNC as the EPOS4's is, so a late receive thread (Python scheduling)
        delays motion instead of turning the late set-points into a following error. While
        SYNCs come (gaps below ``SYNC_LOCK_TIMEOUT_S``) ``advance`` leaves OPERATION ENABLED
        motion alone and only services the timers and the other states; without SYNCs it moves
        the motor again. Off by default: a simulator calling ``advance`` owns the time.
        """
        with self._lock:
            self._sync_locked = bool(locked)
            self._last_sync_step = -math.inf

    #: Queued mode, after a resync (:meth:`resync_sync_queue`): the demand chases the live
    #: reference with at most these fractions of the motor's acceleration and speed (so the
    #: motor follows it and a real following error still shows), closing the gap on the braking
    #: curve of ``CATCH_UP_CLOSING`` of the motor's acceleration.
    CATCH_UP_ACCELERATION: float = 0.9
    CATCH_UP_SPEED: float = 0.98
    CATCH_UP_CLOSING: float = 0.4

    @property
    def sync_queued(self) -> bool:
        """Whether CSP set-points are queued per SYNC (see :meth:`set_sync_queue`)."""
        return self._sync_queue is not None

    @property
    def sync_backlog(self) -> int:
        """Queued mode: set-points received but not yet started (0 otherwise)."""
        q = self._sync_queue
        return len(q) if q is not None else 0

    @property
    def setpoint_starved(self) -> bool:
        """Queued mode: enabled in CSP, the current segment played out and no set-point waiting
        (a step now would hold the reference)."""
        q = self._sync_queue
        return (q is not None and not q and self._state is Cia402State.OPERATION_ENABLED
                and self._mode == od.MODE_CSP and self._ref_t >= self._seg_period * (1.0 - 1e-9))

    @property
    def catching_up(self) -> bool:
        """Queued mode: the demand is converging back onto the set-points after a resync."""
        return self._catch_up is not None

    def set_sync_queue(self, max_backlog_s: float | None) -> None:
        """Queue one CSP set-point per SYNC and start one per interpolation period of ``advance`` time.

        For a simulator whose time (``advance(dt)``) may lag the wall-clock SYNCs of a master in
        another process (a stalled simulator process): the EPOS4 consumes one set-point per
        0x60C2 period of *its* time, so when the caller catches up after a stall (steps run
        back to back) the drive replays the set-points in their real sequence instead of
        jumping to the newest one, and no following error appears that a real-time drive
        would not show. With a caller that advances exactly one period per SYNC the motion is
        the same as without the queue (bit for bit).

        A backlog longer than ``max_backlog_s`` [s] of set-points (the caller is hopelessly
        behind) is dropped as by :meth:`resync_sync_queue` and counted in ``sync_overflows``.
        A set-point sequence the motor cannot follow (a jump, a jammed or braked spool) still
        faults with 0x8611: the queue changes *when* set-points are applied, never their values.
        ``None`` switches back to the default (only the last SYNC's set-point counts). Ignored
        while SYNC-locked (:meth:`set_sync_locked`), where each SYNC steps the motion itself.

        Raises:
            Epos4InputError: ``max_backlog_s`` is not a positive number (``math.inf`` allowed).
        """
        if max_backlog_s is not None:
            value = _as_float(max_backlog_s)
            if not (value > 0.0):
                raise Epos4InputError('max_backlog_s', max_backlog_s, 'a backlog bound > 0 [s], or None')
        with self._lock:
            if max_backlog_s is None:
                self._sync_queue = None
                self._max_backlog_s = math.inf
            else:
                if self._sync_queue is None:
                    self._sync_queue = collections.deque()
                self._max_backlog_s = value
            self._catch_up = None

    #: Queued mode, while draining (:meth:`set_sync_drain`): segments last this fraction of 0x60C2.
    DRAIN_FACTOR: float = 0.9

    def set_sync_drain(self, keep: int | None) -> None:
        """Queued mode: while more than ``keep`` set-points wait, play segments 10 % faster.

        A caller that is on schedule (not catching up after a stall) has no reason for a
        backlog, yet one builds up whenever a step finds the queue empty because the SYNC was
        received a little late: each such step adds one period of latency for good. Draining
        removes it (one period per ten segments, the reference then runs at most 11 % faster;
        ``DRAIN_FACTOR``). ``None`` (default) stops draining: a catch-up replays set-points at
        their real pace.
        """
        if keep is not None and (not isinstance(keep, int) or keep < 0):
            raise Epos4InputError('keep', keep, 'a number of set-points >= 0, or None')
        self._drain_keep = keep

    def resync_sync_queue(self) -> int:
        """Queued mode: drop the backlog but for the newest set-point; return how many were dropped.

        The caller lost time it will not catch up (a simulator re-anchoring its schedule after
        a long stall). The drive then moves onto the live set-points with a demand within the
        motor's limits (``catching_up``, ``CATCH_UP_*``), under the usual following-error
        supervision, instead of jumping.
        """
        with self._lock:
            return self._resync()

    def _resync(self) -> int:
        q = self._sync_queue
        if q is None or len(q) <= 1:
            return 0
        dropped = len(q) - 1
        newest = q[-1]
        self.sync_resyncs += 1
        self.sync_targets_dropped += dropped
        if self._state is Cia402State.OPERATION_ENABLED and self._mode == od.MODE_CSP:
            # The newest set-point becomes the end of the current segment (the live reference
            # continues smoothly from it with the next SYNCs); the demand keeps its position as
            # an offset from that reference, removed with limited rate in _step_motion.
            q.clear()
            self._ref_from = self._ref_to = float(newest)
            self._ref_t = self._seg_period = self._ref_period
            self._ref_idle = False
            # the demand continues from where it is, at the motor's speed (no jump)
            self._catch_up = [self._demand, self.motor.velocity]
        else:
            q.clear()
            q.append(newest)
        logger.info('node %d: %d queued set-points dropped (caller behind by %.1f ms)', self.node_id, dropped,
                    1e3 * dropped * self._ref_period)
        return dropped

    @property
    def position(self) -> float:
        """Motor position of the model [inc] (0x6064 is this, rounded)."""
        return self.motor.position

    @property
    def velocity(self) -> float:
        """Motor velocity [inc/s] (0x606C reports it in rpm)."""
        return self.motor.velocity

    @property
    def current(self) -> float:
        """Estimated motor current [A] (0x30D1:02 reports it in mA)."""
        return self.motor.current

    @property
    def state(self) -> Cia402State:
        return self._state

    @property
    def nmt_state(self) -> str:
        return od.NMT_STATE_NAMES[self._nmt]

    @property
    def error_code(self) -> int:
        """0x603F: the active EPOS4 error code (0 when not in fault)."""
        return self._fault_code

    @property
    def digital_inputs(self) -> int:
        return self._digital_inputs

    @property
    def on_bus(self) -> bool:
        return self._on_bus

    @property
    def statusword(self) -> int:
        """0x6041 composed from the state and the CSP flags (as :func:`.cia402.statusword`, inlined:
        it is packed into every TPDO1)."""
        st = self._state
        m = self.motor
        sw = _STATE_WORDS[st]
        limit = self._digital_inputs & (od.DI_NEGATIVE_LIMIT | od.DI_POSITIVE_LIMIT)
        if limit:
            sw |= od.SW_INTERNAL_LIMIT
        if st is Cia402State.OPERATION_ENABLED:
            if m.velocity == 0.0 and abs(self._ref_to - m.position) < 0.5:
                sw |= od.SW_TARGET_REACHED
            if self._mode == od.MODE_CSP and not limit and not self._jammed:
                sw |= od.SW_DRIVE_FOLLOWS
        elif st is Cia402State.QUICK_STOP_ACTIVE and m.velocity == 0.0:
            sw |= od.SW_TARGET_REACHED
        if self._following_error:
            sw |= od.SW_FOLLOWING_ERROR
        if abs(m.current) > self.params.nominal_current:
            sw |= od.SW_WARNING
        return sw

    def set_cable_tension(self, tension: float) -> None:
        """Cable tension on the spool [N] (>= 0): the load torque of the current estimate."""
        value = _as_float(tension)
        if not (math.isfinite(value) and value >= 0.0):
            raise Epos4InputError('tension', tension, 'a finite tension >= 0 [N]')
        self.motor.tension = value

    # ---------------------------------------------------------------- fault injection
    def leave_bus(self) -> None:
        """The drive drops off the bus: it stops receiving and sending anything (cable cut)."""
        self._on_bus = False

    def rejoin_bus(self) -> None:
        """Reconnect. Timers that expired meanwhile (consumer heartbeat) have already acted."""
        with self._lock:
            self._on_bus = True
            self._hb_next = self._clock()

    def stop_heartbeat(self) -> None:
        """Stop producing heartbeats (everything else keeps working)."""
        self._heartbeat_enabled = False

    def resume_heartbeat(self) -> None:
        with self._lock:
            self._heartbeat_enabled = True
            self._hb_next = self._clock()

    def inject_fault(self, code: int, *, ramp: bool = False) -> None:
        """Raise EPOS4 error ``code``: 0x603F, 0x1001, EMCY frame, fault reaction.

        ``ramp`` selects the quick-stop ramp as fault reaction (else the power stage is
        switched off at once and the brake holds).
        """
        if not isinstance(code, int) or not 0x0001 <= code <= 0xFFFF:
            raise Epos4InputError('code', code, 'an error code in 0x0001..0xFFFF')
        with self._lock:
            self._raise_fault(code, ramp=ramp)
        self._flush()

    def inject_following_error(self) -> None:
        """Fault 0x8611 as if the following error had exceeded 0x6065."""
        with self._lock:
            self._following_error = True
            self._raise_fault(od.ERR_FOLLOWING_ERROR, ramp=False)
        self._flush()

    def inject_overcurrent(self) -> None:
        """Fault 0x2310 (power stage off at once)."""
        self.inject_fault(od.ERR_OVERCURRENT)

    def set_jammed(self, jammed: bool) -> None:
        """Block the spool mechanically: the motor stalls, the following error builds up."""
        self._jammed = bool(jammed)

    def set_limit_sensor_stuck(self, stuck: LimitStuck | None) -> None:
        """Force the limit sensors: 'negative' / 'positive' = that input stuck on, 'off' = both
        never trip, None = normal."""
        if stuck not in (None, 'negative', 'positive', 'off'):
            raise Epos4InputError('stuck', stuck, "None, 'negative', 'positive' or 'off'")
        with self._lock:
            self._limit_stuck = stuck
            self._update_inputs()

    def close(self) -> None:
        """Leave the bus and detach from the network (the network itself is the caller's)."""
        with self._lock:
            self._on_bus = False
            self._powered = False
            if self.node_id in self.network.nodes and self.network.nodes[self.node_id] is self.node:
                del self.network[self.node_id]
            else:
                self._unsubscribe_all()

    # ================================================================ CiA 402
    def _set_controlword(self, value: int) -> None:
        if value == self._controlword and self._state is Cia402State.OPERATION_ENABLED:
            return  # the cyclic "enable operation" of every RPDO: nothing to evaluate
        with self._lock:
            old = self._controlword
            self._controlword = value
            if value & od.CW_FAULT_RESET and not old & od.CW_FAULT_RESET:
                # A fault reset edge is a command of its own: the other bits are evaluated on the next write.
                if self._state == Cia402State.FAULT:
                    self._fault_reset()
                return
            cmd = decode_command(value)
            new, action = transition(self._state, cmd, self._qs_option)
            if new != self._state or action != Action.NONE:
                self._enter(new, action)

    def _enter(self, state: Cia402State, action: Action) -> None:
        m = self.motor
        if action == Action.ENABLE:
            # The EPOS4 starts from the actual position; the first SYNC then takes 0x607A.
            self._ref_from = self._ref_to = self._demand = m.position
            self._ref_t = 0.0
            self._latched_target = None
            self._clear_queue()
        elif action == Action.BRAKE:
            m.brake()
            self._demand = m.position
        elif action == Action.QUICK_STOP:
            self._after_stop = (Cia402State.SWITCH_ON_DISABLED if self._qs_option in (1, 2)
                                else Cia402State.QUICK_STOP_ACTIVE)
        logger.debug('node %d: %s -> %s (%s)', self.node_id, self._state.name, state.name, action.value)
        if state is not Cia402State.OPERATION_ENABLED:
            self._catch_up = None
        self._state = state

    def _history_entry(self, k: int) -> int:
        if k > len(self._error_history):
            raise _abort(od.ABORT_NO_DATA, f'error history has {len(self._error_history)} entries')
        return self._error_history[k - 1]

    def _clear_error_history(self, value: int) -> None:
        if value != 0:
            raise _abort(od.ABORT_VALUE_RANGE, 'only 0 may be written to 0x1003:00')
        self._error_history.clear()

    def _raise_fault(self, code: int, *, ramp: bool) -> None:
        self._error_history.insert(0, code)  # every error is logged, also one raised while in fault
        del self._error_history[8:]
        if self._state in (Cia402State.FAULT, Cia402State.FAULT_REACTION_ACTIVE):
            logger.info('node %d: error 0x%04X while already in fault 0x%04X', self.node_id, code, self._fault_code)
            return
        self._fault_code = code
        self._error_register = od.error_register_for(code)
        self._catch_up = None
        self._emcy(code)
        logger.info('node %d: fault 0x%04X (%s) in %s', self.node_id, code, od.ERROR_NAMES.get(code, 'unknown'),
                    self._state.name)
        if ramp and self._state in POWERED_STATES and not self.motor.at_rest:
            self._state = Cia402State.FAULT_REACTION_ACTIVE
        else:
            self.motor.brake()
            self._demand = self.motor.position
            self._state = Cia402State.FAULT

    def _fault_reset(self) -> None:
        self._fault_code = od.ERR_NONE
        self._error_register = 0
        self._following_error = False
        self._consumer_last = None  # consumer monitoring restarts with the next heartbeat
        self._state = Cia402State.SWITCH_ON_DISABLED
        self._emcy(od.ERR_NONE)
        logger.info('node %d: fault reset', self.node_id)

    def _set_mode(self, value: int) -> None:
        if value not in od.EMULATED_MODES:
            raise _abort(od.ABORT_VALUE_RANGE, f'mode of operation {value} is not emulated (CSP = 8 only)')
        with self._lock:
            if value != self._mode:
                self._mode = value
                self._ref_from = self._ref_to = self._demand = self.motor.position
                self._ref_t = 0.0
                self._clear_queue()

    def _clear_queue(self) -> None:
        if self._sync_queue is not None:
            self._sync_queue.clear()
        self._ref_idle = True
        self._catch_up = None

    def _set_target(self, value: int) -> None:
        self._target = value

    # ================================================================ motion
    def _update_inputs(self) -> int:
        pos = self.motor.position
        stuck = self._limit_stuck
        if stuck is None:
            di = (od.DI_NEGATIVE_LIMIT if pos <= self.negative_limit_at else 0) | \
                 (od.DI_POSITIVE_LIMIT if pos >= self.positive_limit_at else 0)
        elif stuck == 'off':
            di = 0
        else:
            di = od.DI_NEGATIVE_LIMIT if stuck == 'negative' else od.DI_POSITIVE_LIMIT
        self._digital_inputs = di
        return di

    def _reference(self, t: float) -> float:
        if t >= self._seg_period:
            return self._ref_to
        return self._ref_from + (self._ref_to - self._ref_from) * (t / self._seg_period)

    def _catch_up_step(self, dt: float, live_start: float, live_end: float) -> tuple[float, float]:
        """After a resync: the demand over one step, a limited chaser of the live reference.

        The demand (position, velocity) starts where the motor is going and follows the live
        reference with its own acceleration within ``CATCH_UP_ACCELERATION`` and speed within
        ``CATCH_UP_SPEED`` of the motor's limits, whatever the reference does (a jump, a
        held segment): the motor follows it without lag, so supervision stays meaningful. The
        gap closes on the braking curve of ``CATCH_UP_CLOSING`` of the motor's acceleration.
        Once on the reference (within half an increment, at its speed) the reference is the
        demand again.
        """
        cu = self._catch_up
        assert cu is not None
        d, v = cu
        p = self.params
        v_live = (live_end - live_start) / dt
        e = live_end - (d + v * dt)  # gap at the end of this step if the demand coasted
        a_close = self.CATCH_UP_CLOSING * p.max_acceleration
        v_want = v_live + math.copysign(min(abs(e) / dt, math.sqrt(2.0 * a_close * abs(e))), e)
        dv = self.CATCH_UP_ACCELERATION * p.max_acceleration * dt
        v_cap = self.CATCH_UP_SPEED * p.max_speed
        v_new = min(max(v + min(max(v_want - v, -dv), dv), -v_cap), v_cap)
        d_new = d + v_new * dt
        if abs(d_new - live_end) < 0.5 and abs(v_new - v_live) <= dv:
            self._catch_up = None  # on the reference: it is the demand again
            return d, live_end
        cu[0], cu[1] = d_new, v_new
        return d, d_new

    def _queued_reference(self, dt: float) -> tuple[float, float]:
        """Queued mode: the reference at the start and end of a step of ``dt``, starting the queued
        set-points one per interpolation period (several if ``dt`` spans several periods)."""
        q = self._sync_queue
        ref_start = self._reference(self._ref_t)
        left = dt
        # a segment ending inside this step hands over to the next set-point (1e-9: float round-off
        # of accumulated steps must not push a set-point to the following step)
        while q and (self._ref_idle or self._ref_t + left > self._seg_period * (1.0 + 1e-9)):
            if not self._ref_idle:
                left -= max(self._seg_period - self._ref_t, 0.0)
            self._ref_from = self._reference(self._ref_t) if self._ref_idle else self._ref_to
            self._ref_to = float(q.popleft())
            self._ref_t = 0.0
            self._ref_idle = False
            keep = self._drain_keep
            self._seg_period = self._ref_period * (self.DRAIN_FACTOR if keep is not None and len(q) > keep else 1.0)
        if q or self._ref_t < self._seg_period:
            self._held_s = 0.0
        else:
            self._held_s += left
        self._ref_t += left
        return ref_start, self._reference(self._ref_t)

    def _step_motion(self, dt: float) -> None:
        m = self.motor
        di = self._update_inputs()
        block_neg = bool(di & od.DI_NEGATIVE_LIMIT)
        block_pos = bool(di & od.DI_POSITIVE_LIMIT)
        st = self._state
        if st == Cia402State.OPERATION_ENABLED:
            if self._sync_queue is not None and self._mode == od.MODE_CSP and not self._sync_locked:
                ref_start, ref_end = self._queued_reference(dt)
            else:
                if self._mode == od.MODE_CSP and self._latched_target is not None:
                    # New set-point from the last SYNC: interpolate from the current demand over 0x60C2.
                    self._ref_from = self._reference(self._ref_t)
                    self._ref_to = float(self._latched_target)
                    self._ref_t = 0.0
                    self._latched_target = None
                ref_start = self._reference(self._ref_t)
                self._ref_t += dt
                ref_end = self._reference(self._ref_t)
            if self._catch_up is not None:
                ref_start, ref_end = self._catch_up_step(dt, ref_start, ref_end)
            self._demand_rate = (ref_end - ref_start) / dt
            # An active limit sensor holds the demand at the actual position on its side.
            if block_neg:
                ref_start, ref_end = max(ref_start, m.position), max(ref_end, m.position)
            if block_pos:
                ref_start, ref_end = min(ref_start, m.position), min(ref_end, m.position)
            if self._jammed:
                m.jammed(dt, ref_end)
            else:
                m.track(dt, ref_start, ref_end, block_negative=block_neg, block_positive=block_pos)
            self._demand = ref_end
            if self._fe_window != 0xFFFFFFFF and abs(ref_end - m.position) > self._fe_window:
                self.fault_context = (
                    f'demand {ref_end:.0f} inc, actual {m.position:.0f} inc (window {self._fe_window}), '
                    f'velocity {m.velocity:.0f} inc/s, demand step {ref_end - ref_start:.0f} inc in {dt * 1e3:.2f} ms'
                    + (f', queued set-points {len(self._sync_queue)}, reference held {1e3 * self._held_s:.1f} ms '
                       'for want of a SYNC' + (', catching up after a resync' if self._catch_up else '')
                       if self._sync_queue is not None else ''))
                self._following_error = True
                self._raise_fault(od.ERR_FOLLOWING_ERROR, ramp=False)
        elif st in (Cia402State.QUICK_STOP_ACTIVE, Cia402State.FAULT_REACTION_ACTIVE):
            if not m.at_rest:
                if self._jammed:
                    m.jammed(dt, m.position)
                else:
                    m.decelerate(dt, self._qs_deceleration, block_negative=block_neg, block_positive=block_pos)
            self._demand = m.position
            if m.at_rest:
                if st == Cia402State.FAULT_REACTION_ACTIVE:
                    self._enter(Cia402State.FAULT, Action.BRAKE)
                elif self._after_stop == Cia402State.SWITCH_ON_DISABLED:
                    self._enter(Cia402State.SWITCH_ON_DISABLED, Action.BRAKE)
                else:
                    m.track(dt, m.position, m.position)  # option 5/6: hold the position, powered
        else:
            m.brake()  # brake on: the position is frozen
            self._demand = m.position

    # ================================================================ NMT / reset
    def _reset(self, *, application: bool) -> None:
        """Reset node (application) or reset communication, then boot-up."""
        store = self.node.data_store
        saved = copy.deepcopy(self._saved_store)
        if application:
            store.clear()
            store.update(saved)
            self._state = Cia402State.SWITCH_ON_DISABLED  # NOT READY -> SWITCH ON DISABLED (T1) at once
            self.motor.brake()
            self._demand = self._ref_from = self._ref_to = self.motor.position
            self._controlword = 0
            self._mode = od.MODE_NONE
            self._target = _i32(self.motor.position)  # as if homed: the SAM winches keep their zero
            self._latched_target = None
            self._clear_queue()
            self._fault_code = od.ERR_NONE
            self._error_register = 0
            self._following_error = False
            self._error_history.clear()
        else:
            for index in [i for i in store if i < 0x2000]:
                del store[index]
            store.update({i: v for i, v in saved.items() if i < 0x2000})
        self._pending_rpdo.clear()
        self._consumer_last = None
        self._refresh_config()
        self._compile_pdos()
        self._nmt = od.NMT_INITIALISING
        self._queue(0x700 + self.node_id, b'\x00')  # boot-up
        self._nmt = od.NMT_PRE_OPERATIONAL
        self._hb_next = self._clock() + self._hb_period if self._hb_period > 0 else math.inf

    def _on_nmt(self, can_id: int, data: bytes, timestamp: float) -> None:
        if not self._on_bus or not self._powered or len(data) < 2:
            return
        cs, target = data[0], data[1]
        if target not in (0, self.node_id):
            return
        with self._lock:
            before = self._nmt
            if cs == od.NMT_CS_START:
                if self._nmt != od.NMT_OPERATIONAL:
                    for pdo in self._tpdos:
                        pdo.sync_counter = 0
                        pdo.last_payload = None
                self._nmt = od.NMT_OPERATIONAL
            elif cs == od.NMT_CS_STOP:
                self._nmt = od.NMT_STOPPED
            elif cs == od.NMT_CS_PRE_OPERATIONAL:
                self._nmt = od.NMT_PRE_OPERATIONAL
            elif cs == od.NMT_CS_RESET_NODE:
                self._reset(application=True)
            elif cs == od.NMT_CS_RESET_COMMUNICATION:
                self._reset(application=False)
            else:
                logger.info('node %d: unknown NMT command 0x%02X ignored', self.node_id, cs)
            if self._nmt != before and cs in (od.NMT_CS_START, od.NMT_CS_STOP, od.NMT_CS_PRE_OPERATIONAL):
                self._heartbeat_now()
        self._flush()

    def _heartbeat_now(self) -> None:
        """Send the heartbeat at once and restart its period (on an NMT state change).

        As CANopenNode-based devices do: the master learns the new state without waiting for the
        next period, and a master on simulated time (a paused clock at start-up) sees OPERATIONAL
        before any time has passed. A reset's boot-up message is its own announcement.
        """
        if self._hb_period > 0 and self._heartbeat_enabled:
            self._queue(0x700 + self.node_id, bytes((self._nmt,)))
            self._hb_next = self._clock() + self._hb_period

    # ================================================================ SDO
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

    # ================================================================ PDO configuration
    def _stored(self, index: int, sub: int) -> int:
        return int(self.node.stored_value(index, sub))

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
        value, exponent = s(od.INTERPOLATION_PERIOD, 1), s(od.INTERPOLATION_PERIOD, 2)
        self._ref_period = max(value * 10.0 ** exponent, 1e-6)  # 0 = no interpolation: take the target at once
        self._seg_period = self._ref_period

    # ================================================================ PDO / SYNC traffic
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
        for setter, value in zip(pdo.setters, pdo.codec.unpack_from(data), strict=True):
            try:
                setter(value)
            except SdoAbortedError as exc:
                logger.warning('node %d: RPDO%d value %r rejected (0x%08X)', self.node_id, pdo.number, value,
                               exc.code)

    def _on_sync(self, can_id: int, data: bytes, timestamp: float) -> None:
        # Hot path (every control cycle): no allocation beyond the TPDO payloads.
        if not self._on_bus or self._nmt != od.NMT_OPERATIONAL:
            return
        with self._lock:
            if self._pending_rpdo:
                for cob, payload in self._pending_rpdo.items():
                    self._apply_rpdo(self._rpdos[cob], payload)
                self._pending_rpdo.clear()
            csp = self._mode == od.MODE_CSP and self._state is Cia402State.OPERATION_ENABLED
            if csp:
                q = self._sync_queue
                if q is None or self._sync_locked:
                    self._latched_target = self._target
                else:
                    q.append(self._target)
                    if len(q) * self._ref_period > self._max_backlog_s:
                        self.sync_overflows += 1
                        self._resync()
                    if self.setpoint_event is not None:
                        self.setpoint_event.set()
            out = self._outbox
            for pdo in self._tpdos:
                tt = pdo.trans_type
                if tt == 0:  # acyclic synchronous: at the SYNC, if the data changed
                    payload = pdo.payload()
                    if payload != pdo.last_payload:
                        pdo.last_payload = payload
                        out.append((pdo.cob_id, payload))
                elif tt <= 240:
                    pdo.sync_counter += 1
                    if pdo.sync_counter >= tt:
                        pdo.sync_counter = 0
                        out.append((pdo.cob_id, pdo.payload()))
            if csp and self._sync_locked and self._powered:
                # after sampling the TPDOs: they report the state at the SYNC, as on the drive
                self._step_motion(self._ref_period)
                self._last_sync_step = self._clock()
            self.sync_count += 1
        self._flush()
        listener = self.sync_listener
        if listener is not None:
            listener()

    def _on_master_heartbeat(self, can_id: int, data: bytes, timestamp: float) -> None:
        if self._on_bus:
            self._consumer_last = self._clock()

    #: Queued mode: a gap between two ``advance`` calls longer than this [s] is the caller's stall.
    STALL_S: float = 0.05

    def _service_timers(self, now: float) -> None:
        if self._sync_queue is not None:
            # The caller (the simulator process) stalled: its receive thread did not run either,
            # so the master's heartbeats of that time are still unread. A real drive does not
            # stall; the consumer supervision does not count the stall.
            gap = now - self._last_service
            if gap > self.STALL_S and self._consumer_last is not None:
                self._consumer_last += gap
                self.stall_credit_s += gap
            self._last_service = now
        if self._hb_period > 0 and self._heartbeat_enabled and now >= self._hb_next:
            self._queue(0x700 + self.node_id, bytes((self._nmt,)))
            self._hb_next += self._hb_period
            if self._hb_next < now:  # late (stalled caller): resynchronise instead of bursting
                self._hb_next = now + self._hb_period
        if self._consumer_timeout > 0 and self._consumer_last is not None \
                and now - self._consumer_last > self._consumer_timeout:
            self._consumer_last = None
            logger.warning('node %d: heartbeat of node %d lost', self.node_id, self._consumer_id)
            self._raise_fault(od.ERR_CAN_HEARTBEAT, ramp=True)
        if self._nmt == od.NMT_OPERATIONAL:
            for pdo in self._tpdos:
                if pdo.trans_type >= 254 and now - pdo.last_sent >= pdo.inhibit_s - 1e-7:  # 0.1 us: clock round-off
                    payload = pdo.payload()
                    if payload != pdo.last_payload:
                        pdo.last_payload = payload
                        pdo.last_sent = now
                        self._queue(pdo.cob_id, payload)

    # ================================================================ frames
    def _emcy(self, code: int) -> None:
        if self._emcy_cob is not None and self._nmt in (od.NMT_PRE_OPERATIONAL, od.NMT_OPERATIONAL):
            self._queue(self._emcy_cob, _EMCY.pack(code, self._error_register, bytes(5)))

    def _queue(self, cob_id: int, data: bytes) -> None:
        self._outbox.append((cob_id, data))

    def _flush(self) -> None:
        with self._lock:
            if not self._outbox:
                return
            frames, self._outbox = self._outbox, []
        if not self._on_bus:
            return
        net = self.network
        for cob_id, data in frames:
            # canopen's send_message, with the payload kept as immutable bytes: python-can's
            # Message would make it a bytearray, and the virtual backend's deep copy of a
            # bytearray costs more than the rest of the copy (a fresh Message per frame: a
            # backend may keep the object, e.g. an in-process pair bus).
            msg = can.Message(arbitration_id=cob_id, is_extended_id=False, dlc=len(data))
            msg.data = bytes(data)
            try:
                with net.send_lock:
                    net.bus.send(msg)
            except Exception as exc:  # noqa: BLE001 - a bus error must never kill the caller's thread
                logger.warning('node %d: could not send 0x%03X: %s', self.node_id, cob_id, exc)

    def _subscribe(self, cob_id: int, callback: Callable[..., None]) -> None:
        self.network.subscribe(cob_id, callback)
        self._subscriptions[cob_id] = callback

    def _unsubscribe(self, cob_id: int) -> None:
        callback = self._subscriptions.pop(cob_id, None)
        if callback is not None and callback in self.network.subscribers.get(cob_id, ()):
            self.network.unsubscribe(cob_id, callback)

    def _unsubscribe_all(self) -> None:
        for cob_id in list(self._subscriptions):
            self._unsubscribe(cob_id)

    def __repr__(self) -> str:
        return (f'Epos4Drive(node_id={self.node_id}, nmt={self.nmt_state}, state={self._state.name}, '
                f'position={self.motor.position:.1f} inc, error=0x{self._fault_code:04X})')
