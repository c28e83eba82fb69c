"""The ``sam-sim`` node's /diagnostics status (``sam_sim``, once a second; its keys are listed in
:mod:`sam_sim.node`'s docstring).

:class:`SimDiagnostics` reads the node's counters and builds the status: mode, sim time,
real-time factor, overruns, step and process CPU since the previous report, the emulated drives'
error codes (a new fault is also logged once), the CAN set-point queue, lockstep waits, the
effort commands' missed cycles and intervals, the messages sent per topic, the CAN bus and the
writer check of each control topic; the level is the worst of them. :class:`CommandIntervals`
keeps the wall-clock intervals between accepted effort commands over the last
:data:`COMMAND_WINDOW_S`.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from sam_node.can_bus import bus_counters
from sam_node.sent import sent_values

#: the window of the effort-command interval statistics in /diagnostics [s]
COMMAND_WINDOW_S = 60.0


class CommandIntervals:
    """Wall-clock intervals between accepted effort commands [ms], the last :data:`COMMAND_WINDOW_S`
    of them at one command per step (a ring): the controller's cycle time as the arm receives it."""

    def __init__(self, rate_hz: float) -> None:
        self._ring = np.zeros(max(1, int(COMMAND_WINDOW_S * float(rate_hz))))
        self._n = 0
        self._last_ns = 0

    def add(self, now_ns: int) -> None:
        """One accepted command at ``now_ns`` (``time.monotonic_ns()``)."""
        if self._last_ns:
            self._ring[self._n % self._ring.size] = (now_ns - self._last_ns) * 1e-6
            self._n += 1
        self._last_ns = now_ns

    def values(self) -> list[KeyValue]:
        """Count, median, p99 and max of the intervals in the window (none before the second command)."""
        n = min(self._n, self._ring.size)
        if n == 0:
            return []
        w = self._ring[:n]
        p50, p99 = np.percentile(w, (50.0, 99.0))
        return [KeyValue(key='command_intervals', value=str(n)),
                KeyValue(key='command_interval_ms_p50', value=f'{p50:.3f}'),
                KeyValue(key='command_interval_ms_p99', value=f'{p99:.3f}'),
                KeyValue(key='command_interval_ms_max', value=f'{w.max():.3f}')]


