"""Does the live view load the control loop? The real-time graph's missed cycles with the viewer on
and off, in alternating windows of one run (docs/design.md §13 ``viewer_*``).

The graph is ``bench_ros_loop``'s: ``make demo``'s processes on the wall clock at 500 Hz, sam-wbc
stepping once per joint state, the recorder running, every loop process under SCHED_FIFO 20 where
this user may use it. "Viewer on" is what a user starts to look at the robot live:
``sam-state-publisher`` and ``sam-foxglove`` (normally scheduled, as they would be started from a
terminal) and a Foxglove WebSocket client in this process subscribed to every channel the server
advertises (it counts what it receives, so a window in which the view sent nothing fails the run).
"Viewer off" is the same graph with those two processes ended. The windows alternate (off, on, off,
on, ...), each after a settling time, so that the machine's slow drifts fall on both.

Figures:

- ``viewer_loop_missed_pct_on`` / ``_off``: the plant's missed cycles (``sam-sim``'s ``/diagnostics``:
  steps without an effort command newer than the step before's), over all windows of each kind.
- ``viewer_loop_missed_delta_pct``: on minus off. Its goal is the noise of the measurement in the
  same run: the largest difference between two "off" windows (at least 0.1 %). Within it, the view
  is indistinguishable from the loop's own variation.
- ``viewer_cpu_pct``: the two viewer processes' CPU while on, % of one core (``per_process``).
- ``viewer_loop_cpu_pct_on`` / ``_off``: the loop processes' CPU (their writers deliver to the
  viewer's readers too).
"""

from __future__ import annotations

import json
import os
import socket
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

RATE_HZ = 500.0
#: the plot and scene channels a viewer needs (under the graph's namespace)
NEEDED = ('/sam/foxglove/scene', '/sam/foxglove/com', '/sam/foxglove/tilt', '/sam/tf', '/sam/winch/status')


class ViewerClient:
    """A viewer stand-in: :class:`sam_viz.foxglove_client.FoxgloveClient` in a thread, subscribed to
    every channel the server advertises, decoding and counting what it receives."""

    def __init__(self, port: int) -> None:
        from sam_viz.foxglove_client import FoxgloveClient

        self.client = FoxgloveClient(port, open_timeout=30.0)
        self.counts: Counter[str] = Counter()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, name='viewer-client', daemon=True)
        self._thread.start()

    def _read(self) -> None:
        from websockets.exceptions import ConnectionClosed

        c = self.client
        while not self._stop.is_set():
            try:
                c.poll(timeout=0.1)
                subscribed = set(c.subscriptions.values())
                new = sorted(ch['topic'] for i, ch in c.channels.items() if i not in subscribed)
                if new:
                    c.subscribe(new)
            except ConnectionClosed:
                return
            with self._lock:
                for topic, msgs in c.messages.items():
                    self.counts[topic] += len(msgs)
                    msgs.clear()  # counted: a long window keeps no decoded message

    def snapshot(self) -> Counter[str]:
        with self._lock:
            return Counter(self.counts)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self.client.close()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


