"""``sam-state-publisher``: SAM's frames on ``tf`` and its model on ``robot_description``, from the
measured state (the robot_state_publisher role; a thin node around :mod:`sam_viz.frames`).

Frames: ``world -> hook -> platform -> arm_base -> lwr_link_1..7 -> ee`` and
``platform -> cable_attachment_1..3``. The platform position is rigging FK of the measured cable lengths, the
arm Pinocchio FK of the measured joint positions, the platform's roll and pitch about the hook
the tilt its IMU measures (level without one), all on sam_description's full model. The crane's
swing is not measured on the robot: ``hook`` hangs at rest, ``crane.chain_length`` below the jib
tip ``world``, gravity aligned, as the controller assumes (:mod:`sam_viz.frames`).

Topics (names relative: under the default namespace ``/sam`` they are ``/sam/tf``,
``/sam/tf_static``, ``/sam/robot_description``):

- sub ``arm/joint_states`` sensor_msgs/JointState: ``lwr_joint_1..7`` position [rad]
- sub ``winch/joint_states`` sensor_msgs/JointState: ``winch_1..3`` position = cable length [m]
- sub ``platform/imu`` sensor_msgs/Imu: the platform's orientation in ``world`` (its roll and
  pitch; the yaw is dropped); optional: until it comes, and with ``tilt_from_imu`` false, the
  platform is drawn level
  (all best effort, keep last 1: a viewer wants the newest state only and must never hold back
  the loop's writers, which on simulation time wait for every reliable subscriber; best effort
  matches reliable writers too)
- pub ``tf`` tf2_msgs/TFMessage: the moving transforms (``hook -> platform``, the arm joints), at
  most ``rate_hz``, and only when an input is newer than the last published stamp (reliable, keep
  last 100, as tf2's broadcaster; keep-all on simulation time, as the graph's other writers, so a
  recorder that falls behind loses none and only this node waits for it). Each message is
  stamped with the newest input's stamp: the time of the measurement, on the graph's clock (simulation time under ``use_sim_time``); an
  unstamped input is stamped with the node's clock at its arrival. Nothing is published until
  both joint states have come.
- pub ``tf_static`` tf2_msgs/TFMessage: the fixed transforms (``world -> hook``,
  ``platform -> arm_base``, ``lwr_link_7 -> ee``, the attachment points) in one message, once, stamped with
  the node's clock at start-up (reliable, transient local, keep last 1: a late subscriber gets
  it, as from tf2's static broadcaster)
- pub ``robot_description`` std_msgs/String: the viewer URDF of :mod:`sam_viz.description`
  (reliable, transient local), once
- pub ``/diagnostics`` diagnostic_msgs/DiagnosticArray, 1 Hz: the inputs' ages and rejections,
  ``sent <topic>`` counts; WARN while an input is missing or stale

Why relative names: the ROS multi-robot convention puts everything that belongs to one robot
under its namespace, ``tf`` included (namespaced tf, as tf2's multi-robot users run it): a
second SAM started with ``-r __ns:=/sam2`` publishes ``/sam2/tf`` and does not mix its frames
into the first one's. A viewer of one robot remaps
(``-r /tf:=/sam/tf -r /tf_static:=/sam/tf_static``); to show two robots in one viewer, give each a ``frame_prefix``
and remap both onto one ``/tf``.

Parameters (name, default, unit; fixed at start-up):

- ``rate_hz`` 30.0 Hz: the largest rate of ``tf`` (a viewer's rate, not the control rate), 0.1..1000;
  counted in wall time, on simulation time too
- ``frame_prefix`` "": prefixed to every frame id (``sam2/`` -> ``sam2/world``, ``sam2/hook``, ...)
- ``tilt_from_imu`` true: the platform's roll and pitch from ``platform/imu``; false: drawn level
- ``stale_after_s`` 0.5 s: an input older than this on the node's clock is reported stale
- ``log_throttle_s`` 1.0 s: minimum period of repeated warnings

Bad input: a joint state with missing or repeated names, a wrong number of positions, a NaN or
Inf, cable lengths without a platform position, or an IMU message without a finite unit
orientation is rejected with a throttled error line,
counted on ``/diagnostics`` (``rejected <topic>``), and the last good state is held; no
non-finite transform is ever published. A stale input is reported (log and ``/diagnostics``)
and ``tf`` stops, since nothing newer is known.

Services: none (besides rclpy's parameter services).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import TransformStamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.time import Time
from sam_node import NAMESPACE
from sam_node.cli import quiet_after_shutdown, run_node
from sam_node.diagnostics import diagnostic
from sam_node.params import ParameterError, ParamSpec, ParamTable, install_param_validation
from sam_node.sent import CountedPublisher, lossless
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import String
from tf2_msgs.msg import TFMessage

from .description import viewer_urdf
from .frames import FrameError, Frames, Transforms, tilt_angles
from .inputs import WINCH_NAMES, InputError, positions

ARM_TOPIC = 'arm/joint_states'
WINCH_TOPIC = 'winch/joint_states'
IMU_TOPIC = 'platform/imu'
#: inputs: the newest sample only (module docstring)
INPUT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
#: tf2's dynamic and static broadcasters' profiles
TF_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE)
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)

SPECS = (
    ParamSpec('rate_hz', 30.0, 'float', 'largest rate of tf (a viewer\'s rate)', 'Hz', (0.1, 1000.0), read_only=True),
    ParamSpec('frame_prefix', '', 'str', 'prefixed to every frame id (e.g. sam2/), for robots sharing one viewer',
              read_only=True),
    ParamSpec('tilt_from_imu', True, 'bool', 'the platform roll and pitch from platform/imu; false: drawn level',
              read_only=True),
    ParamSpec('stale_after_s', 0.5, 'float', 'an input older than this on the node clock is reported stale', 's',
              (1e-3, 3600.0), read_only=True),
    ParamSpec('log_throttle_s', 1.0, 'float', 'minimum period of repeated warnings', 's', (0.0, 3600.0),
              read_only=True),
)


class VizParameterError(ParameterError):
    """A parameter of sam-state-publisher is not accepted."""


def check_prefix(prefix: str) -> str:
    """``frame_prefix`` as given, or VizParameterError: a tf frame id has no whitespace and no leading ``/``."""
    if prefix.startswith('/') or any(c.isspace() for c in prefix):
        raise VizParameterError('frame_prefix', prefix, 'a frame id prefix without whitespace or a leading /')
    return prefix


class _Input:
    """The last good sample of one input: values, stamp [ns] (graph clock), arrival [ns] (node clock)."""

    def __init__(self, topic: str) -> None:
        self.topic = topic
        self.values: np.ndarray | None = None
        self.stamp_ns = -1
        self.arrival_ns = -1
        self.rejected = 0
        self.received = 0


class StatePublisherNode(Node):
    """Subscribes the measured joint states, publishes ``tf`` at most at ``rate_hz`` (module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('sam_state_publisher', namespace=NAMESPACE, **kwargs)
        self.params = ParamTable(self, SPECS, VizParameterError)
        v = self.params.values()
        install_param_validation(self, self.params, lambda values: values, None,
                                 fixed_reason='sam-state-publisher parameters are fixed at start-up: restart it')
        self.prefix = check_prefix(v['frame_prefix'])
        self._stale_ns = int(v['stale_after_s'] * 1e9)
        self._throttle = v['log_throttle_s']
        self.frames = Frames()
        self._arm_names = self.frames.config.arm.joint_names
        self.arm, self.winch, self.imu = _Input(ARM_TOPIC), _Input(WINCH_TOPIC), _Input(IMU_TOPIC)
        self._x_p: np.ndarray | None = None  # FK of the last good cable lengths
        self.tilt_from_imu = bool(v['tilt_from_imu'])
        self.tilt = (0.0, 0.0)  # hook roll, pitch [rad] of the last good IMU orientation; level before
        self._published_ns = -1  # stamp of the last tf message
        self.not_published = 0  # frames that could not be computed or were not finite (never published)
        # simulation time: keep-all, as every data writer of the graph (sam_node.sent): a recorder
        # that falls behind gets every tf message, and only this node waits for it
        sim = bool(self.get_parameter('use_sim_time').value)
        self.pub_tf = self.create_publisher(TFMessage, 'tf', lossless(TF_QOS) if sim else TF_QOS,
                                            publisher_class=CountedPublisher)
        self.pub_static = self.create_publisher(TFMessage, 'tf_static', LATCHED_QOS, publisher_class=CountedPublisher)
        self.pub_description = self.create_publisher(String, 'robot_description', LATCHED_QOS,
                                                     publisher_class=CountedPublisher)
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.create_subscription(JointState, ARM_TOPIC, self._on_arm, INPUT_QOS)
        self.create_subscription(JointState, WINCH_TOPIC, self._on_winch, INPUT_QOS)
        if self.tilt_from_imu:
            self.create_subscription(Imu, IMU_TOPIC, self._on_imu, INPUT_QOS)
        self.pub_description.publish(String(data=viewer_urdf(self.frames.config)))
        self.pub_static.publish(self._message(self.frames.static, self.get_clock().now().nanoseconds))
        # the viewer's rate is wall time, on simulation time too (a simulation may run slower or
        # faster than the wall clock; the view refreshes at the rate a screen wants)
        self.create_timer(1.0 / v['rate_hz'], self._tick, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.create_timer(1.0, self._publish_diagnostics)
        self.get_logger().info(f'sam-state-publisher: {self.resolve_topic_name("tf")} at most {v["rate_hz"]:g} Hz '
                               f'from {self.resolve_topic_name(ARM_TOPIC)} and {self.resolve_topic_name(WINCH_TOPIC)}'
                               + (f', frame prefix {self.prefix!r}' if self.prefix else ''))

    # ------------------------------------------------------------------ inputs
    def _take(self, inp: _Input, msg: JointState, expected: tuple[str, ...]) -> np.ndarray | None:
        """The checked positions of ``msg`` or None (rejected: logged throttled, counted, last good kept)."""
        inp.received += 1
        try:
            return positions(msg.name, msg.position, expected)
        except InputError as exc:
            return self._reject(inp, str(exc))

    def _reject(self, inp: _Input, why: str) -> None:
        inp.rejected += 1
        self.get_logger().error(f'rejected {inp.topic}: {why} (the last good state is held)',
                                throttle_duration_sec=self._throttle)

    def _accept(self, inp: _Input, msg: Any, values: np.ndarray) -> None:
        now = self.get_clock().now().nanoseconds
        stamp = Time.from_msg(msg.header.stamp).nanoseconds
        inp.values, inp.arrival_ns, inp.stamp_ns = values, now, stamp if stamp > 0 else now

    @quiet_after_shutdown
    def _on_arm(self, msg: JointState) -> None:
        q = self._take(self.arm, msg, self._arm_names)
        if q is not None:
            self._accept(self.arm, msg, q)

    @quiet_after_shutdown
    def _on_winch(self, msg: JointState) -> None:
        lengths = self._take(self.winch, msg, WINCH_NAMES)
        if lengths is None:
            return
        try:
            x_p = self.frames.platform_position(lengths)
        except FrameError as exc:
            self._reject(self.winch, str(exc))
            return
        self._x_p = x_p
        self._accept(self.winch, msg, lengths)

    @quiet_after_shutdown
    def _on_imu(self, msg: Imu) -> None:
        self.imu.received += 1
        o = msg.orientation
        quat = np.array([o.x, o.y, o.z, o.w])
        if msg.orientation_covariance[0] == -1.0:  # sensor_msgs/Imu: no orientation estimate
            self._reject(self.imu, 'no orientation (orientation_covariance[0] = -1)')
            return
        try:
            tilt = tilt_angles(quat)
        except FrameError as exc:
            self._reject(self.imu, str(exc))
            return
        self.tilt = tilt
        self._accept(self.imu, msg, quat)

    # ------------------------------------------------------------------ outputs
    @quiet_after_shutdown
    def _tick(self) -> None:
        """Publish the frames if an input is newer than the last published stamp."""
        now = self.get_clock().now().nanoseconds
        for inp in (self.arm, self.winch, self.imu):
            if inp.values is not None and now - inp.arrival_ns > self._stale_ns:
                self.get_logger().warning(f'{inp.topic} stale ({(now - inp.arrival_ns) * 1e-9:.2f} s): tf holds '
                                          'the last state', throttle_duration_sec=max(self._throttle, 5.0))
        if self.arm.values is None or self._x_p is None:
            return
        stamp = max(self.arm.stamp_ns, self.winch.stamp_ns, self.imu.stamp_ns)
        if stamp <= self._published_ns:
            return
        try:
            tf = self.frames.dynamic(self._x_p, self.arm.values, self.tilt)
        except FrameError as exc:
            self.not_published += 1
            self.get_logger().error(f'frames not computed: {exc}', throttle_duration_sec=self._throttle)
            return
        if not tf.finite:
            self.not_published += 1
            self.get_logger().error('non-finite frames computed: not published', throttle_duration_sec=self._throttle)
            return
        self._published_ns = stamp
        self.pub_tf.publish(self._message(tf, stamp))

    def _message(self, tf: Transforms, stamp_ns: int) -> TFMessage:
        stamp = Time(nanoseconds=stamp_ns).to_msg()
        out = []
        for k in range(len(tf)):
            t = TransformStamped()
            t.header.stamp = stamp
            t.header.frame_id = self.prefix + tf.parents[k]
            t.child_frame_id = self.prefix + tf.children[k]
            tr, rot = t.transform.translation, t.transform.rotation
            tr.x, tr.y, tr.z = (float(c) for c in tf.translation[k])
            rot.x, rot.y, rot.z, rot.w = (float(c) for c in tf.rotation[k])
            out.append(t)
        return TFMessage(transforms=out)

    def status(self) -> tuple[bytes, str]:
        """(level, message) of ``/diagnostics``: WARN while a joint state is missing or an input is
        stale (the IMU is optional: without it the platform is drawn level, said in the values)."""
        now = self.get_clock().now().nanoseconds
        problems = []
        for inp in (self.arm, self.winch, self.imu):
            if inp.values is None:
                if inp is not self.imu:
                    problems.append(f'waiting for {inp.topic}')
            elif now - inp.arrival_ns > self._stale_ns:
                problems.append(f'{inp.topic} stale ({(now - inp.arrival_ns) * 1e-9:.2f} s)')
        if problems:
            return DiagnosticStatus.WARN, '; '.join(problems)
        return DiagnosticStatus.OK, 'publishing the measured state'

    @quiet_after_shutdown
    def _publish_diagnostics(self) -> None:
        level, message = self.status()
        now = self.get_clock().now().nanoseconds
        values: dict[str, Any] = {}
        for inp in (self.arm, self.winch, self.imu):
            values[f'received {inp.topic}'] = inp.received
            values[f'rejected {inp.topic}'] = inp.rejected
            values[f'age_s {inp.topic}'] = (f'{(now - inp.arrival_ns) * 1e-9:.3f}' if inp.values is not None
                                            else 'none yet')
        values['tilt'] = ('level (tilt_from_imu false)' if not self.tilt_from_imu else
                          f'from {IMU_TOPIC}' if self.imu.values is not None else f'level (no {IMU_TOPIC} yet)')
        values['tilt_deg roll, pitch'] = [round(float(np.degrees(a)), 4) for a in self.tilt]
        values['frames not published'] = self.not_published
        values['frame_prefix'] = self.prefix
        self.pub_diag.publish(diagnostic(self, level, message, values))


def main(args: list[str] | None = None) -> int:
    return run_node('sam-state-publisher', StatePublisherNode, (), args, __doc__)


if __name__ == '__main__':
    raise SystemExit(main())
