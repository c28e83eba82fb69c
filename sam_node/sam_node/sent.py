"""Publishers that count what they send, and the count on ``/diagnostics``.

Every node of the stack creates its data publishers with ``publisher_class=CountedPublisher``
and adds :func:`sent_values` to its ``/diagnostics`` status: one ``sent <topic>`` key per
publisher, the number of messages published so far. A recording is checked against those
counts (sent = recorded) instead of being trusted: DDS numbers each writer's samples 1, 2, 3, ...
(the publication sequence number a subscriber receives with each message, which sam-record
writes into the bag), so the count a node reports is the sequence number of its last message,
and a bag that holds every number from its first message's up to that count lost nothing.

On simulation time the loop's publishers are :func:`lossless`: keep-all history, so a sample
stays in the writer until every reliable subscriber has acknowledged it, and a subscriber that
falls behind (a recorder starved of CPU) gets it repaired instead of losing it. When a writer's
keep-all history is full (5000 samples in Fast DDS), rmw refuses the publish after blocking for
the reliability's max blocking time; :class:`CountedPublisher` then waits for the subscriber and
publishes again, so a slow subscriber slows a simulated run down instead of losing its data. On
the wall clock the publishers keep their keep-last queues: the robot never waits for a
recorder, and what a recorder misses there is counted.

On the wall clock the loop's own consumers of a stream whose newest sample is what counts (a
command, a measurement) subscribe :func:`best_effort`. A best-effort reader matches the
reliable writers (so a fleet's default-QoS subscribers and the recorder still get the reliable
stream) and acknowledges nothing: the reliability protocol's traffic between the writer and it
is gone, and a sample it missed is superseded by the next one anyway.
"""

from __future__ import annotations

import itertools
from typing import Any

import rclpy.logging
from rclpy.publisher import Publisher
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

#: the prefix of a sent count's key in a node's /diagnostics values
SENT_PREFIX = 'sent '
#: topics whose count is not reported (the status itself, the log)
NOT_REPORTED = ('/diagnostics', '/rosout')


def best_effort(depth: int = 1) -> QoSProfile:
    """A wall-clock loop input's subscription: best effort, keep-last ``depth`` (module doc).

    ``depth`` above 1 where every sample is looked at, not only the newest (a consumer that checks
    who writes a topic must see the samples of both writers when two publish at once).
    """
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=ReliabilityPolicy.BEST_EFFORT)


def lossless(qos: QoSProfile | int) -> QoSProfile:
    """``qos`` (a profile, or a keep-last depth) made reliable with keep-all history.

    History is not part of DDS's request/offered matching, so every subscriber that matched the
    keep-last profile matches this one.
    """
    base = QoSProfile(depth=qos) if isinstance(qos, int) else qos
    return QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=max(1, base.depth), reliability=ReliabilityPolicy.RELIABLE,
                      durability=base.durability, deadline=base.deadline, lifespan=base.lifespan,
                      liveliness=base.liveliness, liveliness_lease_duration=base.liveliness_lease_duration)


#: what rmw_fastrtps says when a keep-all writer's history stayed full for its max blocking time
_HISTORY_FULL = 'cannot publish data'


class CountedPublisher(Publisher):
    """A :class:`rclpy.publisher.Publisher` whose ``sent`` is the number of messages it published.

    With keep-all history (:func:`lossless`), a publish that the middleware refuses because the
    history stayed full is retried until a subscriber has taken enough, with a throttled warning
    naming the topic; it gives up only when the process is being stopped.
    """

    #: seconds between two warnings of a publisher waiting for its subscribers
    WAIT_WARNING_S = 5.0

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._counter = itertools.count(1)
        self.sent = 0
        self.waited = 0  #: publishes the middleware refused at least once (history full), then sent
        self._keep_all = self.qos_profile.history == HistoryPolicy.KEEP_ALL

    def publish(self, msg: Any) -> None:
        if self._keep_all:
            self._publish_waiting(msg)
        else:
            super().publish(msg)
        self.sent = next(self._counter)  # itertools.count: one step per call, from any thread

    def _publish_waiting(self, msg: Any) -> None:
        from rclpy._rclpy_pybind11 import RCLError

        from .cli import STOP

        refused = False
        while True:
            try:
                super().publish(msg)
                break
            except RCLError as exc:
                if _HISTORY_FULL not in str(exc) or STOP.is_set():  # a shut-down context says otherwise
                    raise
                if not refused:
                    refused = True
                    self.waited += 1
                rclpy.logging.get_logger('sam_node.sent').warning(
                    f'{self.topic_name}: waiting for a subscriber to take its messages (the keep-all '
                    f'history of this simulated run is full; {self.get_subscription_count()} subscribers)',
                    throttle_duration_sec=self.WAIT_WARNING_S)


def sent_counts(node: Any) -> dict[str, int]:
    """``{topic: messages sent}`` of the node's counted publishers (not /diagnostics, /rosout)."""
    return {p.topic_name: p.sent for p in node.publishers
            if isinstance(p, CountedPublisher) and p.topic_name not in NOT_REPORTED}


def sent_values(node: Any) -> list[Any]:
    """The ``sent <topic>`` KeyValues of :func:`sent_counts`, for a node's /diagnostics status."""
    from diagnostic_msgs.msg import KeyValue

    return [KeyValue(key=SENT_PREFIX + t, value=str(n)) for t, n in sorted(sent_counts(node).items())]


def parse_sent(values: dict[str, str]) -> dict[str, int]:
    """``{topic: sent}`` from a status's values (``{key: value}``)."""
    return {k[len(SENT_PREFIX):]: int(v) for k, v in values.items() if k.startswith(SENT_PREFIX)}
