"""sam-admittance wiring with real rclpy on a private Context (in-process)."""

from __future__ import annotations

import sys

import numpy as np
import pytest
import rclpy
from geometry_msgs.msg import WrenchStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

from sam_admittance.errors import AdmittanceConfigError
from sam_admittance.node import AdmittanceNode
from sam_description import Rigging, load_config
from sam_node.testing import spin_until
from sam_msgs.msg import PlatformReference, WinchCommand, WinchStatus

pytestmark = pytest.mark.ros
CFG = load_config()


class Peer:
    def __init__(self, ctx) -> None:
        self.node = rclpy.create_node('peer', context=ctx)
        self.force_pub = self.node.create_publisher(WrenchStamped, '/sam/wbc/platform_force', 10)
        self.refs: list[PlatformReference] = []
        self.cmds: list[WinchCommand] = []
        self.node.create_subscription(PlatformReference, '/sam/platform/reference', self.refs.append, 10)
        self.node.create_subscription(WinchCommand, '/sam/winch/command', self.cmds.append, 10)
        self.force = None
        self.forces_sent = 0
        self.node.create_timer(0.005, self._tick)

    def _tick(self) -> None:
        if self.force is not None:
            self.forces_sent += 1
            m = WrenchStamped()
            m.header.frame_id = 'hook'
            m.wrench.force.x, m.wrench.force.y, m.wrench.force.z = (float(v) for v in self.force)
            self.force_pub.publish(m)


