"""sam-record's ROS side: which topics to record, the node that finds and subscribes to them, the
taker of their messages.

:class:`TopicSelector` says which topics are recorded; :func:`_make_node` makes the node that polls
the graph for them and subscribes raw, with a QoS adapted to their publishers (``RecorderNode``:
the status line and ``/diagnostics`` too); :class:`_Taker` takes the subscriptions' messages into
the :class:`sam_bags.recorder.Recording` on its taker thread. :mod:`sam_bags.cli.record` is the
command line around them.
"""

from __future__ import annotations

import bisect
import re
import threading
import time
from collections.abc import Callable, Sequence

from sam_node import NAMESPACE
from sam_node.wire import clock_ns

from ..writer import TopicSpec
from ..errors import UnknownTypeError
from ..msgdefs import message_definition
from ..qos import adapted_profile
from ..recorder import Recording

#: The recorder node's namespace unless remapped (``-r __ns:=/sam2``): by default it records every
#: topic under it, the robot's own (``joy`` included); ``/clock`` and ``/diagnostics`` are global
#: (one per ROS domain) and are not recorded by default.
DEFAULT_NAMESPACE = f'/{NAMESPACE}'
DEFAULT_EXTRA_TOPICS: tuple[str, ...] = ()
#: Topics ``-a`` leaves out (rosbag2 does the same for these infrastructure topics).
ALWAYS_EXCLUDED = ('/rosout', '/parameter_events')


class TopicSelector:
    """Which topics to record: an explicit list, or a namespace + extras, or all; regex filters.

    ``namespace`` None: the recorder node's (:meth:`resolve`, ``/sam`` until then). ``clock``: the
    topic the recorder takes as its clock on simulation time (``/clock``, or where it is remapped
    to), never recorded by the namespace default even when it lies under the namespace.
    """

    def __init__(self, topics: Sequence[str] = (), *, all_topics: bool = False, namespace: str | None = None,
                 extra: Sequence[str] = DEFAULT_EXTRA_TOPICS, include_regex: str | None = None,
                 exclude_regex: str | None = None) -> None:
        self.topics = {t if t.startswith('/') else '/' + t for t in topics}
        self.all_topics = all_topics
        self._namespace_given = namespace is not None
        self.namespace = (DEFAULT_NAMESPACE if namespace is None else namespace).rstrip('/')
        self.extra = set(extra)
        self.clock = '/clock'

        self.include = re.compile(include_regex) if include_regex else None
        self.exclude = re.compile(exclude_regex) if exclude_regex else None

    def resolve(self, node_namespace: str, clock_topic: str = '/clock') -> None:
        """The recorder node's namespace (unless one was given) and its clock topic."""
        if not self._namespace_given:
            self.namespace = node_namespace.rstrip('/')
        self.clock = clock_topic

    def __call__(self, name: str) -> bool:
        if self.exclude is not None and self.exclude.search(name):
            return False
        if self.topics:
            return name in self.topics
        if self.include is not None:
            return bool(self.include.search(name))
        if self.all_topics:
            return name not in ALWAYS_EXCLUDED
        return (name.startswith(self.namespace + '/') and name != self.clock) or name in self.extra

    def describe(self) -> str:
        if self.topics:
            return ', '.join(sorted(self.topics))
        if self.include is not None:
            return f'topics matching {self.include.pattern!r}'
        if self.all_topics:
            return 'all topics'
        extra = f' plus {", ".join(sorted(self.extra))}' if self.extra else ''
        return f'every topic under {self.namespace}/{extra}'


