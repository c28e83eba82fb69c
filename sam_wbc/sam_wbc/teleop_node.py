"""``sam-teleop``: ``/sam/joy`` (sensor_msgs/Joy) -> ``/sam/ee/target_pose`` (geometry_msgs/PoseStamped, ``hook``).

Thin rclpy wrapper around :class:`sam_wbc.teleop.Teleop`: parameters -> :class:`TeleopConfig`,
``/sam/wbc/state`` (``ee_pose``) -> anchor and leash, ``/sam/joy`` -> twist, a timer at ``rate_hz``
-> integrate and publish. Also home of the pose and state helpers the trajectory node shares.

Topics (QoS in parentheses):

- sub ``joy`` sensor_msgs/Joy (reliable, depth 10: a deadman release must not be dropped)
- sub ``wbc/state`` sam_msgs/WbcState (best effort, keep last 1): ``ee_pose`` anchors the target,
  ``platform_position`` gives the shoulder for the reach limit
- pub ``ee/target_pose`` geometry_msgs/PoseStamped in ``hook`` (reliable, keep last 1)
- pub ``/diagnostics`` diagnostic_msgs/DiagnosticArray

Parameters (name, default: description with the unit in brackets):

- ``enable_button`` 4: deadman button index: motion only while held
- ``enable_turbo_button`` 5: button index selecting the turbo scales while the enable button is held (-1
  = none)
- ``axis_linear.x`` 1: Joy axis index driving x (-1 = unused)
- ``axis_linear.y`` 0: Joy axis index driving y (-1 = unused)
- ``axis_linear.z`` 4: Joy axis index driving z (-1 = unused)
- ``axis_angular.roll`` -1: Joy axis index driving roll (-1 = unused)
- ``axis_angular.pitch`` -1: Joy axis index driving pitch (-1 = unused)
- ``axis_angular.yaw`` 3: Joy axis index driving yaw (-1 = unused)
- ``scale_linear.x`` 0.05: x speed at full deflection [m/s]
- ``scale_linear.y`` 0.05: y speed at full deflection [m/s]
- ``scale_linear.z`` 0.05: z speed at full deflection [m/s]
- ``scale_linear_turbo.x`` 0.15: x speed at full deflection with turbo [m/s]
- ``scale_linear_turbo.y`` 0.15: y speed at full deflection with turbo [m/s]
- ``scale_linear_turbo.z`` 0.15: z speed at full deflection with turbo [m/s]
- ``scale_angular.roll`` 0.2: roll speed at full deflection [rad/s]
- ``scale_angular.pitch`` 0.2: pitch speed at full deflection [rad/s]
- ``scale_angular.yaw`` 0.2: yaw speed at full deflection [rad/s]
- ``scale_angular_turbo.roll`` 0.5: roll speed at full deflection with turbo [rad/s]
- ``scale_angular_turbo.pitch`` 0.5: pitch speed at full deflection with turbo [rad/s]
- ``scale_angular_turbo.yaw`` 0.5: yaw speed at full deflection with turbo [rad/s]
- ``velocity_frame`` 'hook': frame of the commanded twist: 'hook' or 'ee'
- ``rate_hz`` 50.0: target integration and publication rate [Hz], (0, 1000]
- ``timeout_s`` 0.5: no valid Joy for this long -> hold the target [s]
- ``state_timeout_s`` 1.0: no /sam/wbc/state for this long -> hold the target [s]; 0 disables
- ``max_lead_m`` 0.2: the target stays within this distance of the measured EE [m]; 0 disables
- ``anchor_max_error_m`` 0.01: anchor only once sam-wbc tracks within this EE position error [m]
  (wbc/state ee_error), [0, 1]; 0 = anchor on the first state
- ``workspace_min`` [-0.9, -0.9, -2.25]: lower corner of the EE target box in hook [m] (x, y, z)
- ``workspace_max`` [0.9, 0.9, -1.05]: upper corner of the EE target box in hook [m] (x, y, z); the
  platform bottom is at z = -1.025 at its nominal height
- ``reach_radius_m`` 0.93: EE targets stay within this distance [m] of the arm shoulder (from wbc/state
  platform_position; [0.0, -0.0, -1.3355] m at the nominal platform position; kinematic reach 0.968 m,
  sam-wbc projects targets beyond ee_max_reach onto its reach sphere); 0 disables

- ``anchor_at_s`` -1.0: simulation time (below); -1 = live. Start-up only.
- ``lead_s`` 0.5: with ``anchor_at_s``, targets are published this long before their time [s],
  (0, 1]. Start-up only.

Simulation time (``anchor_at_s`` >= 0 with ``use_sim_time``): every input acts at its stamp, so
that the targets do not depend on when the messages arrive. Joy messages act at their header
stamps (sam-replay ``--restamp`` stamps them with their play time), wbc/state messages
``2 lead_s`` after theirs; the target is anchored on the first settled state stamped at or after
``anchor_at_s`` and then computed on the grid of ``rate_hz`` from the inputs up to each grid
time, ``lead_s`` ahead of the clock and stamped with its time (sam-wbc applies it at that stamp).
So the Joy stream must arrive more than ``lead_s`` ahead (``sam-replay --lead 1.0`` for the
default); an input that comes after its time acts at once and is counted (``late_inputs``).

Services:

- ``~/reanchor`` std_srvs/Trigger: re-anchor the target on the measured EE pose
"""

