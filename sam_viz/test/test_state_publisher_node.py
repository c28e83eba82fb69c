"""sam-state-publisher with real rclpy on a private Context (in process), and once as a process."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import rclpy
from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticArray
from hypothesis import given, settings
from hypothesis import strategies as hst
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import String
from tf2_msgs.msg import TFMessage

from sam_description import Rigging, load_config
from sam_description.model import load_reduced_model
from sam_node.testing import spin_until
from sam_viz.frames import ARM_LINKS, ATTACHMENTS, DYNAMIC, STATIC, Frames, tilt_angles
from sam_viz.state_publisher import LATCHED_QOS, TF_QOS, StatePublisherNode, VizParameterError

pytestmark = pytest.mark.ros
CFG = load_config()
RIG = Rigging.from_config(CFG)
FRAMES = Frames(CFG)
X_P = np.array([0.05, -0.03, -0.9])
LENGTHS = RIG.ik(X_P).lengths
Q = np.array([0.1, -0.45, 0.2, -1.7, 0.0, -1.3, 0.3])


def _stamp(ns: int) -> TimeMsg:
    return TimeMsg(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def _ns(t: TimeMsg) -> int:
    return t.sec * 1_000_000_000 + t.nanosec


class Peer:
    """The inputs' publishers and the outputs' subscriptions of a test."""

    def __init__(self, ctx, ns: str = '/sam') -> None:
        self.node = rclpy.create_node('peer', context=ctx)
        self.arm = self.node.create_publisher(JointState, f'{ns}/arm/joint_states', 10)
        self.winch = self.node.create_publisher(JointState, f'{ns}/winch/joint_states', 10)
        self.clock = self.node.create_publisher(Clock, '/clock', 10)
        self.imu = self.node.create_publisher(Imu, f'{ns}/platform/imu', 10)
        self.tf: list[TFMessage] = []
        self.diagnostics: list[DiagnosticArray] = []
        self.node.create_subscription(TFMessage, f'{ns}/tf', self.tf.append, TF_QOS)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self.diagnostics.append, 10)

    def send(self, q=Q, lengths=LENGTHS, arm_ns: int | None = None, winch_ns: int | None = None) -> None:
        if q is not None:
            m = JointState(name=list(CFG.arm.joint_names), position=[float(v) for v in q])
            if arm_ns is not None:
                m.header.stamp = _stamp(arm_ns)
            self.arm.publish(m)
        if lengths is not None:
            m = JointState(name=['winch_1', 'winch_2', 'winch_3'], position=[float(v) for v in lengths])
            if winch_ns is not None:
                m.header.stamp = _stamp(winch_ns)
            self.winch.publish(m)


def _make(ctx, *params: Parameter) -> tuple[StatePublisherNode, Peer, SingleThreadedExecutor]:
    given = {p.name: p for p in (Parameter('rate_hz', value=50.0), Parameter('log_throttle_s', value=0.05),
                                 Parameter('stale_after_s', value=2.0), *params)}
    node = StatePublisherNode(context=ctx, parameter_overrides=list(given.values()))
    peer = Peer(ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    ex.add_node(peer.node)
    spin_until(ex, lambda: peer.arm.get_subscription_count() and peer.winch.get_subscription_count()
               and peer.node.count_publishers('/sam/tf'), 10.0, message='the node and the peer to match')
    return node, peer, ex


@pytest.fixture
def system(ros_context):
    made = []

    def make(*params: Parameter):
        made.append(_make(ros_context, *params))
        return made[-1]

    try:
        yield make
    finally:
        for node, peer, ex in made:
            ex.shutdown()
            peer.node.destroy_node()
            node.destroy_node()


def _by_child(msg: TFMessage) -> dict[str, object]:
    return {t.child_frame_id: t for t in msg.transforms}


def _finite(msg: TFMessage) -> bool:
    return all(math.isfinite(v) for t in msg.transforms
               for v in (t.transform.translation.x, t.transform.translation.y, t.transform.translation.z,
                         t.transform.rotation.x, t.transform.rotation.y, t.transform.rotation.z,
                         t.transform.rotation.w))


def test_tf_holds_the_measured_frames_stamped_with_the_newest_input(system) -> None:
    node, peer, ex = system()
    now = node.get_clock().now().nanoseconds
    peer.send(arm_ns=now - 20_000_000, winch_ns=now - 5_000_000)
    msg = spin_until(ex, lambda: peer.tf and peer.tf[-1], 10.0, message='a tf message')
    assert [(t.header.frame_id, t.child_frame_id) for t in msg.transforms] == list(DYNAMIC)
    assert {_ns(t.header.stamp) for t in msg.transforms} == {now - 5_000_000}  # the newest input's stamp
    expected = FRAMES.dynamic(RIG.fk(LENGTHS), Q)
    for k, t in enumerate(msg.transforms):
        tr, r = t.transform.translation, t.transform.rotation
        assert np.allclose([tr.x, tr.y, tr.z], expected.translation[k], atol=1e-12)
        assert np.allclose([r.x, r.y, r.z, r.w], expected.rotation[k], atol=1e-12)
    platform = _by_child(msg)['platform'].transform.translation
    assert np.allclose([platform.x, platform.y, platform.z], X_P, atol=1e-9)  # FK of the measured lengths
    # nothing newer came: nothing more is published (no repeated stamps for tf2 to drop)
    n = len(peer.tf)
    spin_until(ex, lambda: node.pub_tf.sent == n and len(peer.diagnostics) >= 1, 3.0)
    ex.spin_once(timeout_sec=0.2)
    assert len(peer.tf) == n == node.pub_tf.sent


@hst.composite
def _states(draw: hst.DrawFn) -> tuple[np.ndarray, np.ndarray, int, int]:
    """(cable lengths, arm positions, arm stamp offset, winch stamp offset [ns], never equal): a platform in the
    model's workspace with its cables in range, the arm within its position limits (test_frames.py)."""
    lo, hi = CFG.platform.workspace_min, CFG.platform.workspace_max
    while True:
        x = np.array([draw(hst.floats(float(lo[k]), float(hi[k]))) for k in range(3)])
        ik = RIG.ik(x)
        if ik.ok:
            break
    lim = CFG.arm.position_limit
    q = np.array([draw(hst.floats(-float(lim[k]), float(lim[k]))) for k in range(7)])
    # never the same stamp: the second input of a tie is not newer than a message the first made
    offsets = hst.integers(0, 250_000_000)
    return ik.lengths, q, 2 * draw(offsets), 2 * draw(offsets) + 1


