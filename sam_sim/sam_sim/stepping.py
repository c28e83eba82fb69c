"""The simulator node's stepping: the physics thread, its two schedulers and its reports.

``real_time`` steps on the wall clock (a stall up to ``max_catch_up_s`` caught up with
back-to-back steps, a longer one re-anchoring the schedule; with the emulated drives each step
takes the SYNC set-point of its period); ``lockstep`` steps once both inputs of the step are in
(the effort command answering the state, the CAN master's SYNC), waiting at most
``lockstep_timeout_s`` for either. No rclpy here: :class:`Stepping` is a part of
:class:`~sam_sim.node.SimNode` and reaches ROS only through the node's publishers, logger,
context and graph queries.
"""

from __future__ import annotations

import hashlib
import math
import threading
import time
from fractions import Fraction
from typing import Any

import numpy as np
from sam_node.realtime import make_node_realtime

from .errors import SimError


def _ratio(rate_hz: float, step_rate_hz: float) -> tuple[int, int]:
    """``rate_hz / step_rate_hz`` as an exact fraction (numerator, denominator)."""
    r = Fraction(rate_hz).limit_denominator(10**6) / Fraction(step_rate_hz).limit_denominator(10**6)
    return r.numerator, r.denominator


def _ticks(k: int, ratio: tuple[int, int]) -> bool:
    """True at step ``k`` when a stream at ``ratio`` of the step rate is due (integer arithmetic)."""
    n, d = ratio
    return k == 0 or (k * n) // d != ((k - 1) * n) // d
#: real_time with the emulated drives: longest wait of a step for the drives' SYNC set-point [s].
#: Below the drives' stall credit (Epos4Drive.STALL_S): waiting for a silent master must not
#: hide it from their heartbeat supervision.
SYNC_WAIT_MAX_S = 0.04
#: real_time with the emulated drives: more queued set-points than this while on schedule are
#: stale (delivered after a re-anchor, or in a burst) and dropped; fewer are drained.
STALE_BACKLOG = 10
#: lockstep: while a step waits for an input, its /clock is published again this often [s, wall]
CLOCK_REPEAT_S = 0.2
#: /clock is published while it has subscribers, looked up every this many steps (0.1 s at 500 Hz):
#: a node started with use_sim_time gets its first clock within that.
CLOCK_CHECK_STEPS = 50