from __future__ import annotations

import bisect
import sys
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sam_node import NAMESPACE
from sam_node.cli import run_node
from sam_node.diagnostics import diagnostic
from sam_node.params import ParamSpec, ParamTable, install_param_validation
from sam_node.sent import CountedPublisher, lossless
from sensor_msgs.msg import Joy
from std_srvs.srv import Trigger

from sam_description import load_config
from sam_msgs.msg import WbcState

from .errors import InputRejected, ParameterError, TeleopError
from .pose import Pose
from .teleop import ANGULAR_AXES, LINEAR_AXES, Teleop, TeleopConfig
from .workspace import Workspace, arm_reach, shoulder_offset

FRAME = 'hook'
#: Relative names resolve in the namespace (``sam_node.NAMESPACE``, ``-r __ns:=/sam2`` moves them),
#: ``joy`` too: each robot has its own joystick (the ROS ``joy`` node's ``joy``, started in the
#: robot's namespace or remapped to it).
TARGET_TOPIC = 'ee/target_pose'
STATE_TOPIC = 'wbc/state'
JOY_TOPIC = 'joy'
#: Warnings about a repeating bad input are throttled to one per this period [s].
THROTTLE_S = 1.0

#: High-rate state: keep-last 1, best effort (docs/design.md §4); it also matches reliable publishers.
STATE_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
#: The joystick subscription: reliable (a deadman release must not be dropped), depth 10 like ROS ``joy``'s publisher.
JOY_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)


# --------------------------------------------------------------------------------------------
# Shared by the joystick and trajectory nodes: pose messages, the state's anchor, the workspace parameters


def pose_from_msg(msg: Any, *, source: str) -> Pose:
    """geometry_msgs/Pose -> :class:`Pose` (validated: finite, unit quaternion)."""
    p, o = msg.position, msg.orientation
    return Pose.validated([p.x, p.y, p.z], [o.x, o.y, o.z, o.w], source=source)


def pose_stamped(pose: Pose, stamp: Any, frame: str = FRAME) -> PoseStamped:
    out = PoseStamped()
    out.header.stamp = stamp
    out.header.frame_id = frame
    p, q = pose.position, pose.orientation
    out.pose.position.x, out.pose.position.y, out.pose.position.z = (float(x) for x in p)
    (out.pose.orientation.x, out.pose.orientation.y, out.pose.orientation.z,
     out.pose.orientation.w) = (float(x) for x in q)
    return out


