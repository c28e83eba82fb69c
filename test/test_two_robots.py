"""Two SAMs in one ROS domain, without cross-talk: everything of a robot is under its namespace.

Two simulation-time graphs (the lockstep ``make demo`` runs: sim, driver, admittance, wbc,
state publisher, recorder, plus a trajectory and a teleop each), one under ``/sam``, one under
``/sam2``, each on a CAN bus of its own (``udp_multicast``, a UDP port per graph), run the same
short experiment at the same time in this test's ROS domain. ROS has one ``/clock`` per domain
and each graph has a simulator of its own, so the second graph follows ``/sam2/clock``
(``-r /clock:=/sam2/clock`` on every one of its processes, :class:`sam_bringup.graph.Graph`
``clock_topic``). What must hold:

- each robot's ``tf``, ``tf_static``, ``robot_description`` and ``wbc/robot_description`` have
  one publisher, that robot's; nothing publishes the global ``/robot_description``; each clock
  has one publisher, its simulator, and only its own graph's nodes subscribe to it;
- a Joy message on ``/sam2/joy`` moves the second robot's teleop target and not the first's;
- the two runs, the same scenario on simulation time, end in the same final state (sam-sim's
  digest) with the same ground truth, bit for bit, as two runs of one graph do
  (``test/test_sim_time_graph.py``): neither graph steered or clocked the other;
- each bag holds its own robot's topics only, ``tf``/``tf_static``/``robot_description`` included,
  no clock;
- each viewer sees its own robot: a ``sam-foxglove`` per graph (in its namespace, on its clock, a
  free port each), read by the repository's Foxglove protocol client
  (:class:`sam_viz.foxglove_client.FoxgloveClient`), advertises its own robot's channels only, and
  every FrameTransforms it sends is a ``tf`` message of its own robot's bag (the stamp and every
  transform) with that bag's ``tf_static``, its scene's cables the lengths of a
  ``winch/joint_states`` of its own bag. Both robots run the same scenario and share frame names
  (namespaced tf, no frame prefix), so what tells the streams apart are the stamps: each state
  publisher samples its simulation at ticks of its own wall clock, and the check requires stamps
  the other robot's ``tf`` never carried.

And, where the machine lets this user make network namespaces: sam-teleop and sam-record in a
network namespace of their own find the robot's graph over DDS (a veth link between two network
namespaces, discovery on the subnet) and record and drive it.
"""

from __future__ import annotations

import math
import os
import re
import shutil
import subprocess
import threading
import time
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import pytest

from sam_bringup.graph import Graph, Monitor, RunConfig, free_port, start_closed_loop, wait_exit
from sam_node.testing import wait_for

pytestmark = [pytest.mark.ros, pytest.mark.system, pytest.mark.timeout(1500)]

#: (namespace, clock topic) of each robot: the first on ROS's /clock, the second on its own
ROBOTS = (('/sam', '/clock'), ('/sam2', '/sam2/clock'))
#: anchored at 0.5 s of sim time, each target 0.5 s ahead: the run does not depend on when the
#: trajectory's process got going (test_sim_time_graph.py)
TRAJECTORY = ['-p', 'shape:=lateral', '-p', 'amplitude_m:=0.05', '-p', 'duration_s:=2.0', '-p', 'repetitions:=1',
              '-p', 'start_delay_s:=0.6', '-p', 'hold_final:=false', '-p', 'use_sim_time:=true',
              '-p', 'anchor_at_s:=0.5', '-p', 'lead_s:=0.5']
#: the teleop's targets go to a topic sam-wbc does not follow: the Joy sent to one robot must not
#: change the experiment both run
TELEOP = ['-p', 'use_sim_time:=true', '-r', 'ee/target_pose:=joy_check/target_pose']
SIM_END_S = 12.0
#: sam-foxglove beside each graph, on the graph's clock; a viewer's rate, low on a 2-core machine
VIEW = ['-p', 'use_sim_time:=true', '-p', 'rate_hz:=10.0']
#: its channels, relative to the robot's namespace (sam_viz.foxglove_view)
VIEW_CHANNELS = ('tf', 'robot_description', 'foxglove/scene', 'foxglove/com', 'foxglove/tilt', 'winch/joint_states',
                 'winch/status', 'wbc/state')


