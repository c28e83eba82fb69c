"""The sam-admittance entry point (its own process, rclpy's EventsExecutor): a second writer and a burst."""

from __future__ import annotations

import re
import time

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import WrenchStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

from sam_admittance import Admittance, AdmittanceConfig
from sam_description import Rigging, load_config
from sam_msgs.msg import PlatformReference
from sam_node.testing import spin_until

pytestmark = [pytest.mark.ros, pytest.mark.system, pytest.mark.timeout(120)]
CFG = load_config()
RATE = 200.0
P_NS = 5_000_000
THROTTLE_S = 0.5
QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE)
TOPIC = '/sam/wbc/platform_force'


def force_msg(f, stamp_ns: int) -> WrenchStamped:
    m = WrenchStamped()
    m.header.frame_id = 'hook'
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(int(stamp_ns), 1_000_000_000)
    m.wrench.force.x, m.wrench.force.y, m.wrench.force.z = (float(v) for v in f)
    return m


def _answers_a_force(r: PlatformReference) -> bool:
    """A step's reference (the force's stamp, seconds from 1 s) rather than a held one (the wall clock)."""
    return r.header.stamp.sec < 10**6


def _position(r: PlatformReference) -> np.ndarray:
    return np.array([r.position.x, r.position.y, r.position.z])


def test_second_writer_then_a_burst_on_the_running_node(spawn, ros_context):
    x0 = [float(v) for v in CFG.platform.nominal_position]
    proc = spawn('sam-admittance', '--ros-args', '-p', f'rate_hz:={RATE}', '-p', f'log_throttle_s:={THROTTLE_S}',
                 '-p', f'initial_position:=[{x0[0]}, {x0[1]}, {x0[2]}]', name='sam-admittance-guards')
    node = rclpy.create_node('guards_test', context=ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    wbc = node.create_publisher(WrenchStamped, TOPIC, QOS)
    intruder = node.create_publisher(WrenchStamped, TOPIC, QOS)
    refs: list[PlatformReference] = []
    diags: list[DiagnosticStatus] = []
    node.create_subscription(PlatformReference, '/sam/platform/reference', refs.append, 1000)
    node.create_subscription(DiagnosticArray, '/diagnostics',
                             lambda m: diags.extend(s for s in m.status if 'admittance' in s.name), 10)
    state = {'wbc': True, 'intruder': False, 't': 10**9}
    f = (0.3, 0.0, 0.0)

    def wbc_tick() -> None:
        if state['wbc']:
            state['t'] += P_NS
            wbc.publish(force_msg(f, state['t']))

    def intruder_tick() -> None:
        if state['intruder']:
            intruder.publish(force_msg((0.0, 0.0, 0.0), 0))

    node.create_timer(P_NS * 1e-9, wbc_tick)
    node.create_timer(0.02, intruder_tick)

    def diag(pred) -> bool:
        for s in diags:
            if pred(s, {kv.key: kv.value for kv in s.values}):
                return True
        return False

    try:
        proc.wait_for_output('sam-admittance ready', 30.0)
        spin_until(ex, lambda: sum(map(_answers_a_force, refs)) > 20, 20.0,
                   message='references answering the forces (steps)')
        # a second writer sends: a conflict on /diagnostics with both publishers, no step
        state['intruder'] = True
        t_conflict = time.monotonic()
        diags.clear()
        spin_until(ex, lambda: diag(lambda s, v: s.level == DiagnosticStatus.ERROR and 'two writers' in s.message
                                    and v.get(f'{TOPIC} publishers') == '2'
                                    and v.get(f'{TOPIC} writer conflict') == 'true'), 10.0,
                   message='the conflict on /diagnostics')
        n = len(refs)
        spin_until(ex, lambda: len(refs) > n + 20, 10.0, message='references during the conflict')
        during = refs[n:]
        assert not any(map(_answers_a_force, during))  # none answers a force: no step
        assert all((r.velocity.x, r.velocity.y, r.velocity.z) == (0.0, 0.0, 0.0) for r in during)  # held at rest
        assert len({tuple(_position(r)) for r in during}) == 1
        # the intruder stops: once the wbc writer alone has sent for the window, steps again
        state['intruder'] = False
        n = len(refs)
        spin_until(ex, lambda: any(map(_answers_a_force, refs[n:])), 10.0, message='steps again')
        conflict_s = time.monotonic() - t_conflict
        spin_until(ex, lambda: diag(lambda s, v: v.get(f'{TOPIC} writer conflict') == 'false'
                                    and v.get(f'{TOPIC} writer conflicts') == '1'), 10.0,
                   message='the conflict over on /diagnostics')
        lines = re.findall('two writers are sending', proc.output())
        assert 1 <= len(lines) <= conflict_s / THROTTLE_S + 2  # one line per throttle period, not one per force

        # the wbc writer bursts 400 forces stamped within half a period (within both ends' queues): one step
        state['wbc'] = False
        spin_until(ex, lambda: refs and not _answers_a_force(refs[-1]), 10.0, message='held after the stream stops')
        before = _position(refs[-1])
        t0 = state['t'] + 10 * P_NS
        for k in range(400):
            wbc.publish(force_msg((0.2, 0.0, 0.0), t0 + k * 1000))
        end_stamp = divmod(t0, 1_000_000_000)
        spin_until(ex, lambda: any((r.header.stamp.sec, r.header.stamp.nanosec) == end_stamp for r in refs), 10.0,
                   message="the burst's step")
        diags.clear()
        spin_until(ex, lambda: diag(lambda s, v: v.get('forces_early') == '399'), 20.0,
                   message='the burst counted on /diagnostics')
        one = Admittance(AdmittanceConfig.from_description(CFG, rate_hz=RATE), Rigging.from_config(CFG), before)
        one_step = one.step(np.array([0.2, 0.0, 0.0])).position
        deadline = time.monotonic() + 1.0
        while time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
        assert np.allclose(_position(refs[-1]), one_step, atol=1e-12)  # held after one step: no more than it
        (answer,) = [r for r in refs if (r.header.stamp.sec, r.header.stamp.nanosec) == end_stamp]
        assert answer.velocity.x > 0.0
    finally:
        ex.shutdown()
        node.destroy_node()
        assert proc.stop() == 0
