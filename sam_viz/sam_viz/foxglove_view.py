"""``sam-foxglove``: a live Foxglove view of SAM with no ROS desktop, a Foxglove WebSocket server
(foxglove-sdk) on 127.0.0.1 (a thin node around :mod:`sam_viz.foxglove_scene`).

Open Foxglove, "Open connection", "Foxglove WebSocket", ``ws://127.0.0.1:8765``, and import the
layout ``sam_viz/layouts/sam_live.json`` (installed to ``share/sam_viz/layouts``; the node logs
where it is; sam_viz/README.md).

Channels (Foxglove topics; names under the node's namespace, ``/sam/...`` by default):

- ``tf`` foxglove.FrameTransforms (protobuf): the transforms of ``tf`` and ``tf_static`` as
  received, the static ones in every message (a viewer that connects late has the whole tree)
- ``robot_description`` JSON ``{"data": urdf}``, schema name std_msgs/msg/String (what the 3D
  panel's URDF layer reads): the model of ``robot_description``, sent again to every new subscriber
- ``foxglove/scene`` foxglove.SceneUpdate (protobuf), frame ``hook``: the three cables from the
  hook A to the attachment points (Rigging FK of the measured cable lengths, the IMU's tilt), the
  hook vertical down to the ground plane, the system COM (FK platform position and measured arm
  joints, sam-analyze's COM), its vertical and its ground projection
- ``foxglove/com`` JSON: the COM in ``hook`` [m] and its offset from the hook vertical [mm]
- ``foxglove/tilt`` JSON: the platform's roll, pitch about A and tilt from ``platform/imu`` [deg]
- ``winch/joint_states``, ``winch/status``, ``wbc/state`` JSON: the ROS topics' fields under
  their own names (wbc/state: the COM, COM target and error, platform position, EE error,
  sigma_min, compute time, holding), so that a plot's message path is the same on a bag

Each channel is sent at most ``rate_hz`` (wall time, on simulation time too), only when its input
is newer than at the last tick, stamped with the input's stamp (the graph's clock; an unstamped
input takes the node's clock when the view takes it). Nothing is encoded for a channel no viewer
subscribes to.

Topics:

- sub ``tf``, ``tf_static`` tf2_msgs/TFMessage, ``robot_description`` std_msgs/String (from
  sam-state-publisher; ``tf`` best effort keep last 1, the latched two reliable transient local)
- sub ``arm/joint_states``, ``winch/joint_states`` sensor_msgs/JointState, ``winch/status``
  sam_msgs/WinchStatus, ``wbc/state`` sam_msgs/WbcState, ``platform/imu`` sensor_msgs/Imu (best
  effort, keep last 1, taken serialized: the loop's writers are never held back, and only the
  newest sample of each is deserialized, once per tick)
- pub ``/diagnostics`` diagnostic_msgs/DiagnosticArray, 1 Hz: inputs received, rejected, their
  age; messages sent per channel; the server's address; WARN while an input is stale

Parameters (name, default, unit; fixed at start-up):

- ``host`` 127.0.0.1: the address the server listens on (an IP address or localhost)
- ``port`` 8765: its TCP port, 0..65535 (0: a free port, logged)
- ``rate_hz`` 25.0 Hz: the largest rate of each channel, 0.1..200
- ``frame_prefix`` "": prefixed to the scene's frame (as sam-state-publisher's)
- ``tilt_from_imu`` true: the scene's platform tilt from ``platform/imu``; false: drawn level
  (``foxglove/tilt`` shows the IMU's either way)
- ``ground_depth_m`` 2.5 m: the drawn ground plane's depth below the hook A, 0.1..100
- ``stale_after_s`` 0.5 s: an input older than this (wall time) is reported stale
- ``log_throttle_s`` 1.0 s: minimum period of repeated warnings

Bad input: a sample with a NaN or an Inf in a number the view uses, a joint state with missing
joints, cable lengths without a platform position, a transform that is not finite, is rejected
with a throttled error line, counted on ``/diagnostics`` (``rejected <topic>``), and the last good
one is held: no viewer ever receives a non-finite number.

Services: none (besides rclpy's parameter services).
"""

from __future__ import annotations

import ipaddress
import threading
import time
from typing import Any

