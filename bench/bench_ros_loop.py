"""The multi-process control loop on the wall clock: missed cycles, CPU, and the highest rate (docs/design.md §13 ``ros_loop_*``).

Starts the graph as ``make demo`` does (``sam-sim`` real time with the emulated drives,
``sam-winch-driver``, ``sam-admittance``, ``sam-wbc``, ``sam-record``; ``sam_bringup.graph``,
control and SYNC at the same rate, sam-wbc stepping once per joint state) and holds the arm still
for a measurement window, **with a normally scheduled busy loop on each core beside it** (what
else runs on the robot's computer). This process subscribes to ``/diagnostics`` only: taking
every ``/sam/arm/effort_command`` here would make it a third reader of the loop's reliable command
stream, in a normally scheduled Python process, which measures mostly its own scheduling and adds
a delivery to sam-wbc's critical path. The plant counts instead (below).

``ros_loop_missed_pct`` is the plant's count (``sam-sim``'s ``/diagnostics``): simulator steps that had
no effort command newer than the one of the step before, out of all steps — the controller's missed
cycles as the arm sees them. ``ros_loop_cycle_*_ms`` are the plant's too: the wall-clock intervals
between the effort commands ``sam-sim`` received over the last 60 s (its ``command_interval_ms_*``),
read right after the window.

``ros_loop_sync_kept_pct`` is the driver's count: the SYNCs ``sam-winch-driver`` sent per second of
wall time (its ``cycles`` on ``/diagnostics``, between the reports around the window), over the SYNC
rate. The plant steps on the SYNCs, so slots the driver drops slow the whole loop down, which the
missed-cycle count does not show.

``ros_loop_cpu_pct`` is the CPU time of the loop's processes (sam-sim, sam-winch-driver,
sam-admittance, sam-wbc, and sam-can-hub where the bus is the hub; not the recorder) over the
window, % of one core, with each process's share in ``per_process`` and, in its ``table``, what
each process does per control cycle: its CPU per cycle, the ROS messages it publishes and takes
per cycle (the nodes' own sent counts on ``/diagnostics``, each topic's subscribers from the ROS
graph) and the CAN frames it sends and takes per cycle (from the driver's PDO configuration).

Runs, each a fresh graph (every loop process SCHED_FIFO 20 where this user may use it, else
normally scheduled):

- 500 Hz on the graph's CAN transport (``udp_multicast``): the unsuffixed keys;
- 500 Hz on ``sam-can-hub``: ``_hub`` (the other transport between processes, measured
  against);
- 500 Hz with every process normally scheduled: ``_normal_sched`` (where SCHED_FIFO is allowed);
- the rate sweep :data:`SWEEP_HZ` (shorter windows): ``ros_loop_max_rate_hz``, the highest rate
  with fewer than 1 % missed cycles and at least 99 % of its SYNCs sent, each rate's figures in
  its note. A rate is tried only while the one below it met the bar.

This process stays normally scheduled (its receive times include its own delays; a further
SCHED_FIFO consumer would also push the loop's CPUs towards the kernel's real-time throttle, 95 %
of each CPU).
"""

from __future__ import annotations

import os
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent

RATE_HZ = 500.0
#: the rates ros_loop_max_rate_hz tries, in order [Hz]
SWEEP_HZ = (500.0, 625.0, 800.0, 1000.0)  # periods 0x60C2 encodes: 2, 1.6, 1.25, 1 ms
#: missed cycles below which a rate counts as reached [%]
MAX_RATE_MISSED_PCT = 1.0
#: and the share of its SYNCs the driver must send for it to count [%]
MIN_RATE_SYNC_KEPT_PCT = 99.0
#: the loop's nodes, by the graph's process names
NODE_OF = {'sim': 'sam_sim', 'driver': 'sam_winch_driver', 'admittance': 'sam_admittance', 'wbc': 'sam_wbc',
           'record': 'sam_record'}


