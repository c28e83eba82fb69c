"""ROS-free pieces of the tools: topic selection, argument parsing, the replay schedule."""

from __future__ import annotations

import argparse
import threading
import time

import numpy as np
import pytest
from sam_bags.reader import Bag
from sam_bags.writer import BagWriter, TopicSpec
from sam_bags.errors import BagError, TopicNotFoundError
from sam_bags.msgdefs import message_definition
from sam_bags.player import Player
from sam_bags.cli.record import TopicSelector, _size
from sam_bags.cli.replay import _PROTECT, _protect_remaps, parse_remaps, select_topics

T0 = 1_000_000_000_000


def test_topic_selector():
    default = TopicSelector()
    assert default('/sam/winch/joint_states') and default('/sam/joy') and default('/sam/a/b/c')
    assert not default('/samx') and not default('/rosout') and not default('/other') and not default('/joy')
    assert not default('/clock') and not default('/diagnostics')
    # the recorder node's namespace, and its clock (remapped under the namespace) is not data
    moved = TopicSelector()
    moved.resolve('/sam2', '/sam2/clock')
    assert moved('/sam2/joy') and moved('/sam2/wbc/state') and not moved('/sam/joy') and not moved('/sam2/clock')
    assert 'every topic under /sam2/' == moved.describe()
    given = TopicSelector(namespace='/x')
    given.resolve('/sam2')
    assert given('/x/a') and not given('/sam2/a')
    assert TopicSelector(all_topics=True)('/other') and not TopicSelector(all_topics=True)('/rosout')
    explicit = TopicSelector(['/a', 'b'])
    assert explicit('/a') and explicit('/b') and not explicit('/sam/x')
    assert TopicSelector(include_regex=r'^/sam/(arm|winch)/')('/sam/arm/joint_states')
    assert not TopicSelector(include_regex=r'^/sam/(arm|winch)/')('/sam/wbc/state')
    assert not TopicSelector(exclude_regex='imu')('/sam/platform/imu')


def test_sizes_and_remaps():
    assert _size('768K') == 786432 and _size('2M') == 2 * 2**20 and _size('100') == 100 and _size('1GiB') == 2**30
    with pytest.raises(argparse.ArgumentTypeError):
        _size('big')
    assert parse_remaps(['/joy:=/teleop/joy', 'a:=b']) == {'/joy': '/teleop/joy', '/a': '/b'}
    with pytest.raises(BagError, match='FROM:=TO'):
        parse_remaps(['/joy'])
    argv = ['sam-replay', 'bag', '--remap', '/joy:=/x', '--ros-args', '-r', '__node:=n', '--', '--loop']
    assert _protect_remaps(argv) == ['sam-replay', 'bag', '--remap', f'/joy{_PROTECT}/x', '--ros-args', '-r',
                                     '__node:=n', '--', '--loop']


def _bag(path, times_s, topics=('/a', '/b')) -> Bag:
    with BagWriter(path) as w:
        ids = [w.add_topic(TopicSpec(t, 'sensor_msgs/msg/Joy', message_definition('sensor_msgs/msg/Joy')))
               for t in topics]
        for k, t in enumerate(times_s):
            w.write(ids[k % len(ids)], T0 + round(t * 1e9), k.to_bytes(4, 'little'))
    return Bag.open(path)


def test_select_topics(tmp_path):
    bag = _bag(tmp_path / 'b', [0.0, 0.1], topics=('/a', '/b'))
    assert select_topics(bag) == ['/a', '/b']
    assert select_topics(bag, topics=['/b']) == ['/b']
    assert select_topics(bag, exclude=['/a']) == ['/b']
    assert select_topics(bag, regex='a$') == ['/a'] and select_topics(bag, exclude_regex='a$') == ['/b']
    with pytest.raises(TopicNotFoundError):
        select_topics(bag, topics=['/c'])
    with pytest.raises(TopicNotFoundError):
        select_topics(bag, exclude=['/c'])


