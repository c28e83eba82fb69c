"""sam-sim node wiring with real rclpy: topics, commands, hold, bad input, lockstep determinism, rate."""

from __future__ import annotations

import math
import re
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sam_node.testing import spin_until, venv_bin
from sensor_msgs.msg import Imu, JointState

from sam_description import load_config
from sam_msgs.msg import SimGroundTruth

pytestmark = pytest.mark.ros
CFG = load_config()
NAMES = list(CFG.arm.joint_names)


def _sim(ctx, **params) -> object:
    from sam_sim.node import SimNode

    overrides = [Parameter(k, value=v) for k, v in {'winches': 'frozen', **params}.items()]
    return SimNode(context=ctx, parameter_overrides=overrides)


class Probe:
    """A test node recording the simulator's outputs and sending effort commands."""

    def __init__(self, ctx, ns: str = '/sam') -> None:
        self.node = rclpy.create_node('probe', context=ctx, namespace=ns)
        self.joints: list[JointState] = []
        self.imu: list[Imu] = []
        self.gt: list[SimGroundTruth] = []
        self.clock: list[Clock] = []
        n = self.node
        n.create_subscription(JointState, 'arm/joint_states', self.joints.append, 100)
        n.create_subscription(Imu, 'platform/imu', self.imu.append,
                              QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT))
        n.create_subscription(SimGroundTruth, 'sim/ground_truth', self.gt.append, 100)
        n.create_subscription(Clock, '/clock', self.clock.append, 100)
        self.pub = n.create_publisher(JointState, 'arm/effort_command', 10)

    def send(self, effort, names=NAMES, stamp=None) -> None:
        msg = JointState(name=list(names), effort=[float(e) for e in effort])
        if stamp is not None:
            msg.header.stamp = stamp
        self.pub.publish(msg)


