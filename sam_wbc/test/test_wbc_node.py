"""sam-wbc wiring with real rclpy on a private Context (in-process), and every bad input."""

from __future__ import annotations

import math
import sys

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped, WrenchStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sam_node.testing import spin_until
from sam_wbc.errors import WbcConfigError
from sam_wbc.target_ramp import RAMP_RISE_S
from sam_wbc.wbc_node import WbcNode
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger

from sam_description import load_config
from sam_msgs.msg import PlatformReference, WbcState

pytestmark = pytest.mark.ros
CFG = load_config()
NAMES = list(CFG.arm.joint_names)


class Peer:
    """The rest of the system: publishes joint states / reference / targets, records outputs."""

    def __init__(self, ctx, ns: str = '/sam') -> None:
        self.node = rclpy.create_node('peer', context=ctx)
        n = self.node
        self.js_pub = n.create_publisher(JointState, f'{ns}/arm/joint_states', 10)
        self.ref_pub = n.create_publisher(PlatformReference, f'{ns}/platform/reference', 10)
        self.target_pub = n.create_publisher(PoseStamped, f'{ns}/ee/target_pose', 10)
        self.efforts: list[JointState] = []
        self.forces: list[WrenchStamped] = []
        self.states: list[WbcState] = []
        self.descriptions: list[String] = []
        self.diagnostics: list[DiagnosticStatus] = []
        n.create_subscription(DiagnosticArray, '/diagnostics',
                              lambda m: self.diagnostics.extend(st for st in m.status if 'sam_wbc' in st.name), 10)
        n.create_subscription(JointState, f'{ns}/arm/effort_command', self.efforts.append, 10)
        n.create_subscription(WrenchStamped, f'{ns}/wbc/platform_force', self.forces.append, 10)
        n.create_subscription(WbcState, f'{ns}/wbc/state', self.states.append, 50)
        n.create_subscription(String, f'{ns}/wbc/robot_description', self.descriptions.append,
                              QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                         durability=DurabilityPolicy.TRANSIENT_LOCAL))
        self.hold = n.create_client(Trigger, f'{ns}/sam_wbc/hold')
        self.q = CFG.arm.home_position.copy()
        self.streaming = True
        self.bad_js: JointState | None = None
        n.create_timer(0.005, self._tick)

    def joint_state(self, q=None, dq=None, names=None) -> JointState:
        m = JointState()
        m.header.stamp = self.node.get_clock().now().to_msg()
        m.name = list(NAMES if names is None else names)
        m.position = [float(v) for v in (self.q if q is None else q)]
        m.velocity = [float(v) for v in (np.zeros(7) if dq is None else dq)]
        return m

    def _tick(self) -> None:
        if self.bad_js is not None:
            self.js_pub.publish(self.bad_js)
        elif self.streaming:
            self.js_pub.publish(self.joint_state())
        ref = PlatformReference()
        ref.header.stamp = self.node.get_clock().now().to_msg()  # a stamp on sam-wbc's clock (it checks it)
        ref.position.x, ref.position.y, ref.position.z = (float(v) for v in CFG.platform.nominal_position)
        self.ref_pub.publish(ref)

    def target(self, p, quat=(0.0, 0.0, 0.0, 1.0), frame='hook', stamp_ns: int = 0) -> None:
        m = PoseStamped()
        m.header.frame_id = frame
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
        m.pose.position.x, m.pose.position.y, m.pose.position.z = (float(v) for v in p)
        (m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z,
         m.pose.orientation.w) = (float(v) for v in quat)
        self.target_pub.publish(m)


@pytest.fixture
def system(ros_context, request):
    """sam-wbc and a peer in one executor: rclpy's Python one, or (``indirect`` param 'events') the
    C++ EventsExecutor the nodes spin in."""
    overrides = [Parameter('rate_hz', value=100.0), Parameter('state_decimation', value=1),
                 Parameter('joint_state_timeout_s', value=0.3), Parameter('log_throttle_s', value=0.05)]
    wbc = WbcNode(context=ros_context, parameter_overrides=overrides)
    peer = Peer(ros_context)
    if getattr(request, 'param', None) == 'events':
        from rclpy.experimental import EventsExecutor

        ex = EventsExecutor(context=ros_context)
    else:
        ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(wbc)
    ex.add_node(peer.node)
    try:
        yield wbc, peer, ex
    finally:
        ex.shutdown()
        peer.node.destroy_node()
        wbc.destroy_node()


