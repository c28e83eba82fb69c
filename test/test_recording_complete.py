"""The demo's graph recorded by sam-record beside a busy loop on every core.

On simulation time: sent = recorded, per topic. On the real-time graph, which leaves the normally
scheduled recorder too little CPU beside the busy loops (README, Known limits): every message
not recorded is counted. Every node reports on ``/diagnostics`` how many messages it has sent on each topic
(``sam_node.sent``); sam-record writes each message's publication sequence number into the
bag. After the run, for each topic under ``/sam``, the bag (read with ``mcap``, not our reader)
must hold every number from the first it recorded up to the count the publisher last reported
(on simulation time: nothing sent in that window is missing). The window starts at the topic's first message on
simulation time (the simulator starts paused until the recorder has subscribed); on the wall
clock the recorder subscribes once it discovers a publisher, so a topic's first messages may
precede it and the window starts at the first one recorded. Every message then decodes with
``rosbags`` and with ``mcap_ros2``, and each file is as ``ros2 bag`` writes it (log-time order,
summary counts, the 'rosbag2' metadata record with the final counts).

Both graphs run with a normally scheduled busy loop per core beside them
(``sam_node.testing.busy_loops``): the machine a user runs the demo on is rarely idle.
"""

from __future__ import annotations

import signal
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

from sam_bags.reader import Bag
from sam_bags.completeness import completeness
from sam_node.testing import busy_loops, wait_for
from sam_bringup.graph import Graph, Monitor, RunConfig, start_closed_loop, wait_exit
import itertools

pytestmark = [pytest.mark.ros, pytest.mark.system, pytest.mark.timeout(900)]

#: every topic the loop publishes under /sam (and sam-record records by default)
LOOP_TOPICS = ('/sam/arm/joint_states', '/sam/platform/imu', '/sam/sim/ground_truth', '/sam/arm/effort_command',
               '/sam/wbc/platform_force', '/sam/wbc/state', '/sam/platform/reference', '/sam/winch/command',
               '/sam/winch/joint_states', '/sam/winch/status', '/sam/ee/target_pose')
TARGETS = '/sam/ee/target_pose'
JOINTS = '/sam/arm/joint_states'
#: the longest the recorder is stopped [s of wall time]: well inside Fast DDS's participant lease
#: (20 s), past which the writers take a silent reader for dead and drop what it has not acknowledged
STALL_MAX_S = 8.0


def _trajectory(sim_time: bool, duration_s: float, *, hold_final: bool) -> list[str]:
    return ['-p', 'shape:=lateral', '-p', 'amplitude_m:=0.05', '-p', f'duration_s:={duration_s}', '-p',
            'repetitions:=1', '-p', 'start_delay_s:=0.2', '-p', f'hold_final:={str(hold_final).lower()}',
            *(['-p', 'use_sim_time:=true'] if sim_time else [])]


def _record_the_graph(tmp_path: Path, monitor: Monitor, run: RunConfig, duration_s: float, *,
                      hold_final: bool = False, stall_recorder_for: int = 0,
                      stalled: list[int] | None = None) -> tuple[Path, dict]:
    """Run the loop + a trajectory with the recorder, beside a busy loop per core; return the bag
    and the publishers' last reported counts (taken while the recorder still runs).

    ``hold_final``: the trajectory keeps publishing its final pose instead of exiting, so that its
    topic is counted like the loop's. A recorder that loses messages can lose a topic's last ones
    to a publisher that exits, and no later number would show the gap.

    ``stall_recorder_for``: the recorder's process is stopped (SIGSTOP) once the trajectory runs,
    until sam-sim has sent this many more joint states or for ``STALL_MAX_S`` of wall time,
    whichever comes first, then continued; ``stalled`` gets the joint states sent meanwhile.
    """
    bag = tmp_path / 'bag'
    with busy_loops(), Graph(tmp_path / 'logs', say=lambda m: None) as g:
        procs = start_closed_loop(g, run, bag, monitor, timeout=300)
        traj = g.start('sam-trajectory', '--ros-args', *_trajectory(run.sim_time, duration_s, hold_final=hold_final),
                       name='sam-trajectory', ready=r"trajectory '", timeout=300)  # imports beside busy loops
        if stall_recorder_for:
            start = monitor.sent().get(JOINTS, 0)
            procs['record'].send_signal(signal.SIGSTOP)
            t_end = time.monotonic() + STALL_MAX_S
            try:
                wait_for(lambda: monitor.sent().get(JOINTS, 0) >= start + stall_recorder_for or time.monotonic() > t_end,
                         STALL_MAX_S + 10, interval=0.1)
            finally:
                procs['record'].send_signal(signal.SIGCONT)
            if stalled is not None:
                stalled.append(monitor.sent().get(JOINTS, 0) - start)
        if hold_final:
            traj.wait_for_output('holding the final pose', 600)
            sent = monitor.counted_window(LOOP_TOPICS)
        else:
            assert wait_exit(traj, 600) == 0, traj.output()[-2000:]
            # the counts reported after the trajectory ended (its own last report came before its
            # exit, and counts its last target): the window covers the whole path
            sent = monitor.counted_window([t for t in LOOP_TOPICS if t != TARGETS])
            sent[TARGETS] = monitor.sent()[TARGETS]
            wait_for(lambda: monitor.recorded_sequence(TARGETS) >= sent[TARGETS], 60, interval=0.1,
                     message=f'sam-record to receive {TARGETS} number {sent[TARGETS]}')
        g.stop(traj)
        assert not g.dead(), [p.name for p in g.dead()]
        # the loop first (in reverse start order: the recorder after it), so that a recorder the
        # loaded machine has left behind gets the CPU to write what it took before it closes
        codes = g.stop_all()
        assert codes['sam-record'] == 0, procs['record'].output()[-3000:]
    return bag, sent


