"""sam-foxglove with real rclpy in process, seen by a Foxglove WebSocket client.

The client (:class:`sam_viz.foxglove_client.FoxgloveClient`) speaks the protocol the foxglove-sdk
server serves (subprotocol ``foxglove.sdk.v1``) and decodes every message it receives with the
schema the server advertised: protobuf channels with the FileDescriptorSet of the advertisement
(``google.protobuf``), JSON channels as JSON. What it decodes is checked against
sam_description's model at the state the test publishes (a real sam-state-publisher in the same
executor makes ``tf``, ``tf_static`` and ``robot_description``).
"""

from __future__ import annotations

import fcntl
import math
import os
import random
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rclpy
from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from sensor_msgs.msg import Imu, JointState
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect
from websockets.typing import Subprotocol

from sam_description import Rigging, load_config
from sam_msgs.msg import DriveStatus, WbcState, WinchStatus
from sam_node.params import ParameterError
from sam_node.testing import spin_until
from sam_viz.foxglove_client import FoxgloveClient
from sam_viz.foxglove_scene import SceneModel
from sam_viz.foxglove_view import FoxgloveViewNode, ViewerStartError
from sam_viz.frames import Frames
from sam_viz.state_publisher import StatePublisherNode

pytestmark = pytest.mark.ros
CFG = load_config()
RIG = Rigging.from_config(CFG)
FRAMES = Frames(CFG)
MODEL = SceneModel(CFG, FRAMES)
X_P = np.array([0.05, -0.03, -0.9])
LENGTHS = RIG.ik(X_P).lengths
Q = np.array([0.1, -0.45, 0.2, -1.7, 0.0, -1.3, 0.3])


# ---------------------------------------------------------------------- a ROS domain of this module's own
@pytest.fixture(scope='module')
def module_domain() -> Iterator[int]:
    """A ROS domain id held by this module only (beside the run's own, conftest), claimed by the lock
    files of :func:`sam_node.testing.claim_ros_domain`; discovery stays on this machine
    (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, exported by the run)."""
    assert os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE') == 'LOCALHOST'
    ids = list(range(1, 101))
    random.Random(os.getpid() + 17).shuffle(ids)
    for i in ids:
        f = (Path(tempfile.gettempdir()) / f'sam-ros-domain-{i}.lock').open('w')
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.close()
            continue
        try:
            yield i
        finally:
            f.close()
        return
    msg = 'every ROS domain id in 1..100 is held'
    raise RuntimeError(msg)


@pytest.fixture
def ros_context(module_domain: int) -> Iterator[Any]:
    """A private rclpy Context on the module's domain (shadows conftest's, same teardown)."""
    from rclpy.context import Context

    ctx = Context()
    rclpy.init(context=ctx, domain_id=module_domain)
    try:
        yield ctx
    finally:
        rclpy.try_shutdown(context=ctx)


# ---------------------------------------------------------------------- helpers
def _stamp(ns: int) -> TimeMsg:
    return TimeMsg(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


class Peer:
    """The publishers of the view's inputs (reliable, as the loop's writers)."""

    def __init__(self, ctx) -> None:
        self.node = rclpy.create_node('peer', context=ctx)
        self.arm = self.node.create_publisher(JointState, '/sam/arm/joint_states', 10)
        self.winch = self.node.create_publisher(JointState, '/sam/winch/joint_states', 10)
        self.imu = self.node.create_publisher(Imu, '/sam/platform/imu', 10)
        self.status = self.node.create_publisher(WinchStatus, '/sam/winch/status', 10)
        self.wbc = self.node.create_publisher(WbcState, '/sam/wbc/state', 10)
        self.diagnostics: list[DiagnosticArray] = []
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self.diagnostics.append, 10)

    def send(self, stamp_ns: int, q=Q, lengths=LENGTHS) -> None:
        if q is not None:
            m = JointState(name=list(CFG.arm.joint_names), position=[float(v) for v in q])
            m.header.stamp = _stamp(stamp_ns)
            self.arm.publish(m)
        if lengths is not None:
            m = JointState(name=['winch_1', 'winch_2', 'winch_3'], position=[float(v) for v in lengths],
                           velocity=[0.01, 0.0, -0.01], effort=[0.4, 0.5, 0.6])
            m.header.stamp = _stamp(stamp_ns)
            self.winch.publish(m)

    def send_imu(self, stamp_ns: int, quat=(0.0, 0.0, 0.0, 1.0)) -> None:
        m = Imu()
        m.header.stamp = _stamp(stamp_ns)
        m.orientation.x, m.orientation.y, m.orientation.z, m.orientation.w = (float(c) for c in quat)
        self.imu.publish(m)

    def send_status(self, stamp_ns: int, current: float = 0.5) -> None:
        m = WinchStatus(enabled=True, holding=False, bus_load=0.3)
        m.header.stamp = _stamp(stamp_ns)
        for i in range(1, 4):
            m.drives.append(DriveStatus(node_id=i, name=f'winch_{i}', nmt_state='OPERATIONAL',
                                        state=DriveStatus.STATE_OPERATION_ENABLED, state_name='OPERATION_ENABLED',
                                        current=current * i, heartbeat_age=math.inf if i == 3 else 0.05))
        self.status.publish(m)

    def send_wbc(self, stamp_ns: int, com=(0.0002, -0.0001, -1.1)) -> None:
        m = WbcState(sigma_min=0.2, compute_time=1e-4)
        m.header.stamp = _stamp(stamp_ns)
        m.com.x, m.com.y, m.com.z = (float(c) for c in com)
        self.wbc.publish(m)


