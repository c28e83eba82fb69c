"""``sam-trajectory``: preprogrammed EE trajectories on ``/sam/ee/target_pose`` (frame ``hook``).

Thin rclpy wrapper around :class:`sam_wbc.trajectory.Trajectory`: waits for the measured EE
pose on ``/sam/wbc/state``, anchors the path on it, then publishes the target at ``rate_hz``
with the time since the anchor (node clock: ``use_sim_time`` gives reproducible bags), logs
progress at every segment, and exits (or, with ``hold_final``, keeps publishing the final pose)
when done. The trajectory parameters are fixed once the node has started.

Topics (QoS in parentheses):

- sub ``wbc/state`` sam_msgs/WbcState (best effort, keep last 1; with ``anchor_at_s``: reliable, depth 50,
  so that the state of the anchor time is never skipped): the measured EE pose to anchor on
- pub ``ee/target_pose`` geometry_msgs/PoseStamped in ``hook`` (reliable, keep last 1)
- pub ``/diagnostics`` diagnostic_msgs/DiagnosticArray

Parameters (name, default: description with the unit in brackets):

- ``shape`` 'lateral': path: one of ['lateral', 'pick_and_place']
- ``timing`` 'minimum_jerk': timing law of every segment: one of ['minimum_jerk', 'sinusoidal']
- ``amplitude_m`` 0.15: lateral displacement, or pick-to-place distance [m], (0, 0.6]
- ``duration_s`` 30.0: duration of one repetition incl. pauses [s]
- ``repetitions`` 1: number of repetitions, [1, 10000]
- ``start_delay_s`` 1.0: hold at the anchor before the first repetition [s]
- ``direction`` [0.0, 1.0, 0.0]: displacement direction in hook (normalised) [-]
- ``symmetric`` False: lateral: go to +amplitude, then -amplitude, then back
- ``lift_m`` 0.1: pick_and_place: descend/lift height [m]
- ``grasp_pause_s`` 1.0: pick_and_place: each grasp/release pause [s]
- ``max_speed_mps`` 0.25: largest allowed EE speed of the path [m/s]
- ``rate_hz`` 100.0: target publication rate [Hz], (0, 1000]
- ``hold_final`` False: when done keep publishing the final pose instead of exiting
- ``anchor_max_error_m`` 0.01: anchor only once sam-wbc tracks within this EE position error [m]
  (wbc/state ee_error), [0, 1]; 0 = anchor on the first state
- ``anchor_timeout_s`` 0.0: give up (exit 1) if wbc/state does not arrive within this time [s]; 0 = wait
  forever
- ``anchor_at_s`` -1.0: anchor on the first settled wbc/state stamped at or after this time [s] of the
  node's clock; -1 = the first settled one received
- ``lead_s`` 0.0: publish each target this long [s] before its time, stamped with its time, in [0, 1];
  sam-wbc on simulation time applies it at the state of that stamp (see below)
- ``workspace_min`` [-0.9, -0.9, -2.25]: lower corner of the EE target box in hook [m] (x, y, z)
- ``workspace_max`` [0.9, 0.9, -1.05]: upper corner of the EE target box in hook [m] (x, y, z); the
  platform bottom is at z = -1.025 at its nominal height
- ``reach_radius_m`` 0.93: EE targets stay within this distance [m] of the arm shoulder (from wbc/state
  platform_position; [0.0, -0.0, -1.3355] m at the nominal platform position; kinematic reach 0.968 m,
  sam-wbc projects targets beyond ee_max_reach onto its reach sphere); 0 disables

Services: none.

Simulation time (``use_sim_time:=true``): the path's time is the anchor state's stamp plus the
samples' times on a grid of ``1 / rate_hz``; each timer tick publishes the grid points up to now
+ ``lead_s``, each stamped with its own time. What is published does not depend on when the
ticks run, and with ``anchor_at_s`` nor on when this node started: two runs send the same
targets with the same stamps (sam-wbc applies each at its stamp, and counts one that came too
late). The first ``lead_s`` of the path is not sent (it lies in the start delay, at the anchor).
"""

from __future__ import annotations

import sys
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sam_node import NAMESPACE
from sam_node.cli import run_node
from sam_node.diagnostics import diagnostic
from sam_node.params import ParamSpec, ParamTable, install_param_validation
from sam_node.sent import CountedPublisher, lossless

from sam_description import load_config
from sam_msgs.msg import WbcState

