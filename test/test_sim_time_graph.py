"""End to end on simulation time: the graph as `make demo` runs it by default, every node a process.

sam-sim in lockstep owns ``/clock``; sam-winch-driver, sam-admittance, sam-wbc, sam-trajectory and
sam-record run with ``use_sim_time``. What must hold, whatever the machine's speed or load:
- no missed cycle (every simulator step had the controller's answer and the master's SYNC);
- one clock in the bag: every log time and every header stamp is simulation time (read with
  ``mcap`` and ``mcap_ros2``, not our reader);
- a node that stops answering stops the run with an error naming the missing input, instead of
  hanging the graph in silence.
"""

from __future__ import annotations

import signal
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

from sam_node.testing import wait_for
from sam_bringup.graph import Graph, Monitor, RunConfig, start_closed_loop, wait_exit

pytestmark = [pytest.mark.ros, pytest.mark.system, pytest.mark.timeout(600)]

TRAJECTORY = ['-p', 'shape:=lateral', '-p', 'amplitude_m:=0.05', '-p', 'duration_s:=2.0', '-p', 'repetitions:=1',
              '-p', 'start_delay_s:=0.2', '-p', 'hold_final:=false', '-p', 'use_sim_time:=true']


def _sim_counters(monitor: Monitor, after: int = -1) -> dict:
    """sam-sim's next /diagnostics with more steps than ``after``."""
    out: dict = {}

    def fresh() -> bool:
        d = monitor.diagnostic('sam_sim')
        if d is None or int(d.get('command_steps', -1)) <= after:
            return False
        out.update(d)
        return True

    wait_for(fresh, 30, interval=0.1, message='sam-sim diagnostics')
    return out


def test_sim_time_graph_misses_no_cycle_and_records_on_one_clock(tmp_path: Path, monitor: Monitor) -> None:
    bag = tmp_path / 'bag'
    with Graph(tmp_path / 'logs', say=lambda m: None) as g:
        procs = start_closed_loop(g, RunConfig('sim_time', record=True), bag, monitor, timeout=180)
        d0 = _sim_counters(monitor)
        traj = g.start('sam-trajectory', '--ros-args', *TRAJECTORY, name='sam-trajectory', ready=r"trajectory '")
        assert wait_exit(traj, 300) == 0, traj.output()[-2000:]
        g.stop(traj)  # finished by design
        d1 = _sim_counters(monitor, int(d0['command_steps']))
        assert not g.dead(), [p.name for p in g.dead()]
        t_end = float(d1['sim_time_s'])
        g.stop(procs['record'])
        codes = g.stop_all()
    assert d1['mode'] == 'lockstep'
    assert int(d1['command_steps']) > 1000  # more than 2 s of sim time at 500 Hz were controlled
    assert int(d1['commands_missed']) == 0, d1
    assert int(d1['lockstep_timeouts']) == 0, d1
    assert all(c in (0, -2) for c in codes.values()), codes

    # one clock: every log time and header stamp in [0, the sim time at the end] (wall clock would be ~1.8e9 s)
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    files = sorted(bag.glob('*.mcap'))
    assert files
    counts: dict[str, int] = {}
    first: dict[str, float] = {}
    for f in files:
        with f.open('rb') as fh:
            for _schema, channel, message, decoded in make_reader(fh, decoder_factories=[DecoderFactory()]) \
                    .iter_decoded_messages():
                counts[channel.topic] = counts.get(channel.topic, 0) + 1
                assert 0 <= message.log_time <= (t_end + 5.0) * 1e9, (channel.topic, message.log_time)
                header = getattr(decoded, 'header', None)
                if header is not None:
                    stamp = header.stamp.sec + header.stamp.nanosec * 1e-9
                    assert 0.0 <= stamp <= t_end + 5.0, (channel.topic, stamp)
                    first[channel.topic] = min(first.get(channel.topic, stamp), stamp)
    for topic in ('/sam/arm/joint_states', '/sam/sim/ground_truth', '/sam/winch/joint_states',
                  '/sam/ee/target_pose', '/sam/platform/reference'):
        assert counts.get(topic, 0) > 0, (topic, counts)
    # the simulator started paused until the recorder had subscribed: the bag holds the first step
    # of every topic of the loop (t = 0; the first CAN cycle and wbc/state at their first slot)
    for topic in ('/sam/arm/joint_states', '/sam/sim/ground_truth', '/sam/platform/imu', '/sam/winch/joint_states',
                  '/sam/winch/status', '/sam/platform/reference', '/sam/wbc/state'):
        assert first.get(topic, 1.0) <= 0.02, (topic, first.get(topic))