def _world(transforms: list) -> dict[str, np.ndarray]:
    """Every frame's 4x4 placement in ``world``, composed along the parents of received transforms."""
    edges = {t.child_frame_id: t for t in transforms}
    out = {'world': np.eye(4)}

    def place(name: str) -> np.ndarray:
        if name not in out:
            t = edges[name]
            tr, r = t.transform.translation, t.transform.rotation
            m = np.eye(4)
            m[:3, :3] = pin.Quaternion(r.w, r.x, r.y, r.z).toRotationMatrix()
            m[:3, 3] = [tr.x, tr.y, tr.z]
            out[name] = place(t.header.frame_id) @ m
        return out[name]

    for name in edges:
        place(name)
    return out


def test_tf_is_the_forward_kinematics_of_random_measured_states(system) -> None:
    """At random cable lengths and arm positions (and which input is the newer, by how much): the
    last tf message of each state has the DYNAMIC parents and children, the newest input's stamp
    on every transform, the transforms of sam_viz.frames, and composed with the published
    tf_static, the placements of the controller's reduced model (Pinocchio FK) at the rigging FK
    of the lengths, with every cable attachment the measured length from the hook."""
    node, peer, ex = system()
    statics: list[TFMessage] = []
    peer.node.create_subscription(TFMessage, '/sam/tf_static', statics.append, LATCHED_QOS)
    spin_until(ex, lambda: statics, 10.0, message='the latched tf_static')
    reduced = load_reduced_model(CFG)
    data = reduced.data()
    hook = np.eye(4)
    hook[2, 3] = -CFG.crane.chain_length  # A below O at rest, gravity aligned
    base = [node.get_clock().now().nanoseconds]

    @settings(max_examples=10, deadline=None)
    @given(_states())
    def check(state: tuple[np.ndarray, np.ndarray, int, int]) -> None:
        lengths, q, arm_off, winch_off = state
        # each state's stamps later than the last one's: the node publishes only newer input
        arm_ns, winch_ns = base[0] + 1_000_000_000 + arm_off, base[0] + 1_000_000_000 + winch_off
        base[0] += 2_000_000_000
        newest = max(arm_ns, winch_ns)
        # the newer input last, once the other is taken: the message stamped `newest` holds both
        if arm_ns <= winch_ns:
            peer.send(q=q, lengths=None, arm_ns=arm_ns)
            spin_until(ex, lambda: node.arm.stamp_ns == arm_ns, 5.0, message='the arm state taken')
            peer.send(q=None, lengths=lengths, winch_ns=winch_ns)
        else:
            peer.send(q=None, lengths=lengths, winch_ns=winch_ns)
            spin_until(ex, lambda: node.winch.stamp_ns == winch_ns, 5.0, message='the cable lengths taken')
            peer.send(q=q, lengths=None, arm_ns=arm_ns)
        msg = spin_until(ex, lambda: peer.tf and _ns(peer.tf[-1].transforms[0].header.stamp) == newest
                         and peer.tf[-1], 5.0, message=f'a tf message stamped {newest}')
        assert [(t.header.frame_id, t.child_frame_id) for t in msg.transforms] == list(DYNAMIC)
        assert {_ns(t.header.stamp) for t in msg.transforms} == {newest}
        x_p = RIG.fk(lengths)
        expected = FRAMES.dynamic(x_p, q)
        for k, t in enumerate(msg.transforms):
            tr, r = t.transform.translation, t.transform.rotation
            assert np.allclose([tr.x, tr.y, tr.z], expected.translation[k], atol=1e-12), t.child_frame_id
            assert np.allclose([r.x, r.y, r.z, r.w], expected.rotation[k], atol=1e-12), t.child_frame_id
        world = _world([*statics[0].transforms, *msg.transforms])
        assert np.allclose(world['hook'], hook, atol=1e-12)
        assert np.allclose(world['platform'][:3, 3], hook[:3, 3] + x_p, atol=1e-12)  # level: FK of the lengths
        gamma = np.zeros(reduced.model.nq)
        gamma[reduced.platform_idx], gamma[reduced.arm_idx] = x_p, q
        pin.framesForwardKinematics(reduced.model, data, gamma)
        for name in ('platform', 'arm_base', *ARM_LINKS, 'ee'):
            ref = hook @ data.oMf[reduced.model.getFrameId(name)].homogeneous
            assert np.allclose(world[name], ref, atol=1e-9), name
        assert np.allclose([np.linalg.norm(world[a][:3, 3] - world['hook'][:3, 3]) for a in ATTACHMENTS], lengths,
                           atol=1e-9)

    check()
    assert all(_finite(m) for m in peer.tf)
    stamps = [_ns(m.transforms[0].header.stamp) for m in peer.tf]
    assert stamps == sorted(set(stamps))  # every message newer than the last


