"""sam-record inside the running graph, beside a busy loop per core (docs/design.md §13 ``recorder_in_graph_*``).

Starts the graph as ``make demo`` does (``sam_bringup.graph``, 500 Hz, with ``sam-record``) next to
a normally scheduled ``while True: pass`` on every core, holds the arm still for a 60 s window of
wall time, then counts: each node's ``/diagnostics`` say how many messages it sent per topic, the
bag's sequence numbers say which of them the recording holds (``sam_bags.completeness``, read
with ``mcap``).

- ``recorder_in_graph_loss_pct``: messages sent in the window and missing from the bag, over those
  sent, every topic under ``/sam`` together, on simulation time (the demo's graph). Goal 0.
- ``recorder_in_graph_loss_pct_real_time``: the same on the real-time graph (SCHED_FIFO where
  permitted, sam-record normally scheduled).
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent

TOPICS = ('/sam/arm/joint_states', '/sam/platform/imu', '/sam/sim/ground_truth', '/sam/arm/effort_command',
          '/sam/wbc/platform_force', '/sam/wbc/state', '/sam/platform/reference', '/sam/winch/command',
          '/sam/winch/joint_states', '/sam/winch/status')


def _one(sim_time: bool, window_s: float) -> tuple[float, dict, str]:
    from sam_bags.completeness import completeness, loss_pct
    from sam_node.testing import busy_loops
    from sam_bringup.graph import Graph, Monitor, RunConfig, start_closed_loop

    work = Path(tempfile.mkdtemp(prefix='sam-bench-recording-'))
    monitor = Monitor()
    try:
        with busy_loops(), Graph(work / 'logs', say=lambda m: None) as g:
            procs = start_closed_loop(g, RunConfig('bench', record=True, sim_time=sim_time), work / 'bag', monitor,
                                      timeout=300)
            t0 = time.monotonic()
            while time.monotonic() - t0 < window_s:
                dead = g.dead()
                if dead:
                    raise RuntimeError(f'{dead[0].name} died during the measurement:\n{dead[0].output()[-2000:]}')
                time.sleep(0.5)  # the window is wall time; the graph runs meanwhile
            sent = monitor.counted_window(TOPICS)
            # the loop first (reverse start order: the recorder after it), so that a recorder the
            # loaded machine has left behind gets the CPU to write what it took before it closes
            codes = g.stop_all()
            if codes.get('sam-record') != 0:
                msg = f'sam-record exited with {codes.get("sam-record")}:\n{procs["record"].output()[-2000:]}'
                raise RuntimeError(msg)
        report = completeness(work / 'bag', sent)
    finally:
        monitor.close()
        shutil.rmtree(work, ignore_errors=True)
    per = {t: {'sent': c.sent, 'missing': c.missing} for t, c in report.items()}
    note = (f'{window_s:.0f} s of wall time at 500 Hz, {"simulation time" if sim_time else "real time"}, a busy loop '
            f'on each of {os.cpu_count()} CPUs; {sum(c.sent for c in report.values())} messages sent')
    return loss_pct(report), per, note


def run(args) -> dict[str, dict]:
    from sam_node.testing import claim_ros_domain

    claim_ros_domain()
    window_s = 15.0 if getattr(args, 'quick', False) else 60.0
    out = {}
    for sim_time, key in ((True, 'recorder_in_graph_loss_pct'), (False, 'recorder_in_graph_loss_pct_real_time')):
        pct, per, note = _one(sim_time, window_s)
        out[key] = {'value': pct, 'unit': '%', 'goal': 0.0, 'better': 'lower', 'per_topic': per, 'note': note}
    return out


if __name__ == '__main__':
    import argparse
    import json

    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--quick', action='store_true')
    print(json.dumps(run(ap.parse_args()), indent=2))
