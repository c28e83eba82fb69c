"""sam-record's simulation-time bookkeeping: /clock bytes, and receive times matched to the clock."""

from __future__ import annotations

from sam_bags.cli.record import _Taker
from sam_node.wire import clock_ns


def test_clock_ns_reads_what_rclpy_serializes():
    from rclpy.serialization import serialize_message
    from rosgraph_msgs.msg import Clock

    for sec, nanosec in [(0, 0), (5, 123_456_789), (2**31 - 1, 999_999_999)]:
        m = Clock()
        m.clock.sec, m.clock.nanosec = sec, nanosec
        assert clock_ns(serialize_message(m)) == sec * 1_000_000_000 + nanosec
    assert clock_ns(b'\x00\x01\x00\x00') is None  # too short to be a Clock


class _FakeSub:
    """What _Taker uses of an rclpy subscription: handle.take_message(type, raw)."""

    msg_type = object

    def __init__(self) -> None:
        self.queue: list[tuple[bytes, dict]] = []
        self.handle = self

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def take_message(self, _type, _raw):
        return self.queue.pop(0) if self.queue else None


def _clock_bytes(t_ns: int) -> bytes:
    from rclpy.serialization import serialize_message
    from rosgraph_msgs.msg import Clock

    m = Clock()
    m.clock.sec, m.clock.nanosec = divmod(t_ns, 1_000_000_000)
    return serialize_message(m)


def test_each_message_gets_the_clock_current_at_its_receipt():
    """Log time = the latest /clock received before the message; before the first /clock it is
    0, as a node clock on sim time reads; the source timestamp stays the send time."""
    got: list[tuple[int, int, int, bytes]] = []
    taker = _Taker(lambda tid, log, pub, data, seq: got.append((tid, log, pub, data)))
    clock, data = _FakeSub(), _FakeSub()
    taker.clock_sub = clock
    taker.peers.append((3, data))
    data.queue.append((b'before', {'received_timestamp': 50, 'source_timestamp': 49}))
    taker()
    # two clocks and three messages interleaved in receive time, taken in one batch
    clock.queue += [(_clock_bytes(1_000), {'received_timestamp': 100}), (_clock_bytes(2_000), {'received_timestamp': 200})]
    data.queue += [(b'a', {'received_timestamp': 150, 'source_timestamp': 140}),
                   (b'b', {'received_timestamp': 250, 'source_timestamp': 240}),
                   (b'c', {'received_timestamp': 260, 'source_timestamp': 255})]
    taker()
    assert got == [(3, 0, 49, b'before'), (3, 1_000, 140, b'a'), (3, 2_000, 240, b'b'), (3, 2_000, 255, b'c')]
    assert taker.now_ns() == 2_000


def test_a_late_message_is_matched_against_an_earlier_clock_of_the_history():
    """A message received before a clock that an earlier batch took keeps the older clock."""
    got: list[int] = []
    taker = _Taker(lambda tid, log, pub, data, seq: got.append(log))
    clock, data = _FakeSub(), _FakeSub()
    taker.clock_sub, taker.peers = clock, [(0, data)]
    clock.queue = [(_clock_bytes(k * 10), {'received_timestamp': k * 100}) for k in range(1, 6)]
    taker()
    data.queue = [(b'x', {'received_timestamp': 250}), (b'y', {'received_timestamp': 500})]
    taker()
    assert got == [20, 50]
