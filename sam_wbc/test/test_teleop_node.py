"""sam-teleop wiring: real rclpy on a private context, and the real entry point in its own process."""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sam_node.testing import spin_until
from sam_wbc.teleop import ParameterError
from sam_wbc.teleop_node import JOY_QOS, STATE_QOS, TeleopNode
from sensor_msgs.msg import Joy

from sam_msgs.msg import WbcState

pytestmark = pytest.mark.ros
#: Test subscribers keep every message (the nodes' keep-last-1 target QoS is for the controller).
RECORD_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)

ANCHOR_P = (-0.7, 0.0, -1.7)
ANCHOR_Q = (1.0, 0.0, 0.0, 0.0)


def entry_point(name: str) -> str:
    """The console script: in the venv's bin/, or where setup.cfg's script_dir puts it (lib/sam_wbc/)."""
    venv = Path(sys.executable).parent.parent
    for p in (venv / 'bin' / name, venv / 'lib' / 'sam_wbc' / name):
        if p.exists():
            return str(p)
    pytest.fail(f'entry point {name} is not installed (run tools/setup.py)')


def wbc_state(p: tuple[float, ...] = ANCHOR_P, q: tuple[float, ...] = ANCHOR_Q, frame: str = 'hook') -> WbcState:
    m = WbcState()
    m.header.frame_id = frame
    m.platform_position.z = -0.9  # nominal: the shoulder (reach sphere centre) is platform + offset
    m.ee_pose.position.x, m.ee_pose.position.y, m.ee_pose.position.z = p
    m.ee_pose.orientation.x, m.ee_pose.orientation.y, m.ee_pose.orientation.z, m.ee_pose.orientation.w = q
    return m


def joy(enable: bool = True, x: float = 0.0, n_axes: int = 8, n_buttons: int = 11) -> Joy:
    m = Joy()
    m.axes = [0.0] * n_axes
    if n_axes > 1:
        m.axes[1] = x
    m.buttons = [0] * n_buttons
    if n_buttons > 4:
        m.buttons[4] = int(enable)
    return m


class Bench:
    """A tester node on the same private context: publishes state and Joy, records targets."""

    def __init__(self, ctx: Any, state_rate_hz: float = 50.0) -> None:
        import rclpy

        self.node = rclpy.create_node('teleop_tester', context=ctx)
        self.targets: list[PoseStamped] = []
        self.node.create_subscription(PoseStamped, '/sam/ee/target_pose', self.targets.append, RECORD_QOS)
        self.state_pub = self.node.create_publisher(WbcState, '/sam/wbc/state', STATE_QOS)
        self.joy_pub = self.node.create_publisher(Joy, '/sam/joy', JOY_QOS)
        self.state: WbcState | None = wbc_state()
        self.joy: Joy | None = None
        self.node.create_timer(1.0 / state_rate_hz, self._tick)

    def _tick(self) -> None:
        if self.state is not None:
            self.state_pub.publish(self.state)
        if self.joy is not None:
            self.joy_pub.publish(self.joy)  # 50 Hz, like joy's autorepeat

    def position(self, k: int = -1) -> np.ndarray:
        p = self.targets[k].pose.position
        return np.array([p.x, p.y, p.z])


