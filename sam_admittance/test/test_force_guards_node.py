"""sam-admittance's force guards in the node (in-process rclpy): rate, second writer, implausible forces."""

from __future__ import annotations

import time

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import WrenchStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

from sam_admittance import Admittance
from sam_admittance.errors import AdmittanceConfigError
from sam_admittance.guards import CLOCK_RATE_MARGIN
from sam_admittance.node import AdmittanceNode
from sam_description import load_config
from sam_msgs.msg import PlatformReference
from sam_node.testing import spin_until

pytestmark = pytest.mark.ros
CFG = load_config()
RATE = 200.0
P_NS = 5_000_000
#: a writer queue deep enough for a whole burst (the node's reader keeps 500)
BURST_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE)


def force_msg(f, stamp_ns: int = 0) -> WrenchStamped:
    m = WrenchStamped()
    m.header.frame_id = 'hook'
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(int(stamp_ns), 1_000_000_000)
    m.wrench.force.x, m.wrench.force.y, m.wrench.force.z = (float(v) for v in f)
    return m


class Rig:
    """The node, a peer that publishes forces and takes the outputs, one executor."""

    def __init__(self, ctx, executor: str = 'single', **params) -> None:
        overrides = {'rate_hz': RATE, 'log_throttle_s': 0.05, 'force_timeout_s': 0.2,
                     'initial_position': [float(v) for v in CFG.platform.nominal_position], **params}
        self.node = AdmittanceNode(context=ctx, parameter_overrides=[Parameter(k, value=v) for k, v in overrides.items()])
        self.peer = rclpy.create_node('peer', context=ctx)
        self.pub = self.peer.create_publisher(WrenchStamped, '/sam/wbc/platform_force', BURST_QOS)
        self.refs: list[PlatformReference] = []
        self.diags: list[DiagnosticStatus] = []
        self.peer.create_subscription(PlatformReference, '/sam/platform/reference', self.refs.append, 100)
        self.peer.create_subscription(DiagnosticArray, '/diagnostics',
                                      lambda m: self.diags.extend(s for s in m.status if 'admittance' in s.name), 10)
        if executor == 'events':
            from rclpy.experimental import EventsExecutor

            self.ex = EventsExecutor(context=ctx)
        else:
            self.ex = SingleThreadedExecutor(context=ctx)
        self.ex.add_node(self.node)
        self.ex.add_node(self.peer)
        spin_until(self.ex, lambda: self.pub.get_subscription_count() >= 1, 10.0, message='the node subscribed')

    def close(self) -> None:
        self.ex.shutdown()
        self.peer.destroy_node()
        self.node.destroy_node()

    def processed(self) -> int:
        n = self.node
        return n._steps + n.rate.dropped + n._rejected + n._implausible + n.writer.refused

    def spin_until(self, cond, timeout: float = 10.0, message: str = 'condition') -> None:
        spin_until(self.ex, cond, timeout, message=message)


@pytest.fixture
def rig(ros_context):
    r = Rig(ros_context)
    try:
        yield r
    finally:
        r.close()


def _steps_from(node: AdmittanceNode, x0: np.ndarray, f, n: int) -> np.ndarray:
    """The position after ``n`` admittance steps with ``f`` from rest at ``x0``, the node's own core config."""
    adm = Admittance(node.core.config, node.rigging, x0)
    for _ in range(n):
        adm.step(np.asarray(f, dtype=float))
    return adm.x.copy()