def _stamp_ns(msg: Any) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def _by_stamp(bag: Path, topic: str) -> dict[int, bytes]:
    """The bag's messages on ``topic`` by header stamp [ns] (read with ``mcap``, raw CDR)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out: dict[int, bytes] = {}
    for f in sorted(bag.glob('*.mcap')):
        with f.open('rb') as fh:
            for _s, _c, message, decoded in make_reader(fh, decoder_factories=[DecoderFactory()]) \
                    .iter_decoded_messages(topics=[topic]):
                out[_stamp_ns(decoded)] = bytes(message.data)
    return out


def _decoded(bag: Path, topic: str) -> list[tuple[int, Any]]:
    """(stamp [ns], decoded) of the bag's messages on ``topic``: the header's stamp, a TFMessage's
    first transform's (read with ``mcap``)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out = []
    for f in sorted(bag.glob('*.mcap')):
        with f.open('rb') as fh:
            for _s, _c, _m, decoded in make_reader(fh, decoder_factories=[DecoderFactory()]) \
                    .iter_decoded_messages(topics=[topic]):
                out.append((_stamp_ns(decoded if hasattr(decoded, 'header') else decoded.transforms[0]), decoded))
    return out


def _ros_transforms(msg: Any) -> dict[tuple[str, str], tuple[float, ...]]:
    """(parent, child) -> (translation, rotation x y z w) of a decoded tf2_msgs/TFMessage."""
    return {(t.header.frame_id, t.child_frame_id): (
        t.transform.translation.x, t.transform.translation.y, t.transform.translation.z, t.transform.rotation.x,
        t.transform.rotation.y, t.transform.rotation.z, t.transform.rotation.w) for t in msg.transforms}


def _fox_transforms(msg: Any) -> dict[tuple[str, str], tuple[float, ...]]:
    """The same of a decoded foxglove.FrameTransforms."""
    return {(t.parent_frame_id, t.child_frame_id): (
        t.translation.x, t.translation.y, t.translation.z, t.rotation.x, t.rotation.y, t.rotation.z, t.rotation.w)
        for t in msg.transforms}


class _Viewer:
    """The repository's Foxglove protocol client on one robot's sam-foxglove, subscribed to its
    frames and scene and read on a thread of its own until :meth:`close`."""

    def __init__(self, port: int, namespace: str) -> None:
        from sam_viz.foxglove_client import FoxgloveClient

        self.namespace = namespace
        self.client = FoxgloveClient(port)
        self.topics = [f'{namespace}/tf', f'{namespace}/foxglove/scene']
        try:
            self.client.wait_for_channels(self.topics, timeout=60.0)
            self.client.subscribe(self.topics)
        except BaseException:
            self.client.close()
            raise
        self._stop = threading.Event()
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._read, name=f'viewer {namespace}', daemon=True)
        self._thread.start()

    def _read(self) -> None:
        try:
            while not self._stop.is_set():
                self.client.poll(timeout=0.1)
        except BaseException as exc:  # noqa: BLE001 - reported by the test's thread
            self.error = exc

    def close(self) -> None:
        if not self._stop.is_set():
            self._stop.set()
            self._thread.join(timeout=30.0)
            self.client.close()


