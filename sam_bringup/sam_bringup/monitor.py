"""The observer of one robot's graph: :class:`Monitor`, an rclpy node in the orchestrating process
(``sam_bringup.graph``, the demo, the system tests, the benchmarks) that keeps the last message of
a few topics, counts them, reads the nodes' ``/diagnostics`` and the recorder's counts, sends EE
targets and calls services, so that a run waits on conditions observed over ROS, not on sleeps.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence
from typing import Any

from sam_node import NAMESPACE
from sam_node.testing import wait_for

#: the namespace of one robot's graph unless told otherwise (sam_node.NAMESPACE, absolute)
DEFAULT_NAMESPACE = f'/{NAMESPACE}'
#: ROS's clock topic, one per domain
CLOCK_TOPIC = '/clock'
#: topics that are global (one per ROS domain), not a robot's
GLOBAL_TOPICS = frozenset({'/clock', '/diagnostics', '/rosout', '/parameter_events'})


class Monitor:
    """An rclpy node in the orchestrating process counting and keeping the last of a few topics.

    It watches one robot: its topics are relative to ``namespace``, and of ``/diagnostics`` (one
    topic for the whole ROS domain) it keeps the statuses of that robot's nodes only
    (:meth:`owns`), so that two graphs in one domain do not read each other's reports.
    """

    #: the loop's topics at the control rate: subscribed only on request (``fast_topics``), each
    #: costs its publisher one more delivery and this process a receive per control cycle; their
    #: newest sample only (``get``; best effort, so not counted by ``n``)
    FAST_TOPICS = ('arm/joint_states', 'platform/reference')

    def __init__(self, namespace: str = DEFAULT_NAMESPACE, *, fast_topics: bool = False) -> None:
        import rclpy
        from rclpy.node import Node
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState

        from sam_msgs.msg import (
            PlatformReference,
            SimGroundTruth,
            WbcState,
            WinchStatus,
        )

        self._rclpy = rclpy
        self.context = rclpy.context.Context()
        rclpy.init(context=self.context)
        self.node = Node('sam_graph_monitor', namespace=namespace, context=self.context)
        self.lock = threading.Lock()
        self.count: dict[str, int] = {}
        self.last: dict[str, Any] = {}
        self.namespace = self.node.get_namespace().rstrip('/')
        # reliable (every publisher here is) and deep: a normally scheduled observer next to a
        # real-time loop is late in bursts, and its counts must be the publishers', not its own
        qos = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE)
        topics = [('wbc/state', WbcState), ('winch/status', WinchStatus), ('winch/joint_states', JointState),
                  ('sim/ground_truth', SimGroundTruth)]
        for topic, typ in topics:
            self.node.create_subscription(typ, topic, lambda m, t=topic: self._on(t, m), qos)
        if fast_topics:
            # the newest sample only, best effort: the loop's reliable writers never resend to this
            # normally scheduled observer (a late reliable reader costs them CPU on the loop's cores)
            latest = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
            for topic, typ in zip(self.FAST_TOPICS, (JointState, PlatformReference), strict=True):
                self.node.create_subscription(typ, topic, lambda m, t=topic: self._on(t, m), latest)
        from diagnostic_msgs.msg import DiagnosticArray

        #: the last /diagnostics status of each name: {'level', 'message', key: value, ...}
        self.diagnostics: dict[str, dict[str, Any]] = {}
        #: the number of the last status of each name received (counted over every status)
        self._received: dict[str, int] = {}
        self._statuses = 0
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics, 50)
        from geometry_msgs.msg import PoseStamped

        self._pose_type = PoseStamped
        # reliable like sam-wbc's subscription: a held target is published once per change
        self._pub_target = self.node.create_publisher(PoseStamped, 'ee/target_pose',
                                                      QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE))
        from sam_node.cli import make_executor

        self.executor = make_executor(self.context)  # the C++ one: this process counts ~1500 messages/s
        self.executor.add_node(self.node)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, name='monitor', daemon=True)
        self._thread.start()

    def _on(self, topic: str, msg: Any) -> None:
        with self.lock:
            self.count[topic] = self.count.get(topic, 0) + 1
            self.last[topic] = msg

    def owns(self, hardware_id: str, values: dict[str, str]) -> bool:
        """Whether a /diagnostics status is one of this robot's nodes': its ``hardware_id`` is a node
        under the namespace (sam_node.diagnostics sets the node's fully qualified name), or the
        topics it names (``sent <topic>`` counts, a recorder's per-topic values: absolute names)
        are under the namespace. A status that names neither is taken as this robot's."""
        if hardware_id.startswith('/'):
            return hardware_id.rsplit('/', 1)[0] == self.namespace
        topics = {k[len('sent '):] if k.startswith('sent /') else k for k in values
                  if k.startswith(('sent /', '/'))} - GLOBAL_TOPICS
        return not topics or any(t.startswith(self.namespace + '/') for t in topics)

    def _on_diagnostics(self, msg: Any) -> None:
        with self.lock:
            for st in msg.status:
                d = {kv.key: kv.value for kv in st.values}
                if not self.owns(st.hardware_id, d):
                    continue
                d.update(level=st.level, message=st.message)
                self.diagnostics[st.name] = d
                self._statuses += 1
                self._received[st.name] = self._statuses

    def diagnostic(self, name: str) -> dict[str, Any] | None:
        """The last /diagnostics status called ``name`` (its values by key, plus level and message)."""
        with self.lock:
            d = self.diagnostics.get(name)
            return dict(d) if d is not None else None

    def sent(self) -> dict[str, int]:
        """``{topic: messages sent}`` from the last /diagnostics of every node (``sent <topic>``
        keys, sam_node.sent); a topic reported by two statuses is an error."""
        return {t: n for t, (n, _name) in self._sent_by().items()}

    def _sent_by(self) -> dict[str, tuple[int, str]]:
        """``{topic: (messages sent, the name of the status reporting it)}`` (:meth:`sent`)."""
        from sam_node.sent import parse_sent

        out: dict[str, tuple[int, str]] = {}
        with self.lock:
            for name, d in self.diagnostics.items():
                for topic, n in parse_sent({k: v for k, v in d.items() if isinstance(v, str)}).items():
                    if topic in out:
                        msg = f'{topic} is reported sent by two nodes (the second: {name})'
                        raise RuntimeError(msg)
                    out[topic] = (n, name)
        return out

    def recorded_sequence(self, topic: str, recorder: str = 'sam_record: bag recorder') -> int:
        """The publisher's number of the last message of ``topic`` sam-record reported receiving."""
        import re

        d = self.diagnostic(recorder) or {}
        m = re.search(r'sequence (\d+)', str(d.get(topic, '')))
        return int(m.group(1)) if m else 0

    def counted_window(self, topics: Sequence[str], timeout: float = 120.0) -> dict[str, int]:
        """The publishers' counts of ``topics`` (``{topic: messages sent}``), from a report newer
        than this call for each, returned once sam-record has received every message counted:
        a bag closed after that must hold all of them (:mod:`sam_bags.completeness`). A topic
        sent once (a transient-local model, ``tf_static``) counts as well: its publisher's next
        report is the newer one."""
        with self.lock:
            seen = dict(self._received)

        def stale_topics() -> list[str]:
            by = self._sent_by()
            with self.lock:
                return [t for t in topics if t not in by or self._received.get(by[t][1], 0) <= seen.get(by[t][1], 0)]
        try:
            wait_for(lambda: not stale_topics(), timeout, interval=0.1)
        except TimeoutError:
            now = self.sent()
            stale = [f'{t} (last counted: {now.get(t, "never")})' for t in stale_topics()]
            sim = self.diagnostic('sam_sim') or {}
            msg = (f'no newer /diagnostics count within {timeout} s of: {", ".join(stale)}; sam-sim last said '
                   f'{sim.get("message")!r} at sim time {sim.get("sim_time_s")} s (waiting for: {sim.get("waiting_for")})')
            raise TimeoutError(msg) from None
        sent = {t: n for t, n in self.sent().items() if t in topics}
        wait_for(lambda: all(self.recorded_sequence(t) >= n for t, n in sent.items()), timeout, interval=0.1,
                 message='sam-record to receive every message counted')
        return sent

    def _spin(self) -> None:
        while not self._stop.is_set() and self.context.ok():
            self.executor.spin_once(timeout_sec=0.05)

    def publish_target(self, position: Any, quaternion_xyzw: Any) -> None:
        """An EE target pose in ``hook`` on ``ee/target_pose`` ([m], unit quaternion x y z w)."""
        m = self._pose_type()
        m.header.frame_id = 'hook'
        m.header.stamp = self.node.get_clock().now().to_msg()
        m.pose.position.x, m.pose.position.y, m.pose.position.z = (float(v) for v in position)
        o = m.pose.orientation
        o.x, o.y, o.z, o.w = (float(v) for v in quaternion_xyzw)
        self._pub_target.publish(m)

    def wait_until_recorded(self, topics: list[str], timeout: float, *, recorder: str = 'sam_record',
                            dead: Callable[[], list[Any]] | None = None, clock_topic: str = CLOCK_TOPIC) -> None:
        """Wait until ``topics`` (relative to the namespace) have publishers, and every topic with a
        publisher under the namespace (what sam-record records by default) has a subscription of
        node ``recorder`` that has matched each of them (as its ``/diagnostics`` reports); the
        graph's ``clock_topic`` is the recorder's clock, not recorded, even under the namespace."""
        import re

        ns = self.namespace
        need = {f'{ns}/{t}' for t in topics}
        node = self.node

        def recorded() -> bool:
            if dead is not None and dead():
                p = dead()[0]
                raise RuntimeError(f'{p.name} exited with {p.proc.returncode}:\n{p.output()[-3000:]}')
            published = {name for name, _ in node.get_topic_names_and_types()
                         if name.startswith(ns + '/') and name != clock_topic and node.count_publishers(name) > 0}
            if not need <= published:
                return False
            if not all(any(i.node_name == recorder and i.node_namespace.rstrip('/') == ns
                               for i in node.get_subscriptions_info_by_topic(name)) for name in published):
                return False
            report = self.diagnostic(f'{recorder}: bag recorder') or {}

            def matched(name: str) -> int:
                m = re.search(r'publishers (\d+)', str(report.get(name, '')))
                return int(m.group(1)) if m else 0
            return all(matched(name) >= node.count_publishers(name) for name in published)

        wait_for(recorded, timeout, interval=0.1,
                 message=f'{recorder} to subscribe to, and match, every publisher of the graph')

    def call_trigger(self, service: str, timeout: float) -> str:
        """Call a std_srvs/Trigger service (relative to the namespace); its message, or RuntimeError."""
        from std_srvs.srv import Trigger

        client = self.node.create_client(Trigger, service)
        try:
            wait_for(lambda: client.service_is_ready(), timeout, interval=0.05, message=f'the service {service}')
            fut = client.call_async(Trigger.Request())
            wait_for(fut.done, timeout, interval=0.05, message=f'the answer of {service}')
            res = fut.result()
            if not res.success:
                raise RuntimeError(f'{service}: {res.message}')
            return res.message
        finally:
            self.node.destroy_client(client)

    def reset(self) -> None:
        """Forget every count and last message (a new run: nothing of the previous graph may count)."""
        with self.lock:
            self.count.clear()
            self.last.clear()
            self.diagnostics.clear()
            self._received.clear()

    def get(self, topic: str) -> Any:
        with self.lock:
            return self.last.get(topic)

    def n(self, topic: str) -> int:
        with self.lock:
            return self.count.get(topic, 0)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self.executor.shutdown()
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.context)


__all__ = ['CLOCK_TOPIC', 'DEFAULT_NAMESPACE', 'GLOBAL_TOPICS', 'Monitor']