@pytest.mark.parametrize('spacing_ns', [0, 1_000])
def test_a_burst_within_one_period_moves_the_reference_no_more_than_one_step(rig, spacing_ns):
    """500 valid forces stamped within half a period (0.2 N, the fault campaign's) are one step."""
    node = rig.node
    x0 = node.core.x.copy()
    f = (0.2, 0.0, 0.0)
    t0 = 10**9
    for k in range(500):
        rig.pub.publish(force_msg(f, t0 + k * spacing_ns))
    rig.spin_until(lambda: rig.processed() >= 500, message='the burst taken')
    assert node._steps == 1 and node.rate.early == 499
    one = _steps_from(node, x0, f, 1)
    assert np.array_equal(node.core.x, one)
    def answers() -> list[PlatformReference]:
        return [r for r in rig.refs if (r.header.stamp.sec, r.header.stamp.nanosec) == (1, 0)]

    rig.spin_until(answers, message="the step's reference")
    (ref,) = answers()  # one reference answers the burst: its one step
    assert np.array_equal([ref.position.x, ref.position.y, ref.position.z], one)
    # the next force on the schedule is a step again
    rig.pub.publish(force_msg(f, t0 + P_NS))
    rig.spin_until(lambda: node._steps == 2)


def test_forces_stamped_one_period_apart_but_sent_in_a_burst_are_held_to_the_node_clock(ros_context):
    """Fabricated stamps (one period apart, sent at once): the steps follow the node's clock plus catch_up_s."""
    catch_up = 0.05
    r = Rig(ros_context, catch_up_s=catch_up)
    try:
        node = r.node
        x0 = node.core.x.copy()
        f = (0.2, 0.0, 0.0)
        t_start = time.monotonic()
        for k in range(450):
            r.pub.publish(force_msg(f, 10**9 + k * P_NS))
        r.spin_until(lambda: r.processed() >= 450, message='the burst taken')
        elapsed = time.monotonic() - t_start
        allowed = int(1 + catch_up * RATE + elapsed * RATE * (1.0 + CLOCK_RATE_MARGIN))
        assert node.rate.over_budget > 0 and node._steps <= allowed
        assert node._steps + node.rate.over_budget == 450
        # no further than the steps the node's clock allowed (the force pushes along +x)
        assert node.core.x[0] - x0[0] <= _steps_from(node, x0, f, allowed)[0] - x0[0] + 1e-12
        r.spin_until(lambda: any(s.values and any(kv.key == 'forces_over_rate' and kv.value != '0' for kv in s.values)
                                 for s in r.diags), message='forces_over_rate on /diagnostics')
    finally:
        r.close()


def test_one_force_per_period_is_always_a_step(rig):
    """The normal graph's stream: stamps whole periods apart, none dropped."""
    node = rig.node
    t0 = 10**9
    for k in range(200):
        rig.pub.publish(force_msg((0.05, 0.0, 0.0), t0 + k * P_NS))
        if k % 10 == 9:  # at about its rate: the node clock's credits are not what is tested here
            end = time.monotonic() + 10 * P_NS * 1e-9
            rig.spin_until(lambda n=k + 1: rig.processed() >= n)
            while time.monotonic() < end:
                rig.ex.spin_once(timeout_sec=0.001)
    rig.spin_until(lambda: rig.processed() >= 200)
    assert node._steps == 200 and node.rate.dropped == 0