def test_tf_static_and_robot_description_reach_a_late_subscriber(system) -> None:
    node, peer, ex = system()
    statics: list[TFMessage] = []
    descriptions: list[String] = []
    # created after the node published both, once
    peer.node.create_subscription(TFMessage, '/sam/tf_static', statics.append, LATCHED_QOS)
    peer.node.create_subscription(String, '/sam/robot_description', descriptions.append, LATCHED_QOS)
    spin_until(ex, lambda: statics and descriptions, 10.0, message='the latched tf_static and robot_description')
    assert node.pub_static.sent == 1 and node.pub_description.sent == 1
    (static,) = statics
    assert [(t.header.frame_id, t.child_frame_id) for t in static.transforms] == list(STATIC)
    hook = _by_child(static)['hook'].transform
    assert (hook.translation.x, hook.translation.y, hook.translation.z) == (0.0, 0.0, -CFG.crane.chain_length)
    model = pin.buildModelFromXML(descriptions[0].data)
    assert list(model.names) == ['universe', 'platform_joint', *CFG.arm.joint_names]
    for frame in ('world', 'hook', 'platform', 'arm_base', *ARM_LINKS, 'ee', *ATTACHMENTS):
        assert model.existFrame(frame), frame


def test_a_nan_joint_state_never_makes_a_nan_frame(system) -> None:
    node, peer, ex = system()
    t0 = node.get_clock().now().nanoseconds
    peer.send(arm_ns=t0, winch_ns=t0)
    spin_until(ex, lambda: peer.tf, 10.0, message='a first tf message')
    bad = Q.copy()
    bad[2] = math.nan
    # one at a time: the inputs keep the newest sample only
    peer.send(q=bad, lengths=None, arm_ns=t0 + 1_000_000)
    spin_until(ex, lambda: node.arm.rejected == 1, 5.0, message='the NaN arm state rejected')
    peer.send(q=None, lengths=[0.8, math.inf, 0.8], winch_ns=t0 + 2_000_000)
    spin_until(ex, lambda: node.winch.rejected == 1, 5.0, message='the Inf cable length rejected')
    peer.send(q=Q[:5], lengths=None, arm_ns=t0 + 3_000_000)  # wrong length
    spin_until(ex, lambda: node.arm.rejected == 2, 5.0, message='the short arm state rejected')
    peer.send(q=None, lengths=LENGTHS, winch_ns=t0 + 4_000_000)  # a good state again: published with the held arm
    msg = spin_until(ex, lambda: peer.tf and _ns(peer.tf[-1].transforms[0].header.stamp) == t0 + 4_000_000
                     and peer.tf[-1], 5.0, message='tf from the good input')
    assert all(_finite(m) for m in peer.tf)
    expected = FRAMES.dynamic(RIG.fk(LENGTHS), Q)  # the last good arm state, held
    got = np.array([[t.transform.rotation.x, t.transform.rotation.y, t.transform.rotation.z, t.transform.rotation.w]
                    for t in msg.transforms])
    assert np.allclose(got, expected.rotation, atol=1e-12)

    def rejected_on_diagnostics():
        for arr in peer.diagnostics:
            for st in arr.status:
                v = {kv.key: kv.value for kv in st.values}
                if st.name == node.get_name() and v.get('rejected arm/joint_states') == '2':
                    return v
        return None

    values = spin_until(ex, rejected_on_diagnostics, 5.0, message='the rejections on /diagnostics')
    assert values['rejected winch/joint_states'] == '1'
    assert int(values['sent /sam/tf']) == node.pub_tf.sent >= 2