def state_ee_pose(msg: WbcState) -> Pose:
    """The measured EE pose of a WbcState, validated (frame ``hook`` or empty)."""
    frame = msg.header.frame_id
    if frame not in ('', FRAME):
        raise InputRejected(STATE_TOPIC, f'frame {frame!r}, expected {FRAME!r}')
    return pose_from_msg(msg.ee_pose, source=f'{STATE_TOPIC} ee_pose')


def state_settled(msg: WbcState, max_error_m: float) -> str:
    """'' if sam-wbc tracks its target within ``max_error_m`` [m] (0 = always), else why not.

    Anchoring on a measured pose in the middle of a transient (sam-wbc just started, the
    platform still moving) would bake the transient into the target.
    """
    if max_error_m <= 0.0:
        return ''
    err = float(np.linalg.norm(np.asarray(msg.ee_error[:3], dtype=float)))
    if not np.isfinite(err):
        return 'non-finite ee_error'
    if err > max_error_m:
        return f'EE position error {1000 * err:.1f} mm > anchor_max_error_m = {1000 * max_error_m:g} mm'
    return ''


def state_shoulder(msg: WbcState, offset: np.ndarray) -> np.ndarray:
    """The arm shoulder [m] (hook) of a WbcState: its ``platform_position`` (x_p) + ``offset``."""
    v = msg.platform_position
    x_p = np.array([v.x, v.y, v.z])
    if not np.all(np.isfinite(x_p)):
        raise InputRejected(STATE_TOPIC, f'non-finite platform_position {x_p.tolist()}')
    return x_p + offset


def workspace_specs() -> list[ParamSpec]:
    """Workspace parameters shared by teleop and trajectory (defaults from sam.yaml's arm)."""
    shoulder, reach = arm_reach(load_config())
    return [
        ParamSpec('workspace_min', [-0.9, -0.9, -2.25], 'vec3',
                  'lower corner of the EE target box in hook [m] (x, y, z)'),
        ParamSpec('workspace_max', [0.9, 0.9, -1.05], 'vec3',
                  'upper corner of the EE target box in hook [m] (x, y, z); the platform bottom is at z = -1.025 '
                  'at its nominal height'),
        # 0.93: just inside sam-wbc's ee_max_reach (0.94 m), so a target this node lets through is
        # one sam-wbc takes as it is (the shoulder used here is one wbc/state old: ~1 cm of margin;
        # beyond ee_max_reach sam-wbc would project it onto its reach sphere).
        ParamSpec('reach_radius_m', 0.93, 'float',
                  f'EE targets stay within this distance [m] of the arm shoulder (from wbc/state '
                  f'platform_position; {np.round(shoulder, 4).tolist()} m at the nominal platform position; '
                  f'kinematic reach {reach:.3f} m, sam-wbc projects targets beyond ee_max_reach onto its reach sphere); 0 disables'),
    ]


def anchor_spec() -> ParamSpec:
    return ParamSpec('anchor_max_error_m', 0.01, 'float',
                     'anchor only once sam-wbc tracks within this EE position error [m] (wbc/state ee_error), '
                     '[0, 1]; 0 = anchor on the first state')


def check_anchor_error(v: float) -> float:
    if not 0.0 <= v <= 1.0:
        raise ParameterError('anchor_max_error_m', v, '[0, 1] m (0 = anchor on the first state)')
    return v


def build_workspace(v: dict[str, Any]) -> Workspace:
    shoulder, reach = arm_reach(load_config())
    if not 0.0 <= v['reach_radius_m'] <= reach:
        raise ParameterError('reach_radius_m', v['reach_radius_m'],
                             f'[0, {reach:.3f}] m (0 disables; {reach:.3f} m is the arm\'s kinematic reach)')
    return Workspace(np.array(v['workspace_min']), np.array(v['workspace_max']), reach_center=shoulder,
                     reach_radius=v['reach_radius_m'])


# --------------------------------------------------------------------------------------------
# The teleop node


