"""The CANopen master for SAM's winch drives: boot, configure, enable, cycle, supervise.

:class:`WinchDriver` owns a ``canopen.Network`` on an injected python-can bus and one
:class:`Drive` per node id (cable i = ``node_ids[i]``). Its life:

1. ``start()``: refuse if the cyclic traffic exceeds ``max_bus_load``; NMT reset communication
   and wait for every boot-up; configure each drive by SDO (heartbeats, CSP mode verified through
   0x6061, 0x60C2 = SYNC period, quick-stop option, following-error window, PDO mapping); NMT
   start and wait for OPERATIONAL heartbeats; start the cycle thread (drives DISABLED).
2. The cycle (``cycle()``, called by a dedicated thread on a monotonic schedule, or by a
   lock-stepped caller): supervise (heartbeat age, NMT state, TPDO1 age, CiA 402 fault, limit
   sensor plausibility) -> per drive a controlword and a target (the command through a
   velocity/acceleration-limited profile, :mod:`.ramp`) -> one RPDO per drive -> SYNC -> master
   heartbeat when due. Before each cycle the same thread takes in, without blocking, every frame
   that came since the last one and hands it to :class:`FrameDispatch`: TPDOs are decoded
   straight from the frame into plain attributes (a table by COB-ID), every other frame (SDO,
   NMT heartbeat, EMCY) goes on to canopen. One thread and one wake-up per cycle, no receive
   thread woken for every TPDO burst and no hand-over of the interpreter lock between the two
   (at slow SYNC rates the thread also takes frames in every ``RECEIVE_POLL_S`` while it waits,
   so SDO answers are not held for a period). Before the cycle thread starts (boot, SDO
   configuration) and after it stops, canopen's notifier thread receives.
3. ``enable()`` / ``disable()`` / ``halt()`` / ``recover()`` change the driver mode; the cycle
   carries the drives through the CiA 402 transitions.

Faults latch: one drive faulted or lost -> the others quick-stop, ``status().message`` says which
and why, until ``recover()`` (fault reset, reboot of lost drives, re-enable) brings all back.
Thread safety: ``command()``, ``status()`` and the mode calls may come from any thread.
"""

from __future__ import annotations

import ctypes
import gc
import logging
import collections
import math
import os
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from enum import Enum
from pathlib import Path
from typing import Self

import can
import canopen
import numpy as np
from canopen.emcy import EmcyError

from sam_description import Rigging
from sam_description.config import SamConfig, load_config

from . import objects as obj
from . import pdo, ramp
from .busload import BusLoad, cyclic_bus_load
from .cia402 import (
    CW_ENABLE_OPERATION,
    CW_FAULT_RESET,
    DriveState,
    controlword_quick_stop,
    controlword_towards_disabled,
    controlword_towards_enabled,
    decode_state,
    is_faulted,
)
from .emcy import Emergency, error_name
from .errors import (
    BusLoadError,
    CommandError,
    ConfigurationError,
    DriveNotRespondingError,
    DriverStateError,
    StateTransitionError,
    WinchError,
)
from .nmt import (
    STATE_BOOTUP,
    STATE_OPERATIONAL,
    HeartbeatMonitor,
    nmt_state_name,
    reset_and_wait_bootup,
    start_and_wait_operational,
)
from .sdo import SdoConfigurator

logger = logging.getLogger(__name__)

#: GIL switch interval for a process that hosts the driver [s] (sam-winch-driver sets it). CPython
#: lets a running thread keep the GIL for up to 5 ms before a waiting one gets it: the SYNC thread
#: waking for its slot would start that late whenever another thread is busy in Python.
GIL_SWITCH_INTERVAL_S = 2.5e-4

#: Longest ``sync_spin_s`` as a fraction of the SYNC period (the spin holds the interpreter lock).
MAX_SPIN_FRACTION = 0.25

_STATE_OF_STATUSWORD = [decode_state(sw) for sw in range(0x80)]  # state bits are in the low byte

_new_object = object.__new__


class CyclicFrame(can.Message):
    """A frame the driver sends every cycle (SYNC, RPDO, heartbeat): a ``can.Message`` with a cheap copy.

    python-can's ``virtual`` backend deep-copies every sent frame once per other bus on the
    channel, in the sender's thread; ``Message.__deepcopy__`` goes through ``Message.__init__``
    with keyword arguments and deep-copies channel and payload (a third of a virtual send).
    This copy sets the same slots directly and shares the payload, which the driver keeps as
    immutable ``bytes`` (a new one per cycle from ``struct.pack``). The copy is a plain
    ``can.Message`` equal field by field to what python-can's own copy gives. Backends that
    serialise instead (SocketCAN, python-can-remote) never copy and are unaffected.
    """

    __slots__ = ()

    def __deepcopy__(self, memo: dict | None) -> can.Message:
        c = _new_object(can.Message)
        c.timestamp = self.timestamp
        c.arbitration_id = self.arbitration_id
        c.is_extended_id = self.is_extended_id
        c.is_remote_frame = self.is_remote_frame
        c.is_error_frame = self.is_error_frame
        c.channel = self.channel
        c.dlc = self.dlc
        data = self.data
        c.data = data if type(data) is bytes else bytearray(data)  # bytes: immutable, shared safely
        c.is_fd = self.is_fd
        c.is_rx = self.is_rx
        c.bitrate_switch = self.bitrate_switch
        c.error_state_indicator = self.error_state_indicator
        return c


