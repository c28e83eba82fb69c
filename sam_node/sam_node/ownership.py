"""One writer per control topic: a second publisher that sends is an error state, not an input.

A control topic (``arm/effort_command``, ``winch/command``, ``wbc/platform_force``,
``platform/reference``) has one producer in the graph. A second node publishing on it (a test
script, a replayed bag, a second controller started by mistake) would otherwise have its
messages applied between the real ones: the arm or the cables then follow two controllers at
once.

DDS numbers each writer's samples 1, 2, 3, ... (the publication sequence number every message
arrives with, ``MessageInfo['publication_sequence_number']``); one writer's numbers only grow. A
number that does not is the message of another writer. The policy, per topic:

- **One switch is a new writer**, and is accepted: a producer restarted after a crash starts at
  1 again, and the crashed one sends nothing more (its endpoint lingers in the graph until its
  lease ends, about 20 s with Fast DDS, so the publisher count alone cannot tell a restart from
  an intruder). It is logged once.
- **A second switch within** :attr:`SingleWriter.window_s` is a conflict: two writers are
  sending. Every message is then refused (the consumer holds, as it does when its input goes
  stale) until no switch has happened for ``window_s``: one writer alone has sent for that long.
  The consumer reports the conflict on ``/diagnostics`` (ERROR) with the topic's publisher count.

The check costs a comparison per message; nothing is asked of the middleware. The callback
gets the sequence number from its ``MessageInfo``: subscribe it through :func:`with_message_info`.
"""

from __future__ import annotations

import inspect
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any


@dataclass
class SingleWriter:
    """The writer check of one subscribed control topic (module doc).

    Call :meth:`accept` with each message's publication sequence number; apply the message only
    if it returns True.
    """

    topic: str
    window_s: float = 1.0  #: a second switch within this is a conflict; this long without one ends it
    now: Callable[[], float] = time.monotonic
    last_seq: int = 0  #: the sequence number of the last message accepted or refused
    writers_seen: int = 0  #: writers seen so far (the first one and every switch)
    conflicts: int = 0  #: conflicts entered
    refused: int = 0  #: messages refused during conflicts
    _last_switch: float = field(default=-1e18, repr=False)
    _in_conflict: bool = field(default=False, repr=False)

    def accept(self, seq: int | None) -> bool:
        """Whether the message numbered ``seq`` (None: unknown, accepted) may be applied."""
        if seq is None:
            return not self.in_conflict
        t = self.now()
        if self.writers_seen == 0:
            self.writers_seen = 1
        elif seq <= self.last_seq:  # not the writer of the last message
            self.writers_seen += 1
            if t - self._last_switch < self.window_s and not self._in_conflict:
                self._in_conflict = True
                self.conflicts += 1
            self._last_switch = t
        self.last_seq = seq
        if self._in_conflict and t - self._last_switch >= self.window_s:
            self._in_conflict = False
        if self._in_conflict:
            self.refused += 1
            return False
        return True

    @property
    def in_conflict(self) -> bool:
        """Two writers are sending (the conflict ends ``window_s`` after the last switch)."""
        if self._in_conflict and self.now() - self._last_switch >= self.window_s:
            self._in_conflict = False
        return self._in_conflict

    @property
    def restarted(self) -> bool:
        """The last message came from a writer other than the first one (a restart, or a conflict)."""
        return self.writers_seen > 1

    def describe(self, publishers: int | None = None) -> str:
        """One line for the log and ``/diagnostics``."""
        pubs = '' if publishers is None else f' ({publishers} publishers in the graph)'
        if self.in_conflict:
            return (f'{self.topic}: two writers are sending{pubs}; holding until one alone has sent for '
                    f'{self.window_s:g} s')
        return f'{self.topic}: one writer{pubs}'

    def values(self) -> dict[str, str]:
        """``/diagnostics`` values, keyed by the topic."""
        return {f'{self.topic} writer conflict': str(self.in_conflict).lower(),
                f'{self.topic} writer conflicts': str(self.conflicts),
                f'{self.topic} writers seen': str(self.writers_seen),
                f'{self.topic} refused (conflict)': str(self.refused)}


def sequence_number(info: Any) -> int | None:
    """The publication sequence number of a subscription callback's ``MessageInfo`` (a dict)."""
    try:
        seq = info['publication_sequence_number']
    except (KeyError, TypeError):
        return None
    return int(seq) if seq is not None else None


def with_message_info(callback: Callable[[Any, Any], Any]) -> Callable[..., Any]:
    """``callback(message, info)`` as a subscription callback that gets the ``MessageInfo`` under
    every executor.

    rclpy passes the ``MessageInfo`` (a raw subscription's too) to a callback whose signature
    takes two arguments. Its Python executors then call it with two; rclpy 7.1's C++
    ``EventsExecutor``, which the nodes spin in (``sam_node.cli.make_executor``), with one tuple
    ``(message, info)``, which a plain two-argument function refuses (a ``SystemError`` out of
    ``spin_once`` that ends the process). This declares the signature rclpy inspects and takes
    both calls.
    """

    def call(*args: Any) -> Any:
        return callback(*args[0]) if len(args) == 1 else callback(*args)

    two = inspect.Parameter.POSITIONAL_ONLY
    call.__signature__ = inspect.Signature([inspect.Parameter('message', two),  # type: ignore[attr-defined]
                                            inspect.Parameter('info', two)])
    return call
