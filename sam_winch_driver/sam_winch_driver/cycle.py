"""The SYNC cycle: the thread that receives, waits for the slot and cycles, on the monotonic clock
(:meth:`SyncCycle._loop`) or on simulated time (:meth:`SyncCycle._loop_sim`), and the cycle itself
(controlwords, targets through the profile, RPDOs, SYNC, master heartbeat)."""

from __future__ import annotations

import logging
import math
import os
import threading
import time
from collections.abc import Callable

import can

from . import objects as obj
from . import ramp
from .cia402 import (
    CW_ENABLE_OPERATION,
    CW_FAULT_RESET,
    DriveState,
    controlword_quick_stop,
    controlword_towards_disabled,
    controlword_towards_enabled,
    is_faulted,
)
from .errors import StateTransitionError
from .nmt import STATE_OPERATIONAL
from .status import Drive, Mode, _Command
from .timing import SimClock, reduce_timer_slack

logger = logging.getLogger(__name__)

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


class SyncCycle:
    """The cycle of :class:`~.driver.WinchDriver` (a base class of it) and the thread that runs it."""

    FAULT_RESET_CYCLES: int = 3  #: cycles with controlword bit 7 low before the rising edge
    LATE_FRACTION: float = 0.5  #: a cycle starting later than this fraction of a period is late
    RECEIVE_POLL_S: float = 0.002  #: longest wait for a received frame while the cycle thread receives [s]
    DRAIN_MAX: int = 256  #: frames taken in per drain at most (a flood cannot hold up the SYNC)
    #: simulated time: longest wall-time wait of a cycle for the previous SYNC's TPDO1s, and for the
    #: command that answers the previous period [s]; past it the cycle runs without (counted)
    SIM_INPUT_TIMEOUT_S: float = 2.0

    def _start_thread(self) -> None:
        self._stop.clear()
        if self._sim_clock is None:
            self._stop_notifier()  # the cycle thread receives from now on: one reader of the bus at a time
        self._thread = threading.Thread(target=self._run, name='winch-sync', daemon=True)
        self._thread.start()

    def _drain(self, recv: Callable[[float], can.Message | None], dispatch: Callable[[can.Message], None]) -> None:
        """Hand every frame waiting on the bus to the dispatch (never blocks; at most DRAIN_MAX)."""
        for _ in range(self.DRAIN_MAX):
            try:
                msg = recv(0.0)
            except Exception as exc:  # noqa: BLE001  # a broken bus: keep the SYNC schedule, say so (throttled)
                self.receive_errors += 1
                self._bus_failed('receive', exc)
                return
            self._recv_streak = 0
            if msg is None:
                return
            dispatch(msg)

    # ------------------------------------------------------------------ the bus itself
    #: a failure of the bus is logged at once, then at most once per this period [s]
    LOG_THROTTLE_S: float = 5.0
    #: consecutive cycles whose frames all went out, without a failed receive, before a bus that
    #: was down counts as up again
    BUS_UP_CYCLES: int = 10
    #: while the bus is down, ``reopen_bus`` is tried this often [s]
    BUS_REOPEN_S: float = 1.0
    #: failed sends (or receives) in a row that make the bus down
    BUS_DOWN_FAILURES: int = 3

    def _bus_failed(self, what: str, exc: BaseException) -> None:
        """A send or receive failed (``what``: 'send', 'receive', 'reopen'); any thread.

        ``BUS_DOWN_FAILURES`` failures of one direction in a row, without a success between
        them, are the bus down (the peer gone, the interface down): the supervision then names
        the bus as the fault, not each drive's lost heartbeat. A failure among successes (a
        receive error now and then) is counted and logged only. Every line is throttled: the first
        failure and the bus going down at once, then at most one line per ``LOG_THROTTLE_S``
        with the count since, never a traceback.
        """
        now = time.monotonic()
        with self._lock:
            self.bus_errors += 1
            self._bus_ok_cycles = 0
            if what == 'receive':
                self._recv_streak += 1
                streak = self._recv_streak
            else:
                self._send_streak += 1
                streak = self._send_streak
            down_now = not self._bus_error and streak >= self.BUS_DOWN_FAILURES
            if down_now:
                self._bus_error = f'{what} failed: {type(exc).__name__}: {exc}'.rstrip(': ')
                self._bus_down_at = now
            elif now - self._bus_log_at < self.LOG_THROTTLE_S:
                return
            since = self.bus_errors - self._bus_failures_logged
            self._bus_log_at, self._bus_failures_logged = now, self.bus_errors
            down = self._bus_error
        if down_now:
            logger.error('CAN bus down: %s', down)
        elif down:
            logger.error('CAN bus still down after %.1f s (%d failed sends and receives in the last %g s; '
                         'last: %s failed: %s: %s)', now - self._bus_down_at, since, self.LOG_THROTTLE_S, what,
                         type(exc).__name__, exc)
        else:
            logger.error('CAN %s failed (%d failures in the last %g s): %s: %s', what, since, self.LOG_THROTTLE_S,
                         type(exc).__name__, exc)

    def _bus_sent(self) -> None:
        """A cycle's frames all went out while the bus was down: after ``BUS_UP_CYCLES`` of them in a
        row (no failed receive between) it is up again."""
        self._bus_ok_cycles += 1
        if self._bus_ok_cycles >= self.BUS_UP_CYCLES:
            with self._lock:
                down = time.monotonic() - self._bus_down_at
                self._bus_error = ''
                if self._fault_message.startswith('CAN bus down ('):
                    # still latched (the drives answer again, or not): say the bus is back
                    self._fault_message = (f'CAN bus was down for {down:.1f} s ('
                                           + self._fault_message[len('CAN bus down ('):])
            logger.warning('CAN bus up again after %.1f s down (%d failed sends and receives)', down, self.bus_errors)

    def _reopen(self) -> None:
        """The bus is down and ``reopen_bus`` is set: open a new bus in place of the old one (throttled)."""
        now = time.monotonic()
        net = self.network
        if self.reopen_bus is None or net is None or now < self._bus_reopen_at:
            return
        self._bus_reopen_at = now + self.BUS_REOPEN_S
        try:
            new = self.reopen_bus()
        except Exception as exc:  # noqa: BLE001  # the peer is still gone: try again later
            self._bus_failed('reopen', exc)
            return
        old = net.bus
        with net.send_lock:
            net.bus = self.bus = new
        try:
            old.shutdown()
        except Exception:  # noqa: BLE001, S110  # the old transport is dead: nothing to release
            pass
        logger.warning('CAN bus reopened (%s)', getattr(new, 'channel_info', new))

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
        reduce_timer_slack()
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
            if self._bus_error and self.reopen_bus is not None:
                self._reopen()
                recv = net.bus.recv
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

        A drive that misses that wait (off the bus, rebooting) costs one timeout: it is not waited
        for again until it sends a TPDO1, and its TPDO2 is not waited for again at all (a drive
        restarted on its own counts the SYNCs of its TPDO2 from its own NMT start).
        """
        reduce_timer_slack()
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
        # drives that missed the TPDO wait once -> their TPDO1 count then: not waited for until it grows
        # (a drive off the bus costs one timeout, not one per cycle until its heartbeat is judged lost)
        silent: dict[int, int] = {}  # node id -> TPDO1 count
        # drives whose TPDO2 missed its SYNC: a drive counts its TPDO2's SYNCs from its own NMT start,
        # so one rebooted on its own (a lost drive recovered) sends it at another phase; not waited for
        unaligned: set[int] = set()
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
                        late = [(d, n1) for d, n1, n2 in expect if d.tpdo1_count < n1 or d.tpdo2_count < n2]
                        for d, n1 in late:
                            unaligned.add(d.node_id)
                            if d.tpdo1_count < n1:
                                silent[d.node_id] = n1 - 1
                        logger.warning('simulated time %.3f s: no TPDO1 of nodes %s after the last SYNC within '
                                       '%g s; cycling on without waiting for them until they send again (the '
                                       'supervision judges them)', slot, [d.node_id for d, _ in late], timeout)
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
            for d in self.drives:
                if d.node_id in silent and d.tpdo1_count > silent[d.node_id]:
                    del silent[d.node_id]  # it answers again
            before = [(d, d.tpdo1_count, d.tpdo2_count) for d in self.drives
                      if d.heartbeat.state == STATE_OPERATIONAL and not d.fault and d.node_id not in silent]
            c0, w0 = cpu(), time.monotonic()
            self._guarded_cycle(slot)
            expect = [(d, n1 + 1, n2 + (due2 and d.node_id not in unaligned)) for d, n1, n2 in before]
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
                    if is_faulted(st) and (mode is Mode.RECOVERING or d.inherited_fault):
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
        try:
            with lock:  # one acquisition for the cycle's frames, back to back on the bus
                for msg in msgs:
                    bus.send(msg)
                bus.send(self._sync_msg)  # after the RPDOs: the drives apply this cycle's targets at it
                # From the very first cycle: a drive's consumer (0x1016) only starts at the first heartbeat.
                if self._cycle_count % self._hb_every == 0:
                    bus.send(self._hb_msg)
        except Exception as exc:  # noqa: BLE001  # the bus is down: named by the supervision, logged throttled
            self._bus_failed('send', exc)
        else:
            self._send_streak = 0
            if self._bus_error:
                self._bus_sent()
        self._cycle_count += 1
        notifier = net.notifier
        if notifier is not None and notifier.exception is not None:
            # lock-stepped (canopen's notifier receives): its failure is the bus's, not a crash
            exc, notifier.exception = notifier.exception, None
            self._bus_failed('receive', exc)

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