def _check_view(viewer: _Viewer, bag: Path, other_bag: Path, other_ns: str) -> None:
    """What the robot's viewer was sent is its own robot (module doc)."""
    from sam_viz.frames import DYNAMIC, STATIC

    ns, c = viewer.namespace, viewer.client
    assert viewer.error is None, f'{ns}: the client failed: {viewer.error!r}'
    advertised = {ch['topic'] for ch in c.channels.values()}
    assert advertised == {f'{ns}/{ch}' for ch in VIEW_CHANNELS}, (ns, sorted(advertised))
    assert not any(t.startswith(other_ns + '/') for t in advertised), (ns, sorted(advertised))
    recorded = {stamp: _ros_transforms(m) for stamp, m in _decoded(bag, f'{ns}/tf')}
    ((_s, static_msg),) = _decoded(bag, f'{ns}/tf_static')
    static = _ros_transforms(static_msg)
    assert set(static) == set(STATIC), sorted(static)
    stamps = []
    for stamp, msg in c.messages[f'{ns}/tf']:
        sent = _fox_transforms(msg)
        # the model's tree, the frame names sam-state-publisher gives them (no prefix)
        assert set(sent) == {*DYNAMIC, *STATIC}, (ns, sorted(sent))
        assert all(t.timestamp.seconds * 1_000_000_000 + t.timestamp.nanos == stamp for t in msg.transforms), ns
        assert stamp in recorded, f'{ns}: frames stamped {stamp} ns, no {ns}/tf message of its bag is'
        assert {k: sent[k] for k in DYNAMIC} == recorded[stamp], (ns, stamp)
        assert {k: sent[k] for k in STATIC} == static, (ns, stamp)
        stamps.append(stamp)
    assert len(stamps) >= 5, (ns, len(stamps))
    other = {stamp for stamp, _m in _decoded(other_bag, f'{other_ns}/tf')}
    own_only = [s for s in stamps if s not in other]
    assert own_only, f'{ns}: every stamp its viewer got is one of {other_ns}/tf too: the streams are not told apart'
    # the scene: the cables drawn at lengths its own robot measured, at most 0.5 s before the scene's stamp
    winch = sorted((stamp, tuple(m.position)) for stamp, m in _decoded(bag, f'{ns}/winch/joint_states'))
    scenes = c.messages[f'{ns}/foxglove/scene']
    assert len(scenes) >= 5, (ns, len(scenes))
    for stamp, scene in scenes:
        (cables,) = [e for e in scene.entities if e.id == 'cables']
        assert cables.frame_id == 'hook', cables.frame_id
        drawn = [math.dist((p.x, p.y, p.z), (0.0, 0.0, 0.0)) for p in (line.points[1] for line in cables.lines)]
        near = [lengths for s, lengths in winch if stamp - 500_000_000 <= s <= stamp]
        assert any(max(abs(a - b) for a, b in zip(drawn, lengths, strict=True)) < 1e-9 for lengths in near), \
            (ns, stamp, drawn, near[-1:])


def _bag_topics(bag: Path) -> set[str]:
    from sam_bags.reader import Bag

    return set(Bag.open(bag).topics)


class _Checker:
    """A node of this test's own (its own context) looking at the domain's graph."""

    def __init__(self) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        self.rclpy = rclpy
        self.context = rclpy.context.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node('two_robots_checker', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def publishers(self, topic: str) -> list[tuple[str, str]]:
        """(namespace, node name) of every publisher of ``topic``."""
        return sorted((i.node_namespace, i.node_name) for i in self.node.get_publishers_info_by_topic(topic))

    def subscribers(self, topic: str) -> list[tuple[str, str]]:
        return sorted((i.node_namespace, i.node_name) for i in self.node.get_subscriptions_info_by_topic(topic))

    def spin_until(self, condition: Any, timeout: float, message: str) -> None:
        deadline = time.monotonic() + timeout
        while not condition():
            if time.monotonic() > deadline:
                raise TimeoutError(f'{message} within {timeout} s')
            self.executor.spin_once(timeout_sec=0.05)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.context)


