"""The simulation-time graph's speed and CPU (docs/design.md §13 ``sim_time_loop_*``).

Starts the graph as ``make demo`` does on simulation time (``sam-sim`` in lockstep with the
emulated drives on a ``udp_multicast`` CAN bus, ``sam-winch-driver``, ``sam-admittance``,
``sam-wbc`` and ``sam-state-publisher`` on ``use_sim_time``; ``sam_bringup.graph``, 500 Hz,
normally scheduled), without the recorder, and holds the arm still for a measurement window of
wall time.

- ``sim_time_loop_rtf``: simulated time over wall time in the window (sam-sim's ground truth).
  The goal is the speed at which ``make demo`` (about 125 s of simulated time in its three
  runs) finishes in about five minutes.
- ``sim_time_loop_cpu_pct``: the CPU time of those five processes together over the window,
  % of one core; per process in ``per_process``.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def run(args) -> dict[str, dict]:
    from sam_node.realtime import process_cpu_s
    from sam_node.testing import claim_ros_domain
    from sam_bringup.graph import Graph, Monitor, RunConfig, start_closed_loop

    claim_ros_domain()
    window_s = 10.0 if getattr(args, 'quick', False) else 30.0
    monitor = Monitor()

    def sim_t() -> float:
        gt = monitor.get('sim/ground_truth')
        return gt.header.stamp.sec + gt.header.stamp.nanosec * 1e-9

    logs = Path(tempfile.mkdtemp(prefix='sam-bench-sim-time-'))
    try:
        with Graph(logs, say=lambda m: None) as g:
            procs = start_closed_loop(g, RunConfig('bench', record=False), None, monitor)
            time.sleep(2.0)  # after start-up (the enable sequence, the first references)
            pids = {name: p.pid for name, p in procs.items()}
            c0 = {k: process_cpu_s(pid) for k, pid in pids.items()}
            w0, t0 = time.monotonic(), sim_t()
            time.sleep(window_s)
            dead = g.dead()
            if dead:
                raise RuntimeError(f'{dead[0].name} died during the measurement:\n{dead[0].output()[-2000:]}')
            w1, t1 = time.monotonic(), sim_t()
            c1 = {k: process_cpu_s(pid) for k, pid in pids.items()}
    finally:
        monitor.close()
    wall = w1 - w0
    per = {k: round(100.0 * (c1[k] - c0[k]) / wall, 1) for k in pids}
    rtf = (t1 - t0) / wall
    note = (f'{window_s:.0f} s of wall time at 500 Hz, lockstep, every process normally scheduled, no recorder; '
            f'{t1 - t0:.2f} s simulated; load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs')
    return {
        'sim_time_loop_rtf': {'value': rtf, 'unit': 'x', 'goal': 0.5, 'better': 'higher', 'note': note},
        'sim_time_loop_cpu_pct': {'value': sum(per.values()), 'unit': '% of one core', 'goal': None,
                                  'better': 'lower', 'per_process': per, 'note': note},
    }
