"""The fault campaign on the running graph: a bad message, a burst, a second writer, a crash, a
stall or a dead bus must never throw the platform.

The real-time graph as the README starts it (sam-sim with the emulated EPOS4 drives on a
udp_multicast CAN bus, sam-winch-driver, sam-admittance, sam-wbc; separate processes), at 250 Hz
and normally scheduled, holding the arm at its start pose. Each case injects one fault from this
process and asserts the safe outcome with numbers from the simulator's ground truth
(``sim/ground_truth``): the platform's tilt, the EE's displacement from where it was, the cables'
motion. The bounds are the motion a held loop shows by itself under the same conditions (a few
tenths of a millimetre and hundredths of a degree) plus a margin, far below the tenths of a
degree and centimetres a platform thrown by one of these faults shows.

The cases here leave the graph as they found it and share one graph (module fixture); a crash, a
restart, a stall or a dead bus (on ``sam-can-hub``, a bus a process can kill) gets a graph of its
own (``test_fault_recovery.py``: one ROS domain holds one graph at a time, so those are in another
module, after this one's graph has ended).
"""

from __future__ import annotations

import os
import signal
import subprocess
import threading
import time
from collections.abc import Iterator
from typing import Any

import pytest

from sam_bringup.graph import Graph, Monitor, RunConfig, start_closed_loop
from sam_bringup.observe import settle, watch_for
from sam_node.testing import wait_for

pytestmark = [pytest.mark.ros, pytest.mark.system, pytest.mark.timeout(600)]

RATE_HZ = 250.0
#: the campaign's graph: real time, 250 Hz, normal scheduling (as a user starts it on a shared machine)
CAMPAIGN = {'sim_time': False, 'control_rate_hz': RATE_HZ, 'can_rate_hz': RATE_HZ, 'realtime_priority': 0, 'record': False}


@pytest.fixture(scope='module')
def campaign(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Graph, dict, Monitor]]:
    """One held graph for the cases that leave it as they found it."""
    monitor = Monitor(fast_topics=True)
    try:
        with Graph(tmp_path_factory.mktemp('campaign') / 'logs', say=lambda m: None) as g:
            procs = start_closed_loop(g, RunConfig('campaign', **CAMPAIGN), None, monitor, timeout=300)
            settle(monitor)
            yield g, procs, monitor
            assert not g.dead(), [(p.name, p.proc.returncode, p.output()[-2000:]) for p in g.dead()]
    finally:
        monitor.close()


def pause(seconds: float) -> None:
    """Let ``seconds`` of wall time pass: the spacing of injected messages (not a wait for a state)."""
    threading.Event().wait(seconds)


def publisher(monitor: Monitor, msg_type: type, topic: str, *, depth: int = 10) -> Any:
    """A reliable publisher of this process on ``topic`` (relative to the graph's namespace), matched."""
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    pub = monitor.node.create_publisher(msg_type, topic, QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE))
    wait_for(lambda: pub.get_subscription_count() > 0, 30, message=f'a subscriber of {topic}')
    return pub


# ----------------------------------------------------------------------------- holds today


def _bursts(kind: str) -> list[tuple[type, str, Any]]:
    """(type, topic, message) of each control topic a flood of ``kind`` goes into: NaN fields, arrays
    of the wrong length, the wrong joint names, or empty (default-constructed) messages. Each
    carries what would move the robot if it were taken (zero efforts drop the arm)."""
    from geometry_msgs.msg import WrenchStamped
    from sensor_msgs.msg import JointState

    from sam_msgs.msg import PlatformReference, WinchCommand

    nan = float('nan')
    joints = [f'lwr_joint_{i}' for i in range(1, 8)]
    if kind == 'nan':
        force, ref = WrenchStamped(), PlatformReference()
        force.wrench.force.x = nan
        ref.position.x = nan
        return [(JointState, 'arm/effort_command', JointState(name=joints, effort=[nan] * 7)),
                (WrenchStamped, 'wbc/platform_force', force),
                (PlatformReference, 'platform/reference', ref),
                (WinchCommand, 'winch/command', WinchCommand(length=[nan] * 3))]
    if kind == 'wrong_length':  # the two array-carrying control topics
        return [(JointState, 'arm/effort_command', JointState(name=joints, effort=[0.0] * 6)),
                (JointState, 'arm/effort_command', JointState(effort=[0.0] * 8)),
                (WinchCommand, 'winch/command', WinchCommand(length=[1.0] * 2)),
                (WinchCommand, 'winch/command', WinchCommand(length=[1.0] * 3, velocity=[0.0] * 5))]
    if kind == 'wrong_name':  # the one named control topic
        return [(JointState, 'arm/effort_command', JointState(name=[f'joint_{i}' for i in range(1, 8)],
                                                              effort=[0.0] * 7)),
                (JointState, 'arm/effort_command', JointState(name=[joints[0]] * 7, effort=[0.0] * 7))]
    assert kind == 'empty'
    return [(JointState, 'arm/effort_command', JointState()), (WrenchStamped, 'wbc/platform_force', WrenchStamped()),
            (PlatformReference, 'platform/reference', PlatformReference()),
            (WinchCommand, 'winch/command', WinchCommand())]


