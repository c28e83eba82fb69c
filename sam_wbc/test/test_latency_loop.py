"""sam-wbc + sam-admittance nodes (in-process, private Context) with a delayed platform reference.

The test node plays the arm (``ArmOnAdmittancePlatform``) on ideal winches: the platform is the
admittance's reference as published. The reference reaches sam-wbc only ``DELAY_TICKS`` control
periods later (a relay on a remapped topic), as over two rclpy hops under load. The loop runs in
lockstep (``trigger = joint_state``, joint states stamped with the simulated time), so the delay
is exact in steps whatever the machine's load. From an arm pose whose COM hangs 86 mm off the hook
axis, the stiff COM task (K 8000 N/m, D 300 N s/m) brings the COM under the hook with the latency
compensation, and rings or diverges without it. The COM is the true one (plant arm joints,
platform at the admittance's reference), not the WBC's estimate.
"""

from __future__ import annotations

from collections import deque

import numpy as np
import pinocchio as pin
import pytest
import rclpy
from builtin_interfaces.msg import Time
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from sam_admittance.node import AdmittanceNode
from sam_description.model import load_reduced_model
from sam_node.testing import spin_until
from sam_wbc.reduced_dynamics import ArmOnAdmittancePlatform
from sam_wbc.wbc_node import WbcNode
from sensor_msgs.msg import JointState

from sam_description import load_config
from sam_msgs.msg import PlatformReference

pytestmark = [pytest.mark.ros, pytest.mark.timeout(240)]
CFG = load_config()
RATE = 200.0
DELAY_TICKS = 10  # 50 ms at 200 Hz
TICKS = 1400  # 7 s of simulated time
#: COM 86 mm off the hook axis at the nominal platform position (as test_wbc_admittance_system).
REACHING_OUT = np.array([0.0, 0.5, 0.0, -1.2, 0.0, -0.6, 0.0])


class DelayedPlant:
    def __init__(self, ctx) -> None:
        self.node = rclpy.create_node('delayed_plant', context=ctx)
        n = self.node
        self.sam = load_reduced_model()
        self.data = self.sam.model.createData()
        self.plant = ArmOnAdmittancePlatform(REACHING_OUT, dt=1.0 / RATE, sam=self.sam)
        self.names = list(CFG.arm.joint_names)
        self.tau: np.ndarray | None = None
        self.ref: PlatformReference | None = None  # the admittance's newest: the platform (ideal winches)
        self.queue: deque[tuple[int, PlatformReference]] = deque()
        self.prev_v = np.zeros(3)
        self.tick_n = 0
        self.com: list[np.ndarray] = []
        n.create_subscription(JointState, '/sam/arm/effort_command', self._on_tau, 10)
        n.create_subscription(PlatformReference, '/sam/platform/reference_raw', self._on_ref, 100)
        self.pub_ref = n.create_publisher(PlatformReference, '/sam/platform/reference', 100)
        self.pub_js = n.create_publisher(JointState, '/sam/arm/joint_states', 10)
        self.timer = n.create_timer(1.0 / RATE, self._tick)

    def _on_tau(self, m: JointState) -> None:
        self.tau = np.array(m.effort)

    def _on_ref(self, m: PlatformReference) -> None:
        self.ref = m
        self.queue.append((self.tick_n, m))

    def _tick(self) -> None:
        if self.tick_n >= TICKS:
            return
        while self.queue and self.queue[0][0] + DELAY_TICKS <= self.tick_n:
            self.pub_ref.publish(self.queue.popleft()[1])  # late, in order
        ref = self.ref
        if ref is not None:
            x = np.array([ref.position.x, ref.position.y, ref.position.z])
            v = np.array([ref.velocity.x, ref.velocity.y, ref.velocity.z])
            if self.tau is not None:
                self.plant.step(self.tau, x, v, (v - self.prev_v) * RATE)
                self.com.append(np.asarray(pin.centerOfMass(self.sam.model, self.data,
                                                            np.concatenate((x, self.plant.q)))).copy())
            self.prev_v = v
        self.tick_n += 1
        ns = self.tick_n * round(1e9 / RATE)  # simulated time: stamps (so the force stamps) exactly 1/RATE apart
        m = JointState(name=self.names, position=[float(a) for a in self.plant.q],
                       velocity=[float(a) for a in self.plant.dq])
        m.header.stamp = Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
        self.pub_js.publish(m)


def _run(ros_context, compensate: bool) -> np.ndarray:
    common = [Parameter('rate_hz', value=RATE), Parameter('log_throttle_s', value=5.0)]
    adm = AdmittanceNode(context=ros_context, cli_args=['--ros-args', '-r', 'platform/reference:=platform/reference_raw'],
                         parameter_overrides=[*common, Parameter('force_timeout_s', value=1.0),
                                              Parameter('initial_position',
                                                        value=[float(v) for v in CFG.platform.nominal_position])])
    wbc = WbcNode(context=ros_context, parameter_overrides=[
        *common, Parameter('trigger', value='joint_state'), Parameter('joint_state_timeout_s', value=1.0),
        Parameter('platform_timeout_s', value=1.0), Parameter('latency_compensation', value=compensate)])
    plant = DelayedPlant(ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    for n in (adm, wbc, plant.node):
        ex.add_node(n)
    try:
        spin_until(ex, lambda: plant.tick_n >= TICKS, 200.0, message=f'{TICKS} lockstep ticks')
        if compensate:
            assert wbc.predictor.prediction is not None and wbc.predictor.prediction.matched
            # it replays the forces in flight: the DELAY_TICKS the plant holds back, plus those sent
            # while the reference went from sam-admittance to the plant (a few ticks when this process
            # is slowed); fewer when a loaded machine drops joint states (keep last 1) and sam-wbc
            # sends fewer forces meanwhile. Not the whole history (max_replay_s: 100 forces).
            assert 1 <= wbc.predictor.prediction.replayed <= 2 * DELAY_TICKS
    finally:
        ex.shutdown()
        for n in (plant.node, wbc, adm):
            n.destroy_node()
    return np.array(plant.com)


def test_compensation_keeps_the_stiff_com_loop_stable_with_a_50ms_reference_delay(ros_context) -> None:
    com = _run(ros_context, compensate=True)
    xy = np.linalg.norm(com[:, :2], axis=1)
    assert xy[0] > 0.05  # started reaching out
    last = xy[-int(RATE):]  # the last second
    assert last.max() < 1e-3, f'COM {last.max() * 1e3:.2f} mm off the hook axis in the last second'
    swing = np.ptp(com[-int(RATE):, :2], axis=0)
    assert swing.max() < 1e-4, f'COM still swings {swing * 1e3} mm (x, y) in the last second'


def test_without_compensation_the_same_delay_makes_the_com_ring_or_diverge(ros_context) -> None:
    com = _run(ros_context, compensate=False)
    last = com[-int(RATE):, :2]
    if not np.all(np.isfinite(last)):
        return  # diverged
    # not settled: the COM still swings by millimetres after 6 s, where the compensated loop is
    # still to < 0.1 mm
    swing = np.ptp(last, axis=0)
    assert swing.max() > 5e-3, f'COM settled without compensation: swing {swing * 1e3} mm (x, y)'