def _tracking(peer: Peer) -> bool:
    return bool(peer.states) and not peer.states[-1].holding


def _position(pose) -> np.ndarray:
    return np.array([pose.position.x, pose.position.y, pose.position.z])


def _quat_of(pose) -> np.ndarray:
    o = pose.orientation
    return np.array([o.x, o.y, o.z, o.w])


def test_inputs_in_right_outputs_out(system):
    wbc, peer, ex = system
    spin_until(ex, lambda: len(peer.states) > 3 and peer.efforts and peer.forces and peer.descriptions, 10.0)
    # the peer's fixed-layout inputs take the fast path (sam_node.wire) after the first message
    assert wbc._js_in.layout is not None and wbc._ref_in.layout is not None
    cmd = peer.efforts[-1]
    assert list(cmd.name) == NAMES and len(cmd.effort) == 7 and all(math.isfinite(e) for e in cmd.effort)
    assert peer.forces[-1].header.frame_id == 'hook'
    assert '<robot' in peer.descriptions[-1].data and 'platform_x' in peer.descriptions[-1].data
    st = peer.states[-1]
    assert st.holding  # start-up: hold the current pose until a target arrives
    assert st.tasks_enabled == ['ee_pose', 'com', 'elbow_damping']
    assert st.compute_time > 0.0 and math.isfinite(st.sigma_min) and st.sigma_min > 0.0
    assert st.ee_pose.position.z < -1.0  # the EE hangs below the platform, in frame hook
    assert abs(st.platform_position.z - CFG.platform.nominal_position[2]) < 1e-9
    # the measured EE pose is published: a target 2 cm to the side of it is accepted and, once the
    # start's bounded-speed approach has reached it (0.4 s at 0.05 m/s), tracked
    p = np.array([st.ee_pose.position.x, st.ee_pose.position.y, st.ee_pose.position.z])
    target = p + [0.02, 0.0, 0.0]
    peer.target(target, _quat_of(st.ee_pose))
    spin_until(ex, lambda: _tracking(peer) and np.allclose(_position(peer.states[-1].ee_target), target), 60.0)
    st = peer.states[-1]
    assert np.allclose([st.ee_target.position.x, st.ee_target.position.y, st.ee_target.position.z], target)
    assert st.ee_error[0] == pytest.approx(-0.02, abs=1e-6)
    assert st.ee_force[0] > 0.0  # the spring pulls towards the target
    # the platform force is the task part only: far below the 400 N weight the cables carry
    f = peer.forces[-1].wrench.force
    assert abs(f.z) < 50.0


def test_hold_service_freezes_the_target_at_the_current_pose(system):
    _, peer, ex = system
    spin_until(ex, lambda: peer.states, 10.0)
    st = peer.states[-1]
    peer.target(np.array([st.ee_pose.position.x + 0.03, st.ee_pose.position.y, st.ee_pose.position.z]),
                _quat_of(st.ee_pose))
    spin_until(ex, lambda: _tracking(peer), 5.0)
    assert peer.hold.wait_for_service(timeout_sec=5.0)
    future = peer.hold.call_async(Trigger.Request())
    spin_until(ex, future.done, 5.0)
    assert future.result().success
    spin_until(ex, lambda: peer.states[-1].holding, 5.0)
    spin_until(ex, lambda: not peer.states[-1].holding or np.linalg.norm(peer.states[-1].ee_error) < 1e-9, 5.0)
    assert np.linalg.norm(peer.states[-1].ee_error[:3]) < 1e-9  # target = measured pose


@pytest.mark.parametrize('case', ['nan_position', 'inf_velocity', 'wrong_names', 'short_position', 'no_velocity'])
def test_bad_joint_states_are_rejected_and_the_last_good_one_is_held(system, case):
    wbc, peer, ex = system
    spin_until(ex, lambda: len(peer.efforts) > 2, 10.0)
    q_good = wbc._q.copy()
    bad = peer.joint_state()
    if case == 'nan_position':
        bad.position[2] = float('nan')
    elif case == 'inf_velocity':
        bad.velocity[0] = float('inf')
    elif case == 'wrong_names':
        bad.name[3] = 'elbow'
    elif case == 'short_position':
        bad.position = bad.position[:6]
    else:
        bad.velocity = []
    peer.bad_js = bad
    spin_until(ex, lambda: wbc._rejected.get('joint state', 0) >= 3, 5.0)
    n = len(peer.efforts)
    # commands keep coming (from the last good joint state) until that one goes stale
    spin_until(ex, lambda: len(peer.efforts) > n + 2, 5.0)
    assert np.array_equal(wbc._q, q_good)
    assert all(math.isfinite(e) for e in peer.efforts[-1].effort)