def make(ctx: Any, **params: Any) -> tuple[TeleopNode, Bench, SingleThreadedExecutor]:
    defaults = {'max_lead_m': 0.0, 'rate_hz': 100.0}
    defaults.update(params)
    node = TeleopNode(context=ctx, parameter_overrides=[Parameter(k, value=v) for k, v in defaults.items()])
    bench = Bench(ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    ex.add_node(bench.node)
    return node, bench, ex


def spin_for(ex: SingleThreadedExecutor, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        ex.spin_once(timeout_sec=0.01)


def test_joy_moves_the_target_from_the_measured_pose_and_release_holds(ros_context: Any) -> None:
    node, bench, ex = make(ros_context)
    try:
        spin_until(ex, lambda: bench.targets, 10.0, message='the first target')
        first = bench.targets[0]
        assert first.header.frame_id == 'hook'
        assert bench.position(0) == pytest.approx(ANCHOR_P, abs=1e-12)
        assert (first.pose.orientation.x, first.pose.orientation.w) == (1.0, 0.0)
        # deadman + full +x for ~1 s
        bench.joy = joy(x=1.0)
        t0 = time.monotonic()
        spin_until(ex, lambda: bench.position()[0] > ANCHOR_P[0] + 0.02, 10.0, message='the target to move +x')
        elapsed = time.monotonic() - t0
        moved = bench.position() - np.array(ANCHOR_P)
        # 0.05 m/s default scale: 2 cm in about 0.4 s, never faster than the scale allows
        assert moved[0] <= 0.05 * elapsed + 0.005
        assert moved[1:] == pytest.approx([0.0, 0.0], abs=1e-12)
        # release the deadman: the target holds
        bench.joy = joy(enable=False, x=1.0)
        spin_for(ex, 0.2)
        held = bench.position()
        spin_for(ex, 0.3)
        assert bench.position() == pytest.approx(held, abs=1e-12)
        assert node.published >= len(bench.targets) > 10
    finally:
        ex.shutdown()
        node.destroy_node()
        bench.node.destroy_node()


def test_joystick_silence_times_out_and_holds(ros_context: Any) -> None:
    node, bench, ex = make(ros_context, timeout_s=0.2)
    try:
        bench.joy = joy(x=1.0)
        spin_until(ex, lambda: bench.targets and bench.position()[0] > ANCHOR_P[0] + 0.005, 10.0)
        bench.joy = None  # the joystick node died
        spin_for(ex, 0.3)
        held = bench.position()
        spin_for(ex, 0.4)
        assert bench.position() == pytest.approx(held, abs=1e-12)
        assert 'timeout' in node._last_hold
    finally:
        ex.shutdown()
        node.destroy_node()
        bench.node.destroy_node()


@pytest.mark.parametrize('bad', [
    joy(x=float('nan')),  # NaN on the mapped x axis
    joy(x=1.0, n_axes=3),  # too few axes for axis_linear.z = 4
    joy(x=1.0, n_buttons=2),  # too few buttons for the enable button
])
def test_bad_joy_is_rejected_and_the_target_holds(ros_context: Any, bad: Joy) -> None:
    node, bench, ex = make(ros_context)
    try:
        bench.joy = bad
        spin_until(ex, lambda: node.rejected_joy >= 5 and bench.targets, 10.0)
        spin_for(ex, 0.2)
        # only the anchor was ever published: the target never moved
        assert len(bench.targets) == node.published == 1
        assert bench.position(0) == pytest.approx(ANCHOR_P, abs=1e-12)
    finally:
        ex.shutdown()
        node.destroy_node()
        bench.node.destroy_node()


@pytest.mark.parametrize('state', [
    wbc_state(q=(0.0, 0.0, 0.0, 2.0)),  # not normalised
    wbc_state(p=(float('inf'), 0.0, -1.7)),
    wbc_state(frame='world'),
])
def test_bad_measured_pose_never_anchors(ros_context: Any, state: WbcState) -> None:
    node, bench, ex = make(ros_context)
    try:
        bench.state = state
        bench.joy = joy(x=1.0)
        spin_until(ex, lambda: node.rejected_state >= 5, 10.0)
        assert not bench.targets and not node.core.anchored
        bench.state = wbc_state()  # a good one anchors
        spin_until(ex, lambda: bench.targets, 10.0)
    finally:
        ex.shutdown()
        node.destroy_node()
        bench.node.destroy_node()


def test_a_held_target_is_not_resent_and_a_wbc_hold_reanchors(ros_context: Any) -> None:
    from std_srvs.srv import Trigger

    node, bench, ex = make(ros_context)
    try:
        bench.joy = joy(x=1.0)
        spin_until(ex, lambda: bench.targets and bench.position()[0] > ANCHOR_P[0] + 0.01, 10.0)
        bench.joy = joy(enable=False)
        spin_for(ex, 0.2)
        n = node.published
        spin_for(ex, 0.5)
        assert node.published == n  # holding: nothing re-sent (sam-wbc's ~/hold stays in force)
        # sam-wbc enters a hold with the arm elsewhere: the target follows the measured pose ...
        moved = (ANCHOR_P[0] + 0.003, 0.0, -1.7)
        bench.state = wbc_state(p=moved)
        bench.state.holding = True
        spin_until(ex, lambda: np.allclose(node.core.target.position, moved, atol=1e-12), 10.0,
                   message='the re-anchor on the sam-wbc hold')
        # ... and the next motion starts there, without a jump
        bench.state.holding = False
        bench.joy = joy(x=1.0)
        k = len(bench.targets)
        spin_until(ex, lambda: len(bench.targets) > k + 3, 10.0)
        assert bench.position(k)[0] - moved[0] == pytest.approx(0.0, abs=0.05 * 0.05)
        # the ~/reanchor service does the same on demand, and publishes the anchor
        bench.joy = joy(enable=False)
        spin_until(ex, lambda: not node.core._command.enabled, 10.0, message='the deadman release')
        client = bench.node.create_client(Trigger, '/sam/sam_teleop/reanchor')
        assert client.wait_for_service(timeout_sec=5.0)
        future = client.call_async(Trigger.Request())
        spin_until(ex, future.done, 10.0)
        assert future.result().success, future.result().message
        spin_until(ex, lambda: np.allclose(bench.position(), moved, atol=1e-12), 10.0, message='the re-anchored target')
    finally:
        ex.shutdown()
        node.destroy_node()
        bench.node.destroy_node()


def test_anchoring_waits_for_sam_wbc_to_settle(ros_context: Any, capfd: pytest.CaptureFixture[str]) -> None:
    node, bench, ex = make(ros_context)
    try:
        bench.state = wbc_state()
        bench.state.ee_error = [0.05, 0.0, 0.0, 0.0, 0.0, 0.0]  # a start-up transient: 5 cm off
        spin_for(ex, 0.5)
        assert not node.core.anchored and not bench.targets
        assert 'waiting for sam-wbc to settle before anchoring: EE position error 50.0 mm' in capfd.readouterr().err
        bench.state.ee_error = [0.002, 0.0, 0.0, 0.0, 0.0, 0.0]
        spin_until(ex, lambda: bench.targets, 10.0, message='the anchor once settled')
    finally:
        ex.shutdown()
        node.destroy_node()
        bench.node.destroy_node()


def test_the_joystick_is_the_robots_own_under_its_namespace(ros_context: Any, tmp_path: Path) -> None:
    """``joy`` is relative: sam-teleop and sam-joy of a robot moved by ``-r __ns:=/sam2`` use ``/sam2/joy``."""
    from sam_wbc.joy_node import JoyNode

    ns = ['--ros-args', '-r', '__ns:=/sam2']
    teleop = TeleopNode(context=ros_context, cli_args=ns)
    joy = JoyNode(context=ros_context, cli_args=ns,
                  parameter_overrides=[Parameter('dev', value=str(tmp_path / 'missing'))])
    default = TeleopNode(context=ros_context)
    try:
        assert [s.topic_name for s in teleop.subscriptions if s.msg_type is Joy] == ['/sam2/joy']
        assert joy.pub.topic_name == '/sam2/joy'
        assert [s.topic_name for s in default.subscriptions if s.msg_type is Joy] == ['/sam/joy']
    finally:
        for n in (teleop, joy, default):
            n.destroy_node()


def test_parameters_are_validated_on_set_and_applied(ros_context: Any) -> None:
    node, bench, ex = make(ros_context)
    try:
        r = node.set_parameters([Parameter('timeout_s', value=-1.0)])[0]
        assert not r.successful and "'timeout_s'" in r.reason and '(0, 60]' in r.reason
        r = node.set_parameters([Parameter('axis_linear.x', value=70)])[0]
        assert not r.successful and "'axis_linear.x'" in r.reason
        assert node.get_parameter('timeout_s').value == 0.5  # refused: unchanged
        r = node.set_parameters([Parameter('scale_linear.x', value=0.1), Parameter('rate_hz', value=20)])[0]
        assert r.successful
        assert node.core.config.scale_linear[0] == 0.1 and node.rate_hz == 20.0
    finally:
        ex.shutdown()
        node.destroy_node()
        bench.node.destroy_node()


@pytest.mark.parametrize(('name', 'value', 'valid'), [
    ('enable_button', -1, '[0, 63]'),
    ('workspace_max', [0.0, 0.0, -3.0], 'workspace_min'),
    ('reach_radius_m', 2.0, '[0, 0.968] m'),
    ('velocity_frame', 'world', "['hook', 'ee']"),
    ('rate_hz', 0.0, '(0, 1000] Hz'),
    ('anchor_max_error_m', -0.01, '[0, 1] m'),
    ('anchor_at_s', -0.5, '[0, 1e6] s'),
    ('anchor_at_s', 1.0, 'without use_sim_time'),  # a time of a simulation: needs its clock
    ('lead_s', 0.0, '(0, 1] s'),
])
def test_invalid_parameters_stop_the_node_at_start_up(ros_context: Any, name: str, value: Any, valid: str) -> None:
    with pytest.raises(ParameterError) as e:
        TeleopNode(context=ros_context, parameter_overrides=[Parameter(name, value=value)])
    assert e.value.name == name and valid in str(e.value)


@pytest.mark.system
def test_sam_teleop_process_follows_a_joy_publisher(ros_context: Any, spawn: Any) -> None:
    """The real `sam-teleop` entry point, in its own process, driven over DDS."""
    proc = spawn(entry_point('sam-teleop'), '--ros-args', '-p', 'scale_linear.x:=0.2', '-p', 'max_lead_m:=0.0',
                 name='sam-teleop')
    proc.wait_for_output(r'teleop: hold button 4', 30.0)
    bench = Bench(ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(bench.node)
    try:
        spin_until(ex, lambda: bench.targets, 30.0, message='targets from sam-teleop')
        assert bench.position(0) == pytest.approx(ANCHOR_P, abs=1e-9)
        assert 'anchored the target on the measured EE pose [-0.7, 0.0, -1.7]' in proc.output()
        bench.joy = joy(enable=False, x=1.0)  # no deadman: no motion
        spin_for(ex, 0.5)
        assert bench.position() == pytest.approx(ANCHOR_P, abs=1e-12)
        bench.joy = joy(x=1.0)
        spin_until(ex, lambda: bench.position()[0] > ANCHOR_P[0] + 0.05, 20.0, message='the target to move +x')
        assert bench.position()[1:] == pytest.approx(ANCHOR_P[1:], abs=1e-12)
        # the joystick goes silent: sam-teleop says so and holds
        bench.joy = None
        spin_until(ex, lambda: 'holding: joystick timeout' in proc.output(), 10.0, message='the timeout')
        spin_for(ex, 0.2)  # targets already in flight
        held = bench.position()
        spin_for(ex, 0.5)
        assert bench.position() == pytest.approx(held, abs=1e-12)
        assert proc.alive()
    finally:
        ex.shutdown()
        bench.node.destroy_node()
    assert proc.stop() == 0


def test_the_real_wbc_node_accepts_the_teleop_targets(ros_context: Any) -> None:
    """Contract with sam-wbc (in-process): it anchors teleop and takes its targets (arm frozen at home)."""
    import rclpy
    from sam_wbc.wbc_node import WbcNode
    from sensor_msgs.msg import JointState

    from sam_description import load_config
    from sam_msgs.msg import PlatformReference

    cfg = load_config()
    # Generous input timeouts: on a loaded machine one executor for three nodes can be late,
    # and a stale-input hold in sam-wbc is not what this test is about.
    wbc = WbcNode(context=ros_context, parameter_overrides=[
        Parameter('rate_hz', value=100.0), Parameter('state_decimation', value=1),
        Parameter('joint_state_timeout_s', value=1.0), Parameter('platform_timeout_s', value=1.0)])
    teleop = TeleopNode(context=ros_context, parameter_overrides=[Parameter('scale_linear.z', value=0.2)])
    peer = rclpy.create_node('arm_admittance_and_joystick', context=ros_context)
    js_pub = peer.create_publisher(JointState, '/sam/arm/joint_states', 10)
    ref_pub = peer.create_publisher(PlatformReference, '/sam/platform/reference', 10)
    joy_pub = peer.create_publisher(Joy, '/sam/joy', JOY_QOS)
    states: list[WbcState] = []
    peer.create_subscription(WbcState, '/sam/wbc/state', states.append, 50)
    stick = joy()
    stick.axes[4] = -1.0  # right stick pulled down: -z

    def tick() -> None:
        js = JointState()
        js.header.stamp = peer.get_clock().now().to_msg()
        js.name = list(cfg.arm.joint_names)
        js.position = [float(v) for v in cfg.arm.home_position]
        js.velocity = [0.0] * 7
        js_pub.publish(js)
        ref = PlatformReference()
        ref.header.stamp = js.header.stamp  # on sam-wbc's clock (it checks the stamp)
        ref.position.x, ref.position.y, ref.position.z = (float(v) for v in cfg.platform.nominal_position)
        ref_pub.publish(ref)
        joy_pub.publish(stick)

    peer.create_timer(0.01, tick)
    ex = SingleThreadedExecutor(context=ros_context)
    for n in (wbc, teleop, peer):
        ex.add_node(n)
    try:
        spin_until(ex, lambda: teleop.core.anchored and states, 30.0, message='teleop anchored on sam-wbc state')
        z0 = teleop.core.target.position[2]
        spin_until(ex, lambda: states[-1].ee_target.position.z < z0 - 0.1, 30.0, message='sam-wbc to take the targets')
        # release the deadman: the last target sam-wbc holds is the one teleop published
        stick.buttons[4] = 0
        spin_for(ex, 0.5)
        t = states[-1].ee_target.position
        assert np.array([t.x, t.y, t.z]) == pytest.approx(teleop.core.target.position, abs=1e-9)
        # ... which the reach sphere and the leash kept where sam-wbc accepts it
        assert np.linalg.norm(teleop.core.target.position - teleop.core.workspace.reach_center) <= teleop.core.config.workspace.reach_radius + 1e-9
        assert teleop.rejected_state == 0
    finally:
        ex.shutdown()
        for n in (wbc, teleop, peer):
            n.destroy_node()