class _Taker:
    """Takes the recorded subscriptions' messages; the recording's taker thread calls it (``Recording.pull``).

    The subscriptions are in a :class:`_PolledGroup`, which rclpy's executor never runs: no
    executor wake-up per message (a cycle of rclpy's executor costs several times more than a
    take, and a wake-up per message of a 500 Hz graph is most of a recorder's CPU). The
    middleware's queues hold the messages between two takes: keep-all for a reliable topic (a
    keep-all writer, as the graph's are on simulation time, then waits for the recorder instead
    of dropping), keep-last ``--qos-depth`` for a best-effort one.

    Log times are the receive times the middleware stamps. On simulation time they are the
    ``/clock`` value current at that receipt: ``/clock`` is taken here too (raw, reliable) and
    each message is matched by its receive time against the recent clock messages, so a
    batch's messages keep the simulated time they arrived at, whenever the batch is taken.
    """

    #: clock messages kept to match receive times against (a few batches of a 1 kHz clock)
    CLOCK_HISTORY = 256
    #: see __call__ [ns]: a starved recorder's middleware thread can stamp a message and queue it
    #: milliseconds later; one queued later than this margin, after newer ones were written, is
    #: logged late and counted (sam_bags.recorder)
    MARK_MARGIN_NS = 100_000_000

    def __init__(self, put: Callable[[int, int, int, bytes, int], None],
                 mark: Callable[[int], None] | None = None) -> None:
        self.put = put
        self.mark = mark
        self.peers: list[tuple[int, object]] = []  #: (topic id, subscription), appended by discovery
        self.clock_sub: object | None = None
        self._clock_recv: list[int] = []  #: receive times [ns] of the recent /clock messages, ascending
        self._clock_sim: list[int] = []  #: their simulated times [ns]
        self._trimmed = False  #: older clock messages were dropped from the history
        self._lock = threading.Lock()

    @staticmethod
    def _take_all(sub) -> list[tuple[bytes, dict]]:
        out = []
        handle, msg_type = sub.handle, sub.msg_type
        while True:
            with handle:
                taken = handle.take_message(msg_type, True)
            if taken is None:
                return out
            out.append(taken)

    def _take_clock(self) -> None:
        for data, info in self._take_all(self.clock_sub):
            sim = clock_ns(data)
            recv = info.get('received_timestamp') or time.time_ns()
            if sim is None:
                continue
            i = bisect.bisect_right(self._clock_recv, recv)
            self._clock_recv.insert(i, recv)
            self._clock_sim.insert(i, sim)
        excess = len(self._clock_recv) - self.CLOCK_HISTORY
        if excess > 0:
            del self._clock_recv[:excess], self._clock_sim[:excess]
            self._trimmed = True

    def _sim_at(self, recv: int) -> int:
        """The /clock value current at wall time ``recv`` [ns] (0 before the first clock)."""
        i = bisect.bisect_right(self._clock_recv, recv)
        if i:
            return self._clock_sim[i - 1]
        return self._clock_sim[0] if self._trimmed else 0  # before the first /clock, as a node clock reads

    def now_ns(self) -> int:
        """The last /clock taken [ns] (0 before the first)."""
        return self._clock_sim[-1] if self._clock_sim else 0

    def __call__(self) -> None:
        with self._lock:  # the taker thread, and the final take at stop
            # every message received before this instant is in its subscription's queue by the
            # time the take reaches it (the margin: between the middleware's receive stamp and
            # its queue), so once all are taken, nothing received before it can come any more
            complete = time.time_ns() - self.MARK_MARGIN_NS
            if self.clock_sub is not None:
                self._take_clock()
            put = self.put
            for tid, sub in tuple(self.peers):
                for data, info in self._take_all(sub):
                    recv = info.get('received_timestamp') or time.time_ns()
                    log = self._sim_at(recv) if self.clock_sub is not None else recv
                    put(tid, log, info.get('source_timestamp') or recv, data,
                        info.get('publication_sequence_number') or 0)
            if self.clock_sub is not None:
                self._take_clock()  # what came while the topics were taken, for the next batch
            if self.mark is not None:
                self.mark(self._sim_at(complete) if self.clock_sub is not None else complete)


def _message_lost_event(sub) -> object | None:
    """A handle on the subscription's DDS message-lost event, to poll with ``take_event``
    (rclpy's event callbacks need the executor to run them), or None if the middleware has none."""
    from rclpy.event_handler import QoSSubscriptionEventType, UnsupportedEventTypeError
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

    try:
        with sub.handle:
            return _rclpy.EventHandle(sub.handle, QoSSubscriptionEventType.RCL_SUBSCRIPTION_MESSAGE_LOST)
    except UnsupportedEventTypeError:
        return None