def test_joint_states_in_another_order_are_mapped_by_name(system):
    """A driver may list the joints in any order; each position goes to its joint, every time."""
    wbc, peer, ex = system
    spin_until(ex, lambda: len(peer.efforts) > 2, 10.0)
    q = np.asarray(peer.q, dtype=float) + 0.01 * np.arange(7)
    perm = [6, 0, 5, 1, 4, 2, 3]
    peer.bad_js = peer.joint_state(q=q[perm], dq=0.001 * np.arange(7)[perm], names=[NAMES[i] for i in perm])
    spin_until(ex, lambda: np.allclose(wbc._q, q), 5.0)
    assert np.allclose(wbc._dq, 0.001 * np.arange(7))
    peer.bad_js = None  # back to the configured order: the mapping follows
    spin_until(ex, lambda: np.allclose(wbc._q, peer.q), 5.0)
    assert not wbc._rejected.get('joint state', 0)


def test_stale_joint_states_give_a_gravity_compensation_hold(system):
    wbc, peer, ex = system
    spin_until(ex, lambda: len(peer.efforts) > 2, 10.0)
    peer.streaming = False
    spin_until(ex, lambda: 'stale' in wbc._reason, 5.0)
    n = len(peer.efforts)
    spin_until(ex, lambda: len(peer.efforts) > n + 1, 5.0)
    tau = np.array(peer.efforts[-1].effort)
    assert np.allclose(tau, wbc.controller.gravity_torque(peer.q), atol=1e-9)
    assert peer.forces[-1].wrench.force.x == 0.0 and peer.forces[-1].wrench.force.z == 0.0
    assert peer.states[-1].holding
    hold_state = peer.states[-1]
    assert abs(np.linalg.norm(_quat_of(hold_state.ee_pose)) - 1.0) < 1e-9  # a valid anchor pose
    assert hold_state.ee_pose.position.z < -1.0
    # recovery: joint states again -> control resumes, holding the pose where the arm is
    peer.streaming = True
    spin_until(ex, lambda: wbc._reason == '' and peer.states and peer.states[-1].sigma_min > 0.0, 5.0)
    assert peer.states[-1].holding


@pytest.mark.parametrize('case', ['outside_box', 'not_normalised', 'nan', 'wrong_frame'])
def test_bad_targets_are_rejected_and_the_current_target_kept(system, case):
    wbc, peer, ex = system
    spin_until(ex, lambda: peer.states and wbc._shoulder is not None, 10.0)
    before = wbc.controller.ee_task.target_position.copy()
    st = peer.states[-1]
    p = np.array([st.ee_pose.position.x, st.ee_pose.position.y, st.ee_pose.position.z])
    quat, frame = _quat_of(st.ee_pose), 'hook'
    if case == 'outside_box':
        p = np.array([0.0, 0.0, -3.0])
    elif case == 'not_normalised':
        quat = quat * 1.1
    elif case == 'nan':
        p = np.array([np.nan, 0.0, -1.5])
    else:
        frame = 'world'
    peer.target(p, quat, frame)
    spin_until(ex, lambda: wbc._rejected.get('target pose', 0) >= 1, 5.0)
    assert np.array_equal(wbc.controller.ee_task.target_position, before)
    assert peer.states[-1].holding