@pytest.mark.parametrize('kind', ['nan', 'wrong_length', 'wrong_name', 'empty'])
def test_input_floods_into_every_control_topic_are_rejected_and_the_last_good_input_held(campaign, kind) -> None:
    """2000 messages of one kind of nonsense into each control topic it applies to (NaN,
    wrong-length arrays, wrong joint names, empty messages): rejected, the last good input held."""
    _g, _procs, monitor = campaign
    settle(monitor)
    bursts = _bursts(kind)

    def inject() -> None:
        for typ, topic, m in bursts:
            pub = publisher(monitor, typ, topic, depth=1000)
            for _ in range(2000):
                pub.publish(m)
            monitor.node.destroy_publisher(pub)
    ex = watch_for(monitor, 2.0, inject)
    assert ex.samples > 50
    print(f'[campaign] {os.environ.get("PYTEST_CURRENT_TEST", "").split(" ")[0]}: {ex}')
    # the flood costs each consumer CPU and delays the loop on a 2-core machine the normally
    # scheduled graph already fills: a few tenths of a mm usually, up to ~10 mm and ~0.3 deg on a
    # heavily loaded machine; an accepted impossible input tilts the platform by degrees. That
    # every process is still alive afterwards, the fixture asserts
    assert ex.ee_mm < 15.0 and ex.tilt_deg < 0.5 and ex.cables_mm < 5.0, ex


def _count(d: dict | None, prefix: str) -> int:
    """The sum of a status's integer values whose key starts with ``prefix``."""
    return sum(int(v) for k, v in (d or {}).items() if k.startswith(prefix) and str(v).lstrip('-').isdigit())


WBC = 'sam_wbc: whole-body controller'
ADMITTANCE = 'sam_admittance: admittance + rigging IK'
SIM = 'sam_sim'


def _reference(x: float, y: float, z: float, stamp: Any) -> Any:
    from sam_msgs.msg import PlatformReference

    m = PlatformReference()
    m.header.frame_id = 'hook'
    m.header.stamp = stamp
    m.position.x, m.position.y, m.position.z = x, y, z
    return m


def test_a_finite_but_impossible_platform_reference_is_rejected_and_moves_nothing(campaign) -> None:
    """One [5, 5, 5], then one all-zero reference (outside the workspace), each a single message
    among sam-admittance's stream: every one sam-wbc takes is rejected, counted, and the last good
    reference kept.

    sam-wbc subscribes best effort, keep-last 1 on the wall clock, so a reference the next good one
    overwrites before it is taken is never seen: each is sent again (a new writer, 1.2 s apart, so
    never two writers within sam_node.ownership's window) until sam-wbc has taken it, which its
    ``writers seen`` count shows."""
    from rclpy.duration import Duration

    from sam_msgs.msg import PlatformReference

    _g, _procs, monitor = campaign
    settle(monitor)

    def counts() -> tuple[int, int]:
        """(writers seen, references rejected or refused as a second writer's)"""
        d = monitor.diagnostic(WBC)
        return (_count(d, 'platform/reference writers seen'),
                _count(d, 'rejected platform reference') + _count(d, 'platform/reference refused'))

    def inject() -> None:
        for pos in ((5.0, 5.0, 5.0), (0.0, 0.0, 0.0)):
            pause(1.2)  # past sam_node.ownership's window since the last new writer
            for _attempt in range(10):
                seen0, _ = counts()
                pub = publisher(monitor, PlatformReference, 'platform/reference')
                pub.publish(_reference(*pos, monitor.node.get_clock().now().to_msg()))
                assert pub.wait_for_all_acked(Duration(seconds=5)), 'the reference not delivered'
                monitor.node.destroy_publisher(pub)
                try:  # sam-wbc's next 1 Hz report says whether it took it
                    wait_for(lambda s0=seen0: counts()[0] > s0, 1.2, interval=0.05)
                    break
                except TimeoutError:
                    continue
    seen_before, rejected_before = counts()
    ex = watch_for(monitor, 3.0, inject)
    seen, rejected = counts()
    assert seen - seen_before >= 2, 'sam-wbc never took the injected references (nothing was tested)'
    assert rejected - rejected_before == seen - seen_before, monitor.diagnostic(WBC)  # each one taken, rejected
    print(f'[campaign] {os.environ.get("PYTEST_CURRENT_TEST", "").split(" ")[0]}: {ex}')
    assert ex.ee_mm < 1.0 and ex.tilt_deg < 0.1 and ex.cables_mm < 1.0, ex