@dataclass(frozen=True)
class DriverConfig:
    """Settings of the master (SI units). ``validate()`` names the offending field and valid range."""

    node_ids: tuple[int, ...] = (1, 2, 3)  #: CANopen node ids, cable i = node_ids[i]
    names: tuple[str, ...] = ('winch_1', 'winch_2', 'winch_3')
    bitrate: int = 1_000_000  #: CAN bit rate [bit/s] (for the bus-load budget; the bus is opened outside)
    sync_period_s: float = 0.001  #: SYNC / control period [s]
    heartbeat_period_s: float = 0.1  #: producer heartbeat of the drives (0x1017) and of the master [s]
    heartbeat_timeout_s: float = 0.35  #: consumer timeout, master side and drive side (0x1016) [s]
    command_timeout_s: float = 0.1  #: no command for this long -> hold position [s]
    max_bus_load: float = 0.8  #: refuse to start above this computed bus load [0..1]
    tpdo2_divider: int = 10  #: TPDO2 (current, digital inputs) every n-th SYNC
    master_node_id: int = 0x7F  #: id of the master's own heartbeat (the drives consume it)
    following_error_window: int = 2000  #: 0x6065 [inc]
    max_rate: float = 0.25  #: cable rate limit of the target profile [m/s]
    max_accel: float = 0.75  #: cable acceleration limit of the target profile [m/s^2]
    limit_sensor_margin: float = 0.005  #: the optical sensors trip this far from the range ends [m]
    eds_path: str = ''  #: vendor EDS for the drives; '' = the built-in object subset
    realtime_priority: int = 0  #: SCHED_FIFO priority of the SYNC thread (1..99), 0 = normal scheduling
    #: Busy-wait this long before each SYNC instead of sleeping [s]: the thread sleeps to
    #: ``slot - sync_spin_s``, takes in the received frames, then spins on the clock to the slot.
    #: 0 = sleep to the slot. The spin is CPU the driver spends every cycle (counted in its CPU
    #: figures); below ``MAX_SPIN_FRACTION`` of a period.
    sync_spin_s: float = 0.0

    @classmethod
    def from_sam_config(cls, cfg: SamConfig | None = None, **overrides: object) -> DriverConfig:
        """Defaults from ``config/sam.yaml`` (node ids, bitrate, bus budget, winch limits)."""
        c = cfg if cfg is not None else load_config()
        # The target profile stays inside what the motor can do (90 % of its speed, 80 % of the
        # acceleration): the drive's demand then never runs away from the motor (0x8611).
        # load_config() gives the motor limits in SI (rad/s, rad/s^2): cable [m] per motor [rad].
        m_per_rad = c.winch.increments_per_turn / (2.0 * math.pi) / c.winch.increments_per_meter
        base = cls(node_ids=tuple(c.can.node_ids), bitrate=c.can.bitrate, max_bus_load=c.can.max_bus_load,
                   following_error_window=c.winch.following_error_window,
                   limit_sensor_margin=c.winch.limit_sensor_margin,
                   max_rate=min(c.cable.max_rate, 0.9 * c.winch.motor_max_speed * m_per_rad),
                   max_accel=0.8 * c.winch.motor_max_acceleration * m_per_rad)
        return replace(base, **overrides)  # type: ignore[arg-type]

    def validate(self) -> DriverConfig:
        ids = self.node_ids
        if len(ids) != 3 or len(set(ids)) != len(ids) or any(not 1 <= i <= 127 for i in ids):
            raise ConfigurationError('node_ids', list(ids), 'three distinct CANopen node ids in 1..127 (cables 1..3)')
        if len(self.names) != len(ids):
            raise ConfigurationError('names', list(self.names), f'one name per node id ({len(ids)})')
        if not 10_000 <= self.bitrate <= 1_000_000:
            raise ConfigurationError('bitrate', self.bitrate, 'CANopen bit rates 10000..1000000 bit/s')
        if not (math.isfinite(self.sync_period_s) and 1e-4 <= self.sync_period_s <= 0.255):
            raise ConfigurationError('sync_period_s', self.sync_period_s, '0.0001..0.255 s')
        try:
            obj.interpolation_period(self.sync_period_s)
        except ValueError as exc:
            raise ConfigurationError('sync_period_s', self.sync_period_s, str(exc)) from exc
        if not (math.isfinite(self.heartbeat_period_s) and 0.01 <= self.heartbeat_period_s <= 10.0):
            raise ConfigurationError('heartbeat_period_s', self.heartbeat_period_s, '0.01..10 s')
        if not (math.isfinite(self.heartbeat_timeout_s)
                and 2 * self.heartbeat_period_s <= self.heartbeat_timeout_s <= 60.0):
            raise ConfigurationError('heartbeat_timeout_s', self.heartbeat_timeout_s,
                                     f'{2 * self.heartbeat_period_s:g}..60 s (at least 2 heartbeat periods)')
        if not (math.isfinite(self.command_timeout_s) and self.sync_period_s <= self.command_timeout_s <= 10.0):
            raise ConfigurationError('command_timeout_s', self.command_timeout_s, f'{self.sync_period_s:g}..10 s')
        if not (0.0 < self.max_bus_load <= 1.0):
            raise ConfigurationError('max_bus_load', self.max_bus_load, '(0, 1]')
        if not 1 <= self.tpdo2_divider <= 240:
            raise ConfigurationError('tpdo2_divider', self.tpdo2_divider, '1..240 (synchronous TPDO types)')
        if not 1 <= self.master_node_id <= 127 or self.master_node_id in ids:
            raise ConfigurationError('master_node_id', self.master_node_id, '1..127 and not a drive id')
        if self.following_error_window <= 0:
            raise ConfigurationError('following_error_window', self.following_error_window, '> 0 inc')
        if not (math.isfinite(self.max_rate) and self.max_rate > 0):
            raise ConfigurationError('max_rate', self.max_rate, '> 0 m/s')
        if not (math.isfinite(self.max_accel) and self.max_accel > 0):
            raise ConfigurationError('max_accel', self.max_accel, '> 0 m/s^2')
        if not 0 <= self.realtime_priority <= 99:
            raise ConfigurationError('realtime_priority', self.realtime_priority, '0 (off) or 1..99 (SCHED_FIFO)')
        spin_max = MAX_SPIN_FRACTION * self.sync_period_s
        if not (math.isfinite(self.sync_spin_s) and 0.0 <= self.sync_spin_s <= spin_max):
            raise ConfigurationError('sync_spin_s', self.sync_spin_s,
                                     f'0 (sleep to the slot) .. {spin_max:g} s ({MAX_SPIN_FRACTION:g} of sync_period_s)')
        if self.eds_path and not Path(self.eds_path).is_file():
            raise ConfigurationError('eds_path', self.eds_path, 'an existing EDS file, or empty')
        return self


def freeze_gc() -> None:
    """Collect now and move every surviving object to the collector's permanent generation.

    For a process that hosts the driver (sam-winch-driver calls it). Start-up leaves tens of
    thousands of objects (object dictionaries, canopen, rclpy) that every full collection of the
    cyclic collector would traverse again while the SYNC thread waits for the interpreter lock
    (tens of milliseconds with rclpy imported); after the freeze a full collection sees only what
    was made since. Called before
    ``driver.start()`` (the node's own objects) and right after it (the driver's, while the
    drives are still disabled: that one collection is the only long pause).
    """
    gc.collect()
    gc.freeze()


def bus_load_of(config: DriverConfig) -> BusLoad:
    """Computed bus load of the cyclic traffic ``config`` produces (docs/design.md §9 frame bits)."""
    return cyclic_bus_load(bitrate=config.bitrate, n_drives=len(config.node_ids),
                           sync_period_s=config.sync_period_s, rpdo_bytes=pdo.rpdo1().n_bytes,
                           tpdo_bytes=(pdo.tpdo1().n_bytes, pdo.tpdo2(config.tpdo2_divider).n_bytes),
                           tpdo_dividers=(1, config.tpdo2_divider), heartbeat_period_s=config.heartbeat_period_s)


class Mode(Enum):
    """What the master asks of the drives."""

    OFF = 'off'  #: not started (or stopped)
    DISABLED = 'disabled'  #: power stages off (READY TO SWITCH ON), brakes on
    ENABLING = 'enabling'  #: stepping every drive to OPERATION ENABLED, targets = actual
    ENABLED = 'enabled'  #: following commands
    HALTED = 'halted'  #: quick stop on request (~/halt)
    FAULTED = 'faulted'  #: a drive faulted or was lost; the others quick-stopped (latched)
    RECOVERING = 'recovering'  #: fault reset + re-enable in progress


@dataclass
class Drive:
    """Master-side image of one drive; written by the receiving thread (TPDO, heartbeat, EMCY)."""

    node_id: int
    name: str
    node: canopen.RemoteNode
    heartbeat: HeartbeatMonitor
    statusword: int = 0
    state: DriveState = DriveState.UNKNOWN
    position: int = 0  #: 0x6064 [inc]
    current_raw: int = 0  #: 0x30D1:02 [mA]
    digital_inputs: int = 0  #: 0x60FD
    tpdo1_time: float = -math.inf  #: monotonic reception time of the last TPDO1 [s]
    tpdo1_count: int = 0
    tpdo2_count: int = 0
    target: int = 0  #: last target sent [inc]
    ramp_p: float = 0.0  #: target profile position [inc]
    ramp_v: float = 0.0  #: target profile velocity [inc/s]
    controlword: int = 0  #: last controlword sent
    fault: str = ''  #: latched reason this drive stopped the system, '' = none
    error_code: int = 0  #: last EMCY code (0 = none since the last recovery)
    emcy_log: list[Emergency] = field(default_factory=list)
    _reset_edge: int = 0  #: fault reset: cycles spent in the bit-7-low phase
    # Velocity estimate: positions sampled every cycle over a short window.
    _vel_pos: list[int] = field(default_factory=lambda: [0] * 16)
    _vel_t: list[float] = field(default_factory=lambda: [0.0] * 16)

    @property
    def limit_negative(self) -> bool:
        return bool(self.digital_inputs & obj.DI_NEGATIVE_LIMIT)

    @property
    def limit_positive(self) -> bool:
        return bool(self.digital_inputs & obj.DI_POSITIVE_LIMIT)


@dataclass(frozen=True)
class DriveStatus:
    """Snapshot of one drive (fields as ``sam_msgs/DriveStatus``)."""

    node_id: int
    name: str
    nmt_state: str
    state: DriveState
    statusword: int
    error_code: int
    error_name: str
    position_actual: int  #: [inc]
    position_target: int  #: [inc]
    current: float  #: motor current [A]
    limit_negative: bool
    limit_positive: bool
    heartbeat_age: float  #: [s], inf = never heard
    fault: str  #: why this drive stopped the system, '' = not at fault