import foxglove
import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from foxglove import Channel
from foxglove.channels import FrameTransformsChannel, SceneUpdateChannel
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from sam_msgs.msg import WbcState, WinchStatus
from sam_node import NAMESPACE
from sam_node.cli import quiet_after_shutdown, run_node
from sam_node.diagnostics import diagnostic
from sam_node.params import ParameterError, ParamSpec, ParamTable, install_param_validation
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import String
from tf2_msgs.msg import TFMessage

from .foxglove_layout import installed_layout
from .foxglove_scene import (
    COM_CHANNEL,
    DESCRIPTION_CHANNEL,
    SCENE_CHANNEL,
    STATUS_CHANNEL,
    TF_CHANNEL,
    TILT_CHANNEL,
    WBC_CHANNEL,
    WINCH_CHANNEL,
    SceneModel,
    Transform,
    ViewInputError,
    com_document,
    encode_json,
    frame_transforms,
    joint_state_document,
    json_schema,
    tilt_document,
    transforms_from,
    wbc_state_document,
    winch_status_document,
)
from .frames import FrameError, tilt_angles
from .inputs import WINCH_NAMES, InputError, positions
from .state_publisher import check_prefix

#: the loop's measured states and the tf stream: the newest sample only, never holding back a writer
INPUT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
#: tf_static and robot_description are published once, latched: only a reliable, transient local
#: reader gets them (their writer is sam-state-publisher, not a loop node)
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)

ARM, WINCH, STATUS, WBC, IMU = 'arm/joint_states', 'winch/joint_states', 'winch/status', 'wbc/state', 'platform/imu'
TF, TF_STATIC, DESCRIPTION = 'tf', 'tf_static', 'robot_description'

SPECS = (
    ParamSpec('host', '127.0.0.1', 'str', 'the address the Foxglove WebSocket server listens on (an IP address '
              'or localhost)', read_only=True),
    ParamSpec('port', 8765, 'int', 'TCP port of the Foxglove WebSocket server (0: a free port, logged)', '',
              (0, 65535), read_only=True),
    ParamSpec('rate_hz', 25.0, 'float', 'largest rate of each Foxglove channel (a viewer\'s rate)', 'Hz',
              (0.1, 200.0), read_only=True),
    ParamSpec('frame_prefix', '', 'str', 'prefixed to the scene frame (as sam-state-publisher\'s frame_prefix)',
              read_only=True),
    ParamSpec('tilt_from_imu', True, 'bool', 'the scene\'s platform tilt from platform/imu; false: level',
              read_only=True),
    ParamSpec('ground_depth_m', 2.5, 'float', 'depth of the drawn ground plane below the hook A', 'm',
              (0.1, 100.0), read_only=True),
    ParamSpec('stale_after_s', 0.5, 'float', 'an input older than this (wall time) is reported stale', 's',
              (1e-3, 3600.0), read_only=True),
    ParamSpec('log_throttle_s', 1.0, 'float', 'minimum period of repeated warnings', 's', (0.0, 3600.0),
              read_only=True),
)


class ViewParameterError(ParameterError):
    """A parameter of sam-foxglove is not accepted."""


class ViewerStartError(RuntimeError):
    """The Foxglove WebSocket server cannot start (the port is taken, the address is not local)."""


def check_host(host: str) -> str:
    """``host`` as given, or ViewParameterError: an IP address or ``localhost``."""
    if host == 'localhost':
        return host
    try:
        ipaddress.ip_address(host)
    except ValueError:
        raise ViewParameterError('host', host, 'an IP address (127.0.0.1, ::1, 0.0.0.0) or localhost') from None
    return host


class _Input:
    """One subscription: its newest serialized sample, counts, and the stamp of the last taken one."""

    def __init__(self, topic: str, msg_type: type) -> None:
        self.topic, self.type = topic, msg_type
        self.raw: bytes | None = None
        self.received = 0
        self.taken = 0  # ``received`` when the last sample was taken
        self.rejected = 0
        self.arrival_ns = -1  # monotonic clock
        self.good = False  # a good sample was taken

    def store(self, data: bytes) -> None:
        """The subscription's callback (the executor's thread): keep the newest serialized sample."""
        self.raw = data
        self.received += 1
        self.arrival_ns = time.monotonic_ns()

    def take(self) -> Any:
        """The newest sample deserialized if it is new since the last call, else None."""
        if self.received == self.taken or self.raw is None:
            return None
        self.taken = self.received
        return deserialize_message(self.raw, self.type)


