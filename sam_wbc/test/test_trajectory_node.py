"""sam-trajectory wiring: real rclpy on a private context, and the real entry point exiting when done."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sam_node.testing import spin_until, wait_for
from sam_wbc.teleop import ParameterError
from sam_wbc.teleop_node import STATE_QOS
from sam_wbc.trajectory_node import TrajectoryNode

from sam_msgs.msg import WbcState

pytestmark = pytest.mark.ros
#: Test subscribers keep every message (the nodes' keep-last-1 target QoS is for the controller).
RECORD_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)

ANCHOR_P = (-0.737, 0.0, -1.717)


def entry_point(name: str) -> str:
    venv = Path(sys.executable).parent.parent
    for p in (venv / 'bin' / name, venv / 'lib' / 'sam_wbc' / name):
        if p.exists():
            return str(p)
    pytest.fail(f'entry point {name} is not installed (run tools/setup.py)')


class Bench:
    def __init__(self, ctx: Any, q: tuple[float, ...] = (0.0, 0.9, 0.0, 0.4359)) -> None:
        import rclpy

        self.node = rclpy.create_node('trajectory_tester', context=ctx)
        self.targets: list[PoseStamped] = []
        self.node.create_subscription(PoseStamped, '/sam/ee/target_pose', self.targets.append, RECORD_QOS)
        pub = self.node.create_publisher(WbcState, '/sam/wbc/state', STATE_QOS)
        self.state = WbcState()
        self.state.header.frame_id = 'hook'
        self.state.platform_position.z = -0.9
        p, o = self.state.ee_pose.position, self.state.ee_pose.orientation
        p.x, p.y, p.z = ANCHOR_P
        o.x, o.y, o.z, o.w = q
        self.node.create_timer(0.02, lambda: pub.publish(self.state))

    def positions(self) -> np.ndarray:
        return np.array([[t.pose.position.x, t.pose.position.y, t.pose.position.z] for t in self.targets])


def make(ctx: Any, **params: Any) -> tuple[TrajectoryNode, Bench, SingleThreadedExecutor]:
    node = TrajectoryNode(context=ctx, parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
    bench = Bench(ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    ex.add_node(bench.node)
    return node, bench, ex


def test_lateral_trajectory_is_anchored_published_and_finishes(ros_context: Any,
                                                               capfd: pytest.CaptureFixture[str]) -> None:
    node, bench, ex = make(ros_context, amplitude_m=0.05, duration_s=1.0, start_delay_s=0.2, rate_hz=100.0,
                           repetitions=2)
    try:
        spin_until(ex, lambda: node.finished, 20.0, message='the trajectory to finish')
        # the last target (t >= total) is exactly the anchor: wait for it to arrive
        spin_until(ex, lambda: np.array_equal(bench.positions()[-1], ANCHOR_P), 5.0, message='the final target')
        p = bench.positions()
        assert len(p) > 100  # ~2.2 s at 100 Hz
        assert all(t.header.frame_id == 'hook' for t in bench.targets)
        assert p[0] == pytest.approx(ANCHOR_P, abs=1e-9)
        dy = p[:, 1] - ANCHOR_P[1]
        assert dy.max() == pytest.approx(0.05, abs=1e-3) and dy.min() >= -1e-12
        assert np.abs(p[:, [0, 2]] - np.array(ANCHOR_P)[[0, 2]]).max() < 1e-12
        # the last published target is the end of the closed path: back at the anchor
        assert p[-1] == pytest.approx(ANCHOR_P, abs=1e-9)
        # orientation held at the (renormalised) anchor orientation
        o = bench.targets[len(p) // 2].pose.orientation
        q = np.array([o.x, o.y, o.z, o.w])
        assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-12)
        assert q == pytest.approx(np.array([0.0, 0.9, 0.0, 0.4359]) / np.linalg.norm([0.9, 0.4359]), abs=1e-12)
        err = capfd.readouterr().err
        for line in ('anchored on the measured EE pose', 'repetition 1/2: out', 'repetition 2/2: back', 'done: 2'):
            assert line in err
        assert node.exit_code == 0
    finally:
        ex.shutdown()
        node.destroy_node()
        bench.node.destroy_node()


def test_hold_final_keeps_publishing_after_done(ros_context: Any) -> None:
    node, bench, ex = make(ros_context, amplitude_m=0.02, duration_s=0.6, start_delay_s=0.0, hold_final=True)
    try:
        spin_until(ex, lambda: node._last_sample is not None and node._last_sample.done, 20.0)
        n = node.published
        spin_until(ex, lambda: node.published > n + 10, 5.0, message='publishing the final pose')
        assert not node.finished
        assert bench.positions()[-1] == pytest.approx(ANCHOR_P, abs=1e-9)
    finally:
        ex.shutdown()
        node.destroy_node()
        bench.node.destroy_node()


def test_targets_outside_the_workspace_are_clamped(ros_context: Any, capfd: pytest.CaptureFixture[str]) -> None:
    # box edge 2 cm to the side of the anchor: the 5 cm excursion is cut at it
    node, bench, ex = make(ros_context, amplitude_m=0.05, duration_s=1.0, start_delay_s=0.0,
                           workspace_max=[0.9, 0.02, -1.05])
    try:
        spin_until(ex, lambda: node.finished, 20.0)
        p = bench.positions()
        assert p[:, 1].max() == pytest.approx(0.02, abs=1e-12)
        err = capfd.readouterr().err
        assert 'the planned path leaves the workspace' in err and 'target clamped: y = ' in err
    finally:
        ex.shutdown()
        node.destroy_node()
        bench.node.destroy_node()


def test_parameters_are_fixed_once_running(ros_context: Any) -> None:
    node, bench, ex = make(ros_context)
    try:
        r = node.set_parameters([Parameter('amplitude_m', value=0.1)])[0]
        assert not r.successful and 'restart sam-trajectory' in r.reason
    finally:
        ex.shutdown()
        node.destroy_node()
        bench.node.destroy_node()


@pytest.mark.parametrize(('params', 'name', 'valid'), [
    ({'shape': 'circle'}, 'shape', "['lateral', 'pick_and_place']"),
    ({'amplitude_m': 2.0}, 'amplitude_m', '(0, 0.6] m'),
    ({'repetitions': 0}, 'repetitions', '[1, 10000]'),
    ({'duration_s': 0.5}, 'duration_s', 'max_speed_mps'),
    ({'direction': [0.0, 0.0]}, 'direction', 'three'),
    ({'rate_hz': -1.0}, 'rate_hz', '(0, 1000] Hz'),
    ({'symmetric': 1}, 'symmetric', 'true or false'),
])
def test_invalid_parameters_stop_the_node_at_start_up(ros_context: Any, params: dict[str, Any], name: str,
                                                      valid: str) -> None:
    with pytest.raises(ParameterError) as e:
        TrajectoryNode(context=ros_context, parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
    assert e.value.name == name and valid in str(e.value)


@pytest.mark.system
def test_sam_trajectory_process_runs_pick_and_place_and_exits(ros_context: Any, spawn: Any) -> None:
    proc = spawn(entry_point('sam-trajectory'), '--ros-args', '-p', 'shape:=pick_and_place', '-p', 'amplitude_m:=0.1',
                 '-p', 'lift_m:=0.05', '-p', 'grasp_pause_s:=0.2', '-p', 'duration_s:=4.0', '-p', 'start_delay_s:=0.0',
                 name='sam-trajectory')
    proc.wait_for_output(r'waiting for /sam/wbc/state', 30.0)
    bench = Bench(ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(bench.node)
    try:
        spin_until(ex, lambda: not proc.alive(), 30.0, message='sam-trajectory to finish and exit')
    finally:
        ex.shutdown()
        bench.node.destroy_node()
    assert proc.proc.returncode == 0, proc.output()
    out = proc.output()
    for segment in ('approach', 'descend', 'grasp', 'lift', 'transfer', 'place', 'release', 'return'):
        assert f'repetition 1/1: {segment}' in out
    assert 'done: 1 repetition(s)' in out
    p = bench.positions()
    assert len(p) > 50
    # it went down by lift_m and sideways by amplitude / 2 each way
    assert p[:, 2].min() == pytest.approx(ANCHOR_P[2] - 0.05, abs=2e-3)
    assert p[:, 1].min() == pytest.approx(-0.05, abs=2e-3) and p[:, 1].max() == pytest.approx(0.05, abs=2e-3)


@pytest.mark.system
def test_sam_trajectory_exit_code_on_invalid_parameter(spawn: Any) -> None:
    proc = spawn(entry_point('sam-trajectory'), '--ros-args', '-p', 'repetitions:=0', name='sam-trajectory-bad')
    wait_for(lambda: not proc.alive(), 30.0, message='sam-trajectory to exit')
    assert proc.proc.returncode == 2
    assert "ERROR: sam-trajectory: parameter 'repetitions' = 0 is invalid: expected an integer in [1, 10000]" in proc.output()


def test_the_real_wbc_node_accepts_and_follows_the_trajectory_targets(ros_context: Any) -> None:
    """Contract with sam-wbc (in-process): topic names, QoS, frame, quaternion and workspace agree.

    The arm is frozen at the home pose (no simulator): sam-wbc publishes the measured EE pose the
    trajectory anchors on, and its ``ee_target`` shows every target it accepted.
    """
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
    peer = rclpy.create_node('arm_and_admittance', context=ros_context)
    js_pub = peer.create_publisher(JointState, '/sam/arm/joint_states', 10)
    ref_pub = peer.create_publisher(PlatformReference, '/sam/platform/reference', 10)
    states: list[WbcState] = []
    peer.create_subscription(WbcState, '/sam/wbc/state', states.append, 50)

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

    peer.create_timer(0.01, tick)
    ex = SingleThreadedExecutor(context=ros_context)
    for n in (wbc, peer):
        ex.add_node(n)
    traj = None
    try:
        # sam-wbc first settles on the platform reference (its EE pose depends on it) ...
        nominal = cfg.platform.nominal_position
        spin_until(ex, lambda: states and states[-1].platform_position.z == pytest.approx(nominal[2]), 30.0,
                   message='sam-wbc to run on the platform reference')
        # ... then sam-trajectory starts and anchors on it
        traj = TrajectoryNode(context=ros_context, parameter_overrides=[
            Parameter('amplitude_m', value=0.1), Parameter('duration_s', value=2.0),
            Parameter('start_delay_s', value=0.0), Parameter('symmetric', value=True),
            Parameter('max_speed_mps', value=0.5)])
        ex.add_node(traj)
        spin_until(ex, lambda: traj.finished, 30.0, message='the trajectory to run through sam-wbc')
        assert traj.trajectory is not None
        anchor = traj.trajectory.anchor.position
        measured = states[-1].ee_pose.position
        assert anchor == pytest.approx([measured.x, measured.y, measured.z], abs=1e-9)  # anchored on sam-wbc's EE
        dy = np.array([s.ee_target.position.y for s in states]) - anchor[1]
        # sam-wbc took the targets: its EE target swept +-amplitude sideways
        assert dy.max() == pytest.approx(0.1, abs=5e-3) and dy.min() == pytest.approx(-0.1, abs=5e-3)
    finally:
        ex.shutdown()
        for n in (wbc, traj, peer):
            if n is not None:
                n.destroy_node()
