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
