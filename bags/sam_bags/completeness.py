"""Did a bag keep every message its publishers sent? Counted, not inferred.

sam-record writes each message's publication sequence number (its DDS writer's count, 1 for the
first message) into the MCAP ``sequence`` field, and each node of the stack reports on
``/diagnostics`` how many messages it has sent per topic (``sam_node.sent``). Given those
counts at some moment, the bag must hold every number from the first it recorded on that topic
up to the count: that is the window's ``sent``, and what the bag holds of it is ``recorded``.

The bag is read with the ``mcap`` library directly (not this package's reader), so the check
does not trust the code it checks. One publisher per topic is assumed (several publishers'
numbers interleave: :class:`Completeness` then reports the topic as ``ambiguous``).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class Completeness:
    """One topic: the publisher's count against what the bag holds of its numbers."""

    topic: str
    sent_total: int  #: the publisher's count at the check (its last message's number)
    first: int  #: the first number in the bag (0: none)
    recorded: int  #: distinct numbers in the bag from ``first`` to ``sent_total``
    ambiguous: bool = False  #: a number repeated: several publishers (or a restarted one)

    @property
    def sent(self) -> int:
        """Messages sent in the window the bag covers: numbers ``first`` .. ``sent_total``."""
        return self.sent_total - self.first + 1 if self.first else self.sent_total

    @property
    def missing(self) -> int:
        return self.sent - self.recorded

    @property
    def loss_pct(self) -> float:
        return 100.0 * self.missing / self.sent if self.sent > 0 else 0.0

    def line(self) -> str:
        return (f'{self.topic}: sent {self.sent} (numbers {self.first}..{self.sent_total}), recorded {self.recorded}, '
                f'missing {self.missing}' + (' (numbers repeat: several publishers?)' if self.ambiguous else ''))


def sequences(bag_dir: Path, topics: Iterable[str]) -> dict[str, list[int]]:
    """The MCAP ``sequence`` of every message of ``topics``, per topic, in file order."""
    from mcap.reader import make_reader

    want = set(topics)
    out: dict[str, list[int]] = {t: [] for t in want}
    for f in sorted(Path(bag_dir).glob('*.mcap'), key=lambda p: (len(p.stem), p.stem)):
        with f.open('rb') as fh:
            for _schema, channel, message in make_reader(fh).iter_messages(topics=sorted(want), log_time_order=False):
                out[channel.topic].append(message.sequence)
    return out


def completeness(bag_dir: Path, sent: dict[str, int]) -> dict[str, Completeness]:
    """Per topic of ``sent`` (``{topic: the publisher's count}``), what the bag holds of it."""
    seqs = sequences(bag_dir, sent)
    out = {}
    for topic, total in sent.items():
        numbers = [s for s in seqs[topic] if 0 < s <= total]  # (the field is 32-bit: 99 days at 500 Hz)
        first = min(numbers, default=0)
        distinct = set(numbers)
        out[topic] = Completeness(topic, total, first, len(distinct), ambiguous=len(distinct) < len(numbers))
    return out


def loss_pct(report: dict[str, Completeness]) -> float:
    """Messages missing over messages sent, all topics together [%]."""
    sent = sum(c.sent for c in report.values())
    return 100.0 * sum(c.missing for c in report.values()) / sent if sent else 0.0