@dataclass(frozen=True)
class DriverStatus:
    """Snapshot of the driver (fields as ``sam_msgs/WinchStatus`` plus joint states)."""

    mode: Mode
    drives: tuple[DriveStatus, ...]
    enabled: bool  #: every drive in OPERATION ENABLED and following commands
    holding: bool  #: holding position (command timeout, fault, halt, disabled)
    bus_load: float  #: computed bus load of the configuration [0..1]
    message: str  #: why not enabled / why holding; '' when all is well
    lengths: np.ndarray  #: (n,) measured cable lengths [m]
    rates: np.ndarray  #: (n,) cable rates [m/s]
    currents: np.ndarray  #: (n,) motor currents [A]
    command_clamped: np.ndarray  #: (n,) bool: the last command was clamped into range
    cycles: int  #: SYNC cycles sent
    late_cycles: int  #: cycles that started more than LATE_FRACTION of a period late


@dataclass(frozen=True)
class CommandResult:
    """Outcome of :meth:`WinchDriver.command`."""

    lengths: np.ndarray  #: (n,) lengths actually commanded (clamped) [m]
    clamped: np.ndarray  #: (n,) bool
    message: str  #: '' or what was clamped


@dataclass(frozen=True)
class _Command:
    increments: tuple[int, ...]
    inc_rates: tuple[float, ...]
    stamp: float  #: reception time on the driver's clock [s]; on simulated time the message's stamp


class SimClock:
    """A simulated clock (ROS time on ``/clock``) that the cycle waits on; thread-safe.

    The node sets it from every ``/clock`` message; the driver's cycle then runs one SYNC per
    ``sync_period_s`` of this clock instead of the wall clock, and every timeout of the driver
    (heartbeat, TPDO, command, enable) counts this time. :attr:`cv` is also notified when a TPDO1
    or a command arrives: the cycle waits on it for the inputs of its period.
    """

    def __init__(self, t: float = 0.0) -> None:
        self._t = float(t)
        self.cv = threading.Condition()

    def now(self) -> float:
        """The current simulated time [s]."""
        return self._t

    def set(self, t: float) -> None:
        """The clock reads ``t`` [s] from now on (a time behind the current one is ignored)."""
        with self.cv:
            if t > self._t:
                self._t = t
                self.cv.notify_all()


class FrameDispatch(can.Listener):
    """The driver's receive listener: cyclic TPDOs decoded straight from the frame, the rest to canopen.

    It takes the place of canopen's ``MessageListener`` in ``network.listeners``: the cycle thread
    feeds it between cycles, canopen's notifier thread before and after, and a lock-stepped
    caller that pumps those listeners feeds it too. A data frame whose standard COB-ID has a
    handler goes to that handler with its payload and nothing else runs: canopen's generic path
    for a TPDO (listener -> ``Network.notify`` -> ``PdoMap.on_message``: a condition variable,
    the map's own copy, period bookkeeping, then the callbacks) costs several times the decode
    itself at 1 kHz x 3 drives. Every other frame (SDO, heartbeat,
    EMCY, NMT, a remote or extended frame) goes to canopen unchanged.

    A handler that raises (e.g. a TPDO of the wrong length) is counted and logged, rate-limited,
    and the frame dropped: as with canopen, one bad frame never stops reception.
    """

    def __init__(self, network: canopen.Network) -> None:
        self.network = network
        self._canopen = canopen.network.MessageListener(network)
        self.handlers: dict[int, Callable[[bytearray], None]] = {}  #: COB-ID -> payload handler
        self.errors = 0  #: frames a handler rejected

    def on_message_received(self, msg: can.Message) -> None:
        handler = self.handlers.get(msg.arbitration_id)
        if handler is None or msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
            self._canopen.on_message_received(msg)
            return
        try:
            handler(msg.data)
        except Exception as exc:  # noqa: BLE001  # the receive thread must go on
            self.errors += 1
            if self.errors < 10 or self.errors % 1000 == 0:
                logger.error('frame 0x%03X rejected (%d so far): %s', msg.arbitration_id, self.errors, exc)

    # python-can's Notifier calls listener(msg): skip Listener.__call__'s extra frame
    __call__ = on_message_received

    def stop(self) -> None:
        """Nothing to release (Listener interface)."""


class CycleStats:
    """Timing of the cycle thread over the last ``size`` cycles (ring buffers).

    ``cpu`` is the thread's CPU time of one whole turn of its loop: the wait for the slot (the
    sleep's system call, any ``sync_spin_s`` spin), the reception before the cycle and the
    cycle itself, with one CPU-clock read per cycle (a system call, unlike the monotonic
    clock). ``busy`` is the wall time of ``cycle()`` alone (the monotonic clock).
    """

    def __init__(self, size: int = 1 << 16) -> None:
        self.size = size
        self.lateness = np.zeros(size)  #: [s] start of cycle minus its slot
        self.cpu = np.zeros(size)  #: [s] thread CPU of the loop turn that ended with this cycle
        self.busy = np.zeros(size)  #: [s] wall time of cycle()
        self.count = 0
        self.late = 0
        self.skipped = 0  #: slots dropped after falling more than a period behind

    def samples(self) -> tuple[np.ndarray, np.ndarray]:
        """(lateness, cpu) of the recorded cycles, oldest first while the ring has not wrapped."""
        n = min(self.count, self.size)
        return self.lateness[:n].copy(), self.cpu[:n].copy()


def _reduce_timer_slack() -> None:
    # Linux rounds sleeps up by the thread's timer slack (50 us by default); 1 us keeps the SYNC
    # schedule tight. Best effort: not available outside Linux.
    try:
        libc = ctypes.CDLL(None)
        libc.prctl(29, 1000, 0, 0, 0)  # PR_SET_TIMERSLACK, ns
    except (OSError, AttributeError):
        pass