class View:
    """sam-foxglove, sam-state-publisher and the peer in one executor, and a client of the server."""

    def __init__(self, ctx, *params: Parameter) -> None:
        given = {p.name: p for p in (Parameter('port', value=0), Parameter('rate_hz', value=50.0),
                                     Parameter('log_throttle_s', value=0.05), *params)}
        self.node = FoxgloveViewNode(context=ctx, parameter_overrides=list(given.values()))
        self.tf_node = StatePublisherNode(context=ctx, parameter_overrides=[Parameter('rate_hz', value=50.0)])
        self.peer = Peer(ctx)
        self.ex = SingleThreadedExecutor(context=ctx)
        for n in (self.node, self.tf_node, self.peer.node):
            self.ex.add_node(n)
        self.client: FoxgloveClient | None = None
        spin_until(self.ex, lambda: all(p.get_subscription_count() >= 1 for p in (
            self.peer.arm, self.peer.winch, self.peer.imu, self.peer.status, self.peer.wbc)), 10.0,
            message='the view and the peer to match')

    def connect(self, topics: list[str]) -> FoxgloveClient:
        c = self.client = FoxgloveClient(self.node.port)

        def advertised() -> bool:
            self.ex.spin_once(timeout_sec=0.01)
            c.poll()
            return c.server_info is not None and all(c.topic_channel(t) for t in topics)

        spin_until(self.ex, advertised, 10.0, message='serverInfo and the advertised channels')
        c.subscribe(topics)
        return c

    def run_until(self, condition, timeout: float, message: str, feed=None) -> Any:
        """Spin and read the client until ``condition()``; ``feed()`` publishes inputs each round."""
        deadline = time.monotonic() + timeout
        while True:
            value = condition()
            if value:
                return value
            if time.monotonic() > deadline:
                msg = f'timed out after {timeout} s waiting for {message}'
                raise TimeoutError(msg)
            if feed is not None:
                feed()
            self.ex.spin_once(timeout_sec=0.01)
            self.client.poll()

    def close(self) -> None:
        if self.client is not None:
            self.client.close()
        self.ex.shutdown()
        for n in (self.peer.node, self.tf_node, self.node):
            n.destroy_node()


@pytest.fixture
def view(ros_context):
    made: list[View] = []

    def make(*params: Parameter) -> View:
        made.append(View(ros_context, *params))
        return made[-1]

    try:
        yield make
    finally:
        for v in made:
            v.close()


def _floats(msg: Any) -> list[float]:
    """Every float of a decoded message (protobuf or JSON)."""
    if isinstance(msg, dict):
        return [v for x in msg.values() for v in _floats(x)]
    if isinstance(msg, list):
        return [v for x in msg for v in _floats(x)]
    if isinstance(msg, float):
        return [msg]
    if hasattr(msg, 'ListFields'):
        out = []
        for field, value in msg.ListFields():
            values = value if field.is_repeated else [value]
            for v in values:
                out += _floats(v) if hasattr(v, 'ListFields') else [v] if isinstance(v, float) else []
        return out
    return []