def _play(bag, **kw):
    sent: list[tuple[float, str, bytes]] = []
    ticks: list[int] = []
    p = Player(bag, list(bag.topics), lambda t, d: sent.append((time.monotonic(), t, d)),
               publish_clock=ticks.append, **kw)
    stats = p.run()
    return sent, ticks, stats, p


def test_player_keeps_relative_timing_at_a_rate(tmp_path):
    times = np.cumsum(np.r_[0.0, np.full(20, 0.05)])  # 1 s of messages every 50 ms
    bag = _bag(tmp_path / 'b', times)
    sent, _ticks, stats, _p = _play(bag, rate=4.0)
    assert stats.total == 21 and [int.from_bytes(d, 'little') for _t, _n, d in sent] == list(range(21))
    dt = np.diff([t for t, _n, _d in sent])
    assert np.median(np.abs(dt - 0.0125)) < 2e-3  # 50 ms / 4


def test_player_offset_clock_and_loop(tmp_path):
    times = np.linspace(0.0, 0.4, 9)  # every 50 ms
    bag = _bag(tmp_path / 'b', times)
    sent, ticks, _s, _p = _play(bag, rate=10.0, start_offset_s=0.2, clock_hz=20.0)
    assert [int.from_bytes(d, 'little') for _t, _n, d in sent] == [4, 5, 6, 7, 8]  # from 0.2 s on
    assert ticks == [T0 + k * 50_000_000 for k in range(4, 9)]  # bag time at 20 Hz from the offset

    player = Player(bag, ['/a'], lambda t, d: None, rate=50.0, loop=True)
    threading.Timer(0.5, player.stop).start()
    stats = player.run()
    assert stats.loops >= 2 and stats.published['/a'] >= 2 * 5

    with pytest.raises(ValueError, match='rate'):
        Player(bag, ['/a'], lambda t, d: None, rate=0.0)


class _SimClock:
    """A simulation's clock: advances 1 ms per read (whatever the wall time), records the reads."""

    def __init__(self, t0: float = 0.0) -> None:
        self.t = t0

    def __call__(self) -> float:
        self.t += 1e-3
        return self.t


def test_player_plays_at_a_fixed_clock_time_ahead_by_its_lead_and_restamps(tmp_path):
    times = np.linspace(0.0, 0.4, 9)  # every 50 ms
    bag = _bag(tmp_path / 'b', times, topics=('/a',))
    clock = _SimClock()
    sent: list[tuple[float, bytes]] = []
    stamps: list[int] = []

    def restamp(topic: str, data: bytes, t_ns: int) -> bytes:
        stamps.append(t_ns)
        return data

    p = Player(bag, ['/a'], lambda t, d: sent.append((clock.t, d)), clock=clock, play_at=2.0, lead_s=0.5,
               restamp=restamp)
    p.run()
    # message k plays at 2.0 + 0.05 k on the clock, is published 0.5 s before, stamped with its play time
    assert stamps == [2_000_000_000 + k * 50_000_000 for k in range(9)]
    for k, (t_pub, _d) in enumerate(sent):
        assert 1.5 + 0.05 * k <= t_pub < 1.5 + 0.05 * k + 0.0025, (k, t_pub)
    with pytest.raises(ValueError, match='lead'):
        Player(bag, ['/a'], lambda t, d: None, lead_s=-1.0)
    with pytest.raises(ValueError, match='lead'):
        Player(bag, ['/a'], lambda t, d: None, lead_s=0.5, clock_hz=10.0)
    with pytest.raises(ValueError, match='loop'):
        Player(bag, ['/a'], lambda t, d: None, play_at=1.0, loop=True)


def test_restamp_sets_the_header_stamp_and_keeps_the_rest():
    from rclpy.serialization import deserialize_message, serialize_message
    from sam_bags.cli.replay import _restamper
    from sensor_msgs.msg import Joy
    from std_msgs.msg import String

    joy = Joy(axes=[0.1, -0.5], buttons=[0, 1])
    joy.header.frame_id = 'js'
    restamp = _restamper({'/joy': Joy, '/s': String})
    out = deserialize_message(restamp('/joy', serialize_message(joy), 3_250_000_001), Joy)
    assert (out.header.stamp.sec, out.header.stamp.nanosec) == (3, 250_000_001)
    assert list(out.axes) == pytest.approx([0.1, -0.5]) and list(out.buttons) == [0, 1] and out.header.frame_id == 'js'
    s = serialize_message(String(data='x'))
    assert restamp('/s', s, 5) == s  # no header: as recorded


