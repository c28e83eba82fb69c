"""``sam-wbc``: the whole-body controller node (thin wrapper around :mod:`sam_wbc.controller`; its
inputs of platform/reference and ee/target_pose are :mod:`sam_wbc.reference_input` and
:mod:`sam_wbc.target_input`).

Topics (relative, default namespace ``/sam``; QoS in parentheses):

- sub ``arm/joint_states`` sensor_msgs/JointState (best effort, keep last 1: a lost sample is
  replaced by the next one; compatible with reliable publishers)
- sub ``platform/reference`` sam_msgs/PlatformReference (best effort, keep last 1); its stamp is
  the stamp of the tau_p whose admittance step produced it (sam-admittance). With
  ``latency_compensation`` the node replays the admittance (:mod:`sam_wbc.latency`, the same
  :class:`sam_admittance.Admittance` core and config, ``dt = 1 / rate_hz``) from that reference
  over the forces it sent after the stamp, and uses the predicted current x_p^des, xd_p^des.
  A reference sam-admittance cannot publish (outside the platform box or the cable range, beyond
  its speed limit, an acceleration no step makes, a jump beyond the speed limit since the last
  good one, a stamp far from the clocks) is rejected and counted per reason
  (:mod:`sam_wbc.reference_check`); while two writers send, every reference is refused
  (:mod:`sam_node.ownership`). Either way the last good reference is held.
- sub ``ee/target_pose`` geometry_msgs/PoseStamped in frame ``hook`` (reliable, keep last 1:
  one-shot targets must not be lost; publishers must be reliable, rclpy's default). A stream of
  targets moves at the velocity its stamps say (:mod:`sam_wbc.target_velocity`), which the
  controller tracks (``target_velocity_feedforward``); stamp the poses with their sample times
- pub ``arm/effort_command`` sensor_msgs/JointState names + effort (reliable, keep last 1)
- pub ``wbc/platform_force`` geometry_msgs/WrenchStamped, force = tau_p (reliable, keep last
  ``FORCE_QOS_DEPTH`` = 500: never dropped in a stall; every force is one admittance step)
- pub ``wbc/state`` sam_msgs/WbcState every ``state_decimation`` steps (reliable, depth 10)
- pub ``wbc/robot_description`` std_msgs/String, the reduced model's URDF the controller runs on
  (reliable, transient local); the robot's ``robot_description`` (the full model with visuals) is
  sam-state-publisher's
- pub ``/diagnostics`` diagnostic_msgs/DiagnosticArray (1 Hz)
- service ``~/hold`` std_srvs/Trigger: freeze the EE target at the current pose.

Parameters (name, default, unit; gains default to sam.yaml via :class:`sam_wbc.config.WbcConfig`):

- ``rate_hz`` 1000.0 Hz: control rate; also the admittance step dt of the replay, so it must equal
  sam-admittance's ``rate_hz`` (sam-admittance refuses forces at another rate). Start-up only.
- ``trigger`` 'timer': 'timer' (rate_hz) or 'joint_state' (one step per joint state). Start-up only.
- ``joint_state_timeout_s`` 0.2 s: older joint states -> gravity-compensation hold
- ``platform_timeout_s`` 0.2 s: older platform reference -> its position at rest
- ``latency_compensation`` true: replay the admittance over the forces in flight (see above)
- ``max_replay_s`` 0.5 s: longest latency replayed (the history kept); an older reference is used as is
- ``start_reference_timeout_s`` 10.0 s: on simulation time, the wall time the first step waits for
  sam-admittance's start reference (0 = none: no admittance in the graph); see "Simulation time"
- ``reference_jump_tolerance_m`` 0.005 m: travel allowed beyond the admittance's speed limit
  between two references (0..0.5)
- ``reference_stamp_tolerance_s`` 2.0 s: largest distance of a reference's stamp from the node's
  clock or the joint states' stamps (0..3600; 0 = not checked)
- ``target_ramp_speed_mps`` 0.05 m/s, ``target_ramp_angular_speed_rps`` 0.2 rad/s: after a start or
  a hold, the largest speeds closing the gap to a far first target (:mod:`sam_wbc.target_ramp`)
- ``state_decimation`` 10: publish wbc/state every N steps
- ``log_throttle_s`` 1.0 s: minimum period of repeated warnings
- ``realtime_priority`` 0: SCHED_FIFO priority (1..98) of every thread of the process (the executor
  and the DDS threads), 0 = normal scheduling; needs root or CAP_SYS_NICE, else a warning and normal
  scheduling (:mod:`sam_node.realtime`). Start-up only.
- the gains and targets of ``GAIN_PARAMETERS`` (units in their descriptions)

Diagnostics report the reference age on the node's clock (since the force it answers was sent)
and the replay length (last and max over 1 s), the rejected references per reason, the writers
of platform/reference (ERROR while two send) and the target approaches.

Simulation time (``use_sim_time:=true`` with ``trigger:=joint_state``): every input acts at the step
its stamp says, so that a run does not depend on the scheduling of the processes. The step on
a joint state waits for sam-admittance's answer to the previous force (sam_admittance.stamps; up to
1 s of wall time, then it steps on and counts it), the first step for its start reference (up to
``start_reference_timeout_s``); the graph is in lockstep, so the wait costs no cycle. An EE
target stamped later than the current state (a trajectory publishing ahead) is applied at the
first state at or after its stamp; one that arrives after that state is applied at once and
counted (``late_targets``). The dt between steps is the states' stamps'. The reference
subscription is reliable. Timeouts count the node's clock.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, WrenchStamped
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sam_node import NAMESPACE
from sam_node.cli import quiet_after_shutdown, run_node
from sam_node.ownership import with_message_info
from sam_node.params import ParamTable, install_param_validation
from sam_description.model import load_reduced_model, robot_description
from sam_node.sent import CountedPublisher, lossless, sent_values
from sam_node.wire import FixedLayout, RawInput
from sam_node.realtime import make_node_realtime
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger

from sam_admittance import Admittance, AdmittanceConfig
from sam_description import Rigging
from sam_msgs.msg import PlatformReference, WbcState

from .config import WbcConfig
from .controller import WholeBodyController
from .errors import InputShapeError, JointNamesError, NonFiniteInputError, WbcConfigError, WbcError
from .latency import ReferencePredictor
from .reference_check import ReferenceCheck, ReferenceLimits
from .reference_input import ReferenceInput
from .target_input import TargetInput
from .target_ramp import TargetRamp
from .target_velocity import TargetVelocity
from .wbc_messages import TARGET_FRAME, hold_state_msg, state_msg
from .wbc_params import (  # noqa: F401 - JOINT_STATE_TIMEOUT_S, MAX_REPLAY_S, GAIN_PARAMETERS: imported from here too
    GAIN_PARAMETERS,
    JOINT_STATE_TIMEOUT_S,
    MAX_REPLAY_S,
    node_values,
    wbc_specs,
)

SENSOR_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
COMMAND_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE)
#: Depth of the platform-force queue (as sam-admittance's subscription): every force is one
#: admittance step that the replay assumes, so none may be dropped in a stall (1 s at 500 Hz).
FORCE_QOS_DEPTH = 500
FORCE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=FORCE_QOS_DEPTH, reliability=ReliabilityPolicy.RELIABLE)
STATE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE)
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)

class WbcNode(Node):
    """Runs :class:`WholeBodyController` at ``rate_hz`` or on each joint state."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('sam_wbc', namespace=NAMESPACE, **kwargs)
        self.sam = load_reduced_model()
        defaults = WbcConfig.from_description(self.sam.config)
        self.params = ParamTable(self, wbc_specs(defaults), WbcConfigError)
        values = self.params.values()
        #: the node's own parameters, checked (raises WbcConfigError naming the first one out of range)
        p = self._params = node_values(values)
        self.controller = WholeBodyController(self._config_from(values), self.sam)
        self.joint_names = list(self.sam.config.arm.joint_names)
        self._js_names: list[str] | None = None  # the last accepted joint_states name list ...
        self._js_order: list[int] = []  # ... and where each of joint_names is in it
        # the two commands of every step, built once and updated in place (a message's
        # constructor costs more than filling it)
        # (serialized once; each step writes its numbers into a copy: sam_node.wire)
        self._effort_layout = FixedLayout.of_message(JointState(name=self.joint_names, effort=[0.0] * len(self.joint_names)))
        force = WrenchStamped()
        force.header.frame_id = TARGET_FRAME
        self._force_layout = FixedLayout.of_message(force)
        #: the layout of the last accepted joint state (its names, lengths and frame): its successors
        #: are unpacked at fixed offsets; any other layout goes through rclpy and every check again
        self._js_in = RawInput(JointState, 'position', 'velocity')
        self._throttle = float(p['log_throttle_s'])
        self._js_timeout = float(p['joint_state_timeout_s'])
        self._decimation = int(p['state_decimation'])
        self._q: np.ndarray | None = None
        self._js_stamp: tuple[int, int] | None = None  # (sec, nanosec) of the last joint state
        self._dq = np.zeros(7)
        self._js_time = -math.inf
        self._shoulder: np.ndarray | None = None
        self._steps = 0
        self._last: Any = None
        self._reason = 'waiting for joint states'
        self._rejected: dict[str, int] = {}
        self._hold_cycles = 0
        self._sigma = math.nan
        self._last_step_time: float | None = None
        rate = float(p['rate_hz'])
        # the same core and config as sam-admittance (sam.yaml, dt = 1 / rate_hz): the replay
        # reproduces its steps exactly, clamps included
        self._admittance_config = AdmittanceConfig.from_description(self.sam.config, rate_hz=rate)
        self.predictor = ReferencePredictor(Admittance(self._admittance_config),
                                            max(1, round(float(p['max_replay_s']) * rate)))
        #: what sam-admittance can publish (the same config): an implausible reference is not applied
        self._rigging = Rigging.from_config(self.sam.config)
        self._ref_check = ReferenceCheck(self._reference_limits(p), self._rigging)
        # sim time: targets sent ahead (a trajectory's lead) are several in flight, each for its step
        sim = bool(self.get_parameter('use_sim_time').value) and p['trigger'] == 'joint_state'
        #: after a start or a hold, a far first target is approached at a bounded speed
        self._ramp = TargetRamp(float(p['target_ramp_speed_mps']), float(p['target_ramp_angular_speed_rps']))
        #: the EE target stream's velocity, tracked by the controller (target_velocity_feedforward)
        self._target_velocity = TargetVelocity()
        #: ee/target_pose: the targets' checks, their velocity, the approach, the sim-time schedule
        self.targets = TargetInput(self.controller, self._ramp, self._target_velocity, sim=sim,
                                   throttle_s=self._throttle, shoulder=lambda: self._shoulder,
                                   reject=self._reject, logger=self.get_logger())

        def out(qos: QoSProfile) -> QoSProfile:  # sim time: none dropped (sam_node.sent)
            return lossless(qos) if sim else qos

        self.pub_effort = self.create_publisher(JointState, 'arm/effort_command', out(COMMAND_QOS),
                                                publisher_class=CountedPublisher)
        self.pub_force = self.create_publisher(WrenchStamped, 'wbc/platform_force', out(FORCE_QOS),
                                               publisher_class=CountedPublisher)
        self.pub_state = self.create_publisher(WbcState, 'wbc/state', out(STATE_QOS), publisher_class=CountedPublisher)
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.pub_description = self.create_publisher(String, 'wbc/robot_description', LATCHED_QOS,
                                                     publisher_class=CountedPublisher)
        self.pub_description.publish(String(data=robot_description('reduced')))
        # serialized: the fast path of sam_node.wire
        self.create_subscription(JointState, 'arm/joint_states', self._on_joint_state_raw, SENSOR_QOS, raw=True)
        self.create_subscription(PoseStamped, 'ee/target_pose', self.targets.on_message,
                                 QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE) if sim else COMMAND_QOS)
        self.create_service(Trigger, '~/hold', self._on_hold)
        self._on_js_trigger = p['trigger'] == 'joint_state'
        #: on simulation time (use_sim_time, one step per joint state): every input is taken at the
        #: step its stamp says, so that a run does not depend on the processes' scheduling (below)
        self._sim = bool(self.get_parameter('use_sim_time').value) and self._on_js_trigger
        #: platform/reference: the last good reference, its checks, its prediction, the sim-time wait
        self.reference = ReferenceInput(
            self._ref_check, self.predictor, self.sam.config.platform.nominal_position,
            history=max(1, round(float(p['max_replay_s']) * rate)), sim=self._sim,
            on_js_trigger=self._on_js_trigger, start_wait_s=float(p['start_reference_timeout_s']),
            timeout_s=float(p['platform_timeout_s']), compensate=bool(p['latency_compensation']),
            throttle_s=self._throttle, now=self._now, clock_ns=lambda: self.get_clock().now().nanoseconds,
            state_stamp=lambda: self._js_stamp, com_task_enabled=lambda: self.controller.config.com_task_enabled,
            reject=self._reject, publisher_count=lambda: self._ref_sub.get_publisher_count(),
            logger=self.get_logger())
        # sim time: reliable, since each step waits for the answer to its force (a lost one would
        # cost a wait); on the wall clock a lost reference is replaced by the next one
        self._ref_sub = self.create_subscription(PlatformReference, 'platform/reference',
                                                 with_message_info(self._on_reference_raw),
                                                 COMMAND_QOS if self._sim else SENSOR_QOS, raw=True)
        if not self._on_js_trigger:
            self.create_timer(1.0 / float(p['rate_hz']), self._control)
        if self._sim:  # a wall-clock check: a reference that never comes must not stop the graph
            from rclpy.clock import Clock, ClockType

            self.create_timer(0.1, self._check_pending, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.create_timer(1.0, self._publish_diagnostics)
        install_param_validation(self, self.params, self._settings, self._apply_settings,
                                 errors=(WbcError, ValueError, TypeError))
        prio = int(p['realtime_priority'])
        make_node_realtime(self, prio)
        self.get_logger().info(
            f'sam-wbc ready: tasks {self.controller.tasks_enabled}, trigger '
            f'{p["trigger"]}, holding the current pose until a target arrives')

    # the platform reference's state (sam_wbc.reference_input), under the node's names
    @property
    def _x_p(self) -> np.ndarray:
        """The last good platform reference position [m]."""
        return self.reference.x

    @property
    def _ref_writer(self) -> Any:
        """The writer check of platform/reference."""
        return self.reference.writer

    @property
    def _ref_in(self) -> Any:
        """The serialized-input layout of platform/reference."""
        return self.reference.raw

    @property
    def _ref_age(self) -> list[float]:
        """The reference ages [s] in the diagnostics window."""
        return self.reference.ages

    @property
    def _projected(self) -> int:
        """The EE targets projected onto the reach sphere (sam_wbc.target_input)."""
        return self.targets.projected

    # ------------------------------------------------------------------ parameters
    def _config_from(self, values: dict[str, Any]) -> WbcConfig:
        gains = {n: values[n] for n in GAIN_PARAMETERS}
        # the period advancing the COM target ramp (trigger = joint_state passes the measured dt)
        gains['control_period_s'] = 1.0 / float(self._params['rate_hz'])
        return WbcConfig.from_description(self.sam.config, **gains)

    def _settings(self, values: dict[str, Any]) -> tuple[dict[str, Any], WbcConfig]:
        """The node's parameters and the controller's configuration from ``values``, both checked."""
        return node_values(values), self._config_from(values)

    def _apply_settings(self, settings: tuple[dict[str, Any], WbcConfig], changed: frozenset[str]) -> None:
        node_params, config = settings
        self.controller.reconfigure(config)
        self._js_timeout = float(node_params['joint_state_timeout_s'])
        self.reference.timeout = float(node_params['platform_timeout_s'])
        self._decimation = int(node_params['state_decimation'])
        self._throttle = self.reference.throttle = self.targets.throttle = float(node_params['log_throttle_s'])
        self.reference.compensate = bool(node_params['latency_compensation'])
        self._ref_check.limits = self._reference_limits(node_params)
        self._ramp.speed = float(node_params['target_ramp_speed_mps'])
        self._ramp.angular_speed = float(node_params['target_ramp_angular_speed_rps'])

    def _reference_limits(self, p: dict[str, Any]) -> ReferenceLimits:
        return ReferenceLimits.from_admittance(self._admittance_config, self._rigging,
                                               jump_tolerance_m=float(p['reference_jump_tolerance_m']),
                                               stamp_tolerance_s=float(p['reference_stamp_tolerance_s']))

    # ------------------------------------------------------------------ inputs
    def _reject(self, kind: str, exc: Exception | str) -> None:
        self._rejected[kind] = self._rejected.get(kind, 0) + 1
        self.get_logger().error(f'rejected {kind}: {exc} (holding the last good value)',
                                throttle_duration_sec=self._throttle)

    @quiet_after_shutdown
    def _on_joint_state_raw(self, raw: bytes) -> None:
        js = self._js_in
        v = js.unpack(raw)
        if v is None:  # the first message, or another layout: rclpy and every check
            msg = js.deserialize(raw)
            if self._on_joint_state(msg):
                js.learn(raw, msg)
            return
        # the names, their order and the lengths of an accepted message: only the numbers are new
        order = self._js_order
        pos, vel = js.spans
        q = np.array(v[pos], dtype=float)[order]
        dq = np.array(v[vel], dtype=float)[order]
        if not (math.isfinite(q.sum()) and math.isfinite(dq.sum())):  # cheap pre-check, exact below
            for name, a in (('joint_states.position', q), ('joint_states.velocity', dq)):
                if not np.all(np.isfinite(a)):
                    self._reject('joint state', NonFiniteInputError(name, a))
                    return
        self._accept_joint_state(q, dq, js.stamp(v))

    def _on_joint_state(self, msg: JointState) -> bool:
        """A deserialized joint state, checked in full; True when accepted."""
        try:
            names = msg.name
            if names != self._js_names:  # the order is checked and derived once per name list
                names = list(names)
                if sorted(names) != sorted(self.joint_names) or len(names) != len(self.joint_names):
                    raise JointNamesError(names, self.joint_names)
                self._js_order = [names.index(n) for n in self.joint_names]
                self._js_names = names
            if len(msg.position) != len(names):
                raise InputShapeError('joint_states.position', len(msg.position), len(names))
            if len(msg.velocity) != len(names):
                raise InputShapeError('joint_states.velocity', len(msg.velocity), len(names))
            order = self._js_order
            q = np.asarray(msg.position, dtype=float)[order]
            dq = np.asarray(msg.velocity, dtype=float)[order]
            for name, a in (('joint_states.position', q), ('joint_states.velocity', dq)):
                if not np.all(np.isfinite(a)):
                    raise NonFiniteInputError(name, a)
        except WbcError as exc:
            self._reject('joint state', exc)
            return False
        self._accept_joint_state(q, dq, (msg.header.stamp.sec, msg.header.stamp.nanosec))
        return True

    def _now(self) -> float:
        """The time the input timeouts count [s]: the node's clock on sim time, else monotonic."""
        return self.get_clock().now().nanoseconds * 1e-9 if self._sim else time.monotonic()

    def _accept_joint_state(self, q: np.ndarray, dq: np.ndarray, stamp: tuple[int, int]) -> None:
        self._q, self._dq, self._js_time = q, dq, self._now()
        self._js_stamp = stamp
        if not self._on_js_trigger or self.reference.must_wait():  # sim time: waits for the reference
            return
        self._control()

    def _check_pending(self) -> None:
        if self.reference.wait_timed_out():  # sim time: steps on without the reference
            self._control()

    @quiet_after_shutdown
    def _on_reference_raw(self, raw: bytes, info: Any) -> None:
        if self.reference.on_raw(raw, info):  # sim time: the answer a waiting joint state needs
            self._control()

    def _on_hold(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self.targets.hold()
        self._target_velocity.reset()
        response.success = True
        response.message = 'holding the EE pose measured at the next step'
        self.get_logger().info(response.message)
        return response

    # ------------------------------------------------------------------ control
    @quiet_after_shutdown
    def _control(self) -> None:
        if self._q is None:
            self._reason = 'waiting for joint states'
            self.get_logger().warning('no joint state received yet on arm/joint_states',
                                      throttle_duration_sec=max(self._throttle, 5.0))
            return
        if self._sim and self._js_stamp is not None:
            self.targets.apply_due(self._js_stamp[0] * 1_000_000_000 + self._js_stamp[1])
        now = self._now()
        # (the targets' stamps are on the ROS clock: the state's time on sim time)
        if self.controller.ee_target_moving and self._target_velocity.expired(
                self.targets.state_ns * 1e-9 if self._sim else self.get_clock().now().nanoseconds * 1e-9):
            self.controller.set_ee_target_velocity(None)  # the target stream stopped: at rest
        age = now - self._js_time
        if age > self._js_timeout:
            self._reason = f'joint states stale ({age:.3f} s > {self._js_timeout} s): gravity-compensation hold'
            self.get_logger().error(self._reason, throttle_duration_sec=self._throttle)
            self.targets.hold()  # on recovery hold where the arm is, never jump back
            self._publish_hold(self.controller.gravity_torque(self._q))
            return
        if not self.reference.received:
            # The platform state of the model is x_p^des (docs/design.md §7): before the first reference the
            # controller would latch its EE hold pose and COM height on a guessed platform position
            # and see a jump when the real one arrives. Gravity compensation until then.
            self._reason = 'waiting for platform/reference (sam-admittance): gravity-compensation hold'
            self.get_logger().warning(self._reason, throttle_duration_sec=max(self._throttle, 5.0))
            self._publish_hold(self.controller.gravity_torque(self._q))
            return
        x_p, v_p, a_p = self.reference.state(now)
        want_state = self._steps % self._decimation == 0
        dt = None  # timer: the configured period
        if self._on_js_trigger:
            # the plant's time between the two states (their stamps), not this process's clock
            t_now = self._js_stamp[0] + self._js_stamp[1] * 1e-9 if self._js_stamp else 0.0
            if self._last_step_time is not None:
                dt = min(max(t_now - self._last_step_time, 0.0), 0.1)
            self._last_step_time = t_now
        self.targets.advance(self.controller.config.control_period_s if dt is None else dt)
        t0 = time.perf_counter()
        try:
            out = self.controller.step(self._q, self._dq, x_p, v_p, a_p, with_sigma=want_state, dt=dt)
        except WbcError as exc:
            self._reason = f'control step failed: {exc}: gravity-compensation hold'
            self.get_logger().error(self._reason, throttle_duration_sec=self._throttle)
            self._publish_hold(self.controller.gravity_torque(self._q))
            return
        compute_time = time.perf_counter() - t0
        self._reason = ''
        self.targets.hold_latched = True
        self._shoulder = out.state.shoulder
        self._last = out
        if want_state:
            self._sigma = out.sigma_min
        self._steps += 1
        # trigger = joint_state: the command carries the stamp of the state it answers (lockstep
        # simulators pair them); timer: the time it was computed
        stamp = self._js_stamp if self._on_js_trigger else self.get_clock().now().seconds_nanoseconds()
        self._publish_command(out.arm_torque, out.platform_force, stamp)
        if want_state:
            self.pub_state.publish(state_msg(out, self.controller, compute_time, stamp))
        if out.saturated:
            self.get_logger().warning('joint torque command clipped to the torque limits',
                                      throttle_duration_sec=self._throttle)

    def _publish_command(self, tau_m: np.ndarray, tau_p: np.ndarray, stamp: tuple[int, int]) -> None:
        """Effort command, then the platform force, stamped ``stamp`` = (sec, nanosec)."""
        self.pub_effort.publish(self._effort_layout.pack((*stamp, *np.asarray(tau_m, dtype=float).tolist())))
        self.pub_force.publish(self._force_layout.pack((*stamp, *np.asarray(tau_p, dtype=float).tolist(), 0.0, 0.0, 0.0)))
        self.reference.sent(stamp[0] * 1_000_000_000 + stamp[1], np.asarray(tau_p, dtype=float))

    def _publish_hold(self, tau_g: np.ndarray) -> None:
        # trigger = joint_state: answer the joint state (lockstep pairing), as a control step does
        stamp = self._js_stamp if self._on_js_trigger and self._js_stamp is not None else \
            self.get_clock().now().seconds_nanoseconds()
        self._publish_command(tau_g, np.zeros(3), stamp)
        last = self._last
        self._hold_cycles += 1
        if last is None or (self._hold_cycles - 1) % self._decimation:
            return  # no measured pose to report yet (never publish an invalid one), or decimated
        self.pub_state.publish(hold_state_msg(last, tau_g, stamp))

    def _publish_diagnostics(self) -> None:
        st = DiagnosticStatus(name='sam_wbc: whole-body controller', hardware_id='sam')
        if self._reason:
            st.level, st.message = DiagnosticStatus.ERROR if 'stale' in self._reason or 'failed' in self._reason \
                else DiagnosticStatus.WARN, self._reason
        else:
            st.level, st.message = DiagnosticStatus.OK, 'holding' if self.controller.holding else \
                'approaching the target' if self.targets.goal is not None else 'tracking'
        writer = self.reference.writer
        if writer.in_conflict:
            st.level = DiagnosticStatus.ERROR
            st.message = writer.describe(self._ref_sub.get_publisher_count())
        values = {'steps': self._steps, 'tasks_enabled': ','.join(self.controller.tasks_enabled)}
        values.update({f'rejected {k}': v for k, v in self._rejected.items()})
        values['projected targets'] = self.targets.projected
        values['references re-anchored'] = self._ref_check.reanchored
        values.update(writer.values())
        values['target ramps'] = self._ramp.ramps
        tw = self.controller.ee_target_velocity
        values['target speed [m/s]'] = f'{float(np.linalg.norm(tw[:3])):.4f}'
        values['target angular speed [rad/s]'] = f'{float(np.linalg.norm(tw[3:])):.4f}'
        values['target jumps'] = self._target_velocity.jumps
        values.update(self.reference.replay_values())
        if self._sim:  # sim time: the steps that waited for the reference answering the last force
            values.update(reference_waits=self.reference.waits, reference_wait_timeouts=self.reference.wait_timeouts,
                          targets_ahead=len(self.targets.ahead), late_targets=self.targets.late)
        if self._last is not None:
            values.update(sigma_min=f'{self._sigma:.4g}', min_pivot=f'{self._last.min_pivot:.4g}',
                          regularization=f'{self._last.damping:.3g}', saturated=self._last.saturated)
        st.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()] + sent_values(self)
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = self.get_clock().now().to_msg()
        self.pub_diag.publish(arr)


def main(args: list[str] | None = None) -> int:
    return run_node('sam-wbc', WbcNode, (WbcError,), args, __doc__)


if __name__ == '__main__':
    raise SystemExit(main())