def teleop_specs() -> list[ParamSpec]:
    d = TeleopConfig()
    specs = [
        ParamSpec('enable_button', d.enable_button, 'int', 'deadman button index: motion only while held'),
        ParamSpec('enable_turbo_button', d.enable_turbo_button, 'int',
                  'button index selecting the turbo scales while the enable button is held (-1 = none)'),
    ]
    for group, names, unit in (('axis_linear', LINEAR_AXES, 'x/y/z'), ('axis_angular', ANGULAR_AXES, 'roll/pitch/yaw')):
        for n, v in zip(names, getattr(d, group)):
            specs.append(ParamSpec(f'{group}.{n}', v, 'int', f'Joy axis index driving {n} (-1 = unused)'))
    for group, names, unit in (('scale_linear', LINEAR_AXES, 'm/s'), ('scale_linear_turbo', LINEAR_AXES, 'm/s'),
                               ('scale_angular', ANGULAR_AXES, 'rad/s'),
                               ('scale_angular_turbo', ANGULAR_AXES, 'rad/s')):
        for n, v in zip(names, getattr(d, group)):
            turbo = ' with turbo' if group.endswith('turbo') else ''
            specs.append(ParamSpec(f'{group}.{n}', v, 'float', f'{n} speed at full deflection{turbo} [{unit}]'))
    specs += [
        ParamSpec('velocity_frame', d.velocity_frame, 'str', "frame of the commanded twist: 'hook' or 'ee'"),
        ParamSpec('rate_hz', 50.0, 'float', 'target integration and publication rate [Hz], (0, 1000]'),
        ParamSpec('timeout_s', d.timeout_s, 'float', 'no valid Joy for this long -> hold the target [s]'),
        ParamSpec('state_timeout_s', d.state_timeout_s, 'float',
                  'no /sam/wbc/state for this long -> hold the target [s]; 0 disables'),
        ParamSpec('max_lead_m', d.max_lead_m, 'float',
                  'the target stays within this distance of the measured EE [m]; 0 disables'),
        anchor_spec(),
        ParamSpec('anchor_at_s', -1.0, 'float', 'simulation time: integrate on the stamps (module doc) and anchor on '
                  f'the first settled {STATE_TOPIC} stamped at or after this time [s]; -1 = live (the arrival '
                  'times), start-up only'),
        ParamSpec('lead_s', 0.5, 'float', 'with anchor_at_s: publish each target this long before its time [s], '
                  'in (0, 1]; the Joy stream must come further ahead (sam-replay --lead), start-up only'),
        *workspace_specs(),
    ]
    return specs


def teleop_config(v: dict[str, Any]) -> tuple[TeleopConfig, float, float]:
    """Parameter values -> (TeleopConfig, rate_hz, anchor_max_error_m); raises ParameterError."""
    rate = v['rate_hz']
    anchor_error = check_anchor_error(v['anchor_max_error_m'])
    if not 0.0 < rate <= 1000.0:
        raise ParameterError('rate_hz', rate, '(0, 1000] Hz')
    cfg = TeleopConfig(
        enable_button=v['enable_button'], enable_turbo_button=v['enable_turbo_button'],
        axis_linear=tuple(v[f'axis_linear.{n}'] for n in LINEAR_AXES),
        axis_angular=tuple(v[f'axis_angular.{n}'] for n in ANGULAR_AXES),
        scale_linear=tuple(v[f'scale_linear.{n}'] for n in LINEAR_AXES),
        scale_linear_turbo=tuple(v[f'scale_linear_turbo.{n}'] for n in LINEAR_AXES),
        scale_angular=tuple(v[f'scale_angular.{n}'] for n in ANGULAR_AXES),
        scale_angular_turbo=tuple(v[f'scale_angular_turbo.{n}'] for n in ANGULAR_AXES),
        velocity_frame=v['velocity_frame'], timeout_s=v['timeout_s'], state_timeout_s=v['state_timeout_s'],
        max_lead_m=v['max_lead_m'], workspace=build_workspace(v),
        # A late timer tick integrates at most two periods: no jump after a stall.
        max_step_s=min(1.0, 2.0 / rate))
    return cfg, rate, anchor_error


