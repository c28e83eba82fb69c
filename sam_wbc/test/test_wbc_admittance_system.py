"""End to end over ROS: the sam-wbc and sam-admittance processes close the loop with an arm model.

The test process plays the arm (``ArmOnAdmittancePlatform`` driven by ``arm/effort_command`` and
the published platform reference) and publishes ``arm/joint_states``, and plays ideal winches
(``winch/joint_states`` = IK of the reference; before the first reference, of the platform's
start position, from which sam-admittance starts). From an arm pose reaching out sideways, whose
COM hangs ~86 mm off the hook axis, the COM task moves the platform until the COM is back under
the hook while the EE holds its start pose. 200 Hz to spare the shared CPUs.
"""

from __future__ import annotations

import sys

import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from sensor_msgs.msg import JointState

from sam_description import Rigging, load_config
from sam_node.testing import spin_until
from sam_msgs.msg import PlatformReference, WbcState
from sam_wbc.reduced_dynamics import ArmOnAdmittancePlatform

pytestmark = [pytest.mark.ros, pytest.mark.system]
RATE = 200.0
#: COM 86 mm off the hook axis at the nominal platform position (sam.yaml's home pose: 0.2 mm).
REACHING_OUT = np.array([0.0, 0.5, 0.0, -1.2, 0.0, -0.6, 0.0])


def test_wbc_and_admittance_processes_bring_the_com_under_the_hook(ros_context, spawn):
    cfg = load_config()
    common = ['--ros-args', '-p', f'rate_hz:={RATE}', '-p', 'log_throttle_s:=2.0']
    adm = spawn(sys.executable, '-m', 'sam_admittance.node', *common, '-p', 'force_timeout_s:=0.5',
                name='sam-admittance')
    wbc = spawn(sys.executable, '-m', 'sam_wbc.wbc_node', *common, '-p', 'joint_state_timeout_s:=0.5',
                '-p', 'state_decimation:=4', name='sam-wbc')
    adm.wait_for_output('sam-admittance ready', 30.0)
    wbc.wait_for_output('sam-wbc ready', 30.0)

    node = rclpy.create_node('arm_model', context=ros_context)
    plant = ArmOnAdmittancePlatform(REACHING_OUT, dt=1.0 / RATE)
    rigging = Rigging.from_config(cfg)
    x_start = np.asarray(cfg.platform.nominal_position) + np.array([0.0, 0.01, 0.02])  # not the nominal one
    names = list(cfg.arm.joint_names)
    latest = {'tau': None, 'ref': None}
    states: list[WbcState] = []
    node.create_subscription(JointState, '/sam/arm/effort_command',
                             lambda m: latest.__setitem__('tau', np.array(m.effort)), 10)
    first_ref: list[PlatformReference] = []

    def on_ref(m: PlatformReference) -> None:
        latest['ref'] = m
        if not first_ref:
            first_ref.append(m)

    node.create_subscription(PlatformReference, '/sam/platform/reference', on_ref, 10)
    node.create_subscription(WbcState, '/sam/wbc/state', states.append, 50)
    pub = node.create_publisher(JointState, '/sam/arm/joint_states', 10)
    pub_winch = node.create_publisher(JointState, '/sam/winch/joint_states', 10)
    prev_v = np.zeros(3)

    def tick() -> None:
        nonlocal prev_v
        ref = latest['ref']
        x_p = x_start if ref is None else np.array([ref.position.x, ref.position.y, ref.position.z])
        pub_winch.publish(JointState(name=['winch_1', 'winch_2', 'winch_3'],
                                     position=[float(a) for a in rigging.ik(x_p).lengths]))
        if latest['tau'] is not None and ref is not None:
            x = np.array([ref.position.x, ref.position.y, ref.position.z])
            v = np.array([ref.velocity.x, ref.velocity.y, ref.velocity.z])
            plant.step(latest['tau'], x, v, (v - prev_v) * RATE)
            prev_v = v
        m = JointState(name=names, position=[float(a) for a in plant.q], velocity=[float(a) for a in plant.dq])
        m.header.stamp = node.get_clock().now().to_msg()
        pub.publish(m)

    node.create_timer(1.0 / RATE, tick)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    try:
        spin_until(ex, lambda: len(states) > 5, 20.0, message='wbc/state from the sam-wbc process')
        start = states[-1]
        com0 = np.hypot(start.com.x, start.com.y)
        assert com0 > 0.05
        # sam-admittance started where the (ideal) winches put the platform, not at the nominal position
        p0 = first_ref[0].position
        # the admittance integrates one step per force it receives, so its first reference may already be
        # a few steps on: micrometres, against the 22 mm between x_start and the nominal position
        assert np.allclose([p0.x, p0.y, p0.z], x_start, atol=1e-4)
        spin_until(ex, lambda: np.hypot(states[-1].com.x, states[-1].com.y) < 0.01, 40.0,
                   message='the COM within 10 mm of the hook axis')
        last = states[-1]
        assert np.linalg.norm(last.ee_error[:3]) < 0.01  # the EE held its start pose meanwhile
        assert last.platform_position.x > start.platform_position.x + 0.03  # the platform moved
        assert latest['ref'] is not None and not np.isnan(latest['ref'].position.x)
    finally:
        ex.shutdown()
        node.destroy_node()
    assert adm.alive() and wbc.alive()