class SimDiagnostics:
    """The status of a :class:`~sam_sim.node.SimNode`, built from its counters by :meth:`status`."""

    def __init__(self, node: Any) -> None:
        self._node = node
        self._cpu = (0, 0, time.process_time(), time.monotonic())  # steps, step ns, process s, wall s
        self._fault_seen: dict[int, int] = {}
        self._drops = 0  # CAN frames the emulated drives' bus lost to a full receive buffer, as last logged

    def _warn_drops(self, drops: int) -> None:
        if drops > self._drops:
            self._node.get_logger().warning(f'the emulated drives lost {drops - self._drops} CAN frame(s) to a full '
                                            f'receive buffer ({drops} in all): the process fell behind the bus')
            self._drops = drops

    def status(self) -> DiagnosticStatus:
        """The node's status now (CPU figures since the previous call)."""
        node = self._node
        ph = node.sim.physics
        wall = time.monotonic() - node._wall_start if node._wall_start else 0.0
        rtf = ph.t / wall if wall > 0 else 0.0
        level = DiagnosticStatus.OK
        message = 'running'
        # CPU of the physics thread per step and of the whole process, since the last report
        n0, ns0, p0, w0 = self._cpu
        now_p, now_w = time.process_time(), time.monotonic()
        steps = node.step_count - n0
        step_us = 1e-3 * (node.step_cpu_ns - ns0) / steps if steps else 0.0
        proc_pct = 100.0 * (now_p - p0) / (now_w - w0) if now_w > w0 else 0.0
        self._cpu = (node.step_count, node.step_cpu_ns, now_p, now_w)
        extra: list[KeyValue] = []
        winches = node.winches
        if hasattr(winches, 'error_codes'):
            codes = winches.error_codes()
            extra.append(KeyValue(key='drive_errors', value=' '.join(f'0x{c:04X}' for c in codes)))
            if any(codes):
                level, message = DiagnosticStatus.WARN, 'an emulated drive is in fault (see drive_errors)'
            for d, code in zip(winches, codes, strict=True):
                if code and self._fault_seen.get(d.node_id) != code:
                    ctx = f': {d.fault_context}' if code == 0x8611 and d.fault_context else ''
                    node.get_logger().warning(f'emulated drive {d.node_id} in fault 0x{code:04X} at t = {ph.t:.3f} s '
                                              f'(sim time){ctx}')
                self._fault_seen[d.node_id] = code
        if node._queued:
            st = winches.sync_stats()
            extra += [KeyValue(key='can_setpoint_backlog', value=str(winches.sync_backlog())),
                      KeyValue(key='can_resyncs', value=str(st['resyncs'])),
                      KeyValue(key='can_setpoints_dropped', value=str(st['dropped'])),
                      KeyValue(key='can_sync_gaps', value=str(node.sync_gaps)),
                      KeyValue(key='sync_wait_s', value=f'{node.sync_wait_s:.3f}')]
        if node.sim.holding:
            level, message = DiagnosticStatus.WARN, 'no fresh effort command: arm holding (gravity compensation)'
        if node.waiting_for:
            level, message = DiagnosticStatus.WARN, f'lockstep: waiting for {node.waiting_for}'
        if node.wrong_clock:
            level, message = DiagnosticStatus.ERROR, f'on another clock than /clock: {" ".join(sorted(node.wrong_clock))}'
        lost = getattr(winches, 'bus_lost', None)
        if lost is not None:
            extra.append(KeyValue(key='can_bus', value=f'lost: {lost}' if lost else 'ok'))
            counters = bus_counters(getattr(getattr(winches, 'network', None), 'bus', None))
            extra += [KeyValue(key=k, value=str(v)) for k, v in counters.items()]
            self._warn_drops(counters.get('can_receive_drops', 0))
            if lost:
                level, message = DiagnosticStatus.ERROR, f'the CAN bus is lost ({lost})'
        writers = [w for w in (node.effort_writer, node.winch_writer) if w is not None]
        for w in writers:
            if w.in_conflict:
                level, message = DiagnosticStatus.ERROR, w.status()
            extra += [KeyValue(key=k, value=v) for k, v in w.values().items()]
        if node.failed:
            level, message = DiagnosticStatus.ERROR, node.failed
        return DiagnosticStatus(level=level, name='sam_sim', message=message, hardware_id='simulator', values=[
            KeyValue(key='mode', value=node._settings.mode),
            KeyValue(key='sim_time_s', value=f'{ph.t:.3f}'),
            KeyValue(key='real_time_factor', value=f'{rtf:.3f}'),
            KeyValue(key='overruns', value=str(node.overruns)),
            KeyValue(key='max_lateness_ms', value=f'{1e3 * node.max_lateness:.2f}'),
            KeyValue(key='overruns_per_min', value=f'{60.0 * node.overruns / wall if wall > 0 else 0.0:.1f}'),
            KeyValue(key='reanchors', value=str(node.reanchors)),
            KeyValue(key='time_lost_s', value=f'{node.time_lost_s:.3f}'),
            KeyValue(key='step_cpu_us', value=f'{step_us:.1f}'),
            KeyValue(key='process_cpu_percent', value=f'{proc_pct:.1f}'),
            KeyValue(key='lockstep_timeouts', value=str(node.lockstep_timeouts)),
            KeyValue(key='waiting_for', value=node.waiting_for),
            KeyValue(key='wrong_clock', value=' '.join(sorted(node.wrong_clock))),
            KeyValue(key='lockstep_wait_s', value=f'{node.lockstep_wait_s:.3f}'),
            KeyValue(key='lockstep_waits', value=str({k: round(v, 3) for k, v in node.lockstep_waits.items()})),
            KeyValue(key='late_replies', value=str(node.late_replies)),
            KeyValue(key='command_steps', value=str(node.command_steps)),
            KeyValue(key='commands_missed', value=str(node.commands_missed)),
            *node.command_intervals.values(),
            *sent_values(node),
            KeyValue(key='hold_events', value=str(node.sim.hold_events)),
            KeyValue(key='commands_rejected', value=str(node.sim.commands_rejected)),
            KeyValue(key='fk_failures', value=str(ph.fk_failures)),
            *extra,
        ])
