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

Modes of operation (0x6060): cyclic synchronous position (8), profile position (1) and homing (6,
method 37), exactly those 0x6502 advertises; 0 = no mode, the motor holds its position.

What is not emulated (the master must not rely on it): the other modes of the real EPOS4 (PV,
CSV, CST), RTR, node guarding, LSS, SDO block transfer, the 0x6007 abort-connection reaction,
RPDO timeout, the 0x1003 additional-information bits.

This module is the drive's construction, its public calls and state, and NMT; the rest has a
module each, whose classes :class:`Epos4Drive` inherits: :mod:`.sdo` (object-dictionary writes),
:mod:`.pdo` (PDO configuration and RPDOs), :mod:`.device_control` (CiA 402), :mod:`.profile_modes`
(profile position and homing), :mod:`.sync_queue`
(the SYNC set-point queue), :mod:`.motion`, :mod:`.bus` (SYNC, timers, frames) and
:mod:`.faults` (fault injection).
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

import canopen
import numpy as np

from sam_description import Rigging, SamConfig, load_config

from . import od
from .bus import BusTraffic
from .cia402 import Cia402State, statusword
from .device_control import DeviceControl
from .errors import Epos4ConfigError, Epos4InputError, _as_float
from .faults import FaultInjection, LimitStuck
from .motion import Motion
from .motor import MotorModel, MotorParams
from .pdo import PdoMapping, _Pdo
from .profile_modes import ProfileModes
from .sdo import ObjectWrites, _Epos4Node
from .sync_queue import SyncQueue

logger = logging.getLogger(__name__)

#: Statusword of each state with the always-on bits (remote after T1, homed: SAM's winches keep their zero).
_STATE_WORDS = {st: statusword(st) for st in Cia402State}
_I32_MIN, _I32_MAX = -(1 << 31), (1 << 31) - 1


def _i32(x: float) -> int:
    """Round to the nearest increment and saturate to INTEGER32."""
    v = math.floor(x + 0.5)
    return max(_I32_MIN, min(v, _I32_MAX))


class Epos4Drive(ObjectWrites, PdoMapping, DeviceControl, ProfileModes, SyncQueue, Motion, BusTraffic,
                 FaultInjection):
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
        #: held from taking the outbox to the last frame sent (see _flush)
        self._send_lock = threading.RLock()
        self.send_errors = 0  #: frames the bus refused (a dead bus refuses every one)
        self._send_error_logged = -math.inf  # monotonic time of the last send-error line [s]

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
        #: 0x6064 = motor position + this [inc]: 0 until a homing (0x6098 = 37) sets 0x6064 to 0x607C
        self._pos_shift = 0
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
            (od.POSITION_DEMAND, 0): (lambda: _i32(self._demand + self._pos_shift), None),
            (od.POSITION_ACTUAL, 0): (lambda: _i32(m.position + self._pos_shift), None),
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
        self._pp_velocity = self._pp_acceleration = self._pp_deceleration = 1.0  #: PPM profile [inc/s, inc/s^2]
        self._reset_profile()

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
                        and self._mode == od.MODE_CSP and now - self._last_sync_step < self.SYNC_LOCK_TIMEOUT_S):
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

    @property
    def position(self) -> float:
        """Motor position of the model [inc] (0x6064 is this, rounded, plus :attr:`home_shift`)."""
        return self.motor.position

    @property
    def home_shift(self) -> int:
        """0x6064 minus the motor position [inc]: 0 until a homing (method 37) moves the zero."""
        return self._pos_shift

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
        """0x6041 composed from the state and the mode's flags (as :func:`.cia402.statusword`,
        inlined: it is packed into every TPDO1)."""
        st = self._state
        m = self.motor
        sw = _STATE_WORDS[st]
        limit = self._digital_inputs & (od.DI_NEGATIVE_LIMIT | od.DI_POSITIVE_LIMIT)
        if limit:
            sw |= od.SW_INTERNAL_LIMIT
        if st is Cia402State.OPERATION_ENABLED:
            mode = self._mode
            if mode == od.MODE_PP or mode == od.MODE_HMM:
                sw |= self._profile_status()
            else:
                if m.velocity == 0.0 and abs(self._ref_to - m.position) < 0.5:
                    sw |= od.SW_TARGET_REACHED
                if mode == od.MODE_CSP and not limit and not self._jammed:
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

    def close(self) -> None:
        """Leave the bus and detach from the network (the network itself is the caller's)."""
        with self._lock:
            self._on_bus = False
            self._powered = False
            if self.node_id in self.network.nodes and self.network.nodes[self.node_id] is self.node:
                del self.network[self.node_id]
            else:
                self._unsubscribe_all()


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
            # as if homed: the SAM winches keep their zero (and a homing's shift, as the position)
            self._target = _i32(self.motor.position + self._pos_shift)
            self._latched_target = None
            self._clear_queue()
            self._reset_profile()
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

    def __repr__(self) -> str:
        return (f'Epos4Drive(node_id={self.node_id}, nmt={self.nmt_state}, state={self._state.name}, '
                f'position={self.motor.position:.1f} inc, error=0x{self._fault_code:04X})')
