"""The multi-process control loop's cycle times (docs/design.md §13 ``ros_loop_*``).

Starts the graph as ``make demo`` does (``sam-can-hub``, ``sam-sim`` real time with the emulated drives on
the hub, ``sam-winch-driver``, ``sam-admittance``, ``sam-wbc``, ``sam-record``; ``sam_bringup.graph``,
control and SYNC at 500 Hz, sam-wbc stepping once per joint state) and holds the arm still for a
measurement window. This process subscribes to ``/diagnostics`` only: taking every
``/sam/arm/effort_command`` here would make it a third reader of the loop's reliable command stream,
in a normally scheduled Python process, which measures mostly its own scheduling and adds a
delivery to sam-wbc's critical path. The plant counts instead (below).

``ros_loop_missed_pct`` is the plant's count (``sam-sim``'s ``/diagnostics``): simulator steps that had
no effort command newer than the one of the step before, out of all steps — the controller's missed
cycles as the arm sees them. ``ros_loop_cycle_*_ms`` are the plant's too: the wall-clock intervals
between the effort commands ``sam-sim`` received over the last 60 s (its ``command_interval_ms_*``),
read right after the window.

``ros_loop_cpu_pct`` is the CPU time of the five loop processes (sam-can-hub, sam-sim,
sam-winch-driver, sam-admittance, sam-wbc; not the recorder) over the window, % of one core,
with each process's share in ``per_process``.

All are measured twice: in the graph's default configuration (every process of the loop under
SCHED_FIFO 20 where this user may use it, else normally scheduled) and (``_normal_sched`` keys) with
every process normally scheduled. This process stays normally scheduled either way (its receive times
include its own delays; a 12th SCHED_FIFO consumer would also push the loop's CPUs towards the
kernel's real-time throttle, 95 % of each CPU).
"""

from __future__ import annotations

import os
import tempfile
import threading
import time
from pathlib import Path


HERE = Path(__file__).resolve().parent

RATE_HZ = 500.0


def run(args) -> dict[str, dict]:
    from sam_node.realtime import can_use_realtime

    out = _run(args, 20 if can_use_realtime() else 0)
    if can_use_realtime():
        out.update({f'{k}_normal_sched': v for k, v in _run(args, 0).items()})
    return out


def _run(args, prio: int) -> dict[str, dict]:
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from sam_node.realtime import process_cpu_s
    from sam_node.testing import claim_ros_domain
    from sam_bringup.graph import Graph, Monitor, RunConfig, start_closed_loop

    claim_ros_domain()
    window_s = 15.0 if getattr(args, 'quick', False) else 60.0
    lock = threading.Lock()
    monitor = Monitor()
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx)
    node = Node('bench_ros_loop', namespace='/sam', context=ctx)
    diag: dict[str, str] = {}

    def on_diag(msg) -> None:
        for st in msg.status:
            if st.name == 'sam_sim':
                with lock:
                    diag.update({kv.key: kv.value for kv in st.values})
    node.create_subscription(DiagnosticArray, '/diagnostics', on_diag, 10)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    stop = threading.Event()

    def spin_forever() -> None:
        while not stop.is_set():
            ex.spin_once(timeout_sec=0.05)

    spin = threading.Thread(target=spin_forever, daemon=True)
    spin.start()
    logs = Path(tempfile.mkdtemp(prefix='sam-bench-ros-loop-'))
    try:
        with Graph(logs, say=lambda m: None) as g:
            procs = start_closed_loop(g, RunConfig('bench', control_rate_hz=RATE_HZ, can_rate_hz=RATE_HZ,
                                                   realtime_priority=prio, sim_time=False), logs / 'bag', monitor)
            time.sleep(3.0)  # settle after start-up (the measured window starts after it)
            loop = {name: p.pid for name, p in procs.items() if name != 'record'}
            with lock:
                d0 = dict(diag)
            cpu0, w0 = {k: process_cpu_s(pid) for k, pid in loop.items()}, time.monotonic()
            t_end = time.monotonic() + window_s
            while time.monotonic() < t_end:
                dead = g.dead()
                if dead:
                    raise RuntimeError(f'{dead[0].name} died during the measurement:\n{dead[0].output()[-2000:]}')
                time.sleep(0.2)
            cpu1, w1 = {k: process_cpu_s(pid) for k, pid in loop.items()}, time.monotonic()
            time.sleep(1.5)  # the sim's next 1 Hz diagnostics
            with lock:
                d1 = dict(diag)
    finally:
        stop.set()
        spin.join(timeout=5)
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        monitor.close()
    if 'command_steps' not in d0 or 'command_steps' not in d1:
        raise RuntimeError('no sam-sim diagnostics received')
    steps = int(d1['command_steps']) - int(d0['command_steps'])
    plant_missed = int(d1['commands_missed']) - int(d0['commands_missed'])
    overruns = int(d1['overruns']) - int(d0['overruns'])
    period_ms = 1000.0 / RATE_HZ
    sched = f'every process SCHED_FIFO {prio}' if prio else 'normal scheduling'
    run = RunConfig('bench', sim_time=False)
    sched += (f', sam-winch-driver on CPU {run.resolved_driver_cpus() or "any"} with the CPU wake-up latency '
              f'held at {run.cpu_latency_us} us')
    if 'command_interval_ms_p99' not in d1:
        raise RuntimeError('sam-sim reported no command intervals')
    c50, c99, cmax = (float(d1[f'command_interval_ms_{k}']) for k in ('p50', 'p99', 'max'))
    note = (f'{window_s:.0f} s at {RATE_HZ:.0f} Hz, sam-wbc on each joint state, recording, {sched}: '
            f'sim {steps} steps, {plant_missed} without a fresh command, '
            f'{overruns} overruns; command interval as sam-sim receives them: median {c50:.3f} ms, p99 {c99:.2f} ms, '
            f'max {cmax:.1f} ms; load average {os.getloadavg()[0]:.1f}')
    per = {k: round(100.0 * (cpu1[k] - cpu0[k]) / (w1 - w0), 1) for k in loop}
    return {
        'ros_loop_cpu_pct': {'value': sum(per.values()), 'unit': '% of one core', 'goal': 100.0, 'better': 'lower',
                             'per_process': per, 'note': note},
        'ros_loop_cycle_median_ms': {'value': c50, 'unit': 'ms', 'goal': period_ms * 1.1, 'better': 'lower',
                                     'note': note},
        'ros_loop_cycle_p99_ms': {'value': c99, 'unit': 'ms', 'goal': 2 * period_ms, 'better': 'lower', 'note': note},
        'ros_loop_cycle_max_ms': {'value': cmax, 'unit': 'ms', 'goal': None, 'better': 'lower'},
        'ros_loop_missed_pct': {'value': 100.0 * plant_missed / max(steps, 1), 'unit': '%', 'goal': 1.0,
                                'better': 'lower', 'note': note},
    }