def test_target_beyond_reach_is_projected_onto_the_reach_sphere(system):
    wbc, peer, ex = system
    spin_until(ex, lambda: peer.states and wbc._shoulder is not None, 10.0)
    st = peer.states[-1]
    shoulder = wbc._shoulder.copy()
    direction = np.array([0.3, 0.9, -0.3]) / np.linalg.norm([0.3, 0.9, -0.3])
    p = shoulder + 1.1 * direction  # inside the box, 1.1 m from the shoulder: beyond the arm
    assert wbc.set_parameters([Parameter('target_ramp_speed_mps', value=1.0)])[0].successful  # a quick approach
    assert np.all(p > wbc.controller.config.ee_workspace_min) and np.all(p < wbc.controller.config.ee_workspace_max)
    peer.target(p, _quat_of(st.ee_pose))
    spin_until(ex, lambda: wbc._projected >= 1, 5.0)
    reach = wbc.controller.config.ee_max_reach
    # tracked once the start's bounded-speed approach has reached it
    spin_until(ex, lambda: np.allclose(wbc.controller.ee_task.target_position, shoulder + reach * direction,
                                       atol=1e-9), 60.0)
    assert wbc._rejected.get('target pose', 0) == 0
    spin_until(ex, lambda: not peer.states[-1].holding, 5.0)  # accepted: tracking


def test_waits_for_the_platform_reference_before_controlling(ros_context):
    wbc = WbcNode(context=ros_context, parameter_overrides=[Parameter('rate_hz', value=100.0)])
    peer = Peer(ros_context)
    peer.ref_pub = peer.node.create_publisher(PlatformReference, '/sam/unused', 10)  # no sam-admittance
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(wbc)
    ex.add_node(peer.node)
    try:
        spin_until(ex, lambda: len(peer.efforts) > 5, 10.0)
        assert 'waiting for platform/reference' in wbc._reason
        g = wbc.controller.gravity_torque(peer.q)
        assert np.allclose(peer.efforts[-1].effort, g)  # gravity compensation meanwhile
        assert wbc._steps == 0 and all(f.wrench.force.x == 0.0 for f in peer.forces)
    finally:
        ex.shutdown()
        peer.node.destroy_node()
        wbc.destroy_node()


def test_non_finite_platform_reference_is_rejected(system):
    wbc, peer, ex = system
    spin_until(ex, lambda: peer.states, 10.0)
    ref = PlatformReference()
    ref.position.x = float('nan')
    # the peer streams good references too (keep last 1 at the WBC): resend until one is taken
    spin_until(ex, lambda: peer.ref_pub.publish(ref) or wbc._rejected.get('platform reference', 0) >= 1, 5.0)
    assert np.all(np.isfinite(wbc._x_p))


def test_invalid_parameter_at_start_up_names_it_and_its_range(ros_context):
    with pytest.raises(WbcConfigError, match="'ee_stiffness'.*expected 6 finite numbers"):
        WbcNode(context=ros_context, parameter_overrides=[Parameter('ee_stiffness', value=[1.0, 2.0])])
    with pytest.raises(WbcConfigError, match="'com_damping'.*>= 0"):
        WbcNode(context=ros_context, parameter_overrides=[Parameter('com_damping', value=[-1.0, 0.0, 0.0])])
    for name, value, valid in (('target_ramp_speed_mps', 0.0, '0 < value <= 1 m/s'),
                               ('target_ramp_angular_speed_rps', -1.0, '0 < value <= 5 rad/s'),
                               ('reference_jump_tolerance_m', 1.0, '0..0.5 m'),
                               ('reference_stamp_tolerance_s', -1.0, '0..3600 s')):
        with pytest.raises(WbcConfigError, match=f"'{name}'.*{valid}"):
            WbcNode(context=ros_context, parameter_overrides=[Parameter(name, value=value)])


def test_invalid_parameter_set_at_run_time_is_refused(ros_context):
    node = WbcNode(context=ros_context, parameter_overrides=[Parameter('rate_hz', value=50.0)])
    try:
        res = node.set_parameters([Parameter('ee_max_reach', value=-1.0)])[0]
        assert not res.successful and 'ee_max_reach' in res.reason
        res = node.set_parameters([Parameter('com_stiffness', value=[10.0, 10.0, 10.0])])[0]
        assert res.successful
        assert np.allclose(node.controller.com_task.stiffness, 10.0)
        res = node.set_parameters([Parameter('com_task_enabled', value=False)])[0]
        assert res.successful and node.controller.tasks_enabled == ['ee_pose', 'elbow_damping']
    finally:
        node.destroy_node()


def test_namespace_remap_moves_every_relative_topic(ros_context):
    node = WbcNode(context=ros_context, cli_args=['--ros-args', '-r', '__ns:=/other'],
                   parameter_overrides=[Parameter('rate_hz', value=50.0)])
    try:
        assert node.get_namespace() == '/other'
        assert node.pub_effort.topic_name == '/other/arm/effort_command'
        assert node.pub_state.topic_name == '/other/wbc/state'
        assert node.pub_description.topic_name == '/other/wbc/robot_description'
    finally:
        node.destroy_node()


