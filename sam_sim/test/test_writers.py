"""One writer per control topic of sam-sim: a second publisher on ``arm/effort_command`` is refused
(the arm holds, ground truth bounded), reported on /diagnostics, and ends; in lockstep the step
waits for an accepted command; a restarted controller is accepted."""

from __future__ import annotations

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from sam_node.testing import spin_until
from sensor_msgs.msg import JointState

from sam_description import load_config

pytestmark = pytest.mark.ros
CFG = load_config()
NAMES = list(CFG.arm.joint_names)


def _sim(ctx, **params):
    from sam_sim.node import SimNode

    overrides = [Parameter(k, value=v) for k, v in {'winches': 'frozen', **params}.items()]
    return SimNode(context=ctx, parameter_overrides=overrides)


def test_a_second_writer_is_refused_and_the_arm_holds(ros_context) -> None:
    """The campaign's case: a controller at 250 Hz, then a second node sending zero efforts at
    10 Hz. Accepted, the zeros would drop the arm between the controller's commands; refused,
    the arm holds on the hold law. From the moment the conflict holds the arm, over the next
    200 refused commands (about 1 s): every joint within 1.5 deg, the EE within 10 mm (measured
    0.2-0.5 deg, 1.3-3.5 mm: the hold law stops what speed the one accepted zero command gave;
    with the check off 14-73 deg, 72-290 mm in 1.5 s)."""
    sim = _sim(ros_context, rate_hz=500.0, command_timeout_s=0.05)
    ph = sim.sim.physics
    ctrl = rclpy.create_node('controller', context=ros_context, namespace='/sam')
    intruder = rclpy.create_node('intruder', context=ros_context, namespace='/sam')
    probe = rclpy.create_node('diag_probe', context=ros_context)
    diags: list[DiagnosticStatus] = []
    probe.create_subscription(DiagnosticArray, '/diagnostics',
                              lambda m: diags.extend(s for s in m.status if s.name == 'sam_sim'), 10)
    pub = ctrl.create_publisher(JointState, 'arm/effort_command', 10)
    bad = intruder.create_publisher(JointState, 'arm/effort_command', 10)

    def control() -> None:  # gravity compensation of the current pose: no feedback, stable however late
        with sim._lock:  # the physics thread steps under it (the model's data is shared)
            tau = ph.gravity_torque().tolist()
        pub.publish(JointState(name=NAMES, effort=tau))

    def pose() -> tuple[np.ndarray, np.ndarray]:
        with sim._lock:
            return ph.q_arm.copy(), ph.ground_truth().ee_position.copy()

    ctrl.create_timer(0.004, control)
    ex = SingleThreadedExecutor(context=ros_context)
    for n in (sim, ctrl, intruder, probe):
        ex.add_node(n)
    try:
        sim.start()
        spin_until(ex, lambda: sim._cmd_seq > 100 and not sim.sim.holding, 20.0, message='the controller alone')
        assert not sim.effort_writer.in_conflict
        timer = intruder.create_timer(0.1, lambda: bad.publish(JointState(name=NAMES, effort=[0.0] * 7)))
        spin_until(ex, lambda: sim.effort_writer.in_conflict and sim.sim.holding, 10.0, message='conflict and hold')
        q0, ee0 = pose()
        worst = {'q': 0.0, 'ee': 0.0}

        def track() -> None:
            q, ee = pose()
            worst['q'] = max(worst['q'], float(np.abs(q - q0).max()))
            worst['ee'] = max(worst['ee'], float(np.linalg.norm(ee - ee0)))

        ctrl.create_timer(0.01, track)
        spin_until(ex, lambda: any(d.level == DiagnosticStatus.ERROR and 'two writers' in d.message for d in diags),
                   10.0, message='the conflict on /diagnostics')
        err = next(d for d in diags if d.level == DiagnosticStatus.ERROR)
        topic = '/sam/arm/effort_command'
        assert f'{topic}: two writers are sending (2 publishers in the graph)' in err.message
        values = {kv.key: kv.value for kv in err.values}
        assert values[f'{topic} writer conflict'] == 'true' and int(values[f'{topic} refused (conflict)']) > 0
        refused = sim.effort_writer.writer.refused
        spin_until(ex, lambda: sim.effort_writer.writer.refused > refused + 200, 30.0, message='200 refusals')
        assert sim.sim.holding and sim.effort_writer.in_conflict
        track()
        assert worst['q'] < np.radians(1.5), f'a joint moved {np.degrees(worst["q"]):.3f} deg'
        assert worst['ee'] < 10e-3, f'the EE moved {1e3 * worst["ee"]:.2f} mm'

        # the intruder stops: one writer alone for the window ends the conflict, its commands apply
        intruder.destroy_timer(timer)
        spin_until(ex, lambda: not sim.effort_writer.in_conflict and not sim.sim.holding, 10.0,
                   message='the conflict ends')
        assert sim.effort_writer.writer.conflicts >= 1
    finally:
        sim.destroy_node()
        for n in (ctrl, intruder, probe):
            n.destroy_node()