@pytest.fixture
def system(ros_context):
    # the peer's Python timer sends at the node's rate: its lateness (a late tick, then one on time)
    # is within the forces' schedule (sam_admittance.guards), so each force it sends is a step
    node = AdmittanceNode(context=ros_context, parameter_overrides=[
        Parameter('rate_hz', value=200.0), Parameter('force_timeout_s', value=0.2),
        Parameter('log_throttle_s', value=0.05), Parameter('stamp_tolerance_periods', value=4.0),
        Parameter('initial_position', value=[float(v) for v in CFG.platform.nominal_position])])
    peer = Peer(ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    ex.add_node(peer.node)
    try:
        yield node, peer, ex
    finally:
        ex.shutdown()
        peer.node.destroy_node()
        node.destroy_node()


def _pos(ref: PlatformReference) -> np.ndarray:
    return np.array([ref.position.x, ref.position.y, ref.position.z])


def _vel(ref: PlatformReference) -> np.ndarray:
    return np.array([ref.velocity.x, ref.velocity.y, ref.velocity.z])


def test_force_in_reference_and_cable_lengths_out(system):
    _, peer, ex = system
    spin_until(ex, lambda: peer.refs and peer.cmds, 10.0)
    assert np.allclose(_pos(peer.refs[-1]), CFG.platform.nominal_position)  # held until a force arrives
    peer.force = np.array([0.16, 0.0, 0.0])
    spin_until(ex, lambda: _vel(peer.refs[-1])[0] > 0.09, 10.0)  # towards D^-1 tau = 0.1 m/s
    ref, cmd = peer.refs[-1], peer.cmds[-1]
    assert ref.header.frame_id == 'hook' and not ref.clamped
    rig = Rigging.from_config(CFG)
    # the command belongs to (about) the published reference: lengths from IK, rates from its Jacobian
    spin_until(ex, lambda: len(peer.cmds) > 3, 5.0)
    cmd, ref = peer.cmds[-1], peer.refs[-1]
    assert len(cmd.length) == 3 and len(cmd.velocity) == 3
    assert np.allclose(cmd.length, rig.ik(_pos(ref)).lengths, atol=2e-3)
    assert np.all(np.asarray(cmd.length) >= CFG.cable.length_min)
    assert np.dot(cmd.velocity, rig.ik_jacobian(_pos(ref)) @ np.array([1.0, 0, 0])) != 0.0


def _winch_state(lengths, names=('winch_1', 'winch_2', 'winch_3')) -> JointState:
    js = JointState()
    js.name = list(names)
    js.position = [float(v) for v in lengths]
    js.velocity = [0.0, 0.0, 0.0]
    return js


def test_starts_from_the_measured_cable_lengths_not_the_nominal_position(ros_context):
    """Default: nothing is published until winch/joint_states arrive; then x_p = FK(lengths)."""
    node = AdmittanceNode(context=ros_context, parameter_overrides=[Parameter('rate_hz', value=200.0),
                                                                      Parameter('log_throttle_s', value=0.05)])
    peer = Peer(ros_context)
    pub = peer.node.create_publisher(JointState, '/sam/winch/joint_states', 10)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    ex.add_node(peer.node)
    try:
        rig = Rigging.from_config(CFG)
        x_true = np.asarray(CFG.platform.nominal_position) + np.array([0.07, -0.04, 0.05])
        lengths = rig.ik(x_true).lengths
        spin_until(ex, lambda: node._steps == 0 and 'waiting for winch/joint_states' in node._reason, 5.0)
        ex.spin_once(timeout_sec=0.2)
        assert not peer.refs and not peer.cmds  # no guessed reference, no winch command
        bad = _winch_state([np.nan, 0.8, 0.8])
        pub.publish(bad)
        spin_until(ex, lambda: node._rejected_lengths >= 1, 5.0)
        assert not node.started
        # published in another order than the driver's: matched by name
        pub.publish(_winch_state(lengths[[2, 0, 1]], names=('winch_3', 'winch_1', 'winch_2')))
        spin_until(ex, lambda: node.started and len(peer.refs) > 2, 5.0)
        assert np.allclose(_pos(peer.refs[-1]), x_true, atol=1e-9)
        assert np.allclose(peer.cmds[-1].length, lengths, atol=1e-9)  # the winches are told to stay
        assert np.all(_vel(peer.refs[-1]) == 0.0)
    finally:
        ex.shutdown()
        peer.node.destroy_node()
        node.destroy_node()


def test_stopped_winches_hold_the_reference_at_the_measured_position(ros_context):
    """A drive fault (driver not enabled): the reference no longer integrates tau_p, it follows the cables."""
    node = AdmittanceNode(context=ros_context, parameter_overrides=[Parameter('rate_hz', value=200.0),
                                                                      Parameter('log_throttle_s', value=0.05),
                                                                      Parameter('winch_timeout_s', value=0.3)])
    peer = Peer(ros_context)
    pub = peer.node.create_publisher(JointState, '/sam/winch/joint_states', 10)
    pub_status = peer.node.create_publisher(WinchStatus, '/sam/winch/status', 10)
    rig = Rigging.from_config(CFG)
    stopped = rig.ik(np.asarray(CFG.platform.nominal_position) + np.array([0.03, 0.0, 0.0])).lengths
    # the driver's joint states, as it sends them: at 100 Hz until it falls silent (None); a single
    # message would go stale (winch_timeout_s) whenever this process is slowed for 0.3 s
    measured: list = [rig.ik(CFG.platform.nominal_position).lengths]
    peer.node.create_timer(0.01, lambda: measured[0] is not None and pub.publish(_winch_state(measured[0])))
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    ex.add_node(peer.node)
    try:
        pub_status.publish(WinchStatus(enabled=True))
        spin_until(ex, lambda: node.started, 5.0)
        peer.force = np.array([0.0, 0.3, 0.0])  # pushes the reference sideways ...
        spin_until(ex, lambda: peer.refs and _vel(peer.refs[-1])[1] > 0.05, 5.0)
        measured[0] = stopped  # ... but a drive faults and the winches stop here
        pub_status.publish(WinchStatus(enabled=False, message='winch_2 (node 2): FAULT: following error'))
        spin_until(ex, lambda: 'winch driver not enabled' in node._reason, 5.0)
        n = len(peer.refs)
        spin_until(ex, lambda: len(peer.refs) > n + 5, 5.0)
        assert np.allclose(_pos(peer.refs[-1]), rig.fk(stopped), atol=1e-9)
        assert np.all(_vel(peer.refs[-1]) == 0.0)
        assert np.allclose(peer.cmds[-1].length, stopped, atol=1e-9)  # re-enabled drives do not jump
        # recovered: integrates again from where the platform is
        pub_status.publish(WinchStatus(enabled=True))
        spin_until(ex, lambda: _vel(peer.refs[-1])[1] > 0.05, 5.0)
        # silent driver (no joint states for winch_timeout_s): held again
        measured[0] = None
        spin_until(ex, lambda: 'stale' in node._reason, 5.0)
        spin_until(ex, lambda: np.all(_vel(peer.refs[-1]) == 0.0), 5.0)
    finally:
        ex.shutdown()
        peer.node.destroy_node()
        node.destroy_node()


def test_initial_position_overrides_the_measurement(ros_context):
    x0 = [0.02, 0.01, -0.95]
    node = AdmittanceNode(context=ros_context, parameter_overrides=[Parameter('initial_position', value=x0)])
    try:
        assert node.started and np.allclose(node.core.x, x0)
    finally:
        node.destroy_node()


def test_stale_force_holds_the_reference(system):
    node, peer, ex = system
    peer.force = np.array([0.3, 0.0, 0.0])
    spin_until(ex, lambda: peer.refs and _vel(peer.refs[-1])[0] > 0.05, 10.0)
    peer.force = None
    spin_until(ex, lambda: 'stale' in node._reason, 5.0)
    spin_until(ex, lambda: np.all(_vel(peer.refs[-1]) == 0.0), 5.0)
    x = _pos(peer.refs[-1])
    n = len(peer.refs)
    spin_until(ex, lambda: len(peer.refs) > n + 5, 5.0)
    assert np.array_equal(_pos(peer.refs[-1]), x)


def test_winches_off_freezes_lengths_and_reference(system):
    node, peer, ex = system
    peer.force = np.array([0.0, 0.3, 0.0])
    spin_until(ex, lambda: peer.cmds and len(peer.cmds) > 5, 10.0)
    assert node.set_parameters([Parameter('winches_enabled', value=False)])[0].successful
    spin_until(ex, lambda: 'winches off' in node._reason, 5.0)
    n = len(peer.cmds)
    spin_until(ex, lambda: len(peer.cmds) > n + 10, 5.0)
    lengths = [tuple(c.length) for c in peer.cmds[n + 1:]]
    assert len(set(lengths)) == 1  # frozen while the force keeps coming
    assert all(v == 0.0 for v in peer.cmds[-1].velocity)


def test_winches_off_publish_one_held_reference_per_force(system):
    """Held, the reference still answers each force (phase-locked to sam-wbc, as when integrating);
    the timer is only the watchdog for forces that stop."""
    node, peer, ex = system
    peer.force = np.array([0.0, 0.3, 0.0])
    spin_until(ex, lambda: len(peer.refs) > 5, 10.0)
    assert node.set_parameters([Parameter('winches_enabled', value=False)])[0].successful
    spin_until(ex, lambda: 'winches off' in node._reason, 5.0)
    n_refs, n_forces = len(peer.refs), peer.forces_sent
    spin_until(ex, lambda: peer.forces_sent > n_forces + 40, 10.0)
    spin_until(ex, lambda: len(peer.refs) - n_refs >= peer.forces_sent - n_forces - 2, 5.0)
    held, sent = len(peer.refs) - n_refs, peer.forces_sent - n_forces
    assert sent - 2 <= held <= sent + 2  # one per force (a few in flight), no timer-driven extras
    assert all(np.all(_vel(r) == 0.0) for r in peer.refs[n_refs + 2:])


def test_non_finite_force_is_rejected(system):
    node, peer, ex = system
    peer.force = np.array([np.nan, 0.0, 0.0])
    spin_until(ex, lambda: node._rejected >= 2, 5.0)
    spin_until(ex, lambda: len(peer.refs) > 5, 5.0)
    assert np.all(np.isfinite(_pos(peer.refs[-1])))


def _stamped_force(t_ns: int) -> WrenchStamped:
    m = WrenchStamped()
    m.header.frame_id = 'hook'
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(t_ns, 1_000_000_000)
    return m


def test_a_sender_faster_than_dt_is_reported_and_the_report_clears(system):
    """rate_hz 200: forces stamped every 1 ms (a sam-wbc at 1 kHz) are a mismatch; every 5 ms are not."""
    from sam_admittance.node import RATE_CHECK_EVERY, RATE_CHECK_SAMPLES

    node, _, _ = system
    t = 1_000_000_000
    for _ in range(RATE_CHECK_SAMPLES + RATE_CHECK_EVERY):
        t += 1_000_000
        node._on_force(_stamped_force(t))
    assert node._rate_mismatch.startswith('rate mismatch: forces every 1.00 ms')
    for _ in range(RATE_CHECK_SAMPLES + RATE_CHECK_EVERY):
        t += 5_000_000
        node._on_force(_stamped_force(t))
    assert node._rate_mismatch == ''


@pytest.mark.parametrize(('name', 'value', 'match'), [
    ('max_speed_mps', 0.0, 'max_speed_mps'),
    ('initial_position', [0.0, 0.0, -2.0], 'initial_position'),
    ('force_timeout_s', -1.0, 'force_timeout_s'),
    ('rate_hz', 0.5, 'rate_hz'),
])
def test_invalid_parameters_stop_the_node_naming_them(ros_context, name, value, match):
    with pytest.raises(AdmittanceConfigError, match=match):
        AdmittanceNode(context=ros_context, parameter_overrides=[Parameter(name, value=value)])


def test_namespace_remap(ros_context):
    node = AdmittanceNode(context=ros_context, cli_args=['--ros-args', '-r', '__ns:=/other'])
    try:
        assert node.pub_ref.topic_name == '/other/platform/reference'
        assert node.pub_cmd.topic_name == '/other/winch/command'
    finally:
        node.destroy_node()


@pytest.mark.system
def test_entry_point_exits_on_invalid_parameters(spawn):
    p = spawn(sys.executable, '-m', 'sam_admittance.node', '--ros-args', '-p', 'max_speed_mps:=-0.1',
              name='sam-admittance-bad-param')
    p.wait_for_output(r"ERROR: sam-admittance: parameter 'max_speed_mps' = -0.1 is invalid: "
                      r"expected a finite speed > 0", 30.0)
    p.proc.wait(timeout=10.0)
    assert p.proc.returncode == 1
