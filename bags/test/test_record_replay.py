"""sam-record and sam-replay as real processes against in-process rclpy publishers/subscribers."""

from __future__ import annotations

import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from sam_bags.reader import Bag
from sam_bags.writer import BagWriter, TopicSpec
from sam_bags.msgdefs import MessageDefinition, message_definition
from sam_bags.qos import profile
from sam_bags.synthetic import serialize
from sam_node.testing import wait_for
import itertools

pytestmark = [pytest.mark.ros, pytest.mark.system]

N_1KHZ = 5000  # 5 s at 1 kHz


def _reliable(depth: int = 1000):
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    return QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE)


def _spin_for(executor, seconds: float) -> None:
    """Spin for a fixed time: used only to show that something does NOT arrive."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.02)


def _five_topics():
    from sensor_msgs.msg import Imu, JointState, Joy

    from sam_msgs.msg import PlatformReference, WbcState

    return [('/sam/test/joint_states', JointState(name=['a', 'b', 'c'], position=[0.1, 0.2, 0.3])),
            ('/sam/test/reference', PlatformReference()),
            ('/sam/test/wbc_state', WbcState(tasks_enabled=['ee_pose', 'com'])),
            ('/sam/test/imu', Imu()),
            ('/sam/joy', Joy(axes=[0.0] * 6, buttons=[0] * 8))]


def _publish_1khz(pubs_msgs, n: int, extra=None) -> None:
    """Publish message k (header.stamp.sec = k) on every topic at 1 kHz."""
    t0 = time.monotonic()
    for k in range(n):
        dt = t0 + k * 1e-3 - time.monotonic()
        if dt > 0:
            time.sleep(dt)
        for pub, msg in pubs_msgs:
            msg.header.stamp.sec = k
            pub.publish(msg)
        if extra is not None and k % 50 == 0:
            extra()


def test_recorder_keeps_every_message_of_5_topics_at_1khz(tmp_path, ros_context, spawn, entry):
    import rclpy
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.highlevel import AnyReader
    from sensor_msgs.msg import JointState

    out = tmp_path / 'rec'
    # default selection: every topic under /sam (the recorder's namespace), discovered while running
    # deep queues on both sides: a starved process on a loaded machine must not lose data
    rec = spawn(str(entry('sam-record')), '-o', str(out), '--status-interval', '0.5', '--discovery-interval', '0.2',
                '--qos-depth', '10000', '--max-bag-duration', '2', name='sam-record')
    rec.wait_for_output(r'\[sam-record\] writing', 60)
    node = rclpy.create_node('bag_test_pub', context=ros_context)
    try:
        topics = _five_topics()
        pubs = [(node.create_publisher(type(m), name, _reliable(5000)), m) for name, m in topics]
        other = node.create_publisher(JointState, '/elsewhere/ignored', _reliable())
        for name, _m in topics:
            rec.wait_for_output(re.escape(f'recording {name} '), 30)
        wait_for(lambda: all(p.get_subscription_count() > 0 for p, _m in pubs), 30, message='recorder to match')
        _publish_1khz(pubs, N_1KHZ, extra=lambda: other.publish(JointState()))
        # condition-based: the status line reports every message written
        rec.wait_for_output(rf'\| {len(topics) * N_1KHZ} msgs \(', 120)
        assert rec.stop() == 0, rec.log_path.read_text()
    finally:
        node.destroy_node()
    assert 'closed' in rec.log_path.read_text()

    meta = yaml.safe_load((out / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['storage_identifier'] == 'mcap' and meta['version'] == 9
    counts = {t['topic_metadata']['name']: t['message_count'] for t in meta['topics_with_message_count']}
    assert counts == {name: N_1KHZ for name, _m in topics}  # every message, nothing from /elsewhere
    assert meta['message_count'] == len(topics) * N_1KHZ
    offered = {t['topic_metadata']['name']: t['topic_metadata']['offered_qos_profiles']
               for t in meta['topics_with_message_count']}
    assert all(o and o[0]['reliability'] == 'reliable' for o in offered.values())

    bag = Bag.open(out)
    times = [m.log_time for m in bag.iter_messages()]
    assert times == sorted(times)
    for name, _m in topics:
        t = np.array([m.log_time for m in bag.iter_messages([name])])
        assert np.all(np.diff(t) >= 0), name

    with AnyReader([out]) as reader:
        n = 0
        last = 0
        for conn, t, raw in reader.messages():
            reader.deserialize(raw, conn.msgtype)
            assert t >= last
            last, n = t, n + 1
        assert n == len(topics) * N_1KHZ
    assert len(meta['relative_file_paths']) >= 3  # split every 2 s while recording
    stamps: dict[str, list[int]] = {}
    sequence: dict[str, list[int]] = {}
    for rel in meta['relative_file_paths']:
        with (out / rel).open('rb') as f:
            for _s, ch, m, msg in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
                stamps.setdefault(ch.topic, []).append(msg.header.stamp.sec)
                sequence.setdefault(ch.topic, []).append(m.sequence)
    for name, _m in topics:  # each publisher's sequence, complete and in order
        assert stamps[name] == list(range(N_1KHZ)), name
        assert sequence[name] == list(range(1, N_1KHZ + 1)), name  # the publisher's own numbers
    assert {t: v.lost for t, v in bag.losses.items()} == {name: 0 for name, _m in topics}

    # the last file's 'rosbag2' metadata record holds the bag's final counts, as ros2 bag writes it
    with (out / meta['relative_file_paths'][-1]).open('rb') as f:
        records = [r for r in make_reader(f).iter_metadata() if r.name == 'rosbag2']
    inner = yaml.safe_load(records[-1].metadata['serialized_metadata'])
    assert inner['message_count'] == len(topics) * N_1KHZ
    assert {t['topic_metadata']['name']: t['message_count'] for t in inner['topics_with_message_count']} == counts
    assert inner['custom_data']['recorder'] == 'sam-record' and 'losses' in inner['custom_data']


def test_an_overflowing_queue_is_counted_as_lost(tmp_path, ros_context, spawn, entry):
    """A best-effort subscription queue too shallow for a burst (a reliable topic is subscribed
    keep-all, and loses only what its writer drops): what it overwrote is counted (sequence gaps)
    per topic, on /diagnostics, on stderr, in the bag's custom data and by sam_bags.info, and
    recorded + lost = sent."""
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    import rclpy
    from diagnostic_msgs.msg import DiagnosticStatus
    from mcap.reader import make_reader
    from rclpy.executors import SingleThreadedExecutor
    from sam_node.testing import spin_until
    from sensor_msgs.msg import Joy

    from sam_bags.cli.info import format_info

    n_sent = 3000
    out = tmp_path / 'rec'
    rec = spawn(str(entry('sam-record')), '/sam/joy', '-o', str(out), '--qos-depth', '5', '--batch-window', '0.1',
                '--status-interval', '0.2', '--discovery-interval', '0.2', name='sam-record')
    node = rclpy.create_node('bag_test_overflow', context=ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    reports = _recorder_reports(node)
    try:
        pub = node.create_publisher(Joy, '/sam/joy', QoSProfile(depth=n_sent, reliability=ReliabilityPolicy.BEST_EFFORT))
        spin_until(ex, lambda: pub.get_subscription_count() > 0, 30)

        def values() -> dict:
            return {kv.key: kv.value for kv in reports[-1].values} if reports else {}
        # the first message is taken alone: a topic's numbers count from its first message received
        pub.publish(Joy())
        spin_until(ex, lambda: values().get('messages_written') == '1', 30)
        for _ in range(n_sent - 1):
            pub.publish(Joy())
        spin_until(ex, lambda: int(values().get('messages_written', 0)) + int(values().get('messages_lost', 0))
                   == n_sent, 30)
        last = reports[-1]
        assert last.level == DiagnosticStatus.WARN and 'lost on /sam/joy' in last.message, last.message
        lost = int(values()['messages_lost'])
        assert lost > 0
        assert f'lost {lost}' in values()['/sam/joy']
        assert rec.stop() == 0
    finally:
        ex.shutdown()
        node.destroy_node()
    log = rec.log_path.read_text()
    assert f'/sam/joy: {lost} messages sent and not recorded' in log

    bag = Bag.open(out)
    assert bag.losses['/sam/joy'].lost == lost and bag.losses['/sam/joy'].counted
    assert bag.topics['/sam/joy'].message_count + lost == n_sent
    with next(out.glob('*.mcap')).open('rb') as f:
        seqs = [m.sequence for _s, _c, m in make_reader(f).iter_messages()]
    assert seqs[-1] == n_sent and seqs == sorted(seqs)  # the gaps are in the bag for any reader to see
    assert seqs[0] == 1 and sum(b - a - 1 for a, b in itertools.pairwise(seqs)) == lost
    info = format_info(bag)
    assert 'Lost messages:' in info and f'Lost: {lost}' in info


def _recorder_reports(node) -> list:
    """The sam_record statuses of /diagnostics, as ``node`` receives them (appended in order)."""
    from diagnostic_msgs.msg import DiagnosticArray

    reports: list = []
    node.create_subscription(DiagnosticArray, '/diagnostics',
                             lambda m: reports.extend(s for s in m.status if s.name.startswith('sam_record')), 10)
    return reports


def test_recorder_reports_on_diagnostics(tmp_path, ros_context, spawn, entry):
    import rclpy
    from diagnostic_msgs.msg import DiagnosticStatus
    from rclpy.executors import SingleThreadedExecutor
    from sam_node.testing import spin_until
    from sensor_msgs.msg import Joy

    rec = spawn(str(entry('sam-record')), '/sam/joy', '/sam/unpublished', '-o', str(tmp_path / 'rec'), '-q',
                '--status-interval', '0.2', '--discovery-interval', '0.2', name='sam-record')
    node = rclpy.create_node('bag_test_diag', context=ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    reports = _recorder_reports(node)
    try:
        pub = node.create_publisher(Joy, '/sam/joy', _reliable())
        spin_until(ex, lambda: pub.get_subscription_count() > 0, 30)
        for _ in range(20):
            pub.publish(Joy())

        def written() -> int:
            if not reports:
                return -1
            return int({kv.key: kv.value for kv in reports[-1].values}['messages_written'])
        spin_until(ex, lambda: written() == 20, 30)
        last = reports[-1]
        assert last.level == DiagnosticStatus.OK and last.message == 'recording 1 topic'
        assert {kv.key for kv in last.values} >= {'messages_per_s', 'queued', 'messages_on_disk', 'topics'}
        assert rec.stop() == 0
    finally:
        ex.shutdown()
        node.destroy_node()


def test_recorder_on_sim_time_logs_each_message_at_the_clock_of_its_receipt(tmp_path, ros_context, spawn, entry):
    """use_sim_time: the log time of a message is the /clock value current when it arrived (the
    recorder takes /clock itself, with the data), and its /diagnostics is stamped on that clock."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from rosbags.highlevel import AnyReader
    from rosgraph_msgs.msg import Clock
    from sam_node.testing import spin_until
    from sensor_msgs.msg import JointState

    out = tmp_path / 'sim'
    rec = spawn(str(entry('sam-record')), '/sam/test/joint_states', '-o', str(out), '--status-interval', '0.2',
                '--discovery-interval', '0.2', '--ros-args', '-p', 'use_sim_time:=true', name='sam-record')
    node = rclpy.create_node('bag_test_clock', context=ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    stamps: list[int] = []
    node.create_subscription(DiagnosticArray, '/diagnostics', lambda m: stamps.extend(
        m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for s in m.status if s.name.startswith('sam_record')), 10)
    try:
        clock = node.create_publisher(Clock, '/clock', _reliable())
        pub = node.create_publisher(JointState, '/sam/test/joint_states', _reliable())
        rec.wait_for_output(re.escape('recording /sam/test/joint_states '), 60)
        spin_until(ex, lambda: pub.get_subscription_count() > 0 and clock.get_subscription_count() > 0, 30)
        n, t0 = 200, 5_000_000_000  # the clock from 5 s in steps of 1 ms: message k at 5 s + k ms
        c, m = Clock(), JointState(name=['a'], position=[0.0])
        for k in range(n):
            c.clock.sec, c.clock.nanosec = divmod(t0 + k * 1_000_000, 1_000_000_000)
            clock.publish(c)
            time.sleep(0.004)  # pacing: each message well after its clock
            m.position[0] = float(k)
            pub.publish(m)
            time.sleep(0.004)
        rec.wait_for_output(rf'\| {n} msgs \(', 60)
        last = t0 + (n - 1) * 1_000_000
        spin_until(ex, lambda: last in stamps, 30)  # /diagnostics on the last /clock
        assert rec.stop() == 0, rec.log_path.read_text()
    finally:
        ex.shutdown()
        node.destroy_node()
    assert max(stamps) == last
    with AnyReader([out]) as reader:
        got = [(t, reader.deserialize(raw, conn.msgtype).position[0]) for conn, t, raw in reader.messages()]
    assert len(got) == n
    assert [t for t, _k in got] == [t0 + int(k) * 1_000_000 for _t, k in got]
    assert [k for _t, k in got] == [float(k) for k in range(n)]


def test_recorder_names_a_publisher_it_cannot_receive(tmp_path, ros_context, spawn, entry):
    """A best-effort publisher joining a topic recorded reliably is not received (DDS QoS rules):
    the recorder names it in its log and on /diagnostics, and goes on recording the compatible
    publisher."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticStatus
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sam_node.testing import spin_until
    from sensor_msgs.msg import JointState

    rec = spawn(str(entry('sam-record')), '/sam/test/joint_states', '-o', str(tmp_path / 'qos'),
                '--status-interval', '0.2', '--discovery-interval', '0.2', name='sam-record')
    node = rclpy.create_node('bag_test_qos', context=ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    reports = _recorder_reports(node)
    try:
        good = node.create_publisher(JointState, '/sam/test/joint_states', _reliable())
        rec.wait_for_output(re.escape('recording /sam/test/joint_states [sensor_msgs/msg/JointState] (reliable'), 60)
        spin_until(ex, lambda: good.get_subscription_count() > 0, 30)
        node.create_publisher(JointState, '/sam/test/joint_states',
                              QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
        rec.wait_for_output(r'/sam/test/joint_states: the publisher of /bag_test_qos offers best_effort, volatile; '
                            r'this recording subscribed reliable, volatile, so its messages are NOT recorded', 30)

        def flagged() -> bool:
            return bool(reports) and {kv.key: kv.value for kv in reports[-1].values}.get('incompatible_publishers') == '1'
        spin_until(ex, flagged, 30)
        assert reports[-1].level == DiagnosticStatus.WARN
        assert '/sam/test/joint_states' in reports[-1].message
        for _ in range(10):
            good.publish(JointState(name=['a'], position=[1.0]))
        rec.wait_for_output(r'\| 10 msgs \(', 30)
        assert rec.stop() == 0, rec.log_path.read_text()
    finally:
        ex.shutdown()
        node.destroy_node()
    assert rec.output().count('NOT recorded') == 1  # named once, not at every discovery


def test_kill_9_then_recover_keeps_every_closed_chunk(tmp_path, ros_context, spawn, entry):
    import rclpy
    from rosbags.highlevel import AnyReader

    out = tmp_path / 'killed'
    rec = spawn(str(entry('sam-record')), '/sam/test/joint_states', '/sam/joy', '-o', str(out),
                '--chunk-interval', '0.25', '--status-interval', '0.2', '--compression', 'zstd', name='sam-record')
    node = rclpy.create_node('bag_kill_pub', context=ros_context)
    try:
        topics = [t for t in _five_topics() if t[0] in ('/sam/test/joint_states', '/sam/joy')]
        pubs = [(node.create_publisher(type(m), name, _reliable()), m) for name, m in topics]
        for name, _m in topics:
            rec.wait_for_output(re.escape(f'recording {name} '), 60)
        wait_for(lambda: all(p.get_subscription_count() > 0 for p, _m in pubs), 30, message='recorder to match')
        _publish_1khz(pubs, 1500)
        m = rec.wait_for_output(r'on disk ([1-9]\d{3,}) in', 30)  # a few chunks are closed
        on_disk = max(int(x) for x in re.findall(r'on disk (\d+) in', rec.output()))
        assert on_disk >= int(m.group(1))
        rec.send_signal(9)
        rec.proc.wait(timeout=10)
    finally:
        node.destroy_node()
    assert not (out / 'metadata.yaml').exists()
    res = subprocess.run([str(entry('sam-record')), '--recover', str(out)], capture_output=True, text=True, timeout=120, check=False)
    assert res.returncode == 0, res.stderr
    assert 'rewritten' in res.stdout
    bag = Bag.open(out)
    assert bag.message_count >= on_disk
    with AnyReader([out]) as reader:
        seqs: dict[str, list[int]] = {}
        for conn, _t, raw in reader.messages():
            seqs.setdefault(conn.topic, []).append(reader.deserialize(raw, conn.msgtype).header.stamp.sec)
    for name, s in seqs.items():  # what survives is each stream's beginning, without holes
        assert s == list(range(len(s))), name


# ------------------------------------------------------------------------------------ replay
def _recorded_bag(path: Path, seconds: float = 3.0, seed: int = 0) -> Path:
    """A bag with irregular timing on three topics (types from sensor_msgs and sam_msgs)."""
    from sensor_msgs.msg import JointState, Joy

    from sam_msgs.msg import PlatformReference

    rng = np.random.default_rng(seed)
    start = time.time_ns()
    specs = [('/sam/test/joint_states', 'sensor_msgs/msg/JointState', 2e-3),
             ('/sam/test/reference', 'sam_msgs/msg/PlatformReference', 5e-3),
             ('/sam/joy', 'sensor_msgs/msg/Joy', 20e-3)]
    events = []
    for i, (_name, _t, period) in enumerate(specs):
        t = np.cumsum(rng.uniform(0.5, 1.5, int(seconds / period)) * period)
        events += [(int(start + x * 1e9), i, k) for k, x in enumerate(t) if x < seconds]
    events.sort()
    with BagWriter(path) as w:
        ids = [w.add_topic(TopicSpec(n, t, message_definition(t), (profile(),))) for n, t, _p in specs]
        for t, i, k in events:
            if i == 0:
                m = JointState(name=['a', 'b', 'c'], position=[k * 1e-3, 0.5, -0.5])
            elif i == 1:
                m = PlatformReference()
                m.position.x = k * 1e-4
            else:
                m = Joy(axes=[k / 1000.0, 0.0], buttons=[k % 2, 1])
            m.header.stamp.sec, m.header.stamp.nanosec = divmod(t, 1_000_000_000)
            w.write(ids[i], t, serialize(m))
    return path


class _Collector:
    def __init__(self, node, topics: dict[str, type]) -> None:
        self.got: dict[str, list[tuple[int, bytes]]] = {t: [] for t in topics}
        self.subs = [node.create_subscription(cls, t, self._cb(t), _reliable(), raw=True) for t, cls in topics.items()]

    def _cb(self, topic):
        def cb(data, info):
            self.got[topic].append((info['received_timestamp'], bytes(data)))
        return cb

    def count(self) -> int:
        return sum(len(v) for v in self.got.values())


def _executor(ros_context, node):
    from rclpy.executors import SingleThreadedExecutor

    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    return ex


def _play(spawn, entry, bag: Path, *args: str):
    # a publisher sees its subscriber matched before the subscriber has matched the publisher:
    # the delay covers the other direction of discovery (volatile QoS: early samples are lost)
    return spawn(str(entry('sam-replay')), str(bag), '--wait-for-subscribers', '30', '--delay', '2.0', *args,
                 name='sam-replay')


def _types():
    from sensor_msgs.msg import JointState, Joy

    from sam_msgs.msg import PlatformReference

    return {'/sam/test/joint_states': JointState, '/sam/test/reference': PlatformReference, '/sam/joy': Joy}


@pytest.mark.parametrize('rate', [1.0, 2.0])
def test_replay_timing_and_bytes(tmp_path, ros_context, spawn, entry, rate):
    import rclpy
    from sam_node.testing import spin_until

    bag_path = _recorded_bag(tmp_path / 'bag')
    bag = Bag.open(bag_path)
    node = rclpy.create_node('bag_replay_sub', context=ros_context)
    ex = _executor(ros_context, node)
    try:
        col = _Collector(node, _types())
        play = _play(spawn, entry, bag_path, '--rate', str(rate))
        try:
            spin_until(ex, lambda: col.count() == bag.message_count, 60, message='every replayed message')
        except TimeoutError:
            got = {t: len(v) for t, v in col.got.items()}
            want = {t: i.message_count for t, i in bag.topics.items()}
            firsts = {t: [m.data for m in bag.iter_messages([t])].index(v[0][1]) if v else None
                      for t, v in col.got.items()}
            pytest.fail(f'received {got}, recorded {want}; index of the first received message {firsts}\n'
                        f'{play.output()}')
        play.wait_for_output(r'done: \d+ messages', 30)
    finally:
        ex.shutdown()
        node.destroy_node()
    for topic in _types():
        recorded = list(bag.iter_messages([topic]))
        got = col.got[topic]
        assert [d for _t, d in got] == [m.data for m in recorded], f'{topic}: bytes differ'
        rec_dt = np.diff([m.log_time for m in recorded]) / rate
        got_dt = np.diff([t for t, _d in got])
        err = np.abs(got_dt - rec_dt)
        assert np.median(err) < 1e6, f'{topic}: median inter-message error {np.median(err) / 1e6:.3f} ms'
    span = (max(t for v in col.got.values() for t, _d in v) - min(t for v in col.got.values() for t, _d in v))
    assert span * 1e-9 == pytest.approx(bag.duration_s / rate, rel=0.05, abs=0.05)


def test_replay_topic_filter_remap_and_clock(tmp_path, ros_context, spawn, entry):
    import rclpy
    from rosgraph_msgs.msg import Clock
    from sam_node.testing import spin_until
    from sensor_msgs.msg import Joy

    bag_path = _recorded_bag(tmp_path / 'bag', seconds=1.5)
    bag = Bag.open(bag_path)
    n_joy = bag.topics['/sam/joy'].message_count
    node = rclpy.create_node('bag_filter_sub', context=ros_context)
    ex = _executor(ros_context, node)
    try:
        col = _Collector(node, {**_types(), '/sam2/joy': Joy})
        ticks: list[int] = []
        node.create_subscription(Clock, '/clock', lambda m: ticks.append(m.clock.sec * 10**9 + m.clock.nanosec),
                                 _reliable(100))
        from diagnostic_msgs.msg import DiagnosticArray

        diags: list = []
        node.create_subscription(DiagnosticArray, '/diagnostics',
                                 lambda m: diags.extend(s for s in m.status if s.name.startswith('sam_replay')), 10)
        play = _play(spawn, entry, bag_path, '--topics', '/sam/joy', '--remap', '/sam/joy:=/sam2/joy', '--clock', '50')
        spin_until(ex, lambda: len(col.got['/sam2/joy']) == n_joy, 60, message='the remapped /sam/joy stream')
        play.wait_for_output(r'done: \d+ messages', 30)
        _spin_for(ex, 0.3)  # anything else would have arrived by now
        # about once per second of playback (the bag is 1.5 s): the player's progress on /diagnostics
        assert diags, 'no sam_replay status on /diagnostics'
        assert int({kv.key: kv.value for kv in diags[-1].values}['messages_published']) > 0
    finally:
        ex.shutdown()
        node.destroy_node()
    assert [d for _t, d in col.got['/sam2/joy']] == [m.data for m in bag.iter_messages(['/sam/joy'])]
    assert col.got['/sam/joy'] == [] and col.got['/sam/test/joint_states'] == [] and col.got['/sam/test/reference'] == []
    assert len(ticks) >= 0.8 * 50 * bag.duration_s
    assert ticks == sorted(ticks) and bag.start_ns <= ticks[0] and ticks[-1] <= bag.end_ns + 20_000_000


def test_replay_refuses_unknown_types_and_bad_input(tmp_path, entry, capsys):
    from sam_bags.cli.replay import replay_command

    ghost = MessageDefinition('ghost_msgs/msg/Ghost', 'float64 boo\n', 'RIHS01_' + '0' * 64)
    with BagWriter(tmp_path / 'ghost') as w:
        w.write(w.add_topic(TopicSpec('/ghost', 'ghost_msgs/msg/Ghost', ghost)), 1, b'\x00\x01\x00\x00' + bytes(8))
    res = subprocess.run([str(entry('sam-replay')), str(tmp_path / 'ghost')], capture_output=True, text=True,
                         timeout=60, check=False)
    assert res.returncode == 1
    lines = [ln for ln in res.stderr.splitlines() if ln.startswith('ERROR:')]
    assert len(lines) == 1 and 'ghost_msgs/msg/Ghost' in lines[0] and 'cannot be published' in lines[0]

    _recorded_bag(tmp_path / 'bag', seconds=0.2)
    cases = [((tmp_path / 'bag',), {'topics': ['/nope']}, 'not in the bag'),
             ((tmp_path / 'missing',), {}, 'no such bag'),
             ((tmp_path / 'bag',), {'rate': 0.0}, '--rate'),
             ((tmp_path / 'bag',), {'start_offset_s': 99.0}, 'past the end'),
             ((tmp_path / 'bag',), {'remap': ['/sam/joy']}, 'FROM:=TO')]
    for args, kw, text in cases:
        assert replay_command(*args, **kw) == 1
        err = capsys.readouterr().err
        assert err.startswith('ERROR:') and text in err, err


def test_record_cli_errors_and_recover_of_a_non_bag(tmp_path, entry):
    (tmp_path / 'exists').mkdir()
    res = subprocess.run([str(entry('sam-record')), '-o', str(tmp_path / 'exists')], capture_output=True, text=True,
                         timeout=60, check=False)
    assert res.returncode == 1 and res.stderr.startswith('ERROR:') and 'exists already' in res.stderr
    res = subprocess.run([str(entry('sam-record')), '--recover', str(tmp_path / 'exists')], capture_output=True,
                         text=True, timeout=60, check=False)
    assert res.returncode == 1 and 'ERROR:' in res.stderr and 'no .mcap' in res.stderr
    res = subprocess.run([sys.executable, '-m', 'sam_bags.cli.record', '--chunk-size', 'huge'], capture_output=True,
                         text=True, timeout=60, check=False)
    assert res.returncode == 2 and 'not a size' in res.stderr


def test_replayed_joy_sample_drives_sam_teleop(ros_context, spawn, entry):
    """The shipped pick-and-place Joy bag, replayed, teleoperates the real sam-teleop."""
    import rclpy
    from geometry_msgs.msg import PoseStamped
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sam_bags.samples import SAMPLES_DIR
    from sam_node.testing import spin_until

    from sam_msgs.msg import WbcState

    # the measured EE pose sam-teleop anchors on: the first (settled) WbcState of the simulated run
    state = next(Bag.open(SAMPLES_DIR / 'sim_experiment1_winches_on').iter_messages(['/sam/wbc/state'])).data
    node = rclpy.create_node('bag_teleop_test', context=ros_context)
    ex = _executor(ros_context, node)
    targets: list[tuple[float, float, float]] = []
    try:
        pub = node.create_publisher(WbcState, '/sam/wbc/state', QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
        node.create_timer(0.02, lambda: pub.publish(state))
        node.create_subscription(PoseStamped, '/sam/ee/target_pose',
                                 lambda m: targets.append((m.pose.position.x, m.pose.position.y, m.pose.position.z)),
                                 _reliable(100))
        teleop = spawn('sam-teleop', name='sam-teleop')
        # the anchoring itself, not the start-up line ('... anchored on wbc/state'); the anchor is
        # the measured pose, published once: taken from the state, a one-shot message that left
        # before discovery matched this subscriber cannot be missed
        spin_until(ex, lambda: 'anchored the target' in teleop.output(), 60, message='sam-teleop to anchor')
        from rclpy.serialization import deserialize_message

        p = deserialize_message(state, WbcState).ee_pose.position
        anchor = np.array([p.x, p.y, p.z])
        play = spawn(str(entry('sam-replay')), str(SAMPLES_DIR / 'pick_and_place_joy'), '--rate', '2',
                     '--wait-for-subscribers', '30', name='sam-replay')
        spin_until(ex, lambda: 'done:' in play.output(), 60, message='the replay to finish')
    finally:
        ex.shutdown()
        node.destroy_node()
    moved = np.array(targets) - anchor
    assert len(targets) > 20, teleop.output()[-2000:]
    # approach/transport (left stick) move the target in x and y, descend/lift (right stick y) in z
    assert np.ptp(moved[:, 0]) > 0.02 and np.ptp(moved[:, 1]) > 0.02 and np.ptp(moved[:, 2]) > 0.01
