"""``sam-wbc``: the whole-body controller node (thin wrapper around :mod:`sam_wbc.controller`).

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
- pub ``/diagnostics`` diagnostic_msgs/DiagnosticArray (1 Hz), ``/robot_description``
  std_msgs/String (transient local)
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

import bisect
import math
import time
from collections import deque
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, WrenchStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sam_admittance.errors import AdmittanceError
from sam_node import NAMESPACE
from sam_node.cli import quiet_after_shutdown, run_node
from sam_node.ownership import SingleWriter, sequence_number, with_message_info
from sam_description.model import load_reduced_model, robot_description
from sam_node.sent import CountedPublisher, lossless, sent_values
from sam_node.wire import FixedLayout, RawInput
from sam_node.realtime import make_node_realtime
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger

from sam_admittance import Admittance, AdmittanceConfig
from sam_admittance import stamps as admittance_stamps
from sam_description import Rigging, RiggingError
from sam_msgs.msg import PlatformReference, WbcState

from .config import WbcConfig
from .controller import WholeBodyController
from .errors import (
    FrameError,
    InputShapeError,
    JointNamesError,
    NonFiniteInputError,
    WbcError,
)
from .latency import ReferencePredictor
from .reference_check import ReferenceCheck, ReferenceLimits
from .target_ramp import TargetRamp
from .target_velocity import TargetVelocity
from .wbc_messages import TARGET_FRAME, hold_state_msg, state_msg
from .wbc_params import (  # noqa: F401 - JOINT_STATE_TIMEOUT_S, MAX_REPLAY_S, GAIN_PARAMETERS: imported from here too
    GAIN_PARAMETERS,
    JOINT_STATE_TIMEOUT_S,
    MAX_REPLAY_S,
    STARTUP_ONLY,
    declare_parameters,
    node_values,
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
        declare_parameters(self, defaults)
        #: the node's own parameters, checked (raises WbcConfigError naming the first one out of range)
        p = self._params = node_values(self)
        self.controller = WholeBodyController(self._config_from({}), self.sam)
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
        self._pf_timeout = float(p['platform_timeout_s'])
        self._decimation = int(p['state_decimation'])
        self._q: np.ndarray | None = None
        self._js_stamp: tuple[int, int] | None = None  # (sec, nanosec) of the last joint state
        self._dq = np.zeros(7)
        self._js_time = -math.inf
        self._x_p = np.array(self.sam.config.platform.nominal_position, dtype=float)
        self._v_p = np.zeros(3)
        self._a_p = np.zeros(3)
        self._pf_time = -math.inf
        self._shoulder: np.ndarray | None = None
        self._steps = 0
        self._last: Any = None
        self._reason = 'waiting for joint states'
        self._rejected: dict[str, int] = {}
        self._projected = 0
        self._hold_cycles = 0
        self._sigma = math.nan
        self._last_step_time: float | None = None
        rate = float(p['rate_hz'])
        # the same core and config as sam-admittance (sam.yaml, dt = 1 / rate_hz): the replay
        # reproduces its steps exactly, clamps included
        self._compensate = bool(p['latency_compensation'])
        self._admittance_config = AdmittanceConfig.from_description(self.sam.config, rate_hz=rate)
        self.predictor = ReferencePredictor(Admittance(self._admittance_config),
                                            max(1, round(float(p['max_replay_s']) * rate)))
        #: what sam-admittance can publish (the same config): an implausible reference is not applied
        self._rigging = Rigging.from_config(self.sam.config)
        self._ref_check = ReferenceCheck(self._reference_limits(p), self._rigging)
        #: one writer on platform/reference (sam_node.ownership); its clock is the inputs' timeouts'
        self._ref_writer = SingleWriter('platform/reference', now=self._now)
        #: (stamp [ns], the node's clock [ns] when sent) of the last forces: the reference age
        self._sent_at: deque[tuple[int, int]] = deque(maxlen=max(1, round(float(p['max_replay_s']) * rate)) + 1)
        #: after a start or a hold, a far first target is approached at a bounded speed
        self._ramp = TargetRamp(float(p['target_ramp_speed_mps']), float(p['target_ramp_angular_speed_rps']))
        self._ramp_goal: tuple[np.ndarray, np.ndarray, np.ndarray | None] | None = None
        self._hold_latched = False  # a step has latched the hold pose (the ramp's start) since the last hold
        self._ref_age: list[float] = []  # [s] of the references in the diagnostics window
        self._replayed: list[int] = []
        self._unmatched = 0
        self._replay_failed = 0
        # sim time: targets sent ahead (a trajectory's lead) are several in flight, each for its step
        sim = bool(self.get_parameter('use_sim_time').value) and p['trigger'] == 'joint_state'

        def out(qos: QoSProfile) -> QoSProfile:  # sim time: none dropped (sam_node.sent)
            return lossless(qos) if sim else qos

        self.pub_effort = self.create_publisher(JointState, 'arm/effort_command', out(COMMAND_QOS),
                                                publisher_class=CountedPublisher)
        self.pub_force = self.create_publisher(WrenchStamped, 'wbc/platform_force', out(FORCE_QOS),
                                               publisher_class=CountedPublisher)
        self.pub_state = self.create_publisher(WbcState, 'wbc/state', out(STATE_QOS), publisher_class=CountedPublisher)
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.pub_description = self.create_publisher(String, '/robot_description', LATCHED_QOS,
                                                     publisher_class=CountedPublisher)
        self.pub_description.publish(String(data=robot_description('reduced')))
        # serialized: the fast path of sam_node.wire
        self.create_subscription(JointState, 'arm/joint_states', self._on_joint_state_raw, SENSOR_QOS, raw=True)
        self.create_subscription(PoseStamped, 'ee/target_pose', self._on_target,
                                 QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE) if sim else COMMAND_QOS)
        self.create_service(Trigger, '~/hold', self._on_hold)
        self._on_js_trigger = p['trigger'] == 'joint_state'
        #: on simulation time (use_sim_time, one step per joint state): every input is taken at the
        #: step its stamp says, so that a run does not depend on the processes' scheduling (below)
        self._sim = bool(self.get_parameter('use_sim_time').value) and self._on_js_trigger
        self._last_force_ns: int | None = None  # stamp of the last platform force sent
        self._ref_stamp_ns = -1  # stamp of the last platform reference received (the start one aside)
        self._have_start = False  # sim time: sam-admittance's start reference has come
        self._pending = False  # sim time: a joint state waits for the answer to the last force
        self._pending_since = 0.0
        self._ref_waits = 0  # ... how many states waited, and how many gave up
        self._ref_wait_timeouts = 0
        self._start_wait = float(p['start_reference_timeout_s'])
        self._join = self._sim  # off after a wait timed out, until a reference comes again
        #: sim time: targets stamped ahead of the state, applied at the first state at or after
        #: their stamp (stamp order); a target that arrives after its stamp is applied at once, counted
        self._targets: list[tuple[int, Any]] = []
        self._late_targets = 0
        #: the EE target stream's velocity, tracked by the controller (target_velocity_feedforward)
        self._target_velocity = TargetVelocity()
        self._state_ns = -1  # stamp of the last joint state stepped on
        self._ref_in = RawInput(PlatformReference, 'position', 'velocity', 'acceleration')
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
        self.add_on_set_parameters_callback(self._on_set_parameters)
        prio = int(p['realtime_priority'])
        make_node_realtime(self, prio)
        self.get_logger().info(
            f'sam-wbc ready: tasks {self.controller.tasks_enabled}, trigger '
            f'{p["trigger"]}, holding the current pose until a target arrives')

    # ------------------------------------------------------------------ parameters
    def _config_from(self, changes: dict[str, Any]) -> WbcConfig:
        values = {n: changes.get(n, self.get_parameter(n).value) for n in GAIN_PARAMETERS}
        # the period advancing the COM target ramp (trigger = joint_state passes the measured dt)
        values['control_period_s'] = 1.0 / float(self._params['rate_hz'])
        return WbcConfig.from_description(self.sam.config, **values)

    def _on_set_parameters(self, params: list[Any]) -> SetParametersResult:
        changes = {p.name: p.value for p in params}
        try:
            node_params = node_values(self, changes)
            if any(n in changes for n in STARTUP_ONLY):
                raise WbcError('rate_hz, trigger, max_replay_s and realtime_priority are read at start-up only')
            config = self._config_from(changes)
        except (WbcError, ValueError, TypeError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        self.controller.reconfigure(config)
        self._js_timeout = float(node_params['joint_state_timeout_s'])
        self._pf_timeout = float(node_params['platform_timeout_s'])
        self._decimation = int(node_params['state_decimation'])
        self._throttle = float(node_params['log_throttle_s'])
        if 'latency_compensation' in changes:
            self._compensate = bool(changes['latency_compensation'])
        self._ref_check.limits = self._reference_limits(node_params)
        self._ramp.speed = float(node_params['target_ramp_speed_mps'])
        self._ramp.angular_speed = float(node_params['target_ramp_angular_speed_rps'])
        return SetParametersResult(successful=True)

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

    #: sim time: longest wall-time wait of a joint state for the answer to the last force [s]
    REFERENCE_WAIT_S = 1.0

    def _accept_joint_state(self, q: np.ndarray, dq: np.ndarray, stamp: tuple[int, int]) -> None:
        self._q, self._dq, self._js_time = q, dq, self._now()
        self._js_stamp = stamp
        if not self._on_js_trigger:
            return
        if self._join and not self._reference_in() and (self._start_wait > 0 or self._last_force_ns is not None):
            # Sim time: sam-admittance answers every force at once (integrated or held); the
            # step waits for that answer, so that it acts on the same reference in every run
            # (the graph is in lockstep: the plant waits for this step meanwhile).
            if not self._pending:
                self._pending, self._pending_since = True, time.monotonic()
                self._ref_waits += 1
            return
        self._control()

    def _reference_in(self) -> bool:
        """Sim time: has the reference answering the last force sent arrived (or is none coming)?"""
        if self._last_force_ns is None:
            # the first step: sam-admittance's start reference (its discovery may come after the
            # first state's; without an admittance the wait gives up after REFERENCE_WAIT_S)
            return self._have_start or self._ref_stamp_ns >= 0
        return self._ref_stamp_ns >= self._last_force_ns

    def _check_pending(self) -> None:
        limit = self.REFERENCE_WAIT_S if self._last_force_ns is not None else self._start_wait
        if self._pending and time.monotonic() - self._pending_since > limit:
            self._ref_wait_timeouts += 1
            self._join = False  # until a reference comes again
            what = ('no start reference on platform/reference' if self._last_force_ns is None else
                    f'no platform/reference answering the force of {self._last_force_ns * 1e-9:.3f} s')
            self.get_logger().error(f'{what} within {limit:g} s (wall time): stepping on without it (is '
                                    'sam-admittance running?)', throttle_duration_sec=self._throttle)
            self._pending = False
            self._control()

    @quiet_after_shutdown
    def _on_reference_raw(self, raw: bytes, info: Any) -> None:
        if not self._reference_writer_ok(info):
            return
        ref = self._ref_in
        v = ref.unpack(raw)
        if v is None:  # the first reference, or another layout (frame_id): rclpy
            msg = ref.deserialize(raw)
            ref.learn(raw, msg)
            self._on_reference(msg)
            return
        x, _, a = ref.spans  # position, velocity, acceleration: contiguous
        sec, nanosec = ref.stamp(v)
        self._use_reference(np.array(v[x.start:a.stop], dtype=float), sec * 1_000_000_000 + nanosec)

    def _reference_writer_ok(self, info: Any) -> bool:
        """The writer check of platform/reference (sam_node.ownership): False while two writers send."""
        w = self._ref_writer
        seen = w.writers_seen
        ok = w.accept(sequence_number(info))
        if not ok:
            self.get_logger().error(f'{w.describe(self._ref_sub.get_publisher_count())}: reference refused, '
                                    'holding the last good one', throttle_duration_sec=self._throttle)
        elif w.writers_seen > seen > 0:
            self.get_logger().warning('platform/reference: a new writer (sam-admittance restarted?); '
                                      'a second one sending would be refused')
        return ok

    def _stamp_clocks(self, stamp_ns: int) -> tuple[int, ...]:
        """The clocks [ns] a reference's stamp may be on: the joint states' stamps (the forces carry
        them, and the references the forces'), the node's clock. Sim time: the state's stamp only
        (the step's time, whatever the scheduling), the node's clock before the first state;
        sam-admittance's start reference is exempt (sam_admittance.stamps)."""
        js = self._js_stamp[0] * 1_000_000_000 + self._js_stamp[1] if self._js_stamp is not None else None
        if self._sim:
            if stamp_ns == admittance_stamps.START_NS:
                return ()
            if js is not None:
                return (js,)
            now = self.get_clock().now().nanoseconds
            return (now,) if now > 0 else ()
        now = self.get_clock().now().nanoseconds
        return (now, js) if self._on_js_trigger and js is not None else (now,)

    def _on_reference(self, msg: PlatformReference) -> None:
        p, v, a = msg.position, msg.velocity, msg.acceleration
        self._use_reference(np.array([p.x, p.y, p.z, v.x, v.y, v.z, a.x, a.y, a.z]),
                            msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)

    def _use_reference(self, stacked: np.ndarray, stamp_ns: int) -> None:
        """A platform reference: ``stacked`` = [x, v, a] (9,), stamped ``stamp_ns``."""
        if not np.all(np.isfinite(stacked)):
            self._reject('platform reference', NonFiniteInputError('platform reference [x, v, a]', stacked))
            return
        x, v, a = stacked[:3].copy(), stacked[3:6].copy(), stacked[6:].copy()
        verdict = self._ref_check.check(x, v, a, stamp_ns, self._stamp_clocks(stamp_ns),
                                        None if self._sim else time.monotonic())
        if not verdict.ok:
            self._reject(f'platform reference ({verdict.reason})', verdict.detail)
            return
        self._x_p, self._v_p, self._a_p, self._pf_time = x, v, a, self._now()
        if stamp_ns == admittance_stamps.START_NS:
            self._have_start = True
        else:
            self._ref_stamp_ns = max(self._ref_stamp_ns, stamp_ns)
        self._predict(stamp_ns, x, v)
        if self._sim:
            self._join = True
            if self._pending and self._reference_in():  # the answer a waiting joint state needs
                self._pending = False
                self._control()

    def _predict(self, stamp_ns: int, x: np.ndarray, v: np.ndarray) -> None:
        """Latency compensation: the reference replayed over the forces sent after its stamp."""
        age = self._reference_age(stamp_ns)
        if age is not None:
            self._ref_age.append(age)
        if not self._compensate or not self.controller.config.com_task_enabled:
            return  # platform locked (winches off): the reference is at rest, nothing to predict
        try:
            pred = self.predictor.reference(stamp_ns, x, v)
        except (AdmittanceError, RiggingError) as exc:
            self._replay_failed += 1
            self.predictor.clear()
            self.get_logger().error(f'admittance replay failed: {exc}: using the reference as is',
                                    throttle_duration_sec=self._throttle)
            return
        self._replayed.append(pred.replayed)
        if not pred.matched:
            self._unmatched += 1
            newest = self.predictor.newest_stamp()
            if newest is not None and stamp_ns < newest:
                oldest = self.predictor.oldest_stamp()
                why = ('older than the replay history' if oldest is not None and stamp_ns < oldest
                       else 'not the stamp of a force sent (admittance holding or restarted, or messages lost)')
                self.get_logger().warning(f'platform reference {why}: used as is, without latency compensation',
                                          throttle_duration_sec=max(self._throttle, 5.0))

    def _reference_age(self, stamp_ns: int) -> float | None:
        """The age [s] of a reference on the node's clock: since the force it answers was sent (its
        stamp, or a held one's, sam_admittance.stamps), else since its stamp if that is on the node's
        clock (a held reference on the wall clock); None when neither is known."""
        now = self.get_clock().now().nanoseconds
        for stamp, sent in reversed(self._sent_at):
            if stamp == stamp_ns or (self._sim and stamp + 1 == stamp_ns):
                return (now - sent) * 1e-9
            if stamp < stamp_ns - 1:
                break
        if abs(now - stamp_ns) * 1e-9 <= max(self._ref_check.limits.stamp_tolerance_s, 1.0):
            return (now - stamp_ns) * 1e-9
        return None

    def _on_target(self, msg: PoseStamped) -> None:
        stamp_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        if self._sim and stamp_ns > self._state_ns:
            # sim time: a target for a later step (a trajectory publishes ahead), applied there
            bisect.insort(self._targets, (stamp_ns, id(msg), msg), key=lambda e: e[:2])
            return
        if self._sim and stamp_ns > 0 and stamp_ns < self._state_ns:
            self._late_targets += 1  # arrived after the step it was for: applied at once
        self._apply_target(msg)

    def _apply_target(self, msg: PoseStamped) -> None:
        try:
            if msg.header.frame_id != TARGET_FRAME:
                raise FrameError(msg.header.frame_id, TARGET_FRAME)
            p, o = msg.pose.position, msg.pose.orientation
            checked = self.controller.check_target([p.x, p.y, p.z], [o.x, o.y, o.z, o.w], self._shoulder)
        except WbcError as exc:
            self._reject('target pose', exc)
            return
        if checked.projected:
            self._projected += 1
            self.get_logger().warning(
                f'target [{p.x:.3f}, {p.y:.3f}, {p.z:.3f}] m is {checked.distance:.3f} m from the shoulder, beyond '
                f'ee_max_reach {self.controller.config.ee_max_reach} m: projected onto the reach sphere',
                throttle_duration_sec=self._throttle)
        stamp = msg.header.stamp
        stamp_s = stamp.sec + stamp.nanosec * 1e-9
        velocity = self._target_velocity.update(stamp_s, checked.position, checked.rotation)
        if self._ramp.engaged:
            self.controller.set_ee_target(checked.position, checked.rotation, velocity)
        else:  # after a start or a hold: approached from the hold pose at a bounded speed (_advance_ramp)
            self._ramp_goal = (checked.position, checked.rotation, velocity)

    def _advance_ramp(self, dt: float) -> None:
        """Before a step: move the tracked EE target toward the latest target (sam_wbc.target_ramp)."""
        if self._ramp_goal is None:
            return
        ramp = self._ramp
        if not ramp.started:
            if not self._hold_latched:
                return  # this step latches the hold pose (the measured EE pose): the approach starts there
            ramp.start(self.controller.ee_task.target_position, self.controller.ee_task.target_rotation)
        position, rotation, velocity = self._ramp_goal
        r = ramp.advance(position, rotation, velocity, dt)
        self.controller.set_ee_target(r.position, r.rotation, r.velocity)
        if r.engaged:
            self._ramp_goal = None

    def _hold_targets(self) -> None:
        """Freeze the EE target at the pose measured at the next step; later targets are approached."""
        self.controller.request_hold()
        self._ramp.hold()
        self._ramp_goal = None
        self._hold_latched = False

    def _on_hold(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self._hold_targets()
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
            self._state_ns = t_ns = self._js_stamp[0] * 1_000_000_000 + self._js_stamp[1]
            while self._targets and self._targets[0][0] <= t_ns:
                self._apply_target(self._targets.pop(0)[2])
        now = self._now()
        # (the targets' stamps are on the ROS clock: the state's time on sim time)
        if self.controller.ee_target_moving and self._target_velocity.expired(
                self._state_ns * 1e-9 if self._sim else self.get_clock().now().nanoseconds * 1e-9):
            self.controller.set_ee_target_velocity(None)  # the target stream stopped: at rest
        age = now - self._js_time
        if age > self._js_timeout:
            self._reason = f'joint states stale ({age:.3f} s > {self._js_timeout} s): gravity-compensation hold'
            self.get_logger().error(self._reason, throttle_duration_sec=self._throttle)
            self._hold_targets()  # on recovery hold where the arm is, never jump back
            self._publish_hold(self.controller.gravity_torque(self._q))
            return
        if not math.isfinite(self._pf_time):
            # The platform state of the model is x_p^des (docs/design.md §7): before the first reference the
            # controller would latch its EE hold pose and COM height on a guessed platform position
            # and see a jump when the real one arrives. Gravity compensation until then.
            self._reason = 'waiting for platform/reference (sam-admittance): gravity-compensation hold'
            self.get_logger().warning(self._reason, throttle_duration_sec=max(self._throttle, 5.0))
            self._publish_hold(self.controller.gravity_torque(self._q))
            return
        x_p, v_p, a_p = self._x_p, self._v_p, self._a_p
        pred = self.predictor.prediction
        if self._compensate and self.controller.config.com_task_enabled and pred is not None and pred.matched:
            # the reference the admittance will publish for the forces in flight (module doc of
            # sam_wbc.latency): the state this step's tau_p acts on, as in one process
            x_p, v_p = pred.position, pred.velocity
        if now - self._pf_time > self._pf_timeout:
            v_p, a_p = np.zeros(3), np.zeros(3)
            self.get_logger().warning(
                'no fresh platform reference on platform/reference: using the last position at rest',
                throttle_duration_sec=max(self._throttle, 5.0))
        want_state = self._steps % self._decimation == 0
        dt = None  # timer: the configured period
        if self._on_js_trigger:
            # the plant's time between the two states (their stamps), not this process's clock
            t_now = self._js_stamp[0] + self._js_stamp[1] * 1e-9 if self._js_stamp else 0.0
            if self._last_step_time is not None:
                dt = min(max(t_now - self._last_step_time, 0.0), 0.1)
            self._last_step_time = t_now
        self._advance_ramp(self.controller.config.control_period_s if dt is None else dt)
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
        self._hold_latched = True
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
        self._last_force_ns = stamp[0] * 1_000_000_000 + stamp[1]
        self._sent_at.append((self._last_force_ns, self.get_clock().now().nanoseconds))
        # every force sent is one step of sam-admittance: the replay needs all of them
        try:
            self.predictor.sent(stamp[0] * 1_000_000_000 + stamp[1], np.asarray(tau_p, dtype=float))
        except (AdmittanceError, RiggingError) as exc:
            self._replay_failed += 1
            self.predictor.clear()
            self.get_logger().error(f'admittance prediction failed: {exc}: using the reference as is',
                                    throttle_duration_sec=self._throttle)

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
                'approaching the target' if self._ramp_goal is not None else 'tracking'
        if self._ref_writer.in_conflict:
            st.level = DiagnosticStatus.ERROR
            st.message = self._ref_writer.describe(self._ref_sub.get_publisher_count())
        values = {'steps': self._steps, 'tasks_enabled': ','.join(self.controller.tasks_enabled)}
        values.update({f'rejected {k}': v for k, v in self._rejected.items()})
        values['projected targets'] = self._projected
        values['references re-anchored'] = self._ref_check.reanchored
        values.update(self._ref_writer.values())
        values['target ramps'] = self._ramp.ramps
        tw = self.controller.ee_target_velocity
        values['target speed [m/s]'] = f'{float(np.linalg.norm(tw[:3])):.4f}'
        values['target angular speed [rad/s]'] = f'{float(np.linalg.norm(tw[3:])):.4f}'
        values['target jumps'] = self._target_velocity.jumps
        ages, replays = self._ref_age, self._replayed
        self._ref_age, self._replayed = [], []
        values['latency_compensation'] = self._compensate
        if ages:
            values['reference age last [ms]'] = f'{ages[-1] * 1e3:.2f}'
            values['reference age max [ms]'] = f'{max(ages) * 1e3:.2f}'
        if replays:
            values['replay length last [steps]'] = replays[-1]
            values['replay length max [steps]'] = max(replays)
        values['references used as is'] = self._unmatched
        values['replay failures'] = self._replay_failed
        if self._sim:  # sim time: the steps that waited for the reference answering the last force
            values.update(reference_waits=self._ref_waits, reference_wait_timeouts=self._ref_wait_timeouts,
                          targets_ahead=len(self._targets), late_targets=self._late_targets)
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
