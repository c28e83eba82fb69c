"""Publishers that count what they send, and the count on ``/diagnostics``.

Every node of the stack creates its data publishers with ``publisher_class=CountedPublisher``
and adds :func:`sent_values` to its ``/diagnostics`` status: one ``sent <topic>`` key per
publisher, the number of messages published so far. A recording is checked against those
counts (sent = recorded) instead of being trusted: DDS numbers each writer's samples 1, 2, 3, ...
(the publication sequence number a subscriber receives with each message, which sam-record
writes into the bag), so the count a node reports is the sequence number of its last message,
and a bag that holds every number from its first message's up to that count lost nothing.
"""

from __future__ import annotations

import itertools
from typing import Any

from rclpy.publisher import Publisher

#: the prefix of a sent count's key in a node's /diagnostics values
SENT_PREFIX = 'sent '
#: topics whose count is not reported (the status itself, the log)
NOT_REPORTED = ('/diagnostics', '/rosout')


class CountedPublisher(Publisher):
    """A :class:`rclpy.publisher.Publisher` whose ``sent`` is the number of messages it published."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._counter = itertools.count(1)
        self.sent = 0

    def publish(self, msg: Any) -> None:
        super().publish(msg)
        self.sent = next(self._counter)  # itertools.count: one step per call, from any thread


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