def _assert_complete(bag: Path, sent: dict) -> dict:
    assert set(sent) == set(LOOP_TOPICS), sorted(set(LOOP_TOPICS) - set(sent))
    report = completeness(bag, sent)
    lines = '\n'.join(c.line() for c in report.values())
    assert all(c.missing == 0 and not c.ambiguous for c in report.values()), lines
    assert all(c.recorded > 0 for c in report.values()), lines
    losses = Bag.open(bag).losses  # the recorder's own count agrees: nothing lost
    assert losses and not any(v.any for v in losses.values()), losses
    return report


def _assert_every_message_decodes(bag: Path) -> int:
    """rosbags' deserializer and mcap_ros2's decoder on every message of the bag; return the count."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.highlevel import AnyReader

    n_rosbags = 0
    with AnyReader([bag]) as reader:
        for conn, _t, raw in reader.messages():
            reader.deserialize(raw, conn.msgtype)
            n_rosbags += 1
    n_mcap = 0
    for f in sorted(bag.glob('*.mcap')):
        with f.open('rb') as fh:
            for _s, _c, _m, _decoded in make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
                n_mcap += 1
    assert n_rosbags == n_mcap == Bag.open(bag).message_count > 0
    return n_mcap


def _assert_mcap_as_ros2_bag_writes_it(bag: Path) -> None:
    """Per file, read with ``mcap``: messages in log-time order, the summary's counts those of the
    messages, the last 'rosbag2' metadata record with the bag's final counts (as ``ros2 bag``)."""
    import yaml
    from mcap.reader import make_reader

    files = sorted(bag.glob('*.mcap'))
    totals: dict[str, int] = {}
    for f in files:
        with f.open('rb') as fh:
            reader = make_reader(fh)
            summary = reader.get_summary()
            counts: dict[int, int] = {}
            last = -1
            for _s, channel, message in reader.iter_messages(log_time_order=False):  # as written
                assert message.log_time >= last, (f.name, channel.topic, message.log_time, last)
                last = message.log_time
                counts[channel.id] = counts.get(channel.id, 0) + 1
            assert dict(summary.statistics.channel_message_counts) == counts
            assert summary.statistics.message_count == sum(counts.values())
            for cid, n in counts.items():
                totals[summary.channels[cid].topic] = totals.get(summary.channels[cid].topic, 0) + n
            records = [r for r in reader.iter_metadata() if r.name == 'rosbag2']
        assert records, f.name
    inner = yaml.safe_load(records[-1].metadata['serialized_metadata'])
    assert {t['topic_metadata']['name']: t['message_count'] for t in inner['topics_with_message_count']} == totals
    assert inner['message_count'] == sum(totals.values())
    assert 'losses' in inner['custom_data']


def test_sim_time_graph_records_every_message_sent(tmp_path: Path, monitor: Monitor) -> None:
    bag, sent = _record_the_graph(tmp_path, monitor, RunConfig('complete', record=True), 2.0)
    report = _assert_complete(bag, sent)
    # the simulation started once the recorder had subscribed: its topics from their first message
    for topic in ('/sam/arm/joint_states', '/sam/platform/imu', '/sam/sim/ground_truth'):
        assert report[topic].first == 1, report[topic].line()
    assert report['/sam/arm/joint_states'].sent > 1000  # more than 2 s of simulation at 500 Hz
    _assert_every_message_decodes(bag)
    _assert_mcap_as_ros2_bag_writes_it(bag)


def test_sim_time_graph_records_every_message_across_a_stopped_recorder(tmp_path: Path, monitor: Monitor) -> None:
    """The recorder's process stopped (SIGSTOP) while the loop sends 1000 joint states (2 s of
    simulation, 100 times the joint states' keep-last depth on the wall clock), or for 8 s of wall
    time on a slow machine: the loop's keep-all writers keep what it has not acknowledged, and the
    bag still holds every message sent."""
    stalled: list[int] = []
    bag, sent = _record_the_graph(tmp_path, monitor, RunConfig('stalled', record=True), 6.0, stall_recorder_for=1000,
                                  stalled=stalled)
    assert stalled and stalled[0] >= 100, stalled  # at least ten times the old keep-last depth went by
    _assert_complete(bag, sent)


def test_real_time_graph_counts_every_message_it_did_not_record(tmp_path: Path, monitor: Monitor) -> None:
    """The real-time graph (500 Hz, SCHED_FIFO where permitted) beside a busy loop per core leaves
    the normally scheduled recorder too little CPU to take everything (README, Known limits); what
    it misses is never silent: its own count per topic is exactly the gaps in the bag's numbers,
    and the publishers' counts agree with what the bag holds plus those gaps."""
    from sam_bags.completeness import sequences

    run = RunConfig('complete_rt', record=True, sim_time=False)
    bag, sent = _record_the_graph(tmp_path, monitor, run, 10.0, hold_final=True)
    assert set(sent) == set(LOOP_TOPICS), sorted(set(LOOP_TOPICS) - set(sent))
    report = completeness(bag, sent)
    losses = Bag.open(bag).losses
    seqs = sequences(bag, sent)
    for topic, c in report.items():
        numbers = sorted(seqs[topic])
        gaps = sum(b - a - 1 for a, b in itertools.pairwise(numbers) if b > a)
        if losses[topic].counted:
            assert losses[topic].lost == gaps, (topic, losses[topic], gaps)  # counted, exactly
            assert c.missing <= gaps, c.line()  # every message missing in the window is counted
        assert c.recorded > 0, c.line()
    assert report['/sam/arm/joint_states'].sent > 5000  # more than 10 s at 500 Hz
    _assert_every_message_decodes(bag)
    _assert_mcap_as_ros2_bag_writes_it(bag)