from .errors import InputRejected, ParameterError
from .pose import Pose
from .workspace import shoulder_offset
from .teleop_node import (
    STATE_QOS,
    STATE_TOPIC,
    TARGET_TOPIC,
    THROTTLE_S,
    anchor_spec,
    build_workspace,
    check_anchor_error,
    pose_stamped,
    state_ee_pose,
    state_settled,
    state_shoulder,
    workspace_specs,
)
from .trajectory import SHAPES, TIMINGS, Trajectory, TrajectoryConfig

#: Resolution of the start-up check of the planned path against the workspace [s].
PLAN_CHECK_STEP_S = 0.01


def trajectory_specs() -> list[ParamSpec]:
    d = TrajectoryConfig()
    return [
        ParamSpec('shape', d.shape, 'str', f'path: one of {list(SHAPES)}'),
        ParamSpec('timing', d.timing, 'str', f'timing law of every segment: one of {list(TIMINGS)}'),
        ParamSpec('amplitude_m', d.amplitude_m, 'float',
                  f'lateral displacement, or pick-to-place distance [m], (0, {d.MAX_AMPLITUDE:g}]'),
        ParamSpec('duration_s', d.duration_s, 'float', 'duration of one repetition incl. pauses [s]'),
        ParamSpec('repetitions', d.repetitions, 'int', 'number of repetitions, [1, 10000]'),
        ParamSpec('start_delay_s', d.start_delay_s, 'float', 'hold at the anchor before the first repetition [s]'),
        ParamSpec('direction', list(d.direction), 'vec3', 'displacement direction in hook (normalised) [-]'),
        ParamSpec('symmetric', d.symmetric, 'bool', 'lateral: go to +amplitude, then -amplitude, then back'),
        ParamSpec('lift_m', d.lift_m, 'float', 'pick_and_place: descend/lift height [m]'),
        ParamSpec('grasp_pause_s', d.grasp_pause_s, 'float', 'pick_and_place: each grasp/release pause [s]'),
        ParamSpec('max_speed_mps', d.max_speed_mps, 'float', 'largest allowed EE speed of the path [m/s]'),
        ParamSpec('rate_hz', 100.0, 'float', 'target publication rate [Hz], (0, 1000]'),
        ParamSpec('hold_final', False, 'bool', 'when done keep publishing the final pose instead of exiting'),
        anchor_spec(),
        ParamSpec('anchor_timeout_s', 0.0, 'float',
                  f'give up (exit 1) if {STATE_TOPIC} does not arrive within this time [s]; 0 = wait forever'),
        ParamSpec('anchor_at_s', -1.0, 'float', f'anchor on the first settled {STATE_TOPIC} stamped at or after '
                  'this time [s] of the node clock; -1 = the first settled one'),
        ParamSpec('lead_s', 0.0, 'float', 'publish each target this long before its time, stamped with its time '
                  '[s], [0, 1]'),
        *workspace_specs(),
    ]


def trajectory_config(v: dict[str, Any]) -> tuple[TrajectoryConfig, Any, dict[str, Any]]:
    """Parameter values -> (TrajectoryConfig, Workspace, node options); raises ParameterError."""
    cfg = TrajectoryConfig(shape=v['shape'], timing=v['timing'], amplitude_m=v['amplitude_m'],
                           duration_s=v['duration_s'], repetitions=v['repetitions'],
                           start_delay_s=v['start_delay_s'], direction=v['direction'], symmetric=v['symmetric'],
                           lift_m=v['lift_m'], grasp_pause_s=v['grasp_pause_s'], max_speed_mps=v['max_speed_mps'])
    # The speed check depends only on the configuration: run it now, not after the anchor.
    Trajectory(cfg, Pose(np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0])))
    if not 0.0 < v['rate_hz'] <= 1000.0:
        raise ParameterError('rate_hz', v['rate_hz'], '(0, 1000] Hz')
    if not 0.0 <= v['anchor_timeout_s'] <= 3600.0:
        raise ParameterError('anchor_timeout_s', v['anchor_timeout_s'], '[0, 3600] s (0 = wait forever)')
    check_anchor_error(v['anchor_max_error_m'])
    if not (v['anchor_at_s'] == -1.0 or 0.0 <= v['anchor_at_s'] <= 1e6):
        raise ParameterError('anchor_at_s', v['anchor_at_s'], 'a time in [0, 1e6] s, or -1 (the first state)')
    if not 0.0 <= v['lead_s'] <= 1.0:
        raise ParameterError('lead_s', v['lead_s'], '[0, 1] s')
    return cfg, build_workspace(v), {k: v[k] for k in ('rate_hz', 'hold_final', 'anchor_timeout_s',
                                                       'anchor_max_error_m', 'anchor_at_s', 'lead_s')}