class _Subscribed:
    """foxglove ServerListener: the channels a viewer has just subscribed to (the server's thread)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._new: set[int] = set()
        self.subscriptions = 0

    def on_subscribe(self, client: Any, channel: Any) -> None:
        with self._lock:
            self._new.add(channel.id)
            self.subscriptions += 1

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        with self._lock:
            self.subscriptions -= 1

    def pop(self) -> set[int]:
        with self._lock:
            out, self._new = self._new, set()
        return out


class FoxgloveViewNode(Node):
    """Takes the measured state, serves it to Foxglove at most at ``rate_hz`` (module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('sam_foxglove', namespace=NAMESPACE, **kwargs)
        self.params = ParamTable(self, SPECS, ViewParameterError)
        v = self.params.values()
        install_param_validation(self, self.params, lambda values: values, None,
                                 fixed_reason='sam-foxglove parameters are fixed at start-up: restart it')
        self.host = check_host(v['host'])
        self.prefix = check_prefix(v['frame_prefix'])
        self.tilt_from_imu = bool(v['tilt_from_imu'])
        self.ground_depth = float(v['ground_depth_m'])
        self._stale_ns = int(v['stale_after_s'] * 1e9)
        self._throttle = v['log_throttle_s']
        self.model = SceneModel()
        self._arm_names = self.model.config.arm.joint_names
        # the last good state
        self.q: np.ndarray | None = None
        self.x_p: np.ndarray | None = None
        self.tilt = (0.0, 0.0)
        self.com: np.ndarray | None = None
        self.stamps: dict[str, int] = {}
        self.tf: dict[str, Transform] = {}
        self.tf_static: dict[str, Transform] = {}
        self.description: str | None = None
        self.sent: dict[str, int] = {}
        self.not_sent = 0  # documents refused at encoding (never sent)

        self.inputs: dict[str, _Input] = {}
        for topic, msg_type, qos in ((ARM, JointState, INPUT_QOS), (WINCH, JointState, INPUT_QOS),
                                     (STATUS, WinchStatus, INPUT_QOS), (WBC, WbcState, INPUT_QOS),
                                     (IMU, Imu, INPUT_QOS), (TF, TFMessage, INPUT_QOS),
                                     (TF_STATIC, TFMessage, LATCHED_QOS), (DESCRIPTION, String, LATCHED_QOS)):
            inp = self.inputs[topic] = _Input(topic, msg_type)
            self.create_subscription(msg_type, topic, inp.store, qos, raw=True)

        # the server, on a foxglove Context of this node's own (two nodes in one process keep apart)
        self.context_fg = foxglove.Context()
        self.listener = _Subscribed()
        ns = self.get_namespace().rstrip('/')
        self.channel_names = {c: f'{ns}/{c}' for c in (TF_CHANNEL, DESCRIPTION_CHANNEL, SCENE_CHANNEL, COM_CHANNEL,
                                                       TILT_CHANNEL, WINCH_CHANNEL, STATUS_CHANNEL, WBC_CHANNEL)}
        self.ch_tf = FrameTransformsChannel(self.channel_names[TF_CHANNEL], context=self.context_fg)
        self.ch_scene = SceneUpdateChannel(self.channel_names[SCENE_CHANNEL], context=self.context_fg)
        self.ch_json = {c: Channel(self.channel_names[c], schema=json_schema(c), message_encoding='json',
                                   context=self.context_fg)
                        for c in (DESCRIPTION_CHANNEL, COM_CHANNEL, TILT_CHANNEL, WINCH_CHANNEL, STATUS_CHANNEL,
                                  WBC_CHANNEL)}
        try:
            self.server = foxglove.start_server(name='sam-foxglove', host=self.host, port=int(v['port']),
                                                context=self.context_fg, server_listener=self.listener)
        except RuntimeError as exc:
            raise ViewerStartError(f'the Foxglove WebSocket server cannot listen on {self.host}:{v["port"]}: '
                                   f'{exc}') from None
        self.port = int(self.server.port)
        self.url = f'ws://{self.host}:{self.port}'
        self.create_timer(1.0 / v['rate_hz'], self._tick, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.create_timer(1.0, self._publish_diagnostics)
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        layout = installed_layout()
        self.get_logger().info(f'sam-foxglove: Foxglove WebSocket server on {self.url}, channels '
                               f'{", ".join(self.channel_names.values())} at most {v["rate_hz"]:g} Hz; '
                               f'layout {layout if layout is not None else "sam_live.json (not installed)"}')

    def destroy_node(self) -> None:
        server = getattr(self, 'server', None)
        if server is not None:
            server.stop()
            self.server = None
        super().destroy_node()

    # ------------------------------------------------------------------ inputs
    def _reject(self, inp: _Input, why: str) -> None:
        inp.rejected += 1
        self.get_logger().error(f'rejected {inp.topic}: {why} (the last good state is held)',
                                throttle_duration_sec=self._throttle)

    def _stamp(self, msg: Any, now_ns: int) -> int:
        s = msg.header.stamp
        ns = int(s.sec) * 1_000_000_000 + int(s.nanosec)
        return ns if ns > 0 else now_ns

    def _take_inputs(self, now_ns: int) -> tuple[set[str], dict[str, Any]]:
        """Check the new sample of every input; the topics with a new good sample, and their documents."""
        new: set[str] = set()
        docs: dict[str, Any] = {}
        for topic, inp in self.inputs.items():
            msg = inp.take()
            if msg is None:
                continue
            try:
                doc = self._check(topic, msg, now_ns)
            except (InputError, FrameError, ViewInputError) as exc:
                self._reject(inp, str(exc))
                continue
            inp.good = True
            new.add(topic)
            if doc is not None:
                docs[topic] = doc
        return new, docs

    def _check(self, topic: str, msg: Any, now_ns: int) -> Any:
        """Take one sample into the state (or raise); the JSON document it makes, if any."""
        if topic == ARM:
            self.q = positions(msg.name, msg.position, self._arm_names)
            self.stamps[ARM] = self._stamp(msg, now_ns)
            return None
        if topic == WINCH:
            lengths = positions(msg.name, msg.position, WINCH_NAMES)
            x_p = self.model.frames.platform_position(lengths)
            stamp = self._stamp(msg, now_ns)
            doc = joint_state_document(msg, stamp)
            self.x_p, self.stamps[WINCH] = x_p, stamp
            return doc
        if topic == IMU:
            o = msg.orientation
            quat = np.array([o.x, o.y, o.z, o.w])
            if msg.orientation_covariance[0] == -1.0:  # sensor_msgs/Imu: no orientation estimate
                raise ViewInputError('no orientation (orientation_covariance[0] = -1)')
            tilt = tilt_angles(quat)
            stamp = self._stamp(msg, now_ns)
            doc = tilt_document(quat, tilt, stamp)
            self.tilt, self.stamps[IMU] = tilt, stamp
            return doc
        if topic == STATUS:
            return winch_status_document(msg, self._stamp(msg, now_ns))
        if topic == WBC:
            return wbc_state_document(msg, self._stamp(msg, now_ns))
        if topic in (TF, TF_STATIC):
            transforms = transforms_from(msg)
            store = self.tf if topic == TF else self.tf_static
            for t in transforms:
                store[t.child] = t
            return None
        if topic == DESCRIPTION:
            self.description = str(msg.data)
            return None
        raise AssertionError(topic)

    # ------------------------------------------------------------------ outputs
    def _send(self, channel: str, doc: dict[str, Any], stamp_ns: int) -> None:
        try:
            data = encode_json(doc)
        except ValueError as exc:  # a non-finite number the checks let through: never sent
            self.not_sent += 1
            self.get_logger().error(f'{channel}: not sent ({exc})', throttle_duration_sec=self._throttle)
            return
        self.ch_json[channel].log(data, log_time=stamp_ns)
        self.sent[channel] = self.sent.get(channel, 0) + 1

    def _count(self, channel: str) -> None:
        self.sent[channel] = self.sent.get(channel, 0) + 1

    @quiet_after_shutdown
    def _tick(self) -> None:
        """Take the newest input samples; send every channel whose input is new (module docstring)."""
        now_ns = self.get_clock().now().nanoseconds
        self._warn_stale()
        new, docs = self._take_inputs(now_ns)
        subscribed = self.listener.pop()
        for topic, channel in ((WINCH, WINCH_CHANNEL), (STATUS, STATUS_CHANNEL), (WBC, WBC_CHANNEL),
                               (IMU, TILT_CHANNEL)):
            if topic in docs and self.ch_json[channel].has_sinks():
                stamp = docs[topic]['header']['stamp']
                self._send(channel, docs[topic], stamp['sec'] * 1_000_000_000 + stamp['nanosec'])
        # the description: when it comes, and again for every new subscriber
        ch = self.ch_json[DESCRIPTION_CHANNEL]
        if self.description is not None and (DESCRIPTION in new or ch.id() in subscribed) and ch.has_sinks():
            self._send(DESCRIPTION_CHANNEL, {'data': self.description}, now_ns)
        # the frames: the dynamic ones as stamped, the static ones again with every message
        if (new & {TF, TF_STATIC} or self.ch_tf.id() in subscribed) and (self.tf or self.tf_static) \
                and self.ch_tf.has_sinks():
            stamp = max((t.stamp_ns for t in self.tf.values()), default=0) or \
                max((t.stamp_ns for t in self.tf_static.values()), default=now_ns)
            self.ch_tf.log(frame_transforms(self.tf.values(), self.tf_static.values(), stamp), log_time=stamp)
            self._count(TF_CHANNEL)
        # the scene and the COM: from the cable lengths, the arm joints and the tilt
        if self.x_p is None or not new & {ARM, WINCH, IMU}:
            return
        want_scene, want_com = self.ch_scene.has_sinks(), self.ch_json[COM_CHANNEL].has_sinks()
        if not (want_scene or want_com):
            return
        stamp = max(self.stamps.get(k, 0) for k in (ARM, WINCH, IMU))
        if self.q is not None and new & {ARM, WINCH}:
            self.com = self.model.com(self.x_p, self.q)
            if want_com:
                com_stamp = max(self.stamps[ARM], self.stamps[WINCH])
                self._send(COM_CHANNEL, com_document(self.com, com_stamp, self.prefix + 'hook'), com_stamp)
        if want_scene:
            try:
                scene = self.model.scene(self.x_p, self.com, self.tilt if self.tilt_from_imu else (0.0, 0.0), stamp,
                                         ground_depth=self.ground_depth, frame_prefix=self.prefix)
            except (FrameError, ViewInputError) as exc:
                self.not_sent += 1
                self.get_logger().error(f'scene not computed: {exc}', throttle_duration_sec=self._throttle)
                return
            self.ch_scene.log(scene, log_time=stamp)
            self._count(SCENE_CHANNEL)

    def _stale(self) -> list[str]:
        """The inputs that came and are older than ``stale_after_s`` (the latched ones never are)."""
        now = time.monotonic_ns()
        return [f'{inp.topic} stale ({(now - inp.arrival_ns) * 1e-9:.2f} s)' for inp in self.inputs.values()
                if inp.good and inp.topic not in (TF_STATIC, DESCRIPTION) and now - inp.arrival_ns > self._stale_ns]

    def _warn_stale(self) -> None:
        for problem in self._stale():
            self.get_logger().warning(f'{problem}: the view holds the last state',
                                      throttle_duration_sec=max(self._throttle, 5.0))

    def status(self) -> tuple[bytes, str]:
        """(level, message) of ``/diagnostics``: WARN while an input that came is stale."""
        problems = self._stale()
        if problems:
            return DiagnosticStatus.WARN, '; '.join(problems)
        return DiagnosticStatus.OK, f'serving {self.url}'

    @quiet_after_shutdown
    def _publish_diagnostics(self) -> None:
        level, message = self.status()
        now = time.monotonic_ns()
        values: dict[str, Any] = {'url': self.url, 'viewer subscriptions': self.listener.subscriptions}
        for inp in self.inputs.values():
            values[f'received {inp.topic}'] = inp.received
            values[f'rejected {inp.topic}'] = inp.rejected
            values[f'age_s {inp.topic}'] = (f'{(now - inp.arrival_ns) * 1e-9:.3f}' if inp.arrival_ns >= 0
                                            else 'none yet')
        for channel, name in self.channel_names.items():
            values[f'sent {name} (foxglove)'] = self.sent.get(channel, 0)
        values['not sent'] = self.not_sent
        self.pub_diag.publish(diagnostic(self, level, message, values))


def main(args: list[str] | None = None) -> int:
    return run_node('sam-foxglove', FoxgloveViewNode, (ViewerStartError,), args, __doc__)


if __name__ == '__main__':
    raise SystemExit(main())