def test_fresh_input_is_ok_and_stale_input_is_reported(system) -> None:
    node, peer, ex = system()
    assert node.status()[1] == 'waiting for arm/joint_states; waiting for winch/joint_states'
    peer.send()
    spin_until(ex, lambda: peer.tf, 10.0, message='a tf message')
    assert node.status() == (b'\x00', 'publishing the measured state')
    node, peer, ex = system(Parameter('stale_after_s', value=0.3))
    peer.send()
    spin_until(ex, lambda: peer.tf, 10.0, message='a tf message')
    # the two inputs arrived one after the other, so they go stale one after the other
    level, _ = spin_until(
        ex, lambda: ('arm/joint_states stale' in node.status()[1] and 'winch/joint_states stale' in node.status()[1]
                     and node.status()), 5.0, message=lambda: f'both inputs to go stale (status: {node.status()})')
    assert level == b'\x01'


def test_on_simulation_time_an_unstamped_input_takes_the_node_clock(system) -> None:
    node, peer, ex = system(Parameter('use_sim_time', value=True))
    sim_ns = 123_456_000_000

    def clock_at_sim_time() -> bool:
        peer.clock.publish(Clock(clock=_stamp(sim_ns)))
        return node.get_clock().now().nanoseconds == sim_ns

    spin_until(ex, clock_at_sim_time, 10.0, message='the node clock on /clock')
    peer.send()  # header stamps zero
    msg = spin_until(ex, lambda: peer.tf and peer.tf[-1], 10.0, message='a tf message')
    assert {_ns(t.header.stamp) for t in msg.transforms} == {sim_ns}