def _make_node(recording: Recording, taker: _Taker, selector: TopicSelector, *, discovery_s: float, depth: int,
               status_s: float, quiet: bool, duration_s: float, out: Callable[[str], None]):
    from rclpy.callback_groups import CallbackGroup
    from rclpy.node import Node
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    from ..ros import message_class, qos_from_dict, qos_to_dict

    class _PolledGroup(CallbackGroup):
        """Entities the executor never runs: the recorded subscriptions (their messages are
        taken by :class:`_Taker`) and their event handlers (rmw_fastrtps waits for a reader's
        events on its status condition, which a message not yet taken keeps raised: the
        executor would spin). A publisher the recording cannot receive is named by
        ``RecorderNode.check_publishers`` instead."""

        def can_execute(self, entity) -> bool:
            return False

        def beginning_execution(self, entity) -> bool:
            return False

        def ending_execution(self, entity) -> None:
            pass

    def _ignore(_data: bytes, _info: dict) -> None:  # never called: the executor does not run the group
        pass

    class RecorderNode(Node):
        """Discovers matching topics and subscribes to them raw; prints the status line."""

        def __init__(self) -> None:
            super().__init__('sam_record', namespace=DEFAULT_NAMESPACE)
            # every topic under this node's namespace (-r __ns:=/sam2 moves it), not its clock
            selector.resolve(self.get_namespace(), self.resolve_topic_name('/clock'))
            self.recording = recording
            self.selector = selector
            self.depth = depth
            self.subscribed: dict[str, object] = {}
            self.skipped: dict[str, str] = {}
            #: the QoS each recorded topic was subscribed with (reliability, durability)
            self.sub_qos: dict[str, tuple[str, str]] = {}
            #: publishers seen offering a QoS the recording cannot receive: (topic, endpoint gid)
            self.incompatible: set[tuple[str, bytes]] = set()
            #: (topic id, DDS message-lost event handle or None where the middleware has none)
            self.lost_events: list[tuple[int, object]] = []
            self._stop_at = time.monotonic() + duration_s if duration_s > 0 else None
            self.done = False
            self.polled = _PolledGroup()
            self.sim_time = bool(self.get_parameter('use_sim_time').value)
            if self.sim_time:
                from rosgraph_msgs.msg import Clock

                from sam_node.cli import detach_time_source

                # /clock is taken with the data (below); rclpy's time source would wake the
                # executor for every /clock message (a step of the simulation), which costs
                # more than recording the step's messages. The node's clock is not read: the
                # /diagnostics stamp is the last /clock taken.
                detach_time_source(self)

                taker.clock_sub = self.create_subscription(
                    Clock, '/clock', _ignore, QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=depth,
                                                         reliability=ReliabilityPolicy.RELIABLE),
                    raw=True, callback_group=self.polled)
            from diagnostic_msgs.msg import DiagnosticArray

            self._diag_type = DiagnosticArray
            self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
            # wall-clock timers whatever the node's clock: on sim time a simulation waiting at t = 0
            # would otherwise hold back the discovery, and the bag would miss its beginning
            from rclpy.clock import Clock, ClockType

            wall = Clock(clock_type=ClockType.STEADY_TIME)
            self.create_timer(discovery_s, self.discover, clock=wall)
            self.create_timer(status_s, self.print_status, clock=wall)
            if self._stop_at is not None:
                self.create_timer(min(0.1, duration_s), self._check_duration, clock=wall)
            self.discover()

        def _check_duration(self) -> None:
            if self._stop_at is not None and time.monotonic() >= self._stop_at:
                self.done = True

        def check_publishers(self) -> None:
            """Name, once, each publisher a recorded topic's subscription cannot receive: one that
            joined later offering best effort to a reliable recording, or volatile to a
            transient-local one (DDS does not match them)."""
            for name, (rel, dur) in self.sub_qos.items():
                for pub in self.get_publishers_info_by_topic(name):
                    q = qos_to_dict(pub.qos_profile)
                    if (rel != 'reliable' or q['reliability'] == 'reliable') and \
                            (dur != 'transient_local' or q['durability'] == 'transient_local'):
                        continue
                    key = (name, bytes(pub.endpoint_gid))
                    if key in self.incompatible:
                        continue
                    self.incompatible.add(key)
                    node = f'{pub.node_namespace.rstrip("/")}/{pub.node_name}'
                    self.get_logger().warning(
                        f'{name}: the publisher of {node} offers {q["reliability"]}, {q["durability"]}; this '
                        f'recording subscribed {rel}, {dur}, so its messages are NOT recorded (restart sam-record '
                        'with every publisher up to adapt to all of them)')

        def discover(self) -> None:
            self.check_publishers()
            for name, types in self.get_topic_names_and_types():
                if name in self.subscribed or name in self.skipped or not self.selector(name):
                    continue
                if len(types) != 1:
                    self.skipped[name] = f'several types on one topic: {types}'
                    self.get_logger().error(f'not recording {name}: {self.skipped[name]}')
                    continue
                pubs = self.get_publishers_info_by_topic(name)
                if not pubs:
                    continue  # only subscribers so far: wait for a publisher to learn its QoS
                msgtype = types[0]
                try:
                    definition = message_definition(msgtype)
                    cls = message_class(msgtype)
                except UnknownTypeError as exc:
                    self.skipped[name] = str(exc)
                    self.get_logger().error(f'not recording {name}: {exc}')
                    continue
                offered = tuple(qos_to_dict(p.qos_profile) for p in pubs)
                adapted = adapted_profile(list(offered), depth=self.depth)
                qos = qos_from_dict(adapted)
                if qos.reliability == ReliabilityPolicy.RELIABLE:
                    # keep-all: a sample this reader has not taken is not acknowledged to a
                    # keep-all writer (the graph on simulation time), which keeps it and waits
                    qos.history = HistoryPolicy.KEEP_ALL
                self.sub_qos[name] = (adapted['reliability'], adapted['durability'])
                sub = self.create_subscription(cls, name, _ignore, qos, raw=True, callback_group=self.polled)
                self.subscribed[name] = sub
                tid = self.recording.add_topic(TopicSpec(name, msgtype, definition, offered),
                                               publishers=sub.get_publisher_count)
                self.lost_events.append((tid, _message_lost_event(sub)))
                taker.peers.append((tid, sub))
                if not quiet:
                    queue = 'keep all' if qos.history == HistoryPolicy.KEEP_ALL else f'depth {qos.depth}'
                    out(f'[sam-record] recording {name} [{msgtype}] ({qos.reliability.name.lower()}, '
                        f'{qos.durability.name.lower()}, {queue})')

        def take_lost_events(self) -> None:
            """Add DDS's message-lost counts (polled: the event handlers of polled subscriptions
            cannot run in the executor) to the recording's per-topic counts."""
            gaps = self.recording.gaps
            for tid, event in self.lost_events:
                if event is not None:
                    with event:
                        status = event.take_event()
                    if status is not None:
                        gaps.dds_lost[tid] = int(status.total_count)

        def print_status(self) -> None:
            self.take_lost_events()
            st = self.recording.status()
            if not quiet:
                out(st.line())
            self.publish_diagnostics(st)
            if self.recording.error is not None:
                self.done = True

        def publish_diagnostics(self, st) -> None:
            """The recorder on ``/diagnostics`` (every status interval): totals, queue, skipped topics."""
            from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

            d = DiagnosticStatus(name='sam_record: bag recorder', hardware_id='sam')
            if self.recording.error is not None:
                d.level, d.message = DiagnosticStatus.ERROR, f'writing failed: {self.recording.error}'
            elif self.skipped:
                d.level, d.message = DiagnosticStatus.WARN, f'not recording {", ".join(sorted(self.skipped))}'
            elif self.incompatible:
                topics = sorted({t for t, _gid in self.incompatible})
                d.level, d.message = DiagnosticStatus.WARN, f'a publisher not received on {", ".join(topics)}'
            elif st.lost:
                topics = sorted(t.name for t in st.topics if t.total_lost)
                d.level, d.message = DiagnosticStatus.WARN, f'{st.lost} messages lost on {", ".join(topics)}'
            else:
                n = len(self.subscribed)
                d.level, d.message = DiagnosticStatus.OK, f'recording {n} topic{"" if n == 1 else "s"}'
            values = {'messages_written': st.written, 'messages_per_s': round(st.rate_hz, 1),
                      'megabytes_written': round(st.bytes_written / 1e6, 3), 'queued': st.queued,
                      'messages_on_disk': st.flushed, 'chunks': st.chunks, 'files': st.files,
                      'topics': len(self.subscribed), 'skipped_topics': len(self.skipped),
                      'incompatible_publishers': len(self.incompatible), 'messages_lost': st.lost,
                      'messages_logged_late': st.late}
            # per topic: what was written, what waits for the writer, what was sent and not received,
            # and the publishers this subscription has matched
            for t in st.topics:
                lost = f'{t.lost}' if t.counted else 'not counted (several publishers)'
                sub = self.subscribed.get(t.name)
                pubs = sub.get_publisher_count() if sub is not None else 0
                values[t.name] = (f'written {t.written}, queued {t.queued}, lost {lost}, dds_lost {t.dds_lost}, '
                                  f'sequence {t.sequence}, publishers {pubs}')
            d.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
            arr = self._diag_type(status=[d])
            if self.sim_time:
                arr.header.stamp.sec, arr.header.stamp.nanosec = divmod(taker.now_ns(), 1_000_000_000)
            else:
                arr.header.stamp = self.get_clock().now().to_msg()
            self.pub_diag.publish(arr)

    return RecorderNode()
