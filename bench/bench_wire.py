"""CPU per message of the loop's topics: rclpy message objects against the fixed-layout path.

Two processes, a publisher at 500 Hz (the control rate, sleeping between messages as the nodes do)
and a subscriber spinning rclpy's ``EventsExecutor`` (as every node does), both normally scheduled;
each reports the CPU of its whole process per message over the window. ``objects``: the publisher
fills a message and ``publish(msg)``, the subscriber takes message objects and reads their
numbers; ``raw``: the publisher packs the numbers into the serialized layout
(``sam_node.wire.FixedLayout.pack``) and publishes the bytes, the subscriber takes the
bytes (``raw=True``) and unpacks them. The same in both: DDS (Fast DDS, shared memory), the
executor, the thread wake-ups. Best effort, as ``arm/joint_states``; the sleep and the wake-up are
included (they are the larger part on this machine).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

RATE_HZ = 500.0
NAMES = [f'lwr_joint_{i}' for i in range(1, 8)]


def _message(kind: str):
    if kind == 'joint_state':
        from sensor_msgs.msg import JointState

        return JointState(name=NAMES, position=[0.0] * 7, velocity=[0.0] * 7, effort=[0.0] * 7)
    from geometry_msgs.msg import WrenchStamped

    m = WrenchStamped()
    m.header.frame_id = 'hook'
    return m


def _role(role: str, kind: str, mode: str, window_s: float) -> None:
    """One side of the pair (a subprocess); prints one JSON line."""
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sam_node.wire import FixedLayout

    rclpy.init()
    node = rclpy.create_node(f'bench_wire_{role}')
    qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
    template = _message(kind)
    layout = FixedLayout.of_message(template)
    topic = 'bench_wire'
    if role == 'pub':
        pub = node.create_publisher(type(template), topic, qos)
        t_end = time.monotonic() + 20.0
        while pub.get_subscription_count() < 1 and time.monotonic() < t_end:
            time.sleep(0.02)
        time.sleep(0.5)
        n = int(window_s * RATE_HZ)
        c0, t0 = time.process_time(), time.monotonic()
        for k in range(1, n + 1):
            d = t0 + k / RATE_HZ - time.monotonic()
            if d > 0:
                time.sleep(d)
            x = float(k)
            if kind == 'joint_state':
                if mode == 'raw':
                    pub.publish(layout.pack((k, 0, *[x] * 21)))
                else:
                    template.header.stamp.sec = k
                    template.position = [x] * 7
                    template.velocity = [x] * 7
                    template.effort = [x] * 7
                    pub.publish(template)
            elif mode == 'raw':
                pub.publish(layout.pack((k, 0, x, x, x, 0.0, 0.0, 0.0)))
            else:
                template.header.stamp.sec = k
                f = template.wrench.force
                f.x, f.y, f.z = x, x, x
                pub.publish(template)
        print(json.dumps({'cpu_us': 1e6 * (time.process_time() - c0) / n, 'n': n}), flush=True)
        time.sleep(1.0)  # the subscriber's last messages
    else:
        got = [0, 0.0, None]  # count, checksum, (count, cpu) at the first message

        def on_raw(raw: bytes) -> None:
            v = layout.unpack(raw)
            got[1] += v[2]
            got[0] += 1

        def on_msg(m) -> None:
            got[1] += m.position[0] if kind == 'joint_state' else m.wrench.force.x
            got[0] += 1

        node.create_subscription(type(template), topic, on_raw if mode == 'raw' else on_msg, qos, raw=mode == 'raw')
        ex = EventsExecutor()
        ex.add_node(node)
        t_end = time.monotonic() + window_s + 25.0
        last = time.monotonic()
        while time.monotonic() < t_end:
            ex.spin_once(timeout_sec=0.1)
            if got[0]:
                if got[2] is None:
                    got[2] = (got[0], time.process_time())
                last = time.monotonic()
            if got[2] is not None and time.monotonic() - last > 0.5:
                break  # the publisher is done
        c1 = time.process_time()  # the idle tail (0.5 s of 0.1 s waits) costs ~nothing
        n0, cpu0 = got[2] or (0, c1)
        print(json.dumps({'cpu_us': 1e6 * (c1 - cpu0) / max(got[0] - n0, 1), 'n': got[0]}), flush=True)


def _pair(kind: str, mode: str, window_s: float) -> tuple[float, float, int, int]:
    env = dict(os.environ)
    cmd = [sys.executable, str(Path(__file__).resolve()), '--role']
    sub = subprocess.Popen([*cmd, 'sub', kind, mode, str(window_s)], stdout=subprocess.PIPE, text=True, env=env)
    try:
        pub = subprocess.run([*cmd, 'pub', kind, mode, str(window_s)], stdout=subprocess.PIPE, text=True, env=env,
                             timeout=window_s + 60, check=True)
        out, _ = sub.communicate(timeout=60)
    finally:
        if sub.poll() is None:
            sub.kill()
            sub.wait()
    p, s = json.loads(pub.stdout.strip().splitlines()[-1]), json.loads(out.strip().splitlines()[-1])
    return p['cpu_us'], s['cpu_us'], p['n'], s['n']


def run(args) -> dict[str, dict]:
    from sam_node.testing import claim_ros_domain

    claim_ros_domain()
    window_s = 3.0 if getattr(args, 'quick', False) else 8.0
    out: dict[str, dict] = {}
    for kind in ('joint_state', 'wrench'):
        res = {mode: _pair(kind, mode, window_s) for mode in ('objects', 'raw')}
        for side, i in (('publish', 0), ('receive', 1)):
            for mode in ('objects', 'raw'):
                pub_us, sub_us, n_pub, n_sub = res[mode]
                out[f'wire_{kind}_{side}_cpu_us_{mode}'] = {
                    'value': (pub_us, sub_us)[i], 'unit': 'us', 'goal': None, 'better': 'lower',
                    'note': (f'{"sensor_msgs/JointState (7 joints)" if kind == "joint_state" else "WrenchStamped"} at '
                             f'{RATE_HZ:.0f} Hz between two processes, {mode}: CPU of the whole {side} process per '
                             f'message, sleep/wake-up included; {n_pub} sent, {n_sub} received; objects -> raw: '
                             f'publish {res["objects"][0]:.0f} -> {res["raw"][0]:.0f} us, '
                             f'receive {res["objects"][1]:.0f} -> {res["raw"][1]:.0f} us'),
                }
    return out


if __name__ == '__main__':
    if len(sys.argv) == 6 and sys.argv[1] == '--role':
        _role(sys.argv[2], sys.argv[3], sys.argv[4], float(sys.argv[5]))
    else:
        import argparse

        ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
        ap.add_argument('--quick', action='store_true')
        for k, v in run(ap.parse_args()).items():
            print(f'{k:40s} {v["value"]:8.1f} {v["unit"]}')
