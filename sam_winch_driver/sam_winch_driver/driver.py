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
and why, until ``recover()`` (fault reset, reboot of lost drives, re-enable) brings all back. A
communication fault (heartbeats, TPDO silence, the drives' own 0x8130, the bus down) is
recovered by the cycle itself once every drive answers again, within the limits of
``auto_recover_*`` (:meth:`.supervision.Supervision._auto_recover`). A drive found in FAULT
0x8130 at start-up (the previous master died) is not a fault of this master: the enable
sequence resets it. A bus whose sends or receives keep failing is named as the bus, logged
throttled, and reopened where the transport allows (``reopen_bus``).
Thread safety: ``command()``, ``status()`` and the mode calls may come from any thread.

This module is the lifecycle (start, stop), the mode changes and the status. The rest has a
module each: :mod:`.config` (the settings), :mod:`.status` (the types), :mod:`.drive_setup` (each
drive's start-up configuration), :mod:`.commands` (the command input and its plausibility),
:mod:`.dispatch` (reception), :mod:`.cycle` (the SYNC thread and the cycle), :mod:`.supervision`
(the fault checks), :mod:`.timing` (the clocks). :class:`WinchDriver` inherits the methods of
:class:`.cycle.SyncCycle`, :class:`.dispatch.Reception`, :class:`.supervision.Supervision`,
:class:`.drive_setup.DriveSetup` and :class:`.commands.Commands`.
"""

from __future__ import annotations

import collections
import logging
import math
import threading
import time
from collections.abc import Callable
from typing import Self

import can
import canopen
import numpy as np

from sam_description import Rigging

from . import objects as obj
from .cia402 import DriveState
from .config import DriverConfig, bus_load_of
from .commands import Commands
from .cycle import CyclicFrame, SyncCycle
from .dispatch import FrameDispatch, Reception
from .drive_setup import DriveSetup
from .emcy import error_name
from .errors import (
    BusLoadError,
    DriveNotRespondingError,
    DriverStateError,
    StateTransitionError,
    WinchError,
)
from .nmt import (
    STATE_OPERATIONAL,
    HeartbeatMonitor,
    nmt_state_name,
    reset_and_wait_bootup,
    start_and_wait_operational,
)
from .sdo import SdoConfigurator
from .status import Drive, DriverStatus, DriveStatus, Mode, _Command
from .supervision import Supervision
from .timing import CycleStats, SimClock

logger = logging.getLogger(__name__)


class WinchDriver(SyncCycle, Reception, Supervision, DriveSetup, Commands):
    """CANopen master of the winch drives on ``bus`` (python-can, already open).

    Args:
        config: master settings (validated here).
        bus: an open python-can bus (SocketCAN, udp_multicast, remote, virtual); not shut down by ``stop()``
            unless ``own_bus``.
        rigging: cable length <-> increments conversion (default: from sam.yaml).
        clock: monotonic clock [s] (injectable for tests).
        sim_clock: run on simulated time (see :class:`SimClock` and :meth:`_loop_sim`); ``clock``
            is then ignored.
    """

    BOOT_TIMEOUT: float = 2.0  #: wait for boot-up after NMT reset communication [s]
    NMT_START_TIMEOUT: float = 1.0  #: wait for an OPERATIONAL heartbeat after NMT start [s]
    ENABLE_TIMEOUT: float = 2.0  #: CiA 402 enable sequence of all drives [s]
    NOTIFIER_CYCLE: float = 0.05  #: receive timeout of canopen's notifier thread (bounds its hand-over) [s]
    VELOCITY_WINDOW: int = 16  #: cycles over which the cable rate is differenced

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
        # supervision and automatic recovery (:mod:`.supervision`)
        self._fault_time = -math.inf  #: when the latched fault latched (driver clock) [s]
        self._fault_from = Mode.OFF  #: the mode the fault interrupted
        self._healthy_since: float | None = None  #: every drive answering again since [s]
        self._healthy_tpdo2: list[int] = []
        self._auto_note = ''  #: why the latched fault is not recovered automatically (logged once)
        self._auto_recovered: collections.deque[float] = collections.deque()  #: times of automatic recoveries
        self.auto_recoveries = 0  #: automatic recoveries so far
        # the bus itself (:meth:`_bus_failed`)
        self._bus_error = ''  #: why the bus is down ('' = up)
        self._bus_down_at = -math.inf  #: monotonic time the bus went down [s]
        self._bus_log_at = -math.inf  #: monotonic time of the last bus log line [s]
        self._bus_failures_logged = 0
        self._bus_reopen_at = -math.inf
        self._bus_ok_cycles = 0
        self._send_streak = 0  #: failed sends in a row
        self._recv_streak = 0  #: failed receives in a row
        self.bus_errors = 0  #: sends and receives that failed
        #: opens the bus again after it went down (the node's, for a transport whose peer can
        #: come back, e.g. sam-can-hub); None: keep sending on the same bus until it works again
        self.reopen_bus: Callable[[], can.BusABC] | None = None
        self._hold_reason = ''  #: why commands are held (set by hold_commands), '' = none
        self._last_accepted: tuple[np.ndarray, float] | None = None  #: (lengths [m], arrival [s]) of the last command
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
        self.dispatch.on_bus_error = lambda exc: self._bus_failed('receive', exc)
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
        if self._bus_error:
            logger.warning('the CAN bus is down (%s): the drives are not released (each stops by itself on the '
                           "missing master's heartbeat)", self._bus_error)
        for d in self.drives if not self._bus_error else ():
            if d.heartbeat.age(self._clock()) > self.config.heartbeat_timeout_s:
                continue  # lost: nothing to release
            # Without this a drive would fault on a lost master heartbeat once we are gone.
            try:
                SdoConfigurator(d.node).write(obj.CONSUMER_HEARTBEAT, 1, 0)
                d.node.nmt.send_command(0x80)  # PRE-OPERATIONAL: no PDOs any more
            except Exception as exc:  # noqa: BLE001  # SDO, bus or transport error: one line, go on
                logger.warning('node %d: could not release the drive cleanly: %s: %s', d.node_id,
                               type(exc).__name__, exc)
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
                try:
                    self.bus.shutdown()
                except Exception as exc:  # noqa: BLE001  # a dead transport: nothing left to close
                    logger.warning('closing the CAN bus: %s: %s', type(exc).__name__, exc)
        with self._lock:
            self._set_mode(Mode.OFF)

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------------ commands (any thread)
    def now(self) -> float:
        """The driver's clock [s] (monotonic, or the simulated clock)."""
        return self._clock()

    @property
    def bus_error(self) -> str:
        """Why the CAN bus is down ('' = up)."""
        return self._bus_error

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
        # on the driver's clock (simulated time on /clock: a slow simulation is no silent drive),
        # with a wall-clock backstop for a clock that stopped
        deadline, backstop = self._clock() + fresh_timeout, time.monotonic() + max(10.0, 10 * fresh_timeout)
        while any(d.tpdo2_count < n + 2 for d, n in zip(self.drives, counts, strict=True)):
            if self._clock() > deadline or time.monotonic() > backstop:
                silent = [d.node_id for d, n in zip(self.drives, counts, strict=True) if d.tpdo2_count < n + 2]
                what = f'no TPDO2 within {fresh_timeout:.2f} s during recovery (nodes {silent})'
                raise DriveNotRespondingError(silent[0], what)
            time.sleep(0.005)
        with self._lock:
            for d in self.drives:
                d.fault = ''
                d.fault_comm = False
                d.error_code = 0
                d._reset_edge = 0
            self._fault_message = ''
            self._auto_note = ''
            self._set_mode(Mode.RECOVERING, timeout or self.ENABLE_TIMEOUT)
        self._wait_mode(Mode.ENABLED, 'OPERATION ENABLED after recovery', (timeout or self.ENABLE_TIMEOUT) + 1.0)

    def _set_mode(self, mode: Mode, timeout: float = math.inf) -> None:
        # Caller holds self._lock.
        if mode is not Mode.FAULTED:
            # disable() while FAULTED holds until the fault is left: a drive that latches its own
            # fault a cycle later must not undo it (the automatic recovery would then re-enable)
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

    # ------------------------------------------------------------------ the cycle    # ------------------------------------------------------------------ status (any thread)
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
            hold_reason = self._hold_reason
            inherited = [(d.name, d.error_code) for d in self.drives if d.inherited_fault]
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
        elif mode is Mode.ENABLED and stale and hold_reason:
            notes.append(f'holding position: {hold_reason}')
        elif mode is Mode.ENABLED and stale:
            notes.append('holding position: no command received' if cmd is None or cmd.stamp < enabled_at
                         else f'holding position: no command within command_timeout_s '
                              f'({self.config.command_timeout_s:g} s)')
        elif mode is Mode.HALTED:
            notes.append('halted' + (f': {fault_message}' if fault_message else ''))
        elif mode is not Mode.ENABLED:
            notes.append(f'drives {mode.value}')
        for name, code in inherited:
            notes.append(f'{name} in FAULT from before this master started ({error_name(code)}, 0x{code:04X}): '
                         'reset by the enable sequence')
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