def test_frame_prefix_prefixes_every_frame(system) -> None:
    _, peer, ex = system(Parameter('frame_prefix', value='sam2/'))
    peer.send()
    msg = spin_until(ex, lambda: peer.tf and peer.tf[-1], 10.0, message='a tf message')
    assert [(t.header.frame_id, t.child_frame_id) for t in msg.transforms] == [
        (f'sam2/{p}', f'sam2/{c}') for p, c in DYNAMIC]


@pytest.mark.parametrize(('name', 'value', 'valid'), [
    ('frame_prefix', '/sam2/', 'without whitespace or a leading /'),
    ('rate_hz', 0.0, '[0.1, 1000] Hz'),
    ('stale_after_s', -1.0, '[0.001, 3600] s'),
])
def test_invalid_parameters_stop_the_node_naming_them(ros_context, name, value, valid) -> None:
    with pytest.raises(VizParameterError, match=name) as exc:
        StatePublisherNode(context=ros_context, parameter_overrides=[Parameter(name, value=value)])
    assert valid in str(exc.value)


def test_help_is_plain_text() -> None:
    exe = Path(sys.executable).parent / 'sam-state-publisher'
    r = subprocess.run([str(exe), '--help'], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert 'arm/joint_states' in r.stdout and 'frame_prefix' in r.stdout and 'rate_hz' in r.stdout
    assert '``' not in r.stdout and ':mod:' not in r.stdout


@pytest.mark.system
def test_the_entry_point_serves_a_viewer_in_another_process(spawn, ros_context) -> None:
    proc = spawn('sam-state-publisher', '--ros-args', '-r', '__ns:=/sam2', '-p', 'rate_hz:=20.0')
    peer = Peer(ros_context, ns='/sam2')
    statics: list[TFMessage] = []
    peer.node.create_subscription(TFMessage, '/sam2/tf_static', statics.append, LATCHED_QOS)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(peer.node)
    try:
        spin_until(ex, lambda: statics, 30.0, message='/sam2/tf_static from the process')

        def tf_arrived() -> bool:
            peer.send()  # best effort until matched: sent again until the frames come
            ex.spin_once(timeout_sec=0.05)
            return bool(peer.tf)

        spin_until(ex, tf_arrived, 30.0, message='/sam2/tf from the process')
        assert [t.child_frame_id for t in peer.tf[-1].transforms] == [c for _, c in DYNAMIC]
    finally:
        ex.shutdown()
        peer.node.destroy_node()
    assert proc.stop() == 0, proc.output()


def test_the_imu_tilts_the_platform_about_the_hook(system) -> None:
    node, peer, ex = system()
    spin_until(ex, lambda: peer.imu.get_subscription_count(), 10.0, message='the IMU subscription')
    roll, pitch = 0.02, -0.03
    quat = pin.Quaternion(pin.rpy.rpyToMatrix(roll, pitch, 0.0)).coeffs()
    expected_tilt = tilt_angles(quat)
    t0 = node.get_clock().now().nanoseconds
    imu = Imu()
    imu.header.stamp = _stamp(t0 + 1_000_000)
    imu.orientation.x, imu.orientation.y, imu.orientation.z, imu.orientation.w = (float(c) for c in quat)
    peer.imu.publish(imu)
    spin_until(ex, lambda: node.imu.values is not None, 5.0, message='the IMU taken')
    peer.send(arm_ns=t0, winch_ns=t0)
    msg = spin_until(ex, lambda: peer.tf and peer.tf[-1], 10.0, message='a tf message')
    assert _ns(msg.transforms[0].header.stamp) == t0 + 1_000_000  # the IMU was the newest input
    expected = FRAMES.dynamic(RIG.fk(LENGTHS), Q, expected_tilt)
    r = _by_child(msg)['platform'].transform.rotation
    assert np.allclose([r.x, r.y, r.z, r.w], expected.rotation[0], atol=1e-12)
    bad = Imu()
    bad.orientation.x = math.nan
    peer.imu.publish(bad)
    spin_until(ex, lambda: node.imu.rejected == 1, 5.0, message='the NaN IMU rejected')
    assert node.tilt == expected_tilt  # the last good tilt, held