def run(args) -> dict[str, dict]:
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    from sam_bringup.graph import Graph, Monitor, RunConfig, start_closed_loop
    from sam_node.realtime import can_use_realtime, process_cpu_s
    from sam_node.testing import claim_ros_domain

    quick = getattr(args, 'quick', False)
    pairs, window_s, settle_s = (2, 8.0, 3.0) if quick else (3, 20.0, 3.0)
    prio = 20 if can_use_realtime() else 0
    claim_ros_domain()
    lock = threading.Lock()
    diag: dict[str, str] = {}
    diag_n = [0]
    monitor = Monitor()
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx)
    node = Node('bench_viewer', namespace='/sam', context=ctx)

    def on_diag(msg) -> None:
        for st in msg.status:
            if st.name == 'sam_sim':
                with lock:
                    diag.update({kv.key: kv.value for kv in st.values})
                    diag_n[0] += 1
    node.create_subscription(DiagnosticArray, '/diagnostics', on_diag, 10)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    stop = threading.Event()

    def spin_forever() -> None:
        while not stop.is_set():
            ex.spin_once(timeout_sec=0.05)

    spin = threading.Thread(target=spin_forever, daemon=True)
    spin.start()

    def fresh_diag(timeout: float = 5.0) -> dict[str, str]:
        """sam-sim's next 1 Hz report (its counters at that moment)."""
        with lock:
            n0 = diag_n[0]
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with lock:
                if diag_n[0] > n0:
                    return dict(diag)
            time.sleep(0.02)
        raise RuntimeError(f'no sam-sim diagnostics within {timeout:.0f} s')

    windows: list[dict] = []
    loop: dict[str, int] = {}
    logs = Path(tempfile.mkdtemp(prefix='sam-bench-viewer-'))
    try:
        with Graph(logs, say=lambda m: None) as g:
            procs = start_closed_loop(g, RunConfig('bench', control_rate_hz=RATE_HZ, can_rate_hz=RATE_HZ,
                                                   realtime_priority=prio, sim_time=False), logs / 'bag', monitor)
            loop = {name: p.pid for name, p in procs.items() if name != 'record'}
            time.sleep(settle_s)
            for i in range(2 * pairs):
                on = i % 2 == 1
                viewer, client = {}, None
                if on:
                    port = _free_port()
                    viewer['sam-state-publisher'] = g.start('sam-state-publisher', name='sam-state-publisher',
                                                            ready='sam-state-publisher:', timeout=120.0,
                                                            realtime_priority=0)
                    viewer['sam-foxglove'] = g.start('sam-foxglove', '--ros-args', '-p', f'port:={port}',
                                                     name='sam-foxglove', ready='Foxglove WebSocket server on', timeout=120.0,
                                                     realtime_priority=0)
                    client = ViewerClient(port)
                time.sleep(settle_s)
                d0 = fresh_diag()
                c0 = client.snapshot() if client else Counter()
                cpu0 = {k: process_cpu_s(pid) for k, pid in loop.items()}
                vcpu0 = {k: process_cpu_s(p.pid) for k, p in viewer.items()}
                w0 = time.monotonic()
                while time.monotonic() < w0 + window_s:
                    dead = g.dead()
                    if dead:
                        raise RuntimeError(f'{dead[0].name} died during the measurement:\n{dead[0].output()[-2000:]}')
                    time.sleep(0.2)
                d1 = fresh_diag()
                w1 = time.monotonic()
                cpu1 = {k: process_cpu_s(pid) for k, pid in loop.items()}
                vcpu1 = {k: process_cpu_s(p.pid) for k, p in viewer.items()}
                received = (client.snapshot() - c0) if client else Counter()
                steps = int(d1['command_steps']) - int(d0['command_steps'])
                missed = int(d1['commands_missed']) - int(d0['commands_missed'])
                windows.append({
                    'viewer': on, 'steps': steps, 'missed': missed,
                    'missed_pct': 100.0 * missed / max(steps, 1),
                    'loop_cpu_pct': sum(100.0 * (cpu1[k] - cpu0[k]) / (w1 - w0) for k in loop),
                    'viewer_cpu_pct': {k: 100.0 * (vcpu1[k] - vcpu0[k]) / (w1 - w0) for k in viewer},
                    'received_per_s': {k: v / (w1 - w0) for k, v in received.items()},
                })
                print(f'  window {i + 1}/{2 * pairs} viewer {"on " if on else "off"}: {missed} of {steps} steps '
                      f'missed ({windows[-1]["missed_pct"]:.2f} %)', flush=True)
                if on:
                    lacking = [t for t in NEEDED if received[t] == 0]
                    client.close()
                    for p in reversed(list(viewer.values())):
                        g.stop(p)
                    if lacking:
                        raise RuntimeError(f'the viewer client received nothing on {lacking} in a window')
    finally:
        stop.set()
        spin.join(timeout=5)
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        monitor.close()

    def pooled(on: bool) -> float:
        ws = [w for w in windows if w['viewer'] == on]
        return 100.0 * sum(w['missed'] for w in ws) / max(sum(w['steps'] for w in ws), 1)

    def mean(on: bool, key: str) -> float:
        ws = [w for w in windows if w['viewer'] == on]
        return sum(w[key] for w in ws) / len(ws)

    off_pcts = [w['missed_pct'] for w in windows if not w['viewer']]
    noise = max(max(off_pcts) - min(off_pcts), 0.1)
    on_pct, off_pct = pooled(True), pooled(False)
    per_viewer: dict[str, float] = {}
    for w in windows:
        for k, v in w['viewer_cpu_pct'].items():
            per_viewer[k] = per_viewer.get(k, 0.0) + v / pairs
    rates = Counter()
    for w in windows:
        rates.update(w['received_per_s'])
    rates = {k: round(v / pairs, 1) for k, v in sorted(rates.items())}
    sched = f'every loop process SCHED_FIFO {prio}' if prio else 'normal scheduling'
    note = (f'{2 * pairs} alternating windows of {window_s:.0f} s (off first, {settle_s:.0f} s settling after each '
            f'change) at {RATE_HZ:.0f} Hz, recording, {sched}, the viewer normally scheduled with a WebSocket client '
            f'subscribed to every channel; missed % per window: '
            + ', '.join(f'{"on" if w["viewer"] else "off"} {w["missed_pct"]:.2f}' for w in windows)
            + f'; load average {os.getloadavg()[0]:.1f}')
    return {
        'viewer_loop_missed_pct_on': {'value': on_pct, 'unit': '%', 'goal': None, 'better': 'lower', 'note': note},
        'viewer_loop_missed_pct_off': {'value': off_pct, 'unit': '%', 'goal': None, 'better': 'lower', 'note': note},
        'viewer_loop_missed_delta_pct': {
            'value': on_pct - off_pct, 'unit': '%', 'goal': round(noise, 3), 'better': 'lower',
            'note': 'viewer on minus off; the goal is the noise of the same run: the largest difference between two '
                    'windows with the viewer off (at least 0.1 %)'},
        'viewer_cpu_pct': {'value': sum(per_viewer.values()), 'unit': '% of one core', 'goal': None, 'better': 'lower',
                           'per_process': {k: round(v, 1) for k, v in per_viewer.items()},
                           'note': f'the client received per second: {rates}'},
        'viewer_loop_cpu_pct_on': {'value': mean(True, 'loop_cpu_pct'), 'unit': '% of one core', 'goal': None,
                                   'better': 'lower', 'note': f'the loop processes ({", ".join(sorted(loop))}), viewer on'},
        'viewer_loop_cpu_pct_off': {'value': mean(False, 'loop_cpu_pct'), 'unit': '% of one core', 'goal': None,
                                    'better': 'lower', 'note': f'the loop processes ({", ".join(sorted(loop))}), viewer off'},
    }


if __name__ == '__main__':
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--quick', action='store_true', help='2 pairs of 8-s windows instead of 3 of 20 s')
    for k, v in run(ap.parse_args()).items():
        print(k, json.dumps(v))