def test_joint_state_trigger_runs_one_step_per_message(ros_context):
    node = WbcNode(context=ros_context, parameter_overrides=[Parameter('trigger', value='joint_state')])
    peer = Peer(ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    ex.add_node(peer.node)
    try:
        spin_until(ex, lambda: node._steps >= 10, 10.0)
        assert abs(node._steps - len(peer.efforts)) <= 2
        # each command carries the stamp of the joint state it answers
        peer.streaming = False
        js = peer.joint_state()
        js.header.stamp.sec, js.header.stamp.nanosec = 1234, 5678
        peer.js_pub.publish(js)
        spin_until(ex, lambda: peer.efforts[-1].header.stamp.sec == 1234, 5.0)
        assert peer.efforts[-1].header.stamp.nanosec == 5678
    finally:
        ex.shutdown()
        peer.node.destroy_node()
        node.destroy_node()


@pytest.mark.system
def test_entry_point_exits_with_the_parameter_and_range_on_invalid_parameters(spawn):
    p = spawn(sys.executable, '-m', 'sam_wbc.wbc_node', '--ros-args', '-p', 'ee_max_reach:=-1.0',
              name='sam-wbc-bad-param')
    p.wait_for_output(r"ERROR: sam-wbc: parameter 'ee_max_reach' = -1.0 is invalid: expected a finite number > 0", 30.0)
    p.proc.wait(timeout=10.0)
    assert p.proc.returncode == 1


def test_diagnostics_report_health_sigma_min_and_stale_input(system):
    _wbc, peer, ex = system
    spin_until(ex, lambda: any(d.level == DiagnosticStatus.OK for d in peer.diagnostics), 10.0)
    ok = [d for d in peer.diagnostics if d.level == DiagnosticStatus.OK][-1]
    values = {kv.key: kv.value for kv in ok.values}
    assert math.isfinite(float(values['sigma_min'])) and float(values['sigma_min']) > 0.0
    assert values['tasks_enabled'] == 'ee_pose,com,elbow_damping'
    peer.streaming = False
    spin_until(ex, lambda: peer.diagnostics[-1].level == DiagnosticStatus.ERROR, 10.0)
    assert 'stale' in peer.diagnostics[-1].message


def test_a_stamped_target_stream_is_tracked_at_its_velocity_and_at_rest_once_it_stops(system):
    wbc, peer, ex = system
    spin_until(ex, lambda: peer.states and not math.isnan(peer.states[-1].ee_pose.position.x), 10.0)
    st = peer.states[-1]
    p0 = np.array([st.ee_pose.position.x, st.ee_pose.position.y, st.ee_pose.position.z])
    quat = _quat_of(st.ee_pose)
    v = np.array([0.0, 0.02, -0.01])  # a stream at 50 Hz, stamped with its sample times
    # stamped 2 s ahead: the stream is still "on" when the test looks, however slow the machine
    t0 = wbc.get_clock().now().nanoseconds + 2_000_000_000
    for k in range(10):  # one at a time: the subscription keeps the last one
        p = p0 + v * 0.02 * k
        peer.target(p, quat, stamp_ns=t0 + k * 20_000_000)
        spin_until(ex, lambda p=p: np.allclose(wbc.controller.ee_task.target_position, p, atol=1e-12), 5.0)
    assert wbc.controller.ee_target_moving
    assert np.allclose(wbc.controller.ee_target_velocity[:3], v, atol=1e-6)
    assert np.allclose(wbc.controller.ee_target_velocity[3:], 0.0, atol=1e-9)
    # no further pose: the stream has stopped and the target is at rest (2.5 periods after the last stamp)
    spin_until(ex, lambda: not wbc.controller.ee_target_moving, 10.0)
    # a jump of 10 cm in 20 ms is a new target, not a 5 m/s stream
    t1 = wbc.get_clock().now().nanoseconds
    peer.target(p0, quat, stamp_ns=t1)
    spin_until(ex, lambda: np.allclose(wbc.controller.ee_task.target_position, p0, atol=1e-12), 5.0)
    peer.target(p0 + [0.1, 0.0, 0.0], quat, stamp_ns=t1 + 20_000_000)
    spin_until(ex, lambda: wbc._target_velocity.jumps == 1, 5.0)
    assert not wbc.controller.ee_target_moving


def _reference(x, stamp=None) -> PlatformReference:
    ref = PlatformReference()
    if stamp is not None:
        ref.header.stamp = stamp
    ref.position.x, ref.position.y, ref.position.z = (float(v) for v in x)
    return ref


def _diag_value(peer: Peer, key: str) -> str | None:
    for st in reversed(peer.diagnostics):
        for kv in st.values:
            if kv.key == key:
                return kv.value
    return None


NOMINAL = np.array(CFG.platform.nominal_position, dtype=float)


@pytest.mark.parametrize('case, reason', [
    ('five', 'workspace'),  # the fault campaign's [5, 5, 5] and all zeros
    ('zeros', 'workspace'),
    ('jump', 'jump'),  # in the box and the cable range, 46 mm from the last good one
    ('fast', 'speed'),
    ('unstamped', 'stamp'),
])
@pytest.mark.parametrize('system', ['python', 'events'], indirect=True)
def test_an_implausible_platform_reference_is_rejected_counted_and_the_last_good_held(system, case, reason):
    wbc, peer, ex = system
    spin_until(ex, lambda: peer.states and np.array_equal(wbc._x_p, NOMINAL), 10.0)
    now = peer.node.get_clock().now().to_msg()
    if case == 'five':
        bad = _reference([5.0, 5.0, 5.0], now)
    elif case == 'zeros':
        bad = PlatformReference()  # every field zero, the stamp too
    elif case == 'jump':
        bad = _reference(NOMINAL + [0.0, 0.046, 0.0], now)
    elif case == 'fast':
        bad = _reference(NOMINAL, now)
        bad.velocity.x = 1.0
    else:
        bad = _reference(NOMINAL)
    key = f'platform reference ({reason})'
    positions = []

    def sent() -> bool:
        peer.ref_pub.publish(bad)  # between the peer's good ones (keep last 1): resend until one is taken
        positions.append(wbc._x_p.copy())
        return wbc._rejected.get(key, 0) >= 3

    spin_until(ex, sent, 10.0)
    assert all(np.array_equal(x, NOMINAL) for x in positions)  # the last good one held throughout
    assert sum(n for k, n in wbc._rejected.items() if k.startswith('platform reference')) == wbc._rejected[key]
    spin_until(ex, lambda: int(_diag_value(peer, f'rejected {key}') or 0) >= 3, 5.0)
    assert all(np.isfinite(peer.efforts[-1].effort))


@pytest.mark.parametrize('system', ['python', 'events'], indirect=True)
def test_a_second_writer_on_platform_reference_is_a_conflict_and_the_node_holds(system):
    wbc, peer, ex = system
    spin_until(ex, lambda: peer.states and np.array_equal(wbc._x_p, NOMINAL), 10.0)
    intruder = rclpy.create_node('intruder', context=peer.node.context)
    pub = intruder.create_publisher(PlatformReference, '/sam/platform/reference', 10)
    ex.add_node(intruder)
    k, running = [0], [True]
    try:
        def send() -> None:  # plausible values, a millimetre off: only the writer check can tell
            if not running[0]:
                return  # (the EventsExecutor may still run a removed node's timer)
            k[0] += 1
            pub.publish(_reference(NOMINAL + [0.001 * (k[0] % 2), 0.0, 0.0], intruder.get_clock().now().to_msg()))

        intruder.create_timer(0.005, send)
        spin_until(ex, lambda: wbc._ref_writer.in_conflict, 10.0)
        held = wbc._x_p.copy()
        refused = wbc._ref_writer.refused
        spin_until(ex, lambda: wbc._ref_writer.refused >= refused + 40, 10.0)
        assert np.array_equal(wbc._x_p, held)  # nothing applied while two writers send
        assert wbc._ref_writer.in_conflict
        spin_until(ex, lambda: peer.diagnostics and peer.diagnostics[-1].level == DiagnosticStatus.ERROR
                   and 'two writers' in peer.diagnostics[-1].message, 5.0)
        assert '(2 publishers in the graph)' in peer.diagnostics[-1].message
        assert _diag_value(peer, 'platform/reference writer conflict') == 'true'
    finally:
        running[0] = False
        ex.remove_node(intruder)
        intruder.destroy_node()
    # one writer alone for the window: its references are applied again
    spin_until(ex, lambda: not wbc._ref_writer.in_conflict and np.array_equal(wbc._x_p, NOMINAL), 10.0)


def test_a_far_first_target_is_approached_at_the_ramp_speed(system):
    """The restart case: the first target (a running trajectory's) 46 mm from the measured EE."""
    wbc, peer, ex = system
    speed = wbc.get_parameter('target_ramp_speed_mps').value
    spin_until(ex, lambda: peer.states and peer.states[-1].holding, 10.0)
    st = peer.states[-1]
    start = _position(st.ee_pose)
    target = start + [0.0, 0.046, 0.0]
    peer.target(target, _quat_of(st.ee_pose))
    n0 = len(peer.states)
    spin_until(ex, lambda: np.allclose(_position(peer.states[-1].ee_target), target, atol=1e-12), 60.0)
    tracked = [_position(s.ee_target) for s in peer.states[n0:]]
    period = 1.0 / wbc.get_parameter('rate_hz').value
    steps = np.linalg.norm(np.diff(tracked, axis=0), axis=1)
    assert steps.max() <= speed * period + 1e-12  # no step: at most the ramp's speed per step
    moving = int(np.count_nonzero(steps > 0.0)) * period  # [s] (the speed rises and falls in RAMP_RISE_S)
    assert 0.046 / speed <= moving <= 0.046 / speed + 2.0 * RAMP_RISE_S
    assert wbc._ramp.engaged and wbc._ramp.ramps == 1
    # engaged: a later target is tracked directly
    peer.target(target + [0.005, 0.0, 0.0], _quat_of(st.ee_pose))
    spin_until(ex, lambda: np.allclose(wbc.controller.ee_task.target_position, target + [0.005, 0.0, 0.0]), 5.0)
    # after a hold, the next far target is approached again
    future = peer.hold.call_async(Trigger.Request())
    spin_until(ex, future.done, 5.0)
    spin_until(ex, lambda: peer.states[-1].holding, 5.0)
    peer.target(target + [0.05, 0.0, 0.0], _quat_of(st.ee_pose))
    spin_until(ex, lambda: wbc._ramp.ramps == 2, 5.0)


def test_the_reference_age_is_measured_on_the_node_clock_with_simulator_stamps(ros_context):
    """The wall-clock graph with the simulator: states (so forces and references) carry simulation
    time, the node's clock is the wall clock; the age is the round trip, not wall minus sim time."""
    wbc = WbcNode(context=ros_context, parameter_overrides=[Parameter('rate_hz', value=100.0),
                                                            Parameter('trigger', value='joint_state')])
    peer = rclpy.create_node('sim_and_admittance', context=ros_context)
    js_pub = peer.create_publisher(JointState, '/sam/arm/joint_states', 10)
    ref_pub = peer.create_publisher(PlatformReference, '/sam/platform/reference', 10)
    tick = [0]

    def on_force(f: WrenchStamped) -> None:  # the admittance answers each force, with its stamp
        ref_pub.publish(_reference(NOMINAL, f.header.stamp))

    def step() -> None:
        tick[0] += 1
        js = JointState(name=NAMES, position=[float(v) for v in CFG.arm.home_position], velocity=[0.0] * 7)
        js.header.stamp.sec, js.header.stamp.nanosec = divmod(tick[0] * 10_000_000, 1_000_000_000)  # sim time
        js_pub.publish(js)
        if tick[0] == 1:
            ref_pub.publish(_reference(NOMINAL, js.header.stamp))

    peer.create_subscription(WrenchStamped, '/sam/wbc/platform_force', on_force, 10)
    peer.create_timer(0.01, step)
    ex = SingleThreadedExecutor(context=ros_context)
    for n in (wbc, peer):
        ex.add_node(n)
    try:
        spin_until(ex, lambda: wbc._steps > 20 and wbc._ref_age, 20.0)
        ages = list(wbc._ref_age)
        assert not wbc._rejected, wbc._rejected  # sim-time stamps are on the joint states' clock
        assert 0.0 <= max(ages) < 1.0, ages  # [s]: a round trip, not 1.8e9 s
    finally:
        ex.shutdown()
        peer.destroy_node()
        wbc.destroy_node()
