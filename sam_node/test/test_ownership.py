"""sam_node.ownership: one writer per control topic, told apart by publication sequence numbers."""

from __future__ import annotations

from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sam_node.ownership import SingleWriter, sequence_number


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_one_writer_is_always_accepted_gaps_included():
    c = Clock()
    w = SingleWriter('arm/effort_command', now=c)
    for seq in (1, 2, 3, 7, 8, 20):  # a keep-last writer's gaps are not another writer
        c.t += 0.002
        assert w.accept(seq)
    assert (w.writers_seen, w.conflicts, w.refused, w.in_conflict) == (1, 0, 0, False)


def test_a_restarted_writer_is_accepted_at_once():
    c = Clock()
    w = SingleWriter('arm/effort_command', now=c)
    for seq in range(1, 500):
        c.t += 0.002
        assert w.accept(seq)
    c.t += 0.5  # the producer crashed, and its restart numbers from 1
    assert all(w.accept(seq) for seq in range(1, 100))
    assert w.restarted and w.writers_seen == 2 and w.conflicts == 0


def test_a_second_sending_writer_is_a_conflict_until_one_alone_has_sent_for_the_window():
    c = Clock()
    w = SingleWriter('arm/effort_command', window_s=1.0, now=c)
    a = iter(range(1, 100_000))
    for _ in range(1000):  # the controller, 500 Hz, 2 s
        c.t += 0.002
        assert w.accept(next(a))
    b = iter(range(1, 100_000))
    accepted_from_b = 0
    for k in range(500):  # an intruder at 10 Hz beside it, 1 s
        c.t += 0.002
        w.accept(next(a))
        if k % 50 == 0:
            accepted_from_b += w.accept(next(b))
            t_last_b = c.t
    assert w.conflicts == 1 and w.in_conflict
    assert accepted_from_b == 1  # only its first message, before its second showed two writers
    assert 'two writers are sending (2 publishers in the graph)' in w.describe(2)
    # the intruder stops: the controller's messages are refused for the window, then accepted
    while True:
        c.t += 0.002
        if w.accept(next(a)):
            break
    assert 1.0 <= c.t - t_last_b < 1.0 + 0.0021  # the intruder's last message + window_s
    assert not w.in_conflict and w.values()['arm/effort_command writer conflicts'] == '1'


@settings(max_examples=200, deadline=None)
@given(st.lists(st.integers(1, 50), min_size=1, max_size=60))
def test_one_writers_numbers_never_make_a_conflict(steps):
    c = Clock()
    w = SingleWriter('t', now=c)
    seq = 0
    for s in steps:  # strictly growing numbers, any gaps, any spacing
        seq += s
        c.t += 0.0001 * s
        assert w.accept(seq)
    assert w.writers_seen == 1


def test_sequence_number_of_a_message_info():
    assert sequence_number({'publication_sequence_number': 7, 'source_timestamp': 1}) == 7
    assert sequence_number({}) is None and sequence_number(None) is None
    assert sequence_number({'publication_sequence_number': None}) is None


@pytest.mark.ros
@pytest.mark.parametrize('executor', ['events', 'single'])
def test_with_message_info_gets_the_sequence_number_under_either_executor(ros_context, executor):
    """The C++ EventsExecutor (the nodes' executor) passes ``(message, info)`` as one tuple, the
    Python ones as two arguments; the wrapped callback gets both, raw subscriptions included."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.experimental import EventsExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import UInt32

    from sam_node.ownership import with_message_info
    from sam_node.testing import spin_until

    node = rclpy.create_node(f'with_info_{executor}', context=ros_context)
    ex = EventsExecutor(context=ros_context) if executor == 'events' else SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    got: list[tuple[Any, int | None]] = []
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    try:
        node.create_subscription(UInt32, 'with_info', with_message_info(lambda m, i: got.append((m, sequence_number(i)))),
                                 qos)
        node.create_subscription(UInt32, 'with_info', with_message_info(lambda m, i: got.append((m, sequence_number(i)))),
                                 qos, raw=True)
        pub = node.create_publisher(UInt32, 'with_info', qos)
        spin_until(ex, lambda: pub.get_subscription_count() == 2, 10)
        for k in range(3):
            pub.publish(UInt32(data=k))
        spin_until(ex, lambda: len(got) == 6, 10)
        assert sorted(seq for _, seq in got) == [1, 1, 2, 2, 3, 3]
        assert sum(isinstance(m, bytes) for m, _ in got) == 3  # the raw subscription's CDR bytes
    finally:
        ex.shutdown()
        node.destroy_node()