def _graph_is_separated(checker: _Checker) -> list[str]:
    """What is wrong with the two robots' separation on the domain's graph, now ([] = nothing)."""
    wrong = []
    for ns, clock in ROBOTS:
        for topic, node in (('tf', 'sam_state_publisher'), ('tf_static', 'sam_state_publisher'),
                            ('robot_description', 'sam_state_publisher'), ('wbc/robot_description', 'sam_wbc')):
            pubs = checker.publishers(f'{ns}/{topic}')
            if pubs != [(ns, node)]:
                wrong.append(f'{ns}/{topic} published by {pubs}, not by {ns}/{node} alone')
        pubs = checker.publishers(clock)
        if pubs != [(ns, 'sam_sim')]:
            wrong.append(f'{clock} published by {pubs}, not by {ns}/sam_sim alone')
        subs = checker.subscribers(clock)
        if not subs or any(s_ns != ns for s_ns, _n in subs):
            wrong.append(f'{clock} subscribed by {subs}: not only (and not without) nodes of {ns}')
        subs = checker.subscribers(f'{ns}/joy')  # the teleop, and the recorder once this test publishes it
        if [s for s in subs if s[1] == 'sam_teleop'] != [(ns, 'sam_teleop')] or any(s_ns != ns for s_ns, _n in subs):
            wrong.append(f'{ns}/joy subscribed by {subs}: not by {ns}/sam_teleop alone of the teleops, or from '
                         'another namespace')
    if checker.publishers('/robot_description'):
        wrong.append(f'/robot_description published by {checker.publishers("/robot_description")}')
    return wrong


class _JoyCheck:
    """Both robots' teleop targets, subscribed before the teleops start (each publishes its anchor
    once), and a Joy publisher on the second robot's ``/sam2/joy``."""

    def __init__(self, checker: _Checker) -> None:
        from geometry_msgs.msg import PoseStamped
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import Joy

        self.checker = checker
        reliable = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        self.targets: dict[str, list[tuple[float, float, float]]] = {ns: [] for ns, _c in ROBOTS}
        for ns, _c in ROBOTS:
            checker.node.create_subscription(
                PoseStamped, f'{ns}/joy_check/target_pose',
                lambda m, ns=ns: self.targets[ns].append((m.pose.position.x, m.pose.position.y, m.pose.position.z)),
                reliable)
        self.pub = checker.node.create_publisher(Joy, '/sam2/joy', QoSProfile(depth=10,
                                                                               reliability=ReliabilityPolicy.RELIABLE))
        self.held = Joy(axes=[0.0, 1.0, 1.0, 0.0, 0.0, 1.0, 0.0, 0.0], buttons=[0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0])
        self.released = Joy(axes=[0.0, 0.0, 1.0, 0.0, 0.0, 1.0, 0.0, 0.0], buttons=[0] * 11)

    def drive_the_second_robot(self, alive: Any, timeout: float = 300.0) -> None:
        """Hold the deadman and push the left stick forward on /sam2/joy until the second robot's
        teleop target has moved 1 cm in x (then release)."""
        ex = self.checker.executor

        def moved() -> bool:
            xs = [p[0] for p in self.targets['/sam2']]
            return bool(xs) and max(xs) - min(xs) > 0.01
        deadline = time.monotonic() + timeout
        while not moved():
            alive()
            assert time.monotonic() < deadline, f'the second robot\'s teleop target did not move within {timeout} s'
            self.held.header.stamp = self.checker.node.get_clock().now().to_msg()
            self.pub.publish(self.held)
            ex.spin_once(timeout_sec=0.05)
        for _ in range(5):
            self.pub.publish(self.released)
            ex.spin_once(timeout_sec=0.05)