def run(args) -> dict[str, dict]:
    from sam_node.realtime import can_use_realtime
    from sam_node.testing import busy_loops

    quick = getattr(args, 'quick', False)
    window = 15.0 if quick else 60.0
    prio = 20 if can_use_realtime() else 0
    out: dict[str, dict] = {}
    with busy_loops() as busy:
        load = f'{len(busy)} normally scheduled busy loops beside it'
        main = _run(prio, 'udp_multicast', RATE_HZ, window)
        out.update(_figures(main, load, breakdown=True))
        out.update({f'{k}_hub': v for k, v in _figures(_run(prio, 'hub', RATE_HZ, window), load).items()
                    if k in ('ros_loop_cpu_pct', 'ros_loop_missed_pct', 'ros_loop_cycle_p99_ms',
                             'ros_loop_sync_kept_pct')})
        if prio:
            out.update({f'{k}_normal_sched': v for k, v in
                        _figures(_run(0, 'udp_multicast', RATE_HZ, window), load).items()})
        out['ros_loop_max_rate_hz'] = _sweep(prio, main, 10.0 if quick else 20.0, load)
    out['ros_loop_host_reference_ms'] = {
        'value': main['reference_ms'], 'unit': 'ms', 'goal': None, 'better': 'lower',
        'note': ('CPU time of a fixed piece of Python and numpy work (bench_ros_loop.host_reference_ms), '
                 'measured before and after the main run: the CPU figures of the run scale with it')}
    return out


def _sweep(prio: int, at_500: dict[str, Any], window: float, load: str) -> dict:
    """The highest rate of SWEEP_HZ with fewer than MAX_RATE_MISSED_PCT missed cycles."""
    tried: list[str] = []
    best = 0.0
    limit = ''
    for rate in SWEEP_HZ:
        r = at_500 if rate == RATE_HZ else _run(prio, 'udp_multicast', rate, window)
        missed, kept = r['missed_pct'], r['sync_kept_pct']
        tried.append(f'{rate:g} Hz: {missed:.2f} % missed, {kept:.1f} % of the SYNCs sent, {r["cpu_total"]:.0f} % '
                     f'CPU ({", ".join(f"{k} {v:.0f}" for k, v in sorted(r["per"].items()))})')
        if missed >= MAX_RATE_MISSED_PCT or kept < MIN_RATE_SYNC_KEPT_PCT:
            limit = (f'{rate:g} Hz missed {missed:.2f} % of its cycles and sent {kept:.1f} % of its SYNCs with '
                     f'the loop at {r["cpu_total"]:.0f} % of one core')
            break
        best = rate
    return {'value': best, 'unit': 'Hz', 'goal': 1000.0, 'better': 'higher',
            'note': (f'the highest of {", ".join(f"{r:g}" for r in SWEEP_HZ)} Hz with < {MAX_RATE_MISSED_PCT:g} % '
                     f'missed cycles and >= {MIN_RATE_SYNC_KEPT_PCT:g} % of the SYNCs sent, {window:.0f} s per rate '
                     f'(500 Hz: the main run, {at_500["window_s"]:.0f} s), '
                     f'{at_500["sched"]}, {load}; ' + '; '.join(tried)
                     + (f'; what limits the next step: {limit}' if limit else ''))}


def _figures(r: dict[str, Any], load: str, *, breakdown: bool = False) -> dict[str, dict]:
    period_ms = 1000.0 / r['rate_hz']
    note = (f'{r["window_s"]:.0f} s at {r["rate_hz"]:.0f} Hz, CAN on {r["transport"]}, sam-wbc on each joint state, '
            f'recording, {r["sched"]}, {load}: sim {r["steps"]} steps, {r["missed"]} without a fresh command, '
            f'{r["overruns"]} overruns; command interval as sam-sim receives them: median {r["c50"]:.3f} ms, '
            f'p99 {r["c99"]:.2f} ms, max {r["cmax"]:.1f} ms; load average {r["loadavg"]:.1f}; host reference '
            f'{r["reference_ms"]:.0f} ms (`ros_loop_host_reference_ms`, measured with this run)')
    cpu = {'value': r['cpu_total'], 'unit': '% of one core', 'goal': 100.0, 'better': 'lower',
           'per_process': r['per'], 'note': note}
    if breakdown:
        cpu['table'] = _breakdown_table(r)
    return {
        'ros_loop_cpu_pct': cpu,
        'ros_loop_cycle_median_ms': {'value': r['c50'], 'unit': 'ms', 'goal': period_ms * 1.1, 'better': 'lower',
                                     'note': note},
        'ros_loop_cycle_p99_ms': {'value': r['c99'], 'unit': 'ms', 'goal': 2 * period_ms, 'better': 'lower',
                                  'note': note},
        'ros_loop_cycle_max_ms': {'value': r['cmax'], 'unit': 'ms', 'goal': None, 'better': 'lower'},
        'ros_loop_missed_pct': {'value': r['missed_pct'], 'unit': '%', 'goal': 0.5, 'better': 'lower', 'note': note},
        'ros_loop_sync_kept_pct': {
            'value': r['sync_kept_pct'], 'unit': '%', 'goal': 99.0, 'better': 'higher',
            'note': (f'{r["syncs"]} SYNCs sent by sam-winch-driver in {r["sync_span_s"]:.1f} s of wall time '
                     f'(between its two cycle counts on /diagnostics around the window) at '
                     f'{r["rate_hz"]:.0f} Hz; {r["sched"]}, {load}')},
    }