def _by_stamp(bag: Path, topic: str) -> dict[int, bytes]:
    """The bag's messages on ``topic`` by header stamp [ns] (read with ``mcap``, raw CDR)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out: dict[int, bytes] = {}
    for f in sorted(bag.glob('*.mcap')):
        with f.open('rb') as fh:
            for _s, _c, message, decoded in make_reader(fh, decoder_factories=[DecoderFactory()]) \
                    .iter_decoded_messages(topics=[topic]):
                out[decoded.header.stamp.sec * 1_000_000_000 + decoded.header.stamp.nanosec] = bytes(message.data)
    return out


def _ground_truth(bag: Path) -> dict[int, bytes]:
    return _by_stamp(bag, '/sam/sim/ground_truth')


def test_two_runs_of_an_experiment_are_bit_identical(tmp_path: Path, monitor: Monitor) -> None:
    """The same short experiment 1 twice, every node a process: the same ground truth, bit for bit.
    The first run has no sam-state-publisher: a viewer's node on the graph changes nothing the
    loop computes."""
    import re

    sim_end = 3.0
    runs = []
    for i in range(2):
        bag = tmp_path / f'run{i}'
        with Graph(tmp_path / f'logs{i}', say=lambda m: None) as g:
            # anchored at 0.5 s of sim time, each target sent 0.5 s ahead (within the start delay): the
            # trajectory's process may lag the simulation by that much without a target coming late
            traj = g.start('sam-trajectory', '--ros-args', *TRAJECTORY, '-p', 'anchor_at_s:=0.5', '-p', 'lead_s:=0.5',
                           '-p', 'start_delay_s:=0.6', name='sam-trajectory', ready=r"trajectory '")
            procs = start_closed_loop(g, RunConfig(f'det{i}', sim={'duration_s': sim_end}, state_publisher=i == 1),
                                      bag, monitor, timeout=180)
            assert wait_exit(procs['sim'], 400) == 0, procs['sim'].output()[-2000:]
            digest = re.search(r'digest=([0-9a-f]{64})', procs['sim'].output())
            wbc = monitor.diagnostic('sam_wbc: whole-body controller') or {}
            assert ('state_publisher' in procs) == (i == 1), sorted(procs)
            g.stop(procs['record'])
            traj_out = traj.output()
            g.stop_all()
        assert digest, procs['sim'].output()[-2000:]
        assert 'anchored on the measured EE pose' in traj_out, traj_out[-2000:]
        runs.append((digest.group(1), _ground_truth(bag), wbc))
    (d0, gt0, w0), (d1, gt1, w1) = runs
    assert w0.get('late_targets') == '0' and w1.get('late_targets') == '0', (w0, w1)
    assert w0.get('reference_wait_timeouts') == '0' and w1.get('reference_wait_timeouts') == '0', (w0, w1)
    assert d0 == d1, 'the final states differ'
    common = sorted(set(gt0) & set(gt1))
    # 100 Hz; the recorder subscribes after discovering the topics and can miss the first few
    # hundred ms of a run (its losses are counted elsewhere): compare what both bags hold
    assert len(common) > 0.5 * sim_end * 100, (len(gt0), len(gt1))
    different = [t for t in common if gt0[t] != gt1[t]]
    assert not different, f'{len(different)} of {len(common)} ground-truth messages differ, the first at {different[0]} ns'


def test_two_teleoperated_runs_are_bit_identical(tmp_path: Path, monitor: Monitor) -> None:
    """The pick and place's Joy bag through sam-replay and sam-teleop twice, every node a process:
    the same EE targets and the same ground truth, bit for bit (the sticks act at their stamps)."""
    import re

    import numpy as np
    from rclpy.serialization import deserialize_message

    from geometry_msgs.msg import PoseStamped

    joy = ROOT / 'bags' / 'samples' / 'pick_and_place_joy'
    sim_end = 4.0
    clock = ['--ros-args', '-p', 'use_sim_time:=true']
    runs = []
    for i in range(2):
        bag = tmp_path / f'tele{i}'
        with Graph(tmp_path / f'logs{i}', say=lambda m: None) as g:
            # the grid from 0.5 + 2 x 0.5 s; the bag from its 2.5 s (the arm moves from ~3.2 s) at sim 1.0 s
            g.start('sam-teleop', *clock, '-p', 'anchor_at_s:=0.5', '-p', 'lead_s:=0.5', name='sam-teleop',
                    ready='teleop: hold')
            g.start('sam-replay', str(joy), '--start-offset', '2.5', '--wait-for-subscribers', '10', '--start-at',
                    '1.0', '--lead', '1.0', '--restamp', *clock, name='sam-replay', ready=' -> ')
            procs = start_closed_loop(g, RunConfig(f'tele{i}', sim={'duration_s': sim_end}), bag, monitor, timeout=180)
            assert wait_exit(procs['sim'], 400) == 0, procs['sim'].output()[-2000:]
            digest = re.search(r'digest=([0-9a-f]{64})', procs['sim'].output())
            teleop = next((d for n, d in monitor.diagnostics.items() if 'teleop' in n), {})
            g.stop(procs['record'])
            g.stop_all()
        assert digest, procs['sim'].output()[-2000:]
        assert teleop.get('late_inputs') == '0', teleop
        runs.append((digest.group(1), _ground_truth(bag), _by_stamp(bag, '/sam/ee/target_pose')))
    (d0, gt0, tg0), (d1, gt1, tg1) = runs
    # the operator really moved the arm: the targets went several cm
    first, last = (deserialize_message(tg0[k], PoseStamped).pose.position for k in (min(tg0), max(tg0)))
    assert np.hypot(last.x - first.x, last.y - first.y) > 0.02, (first, last)
    assert tg0 == tg1, f'{len(set(tg0) ^ set(tg1))} target stamps differ'
    assert d0 == d1, 'the final states differ'
    assert gt0 == gt1


def test_experiment1_meets_the_papers_bars_on_simulation_time(tmp_path: Path, monitor: Monitor) -> None:
    """The headline of `make demo`, on a shorter path: the arm's weight shifted 15 cm sideways and
    back in 8 s (2.9 times the demo's peak speed), winches on, every node a process on simulation
    time. The bag, analysed as sam-analyze does, must meet the paper's hardware figures over the
    whole run, the motion included: horizontal COM < 0.77 / 0.85 mm (x / y), tilt < 0.1 deg."""
    import math

    from sam_bags.reader import Bag
    from sam_bags.analysis import analyse
    from sam_bags.run_data import load_run

    bag = tmp_path / 'run'
    path = ['-p', 'shape:=lateral', '-p', 'amplitude_m:=0.15', '-p', 'duration_s:=8.0', '-p', 'repetitions:=1',
            '-p', 'start_delay_s:=1.0', '-p', 'hold_final:=false', '-p', 'use_sim_time:=true',
            '-p', 'anchor_at_s:=0.5', '-p', 'lead_s:=0.5']
    with Graph(tmp_path / 'logs', say=lambda m: None) as g:
        g.start('sam-trajectory', '--ros-args', *path, name='sam-trajectory', ready=r"trajectory '")
        procs = start_closed_loop(g, RunConfig('headline', sim={'duration_s': 11.0}), bag, monitor, timeout=180)
        assert wait_exit(procs['sim'], 500) == 0, procs['sim'].output()[-2000:]
        wbc = monitor.diagnostic('sam_wbc: whole-body controller') or {}
        g.stop(procs['record'])
        g.stop_all()
    assert wbc.get('late_targets') == '0', wbc
    data = load_run(Bag.open(bag))
    assert data.time_source == 'header', data.notes  # one clock: the stamps are the time axis
    m = analyse(data).metrics
    # the platform really moved under the arm's weight
    assert max(m['platform_displacement_max_x_m'], m['platform_displacement_max_y_m']) > 5e-3, m
    assert m['com_dx_max_abs_m'] < 0.77e-3 and m['com_dy_max_abs_m'] < 0.85e-3, m
    assert math.degrees(m['tilt_imu_max_rad']) < 0.1, m
    # and our own goal, 0.5 mm (the largest offset is the home pose's at the start, before the
    # COM target's ramp removes it)
    assert max(m['com_dx_max_abs_m'], m['com_dy_max_abs_m']) < 0.5e-3, m


def test_a_node_on_the_wall_clock_is_named(tmp_path: Path, monitor: Monitor) -> None:
    """A node started without use_sim_time in the lockstep graph: sam-sim names it on /diagnostics."""
    with Graph(tmp_path / 'logs', say=lambda m: None) as g:
        procs = start_closed_loop(g, RunConfig('clock', record=False), None, monitor, timeout=180)
        # the same on the wall clock, held at its end: it keeps publishing /diagnostics (1 Hz) until
        # sam-sim has matched its publisher, however slow discovery is on a loaded machine
        wall = [a if a != 'hold_final:=false' else 'hold_final:=true'
                for a in TRAJECTORY if a != 'use_sim_time:=true'][:-1]
        g.start('sam-trajectory', '--ros-args', *wall, name='sam-trajectory', ready=r"trajectory '")

        def named() -> bool:
            d = monitor.diagnostic('sam_sim') or {}
            return 'sam_trajectory' in d.get('wrong_clock', '')

        wait_for(named, 60, interval=0.2, message="sam-sim's diagnostics naming the node on the wall clock")
        d = monitor.diagnostic('sam_sim') or {}
        out = procs['sim'].output()
        g.stop_all()
    assert 'sam_winch_driver' not in d['wrong_clock'] and 'sam_wbc' not in d['wrong_clock'], d['wrong_clock']
    assert 'sam_trajectory: /diagnostics stamped' in out and 'use_sim_time' in out, out[-2000:]


def _first_clock(timeout: float) -> int:
    """The first /clock [ns] a subscription created now receives (its own context and node)."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rosgraph_msgs.msg import Clock
    from sam_node.testing import spin_until

    ctx = Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node('late_clock_reader', context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    got: list[int] = []
    node.create_subscription(Clock, '/clock', lambda m: got.append(m.clock.sec * 10**9 + m.clock.nanosec), 10)
    try:
        spin_until(ex, lambda: got, timeout, message='a /clock while the simulation waits')
        return got[0]
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


def test_a_controller_that_stops_answering_stops_the_run_naming_it(tmp_path: Path, monitor: Monitor) -> None:
    with Graph(tmp_path / 'logs', say=lambda m: None) as g:
        procs = start_closed_loop(g, RunConfig('stall', record=False, sim={'lockstep_timeout_s': 8.0}), None,
                                  monitor, timeout=180)
        procs['wbc'].send_signal(signal.SIGSTOP)  # alive, silent
        try:
            def named() -> bool:
                d = monitor.diagnostic('sam_sim') or {}
                return 'arm/effort_command' in d.get('waiting_for', '')

            wait_for(named, 20, interval=0.1, message="sam-sim's diagnostics naming the missing effort command")
            # a /clock reader that comes while the step waits gets the step's time all the same
            # (the simulator publishes it again while it waits): no node misses the time it needs
            late = _first_clock(timeout=5.0)
            gt = monitor.get('sim/ground_truth')
            assert late >= gt.header.stamp.sec * 10**9 + gt.header.stamp.nanosec
            rc = wait_exit(procs['sim'], 30)
        finally:
            procs['wbc'].send_signal(signal.SIGCONT)
        out = procs['sim'].output()
        g.stop(procs['sim'])
    assert rc == 1, out[-2000:]
    assert 'waited lockstep_timeout_s = 8 s for /sam/arm/effort_command answering the state of t =' in out, \
        out[-2000:]