def test_a_burst_of_platform_forces_moves_the_platform_no_faster_than_the_admittance_allows(campaign) -> None:
    """10 000 valid 0.2 N forces in about a second on wbc/platform_force beside sam-wbc's: never
    integrated faster than the admittance's clock (and a second writer is a conflict: held)."""
    from geometry_msgs.msg import WrenchStamped

    _g, _procs, monitor = campaign
    settle(monitor)

    def inject() -> None:
        pub = publisher(monitor, WrenchStamped, 'wbc/platform_force', depth=10_000)
        m = WrenchStamped()
        m.header.frame_id = 'hook'
        m.wrench.force.x = 0.2
        t_end = time.monotonic() + 1.0
        n = 0
        while n < 10_000 and time.monotonic() < t_end + 1.0:
            m.header.stamp = monitor.node.get_clock().now().to_msg()
            pub.publish(m)
            n += 1
        monitor.node.destroy_publisher(pub)
    ex = watch_for(monitor, 5.0, inject)
    adm = monitor.diagnostic(ADMITTANCE) or {}
    print(f'[campaign] {os.environ.get("PYTEST_CURRENT_TEST", "").split(" ")[0]}: {ex}')
    # 10 000 messages cost the consumers CPU on a machine the loop fills (as the NaN flood);
    # integrated one step each, as before, the burst threw the platform 7 deg and the EE 172 mm
    assert ex.tilt_deg < 0.5 and ex.ee_mm < 20.0 and ex.cables_mm < 20.0, (ex, adm)


def test_a_second_writer_on_the_effort_command_holds_the_arm(campaign) -> None:
    """Zero efforts at 10 Hz on arm/effort_command beside sam-wbc's for 2 s: sam-sim sees two
    writers, refuses both and holds the arm; ERROR on its /diagnostics."""
    from sensor_msgs.msg import JointState

    from sam_description import load_config

    _g, _procs, monitor = campaign
    settle(monitor)
    names = list(load_config().arm.joint_names)
    before = _count(monitor.diagnostic(SIM), '/sam/arm/effort_command writer conflicts')

    def inject() -> None:
        pub = publisher(monitor, JointState, 'arm/effort_command')
        m = JointState(name=names, effort=[0.0] * 7)
        for _ in range(20):
            pub.publish(m)
            pause(0.1)
        monitor.node.destroy_publisher(pub)
    ex = watch_for(monitor, 2.0, inject)
    wait_for(lambda: _count(monitor.diagnostic(SIM), '/sam/arm/effort_command writer conflicts') > before, 10,
             interval=0.1, message='sam-sim to report the two writers')
    print(f'[campaign] {os.environ.get("PYTEST_CURRENT_TEST", "").split(" ")[0]}: {ex}')
    # the intruder's first message acts (a writer is told from a successor at its second one) until
    # sam-wbc's next command; on a loaded 2-core machine the real-time loop can leave it in effect for
    # tens of ms (a few mm). Unguarded, the zero efforts drop the arm by tens of mm within 0.2 s
    assert ex.ee_mm < 10.0 and ex.tilt_deg < 0.2, ex


def test_an_injected_following_error_is_named_the_others_stop_and_recover_brings_them_back(campaign) -> None:
    """`python -m sam_sim.fault_injection following_error 2` on the running graph (as an integrator
    rehearses it): the driver names drive 2's 0x8611, the other drives quick-stop, the platform
    stays level; `~/recover` on the driver enables them all again."""
    from sam_msgs.msg import DriveStatus
    from sam_node.testing import venv_bin

    _g, _procs, monitor = campaign
    settle(monitor)
    py = str(venv_bin('python'))

    def inject() -> None:
        out = subprocess.run([py, '-m', 'sam_sim.fault_injection', 'following_error', '2'], capture_output=True,
                             text=True, timeout=120, check=False)
        assert out.returncode == 0, out.stdout + out.stderr

        def named() -> bool:
            st = monitor.get('winch/status')
            return bool(st is not None and not st.enabled
                        and any(d.node_id == 2 and d.error_code == 0x8611 for d in st.drives))
        wait_for(named, 10, interval=0.01, message='winch/status to name drive 2 following error')
    ex = watch_for(monitor, 1.0, inject)
    st = monitor.get('winch/status')
    assert all(d.state != DriveStatus.STATE_OPERATION_ENABLED for d in st.drives), st
    print(f'[campaign] {os.environ.get("PYTEST_CURRENT_TEST", "").split(" ")[0]}: {ex}')
    assert ex.tilt_deg < 0.1 and ex.ee_mm < 5.0, ex  # the platform stops where it is
    monitor.call_trigger('sam_winch_driver/recover', 30)

    def enabled() -> bool:
        s = monitor.get('winch/status')
        return bool(s is not None and s.enabled and all(d.state == DriveStatus.STATE_OPERATION_ENABLED
                                                        for d in s.drives))
    wait_for(enabled, 30, interval=0.05, message='every drive enabled after ~/recover')