def _breakdown_table(r: dict[str, Any]) -> dict:
    rows = []
    for proc in sorted(r['per']):
        pub, sub = r['msgs'].get(proc, ({}, {}))
        tx, rx = r['frames'].get(proc, (0.0, 0.0))
        cpu_us = r['per'][proc] / 100.0 * 1e6 / r['rate_hz']
        rows.append([proc, f'{cpu_us:.0f}', f'{sum(pub.values()):.2f}', f'{sum(sub.values()):.2f}',
                     f'{tx:.2f}', f'{rx:.2f}',
                     ', '.join(f'{t} {n:.2f}' for t, n in sorted(pub.items()) if n > 0.005) or '—',
                     ', '.join(f'{t} {n:.2f}' for t, n in sorted(sub.items()) if n > 0.005) or '—'])
    return {'title': (f'Per control cycle at {r["rate_hz"]:.0f} Hz, CAN on {r["transport"]} (the run of '
                      '`ros_loop_cpu_pct`): CPU, ROS messages and CAN frames of each loop process'),
            'columns': ['process', 'CPU [µs/cycle]', 'ROS msgs published', 'ROS msgs taken', 'CAN frames sent',
                        'CAN frames taken', 'published, per topic', 'taken, per topic'],
            'rows': rows}


def _can_frames(rate_hz: float, transport: str) -> dict[str, tuple[float, float]]:
    """CAN frames sent and taken per control cycle by each process, from the driver's configuration:
    SYNC + one RPDO per drive every cycle, the master's heartbeat; per drive TPDO1 every SYNC,
    TPDO2 every ``tpdo2_divider``-th, its heartbeat."""
    from sam_description import load_config
    from sam_winch_driver.config import DriverConfig

    d = DriverConfig.from_sam_config(load_config(), sync_period_s=1.0 / rate_hz)
    n = len(d.node_ids)
    hb = 1.0 / (d.heartbeat_period_s * rate_hz)
    master = 1 + n + hb
    drives = n * (1 + 1 / d.tpdo2_divider + hb)
    out = {'driver': (master, drives), 'sim': (drives, master)}
    if transport == 'hub':  # every frame in, and out to the other client
        out['hub'] = (master + drives, master + drives)
    return out


def host_reference_ms() -> float:
    """CPU time of a fixed piece of Python and numpy work [ms], the median of five: how fast this
    host runs the kind of code the loop runs, measured in the same run as the loop's figures (the
    same machine's CPU figures differ from one hour to the next with its host's load)."""
    import numpy as np

    a = np.arange(49.0).reshape(7, 7)
    times = []
    for _ in range(5):
        c0 = time.thread_time()
        acc = 0.0
        for i in range(20000):
            acc += float((a @ a[0])[i % 7]) * 1e-9 + (i % 13)
        times.append(1e3 * (time.thread_time() - c0))
    return sorted(times)[2]