def test_two_simulated_robots_in_one_domain_do_not_talk_to_each_other(tmp_path: Path) -> None:
    with ExitStack() as stack:
        monitors = [Monitor(ns) for ns, _c in ROBOTS]
        for m in monitors:
            stack.callback(m.close)
        graphs = [stack.enter_context(Graph(tmp_path / f'logs{i}', say=lambda m: None, namespace=ns,
                                            clock_topic=clock)) for i, (ns, clock) in enumerate(ROBOTS)]
        checker = _Checker()
        stack.callback(checker.close)
        joy = _JoyCheck(checker)
        ready = []
        ports = [free_port() for _g in graphs]
        for g, port in zip(graphs, ports, strict=True):
            traj = g.start('sam-trajectory', '--ros-args', *TRAJECTORY, name='sam-trajectory')
            tele = g.start('sam-teleop', '--ros-args', *TELEOP, name='sam-teleop')
            view = g.start('sam-foxglove', '--ros-args', *VIEW, '-p', f'port:={port}', name='sam-foxglove')
            ready.append([(traj, r"trajectory '"), (tele, 'teleop: hold'), (view, 'Foxglove WebSocket server on')])
        procs: list[dict[str, Any]] = [{}, {}]
        errors: list[BaseException] = []

        def close(i: int) -> None:
            try:
                procs[i] = start_closed_loop(graphs[i], RunConfig(f'robot{i}', sim={'duration_s': SIM_END_S}),
                                             tmp_path / f'bag{i}', monitors[i], timeout=600, ready=ready[i])
            except BaseException as exc:  # noqa: BLE001 - re-raised in the test's thread
                errors.append(exc)
        # both loops at once: their start-ups and their runs overlap in the one domain
        threads = [threading.Thread(target=close, args=(i,)) for i in range(2)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        if errors:
            raise errors[0]
        viewers = []
        for port, (ns, _c) in zip(ports, ROBOTS, strict=True):
            viewers.append(_Viewer(port, ns))
            stack.callback(viewers[-1].close)

        def alive() -> None:
            assert procs[1]['sim'].alive(), 'the second simulation ended before its teleop target moved'
            for g in graphs:
                dead = [p for p in g.dead() if p.name not in ('sam-trajectory', 'sam-sim')]
                assert not dead, f'{dead[0].name} exited with {dead[0].proc.returncode}:\n{dead[0].output()[-3000:]}'

        wrong: list[str] = []

        def separated() -> bool:
            wrong[:] = _graph_is_separated(checker)
            return not wrong
        try:
            wait_for(separated, 60, interval=0.2)
        except TimeoutError:
            pytest.fail('the two robots share entities:\n' + '\n'.join(wrong))
        teleops = [next(p for p in g.procs if p.name == 'sam-teleop') for g in graphs]
        for t in teleops:
            t.wait_for_output('anchored the target', 300)
        checker.spin_until(lambda: all(joy.targets.values()), 30, 'both teleops\' anchored targets')
        joy.drive_the_second_robot(alive)
        first = joy.targets['/sam']
        # the first robot's teleop got no Joy: its target stayed at its anchor
        assert all(p == first[0] for p in first), f'the first robot\'s target moved: {first[0]} -> {first[-1]}'

        digests = []
        for i, p in enumerate(procs):
            assert wait_exit(p['sim'], 900) == 0, p['sim'].output()[-2000:]
            digest = re.search(r'digest=([0-9a-f]{64})', p['sim'].output())
            assert digest, p['sim'].output()[-2000:]
            digests.append(digest.group(1))
            wbc = monitors[i].diagnostic('sam_wbc: whole-body controller') or {}
            assert wbc.get('late_targets') == '0', (ROBOTS[i], wbc)
        for v in viewers:
            v.close()
        views = [next(p for p in g.procs if p.name == 'sam-foxglove') for g in graphs]
        view_codes = []
        for i, g in enumerate(graphs):
            g.stop(procs[i]['record'])
            view_codes.append(g.stop_all()['sam-foxglove'])
    for (ns, _c), view, code in zip(ROBOTS, views, view_codes, strict=True):
        assert code == 0 and 'Traceback' not in view.output(), (ns, code, view.output()[-3000:])
    assert digests[0] == digests[1], 'the two robots ran the same scenario to different final states'
    gt = [_by_stamp(tmp_path / f'bag{i}', f'{ns}/sim/ground_truth') for i, (ns, _c) in enumerate(ROBOTS)]
    common = sorted(set(gt[0]) & set(gt[1]))
    assert len(common) > 0.5 * SIM_END_S * 100, (len(gt[0]), len(gt[1]))
    different = [t for t in common if gt[0][t] != gt[1][t]]
    assert not different, f'{len(different)} of {len(common)} ground-truth messages differ, the first at {different[0]} ns'
    for i, (ns, clock) in enumerate(ROBOTS):
        topics = _bag_topics(tmp_path / f'bag{i}')
        assert all(t.startswith(ns + '/') for t in topics), (ns, sorted(topics))
        assert {f'{ns}/tf', f'{ns}/tf_static', f'{ns}/robot_description', f'{ns}/wbc/robot_description'} <= topics
        assert clock not in topics
    assert '/sam2/joy' in _bag_topics(tmp_path / 'bag1') and '/sam/joy' not in _bag_topics(tmp_path / 'bag0')
    for i, v in enumerate(viewers):
        _check_view(v, tmp_path / f'bag{i}', tmp_path / f'bag{1 - i}', ROBOTS[1 - i][0])


# ---------------------------------------------------------------------------------------------
# another host, as far as the network goes: a network namespace of its own, linked by veth

#: the robot's and the operator's addresses on the veth link between their network namespaces
ROBOT_IP, OPERATOR_IP = '10.231.0.1', '10.231.0.2'


def _run(*cmd: str) -> None:
    subprocess.run(cmd, check=True, capture_output=True, text=True, timeout=30)


class _NetworkNamespaces:
    """Two network namespaces (the robot's, the operator's), each held by a ``sleep`` started
    here, joined by a veth pair; the host's own network is not touched. Entered with
    ``nsenter --net``; gone with their holders (ended by PID)."""

    def __init__(self) -> None:
        self.holders: list[subprocess.Popen] = []
        own = os.readlink('/proc/self/ns/net')
        for _ in range(2):
            p = subprocess.Popen(['unshare', '--net', 'sleep', '3600'], stdin=subprocess.DEVNULL,
                                 stderr=subprocess.PIPE, text=True)
            self.holders.append(p)
            wait_for(lambda p=p: p.poll() is not None or os.readlink(f'/proc/{p.pid}/ns/net') != own, 10,
                     interval=0.01, message='the network namespace')
            if p.poll() is not None:
                raise OSError(f'unshare --net: {p.stderr.read().strip()} (exit {p.returncode})')
        robot, operator = (f'/proc/{p.pid}/ns/net' for p in self.holders)
        self.robot, self.operator = robot, operator
        try:
            _run('nsenter', f'--net={robot}', 'ip', 'link', 'add', 'sam-robot', 'type', 'veth', 'peer', 'name',
                 'sam-operator', 'netns', str(self.holders[1].pid))
            for ns, dev, ip in ((robot, 'sam-robot', ROBOT_IP), (operator, 'sam-operator', OPERATOR_IP)):
                _run('nsenter', f'--net={ns}', 'ip', 'addr', 'add', f'{ip}/24', 'dev', dev)
                _run('nsenter', f'--net={ns}', 'ip', 'link', 'set', dev, 'up', 'multicast', 'on')
                _run('nsenter', f'--net={ns}', 'ip', 'link', 'set', 'lo', 'up')
                _run('nsenter', f'--net={ns}', 'ip', 'route', 'add', '224.0.0.0/4', 'dev', dev)
        except subprocess.CalledProcessError as exc:
            self.close()
            raise OSError(f'{" ".join(exc.cmd)}: {exc.stderr.strip()}') from None

    def close(self) -> None:
        for p in self.holders:
            if p.poll() is None:
                p.kill()
            p.wait()


def _in(netns: str, tmp: Path, cmd: str, *args: str, env: dict[str, str], name: str):
    from sam_node.testing import EntryPointProcess, venv_bin

    return EntryPointProcess(shutil.which('nsenter') or '/usr/bin/nsenter',
                             [f'--net={netns}', '--', str(venv_bin(cmd)), *args], log_dir=tmp, env=env, name=name)


def test_teleop_and_recorder_on_another_network_namespace_find_the_robot_over_dds(tmp_path: Path) -> None:
    """The robot's graph (``sam-graph``, simulation time) in one network namespace; sam-record,
    sam-teleop and sam-replay of the Joy sample in another, linked by veth only: they discover
    the robot over DDS on that link, the teleop drives it, the recorder records it."""
    if shutil.which('unshare') is None or shutil.which('nsenter') is None or shutil.which('ip') is None:
        pytest.skip('network namespaces: unshare, nsenter and ip are needed')
    try:
        nets = _NetworkNamespaces()
    except OSError as exc:
        pytest.skip(f'network namespaces are not available here: {exc}')
    procs = []
    try:
        # on the link only: discovery on the subnet, each side told the other's address
        env = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'}
        robot_env, operator_env = {**env, 'ROS_STATIC_PEERS': OPERATOR_IP}, {**env, 'ROS_STATIC_PEERS': ROBOT_IP}
        robot = _in(nets.robot, tmp_path, 'sam-graph', '--logs', str(tmp_path / 'robot_logs'), env=robot_env,
                    name='sam-graph')
        procs.append(robot)
        robot.wait_for_output(r'sam-graph: loop closed', 600)
        sim = ['--ros-args', '-p', 'use_sim_time:=true']
        bag = tmp_path / 'operator_bag'
        rec = _in(nets.operator, tmp_path, 'sam-record', '-o', str(bag), *sim, env=operator_env, name='sam-record')
        procs.append(rec)
        teleop = _in(nets.operator, tmp_path, 'sam-teleop', *sim, env=operator_env, name='sam-teleop')
        procs.append(teleop)
        rec.wait_for_output(r'recording /sam/wbc/state ', 300)
        teleop.wait_for_output(r'anchored the target', 300)
        from sam_bags.samples import SAMPLES_DIR

        # the pick and place's stream from just before its approach, on the wall clock (sam-teleop
        # integrates it on the robot's simulation time, however fast that runs)
        replay = _in(nets.operator, tmp_path, 'sam-replay', str(SAMPLES_DIR / 'pick_and_place_joy'), '--start-offset',
                     '2.5', '--wait-for-subscribers', '60', env=operator_env, name='sam-replay')
        procs.append(replay)
        replay.wait_for_output(r'done:', 300)
        assert robot.alive(), robot.output()[-3000:]
        assert rec.stop() == 0, rec.output()[-3000:]
    finally:
        for p in reversed(procs):
            p.stop(grace=90.0)  # sam-graph ends its own processes by their PIDs first
        nets.close()
    from sam_bags.reader import Bag

    b = Bag.open(bag)
    assert {'/sam/arm/joint_states', '/sam/wbc/state', '/sam/sim/ground_truth', '/sam/joy',
            '/sam/ee/target_pose'} <= set(b.topics), sorted(b.topics)
    from rclpy.serialization import deserialize_message
    from geometry_msgs.msg import PoseStamped

    xs = [deserialize_message(m.data, PoseStamped).pose.position.x for m in b.iter_messages(['/sam/ee/target_pose'])]
    assert len(xs) > 5 and max(xs) - min(xs) > 0.002, xs[:3] + xs[-3:]  # the operator's stick moved the target
    from sam_msgs.msg import WbcState

    # and sam-wbc, on the robot's side of the link, took it
    commanded = [deserialize_message(m.data, WbcState).ee_target.position.x for m in b.iter_messages(['/sam/wbc/state'])]
    assert max(commanded) - min(commanded) > 0.002, (commanded[:3], commanded[-3:])