class TrajectoryNode(Node):
    """Publishes one configured trajectory around the measured EE pose; see the module docstring."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('sam_trajectory', namespace=kwargs.pop('namespace', NAMESPACE), **kwargs)
        self.params = ParamTable(self, trajectory_specs(), ParameterError)
        self.config, self.workspace, opts = trajectory_config(self.params.values())
        self.rate_hz, self.hold_final = opts['rate_hz'], opts['hold_final']
        self.anchor_timeout_s, self.anchor_max_error_m = opts['anchor_timeout_s'], opts['anchor_max_error_m']
        self.anchor_at_s, self.lead_s = opts['anchor_at_s'], opts['lead_s']
        #: simulation time: the path runs on the anchor's stamp and a grid of 1 / rate_hz (module doc)
        self._sim = bool(self.get_parameter('use_sim_time').value)
        self._next = 0  # simulation time: the next grid point to publish
        install_param_validation(self, self.params, trajectory_config, None,
                                 fixed_reason='trajectory parameters are fixed at start-up: restart sam-trajectory')
        self.shoulder_offset = shoulder_offset(load_config())
        self.trajectory: Trajectory | None = None
        self.finished = False
        self.exit_code = 0
        self.published = 0
        self._t0 = 0.0
        self._started_wall = self._now()
        self._where: tuple[int, str] | None = None
        self._last_position: np.ndarray | None = None
        self._last_sample: Any = None
        # targets sent ahead are several in flight: all of them kept until delivered
        qos = QoSProfile(depth=int(self.lead_s * self.rate_hz) + 10, reliability=ReliabilityPolicy.RELIABLE)
        self.pub = self.create_publisher(PoseStamped, TARGET_TOPIC, lossless(qos) if self._sim else qos,
                                         publisher_class=CountedPublisher)  # sim time: none dropped (sam_node.sent)
        self.target_topic = self.pub.topic_name
        self.diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        # anchoring at a given time: every state in order (best effort keep-last-1 may skip the one
        # of the anchor time under load, and the path would anchor on a later pose)
        state_qos = STATE_QOS if self.anchor_at_s < 0.0 else QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
        self.state_topic = self.create_subscription(WbcState, STATE_TOPIC, self._on_state, state_qos).topic_name
        self.create_timer(1.0 / self.rate_hz, self._on_timer)
        self.create_timer(1.0, self._on_diagnostics)
        c = self.config
        self.get_logger().info(
            f'trajectory {c.shape!r} ({c.timing}): amplitude {c.amplitude_m:g} m, {c.duration_s:g} s x '
            f'{c.repetitions}, start delay {c.start_delay_s:g} s; waiting for {self.state_topic} to anchor')

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_state(self, msg: WbcState) -> None:
        try:
            anchor = state_ee_pose(msg)
            # The reach sphere follows the shoulder, which moves with the platform.
            self.workspace = self.workspace.recentred(state_shoulder(msg, self.shoulder_offset))
        except InputRejected as exc:
            self.get_logger().warn(f'ignoring {self.state_topic}: {exc.reason}', throttle_duration_sec=THROTTLE_S)
            return
        if self.trajectory is not None:
            return
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        if self.anchor_at_s >= 0.0 and stamp < self.anchor_at_s:
            return
        unsettled = state_settled(msg, self.anchor_max_error_m)
        if unsettled:
            self.get_logger().info(f'waiting for sam-wbc to settle before anchoring: {unsettled}',
                                   throttle_duration_sec=2.0)
            return
        self.trajectory = tr = Trajectory(self.config, anchor)
        self._t0 = stamp if self._sim else self._now()
        self._next = round(self.lead_s * self.rate_hz) if self._sim else 0
        if self._sim and self._now() > self._t0 + self.lead_s:
            self.get_logger().warning(f'anchored at t = {self._t0:.3f} s while the clock reads {self._now():.3f} s, '
                                      f'more than lead_s = {self.lead_s:g} s later: the first targets come late')
        self._last_position = anchor.position
        self.get_logger().info(
            f'anchored on the measured EE pose {np.round(anchor.position, 4).tolist()} m (hook): '
            f'{len(tr.segments)} segments, {tr.total_s:.2f} s in total, peak speed {tr.peak_speed_mps:.3f} m/s')
        ts = np.arange(0.0, tr.total_s + PLAN_CHECK_STEP_S, PLAN_CHECK_STEP_S)
        outside = [t for t, p in zip(ts, tr.positions(ts)) if not self.workspace.contains(p)]
        if outside:
            p = tr.positions(outside[0])
            self.get_logger().warn(
                f'the planned path leaves the workspace from t = {outside[0]:.2f} s '
                f'({"; ".join(self.workspace.violations(p))}): those targets will be clamped')

    def _on_timer(self) -> None:
        tr = self.trajectory
        if tr is None:
            waited = self._now() - self._started_wall
            if self.anchor_timeout_s > 0.0 and waited > self.anchor_timeout_s:
                self.get_logger().error(f'no valid {self.state_topic} within anchor_timeout_s = '
                                        f'{self.anchor_timeout_s:g} s: giving up')
                self.exit_code, self.finished = 1, True
            else:
                self.get_logger().info(f'waiting for {self.state_topic} (is sam-wbc running?)', throttle_duration_sec=5.0)
            return
        if self.finished:
            return
        if not self._sim:
            self._publish_sample(tr, self._now() - self._t0, self.get_clock().now().to_msg())
            return
        horizon = self._now() + self.lead_s
        while not self.finished and self._t0 + self._next / self.rate_hz <= horizon + 1e-9:
            t = self._next / self.rate_hz
            sec, nanosec = divmod(round((self._t0 + t) * 1e9), 1_000_000_000)
            self._publish_sample(tr, t, Time(sec=sec, nanosec=nanosec))
            self._next += 1

    def _publish_sample(self, tr: Trajectory, t: float, stamp: Time) -> None:
        """The path's sample at ``t`` [s] after the anchor, stamped ``stamp``."""
        s = tr.sample(t)
        self._last_sample = s
        position = self.workspace.clamp(s.pose.position, previous=self._last_position)
        if not np.allclose(position, s.pose.position, atol=1e-12, rtol=0.0):
            self.get_logger().warn(f'target clamped: {"; ".join(self.workspace.violations(s.pose.position))}',
                                   throttle_duration_sec=THROTTLE_S)
        self._last_position = position
        self.pub.publish(pose_stamped(Pose(position, s.pose.orientation), stamp))
        self.published += 1
        where = (s.repetition, s.segment)
        if where != self._where:
            self._where = where
            if s.done:
                self.get_logger().info(
                    f'done: {tr.config.repetitions} repetition(s) in {tr.total_s:.2f} s; '
                    + ('holding the final pose (hold_final)' if self.hold_final else 'exiting'))
                self.finished = not self.hold_final
            elif s.segment == 'start_delay':
                self.get_logger().info(f'holding the anchor for the start delay ({tr.config.start_delay_s:g} s)')
            else:
                self.get_logger().info(f'repetition {s.repetition}/{tr.config.repetitions}: {s.segment} '
                                       f'({100.0 * s.progress:.0f} %)')

    #: at the end, how long the last targets may take to reach the reliable subscribers [s]
    ACK_TIMEOUT_S = 2.0

    def destroy_node(self) -> None:
        # a finished path exits: its last targets reach every reliable subscriber (sam-wbc, a
        # recorder) before the publisher goes, which drops what DDS has not delivered yet
        if self.finished and self.context.ok():
            self.pub.wait_for_all_acked(Duration(seconds=self.ACK_TIMEOUT_S))
        super().destroy_node()

    def _on_diagnostics(self) -> None:
        s = self._last_sample
        msg = 'waiting for the anchor' if s is None else ('done' if s.done else f'{s.segment}')
        self.diag_pub.publish(diagnostic(self, DiagnosticStatus.OK if s is not None else DiagnosticStatus.WARN, msg, {
            'progress': 0.0 if s is None else round(s.progress, 3),
            'repetition': 0 if s is None else s.repetition}))


def main(args: list[str] | None = None) -> int:
    return run_node('sam-trajectory', TrajectoryNode, (), args, __doc__, error_code=2,
                    until=lambda n: n.finished, exit_code=lambda n: n.exit_code)


if __name__ == '__main__':
    sys.exit(main())