class WinchDriver:
    """CANopen master of the winch drives on ``bus`` (python-can, already open).

    Args:
        config: master settings (validated here).
        bus: an open python-can bus (SocketCAN, virtual, remote); not shut down by ``stop()``
            unless ``own_bus``.
        rigging: cable length <-> increments conversion (default: from sam.yaml).
        clock: monotonic clock [s] (injectable for tests).
        sim_clock: run on simulated time (see :class:`SimClock` and :meth:`_loop_sim`); ``clock``
            is then ignored.
    """

    BOOT_TIMEOUT: float = 2.0  #: wait for boot-up after NMT reset communication [s]
    NMT_START_TIMEOUT: float = 1.0  #: wait for an OPERATIONAL heartbeat after NMT start [s]
    ENABLE_TIMEOUT: float = 2.0  #: CiA 402 enable sequence of all drives [s]
    FAULT_RESET_CYCLES: int = 3  #: cycles with controlword bit 7 low before the rising edge
    LATE_FRACTION: float = 0.5  #: a cycle starting later than this fraction of a period is late
    NOTIFIER_CYCLE: float = 0.05  #: receive timeout of canopen's notifier thread (bounds its hand-over) [s]
    RECEIVE_POLL_S: float = 0.002  #: longest wait for a received frame while the cycle thread receives [s]
    DRAIN_MAX: int = 256  #: frames taken in per drain at most (a flood cannot hold up the SYNC)
    VELOCITY_WINDOW: int = 16  #: cycles over which the cable rate is differenced
    LIMIT_PLAUSIBILITY: float = 0.02  #: a limit sensor active farther than this inside its trip point is stuck [m]
    #: simulated time: longest wall-time wait of a cycle for the previous SYNC's TPDO1s, and for the
    #: command that answers the previous period [s]; past it the cycle runs without (counted)
    SIM_INPUT_TIMEOUT_S: float = 2.0

    def __init__(self, config: DriverConfig, bus: can.BusABC, *, rigging: Rigging | None = None,
                 clock: Callable[[], float] = time.monotonic, own_bus: bool = False,
                 sim_clock: SimClock | None = None) -> None:
        self.config = config.validate()
        self._sim_clock = sim_clock
        if sim_clock is not None:
            clock = sim_clock.now
        self.bus = bus
        self._own_bus = own_bus
        self.rigging = rigging if rigging is not None else Rigging.from_config()
        self._clock = clock
        self.bus_load = bus_load_of(self.config)
        n = len(self.config.node_ids)
        self._n = n
        ipm = self.rigging.increments_per_meter
        self._v_max = self.config.max_rate * ipm  # [inc/s]
        self._a_max = self.config.max_accel * ipm  # [inc/s^2]
        self._limit_windows = self._plausible_limit_windows()
        self.network: canopen.Network | None = None
        self.drives: list[Drive] = []
        self._lock = threading.RLock()
        self._mode = Mode.OFF
        self._mode_changed = threading.Condition(self._lock)
        self._command: _Command | None = None
        self._clamped = np.zeros(n, dtype=bool)
        self._command_note = ''
        self._enabled_at = -math.inf
        self._fault_message = ''
        self._mode_deadline = math.inf
        self._transition_error: WinchError | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.stats = CycleStats()
        self._cycle_count = 0
        self._hb_every = max(1, round(self.config.heartbeat_period_s / self.config.sync_period_s))
        self._rpdo_struct = None
        self._tpdo1_struct = None
        self._tpdo2_struct = None
        self._rpdo_maps: list = []
        # Cyclic frames built once: the COB-IDs come from canopen's maps (RPDO) and services
        # (SYNC, heartbeat); only the payload changes per cycle. Every python-can backend
        # copies or serialises a message in send(), so reusing the object is safe. The payloads
        # are immutable ``bytes`` (a fresh one per cycle from struct.pack) rather than the
        # bytearray Message makes: a backend's copy of bytes is free (the virtual backend's
        # deepcopy of a bytearray payload is a large share of its send; SocketCAN's bytes(data) and
        # python-can-remote's list(data) read either alike). They are CyclicFrame, whose copy in
        # the virtual backend is a slot copy instead of Message.__init__.
        self._rpdo_msgs: list[CyclicFrame] = []
        self._sync_msg = CyclicFrame(arbitration_id=0x80, is_extended_id=False)
        self._sync_msg.data = b''
        self._hb_msg = CyclicFrame(arbitration_id=0x700 + self.config.master_node_id, dlc=1, is_extended_id=False)
        self._hb_msg.data = b'\x05'  # NMT state OPERATIONAL
        self.dispatch: FrameDispatch | None = None  #: the receive listener (set by start())
        self._supervising = False  # off until every drive is OPERATIONAL (start-up is not a fault)
        self._power_off = False  # disable() while FAULTED
        self._closing = False  # _teardown(): the cycle thread does not hand reception back
        self.cycle_errors = 0
        self.receive_errors = 0  #: bus.recv failures in the cycle thread
        self._cmd_stream = False  #: simulated time: commands arrive one per period (the cycle waits for each)
        #: simulated time: the latest commands in arrival (= stamp) order; a cycle takes the newest
        #: stamped at or before the last period, whichever have arrived by then
        self._sim_cmds: collections.deque[_Command] = collections.deque(maxlen=16)
        self.sim_tpdo_timeouts = 0  #: simulated time: cycles run without a TPDO1 answer to the last SYNC
        self.sim_command_timeouts = 0  #: simulated time: cycles run without the command of the last period
        #: simulated time: called (no arguments) before the first cycle; it may wait, e.g. until the
        #: node's consumers are connected, so that the first cycle's status reaches them
        self.sim_start_hook: Callable[[], None] | None = None
        #: simulated time: ``(every, hook)``: ``hook(slot_time)`` is called every ``every``-th cycle, after
        #: the inputs of the cycle are in and before its SYNC (the node publishes its status there: a
        #: snapshot at a fixed point of the cycle, stamped with its slot, out before the SYNC lets the
        #: simulation step on)
        self.sim_cycle_hook: tuple[int, Callable[[float], None]] | None = None

    def _plausible_limit_windows(self) -> list[tuple[int, int]]:
        """Per drive, (highest position where the negative sensor may be active, lowest for the positive) [inc].

        The optical sensors trip ``limit_sensor_margin`` inside the cable range; one that reports
        active well away from its end of the range is stuck (a real failure: the drive would
        refuse to move that way).
        """
        rig = self.rigging
        margin = abs(self.config.limit_sensor_margin) + self.LIMIT_PLAUSIBILITY
        lo = rig.lengths_to_increments(np.full(3, rig.length_min + margin))
        hi = rig.lengths_to_increments(np.full(3, rig.length_max - margin))
        # drive coordinates: 'negative' is the low-increment end whatever the cable direction
        return [(int(min(a, b)), int(max(a, b))) for a, b in zip(lo, hi, strict=True)]

    # ------------------------------------------------------------------ lifecycle
    def start(self, *, thread: bool = True, enable: bool = False) -> None:
        """Boot and configure every drive, then run the cycle (in a thread unless ``thread=False``).

        Raises:
            BusLoadError: the configured traffic exceeds ``max_bus_load``.
            DriveNotRespondingError, SdoConfigError: a drive is silent or refused a setting.
        """
        if self._mode is not Mode.OFF:
            raise DriverStateError('the driver is already started')
        load = self.bus_load
        if load.load > self.config.max_bus_load:
            if self._own_bus:
                self.bus.shutdown()
            raise BusLoadError(load.load, self.config.max_bus_load, load.describe())
        od_for = self._object_dictionary
        self._rpdo_maps, self._rpdo_msgs = [], []
        self._cycle_count = 0
        net = canopen.Network(self.bus)
        net.NOTIFIER_CYCLE = self.NOTIFIER_CYCLE
        self.dispatch = FrameDispatch(net)
        net.listeners = [self.dispatch]  # instead of canopen's MessageListener, which it wraps
        net.connect()  # canopen's notifier thread receives until the cycle thread takes over
        self.network = net
        try:
            self.drives = []
            for node_id, name in zip(self.config.node_ids, self.config.names, strict=True):
                node = canopen.RemoteNode(node_id, od_for(node_id))
                net.add_node(node)
                d = Drive(node_id, name, node, HeartbeatMonitor(node, self._clock))
                node.emcy.add_callback(self._emcy_callback(d))
                self.drives.append(d)
            reset_and_wait_bootup([(d.node, d.heartbeat) for d in self.drives], self.BOOT_TIMEOUT)
            for d in self.drives:
                self._configure(d)
            for d in self.drives:
                self._install_pdos(d)
            with self._lock:
                self._set_mode(Mode.DISABLED)
            # The master's heartbeat must run before the drives' consumers (0x1016) start
            # counting in OPERATIONAL; it is sent from the cycle, so start the cycle first. On
            # simulated time the consumers count the same clock, which stands still until this
            # master's first SYNC (a simulator in lockstep waits for it): the drives go
            # OPERATIONAL first, so that the cycle's first SYNC is one they take, and with
            # ``enable`` the enable sequence is set before it (the same cycles in every run).
            if thread and self._sim_clock is None:
                self._start_thread()
            for d in self.drives:
                start_and_wait_operational(d.node, d.heartbeat, self.NMT_START_TIMEOUT)
            now = self._clock()
            for d in self.drives:
                d.tpdo1_time = max(d.tpdo1_time, now)  # the PDO watchdog starts now
            self._supervising = True
            if self._sim_clock is not None:
                if enable:
                    with self._lock:
                        self._set_mode(Mode.ENABLING, self.ENABLE_TIMEOUT)
                if thread:
                    self._start_thread()
        except BaseException:
            self._teardown()
            raise
        logger.info('winch driver started: %d drives, SYNC %.3g ms%s, computed bus load %.1f %%',
                    self._n, 1e3 * self.config.sync_period_s,
                    ' of simulated time' if self._sim_clock is not None else '', 100 * load.load)
        if enable and self._sim_clock is None:
            self.enable()

    def stop(self) -> None:
        """Disable the drives, switch their heartbeat consumer off, stop the cycle, leave the bus."""
        if self._mode is Mode.OFF and self.network is None:
            return
        if self._thread is not None and self._thread.is_alive():
            with self._lock:
                self._set_mode(Mode.DISABLED)
            deadline = time.monotonic() + 0.5
            while time.monotonic() < deadline and any(
                    d.state in (DriveState.OPERATION_ENABLED, DriveState.QUICK_STOP_ACTIVE)
                    for d in self.drives if not d.fault):
                time.sleep(0.01)
        self._supervising = False
        for d in self.drives:
            if d.heartbeat.age(self._clock()) > self.config.heartbeat_timeout_s:
                continue  # lost: nothing to release
            # Without this a drive would fault on a lost master heartbeat once we are gone.
            try:
                SdoConfigurator(d.node).write(obj.CONSUMER_HEARTBEAT, 1, 0)
                d.node.nmt.send_command(0x80)  # PRE-OPERATIONAL: no PDOs any more
            except (WinchError, can.CanError) as exc:
                logger.warning('node %d: could not release the drive cleanly: %s', d.node_id, exc)
        self._teardown()

    def _teardown(self) -> None:
        self._supervising = False
        self._closing = True
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
            self._thread = None
        self._closing = False
        if self.network is not None:
            net, self.network = self.network, None
            if net.notifier is not None:
                net.notifier.stop(1.0)
            for node_id in list(net.nodes):
                del net[node_id]  # unsubscribes SDO, heartbeat and EMCY callbacks
            if self._own_bus:
                self.bus.shutdown()
        with self._lock:
            self._set_mode(Mode.OFF)

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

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
        sdo.write(obj.COB_ID_SYNC, 0, 0x80)  # consumer of the standard SYNC id; the master produces it
        sdo.write(obj.PRODUCER_HEARTBEAT, 0, round(1e3 * c.heartbeat_period_s))
        sdo.write(obj.CONSUMER_HEARTBEAT, 1, c.master_node_id << 16 | round(1e3 * c.heartbeat_timeout_s))
        # canopen's op_mode setter only warns on failure: write 0x6060 and read back 0x6061.
        sdo.write_verified(obj.MODES_OF_OPERATION, 0, obj.MODE_CSP, read_index=obj.MODES_OF_OPERATION_DISPLAY)
        value, index = obj.interpolation_period(c.sync_period_s)
        sdo.write(obj.INTERPOLATION_PERIOD, 1, value)
        sdo.write(obj.INTERPOLATION_PERIOD, 2, index)
        sdo.write(obj.QUICK_STOP_OPTION, 0, obj.QUICK_STOP_STAY)
        sdo.write(obj.FOLLOWING_ERROR_WINDOW, 0, c.following_error_window)
        pdo.write_mapping(sdo, d.node_id, [pdo.rpdo1()], [pdo.tpdo1(), pdo.tpdo2(c.tpdo2_divider)])
        d.position = sdo.read(obj.POSITION_ACTUAL)
        d.target = d.position
        d.statusword = sdo.read(obj.STATUSWORD)
        d.state = decode_state(d.statusword)
        if is_faulted(d.state):
            # A fault from before this master (e.g. the last one died: 0x8130): name it now;
            # the supervision latches it and recover() resets it.
            d.error_code = sdo.read(obj.ERROR_CODE)
            logger.error('node %d (%s) is in %s: %s (0x603F = 0x%04X); call recover', d.node_id, d.name,
                         d.state.label, error_name(d.error_code), d.error_code)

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

    # ------------------------------------------------------------------ receive (notifier thread)
    def _tpdo1_handler(self, d: Drive) -> Callable[[bytearray], None]:
        """TPDO1 payload -> statusword, state, position, reception time (FrameDispatch handler)."""
        unpack = self._tpdo1_struct.unpack_from  # type: ignore[union-attr]
        clock, states = self._clock, _STATE_OF_STATUSWORD

        def on_tpdo1(data: bytearray) -> None:
            sw, pos = unpack(data)
            d.statusword, d.position = sw, pos
            d.state = states[sw & 0x7F]
            d.tpdo1_time = clock()
            d.tpdo1_count += 1

        return self._notifying(on_tpdo1)

    def _notifying(self, handler: Callable[[bytearray], None]) -> Callable[[bytearray], None]:
        """On simulated time, ``handler`` notifying the cycle, which waits for the drives' answers to
        its last SYNC; else ``handler`` itself."""
        sc = self._sim_clock
        if sc is None:
            return handler

        def notifying(data: bytearray) -> None:
            with sc.cv:
                handler(data)
                sc.cv.notify_all()

        return notifying

    def _tpdo2_handler(self, d: Drive) -> Callable[[bytearray], None]:
        """TPDO2 payload -> motor current, digital inputs (FrameDispatch handler)."""
        unpack = self._tpdo2_struct.unpack_from  # type: ignore[union-attr]

        def on_tpdo2(data: bytearray) -> None:
            d.current_raw, d.digital_inputs = unpack(data)
            d.tpdo2_count += 1

        return self._notifying(on_tpdo2)

    def _emcy_callback(self, d: Drive) -> Callable[[EmcyError], None]:
        def on_emcy(err: EmcyError) -> None:
            e = Emergency(d.node_id, err.code, err.register, bytes(err.data), error_name(err.code), self._clock())
            d.emcy_log.append(e)
            del d.emcy_log[:-32]
            if not e.is_reset:
                d.error_code = err.code
                logger.error('node %d (%s) EMCY 0x%04X: %s', d.node_id, d.name, err.code, e.name)

        return on_emcy

    # ------------------------------------------------------------------ commands (any thread)
    def command(self, lengths: Sequence[float] | np.ndarray, velocity: Sequence[float] | np.ndarray | None = None,
                stamp: float | None = None) -> CommandResult:
        """Set the desired cable lengths [m] (+ optional feed-forward rates [m/s]).

        ``stamp`` [s]: the time the command is for, on the driver's clock (None = now). On
        simulated time the node passes the message's stamp (the step whose force produced it),
        so that the cycle uses the same command at the same period in every run.

        Out-of-range lengths are clamped into the cable range and reported; NaN/Inf or a wrong
        count raise :class:`CommandError` and the previous command stays in force.
        """
        n = self._n
        l = np.asarray(lengths, dtype=float).reshape(-1)
        if l.shape != (n,):
            raise CommandError(f'expected {n} cable lengths, got {l.shape[0]}')
        if not np.isfinite(l).all():
            raise CommandError(f'non-finite cable lengths {l.tolist()} rejected; holding the last good command')
        v = np.zeros(n) if velocity is None or len(velocity) == 0 else np.asarray(velocity, dtype=float).reshape(-1)
        if v.shape != (n,):
            raise CommandError(f'expected {n} cable rates (or none), got {v.shape[0]}')
        if not np.isfinite(v).all():
            raise CommandError(f'non-finite cable rates {v.tolist()} rejected; holding the last good command')
        clamped, was = self.rigging.clamp(l)
        message = ''
        if was.any():
            parts = [f'{self.config.names[i]}: {l[i]:.4f} m -> {clamped[i]:.4f} m'
                     for i in np.flatnonzero(was)]
            message = (f'command outside the cable range [{self.rigging.length_min}, {self.rigging.length_max}] m '
                       f'clamped ({"; ".join(parts)})')
            v = np.where(was, 0.0, v)  # no feed-forward beyond the range
        inc = self.rigging.lengths_to_increments(clamped)
        rates = self.rigging.rates_to_increments(v)
        cmd = _Command(tuple(int(x) for x in inc), tuple(float(x) for x in rates),
                       self._clock() if stamp is None else float(stamp))
        sc = self._sim_clock
        with self._lock:
            if sc is None:  # on simulated time the cycle picks the command of its period
                self._command = cmd
            self._clamped = was
            self._command_note = message
        if sc is not None:
            with sc.cv:
                self._sim_cmds.append(cmd)
                self._cmd_stream = True
                sc.cv.notify_all()
        return CommandResult(clamped, was, message)

    def enable(self, *, wait: bool = True, timeout: float | None = None) -> None:
        """Bring every drive to OPERATION ENABLED (targets = actual positions: no jump).

        Raises:
            DriverStateError: a fault is latched (call :meth:`recover`).
            StateTransitionError: a drive did not reach OPERATION ENABLED in ``ENABLE_TIMEOUT``.
        """
        with self._lock:
            if self._mode is Mode.OFF:
                raise DriverStateError('the driver is not started')
            if self._mode in (Mode.FAULTED, Mode.RECOVERING):
                raise DriverStateError(f'cannot enable: {self._fault_message or "recovery in progress"}; '
                                       'call recover()')
            if self._mode is not Mode.ENABLED:
                self._set_mode(Mode.ENABLING, timeout or self.ENABLE_TIMEOUT)
        if wait:
            self._wait_mode(Mode.ENABLED, 'OPERATION ENABLED', (timeout or self.ENABLE_TIMEOUT) + 1.0)

    def disable(self) -> None:
        """Power stages off (READY TO SWITCH ON, brakes on); a latched fault stays latched."""
        with self._lock:
            if self._mode is Mode.OFF:
                raise DriverStateError('the driver is not started')
            if self._mode is Mode.FAULTED:
                self._power_off = True  # from quick stop to brakes on, the fault stays reported
            else:
                self._set_mode(Mode.DISABLED)

    def halt(self) -> None:
        """Quick stop every drive now; ``enable()`` or ``recover()`` resumes."""
        with self._lock:
            if self._mode is Mode.OFF:
                raise DriverStateError('the driver is not started')
            if self._mode is not Mode.FAULTED:
                self._set_mode(Mode.HALTED)

    def recover(self, *, timeout: float | None = None) -> None:
        """Fault reset + reboot of lost drives + re-enable of every drive.

        Lost or rebooted drives get NMT reset communication and the full SDO configuration
        again (in the caller's thread; the cycle keeps the others quick-stopped meanwhile).

        Raises:
            DriveNotRespondingError, SdoConfigError: a lost drive did not come back.
            StateTransitionError: a drive did not reach OPERATION ENABLED.
        """
        if self._mode is Mode.OFF:
            raise DriverStateError('the driver is not started')
        now = self._clock()
        lost = [d for d in self.drives
                if d.heartbeat.age(now) > self.config.heartbeat_timeout_s or d.heartbeat.state != STATE_OPERATIONAL]
        if lost:
            reset_and_wait_bootup([(d.node, d.heartbeat) for d in lost], self.BOOT_TIMEOUT)
            for d in lost:
                self._configure(d)
            for d in lost:
                start_and_wait_operational(d.node, d.heartbeat, self.NMT_START_TIMEOUT)
                d.tpdo1_time = max(d.tpdo1_time, self._clock())
        # Judge the drives on fresh inputs only: a limit sensor or state sampled before the
        # cause was removed would latch the same fault again at once.
        counts = [d.tpdo2_count for d in self.drives]
        fresh_timeout = 3 * self.config.tpdo2_divider * self.config.sync_period_s + 0.2
        deadline = time.monotonic() + fresh_timeout
        while any(d.tpdo2_count < n + 2 for d, n in zip(self.drives, counts, strict=True)):
            if time.monotonic() > deadline:
                silent = [d.node_id for d, n in zip(self.drives, counts, strict=True) if d.tpdo2_count < n + 2]
                what = f'no TPDO2 within {fresh_timeout:.2f} s during recovery (nodes {silent})'
                raise DriveNotRespondingError(silent[0], what)
            time.sleep(0.005)
        with self._lock:
            for d in self.drives:
                d.fault = ''
                d.error_code = 0
                d._reset_edge = 0
            self._fault_message = ''
            self._set_mode(Mode.RECOVERING, timeout or self.ENABLE_TIMEOUT)
        self._wait_mode(Mode.ENABLED, 'OPERATION ENABLED after recovery', (timeout or self.ENABLE_TIMEOUT) + 1.0)

    def _set_mode(self, mode: Mode, timeout: float = math.inf) -> None:
        # Caller holds self._lock.
        self._power_off = False
        if mode is not self._mode:
            logger.info('driver mode %s -> %s', self._mode.value, mode.value)
        self._mode = mode
        self._mode_deadline = self._clock() + timeout
        self._transition_error = None
        self._mode_changed.notify_all()

    def _wait_mode(self, mode: Mode, goal: str, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        with self._lock:
            while self._mode is not mode:
                if self._transition_error is not None:
                    raise self._transition_error
                if self._mode is Mode.FAULTED:
                    raise DriverStateError(f'{goal} not reached: {self._fault_message}')
                left = deadline - time.monotonic()
                if left <= 0:
                    stuck = {d.node_id: d.state.label for d in self.drives if d.state is not DriveState.OPERATION_ENABLED}
                    raise StateTransitionError(goal, stuck, timeout)
                self._mode_changed.wait(min(left, 0.05))

    @property
    def mode(self) -> Mode:
        return self._mode

    # ------------------------------------------------------------------ the cycle
    def _start_thread(self) -> None:
        self._stop.clear()
        if self._sim_clock is None:
            self._stop_notifier()  # the cycle thread receives from now on: one reader of the bus at a time
        self._thread = threading.Thread(target=self._run, name='winch-sync', daemon=True)
        self._thread.start()

    def _drain(self, recv: Callable[[float], can.Message | None], dispatch: Callable[[can.Message], None]) -> None:
        """Hand every frame waiting on the bus to the dispatch (never blocks; at most DRAIN_MAX)."""
        try:
            for _ in range(self.DRAIN_MAX):
                msg = recv(0.0)
                if msg is None:
                    return
                dispatch(msg)
        except Exception as exc:  # noqa: BLE001  # a broken bus: keep the SYNC schedule, say so (rate-limited)
            self.receive_errors += 1
            if self.receive_errors < 10 or self.receive_errors % 1000 == 0:
                logger.error('receive failed (%d so far): %s', self.receive_errors, exc)

    def _stop_notifier(self) -> None:
        net = self.network
        if net is not None and net.notifier is not None:
            net.notifier.stop(self.NOTIFIER_CYCLE + 1.0)  # its reader returns within one receive timeout
            net.notifier = None

    def _start_notifier(self) -> None:
        """canopen's notifier thread receives again (the cycle thread stopped, the bus is still in use)."""
        net = self.network
        if net is not None and net.notifier is None:
            net.notifier = can.Notifier(net.bus, net.listeners, self.NOTIFIER_CYCLE)

    def _run(self) -> None:
        try:
            if self._sim_clock is not None:
                self._loop_sim(self._sim_clock)
            else:
                self._loop()
        finally:
            if not self._closing:
                self._start_notifier()  # e.g. a lock-stepped caller from here on: SDO etc. still answered

    def _loop(self) -> None:
        _reduce_timer_slack()
        prio = self.config.realtime_priority
        if prio:
            # On the robot: let the SYNC thread preempt everything else on its core (needs
            # CAP_SYS_NICE / rtprio in limits.conf); the thread sleeps between cycles.
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
            except (OSError, AttributeError) as exc:
                logger.warning('SYNC thread: SCHED_FIFO priority %d refused (%s); running unprivileged', prio, exc)
        period = self.config.sync_period_s
        spin = self.config.sync_spin_s
        late_after = self.LATE_FRACTION * period
        clock, sleep, cpu = self._clock, time.sleep, time.thread_time_ns
        st = self.stats
        net = self.network
        assert net is not None and self.dispatch is not None
        recv, dispatch = net.bus.recv, self.dispatch.on_message_received
        poll, drain = self.RECEIVE_POLL_S, self._drain
        slot = clock() + period
        cpu_mark = cpu()
        while not self._stop.is_set():
            # Sleep to the slot (to sync_spin_s before it; in steps of at most RECEIVE_POLL_S, each
            # followed by a drain, so that SDO answers etc. wait no longer than that at slow SYNC
            # rates), then take in everything that came since the last cycle: the TPDOs of the
            # last SYNC first; with a spin, busy-wait the rest of the way.
            wake = slot - spin
            while (delay := wake - clock()) > 0:
                sleep(min(delay, poll))
                if delay > poll:
                    drain(recv, dispatch)
            drain(recv, dispatch)
            if spin:
                while clock() < slot:
                    pass
            now = clock()
            lateness = now - slot
            self._guarded_cycle(now)
            done = clock()
            mark = cpu()
            k = st.count % st.size
            st.lateness[k] = lateness
            st.cpu[k] = (mark - cpu_mark) * 1e-9
            st.busy[k] = done - now
            cpu_mark = mark
            st.count += 1
            if lateness > late_after:
                st.late += 1
            slot += period
            behind = done - slot
            if behind > period:  # fell behind by whole slots: drop them instead of bursting SYNCs
                missed = int(behind / period)
                slot += missed * period
                st.skipped += missed

    def _loop_sim(self, sc: SimClock) -> None:
        """The cycle on simulated time: one SYNC per ``sync_period_s`` of ``sc``, at its exact slot times.

        Slots are the whole multiples of the period (a simulator in lockstep counts on it). Before
        the cycle of slot k·T it waits (up to ``SIM_INPUT_TIMEOUT_S`` of wall time each) for:
        the clock to reach the slot; a TPDO1 from every drive that took the SYNC of slot (k−1)·T
        (the state this cycle acts on, whatever the scheduling of the processes); while the drives
        follow commands, the command stamped (k−1)·T or later (the answer to that period's
        force). canopen's notifier thread receives meanwhile. Nothing here is late: the lateness
        statistics stay 0, ``stats.busy`` holds the cycle's duration.
        """
        _reduce_timer_slack()
        if self.sim_start_hook is not None:
            self.sim_start_hook()
        period = self.config.sync_period_s
        cv, stop = sc.cv, self._stop.is_set
        st, cpu = self.stats, time.thread_time_ns
        k = max(0, math.ceil(sc.now() / period - 1e-9))
        expect: list[tuple[Drive, int, int]] = []  # (drive, TPDO1 count, TPDO2 count) to reach
        timeout = self.SIM_INPUT_TIMEOUT_S
        divider = self.config.tpdo2_divider
        syncs = 0  # SYNCs sent since the drives went OPERATIONAL (their TPDO2 comes every divider-th)
        while not stop():
            slot = k * period
            with cv:
                while sc.now() < slot - 1e-9 * period and not stop():
                    cv.wait(0.1)
                if stop():
                    return
                deadline = time.monotonic() + timeout
                while not all(d.tpdo1_count >= n1 and d.tpdo2_count >= n2 for d, n1, n2 in expect):
                    left = deadline - time.monotonic()
                    if left <= 0.0 or stop():
                        self.sim_tpdo_timeouts += 1
                        silent = [d.node_id for d, n1, n2 in expect if d.tpdo1_count < n1 or d.tpdo2_count < n2]
                        logger.warning('simulated time %.3f s: no TPDO1 of nodes %s after the last SYNC within '
                                       '%g s; cycling on (the supervision judges them)', slot, silent, timeout)
                        break
                    cv.wait(left)
                want = slot - period * (1.0 - 1e-9)  # the command of the last period
                if self._cmd_stream and self._mode is Mode.ENABLED:
                    deadline = time.monotonic() + timeout
                    while not self._sim_cmds or self._sim_cmds[-1].stamp < want - 2e-9 * period:
                        left = deadline - time.monotonic()
                        if left <= 0.0 or stop():
                            self._cmd_stream = False  # until the next command: no wait per cycle
                            self.sim_command_timeouts += 1
                            logger.warning('simulated time %.3f s: no winch command for %.3f s within %g s; '
                                           'holding (command_timeout_s) until commands come again',
                                           slot, slot - period, timeout)
                            break
                        cv.wait(left)
                # the newest command of the last period or before: one that answers this period's
                # force may already be in, and must wait for the next cycle in every run
                chosen = None
                for c in reversed(self._sim_cmds):
                    if c.stamp <= want:
                        chosen = c
                        break
                if chosen is not None:
                    with self._lock:
                        self._command = chosen
            hook = self.sim_cycle_hook
            if hook is not None and k % hook[0] == 0:
                try:
                    hook[1](slot)
                except Exception:
                    logger.exception('cycle hook failed at simulated time %.3f s', slot)
            # the drives that will answer this SYNC (operational, counted before it is sent)
            syncs += 1
            due2 = syncs % divider == 0
            before = [(d, d.tpdo1_count, d.tpdo2_count) for d in self.drives
                      if d.heartbeat.state == STATE_OPERATIONAL and not d.fault]
            c0, w0 = cpu(), time.monotonic()
            self._guarded_cycle(slot)
            expect = [(d, n1 + 1, n2 + due2) for d, n1, n2 in before]
            i = st.count % st.size
            st.lateness[i] = 0.0
            st.cpu[i] = (cpu() - c0) * 1e-9
            st.busy[i] = time.monotonic() - w0
            st.count += 1
            k += 1

    def _guarded_cycle(self, now: float) -> None:
        """:meth:`cycle`, never letting one bad cycle kill the SYNC (the drives, or a simulator in
        lockstep, would wait on it): the failure is counted and logged, rate-limited."""
        try:
            self.cycle(now)
        except Exception:
            self.cycle_errors += 1
            if self.cycle_errors < 10 or self.cycle_errors % 1000 == 0:
                logger.exception('winch cycle failed (%d so far)', self.cycle_errors)

    def cycle(self, now: float | None = None) -> None:
        """One SYNC cycle: supervise, one RPDO per drive, SYNC, master heartbeat when due."""
        net = self.network
        if net is None:
            return
        t = self._clock() if now is None else now
        with self._lock:
            mode = self._mode
            if self._supervising:
                mode = self._supervise(t, mode)
            cmd = self._command
            pack = self._rpdo_struct.pack  # type: ignore[union-attr]
            msgs = self._rpdo_msgs
            bus, lock = net.bus, net.send_lock
            k = self._cycle_count % self.VELOCITY_WINDOW
            all_enabled = True
            for i, d in enumerate(self.drives):
                st = d.state
                actual = d.position
                d._vel_pos[k] = actual
                d._vel_t[k] = t
                if mode is Mode.ENABLED:
                    cw = CW_ENABLE_OPERATION
                    target = self._follow(i, d, cmd, t)
                elif mode is Mode.ENABLING or mode is Mode.RECOVERING:
                    if is_faulted(st) and mode is Mode.RECOVERING:
                        # Fault reset acts on the 0 -> 1 edge of bit 7: a few cycles low, then high.
                        d._reset_edge += 1
                        cw = CW_FAULT_RESET if d._reset_edge > self.FAULT_RESET_CYCLES else 0
                    else:
                        cw = controlword_towards_enabled(st)
                    target = actual
                    all_enabled = all_enabled and st is DriveState.OPERATION_ENABLED
                elif mode is Mode.DISABLED:
                    cw = controlword_towards_disabled(st)
                    target = actual
                elif self._power_off:  # FAULTED, then disable(): brakes on for all that obey
                    cw = 0 if is_faulted(st) else controlword_towards_disabled(st)
                    target = actual
                else:  # HALTED, FAULTED: quick-stop every drive that can still obey
                    cw = 0 if is_faulted(st) else controlword_quick_stop(st)
                    target = actual if st is not DriveState.OPERATION_ENABLED else d.target
                d.controlword = cw
                d.target = target
                msgs[i].data = pack(cw, target)
            if (mode is Mode.ENABLING or mode is Mode.RECOVERING) and self.drives:
                if all_enabled:
                    self._enabled_at = t
                    for d in self.drives:
                        d.target = d.position
                        d.ramp_p, d.ramp_v = float(d.position), 0.0
                    self._set_mode(Mode.ENABLED)
                elif t > self._mode_deadline:
                    # Give up: quick-stop everything and tell the waiting enable()/recover() why.
                    stuck = {d.node_id: d.state.label for d in self.drives
                             if d.state is not DriveState.OPERATION_ENABLED}
                    self._set_mode(Mode.HALTED)
                    self._transition_error = StateTransitionError('OPERATION ENABLED', stuck, self.ENABLE_TIMEOUT)
                    self._fault_message = str(self._transition_error)
        with lock:  # one acquisition for the cycle's frames, back to back on the bus
            for msg in msgs:
                bus.send(msg)
            bus.send(self._sync_msg)  # after the RPDOs: the drives apply this cycle's targets at it
            # From the very first cycle: a drive's consumer (0x1016) only starts at the first heartbeat.
            if self._cycle_count % self._hb_every == 0:
                bus.send(self._hb_msg)
        self._cycle_count += 1
        net.check()  # lock-stepped (canopen's notifier receives): re-raise its failure rather than run blind

    def _follow(self, i: int, d: Drive, cmd: _Command | None, t: float) -> int:
        """Next target [inc] of drive i: the command (+ feed-forward) through the v/a-limited profile.

        No fresh command (none since enabling, or older than command_timeout_s): brake the
        profile to a stop and hold there.
        """
        dt = self.config.sync_period_s
        if cmd is None or cmd.stamp < self._enabled_at or t - cmd.stamp > self.config.command_timeout_s:
            p, v = ramp.brake(d.ramp_p, d.ramp_v, self._a_max, dt)
        else:
            v_goal = cmd.inc_rates[i]
            p, v = ramp.track(d.ramp_p, d.ramp_v, cmd.increments[i] + v_goal * (t - cmd.stamp), v_goal,
                              self._v_max, self._a_max, dt)
        # While an optical limit sensor is active never command further into it (drive
        # coordinates: negative = decreasing increments); moving out of it is allowed.
        di = d.digital_inputs
        if di & obj.DI_NEGATIVE_LIMIT and p < d.position or di & obj.DI_POSITIVE_LIMIT and p > d.position:
            p, v = float(d.position), 0.0
        d.ramp_p, d.ramp_v = p, v
        return round(p)

    def _supervise(self, t: float, mode: Mode) -> Mode:
        """Latch a fault if a drive is lost, not OPERATIONAL, or in FAULT (caller holds the lock)."""
        timeout = self.config.heartbeat_timeout_s
        new: list[Drive] = []
        for d in self.drives:
            if d.fault:
                continue
            reason = ''
            hb = d.heartbeat
            age = hb.age(t)
            if age > timeout:
                reason = f'heartbeat lost (none for {age:.2f} s, timeout {timeout:g} s)'
            elif hb.state == STATE_BOOTUP:
                reason = 'drive rebooted (boot-up message)'
            elif hb.state != STATE_OPERATIONAL:
                reason = f'NMT state {nmt_state_name(hb.state)}'
            elif t - d.tpdo1_time > timeout:
                # Alive (heartbeats) but mute on the cycle: positions would be stale.
                reason = (f'no TPDO1 (statusword, position) for {t - d.tpdo1_time:.2f} s although its '
                          'heartbeat is fine')
            elif is_faulted(d.state) and mode is not Mode.RECOVERING:
                code = d.error_code
                reason = (f'{d.state.label}: {error_name(code)} (EMCY 0x{code:04X})' if code
                          else f'{d.state.label} (no EMCY received)')
            elif d.digital_inputs & (obj.DI_NEGATIVE_LIMIT | obj.DI_POSITIVE_LIMIT):
                idx = self.drives.index(d)
                neg_max, pos_min = self._limit_windows[idx]
                if d.limit_negative and d.position > neg_max or d.limit_positive and d.position < pos_min:
                    # EPOS4's code for a limit-switch error, raised by the master's plausibility check
                    d.error_code = 0x8A80 if d.limit_negative else 0x8A81
                    length = float(self.rigging.increments_to_lengths(np.full(3, d.position))[idx])
                    reason = (f'{error_name(d.error_code)}: {"negative" if d.limit_negative else "positive"} '
                              f'limit sensor active at {length:.3f} m, far from its end of the range '
                              '(sensor stuck?)')
            if reason:
                d.fault = reason
                new.append(d)
        if not new:
            return mode
        parts = [f'{d.name} (node {d.node_id}): {d.fault}' for d in self.drives if d.fault]
        others = [d.name for d in self.drives if not d.fault]
        self._fault_message = '; '.join(parts) + (f' -> quick stop of {", ".join(others)}' if others else '')
        for d in new:
            logger.error('drive %s (node %d) stopped the winches: %s', d.name, d.node_id, d.fault)
        self._set_mode(Mode.FAULTED)
        return Mode.FAULTED

    # ------------------------------------------------------------------ status (any thread)
    def status(self) -> DriverStatus:
        """A snapshot for publishing, built on demand (not in the cycle).

        Only the raw fields are copied under the lock the cycle holds; formatting happens
        outside it, so a status request never delays a SYNC by more than a few microseconds.
        """
        t = self._clock()
        w = self.VELOCITY_WINDOW
        with self._lock:
            mode, cmd, cycles = self._mode, self._command, self._cycle_count
            fault_message, command_note, enabled_at = self._fault_message, self._command_note, self._enabled_at
            clamped = self._clamped.copy()
            k_new, k_old = (cycles - 1) % w, cycles % w
            raw = [(d, d.heartbeat.state, d.heartbeat.age(t), d.state, d.statusword, d.error_code, d.position,
                    d.target, d.current_raw, d.digital_inputs, d.fault,
                    d._vel_pos[k_new] - d._vel_pos[k_old], d._vel_t[k_new] - d._vel_t[k_old]) for d in self.drives]
        hb_timeout = self.config.heartbeat_timeout_s
        drives: list[DriveStatus] = []
        rates_inc = np.zeros(self._n)
        for i, (d, hb_state, age, state, sw, code, pos, target, cur, di, fault, dpos, dt) in enumerate(raw):
            drives.append(DriveStatus(
                d.node_id, d.name, nmt_state_name(hb_state) if age <= hb_timeout else 'LOST', state, sw, code,
                error_name(code) if code else '', pos, target, cur * obj.CURRENT_UNIT_A,
                bool(di & obj.DI_NEGATIVE_LIMIT), bool(di & obj.DI_POSITIVE_LIMIT), age, fault))
            if cycles > w and dt > 0:
                rates_inc[i] = dpos / dt
        if drives:
            pos = np.array([s.position_actual for s in drives], dtype=float)
        else:  # not started: report the reference length rather than garbage
            pos = self.rigging.lengths_to_increments(np.full(self._n, self.rigging.length_ref)).astype(float)
        stale = cmd is None or t - cmd.stamp > self.config.command_timeout_s
        enabled = mode is Mode.ENABLED and all(s.state is DriveState.OPERATION_ENABLED for s in drives)
        holding = mode is not Mode.ENABLED or stale
        notes = []
        if mode is Mode.FAULTED:
            notes.append(fault_message)
        elif mode is Mode.ENABLED and stale:
            notes.append('holding position: no command received' if cmd is None or cmd.stamp < enabled_at
                         else f'holding position: no command within command_timeout_s '
                              f'({self.config.command_timeout_s:g} s)')
        elif mode is Mode.HALTED:
            notes.append('halted' + (f': {fault_message}' if fault_message else ''))
        elif mode is not Mode.ENABLED:
            notes.append(f'drives {mode.value}')
        if command_note and cmd is not None and not stale:
            notes.append(command_note)
        for s in drives:
            if s.limit_negative or s.limit_positive:
                notes.append(f'{s.name} at its {"short" if s.limit_negative else "long"}-end limit sensor '
                             '(motion into it paused)')
        return DriverStatus(mode, tuple(drives), enabled, holding, self.bus_load.load, '; '.join(notes),
                            self.rigging.increments_to_lengths(pos), self.rigging.increments_to_rates(rates_inc),
                            np.array([s.current for s in drives]) if drives else np.zeros(self._n), clamped,
                            cycles, self.stats.late)