class Stepping:
    """The stepping half of :class:`~sam_sim.node.SimNode` (its state is set up by the node)."""

    # attributes the node defines (set in SimNode.__init__)
    _settings: Any
    sim: Any
    winches: Any

    def start(self) -> None:
        """Start the physics thread (publishes the initial state first)."""
        s = self._settings
        self.get_logger().info(
            f'sam-sim running: mode={s.mode} rate={s.rate_hz:g} Hz winches={s.winches} '
            f'dt={self.sim.physics.dt:g} s')
        self._thread = threading.Thread(target=self._run, name='sam-sim-physics', daemon=True)
        self._thread.start()
        prio = s.realtime_priority
        make_node_realtime(self, prio)  # every thread, the physics thread included

    def _step(self) -> bool:
        """One locked step; False when the simulation must stop."""
        with self._lock:
            if self._cmd_seq:
                # the controller's missed cycles as the arm sees them: a step without a command
                # newer than the one the previous step had
                self.command_steps += 1
                if self._cmd_seq == self._cmd_seq_stepped:
                    self.commands_missed += 1
                self._cmd_seq_stepped = self._cmd_seq
            try:
                self.sim.step()
            except SimError as exc:
                self._throttled('error', f'physics step rejected: {exc}')
                return True
            if self.sim.holding:
                age = self.sim.command_age()
                what = 'no effort command received yet' if math.isinf(age) else \
                    f'last effort command {age:.3f} s old (sim time)'
                self._throttled("warn",
                    f'{what}, timeout {self.sim.hold.command_timeout_s} s: the arm holds with gravity '
                    'compensation')
            self._publish_state()
        dur = self._settings.duration_s
        return dur < 0 or self.sim.physics.t < dur - 0.5 * self.sim.physics.dt

    def _run(self) -> None:
        try:
            if self._settings.mode == 'lockstep':
                self._run_lockstep()
            else:
                self._run_real_time()
        except Exception as exc:  # noqa: BLE001 - a crash of the loop must be visible, not a silent stop
            if not self.context.ok():  # Ctrl-C shut the context down under a publish: a normal stop
                return
            self.get_logger().fatal(f'physics loop crashed: {exc!r}')
        finally:
            if self.context.ok():
                self._report_end()
            self.finished.set()

    def _run_real_time(self) -> None:
        dt = self.sim.physics.dt
        catch_up = self._settings.max_catch_up_s
        bank: Any = self.winches if self._queued else None
        draining: bool | None = None
        cpu = time.thread_time_ns
        win = self._window
        with self._lock:
            self._publish_state()
        self._wall_start = t0 = time.monotonic()
        k = 0
        while not self._stop.is_set():
            k += 1
            deadline = t0 + k * dt
            now = time.monotonic()
            late = now - deadline
            if late < 0.0:
                time.sleep(-late)
            elif late > dt:
                self.overruns += 1
                self.max_lateness = max(self.max_lateness, late)
                win[0] += 1
                win[1] = max(win[1], late)
                if late > catch_up:  # too far behind to catch up: re-anchor, sim time loses the stall
                    t0 = now - k * dt
                    self.reanchors += 1
                    self.time_lost_s += late
                    if bank is not None:  # the drives skip the set-points of the lost time
                        self.can_setpoints_dropped += bank.resync_sync_queue()
            if bank is not None:
                # on schedule: drain latency left by SYNCs received late; catching up: replay
                on_time = late <= dt
                if on_time is not draining:
                    bank.set_sync_drain(1 if on_time else None)
                    draining = on_time
                if on_time and bank.sync_backlog() > STALE_BACKLOG:
                    # On schedule with a pile of set-points: the receive thread delivered the
                    # SYNCs of a stall after the schedule re-anchored (or in a burst). They are
                    # past: drop them, the drives catch up on the newest.
                    self.can_setpoints_dropped += bank.resync_sync_queue()
                # The drives' time is the SYNCs' (the EPOS4's loop is locked to them): a step
                # never outruns the set-points. Catching up, this process's CAN receive thread
                # may not have handled SYNCs sent long ago; on time, the SYNC may be late (hub,
                # a driver starved of CPU, slots it skipped). Wait for it up to SYNC_WAIT_MAX_S
                # and let the schedule follow (that lateness is the master's, not an overrun);
                # then step anyway (the drives hold, as on missing SYNCs) and count a gap.
                w0 = time.monotonic()
                if not bank.wait_for_setpoints(SYNC_WAIT_MAX_S):
                    self.sync_gaps += 1
                waited = time.monotonic() - w0
                t0 += waited
                self.sync_wait_s += waited
            if win[0] and now - win[2] >= self._settings.overrun_report_period_s:
                self._report_overruns(now)
            c0 = cpu()
            if not self._step():
                return
            self.step_cpu_ns += cpu() - c0
            self.step_count += 1

    def _report_overruns(self, now: float) -> None:
        """One log line per report period: late steps and worst lateness since the last one."""
        win = self._window
        period = now - win[2]
        since = 'since start' if math.isinf(period) else f'in the last {period:.1f} s'
        dropped = f', {self.can_setpoints_dropped} CAN set-points skipped' if self._queued else ''
        self.get_logger().warning(
            f'real-time overrun: {win[0]} step(s) started more than one period late {since} (worst '
            f'{1e3 * win[1]:.1f} ms); {self.overruns} in total, {self.reanchors} stall(s) beyond max_catch_up_s = '
            f'{self._settings.max_catch_up_s:g} s re-anchored the schedule ({self.time_lost_s:.3f} s of sim '
            f'time lost{dropped})')
        win[0], win[1], win[2] = 0, 0.0, now

    def _on_start(self, request: Any, response: Any) -> Any:
        """``~/start``: end the pause at t = 0 of ``start_paused`` (lockstep)."""
        if not self._lockstep:
            response.success, response.message = False, 'only mode:=lockstep starts paused'
        elif self._start_requested.is_set():
            response.success, response.message = True, 'already started (or not paused)'
        else:
            self._start_requested.set()
            response.success, response.message = True, 'starting at t = 0 once the graph is there'
            self.get_logger().info('lockstep: ~/start called')
        return response

    def _wait_for_graph(self, bank: Any, timeout: float) -> bool:
        """Lockstep start at t = 0: wait until the graph is there, so that no step runs without it.

        A controller connected both ways (a subscriber of ``arm/joint_states``, a publisher of
        ``arm/effort_command``) and, with the emulated drives, the CAN master's first SYNC (its
        cycle runs on this clock). /clock = 0 is published meanwhile, so that nodes on sim time
        have a time. False (and :attr:`failed` set) when ``timeout`` [s, wall] passes first.
        """
        topic = self.resolve_topic_name('arm/effort_command')
        t0 = time.monotonic()
        deadline = t0 + timeout
        self.get_logger().info(f'lockstep: waiting up to {timeout:g} s for a controller on {topic}'
                               + (' and the CAN master\'s SYNC' if bank is not None else ''))
        connected_at = None
        while not self._stop.is_set():
            now = time.monotonic()
            controller = self.pub_joints.get_subscription_count() > 0 and self.count_publishers(topic) > 0
            if controller and connected_at is None:
                connected_at = now
            master = bank is None or bank.sync_count() >= 1
            started = self._start_requested.is_set()
            # 0.3 s after the controller appeared: discovery in the other direction is done as well
            if master and started and connected_at is not None and now - connected_at >= 0.3:
                if bank is not None:
                    return self._check_sync_period(bank)
                return True
            missing = [what for what, ok in ((f'a controller on {topic} (sam-wbc)', controller),
                                             ("the CAN master's first SYNC (sam-winch-driver)", master),
                                             ('a call of ~/start (start_paused)', started)) if not ok]
            self.waiting_for = ' and '.join(missing)
            if now > deadline:
                self._fail(f'lockstep: no {self.waiting_for} within lockstep_startup_timeout_s = {timeout:g} s')
                return False
            if now - t0 > 5.0:
                self._throttled('warn', f'lockstep: still waiting for {self.waiting_for} ({now - t0:.0f} s)')
            self._publish_clock(0, 0)
            self._stop.wait(0.05)
        return False

    def _check_sync_period(self, bank: Any) -> bool:
        """The master's SYNC period (0x60C2, which it configured) must be a whole number of steps."""
        dt = self.sim.physics.dt
        period = float(bank.interpolation_period())
        n = round(period / dt)
        if n < 1 or abs(n * dt - period) > 1e-9:
            self._fail(f'lockstep: the CAN master\'s SYNC period {period:g} s (0x60C2) is not a whole number of '
                       f'steps of {dt:g} s: give sam-winch-driver sync_period_s = a multiple of 1 / rate_hz')
            return False
        self._sync_every = n
        return True

    def _fail(self, why: str) -> None:
        self.failed = why
        self.waiting_for = ''
        self.get_logger().fatal(why)

    def _abort(self, why: str) -> None:
        """Stop the run from another thread (an executor callback): failed with ``why``."""
        if self.failed:
            return
        self._fail(why)
        self._stop.set()
        with self._cmd_cond:
            self._cmd_cond.notify_all()

    def _await(self, key: str, describe: Any, wait: Any, timeout: float) -> bool:
        """Wait for one input of the step (``wait(seconds)`` -> arrived); False after ``timeout``.

        Past a second it is named (``describe()``) in the log (throttled) and in /diagnostics
        (``waiting_for``); past ``timeout`` [s, wall] the run stops with an error naming it. The
        wait is summed under ``key`` (``lockstep_waits``).
        """
        if wait(0.0):
            return True
        what = describe()
        t0 = time.monotonic()
        while not self._stop.is_set():
            left = t0 + timeout - time.monotonic()
            if left <= 0.0:
                self.lockstep_timeouts += 1
                self._fail(f'lockstep: waited lockstep_timeout_s = {timeout:g} s for {what}; stopping the run')
                return False
            if wait(min(left, CLOCK_REPEAT_S)):
                waited = time.monotonic() - t0
                self.lockstep_wait_s += waited
                self.lockstep_waits[key] = self.lockstep_waits.get(key, 0.0) + waited
                self.waiting_for = ''
                return True
            # the same /clock again: a node whose subscription matched after it was sent (a
            # discovery race) would otherwise never answer; one that had it sees no change
            self._publish_clock(*divmod(self._state_ns, 1_000_000_000))
            if time.monotonic() - t0 >= 1.0:
                self.waiting_for = what
                self._throttled('warn', f'lockstep: waiting for {what} ({time.monotonic() - t0:.0f} s)')
        return False

    def _run_lockstep(self) -> None:
        timeout = self._settings.lockstep_timeout_s
        bank = self.winches if hasattr(self.winches, 'wait_for_syncs') else None
        if not self._wait_for_graph(bank, self._settings.lockstep_startup_timeout_s):
            return
        with self._lock:
            self._publish_state()
        self._wall_start = time.monotonic()
        self._progress = (self._wall_start, 0.0)
        cond, stop = self._cmd_cond, self._stop.is_set
        topic = self.resolve_topic_name('arm/effort_command')
        need = 0  # SYNCs the drives must have taken before this step

        def answered(seconds: float) -> bool:
            with cond:
                return cond.wait_for(lambda: self._replied_ns == self._state_ns or stop(), seconds) and not stop()

        def synced(seconds: float) -> bool:
            return bank.wait_for_syncs(need, seconds, stop)

        def effort_missing() -> str:
            return f'{topic} answering the state of t = {self.sim.physics.t:.3f} s (sam-wbc)'

        def sync_missing() -> str:
            return f"the CAN master's SYNC of t = {self.sim.physics.t:.3f} s (sam-winch-driver)"

        period = self._settings.progress_period_s
        k = 0
        while not self._stop.is_set():
            if not self._await('effort_command', effort_missing, answered, timeout):
                return
            if bank is not None:
                need = k // self._sync_every + 1
                if not self._await('sync', sync_missing, synced, timeout):
                    return
            c0 = time.thread_time_ns()
            if not self._step():
                return
            self.step_cpu_ns += time.thread_time_ns() - c0
            self.step_count += 1
            k += 1
            if period > 0 and k % 50 == 0:
                self._report_progress(period)

    def _report_progress(self, period: float) -> None:
        """A progress line every ``period`` [s, wall]: sim time, steps, real-time factor."""
        now = time.monotonic()
        w0, t0 = self._progress
        if now - w0 < period:
            return
        ph = self.sim.physics
        dur = self._settings.duration_s
        total = f' of {dur:g}' if dur > 0 else ''
        self.get_logger().info(f'sim time {ph.t:.1f}{total} s, {ph.steps} steps, real-time factor '
                               f'{(ph.t - t0) / (now - w0):.2f} over the last {now - w0:.1f} s')
        self._progress = (now, ph.t)

    def state_digest(self) -> str:
        """SHA-256 of the exact state bytes (q, v, cable lengths): equal digests = bit-identical runs."""
        ph = self.sim.physics
        h = hashlib.sha256()
        for a in (ph.q, ph.v, ph.cable_lengths):
            h.update(np.ascontiguousarray(a, dtype=float).tobytes())
        return h.hexdigest()

    def _report_end(self) -> None:
        ph = self.sim.physics
        if self._window[0]:
            self._report_overruns(time.monotonic())
        wall = time.monotonic() - self._wall_start if self._wall_start else 0.0
        self.get_logger().info(
            f'sam-sim finished: t={ph.t:.6f} s steps={ph.steps} wall={wall:.3f} s '
            f'rtf={(ph.t / wall if wall > 0 else 0.0):.3f} overruns={self.overruns} '
            f'max_lateness_ms={1e3 * self.max_lateness:.2f} reanchors={self.reanchors} '
            f'time_lost_s={self.time_lost_s:.3f} step_cpu_us={1e-3 * self.step_cpu_ns / max(self.step_count, 1):.1f} '
            f'lockstep_timeouts={self.lockstep_timeouts} digest={self.state_digest()}')

    def stop(self) -> None:
        """Stop the physics thread and release the CAN bus."""
        self._stop.set()
        with self._cmd_cond:
            self._cmd_cond.notify_all()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self._close_winches()
