"""One writer per control topic the simulator subscribes: ``arm/effort_command``, and
``winch/command`` with ``winches:=ideal``.

The policy is :mod:`sam_node.ownership`'s (:class:`~sam_node.ownership.SingleWriter`): a restarted
producer is accepted (logged once); two writers sending is a conflict, during which every message
of the topic is refused until one writer alone has sent for the window (1 s). A refused message is
not latched, so the simulator behaves as it does without input:

- ``arm/effort_command``: the last accepted command goes stale after ``command_timeout_s`` and
  the arm holds (gravity compensation plus the joint impedance around the pose at that moment,
  the LWR's own reaction to a lost controller).
- In ``lockstep`` a conflict stops the run at once with an error naming it (exit code 1; the
  step in progress is not taken). Waiting would not do: the controller only answers new states,
  so while the simulation waits the second writer sends alone, ends the conflict after the
  window and then steps the run with its own commands; and a run driven by two controllers is
  not reproducible anyway. A run without a conflict is unchanged (bit-identical).
- ``winch/command``: the ideal winches keep tracking the last accepted lengths.

A conflict is an ERROR on ``/diagnostics`` with the topic's publisher count, and one log line per
:data:`LOG_PERIOD_S`.
"""

from __future__ import annotations

import time
from typing import Any

from sam_node.ownership import SingleWriter, sequence_number

#: at most one log line per this period per topic [s]
LOG_PERIOD_S = 2.0



class CheckedTopic:
    """The writer check of one subscribed control topic of ``node`` and its reporting."""

    def __init__(self, node: Any, topic: str) -> None:
        self._node = node
        self.writer = SingleWriter(node.resolve_topic_name(topic))
        self.subscription: Any = None  #: set once created: its publisher count goes in the reports
        self._writers_logged = 1
        self._last_log = -float('inf')

    def publishers(self) -> int | None:
        return None if self.subscription is None else self.subscription.get_publisher_count()

    def accept(self, info: Any) -> bool:
        """Whether the message that came with ``info`` (its ``MessageInfo``) may be applied."""
        w = self.writer
        ok = w.accept(sequence_number(info))
        if ok and w.writers_seen > self._writers_logged:
            self._writers_logged = w.writers_seen
            self._node.get_logger().info(f'{w.topic}: a new writer (its producer restarted); accepted')
        elif not ok:
            self._writers_logged = w.writers_seen
            now = time.monotonic()
            if now - self._last_log >= LOG_PERIOD_S:
                self._last_log = now
                self._node.get_logger().error(f'{w.describe(self.publishers())}; {w.refused} message(s) refused')
        return ok

    @property
    def in_conflict(self) -> bool:
        return self.writer.in_conflict

    def status(self) -> str:
        """The conflict for ``/diagnostics`` ('' = none)."""
        return self.writer.describe(self.publishers()) if self.writer.in_conflict else ''

    def values(self) -> dict[str, str]:
        v = self.writer.values()
        v[f'{self.writer.topic} publishers'] = str(self.publishers())
        return v
