"""sam_node.sent: a counted publisher's count is the DDS sequence number of its last message."""

from __future__ import annotations

import pytest

pytestmark = pytest.mark.ros


def test_the_count_is_the_sequence_number_a_subscriber_receives(ros_context):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    from sam_node.sent import SENT_PREFIX, CountedPublisher, parse_sent, sent_counts, sent_values
    from sam_node.testing import spin_until

    node = rclpy.create_node('sent_test', namespace='/sam', context=ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    try:
        qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        pub = node.create_publisher(String, 'counted', qos, publisher_class=CountedPublisher)
        node.create_publisher(String, '/diagnostics', 10, publisher_class=CountedPublisher)  # never reported
        node.create_publisher(String, 'plain', 10)  # not counted
        # taken by hand (with the message info): on a node no executor runs
        peer = rclpy.create_node('sent_test_reader', namespace='/sam', context=ros_context)
        sub = peer.create_subscription(String, 'counted', lambda *_: None, qos, raw=True)
        spin_until(ex, lambda: pub.get_subscription_count() > 0, 10)
        for i in range(25):
            pub.publish(String(data=str(i)))
        pub.publish(b'\x00\x01\x00\x00\x02\x00\x00\x00x\x00')  # serialized bytes count as well
        assert pub.sent == 26
        assert sent_counts(node) == {'/sam/counted': 26}
        values = {kv.key: kv.value for kv in sent_values(node)}
        assert values == {SENT_PREFIX + '/sam/counted': '26'}
        assert parse_sent({**values, 'other': 'x'}) == {'/sam/counted': 26}
        seqs: list[int] = []

        def take() -> bool:
            with sub.handle:
                got = sub.handle.take_message(sub.msg_type, True)
            if got is not None:
                seqs.append(got[1]['publication_sequence_number'])
            return len(seqs) == 26
        spin_until(ex, take, 10)
        assert seqs == list(range(1, 27))  # DDS numbers the messages as the count does
        peer.destroy_node()
    finally:
        ex.shutdown()
        node.destroy_node()


#: a subscriber in its own process: keep-all reliable (as sam-record's), prints what it received
_READER = r'''
import sys, time
import rclpy
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import UInt32
n_expected = int(sys.argv[1])
rclpy.init()
node = rclpy.create_node('lossless_reader', namespace='/sam')
got = []
node.create_subscription(UInt32, 'lossless', lambda m: got.append(m.data),
                         QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=1, reliability=ReliabilityPolicy.RELIABLE))
print('reader ready', flush=True)
end = time.monotonic() + 120
while len(got) < n_expected and time.monotonic() < end:
    rclpy.spin_once(node, timeout_sec=0.1)
print('received', len(got), 'in order' if got == list(range(1, len(got) + 1)) else 'OUT OF ORDER', flush=True)
'''


def test_a_lossless_publisher_waits_for_a_stopped_subscriber_and_loses_nothing(ros_context, tmp_path):
    """Keep-all: with the subscriber's process stopped (SIGSTOP), the writer's history fills
    (5000 samples) and the publish is refused by rmw; the publisher waits instead of raising or
    dropping, goes on once the subscriber runs again, and the subscriber gets every message."""
    import signal
    import sys
    import threading

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import HistoryPolicy, ReliabilityPolicy
    from std_msgs.msg import UInt32

    from sam_node.sent import CountedPublisher, lossless
    from sam_node.testing import EntryPointProcess, spin_until, wait_for

    qos = lossless(10)
    assert (qos.history, qos.reliability, qos.depth) == (HistoryPolicy.KEEP_ALL, ReliabilityPolicy.RELIABLE, 10)
    n = 6000
    reader = EntryPointProcess(sys.executable, ['-c', _READER, str(n)], log_dir=tmp_path, name='reader')
    node = rclpy.create_node('lossless_writer', namespace='/sam', context=ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    try:
        pub = node.create_publisher(UInt32, 'lossless', qos, publisher_class=CountedPublisher)
        reader.wait_for_output('reader ready', 120)
        spin_until(ex, lambda: pub.get_subscription_count() > 0, 60)
        reader.send_signal(signal.SIGSTOP)

        def resume_once_waiting() -> None:  # the reader runs again once a publish has had to wait
            try:
                wait_for(lambda: pub.waited > 0, 120)
            finally:
                reader.send_signal(signal.SIGCONT)
        resumer = threading.Thread(target=resume_once_waiting, daemon=True)
        resumer.start()
        for i in range(1, n + 1):
            pub.publish(UInt32(data=i))
        resumer.join(10)
        assert pub.sent == n
        assert pub.waited > 0  # the history did fill: the wait was exercised, not skipped
        m = reader.wait_for_output(r'received (\d+) (in order|OUT OF ORDER)', 120)
        assert (int(m.group(1)), m.group(2)) == (n, 'in order'), reader.output()
    finally:
        reader.send_signal(signal.SIGCONT)
        reader.stop()
        ex.shutdown()
        node.destroy_node()