class TeleopNode(Node):
    """Joystick teleoperation of the EE target; see the module docstring and README."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('sam_teleop', namespace=kwargs.pop('namespace', NAMESPACE), **kwargs)
        self.params = ParamTable(self, teleop_specs(), ParameterError)
        config, self.rate_hz, self.anchor_max_error_m = teleop_config(self.params.values())
        self.core = Teleop(config)
        values = self.params.values()
        self.anchor_at_s, self.lead_s = float(values['anchor_at_s']), float(values['lead_s'])
        if not (self.anchor_at_s == -1.0 or 0.0 <= self.anchor_at_s <= 1e6):
            raise ParameterError('anchor_at_s', self.anchor_at_s, 'a time in [0, 1e6] s, or -1 (live)')
        if not 0.0 < self.lead_s <= 1.0:
            raise ParameterError('lead_s', self.lead_s, '(0, 1] s')
        #: simulation time, inputs applied at their stamps (module doc, "Simulation time")
        self.stamped = self.anchor_at_s >= 0.0
        if self.stamped and not self.get_parameter('use_sim_time').value:
            raise ParameterError('anchor_at_s', self.anchor_at_s, '-1 without use_sim_time (a time of the simulation)')
        self._lead_ns = round(self.lead_s * 1e9)
        self._state_delay_ns = 2 * self._lead_ns  # a state is used this long after its stamp
        self._period_ns = round(1e9 / self.rate_hz)
        self._grid_ns: int | None = None  # the next target's time (stamped mode, once anchored)
        self._events: list[tuple[int, int, int, Any]] = []  # (time [ns], kind, seq, message), time order
        self._seq = 0
        self.late_inputs = 0
        self.shoulder_offset = shoulder_offset(load_config())
        self._last_hold = ''
        self._publish_next = False
        self._wbc_holding: bool | None = None
        self.published = 0
        self.rejected_joy = 0
        self.rejected_state = 0

        # reliable, keep-last 10 (the newest target is what counts); stamped mode: up to lead_s of
        # targets in flight, none may be dropped
        depth = int(self.lead_s * self.rate_hz) + 10 if self.stamped else 10
        qos = QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE)
        self.pub = self.create_publisher(PoseStamped, TARGET_TOPIC, lossless(qos) if self.stamped else qos,
                                         publisher_class=CountedPublisher)  # sim time: none dropped (sam_node.sent)
        self.target_topic = self.pub.topic_name
        self.diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        deep = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE)  # stamped mode: none may be lost
        self.create_subscription(Joy, JOY_TOPIC, self._on_joy_stamped if self.stamped else self._on_joy,
                                 deep if self.stamped else JOY_QOS)
        self.state_topic = self.create_subscription(
            WbcState, STATE_TOPIC, self._on_state_stamped if self.stamped else self._on_state,
            deep if self.stamped else STATE_QOS).topic_name
        self.create_service(Trigger, '~/reanchor', self._on_reanchor)
        self.timer = self.create_timer(1.0 / self.rate_hz, self._on_timer_stamped if self.stamped else self._on_timer)
        self.create_timer(1.0, self._on_diagnostics)
        install_param_validation(self, self.params, teleop_config, self._apply, errors=(TeleopError,))
        self.get_logger().info(
            f'teleop: hold button {config.enable_button} to move'
            f'{f", button {config.enable_turbo_button} for turbo" if config.enable_turbo_button >= 0 else ""}; '
            f'linear axes {dict(zip(LINEAR_AXES, config.axis_linear))} at {config.scale_linear} m/s, '
            f'angular axes {dict(zip(ANGULAR_AXES, config.axis_angular))} at {config.scale_angular} rad/s '
            f'({config.velocity_frame} frame); {self.target_topic} at up to {self.rate_hz:g} Hz while moving, '
            f'anchored on {self.state_topic}'
            + (f'; simulation time: inputs at their stamps, anchored at >= {self.anchor_at_s:g} s, targets '
               f'{self.lead_s:g} s ahead' if self.stamped else ''))

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _apply(self, result: tuple[TeleopConfig, float, float], changed: frozenset[str]) -> None:
        config, rate, self.anchor_max_error_m = result
        self.core.reconfigure(config)
        if rate != self.rate_hz:
            self.rate_hz = rate
            self.timer.cancel()
            self.destroy_timer(self.timer)
            self._period_ns = round(1e9 / rate)  # stamped mode: the grid goes on at the new period
            self.timer = self.create_timer(1.0 / rate, self._on_timer_stamped if self.stamped else self._on_timer)

    def _on_joy(self, msg: Joy) -> None:
        self._take_joy(msg, self._now())

    def _take_joy(self, msg: Joy, now: float) -> None:
        """A Joy message acting at ``now`` [s] (its arrival, or on simulation time its stamp)."""
        try:
            cmd = self.core.on_joy(msg.axes, msg.buttons, now)
        except InputRejected as exc:
            self.rejected_joy += 1
            self.get_logger().warn(f'rejected Joy, holding the target: {exc.reason}',
                                   throttle_duration_sec=THROTTLE_S)
            return
        if cmd.clipped:
            self.get_logger().warn(f'Joy axes {list(cmd.clipped)} outside [-1, 1]: clipped',
                                   throttle_duration_sec=THROTTLE_S)

    def _on_state(self, msg: WbcState) -> None:
        self._take_state(msg, self._now())

    def _take_state(self, msg: WbcState, now: float) -> bool:
        """A measured state acting at ``now`` [s]; True if it anchored the target."""
        try:
            pose = state_ee_pose(msg)
            shoulder = state_shoulder(msg, self.shoulder_offset)
        except InputRejected as exc:
            self.rejected_state += 1
            self.get_logger().warn(f'ignoring {self.state_topic}: {exc.reason}', throttle_duration_sec=THROTTLE_S)
            return False
        if not self.core.anchored:
            unsettled = state_settled(msg, self.anchor_max_error_m)
            if unsettled:
                self.get_logger().info(f'waiting for sam-wbc to settle before anchoring: {unsettled}',
                                       throttle_duration_sec=2.0)
                return False
        anchored = self.core.on_measured(pose, now, shoulder)
        if anchored:
            self._publish_next = True
            self.get_logger().info(f'anchored the target on the measured EE pose '
                                   f'{np.round(pose.position, 4).tolist()} m (hook)')
            if not self.core.workspace.contains(pose.position):
                why = '; '.join(self.core.workspace.violations(pose.position))
                self.get_logger().warn(f'the measured EE pose is outside the workspace ({why}): '
                                       f'the target may only move back towards it')
        elif msg.holding and self._wbc_holding is False:
            # sam-wbc just froze its target at the measured pose (~/hold, stale input): start the
            # next motion from there, or the first target after the hold would jump by the lead.
            self.core.reanchor()
            self.get_logger().info('sam-wbc is holding: target re-anchored on the measured EE pose')
        self._wbc_holding = bool(msg.holding)
        return anchored

    def _on_reanchor(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        response.success = self.core.reanchor()
        self._publish_next = response.success
        response.message = ('target moved to the measured EE pose' if response.success
                            else f'no measured EE pose yet (waiting for {self.state_topic})')
        return response

    # -- simulation time: every input at its stamp ------------------------------------------

    def _queue(self, t_ns: int, kind: int, msg: Any) -> None:
        """An input for time ``t_ns``: in time order (states before Joy at equal times), or at once if late."""
        if self._grid_ns is not None and t_ns < self._grid_ns - self._period_ns:
            self.late_inputs += 1  # its time is integrated already: it acts now (counted)
            self.get_logger().warn(f'input stamped {t_ns * 1e-9:.3f} s arrived after its time: applied late '
                                   f'({self.late_inputs} so far; send the Joy stream further ahead)',
                                   throttle_duration_sec=THROTTLE_S)
            t_ns = self._grid_ns - self._period_ns
        self._seq += 1
        bisect.insort(self._events, (t_ns, kind, self._seq, msg))

    def _on_joy_stamped(self, msg: Joy) -> None:
        self._queue(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec, 1, msg)

    def _on_state_stamped(self, msg: WbcState) -> None:
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        if self._grid_ns is None and stamp < self.anchor_at_s * 1e9:
            return  # before the anchor time
        self._queue(stamp + self._state_delay_ns, 0, msg)

    def _apply_event(self, t_ns: int, kind: int, msg: Any) -> None:
        if kind == 1:
            self._take_joy(msg, t_ns * 1e-9)
        elif self._take_state(msg, t_ns * 1e-9):
            self._grid_ns = -(-t_ns // self._period_ns) * self._period_ns  # the first grid time at or after it

    def _on_timer_stamped(self) -> None:
        """Targets on the grid of ``rate_hz`` up to ``lead_s`` ahead of the clock, each from the inputs
        stamped up to its time (states ``2 lead_s`` after theirs), stamped with its time."""
        horizon = self.get_clock().now().nanoseconds + self._lead_ns
        ev = self._events
        while self._grid_ns is None and ev and ev[0][0] <= horizon:
            t, kind, _, msg = ev.pop(0)
            self._apply_event(t, kind, msg)
        while self._grid_ns is not None and self._grid_ns <= horizon:
            g = self._grid_ns
            while ev and ev[0][0] <= g:
                t, kind, _, msg = ev.pop(0)
                self._apply_event(t, kind, msg)
            sec, nanosec = divmod(g, 1_000_000_000)
            self._emit(self.core.step(g * 1e-9), Time(sec=sec, nanosec=nanosec))
            self._grid_ns = g + self._period_ns

    def _on_timer(self) -> None:
        self._emit(self.core.step(self._now()), self.get_clock().now().to_msg())

    def _emit(self, step: Any, stamp: Any) -> None:
        """Log a change of the hold reason and clamps; publish the target while it moves, stamped ``stamp``."""
        if step.hold_reason != self._last_hold:
            # One call site per severity: rclpy refuses a call site whose severity changes.
            if step.hold_reason and (step.target is None or 'Joy message yet' in step.hold_reason):
                self.get_logger().info(f'holding: {step.hold_reason}')
            elif step.hold_reason:
                self.get_logger().warn(f'holding: {step.hold_reason}')
            elif self._last_hold:
                self.get_logger().info('input back: following the joystick')
            self._last_hold = step.hold_reason
        if step.clamped:
            self.get_logger().warn(f'target clamped: {"; ".join(step.clamped)}', throttle_duration_sec=THROTTLE_S)
        # Publish while the target moves (and once when (re-)anchored). A held target is not
        # re-sent: sam-wbc keeps its last target anyway, and re-sending would override its ~/hold.
        if step.target is not None and (step.moving or self._publish_next):
            self._publish_next = False
            self.pub.publish(pose_stamped(step.target, stamp))
            self.published += 1

    def _on_diagnostics(self) -> None:
        hold = self._last_hold
        level = DiagnosticStatus.OK if not hold or 'Joy message yet' in hold else DiagnosticStatus.WARN
        if not self.core.anchored:
            level = DiagnosticStatus.WARN
        t = self.core.target
        self.diag_pub.publish(diagnostic(self, level, hold or 'following the joystick', {
            'anchored': self.core.anchored,
            'target_position_m': None if t is None else np.round(t.position, 4).tolist(),
            'rejected_joy': self.rejected_joy, 'rejected_state': self.rejected_state,
            **({'late_inputs': self.late_inputs, 'inputs_ahead': len(self._events)} if self.stamped else {})}))


def main(args: list[str] | None = None) -> int:
    return run_node('sam-teleop', TeleopNode, (), args, __doc__, error_code=2)


if __name__ == '__main__':
    sys.exit(main())