def test_a_restarted_controller_is_accepted(ros_context) -> None:
    """A new writer that replaces the old one (a controller restarted after a crash) is no conflict."""
    sim = _sim(ros_context, rate_hz=500.0, command_timeout_s=0.5)
    ph = sim.sim.physics
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(sim)
    try:
        sim.start()
        for k in range(2):
            ctrl = rclpy.create_node(f'controller_{k}', context=ros_context, namespace='/sam')
            pub = ctrl.create_publisher(JointState, 'arm/effort_command', 10)
            ex.add_node(ctrl)
            n0 = sim._cmd_seq

            def sent(pub=pub, n0=n0) -> bool:
                with sim._lock:
                    tau = ph.gravity_torque().tolist()
                pub.publish(JointState(name=NAMES, effort=tau))
                return sim._cmd_seq > n0 + 20

            spin_until(ex, sent, 10.0, message=f'controller {k} applied')
            ex.remove_node(ctrl)
            ctrl.destroy_node()
        w = sim.effort_writer.writer
        assert w.writers_seen == 2 and w.conflicts == 0 and w.refused == 0
    finally:
        sim.destroy_node()


def test_lockstep_stops_the_run_on_a_conflict_naming_it(ros_context) -> None:
    """Lockstep: two controllers make a run irreproducible; the run stops at once with an error
    naming the conflict (a run without one is bit-identical: test_node)."""
    sim = _sim(ros_context, mode='lockstep', lockstep_timeout_s=10.0, duration_s=30.0)
    ctrl = rclpy.create_node('pd', context=ros_context, namespace='/sam')
    intruder = rclpy.create_node('intruder', context=ros_context, namespace='/sam')
    pub = ctrl.create_publisher(JointState, 'arm/effort_command', 10)
    bad = intruder.create_publisher(JointState, 'arm/effort_command', 10)
    ph = sim.sim.physics

    def answer(js: JointState) -> None:
        with sim._lock:
            tau = ph.gravity_torque().tolist()
        pub.publish(JointState(header=js.header, name=NAMES, effort=tau))

    ctrl.create_subscription(JointState, 'arm/joint_states', answer, 10)
    ex = SingleThreadedExecutor(context=ros_context)
    for n in (sim, ctrl, intruder):
        ex.add_node(n)
    try:
        sim.start()
        spin_until(ex, lambda: ph.steps > 200, 30.0, message='lockstep steps with the controller')
        assert sim.effort_writer.writer.refused == 0
        intruder.create_timer(0.1, lambda: bad.publish(JointState(name=NAMES, effort=[0.0] * 7)))
        spin_until(ex, lambda: sim.finished.is_set(), 10.0, message='the run stopped')  # not lockstep_timeout_s
        assert sim.failed.startswith('lockstep: /sam/arm/effort_command: two writers are sending')
        assert 'not reproducible' in sim.failed and sim.lockstep_timeouts == 0
    finally:
        sim.destroy_node()
        ctrl.destroy_node()
        intruder.destroy_node()


def test_ideal_winch_commands_have_one_writer_too(ros_context) -> None:
    from sam_msgs.msg import WinchCommand

    sim = _sim(ros_context, winches='ideal')
    a = rclpy.create_node('driver_a', context=ros_context, namespace='/sam')
    b = rclpy.create_node('driver_b', context=ros_context, namespace='/sam')
    pa = a.create_publisher(WinchCommand, 'winch/command', 10)
    pb = b.create_publisher(WinchCommand, 'winch/command', 10)
    lengths = sim.sim.physics.cable_lengths.tolist()
    ex = SingleThreadedExecutor(context=ros_context)
    for n in (sim, a, b):
        ex.add_node(n)
    try:
        assert sim.winch_writer is not None

        def both() -> bool:
            pa.publish(WinchCommand(length=lengths))
            pb.publish(WinchCommand(length=[x + 0.05 for x in lengths]))
            return sim.winch_writer.writer.refused > 5

        spin_until(ex, both, 10.0, message='winch commands refused')
        assert sim.winch_writer.in_conflict
        assert 'winch/command: two writers are sending' in sim.winch_writer.status()
    finally:
        sim.destroy_node()
        a.destroy_node()
        b.destroy_node()


def test_the_nodes_events_executor_passes_the_message_info(ros_context) -> None:
    """sam-sim spins in rclpy's C++ EventsExecutor (sam_node.cli.make_executor), which calls a
    two-argument callback with one (msg, info) tuple: the writer check works there too."""
    from rclpy.experimental import EventsExecutor

    sim = _sim(ros_context, rate_hz=500.0)
    a = rclpy.create_node('writer_a', context=ros_context, namespace='/sam')
    b = rclpy.create_node('writer_b', context=ros_context, namespace='/sam')
    pa = a.create_publisher(JointState, 'arm/effort_command', 10)
    pb = b.create_publisher(JointState, 'arm/effort_command', 10)
    ex = EventsExecutor(context=ros_context)
    nodes = (sim, a, b)
    for n in nodes:
        ex.add_node(n)
    try:
        sim.start()

        def both() -> bool:
            pa.publish(JointState(name=NAMES, effort=[0.0] * 7))
            pb.publish(JointState(name=NAMES, effort=[0.0] * 7))
            return sim.effort_writer.in_conflict

        spin_until(ex, both, 10.0, message='the conflict under the EventsExecutor')
        assert sim.effort_writer.writer.writers_seen > 2
    finally:
        for n in nodes:  # unregistered before destroyed (the EventsExecutor aborts otherwise)
            ex.remove_node(n)
        ex.shutdown()
        for n in nodes:
            n.destroy_node()