def test_node_publishes_every_topic_and_applies_commands(ros_context) -> None:
    # command timeout 0.5 s: the rejections below must be handled before the last good command
    # goes stale (with the 0.05 s default a slow machine can hold first: not what is tested)
    sim = _sim(ros_context, ground_truth_rate_hz=100.0, imu_rate_hz=200.0, command_timeout_s=0.5)
    probe = Probe(ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(sim)
    ex.add_node(probe.node)
    try:
        sim.start()
        spin_until(ex, lambda: len(probe.gt) >= 5 and len(probe.imu) >= 5 and len(probe.joints) >= 50, 20.0,
                   message='simulator outputs')
        js = probe.joints[-1]
        assert list(js.name) == NAMES and len(js.position) == 7 and len(js.velocity) == 7 and len(js.effort) == 7
        assert np.allclose(js.position, CFG.arm.home_position, atol=0.01)  # held at the start pose
        gt = probe.gt[-1]
        assert gt.header.frame_id == 'world'
        assert np.allclose(gt.cable_lengths, sim.sim.physics.cable_lengths)
        assert gt.platform_pose.position.z < gt.hook_position.z < 0.0
        assert gt.energy != 0.0 and gt.platform_tilt >= 0.0
        q = probe.imu[-1].orientation
        assert abs(np.linalg.norm([q.x, q.y, q.z, q.w]) - 1.0) < 1e-9
        assert probe.clock[-1].clock.sec * 1e9 + probe.clock[-1].clock.nanosec > 0
        assert sim.sim.holding  # no command yet -> the LWR hold

        # a command (names in another order) is applied: the applied efforts follow it
        tau = sim.sim.physics.gravity_torque() + np.array([5.0, 0, 0, 0, 0, 0, 0])
        order = list(reversed(range(7)))

        def commanded() -> bool:
            probe.send(tau[order], names=[NAMES[i] for i in order])
            return not sim.sim.holding and np.allclose(probe.joints[-1].effort, tau, atol=1e-9)
        spin_until(ex, commanded, 10.0, message='command applied')

        # bad input: NaN, wrong names, wrong length -> rejected, last good one held, node alive
        rejected = sim.sim.commands_rejected
        probe.send([np.nan] * 7)
        probe.send([0.0] * 7, names=NAMES[:6] + ['elbow'])
        probe.send([0.0] * 5, names=NAMES[:5])
        spin_until(ex, lambda: sim.sim.commands_rejected >= rejected + 3, 5.0, message='rejections')
        assert np.allclose(probe.joints[-1].effort, tau)

        # stale command -> hold with gravity compensation again
        spin_until(ex, lambda: sim.sim.holding, 5.0, message='hold after the command timeout')
        assert sim.sim.hold_events >= 1
        assert sim.finished.is_set() is False
    finally:
        sim.destroy_node()
        probe.node.destroy_node()


def test_invalid_parameter_stops_the_node_naming_it(ros_context) -> None:
    from sam_sim.errors import SimConfigError

    for name, value in (('rate_hz', 5.0), ('mode', 'fast'), ('initial_arm_position', [0.0] * 6),
                        ('can_interface', 'usb'), ('hook_damping', -1.0), ('initial_cable_lengths', [0.1, 0.2, 0.3])):
        with pytest.raises(SimConfigError, match=name):
            _sim(ros_context, **{name: value})


def test_runtime_damping_change_is_validated(ros_context) -> None:
    sim = _sim(ros_context)
    try:
        assert not sim.set_parameters([Parameter('hook_damping', value=-3.0)])[0].successful
        assert sim.set_parameters([Parameter('hook_damping', value=0.0)])[0].successful
        assert sim.sim.physics._damping[2] == 0.0
        assert not sim.set_parameters([Parameter('rate_hz', value=500.0)])[0].successful  # read-only
    finally:
        sim.destroy_node()


def _lockstep_run(ctx, gain: float, duration: float = 0.3) -> tuple[str, int]:
    """Run lockstep with a deterministic PD controller answering each state; return the digest."""
    sim = _sim(ctx, mode='lockstep', duration_s=duration, lockstep_timeout_s=2.0,
               initial_pendulum=[0.02, -0.01, 0.05, 0.03], crane_damping=0.0, hook_damping=0.0)
    ctrl = rclpy.create_node('pd', context=ctx, namespace='/sam')
    pub = ctrl.create_publisher(JointState, 'arm/effort_command', 10)
    q0 = np.array(CFG.arm.home_position)

    def on_state(js: JointState) -> None:
        q, v = np.array(js.position), np.array(js.velocity)
        tau = gain * (q0 - q) - 5.0 * v
        pub.publish(JointState(header=js.header, name=NAMES, effort=tau.tolist()))

    ctrl.create_subscription(JointState, 'arm/joint_states', on_state, 10)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(sim)
    ex.add_node(ctrl)
    try:
        sim.start()
        spin_until(ex, sim.finished.is_set, 60.0, message='lockstep run to finish')
        assert sim.sim.physics.steps == round(duration / sim.sim.physics.dt)
        return sim.state_digest(), sim.lockstep_timeouts
    finally:
        sim.destroy_node()
        ctrl.destroy_node()


def test_lockstep_runs_are_bit_identical(ros_context) -> None:
    d1, to1 = _lockstep_run(ros_context, 300.0)
    d2, to2 = _lockstep_run(ros_context, 300.0)
    d3, _ = _lockstep_run(ros_context, 250.0)
    assert to1 == to2 == 0
    assert d1 == d2
    assert d3 != d1  # the digest does see the controller


def test_lockstep_start_paused_waits_at_t0_for_its_start_service(ros_context) -> None:
    """With start_paused the controller alone does not start the run: ~/start does, once."""
    from std_srvs.srv import Trigger

    sim = _sim(ros_context, mode='lockstep', duration_s=0.1, lockstep_timeout_s=2.0, start_paused=True)
    ctrl = rclpy.create_node('pd', context=ros_context, namespace='/sam')
    pub = ctrl.create_publisher(JointState, 'arm/effort_command', 10)
    ctrl.create_subscription(JointState, 'arm/joint_states',
                             lambda js: pub.publish(JointState(header=js.header, name=NAMES, effort=[0.0] * 7)), 10)
    client = ctrl.create_client(Trigger, '/sam/sam_sim/start')
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(sim)
    ex.add_node(ctrl)
    try:
        sim.start()
        spin_until(ex, lambda: '~/start' in sim.waiting_for, 10.0, message='the pause named in waiting_for')
        assert 'a controller' not in sim.waiting_for  # the controller is there: only the call is missing
        assert sim.sim.physics.steps == 0
        fut = client.call_async(Trigger.Request())
        spin_until(ex, fut.done, 10.0, message='the ~/start answer')
        assert fut.result().success
        spin_until(ex, sim.finished.is_set, 60.0, message='the run after ~/start')
        assert sim.sim.physics.steps == round(0.1 / sim.sim.physics.dt)
        fut = client.call_async(Trigger.Request())  # a second call: harmless
        spin_until(ex, fut.done, 10.0, message='the second ~/start answer')
        assert fut.result().success and 'already' in fut.result().message
    finally:
        sim.destroy_node()
        ctrl.destroy_node()


def _entry(name: str, package: str = 'sam_sim') -> str:
    """The console script: the venv's bin/, or lib/<pkg>/ where setup.cfg's script_dir puts it."""
    exe = venv_bin(name)
    if exe.exists():
        return str(exe)
    alt = Path(exe).parent.parent / 'lib' / package / name
    return str(alt)


@pytest.mark.system
def test_real_time_mode_keeps_its_rate(spawn, ros_context) -> None:
    """Sim time tracks wall time at 1 kHz; late steps (scheduling on a shared machine) are reported.

    Up to three attempts: the machine is shared with other test runs, and a process starved of
    CPU for half a second cannot keep any rate; one clean attempt shows the node does.
    """
    attempts = []
    for k in range(3):
        proc = spawn(_entry('sam-sim'), '--ros-args', '-p', 'winches:=frozen', '-p', 'duration_s:=3.0',
                     name=f'sam-sim-rt-{k}')
        m = proc.wait_for_output(r'sam-sim finished: t=([\d.]+) s steps=(\d+) wall=([\d.]+) s rtf=([\d.]+) '
                                 r'overruns=(\d+) max_lateness_ms=([\d.]+) reanchors=(\d+)', 60.0)
        t, steps, wall, rtf = float(m[1]), int(m[2]), float(m[3]), float(m[4])
        overruns, max_late_ms, reanchors = int(m[5]), float(m[6]), int(m[7])
        assert steps == 3000 and t == pytest.approx(3.0)  # fixed step, whatever the load
        if overruns:
            assert 'real-time overrun' in proc.output()  # reported, not hidden
        attempts.append(m[0])
        if abs(wall - 3.0) < 0.03 and 0.99 < rtf < 1.01 and reanchors == 0 and max_late_ms < 100.0:
            return
    pytest.fail('real time not kept in 3 attempts:\n' + '\n'.join(attempts))


@pytest.mark.system
def test_entry_point_rejects_invalid_parameter(spawn) -> None:
    proc = spawn(_entry('sam-sim'), '--ros-args', '-p', 'rate_hz:=5.0', name='sam-sim-bad')
    proc.wait_for_output(r"ERROR: sam-sim: parameter 'rate_hz' = 5\.0 is invalid: expected a rate in \[100, 10000\]",
                         30.0)
    deadline = time.monotonic() + 10
    while proc.alive() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert proc.proc.returncode == 1
    assert re.search('rate_hz', proc.output())


def test_ideal_winches_follow_winch_commands_without_can(ros_context) -> None:
    from sam_msgs.msg import WinchCommand

    sim = _sim(ros_context, winches='ideal')
    probe = Probe(ros_context)
    pub = probe.node.create_publisher(WinchCommand, 'winch/command', 10)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(sim)
    ex.add_node(probe.node)
    try:
        sim.start()
        spin_until(ex, lambda: probe.gt, 20.0, message='ground truth')
        target = np.array(probe.gt[-1].cable_lengths) + np.array([0.01, -0.01, 0.0])

        def reached() -> bool:
            pub.publish(WinchCommand(length=target.tolist()))
            return np.abs(np.array(probe.gt[-1].cable_lengths) - target).max() < 1e-6
        spin_until(ex, reached, 20.0, message='lengths at the command')
        n = len(probe.gt)
        pub.publish(WinchCommand(length=[np.nan, 0.8, 0.8]))  # rejected, the last good one holds
        spin_until(ex, lambda: len(probe.gt) > n + 20, 5.0, message='more ground truth')
        assert np.abs(np.array(probe.gt[-1].cable_lengths) - target).max() < 1e-6
    finally:
        sim.destroy_node()
        probe.node.destroy_node()


def test_disturbance_parameters_push_the_ee_and_add_the_payload(ros_context) -> None:
    sim = _sim(ros_context, ee_wrench=[0.0, 30.0, 0.0, 0.0, 0.0, 0.0], ee_wrench_start_s=0.1,
               ee_wrench_duration_s=5.0, payload_mass=1.5, payload_time_s=0.2, crane_damping=200.0)
    probe = Probe(ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(sim)
    ex.add_node(probe.node)
    try:
        m0 = sim.sim.physics.suspended_mass()
        sim.start()
        spin_until(ex, lambda: probe.gt, 20.0, message='ground truth')
        y0 = probe.gt[0].ee_pose.position.y
        spin_until(ex, lambda: probe.gt[-1].header.stamp.sec >= 1, 30.0, message='1 s of sim time')
        assert sim.sim.physics.suspended_mass() == pytest.approx(m0 + 1.5)
        assert probe.gt[-1].ee_pose.position.y > y0 + 0.005  # pushed towards +y
    finally:
        sim.destroy_node()
        probe.node.destroy_node()


def test_namespace_remaps_every_relative_topic(ros_context) -> None:
    from sam_sim.node import SimNode

    sim = SimNode(context=ros_context, cli_args=['--ros-args', '-r', '__ns:=/robot2', '-p', 'winches:=frozen'])
    try:
        topics = {sim.pub_joints.topic_name, sim.pub_imu.topic_name, sim.pub_gt.topic_name, sim.pub_clock.topic_name}
        assert topics == {'/robot2/arm/joint_states', '/robot2/platform/imu', '/robot2/sim/ground_truth', '/clock'}
    finally:
        sim.destroy_node()


def test_stamps_are_exact_sim_time() -> None:
    from sam_sim.node import _stamp

    assert (_stamp(1_000_000_000).sec, _stamp(1_000_000_000).nanosec) == (1, 0)
    assert (_stamp(2_999_999_999).sec, _stamp(2_999_999_999).nanosec) == (2, 999_999_999)
    t = _stamp(1000 * 1_000_000)  # step 1000 at 1 kHz
    assert (t.sec, t.nanosec) == (1, 0)


def test_help_text_lists_every_parameter_and_topic(ros_context) -> None:
    """``sam-sim --help`` prints the module docstring: it must name every declared parameter."""
    import sam_sim.node as mod

    sim = _sim(ros_context)
    try:
        names = [n for n in sim._parameters if n not in ('use_sim_time', 'start_type_description_service')]  # rclpy's own
        assert len(names) > 20
        missing = [n for n in names if n not in mod.__doc__]
        assert not missing, f'parameters missing from the help text: {missing}'
        for topic in ('arm/joint_states', 'platform/imu', 'sim/ground_truth', '/clock', '/diagnostics',
                      'arm/effort_command', 'winch/command'):
            assert topic in mod.__doc__
    finally:
        sim.destroy_node()


@pytest.mark.parametrize(('rate_hz', 'stream_hz'), [(500.0, 200.0), (500.0, 100.0), (1000.0, 300.0), (500.0, 500.0),
                                                    (1000.0, 7.0)])
def test_decimated_streams_keep_their_rate_exactly(rate_hz, stream_hz) -> None:
    """imu_rate_hz / ground_truth_rate_hz that do not divide rate_hz: the average is still the rate set
    (500 / 200: every 2nd or 3rd step, not the nearest divisor's 250 Hz), the spacing never more than
    one step off the ideal one."""
    from sam_sim.node import _ratio, _ticks

    ratio = _ratio(stream_hz, rate_hz)
    due = [k for k in range(int(10 * rate_hz)) if _ticks(k, ratio)]
    assert len(due) == round(10 * stream_hz)
    gaps = np.diff(due)
    ideal = rate_hz / stream_hz
    assert gaps.min() >= math.floor(ideal) and gaps.max() <= math.ceil(ideal)


def test_missed_cycles_and_command_intervals_are_counted_as_the_arm_sees_them(ros_context) -> None:
    """A controller answering every joint state: commands arrive about once per step and few steps
    miss one; when it stops answering, every step counts as missed."""
    sim = _sim(ros_context, rate_hz=250.0, command_timeout_s=0.5)
    node = rclpy.create_node('answering_controller', context=ros_context, namespace='/sam')
    pub = node.create_publisher(JointState, 'arm/effort_command', 10)
    tau = sim.sim.physics.gravity_torque().tolist()
    answering = [True]

    def answer(js: JointState) -> None:
        if answering[0]:
            pub.publish(JointState(header=js.header, name=NAMES, effort=tau))
    node.create_subscription(JointState, 'arm/joint_states', answer, 10)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(sim)
    ex.add_node(node)
    try:
        sim.start()
        spin_until(ex, lambda: sim.command_steps >= 250, 30.0, message='a second of answered steps')
        values = {kv.key: float(kv.value) for kv in sim.command_intervals.values()}
        assert values['command_intervals'] >= 200
        assert 2.0 < values['command_interval_ms_p50'] < 8.0  # 4 ms steps
        assert values['command_interval_ms_max'] >= values['command_interval_ms_p99'] >= values['command_interval_ms_p50']
        assert sim.commands_missed < sim.command_steps
        answering[0] = False
        steps, missed = sim.command_steps, sim.commands_missed
        spin_until(ex, lambda: sim.command_steps >= steps + 50, 30.0, message='50 unanswered steps')
        assert sim.commands_missed - missed >= sim.command_steps - steps - 2  # one or two in flight
    finally:
        sim.stop()
        ex.shutdown()
        node.destroy_node()
        sim.destroy_node()


def test_the_emulated_drives_bus_losses_are_on_diagnostics(ros_context) -> None:
    """On udp_multicast the frames the drives' bus lost in the host's receive buffer are counted
    on /diagnostics (sam_node.can_bus.bus_counters): none on an idle bus."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(('127.0.0.1', 0))
        port = s.getsockname()[1]
    sim = _sim(ros_context, winches='epos4', can_interface='udp_multicast', can_channel=f'239.74.163.2:{port}')
    try:
        values = {kv.key: kv.value for kv in sim._diagnostics.status().values}
        assert values['can_bus'] == 'ok'
        assert values['can_receive_drops'] == '0' and values['can_foreign_datagrams'] == '0', values
    finally:
        sim.destroy_node()