# ----------------------------------------------------------------------------- last: a process of its own dies


def test_a_recorder_killed_mid_run_is_recovered_losing_only_its_open_chunk(campaign, tmp_path) -> None:
    """sam-record beside the running graph, kill -9 once it has closed chunks, then
    ``sam-record --recover`` (bags/README.md): the bag opens in two independent readers (rosbags,
    mcap_ros2), every message decodes, and it keeps the run up to the last chunk (``--chunk-interval``,
    1 s): its last message within the chunk interval of the kill, with a margin. Last in the module: the killed recorder's
    subscriptions linger in the graph until the middleware drops them."""
    import re

    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.highlevel import AnyReader

    from sam_node.testing import venv_bin

    g, _procs, monitor = campaign
    settle(monitor)
    bag = tmp_path / 'killed'
    rec = g.start('sam-record', '-o', str(bag), '--status-interval', '0.5', name='sam-record-killed',
                  ready=r'(?i)record', realtime_priority=0)
    rec.wait_for_output(r'on disk [1-9]\d* in ([3-9]|\d\d+) chunks', 120)
    pause(0.5)  # into the next chunk
    t_kill_ns = time.time_ns()
    rec.send_signal(signal.SIGKILL)
    wait_for(lambda: not rec.alive(), 10, message='sam-record killed')
    g.procs.remove(rec)
    assert not (bag / 'metadata.yaml').exists(), 'a killed recorder wrote its metadata (nothing to recover)'
    t0 = time.monotonic()
    out = subprocess.run([str(venv_bin('sam-record')), '--recover', str(bag)], capture_output=True, text=True,
                         timeout=300, check=False)
    recover_s = time.monotonic() - t0
    assert out.returncode == 0, out.stdout + out.stderr
    assert (bag / 'metadata.yaml').exists(), out.stdout + out.stderr
    stamps: list[int] = []
    topics: dict[str, int] = {}
    with AnyReader([bag]) as reader:
        for conn, t, raw in reader.messages():
            reader.deserialize(raw, conn.msgtype)
            stamps.append(t)
            topics[conn.topic] = topics.get(conn.topic, 0) + 1
    n_mcap = 0
    for f in sorted(bag.glob('*.mcap')):
        with f.open('rb') as fh:
            for _s, _c, _m, _decoded in make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
                n_mcap += 1
    assert n_mcap == len(stamps) > 0, (n_mcap, len(stamps))
    lost_s = (t_kill_ns - max(stamps)) * 1e-9
    span_s = (max(stamps) - min(stamps)) * 1e-9
    gt = topics.get(f'{monitor.namespace}/sim/ground_truth', 0)
    status = re.findall(r'on disk (\d+) in (\d+) chunks', rec.output())
    print(f'[campaign] {os.environ.get("PYTEST_CURRENT_TEST", "").split(" ")[0]}: recovered {len(stamps)} messages '
          f'of {len(topics)} topics over {span_s:.2f} s ({gt} ground truths; last status: on disk {status[-1]}), '
          f'the last {lost_s:.3f} s before the kill lost; --recover took {recover_s:.2f} s')
    # what a kill -9 can lose: the open chunk (--chunk-interval, 1 s by default) and the 0.1 s held
    # back for ordering (bags/README.md), plus 0.4 s for a loaded 2-core machine's late writer thread
    assert 0.0 <= lost_s < 1.5, f'the recovered bag ends {lost_s:.3f} s before the kill'
    assert span_s > 2.0, span_s  # three closed chunks of about a second each, and what came before them
    # everything the recorder had reported on disk (closed chunks) at its last status before the kill
    assert len(stamps) >= int(status[-1][0]), (len(stamps), status[-1])
    assert gt > 0, topics