@pytest.mark.parametrize('executor', ['single', 'events'])
def test_a_second_writer_is_a_conflict_no_integration_and_recovery_once_it_stops(ros_context, executor):
    r = Rig(ros_context, executor=executor)
    intruder = rclpy.create_node('intruder', context=ros_context)
    r.ex.add_node(intruder)
    pub2 = intruder.create_publisher(WrenchStamped, '/sam/wbc/platform_force', BURST_QOS)
    node = r.node
    sending = {'wbc': True, 'intruder': False}
    t = {'wbc': 10**9}

    def wbc_tick() -> None:
        if sending['wbc']:
            t['wbc'] += P_NS
            r.pub.publish(force_msg((0.3, 0.0, 0.0), t['wbc']))

    def intruder_tick() -> None:
        if sending['intruder']:
            pub2.publish(force_msg((0.0, 0.0, 0.0)))

    r.peer.create_timer(P_NS * 1e-9, wbc_tick)
    intruder.create_timer(0.01, intruder_tick)
    try:
        r.spin_until(lambda: node._steps > 20, message='steps')
        assert not node.writer.in_conflict
        sending['intruder'] = True
        r.spin_until(lambda: node.writer.in_conflict, message='the conflict')
        steps, x = node._steps, node.core.x.copy()
        n_refs = len(r.refs)
        r.spin_until(lambda: node.writer.refused > 30 and len(r.refs) > n_refs + 5, message='refused forces')
        assert node._steps == steps and np.array_equal(node.core.x, x)  # nothing integrated
        ref = r.refs[-1]
        assert [ref.velocity.x, ref.velocity.y, ref.velocity.z] == [0.0, 0.0, 0.0]  # held at rest
        assert 'two writers are sending' in node._reason

        def conflict_reported() -> bool:
            for s in r.diags:
                v = {kv.key: kv.value for kv in s.values}
                if (s.level == DiagnosticStatus.ERROR and 'two writers' in s.message
                        and v.get('/sam/wbc/platform_force publishers') == '2'
                        and v.get('/sam/wbc/platform_force writer conflict') == 'true'):
                    return True
            return False

        r.spin_until(conflict_reported, 5.0, message='the conflict on /diagnostics')
        sending['intruder'] = False  # one writer alone again: after the window, steps again
        r.spin_until(lambda: not node.writer.in_conflict and node._steps > steps + 10, 10.0, message='recovery')
        assert node.writer.conflicts == 1
    finally:
        r.ex.remove_node(intruder)
        intruder.destroy_node()
        r.close()


def test_implausible_and_non_finite_forces_are_counted_and_the_last_good_reference_held(rig):
    node = rig.node
    t0 = 10**9
    rig.pub.publish(force_msg((0.3, 0.0, 0.0), t0))
    rig.spin_until(lambda: node._steps == 1)
    x = node.core.x.copy()
    big = node._max_force * 1.01
    bad = [(big, 0.0, 0.0), (0.0, -1e6, 0.0), (float('nan'), 0.0, 0.0), (0.0, 0.0, float('inf'))]
    for k, f in enumerate(bad * 5, start=1):
        rig.pub.publish(force_msg(f, t0 + k * P_NS))
    rig.spin_until(lambda: rig.processed() >= 21)
    assert node._implausible == 10 and node._rejected == 10 and node._steps == 1
    assert np.array_equal(node.core.x, x)
    rig.spin_until(lambda: any(any(kv.key == 'implausible_forces' and kv.value == '10' for kv in s.values)
                               for s in rig.diags), 5.0, message='implausible_forces on /diagnostics')
    # a force within the bound is a step (on the schedule after the last step)
    rig.pub.publish(force_msg((node._max_force * 0.99, 0.0, 0.0), t0 + 30 * P_NS))
    rig.spin_until(lambda: node._steps == 2)


def test_max_force_can_be_set_at_run_time(rig):
    node = rig.node
    assert node._max_force == pytest.approx(CFG.system_mass * CFG.gravity)
    assert node.set_parameters([Parameter('max_force_n', value=50.0)])[0].successful
    rig.pub.publish(force_msg((60.0, 0.0, 0.0), 10**9))
    rig.spin_until(lambda: node._implausible == 1)
    assert not node.set_parameters([Parameter('max_force_n', value=-1.0)])[0].successful
    assert not node.set_parameters([Parameter('catch_up_s', value=1.0)])[0].successful


@pytest.mark.parametrize(('name', 'value'), [('max_force_n', 0.0), ('max_force_n', -5.0),
                                             ('stamp_tolerance_periods', -0.1), ('stamp_tolerance_periods', 11.0),
                                             ('catch_up_s', -1.0), ('catch_up_s', 11.0)])
def test_invalid_guard_parameters_stop_the_node_naming_them(ros_context, name, value):
    with pytest.raises(AdmittanceConfigError, match=name):
        AdmittanceNode(context=ros_context, parameter_overrides=[Parameter(name, value=value)])
