"""Every sam_msgs type crosses between two processes through rclpy with every field intact."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
TYPES = ['PlatformReference', 'WinchCommand', 'DriveStatus', 'WinchStatus', 'WbcState', 'SimGroundTruth']

_spec = importlib.util.spec_from_file_location('roundtrip_publisher', HERE / 'roundtrip_publisher.py')
rp = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(rp)


def test_fill_sets_non_default_values() -> None:
    import sam_msgs.msg as M

    for t in TYPES:
        assert rp.to_dict(rp.fill(getattr(M, t)())) != rp.to_dict(getattr(M, t)()), t


def test_messages_document_units() -> None:
    for f in (HERE.parent / 'msg').glob('*.msg'):
        text = f.read_text()
        assert text.lstrip().startswith('#'), f'{f.name}: starts with a description'
        if f.stem != 'DriveStatus':
            assert 'std_msgs/Header header' in text, f.name


@pytest.mark.ros
def test_every_sam_msgs_type_crosses_processes(ros_context) -> None:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    import sam_msgs.msg as M

    pub = subprocess.Popen([sys.executable, str(HERE / 'roundtrip_publisher.py'), *TYPES],
                           stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        sent = {}
        for _ in TYPES:
            line = json.loads(pub.stdout.readline())
            sent[line['type']] = line['msg']
        node = rclpy.create_node('roundtrip_sub', context=ros_context)
        ex = SingleThreadedExecutor(context=ros_context)
        ex.add_node(node)
        got: dict[str, object] = {}
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
        for t in TYPES:
            node.create_subscription(getattr(M, t), 'roundtrip/' + t,
                                     lambda m, t=t: got.setdefault(t, rp.to_dict(m)), qos)
        deadline = time.monotonic() + 30.0
        while len(got) < len(TYPES):  # the interfaces' own test: no helper of a package above them
            assert time.monotonic() < deadline, f'timed out waiting for every sam_msgs type, got {sorted(got)}'
            ex.spin_once(timeout_sec=0.01)
        for t in TYPES:
            assert json.loads(json.dumps(got[t])) == sent[t], t
        assert got['WinchStatus']['drives'][1]['node_id'] == 3
        assert got['PlatformReference']['position']['x'] == -0.9
        ex.shutdown()
        node.destroy_node()
    finally:
        try:
            pub.stdin.write('done\n')
            pub.stdin.flush()
        except BrokenPipeError:
            pass
        try:
            pub.wait(timeout=10)
        except subprocess.TimeoutExpired:
            pub.kill()
            pub.wait()