def test_recording_writes_in_time_order_and_loses_nothing(tmp_path):
    from sam_bags.recorder import Recording

    w = BagWriter(tmp_path / 'r', chunk_size=4096)
    rec = Recording(w).start()
    ids = [rec.add_topic(TopicSpec(t, 'sensor_msgs/msg/Joy', message_definition('sensor_msgs/msg/Joy')))
           for t in ('/a', '/b')]
    rng = np.random.default_rng(0)
    times = T0 + np.arange(5000) * 1_000_000
    jitter = rng.integers(0, 3_000_000, 5000)  # handed over up to 3 ms out of order
    order = np.argsort(times + jitter, kind='stable')
    for i in order:
        rec.put(ids[i % 2], int(times[i]), int(times[i]), int(i).to_bytes(4, 'little'))
    rec.stop()
    bag = Bag.open(tmp_path / 'r')
    got = [m.log_time for m in bag.iter_messages()]
    assert len(got) == 5000
    with (tmp_path / 'r' / 'r_0.mcap').open('rb') as f:  # file order, not just reader order
        from mcap.records import Message
        from mcap.stream_reader import StreamReader

        file_order = [r.log_time for r in StreamReader(f).records if isinstance(r, Message)]
    assert file_order == sorted(file_order) == list(times)


def test_a_message_older_than_what_is_written_is_logged_late_and_the_file_stays_in_order(tmp_path):
    """A message that comes after the taker's mark let newer ones out (a starved middleware
    thread stamped it long before it queued it) keeps its place in the file: logged at the newest
    log time written, counted as late, nothing lost."""
    import time

    from mcap.records import Message
    from mcap.stream_reader import StreamReader
    from sam_bags.recorder import Recording

    w = BagWriter(tmp_path / 'r')
    rec = Recording(w, poll_interval_s=0.001).start()
    tid = rec.add_topic(TopicSpec('/a', 'sensor_msgs/msg/Joy', message_definition('sensor_msgs/msg/Joy')))
    for i in range(10):
        rec.put(tid, T0 + i * 1_000_000, T0, bytes([i]), i + 1)
    rec.mark(T0 + 20_000_000)
    deadline = time.monotonic() + 10
    while rec.status().written < 10:  # the writer thread wrote them (up to the mark)
        assert time.monotonic() < deadline, rec.status()
        time.sleep(0.001)
    rec.put(tid, T0 + 2_500_000, T0, bytes([99]), 11)  # stamped before messages already written
    rec.stop()
    assert rec.status().late == 1 and '1 logged late' in rec.status().line()
    with (tmp_path / 'r' / 'r_0.mcap').open('rb') as f:
        msgs = [r for r in StreamReader(f).records if isinstance(r, Message)]
    assert [m.data for m in msgs] == [bytes([i]) for i in range(10)] + [bytes([99])]
    assert [m.log_time for m in msgs][-2:] == [T0 + 9_000_000] * 2
    assert [m.sequence for m in msgs] == list(range(1, 12))
    assert not Bag.open(tmp_path / 'r').losses['/a'].total


def test_info_prints_what_ros2_bag_info_does(tmp_path, capsys):
    from sam_bags.cli.info import main

    _bag(tmp_path / 'b', [0.0, 0.5, 1.0])
    assert main([str(tmp_path / 'b')]) == 0
    out = capsys.readouterr().out
    assert 'Messages:          3' in out and 'Duration:          1.000000000s' in out
    assert 'Topic: /a | Type: sensor_msgs/msg/Joy | Count: 2' in out
    assert main([str(tmp_path / 'missing')]) == 1
    assert capsys.readouterr().err.startswith('ERROR:')
