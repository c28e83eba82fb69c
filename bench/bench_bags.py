"""Bag tools: recorder throughput with zero loss and its CPU share; 10-minute bag analysis; FK rate.

- ``recorder_msgs_per_s``: ``sam-record`` (a real process) records 5 topics of 7-joint
  JointState published by this process at stepped rates (1, 2, 4, 8 kHz per topic, 3 s each);
  the figure is the highest total rate at which the bag held every message (checked per step
  from the bag). The publisher is Python too: if it cannot reach a step's rate, the step's
  achieved rate is what counts (noted).
- ``recorder_cpu_pct_1khz_5topics``: the recorder's CPU time over the 1 kHz x 5-topic step
  divided by its wall time [% of one core].
- ``analyze_10min_bag_s``: ``sam-analyze`` end to end (read, FK, COM, tilt, metrics, two PNG
  figures) on a generated 10-minute, 1 kHz, 6-topic bag (zstd chunks).
- ``analyze_fk_samples_per_s``: the FK of that bag's 600k cable-length samples.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

STEP_RATES_HZ = (1000, 2000, 4000, 8000)
STEP_S = 3.0
N_TOPICS = 5


def _entry(name: str) -> Path:
    base = Path(sys.executable).parent
    for p in (base / name, base.parent / 'lib' / 'sam_bags' / name):
        if p.exists():
            return p
    msg = f'{name} is not installed (make setup)'
    raise FileNotFoundError(msg)


def _recorder(tmp: Path, quick: bool) -> dict[str, dict]:
    import rclpy
    from rclpy.context import Context
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sam_bags.reader import Bag
    from sam_bags.cdr import decode_fields
    from sam_bags.msgdefs import typestore_from_definition
    from sam_node.realtime import process_cpu_s
    from sam_node.testing import claim_ros_domain, wait_for
    from sensor_msgs.msg import JointState

    claim_ros_domain()  # private domain, inherited by the recorder process
    rates = STEP_RATES_HZ[:2] if quick else STEP_RATES_HZ
    out = tmp / 'rec'
    log = (tmp / 'rec.log').open('w')
    proc = subprocess.Popen([str(_entry('sam-record')), '-o', str(out), '--status-interval', '0.5',
                             '--discovery-interval', '0.2'], stdout=log, stderr=subprocess.STDOUT)
    ctx = Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node('bench_bags_pub', context=ctx)
    published = []
    cpu_1khz = float('nan')
    achieved = []
    try:
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        pubs = [node.create_publisher(JointState, f'/sam/bench/joint_states_{i}', qos) for i in range(N_TOPICS)]
        wait_for(lambda: all(p.get_subscription_count() > 0 for p in pubs), 60, message='recorder subscriptions')
        time.sleep(0.5)  # let the recorder's side of the match settle as well
        msg = JointState(name=[f'lwr_joint_{j}' for j in range(1, 8)], position=[0.1] * 7, velocity=[0.0] * 7,
                         effort=[0.0] * 7)
        for step, rate in enumerate(rates):
            n = int(rate * STEP_S)
            msg.header.stamp.sec = step
            cpu0, t0 = process_cpu_s(proc.pid), time.monotonic()
            period = 1.0 / rate
            for k in range(n):
                dt = t0 + k * period - time.monotonic()
                if dt > 0.0005:
                    time.sleep(dt)
                msg.header.stamp.nanosec = k
                for p in pubs:
                    p.publish(msg)
            wall = time.monotonic() - t0
            if step == 0:
                cpu_1khz = 100.0 * (process_cpu_s(proc.pid) - cpu0) / wall
            published.append(n)
            achieved.append(N_TOPICS * n / wall)
            time.sleep(1.5)  # drain before the next step
        total = N_TOPICS * sum(published)

        def written() -> bool:
            m = re.findall(r'\| (\d+) msgs \(', (tmp / 'rec.log').read_text())
            return bool(m) and int(m[-1]) >= total

        try:
            wait_for(written, 60, interval=0.2, message='the recorder to write everything')
        except TimeoutError:
            pass  # loss: measured from the bag below
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        log.close()
    bag = Bag.open(out)
    counts = np.zeros(len(published), dtype=int)
    for t, info in bag.topics.items():
        cols = bag.read_raw([t])[t]
        ts = typestore_from_definition(info.msgtype, info.schema_text)
        sec = decode_fields(ts, info.msgtype, cols.payload, ['header.stamp.sec'])['header.stamp.sec']
        counts += np.bincount(sec, minlength=len(published))[:len(published)]
    best, notes = 0.0, []
    for step, rate in enumerate(rates):
        expected = N_TOPICS * published[step]
        ok = counts[step] == expected
        limited = achieved[step] < 0.9 * N_TOPICS * rate
        notes.append(f'{N_TOPICS}x{rate} Hz: achieved {achieved[step]:.0f} msg/s, {counts[step]}/{expected} recorded'
                     f'{" (publisher-limited)" if limited else ""}')
        if not ok:
            break
        best = max(best, achieved[step])
    return {
        'recorder_msgs_per_s': {'value': best, 'unit': 'msg/s', 'goal': float(N_TOPICS * 1000), 'better': 'higher',
                                'note': 'highest stepped rate with zero loss; ' + '; '.join(notes)},
        'recorder_cpu_pct_1khz_5topics': {'value': cpu_1khz, 'unit': '% core', 'goal': 50.0, 'better': 'lower',
                                          'note': 'sam-record process CPU during 5 topics x 1 kHz (JointState, 7 joints)'},
    }


def _analyze(tmp: Path, quick: bool) -> dict[str, dict]:
    from sam_bags.cli.analyze import analyze_command
    from sam_bags.synthetic import write_synthetic_run

    from sam_description import Rigging

    minutes = 1.0 if quick else 10.0
    bag = tmp / 'ten_minutes'
    t0 = time.perf_counter()
    truth = write_synthetic_run(bag, duration_s=60.0 * minutes, rate_hz=1000.0, compression='zstd')
    gen_s = time.perf_counter() - t0
    size_mb = sum(f.stat().st_size for f in bag.iterdir()) / 1e6
    devnull = open(os.devnull, 'w')  # noqa: SIM115 - the table is not part of the figure
    stdout, sys.stdout = sys.stdout, devnull
    try:
        t0 = time.perf_counter()
        rc = analyze_command(bag, output=tmp / 'analysis', progress=False)
        total = time.perf_counter() - t0
    finally:
        sys.stdout = stdout
        devnull.close()
    if rc != 0:
        msg = f'sam-analyze failed with {rc}'
        raise RuntimeError(msg)
    rig = Rigging.from_config()
    best = min(_timed(lambda: rig.fk(truth.lengths)) for _ in range(5))
    n_msgs = sum(truth.counts.values())
    return {
        'analyze_10min_bag_s': {'value': total, 'unit': 's', 'goal': 10.0, 'better': 'lower',
                                'note': f'{minutes:g} min, {len(truth.counts)} topics at 1 kHz, {n_msgs} messages, '
                                        f'{size_mb:.0f} MB zstd (generated in {gen_s:.0f} s); read + FK + COM + '
                                        'tilt + metrics + 2 PNGs'},
        'analyze_fk_samples_per_s': {'value': len(truth.lengths) / best, 'unit': 'samples/s', 'goal': 1e6,
                                     'better': 'higher', 'note': f'Rigging.fk on the bag\'s {len(truth.lengths)} '
                                                                 'cable-length samples, best of 5'},
    }


def _timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def run(args) -> dict[str, dict]:
    quick = bool(getattr(args, 'quick', False))
    with tempfile.TemporaryDirectory(prefix='sam-bench-bags-') as d:
        figures = _analyze(Path(d), quick)
        figures.update(_recorder(Path(d), quick))
    return figures