def _point(p: Any) -> np.ndarray:
    return np.array([p.x, p.y, p.z])


LIVE = ['/sam/tf', '/sam/robot_description', '/sam/foxglove/scene', '/sam/foxglove/com', '/sam/foxglove/tilt',
        '/sam/winch/joint_states', '/sam/winch/status', '/sam/wbc/state']


# ---------------------------------------------------------------------- tests
def test_the_client_decodes_the_scene_the_frames_and_the_plots_of_the_fed_state(view) -> None:
    v = view()
    c = v.connect(LIVE)
    assert c.server_info['name'] == 'sam-foxglove'
    assert {ch['topic']: ch['encoding'] for ch in c.channels.values()} == {
        '/sam/tf': 'protobuf', '/sam/foxglove/scene': 'protobuf', **{t: 'json' for t in LIVE[1:2] + LIVE[3:]}}
    t0 = v.node.get_clock().now().nanoseconds

    def feed() -> None:
        v.peer.send(t0)
        v.peer.send_imu(t0)
        v.peer.send_status(t0)
        v.peer.send_wbc(t0)

    m = c.messages

    def everything() -> bool:
        return (all(m[t] for t in LIVE) and len(m['/sam/foxglove/scene'][-1][1].entities) == 3
                and 'platform' in {t.child_frame_id for t in m['/sam/tf'][-1][1].transforms})

    v.run_until(everything, 20.0, 'a message on every channel, the moving frames and the COM', feed)

    # the scene: the cables from A to x_p + a_i, x_p the rigging FK of the fed lengths (IMU level)
    _, scene = m['/sam/foxglove/scene'][-1]
    entities = {e.id: e for e in scene.entities}
    assert set(entities) == {'cables', 'com', 'hook_vertical'}
    cables = entities['cables']
    assert cables.frame_id == 'hook'
    x_p = RIG.fk(LENGTHS)
    for i, line in enumerate(cables.lines):
        a, b = (_point(p) for p in line.points)
        assert np.allclose(a, 0.0)
        assert np.allclose(b, x_p + CFG.platform.attachments[i], atol=1e-12)
        assert np.linalg.norm(b - a) == pytest.approx(LENGTHS[i], abs=1e-12)
    com = MODEL.com(x_p, Q)
    (sphere,) = entities['com'].spheres
    assert np.allclose(_point(sphere.pose.position), com, atol=1e-12)
    (disc,) = entities['com'].cylinders  # the ground projection
    assert np.allclose(_point(disc.pose.position), [com[0], com[1], -2.5], atol=1e-12)
    hook_line = entities['hook_vertical'].lines[0]
    assert np.allclose([_point(p) for p in hook_line.points], [[0, 0, 0], [0, 0, -2.5]])
    stamp, _ = m['/sam/foxglove/scene'][-1]
    assert stamp == t0  # the inputs' stamp

    # the frames: tf and tf_static of sam-state-publisher, in one FrameTransforms
    _, tf = m['/sam/tf'][-1]
    by_child = {t.child_frame_id: t for t in tf.transforms}
    assert {'hook', 'platform', 'arm_base', 'ee', 'cable_attachment_1', *(f'lwr_link_{k}' for k in range(1, 8))} \
        <= set(by_child)
    assert np.allclose(_point(by_child['platform'].translation), X_P, atol=1e-9)
    expected = FRAMES.dynamic(x_p, Q)
    k = expected.children.index('lwr_link_3')
    r = by_child['lwr_link_3'].rotation
    assert np.allclose([r.x, r.y, r.z, r.w], expected.rotation[k], atol=1e-12)
    assert by_child['platform'].timestamp.seconds * 1_000_000_000 + by_child['platform'].timestamp.nanos == t0
    (_, description), *_ = m['/sam/robot_description']
    assert description['data'].startswith('<?xml') and '<robot' in description['data']

    # the plots
    _, com_doc = m['/sam/foxglove/com'][-1]
    assert com_doc['offset_mm']['x'] == pytest.approx(1e3 * com[0], abs=1e-9)
    assert com_doc['offset_mm']['horizontal'] == pytest.approx(1e3 * math.hypot(com[0], com[1]), abs=1e-9)
    _, tilt = m['/sam/foxglove/tilt'][-1]
    assert tilt == {'header': tilt['header'], 'roll_deg': 0.0, 'pitch_deg': 0.0, 'tilt_deg': 0.0}
    _, winch = m['/sam/winch/joint_states'][-1]
    assert winch['position'] == pytest.approx(list(LENGTHS), abs=1e-15) and winch['effort'] == [0.4, 0.5, 0.6]
    _, status = m['/sam/winch/status'][-1]
    assert [d['state'] for d in status['drives']] == [DriveStatus.STATE_OPERATION_ENABLED] * 3
    assert [d['current'] for d in status['drives']] == pytest.approx([0.5, 1.0, 1.5])
    assert status['drives'][2]['heartbeat_age'] is None  # never heard (inf): null, not a number
    _, wbc = m['/sam/wbc/state'][-1]
    assert wbc['com'] == {'x': 0.0002, 'y': -0.0001, 'z': -1.1}
    for topic in LIVE:
        for _, msg in m[topic]:
            assert all(math.isfinite(x) for x in _floats(msg)), topic


