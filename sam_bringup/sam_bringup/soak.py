"""Soak run of the CAN path in separate processes: ``sam-sim`` + ``sam-winch-driver`` on a CAN bus between them.

``sam-soak --seconds 60 --rate 500`` starts the processes as the product's graph does (the sim
hosting the emulated EPOS4 drives on python-can's ``udp_multicast``, on a port of the soak's own,
or through ``sam-can-hub`` with ``--can-transport hub``; the real driver with ``auto_enable``), streams ``/sam/winch/command`` for a platform oscillating at the admittance's
speed limit (0.25 m/s peak, lengths + rate feed-forward through ``Rigging.ik``), and reports:
drive faults (``winch/status``), the sim's real-time overruns, re-anchors and dropped CAN
set-points (its ``/diagnostics``), the rate of ``winch/joint_states``, the cable tracking error,
and the CPU of each process (from ``/proc``) with the sim's CPU per physics step.

The same observer (:class:`SoakProbe`) is used by the tests in ``sam_bringup/test/test_soak.py``.
It runs in a private ROS domain (``sam_node.testing.claim_ros_domain``).
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import socket
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sam_description import Rigging, SamConfig, load_config
from sam_node import NAMESPACE
from sam_node.realtime import process_cpu_s
from sam_node.cli import plain_text

from sam_bringup.graph import CAN_TRANSPORTS, UDP_GROUP, free_port

#: Peak platform speed of the commanded oscillation [m/s] (sam_admittance's max_speed).
PEAK_SPEED = 0.25
#: Amplitude of the commanded oscillation [m] along :data:`DIRECTION` (frame rigging).
AMPLITUDE = 0.08
#: Sideways and vertical: the cable rates reach ~0.23 m/s, near the driver's 0.25 m/s profile limit.
DIRECTION = np.array([0.0, 1.0, 2.0]) / math.sqrt(5.0)


def gap_tolerant_peak_speed(cfg: SamConfig, margin: float = 0.8) -> tuple[float, float]:
    """Peak platform speed [m/s] of the oscillation at which no gap in the master's SYNCs can fault a
    drive, and the cable speed per platform speed along :data:`DIRECTION` (worst over the stroke).

    A motor on its reference whose set-points stop brakes within v^2 / (2 a); below the
    following-error window W that is harmless however long the gap. So the cables move at
    ``margin`` x sqrt(2 a W). At the full speed limit (~0.23 m/s of cable) a starved master
    process (tens of ms on a loaded machine) is a genuine following error instead.
    """
    w = cfg.winch
    inc_per_m = w.increments_per_turn * w.gear_ratio / (2.0 * math.pi * w.spool_radius)
    accel = w.motor_max_acceleration * w.increments_per_turn / (2.0 * math.pi)  # [inc/s^2]
    cable_safe = math.sqrt(2.0 * accel * w.following_error_window) / inc_per_m  # [m/s]
    rig = Rigging.from_config(cfg)
    x0 = np.asarray(cfg.platform.nominal_position, dtype=float)
    ratio = max(float(np.abs(rig.ik_jacobian(x0 + y * DIRECTION) @ DIRECTION).max())
                for y in np.linspace(-AMPLITUDE, AMPLITUDE, 41))
    return margin * cable_safe / ratio, ratio


@dataclass
class SoakResult:
    """What one soak run measured."""

    seconds: float = 0.0  #: measured window [s]
    faults: list[str] = field(default_factory=list)  #: distinct fault messages of winch/status
    joint_state_rate_hz: float = 0.0  #: winch/joint_states received per second
    max_length_error_m: float = 0.0  #: worst |commanded - actual| cable length during the window [m]
    length_span_m: np.ndarray = field(default_factory=lambda: np.zeros(3))  #: max - min of each cable [m]
    sim: dict[str, str] = field(default_factory=dict)  #: the sim's last /diagnostics values
    sync_cycles: int = 0  #: SYNC cycles the driver ran in the window
    sync_late: int = 0  #: of which started more than its late fraction of a period late
    cpu_percent: dict[str, float] = field(default_factory=dict)  #: per process, % of one core
    sim_cpu_per_step_us: float = math.nan  #: sim CPU per physics step [us]
    sim_log: list[str] = field(default_factory=list)  #: the sim's fault and overrun log lines

    def lines(self) -> list[str]:
        cpu = ', '.join(f'{k} {v:.0f} %' for k, v in self.cpu_percent.items())
        keys = ('overruns', 'overruns_per_min', 'max_lateness_ms', 'reanchors', 'time_lost_s', 'can_resyncs',
                'can_setpoints_dropped', 'can_sync_gaps', 'sync_wait_s', 'drive_errors', 'step_cpu_us')
        return [f'window {self.seconds:.1f} s: faults {len(self.faults)} {self.faults}',
                (f'winch/joint_states {self.joint_state_rate_hz:.1f} Hz, max cable error '
                 f'{1e3 * self.max_length_error_m:.2f} mm, cable strokes '
                 f'{np.round(1e3 * self.length_span_m).tolist()} mm'),
                'sim: ' + ', '.join(f'{k}={self.sim.get(k, "?")}' for k in keys),
                (f'driver: {self.sync_cycles} SYNC cycles ({self.sync_cycles / self.seconds:.1f} /s), '
                 f'{self.sync_late} late'),
                f'CPU: {cpu}; sim {self.sim_cpu_per_step_us:.0f} us per step', *self.sim_log]


class SoakProbe:
    """rclpy side of a soak: commands the oscillation, records status, joint states, diagnostics.

    Args:
        context: an initialised rclpy context.
        config: SAM constants.
        period_s: command period [s].
        peak_speed: peak platform speed of the oscillation [m/s].
    """

    def __init__(self, context: Any, config: SamConfig | None = None, period_s: float = 0.01,
                 peak_speed: float = PEAK_SPEED) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from sensor_msgs.msg import JointState

        from sam_msgs.msg import WinchCommand, WinchStatus

        self.cfg = config if config is not None else load_config()
        self.rig = Rigging.from_config(self.cfg)
        self.node = rclpy.create_node('sam_soak', context=context, namespace=NAMESPACE)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.status: list[Any] = []
        self.faults: list[str] = []
        self.joint_states = 0
        self.last_lengths: np.ndarray | None = None
        self.sim_diag: dict[str, str] = {}
        self.master_diag: dict[str, str] = {}
        self.moving = False
        self.peak_speed = float(peak_speed)
        self.t0 = 0.0
        self.x0 = np.asarray(self.cfg.platform.nominal_position, dtype=float)
        self.max_error = 0.0
        self.l_min = np.full(3, np.inf)
        self.l_max = np.full(3, -np.inf)
        self._cmd_lengths: np.ndarray | None = None
        self._WinchCommand = WinchCommand
        n = self.node
        n.create_subscription(WinchStatus, 'winch/status', self._on_status, 10)
        n.create_subscription(JointState, 'winch/joint_states', self._on_joints, 50)
        n.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 50)
        self.pub = n.create_publisher(WinchCommand, 'winch/command', 10)
        n.create_timer(period_s, self._command)

    # -------------------------------------------------------------- callbacks
    def _on_status(self, msg: Any) -> None:
        self.status.append(msg)
        del self.status[:-5]
        bad = [f'{d.name}: {d.state_name} 0x{d.error_code:04X} {d.error_name}' for d in msg.drives if d.error_code]
        if msg.message and ('fault' in msg.message.lower() or bad) and msg.message not in self.faults:
            self.faults.append(msg.message)
        for b in bad:
            if b not in self.faults:
                self.faults.append(b)

    def _on_joints(self, msg: Any) -> None:
        self.joint_states += 1
        self.last_lengths = np.array(msg.position, dtype=float)
        if self.moving and len(self.last_lengths) == 3:
            self.l_min = np.minimum(self.l_min, self.last_lengths)
            self.l_max = np.maximum(self.l_max, self.last_lengths)
        if self.moving and self._cmd_lengths is not None and len(self.last_lengths) == 3:
            # the feed-forward makes the driver's profile run on the command: compare like for like
            self.max_error = max(self.max_error, float(np.abs(self.last_lengths - self._cmd_lengths).max()))

    def _on_diag(self, msg: Any) -> None:
        for st in msg.status:
            if st.name == 'sam_sim':
                self.sim_diag = {kv.key: kv.value for kv in st.values}
            elif st.name.endswith('CANopen master'):
                self.master_diag = {kv.key: kv.value for kv in st.values}

    def _command(self) -> None:
        if not self.moving:
            return
        t = time.monotonic() - self.t0
        w = self.peak_speed / AMPLITUDE
        # smooth start: the amplitude ramps in over the first 2 s (no step in speed)
        ramp = min(1.0, t / 2.0)
        y = AMPLITUDE * ramp * math.sin(w * t)
        vy = AMPLITUDE * (ramp * w * math.cos(w * t) + (math.sin(w * t) / 2.0 if t < 2.0 else 0.0))
        x = self.x0 + y * DIRECTION
        ik = self.rig.ik(x)
        rates = self.rig.ik_jacobian(x) @ (vy * DIRECTION)
        self._cmd_lengths = ik.lengths
        self.pub.publish(self._WinchCommand(length=ik.lengths.tolist(), velocity=rates.tolist()))

    # -------------------------------------------------------------- control
    def spin_until(self, condition: Any, timeout: float, message: str) -> Any:
        from sam_node.testing import spin_until

        return spin_until(self.executor, condition, timeout, message=message)

    def start_motion(self) -> None:
        if self.last_lengths is not None:
            self.x0 = self.rig.fk(self.last_lengths)
        self.t0 = time.monotonic()
        self.moving = True

    def close(self) -> None:
        self.executor.remove_node(self.node)
        self.node.destroy_node()


def run(seconds: float, rate_hz: float, *, start: Callable[..., Any], context: Any,
        sim_args: tuple[str, ...] = (), heartbeat_timeout_s: float = 0.35,
        stalls: tuple[tuple[float, float], ...] = (), peak_speed: float = PEAK_SPEED,
        can_transport: str = 'udp_multicast') -> SoakResult:
    """Start sim and driver (and the hub with ``can_transport='hub'``), command the oscillation for
    ``seconds``, return what was measured.

    ``stalls``: (at [s] into the window, for [s]) pairs: the sim process is stopped (SIGSTOP)
    that long, as a scheduling hiccup of a loaded machine would (all its threads at once).
    ``peak_speed``: peak platform speed of the commanded oscillation [m/s].

    ``start(cmd, *args, name=...)`` starts an entry point and returns a
    :class:`sam_node.testing.EntryPointProcess` (the caller stops it: the test's
    ``spawn`` fixture, or :func:`main`); ``context`` is an initialised rclpy context.
    """
    ctx = context
    probe = None
    try:
        procs = []
        if can_transport == 'hub':
            hub = start('sam-can-hub', '--port', '0', name='sam-can-hub')
            procs.append(hub)
            iface, url = 'remote', hub.wait_for_output(r'CAN hub on (ws://\S+/)', 30.0)[1]
        elif can_transport == 'udp_multicast':
            iface, url = 'udp_multicast', f'{UDP_GROUP}:{free_port(socket.SOCK_DGRAM)}'
        else:
            msg = f'can_transport {can_transport!r}: one of {", ".join(CAN_TRANSPORTS)}'
            raise ValueError(msg)
        sim = start('sam-sim', '--ros-args', '-p', f'can_interface:={iface}', '-p', f'can_channel:={url}',
                    '-p', f'rate_hz:={rate_hz}', *sim_args, name='sam-sim')
        sim.wait_for_output('sam-sim running', 60.0)
        drv = start('sam-winch-driver', '--ros-args', '-p', f'interface:={iface}', '-p', f'channel:={url}',
                    '-p', 'auto_enable:=true', '-p', f'sync_period_s:={1.0 / rate_hz}',
                    '-p', f'heartbeat_timeout_s:={heartbeat_timeout_s}', name='sam-winch-driver')
        drv.wait_for_output('drives enabled', 60.0)
        procs += [sim, drv]
        probe = SoakProbe(ctx, peak_speed=peak_speed)
        probe.spin_until(lambda: probe.last_lengths is not None and probe.sim_diag and probe.master_diag, 30.0,
                         'joint states and diagnostics')
        probe.start_motion()
        probe.spin_until(lambda: time.monotonic() - probe.t0 > 2.0, 10.0, 'ramp-in')
        cpu0 = {p.name: process_cpu_s(p.pid) for p in procs}
        m0 = dict(probe.master_diag)
        js0, t0 = probe.joint_states, time.monotonic()
        steps0 = float(probe.sim_diag.get('sim_time_s', 'nan')) * rate_hz
        pending = sorted(stalls)

        def window_over() -> bool:
            now = time.monotonic() - t0
            if pending and now >= pending[0][0]:
                _, length = pending.pop(0)
                os.kill(sim.pid, signal.SIGSTOP)
                try:
                    time.sleep(length)  # the stall itself (not a wait for a condition)
                finally:
                    os.kill(sim.pid, signal.SIGCONT)
            return now >= seconds or not (sim.alive() and drv.alive())
        probe.spin_until(window_over, seconds + 30.0, 'the soak window')
        wall = time.monotonic() - t0
        res = SoakResult(seconds=wall, faults=list(probe.faults), sim=dict(probe.sim_diag),
                         joint_state_rate_hz=(probe.joint_states - js0) / wall, max_length_error_m=probe.max_error,
                         length_span_m=probe.l_max - probe.l_min)
        res.sync_cycles = int(probe.master_diag['cycles']) - int(m0['cycles'])
        res.sync_late = int(probe.master_diag['late_cycles']) - int(m0['late_cycles'])
        res.cpu_percent = {p.name: 100.0 * (process_cpu_s(p.pid) - cpu0[p.name]) / wall for p in procs}
        steps = float(res.sim.get('sim_time_s', 'nan')) * rate_hz - steps0
        res.sim_cpu_per_step_us = 1e6 * res.cpu_percent['sam-sim'] / 100.0 * wall / steps if steps > 0 else math.nan
        res.sim_log = [ln for ln in sim.output().splitlines() if 'emulated drive' in ln or 'overrun' in ln][-12:]
        if not (sim.alive() and drv.alive()):
            res.faults.append('a process died')
        return res
    finally:
        if probe is not None:
            probe.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog='sam-soak', description=plain_text(__doc__.split('\n\n')[0]))
    ap.add_argument('--seconds', type=float, default=60.0, help='measured window [s] (default 60)')
    ap.add_argument('--rate', type=float, default=500.0, help='sim step rate = SYNC rate [Hz] (default 500)')
    ap.add_argument('--sim-arg', action='append', default=[], help='extra -p NAME:=VALUE for sam-sim')
    ap.add_argument('--can-transport', choices=CAN_TRANSPORTS, default='udp_multicast',
                    help="the CAN bus between the driver and the emulated drives: python-can's udp_multicast "
                         '(default) or hub (sam-can-hub)')
    ap.add_argument('--stall', action='append', default=[], metavar='AT:FOR',
                    help='stop the sim process (SIGSTOP) FOR seconds at AT seconds into the window')
    a = ap.parse_args(argv)
    sim_args: list[str] = []
    for kv in a.sim_arg:
        sim_args += ['-p', kv]
    import rclpy
    from rclpy.context import Context
    from sam_node.testing import EntryPointProcess, claim_ros_domain

    claim_ros_domain()
    procs: list[EntryPointProcess] = []
    ctx = Context()
    rclpy.init(args=[], context=ctx)  # not sys.argv: --sim-arg values look like ROS remaps
    with tempfile.TemporaryDirectory(prefix='sam-soak-') as d:
        def start(cmd: str, *args: str, name: str) -> EntryPointProcess:
            p = EntryPointProcess(cmd, args, log_dir=Path(d), name=name)
            procs.append(p)
            return p
        try:
            stalls = tuple(tuple(float(x) for x in st.split(':')) for st in a.stall)
            res = run(a.seconds, a.rate, start=start, context=ctx, sim_args=tuple(sim_args),
                      stalls=stalls, can_transport=a.can_transport)  # type: ignore[arg-type]
        finally:
            for p in reversed(procs):
                p.stop()
            rclpy.try_shutdown(context=ctx)
    for line in res.lines():
        print(line)
    return 1 if res.faults else 0


if __name__ == '__main__':
    sys.exit(main())