def _run(prio: int, transport: str, rate_hz: float, window_s: float) -> dict[str, Any]:
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from sam_node.realtime import process_cpu_s
    from sam_node.sent import parse_sent
    from sam_node.testing import claim_ros_domain
    from sam_bringup.graph import Graph, Monitor, RunConfig, start_closed_loop

    claim_ros_domain()
    reference_ms = host_reference_ms()
    lock = threading.Lock()
    monitor = Monitor()
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx)
    node = Node('bench_ros_loop', namespace='/sam', context=ctx)
    diag: dict[str, dict[str, Any]] = {}

    def on_diag(msg) -> None:
        # a node's statuses are named '<node>' or '<node>: <what>' (the driver has one per drive too);
        # '_arrived' is when the node's report came, in the same snapshot as its counts
        by_node: dict[str, dict[str, Any]] = {}
        for st in msg.status:
            by_node.setdefault(st.name.split(':')[0], {}).update({kv.key: kv.value for kv in st.values})
        arrived = time.monotonic()
        for values in by_node.values():
            values['_arrived'] = arrived
        with lock:
            diag.update(by_node)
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
    run = RunConfig('bench', control_rate_hz=rate_hz, can_rate_hz=rate_hz, realtime_priority=prio, sim_time=False,
                    can_transport=transport)
    try:
        with Graph(logs, say=lambda m: None) as g:
            procs = start_closed_loop(g, run, logs / 'bag', monitor)
            time.sleep(3.0)  # settle after start-up (the measured window starts after it)
            loop = {name: p.pid for name, p in procs.items() if name != 'record'}
            with lock:
                d0 = {k: dict(v) for k, v in diag.items()}
            cpu0, w0 = {k: process_cpu_s(pid) for k, pid in loop.items()}, time.monotonic()
            t_end = time.monotonic() + window_s
            while time.monotonic() < t_end:
                dead = g.dead()
                if dead:
                    raise RuntimeError(f'{dead[0].name} died during the measurement:\n{dead[0].output()[-2000:]}')
                time.sleep(0.2)
            cpu1, w1 = {k: process_cpu_s(pid) for k, pid in loop.items()}, time.monotonic()
            subscribers = _subscribers(node)
            time.sleep(1.5)  # every node's next 1 Hz diagnostics
            with lock:
                d1 = {k: dict(v) for k, v in diag.items()}
    finally:
        stop.set()
        spin.join(timeout=5)
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        monitor.close()
    s0, s1 = d0.get('sam_sim', {}), d1.get('sam_sim', {})
    if 'command_steps' not in s0 or 'command_steps' not in s1 or 'command_interval_ms_p99' not in s1:
        raise RuntimeError('no sam-sim diagnostics received')
    steps = int(s1['command_steps']) - int(s0['command_steps'])
    # the SYNCs the driver sent per second of wall time, over the span between its two reports
    # (the plant steps on the SYNCs: when the driver drops slots, the whole loop runs slower, which
    # the plant's missed-cycle count does not show)
    v0, v1 = d0.get('sam_winch_driver', {}), d1.get('sam_winch_driver', {})
    if 'cycles' not in v0 or 'cycles' not in v1 or v1['_arrived'] <= v0['_arrived']:
        raise RuntimeError('no sam-winch-driver cycle counts on /diagnostics around the window')
    sync_span = v1['_arrived'] - v0['_arrived']
    syncs = int(v1['cycles']) - int(v0['cycles'])
    missed = int(s1['commands_missed']) - int(s0['commands_missed'])
    sched = f'every loop process SCHED_FIFO {prio}' if prio else 'normal scheduling'
    sched += (f', sam-winch-driver on CPU {run.resolved_driver_cpus() or "any"} with the CPU wake-up latency '
              f'held at {run.cpu_latency_us} us')
    # messages per cycle: each node's sent counts (the diagnostics just before and after the window
    # span a little more than the window; the ratio to the plant's steps over the same span holds)
    sent: dict[str, float] = {}
    for name in NODE_OF.values():
        a, b = parse_sent(d0.get(name, {})), parse_sent(d1.get(name, {}))
        for topic, n in b.items():
            sent[topic] = sent.get(topic, 0.0) + (n - a.get(topic, 0)) / max(steps, 1)
    publisher_of = {t: name for name in NODE_OF.values() for t in parse_sent(d1.get(name, {}))}
    msgs: dict[str, tuple[dict[str, float], dict[str, float]]] = {}
    for proc, name in NODE_OF.items():
        pub = {t.removeprefix('/sam/'): n for t, n in sent.items() if publisher_of.get(t) == name}
        sub = {t.removeprefix('/sam/'): n for t, n in sent.items() if name in subscribers.get(t, ())}
        msgs[proc] = (pub, sub)
    return {
        'rate_hz': rate_hz, 'transport': 'sam-can-hub' if transport == 'hub' else 'udp_multicast',
        'window_s': window_s, 'sched': sched, 'steps': steps, 'missed': missed,
        'missed_pct': 100.0 * missed / max(steps, 1),
        'syncs': syncs, 'sync_span_s': sync_span, 'sync_kept_pct': 100.0 * syncs / (rate_hz * sync_span),
        'overruns': int(s1['overruns']) - int(s0['overruns']),
        'c50': float(s1['command_interval_ms_p50']), 'c99': float(s1['command_interval_ms_p99']),
        'cmax': float(s1['command_interval_ms_max']), 'loadavg': os.getloadavg()[0],
        'per': {k: round(100.0 * (cpu1[k] - cpu0[k]) / (w1 - w0), 1) for k in loop},
        'cpu_total': round(sum(100.0 * (cpu1[k] - cpu0[k]) / (w1 - w0) for k in loop), 1),
        'msgs': msgs, 'frames': _can_frames(rate_hz, transport),
        'reference_ms': min(reference_ms, host_reference_ms()),
    }


def _subscribers(node) -> dict[str, set[str]]:
    """Every topic of the graph -> the names of the nodes that subscribe to it."""
    return {topic: {i.node_name for i in node.get_subscriptions_info_by_topic(topic)}
            for topic, _ in node.get_topic_names_and_types()}