def test_the_server_speaks_foxglove_sdk_v1_only(view) -> None:
    v = view()
    with pytest.raises(InvalidStatus, match='400'), \
            connect(f'ws://127.0.0.1:{v.node.port}', subprotocols=[Subprotocol('foxglove.websocket.v1')],
                    open_timeout=10):
        pass


def test_a_late_viewer_gets_the_model_and_the_static_frames(view) -> None:
    v = view()
    t0 = v.node.get_clock().now().nanoseconds
    spin_until(v.ex, lambda: v.node.description is not None and v.node.tf_static, 10.0,
               message='the latched description and tf_static taken')
    c = v.connect(['/sam/robot_description', '/sam/tf'])
    v.run_until(lambda: c.messages['/sam/robot_description'] and c.messages['/sam/tf'], 10.0,
                'the description and the frames sent to the new subscriber', lambda: v.peer.send(t0))
    _, tf = c.messages['/sam/tf'][-1]
    assert {'hook', 'arm_base', 'ee'} <= {t.child_frame_id for t in tf.transforms}


def test_a_nan_input_never_reaches_the_viewer(view) -> None:
    v = view()
    c = v.connect(LIVE)
    t0 = v.node.get_clock().now().nanoseconds
    m = c.messages

    def feed() -> None:
        v.peer.send(t0)
        v.peer.send_imu(t0)
        v.peer.send_status(t0)
        v.peer.send_wbc(t0)

    v.run_until(lambda: all(m[t] for t in LIVE[2:]), 20.0, 'a first message on every plot channel', feed)
    n_scene = len(m['/sam/foxglove/scene'])
    bad_q = Q.copy()
    bad_q[3] = math.nan
    inputs = v.node.inputs
    # one bad sample at a time (keep last 1): each is taken by a tick, rejected and counted
    v.peer.send(t0 + 1, q=bad_q, lengths=None)
    v.run_until(lambda: inputs['arm/joint_states'].rejected == 1, 5.0, 'the NaN arm state rejected')
    v.peer.send(t0 + 2, q=None, lengths=[0.8, math.inf, 0.8])
    v.run_until(lambda: inputs['winch/joint_states'].rejected == 1, 5.0, 'the Inf cable length rejected')
    v.peer.send_imu(t0 + 3, (math.nan, 0.0, 0.0, 1.0))
    v.run_until(lambda: inputs['platform/imu'].rejected == 1, 5.0, 'the NaN IMU rejected')
    v.peer.send_status(t0 + 4, current=math.nan)
    v.run_until(lambda: inputs['winch/status'].rejected == 1, 5.0, 'the NaN drive current rejected')
    v.peer.send_wbc(t0 + 5, com=(math.nan, 0.0, -1.0))
    v.run_until(lambda: inputs['wbc/state'].rejected == 1, 5.0, 'the NaN COM rejected')
    # a good state again: sent, from the held arm state
    v.run_until(lambda: len(m['/sam/foxglove/scene']) > n_scene and m['/sam/foxglove/scene'][-1][0] == t0 + 6,
                10.0, 'the scene of the good state', lambda: v.peer.send(t0 + 6, q=None))
    for topic in LIVE:
        for _, msg in m[topic]:
            assert all(math.isfinite(x) for x in _floats(msg)), topic
    assert v.node.q is not None and np.allclose(v.node.q, Q)

    def rejected_on_diagnostics():
        for arr in v.peer.diagnostics:
            for st in arr.status:
                values = {kv.key: kv.value for kv in st.values}
                if st.name == v.node.get_name() and values.get('rejected wbc/state') == '1':
                    return values
        return None

    values = v.run_until(rejected_on_diagnostics, 5.0, 'the rejections on /diagnostics')
    assert values['rejected arm/joint_states'] == '1' and values['rejected winch/joint_states'] == '1'
    assert int(values['sent /sam/foxglove/scene (foxglove)']) >= 2


def test_nothing_is_encoded_for_a_channel_no_viewer_subscribes_to(ros_context) -> None:
    v = View(ros_context)  # no client
    try:
        t0 = v.node.get_clock().now().nanoseconds
        deadline = time.monotonic() + 10.0
        while v.node.x_p is None or v.node.q is None or v.node.description is None:
            assert time.monotonic() < deadline, 'the state taken'
            v.peer.send(t0)
            v.ex.spin_once(timeout_sec=0.01)
        assert v.node.sent == {} and v.node.com is None  # no COM computed for nobody
    finally:
        v.close()


@pytest.mark.parametrize(('name', 'value', 'valid'), [
    ('host', 'example', 'an IP address'),
    ('port', 70000, '[0, 65535]'),
    ('rate_hz', 0.0, '[0.1, 200] Hz'),
    ('frame_prefix', '/x/', 'without whitespace or a leading /'),
    ('ground_depth_m', -1.0, '[0.1, 100] m'),
])
def test_invalid_parameters_stop_the_node_naming_them(ros_context, name, value, valid) -> None:
    with pytest.raises(ParameterError, match=name) as exc:  # sam_node's: one line, exit 1
        FoxgloveViewNode(context=ros_context, parameter_overrides=[Parameter(name, value=value)])
    assert valid in str(exc.value)


def test_a_taken_port_stops_the_node_naming_it(ros_context) -> None:
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(ViewerStartError, match=f'127.0.0.1:{port}'):
            FoxgloveViewNode(context=ros_context, parameter_overrides=[Parameter('port', value=port)])


def test_help_is_plain_text() -> None:
    exe = Path(sys.executable).parent / 'sam-foxglove'
    r = subprocess.run([str(exe), '--help'], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith('usage: sam-foxglove')
    for text in ('foxglove/scene', 'port', 'rate_hz', 'Topics'):
        assert text in r.stdout
    assert '``' not in r.stdout and ':mod:' not in r.stdout


@pytest.mark.system
def test_the_entry_point_serves_a_client_in_another_process(spawn, ros_context, module_domain) -> None:
    port = _free_port()
    proc = spawn('sam-foxglove', '--ros-args', '-p', f'port:={port}', '-p', 'rate_hz:=20.0',
                 env={'ROS_DOMAIN_ID': str(module_domain)})
    proc.wait_for_output(rf'Foxglove WebSocket server on ws://127\.0\.0\.1:{port}', 60.0)
    peer = Peer(ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(peer.node)
    c = FoxgloveClient(port)
    try:
        deadline = time.monotonic() + 10.0
        while not (c.server_info and c.topic_channel('/sam/foxglove/scene')):
            c.poll(timeout=0.1)
            assert time.monotonic() < deadline, 'serverInfo and the scene channel'
        assert c.topic_channel('/sam/tf')['schemaName'] == 'foxglove.FrameTransforms'
        c.subscribe(['/sam/foxglove/scene'])
        t0 = peer.node.get_clock().now().nanoseconds
        deadline = time.monotonic() + 30.0
        while not c.messages['/sam/foxglove/scene']:  # best effort until matched: sent again until it comes
            assert time.monotonic() < deadline, 'the scene from the process'
            peer.send(t0)
            ex.spin_once(timeout_sec=0.02)
            c.poll(timeout=0.02)
        stamp, scene = c.messages['/sam/foxglove/scene'][-1]
        assert stamp == t0
        cables = next(e for e in scene.entities if e.id == 'cables')
        assert np.allclose(_point(cables.lines[0].points[1]), RIG.fk(LENGTHS) + CFG.platform.attachments[0],
                           atol=1e-12)
    finally:
        c.close()
        ex.shutdown()
        peer.node.destroy_node()
    assert proc.stop() == 0, proc.output()
