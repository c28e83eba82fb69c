"""What ``sam-record`` runs beside rclpy: a queue, a taker and a writer thread (no rclpy here).

Messages reach the queue as ``(topic id, log time, send time, bytes, sequence)`` through
:meth:`Recording.put` (one ``deque.append``, any thread). With a ``pull`` function
(``sam-record`` passes one that takes everything waiting in its subscriptions, so that the
middleware's queues hold the messages between two wake-ups instead of waking a thread per
message) a taker thread calls it every ``poll_interval_s``. The writer thread wakes as often,
drains the queue in batches into a :class:`~sam_bags.writer.BagWriter`, closes chunks on size and
age, and is the only thread touching the file; taking and writing run side by side, so a
chunk written to disk never holds up the taking. Nothing is dropped: the queue is unbounded
and :meth:`Recording.stop` pulls and writes every remaining message before closing.

What the middleware did not deliver is counted, not guessed: each message carries its
publisher's sequence number (DDS numbers a writer's samples 1, 2, 3, ...), so a gap is a message
that was sent and not received (a subscription queue that overflowed, a sample DDS dropped).
:class:`SequenceGaps` counts them per topic; the number is written with each message (the MCAP
``sequence`` field, so any reader can find the gaps) and in ``metadata.yaml``'s custom data.
"""

from __future__ import annotations

import collections
import heapq
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from .layout import LOSSES_KEY, TopicLoss, format_losses
from .writer import BagWriter, TopicSpec

#: Most messages written per lock acquisition (bounds how long add_topic can wait).
BATCH = 2000
#: Without :meth:`Recording.mark` (messages put by hand), they are held this long (in log time)
#: to be written in time order [ns].
REORDER_NS = 100_000_000
#: The topic id of a :meth:`Recording.mark` in the queue.
MARK = -1


class SequenceGaps:
    """Messages lost per topic, from the gaps in their publishers' sequence numbers.

    A topic's numbers come from its publisher's DDS writer, 1 for its first message. A step
    over ``n`` numbers is ``n - 1`` messages sent and never received. A step back is a new
    writer (a publisher that was restarted), not a loss. With several publishers on a topic
    the numbers interleave and a step says nothing: the topic is then marked not counted
    (``publishers`` tells, asked on a step only, as a second writer is matched before its
    first message arrives) and stays so. Numbers before a topic's first message received are
    not counted: they were sent before the subscription matched, or lost, and nothing tells which.
    """

    def __init__(self) -> None:
        self.last: list[int] = []  #: per topic, the last sequence number seen
        self.lost: list[int] = []
        self.counted: list[bool] = []
        self.dds_lost: list[int] = []
        self._publishers: list[Callable[[], int] | None] = []

    def add_topic(self, publishers: Callable[[], int] | None = None) -> None:
        self.last.append(0)
        self.lost.append(0)
        self.counted.append(True)
        self.dds_lost.append(0)
        self._publishers.append(publishers)

    def see(self, tid: int, seq: int) -> None:
        """One message of topic ``tid`` with its publisher's sequence number (0: unknown)."""
        last = self.last[tid]
        self.last[tid] = seq
        if not seq or not last or seq == last + 1 or not self.counted[tid]:
            return
        count = self._publishers[tid]
        if count is not None and count() > 1:
            self.counted[tid] = False
            self.lost[tid] = 0  # what was counted so far may be the other writer's numbers
        elif seq > last:
            self.lost[tid] += seq - last - 1

    def report(self, names: list[str]) -> dict[str, TopicLoss]:
        return {n: TopicLoss(self.lost[i], self.dds_lost[i], self.counted[i]) for i, n in enumerate(names)}


@dataclass(frozen=True)
class TopicStatus:
    name: str
    received: int
    written: int
    rate_hz: float  #: received messages per second over the last status interval
    lost: int = 0  #: sent and not received (gaps in the publisher's sequence numbers)
    counted: bool = True  #: False: several publishers, ``lost`` not countable
    dds_lost: int = 0  #: DDS's own message-lost count
    sequence: int = 0  #: the publisher's number of the last message received (0: none or unknown)

    @property
    def queued(self) -> int:
        return self.received - self.written

    @property
    def total_lost(self) -> int:
        """Sent and not received (see :attr:`sam_bags.layout.TopicLoss.total`)."""
        return TopicLoss(self.lost, self.dds_lost, self.counted).total


@dataclass(frozen=True)
class Status:
    """A snapshot for the live status line."""

    elapsed_s: float
    received: int
    written: int
    bytes_written: int
    rate_hz: float
    topics: tuple[TopicStatus, ...]
    chunks: int
    files: int
    flushed: int  #: messages in closed chunks (safe from a kill -9)
    late: int = 0  #: messages that came after newer ones were written: logged at the newest log time

    @property
    def queued(self) -> int:
        return self.received - self.written

    @property
    def lost(self) -> int:
        return sum(t.total_lost for t in self.topics)

    def line(self, *, max_topics: int = 8) -> str:
        """One status line: totals, then per topic ``name count (rate)``; losses first, always shown."""
        mb = self.bytes_written / 1e6
        head = (f'[sam-record] {self.elapsed_s:7.1f} s | {self.written} msgs ({self.rate_hz:.0f}/s) | '
                f'{mb:.2f} MB | queue {self.queued} | on disk {self.flushed} in {self.chunks} chunks')
        if self.lost:
            head += f' | LOST {self.lost}'
        if self.late:
            head += f' | {self.late} logged late'

        def one(t: TopicStatus) -> str:
            s = f'{t.name} {t.written} ({t.rate_hz:.0f}/s)'
            if t.queued > BATCH:
                s += f' queue {t.queued}'
            if t.total_lost:
                s += f' LOST {t.total_lost}'
            return s

        shown = sorted(self.topics, key=lambda t: -t.total_lost)[:max_topics] if self.lost \
            else self.topics[:max_topics]
        tops = ' | '.join(one(t) for t in shown)
        more = f' | +{len(self.topics) - max_topics} topics' if len(self.topics) > max_topics else ''
        return f'{head} || {tops}{more}' if tops else head


class Recording:
    """Owns a BagWriter and the writer thread. ``put`` may be called from any thread.

    The writer thread wakes every ``poll_interval_s`` and writes everything queued since (a
    wake-up per message would cost more CPU, thread switch and GIL hand-over, than the
    writing); the taker thread, with ``pull``, calls it as often.
    """

    def __init__(self, writer: BagWriter, *, poll_interval_s: float = 0.01,
                 pull: Callable[[], object] | None = None) -> None:
        if not poll_interval_s > 0:
            msg = f'poll_interval_s must be > 0, got {poll_interval_s}'
            raise ValueError(msg)
        self.writer = writer
        self.pull = pull
        self._queue: collections.deque[tuple[int, int, int, bytes, int]] = collections.deque()
        self._heap: list[tuple[int, int, tuple[int, int, int, bytes, int]]] = []
        self.gaps = SequenceGaps()
        self._seq = 0
        self._newest = 0
        self._mark = -1  #: the highest Recording.mark (-1: none; then REORDER_NS applies)
        self._written = 0  #: the newest log time written [ns]
        self.late = 0  #: messages whose log time was raised to it (see _drain)
        self._arrival = 0.0  # monotonic time of the last message taken from the queue
        self._lock = threading.Lock()
        self._received: list[int] = []
        self._poll = poll_interval_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name='sam-record-writer', daemon=True)
        self._taker = threading.Thread(target=self._take, name='sam-record-taker', daemon=True)
        self._t0 = time.monotonic()
        self._last: tuple[float, list[int]] = (self._t0, [])
        self._error: BaseException | None = None
        self._started = False
        self._stopped = False

    # ------------------------------------------------------------------ producer side
    def add_topic(self, spec: TopicSpec, *, publishers: Callable[[], int] | None = None) -> int:
        """Register a topic in the bag (before its first ``put``); return its id.

        ``publishers`` returns how many publishers the topic has now (see :class:`SequenceGaps`).
        """
        with self._lock:
            tid = self.writer.add_topic(spec)
            self.gaps.add_topic(publishers)
            self._received.append(0)
        return tid

    def put(self, tid: int, log_time: int, publish_time: int, data: bytes, sequence: int = 0) -> None:
        """Queue one serialized message (times in ns; ``sequence``: its publisher's sequence
        number, 0 if unknown). Call it from one thread (the taker): the gap count is not locked."""
        self._received[tid] += 1
        self.gaps.see(tid, sequence)
        self._queue.append((tid, log_time, publish_time, data, sequence))

    def mark(self, log_time: int) -> None:
        """Every message with a log time below ``log_time`` has been put (the taker, after a take
        of every subscription): those up to it can be written, any still to come is not older."""
        self._queue.append((MARK, log_time, 0, b'', 0))

    def losses(self) -> dict[str, TopicLoss]:
        """Messages lost so far, per topic."""
        return self.gaps.report([t.name for t in self.writer.topics])

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> Recording:
        self._started = True
        self._thread.start()
        if self.pull is not None:
            self._taker.start()
        return self

    def stop(self, timeout: float = 60.0) -> None:
        """Write everything queued, close the bag (summary + metadata.yaml)."""
        if self._stopped:
            return
        self._stopped = True
        if self._started:
            self._stop.set()
            if self._taker.is_alive():
                self._taker.join(timeout)
            self._thread.join(timeout)
        if self.pull is not None and self._error is None:
            try:
                self.pull()  # what arrived since the thread's last wake-up
            except Exception as exc:  # noqa: BLE001 - the bag is closed all the same, then this is raised
                self._error = exc
        with self._lock:
            while self._queue:
                self._drain()
            self._drain(flush=True)
            self.writer.custom_data[LOSSES_KEY] = format_losses(self.losses())
            self.writer.close()
        if self._error is not None:
            raise self._error

    @property
    def error(self) -> BaseException | None:
        """The exception that stopped the writer thread, if any (e.g. disk full)."""
        return self._error

    def _drain(self, *, flush: bool = False) -> None:
        """Move queued messages through the reorder buffer into the bag, oldest first.

        Messages of different topics come out of log-time order (each take goes through the
        topics one after the other, and a late take finds older messages). They are held in a
        heap and written in log-time order once a :meth:`mark` says nothing older can come (or,
        without marks, once they are ``REORDER_NS`` older than the newest): the file (and a
        split boundary) is in log-time order, as readers that go file by file expect. One that
        comes after newer ones were written anyway is logged at the newest log time (:attr:`late`).
        """
        q, heap = self._queue, self._heap
        n = 0
        while q and n < BATCH:
            item = q.popleft()
            if item[0] == MARK:
                self._mark = max(self._mark, item[1])
                continue
            self._seq += 1
            heapq.heappush(heap, (item[1], self._seq, item))
            self._newest = max(self._newest, item[1])
            n += 1
        if self._mark >= 0:  # a taker marks what is complete: nothing older than it can come
            while heap and (flush or heap[0][0] <= self._mark):
                self._write(heapq.heappop(heap)[2])
            return
        now = time.monotonic()
        if n:
            self._arrival = now
        # once the stream pauses for a horizon there is nothing left to reorder against
        flush = flush or now - self._arrival > REORDER_NS * 1e-9
        horizon = self._newest - REORDER_NS
        while heap and (flush or heap[0][0] <= horizon):
            self._write(heapq.heappop(heap)[2])

    def _write(self, item: tuple[int, int, int, bytes, int]) -> None:
        tid, log_time, pub_time, data, seq = item
        if log_time < self._written:
            # it came after the mark (or the horizon) let newer messages out: a middleware thread
            # the machine starved stamped it long before it queued it. Logged at the newest log
            # time written (the time the recording logged it), so that the file stays in order.
            self.late += 1
            log_time = self._written
        self._written = log_time
        self.writer.write(tid, log_time, data, pub_time, seq)

    def _run(self) -> None:
        try:
            while not self._stop.wait(self._poll):
                while True:
                    with self._lock:  # released between batches so add_topic never waits long
                        self._drain()
                    if not self._queue:
                        break
                with self._lock:
                    self.writer.poll()
        except BaseException as exc:  # noqa: BLE001 - reported by stop() and the status line
            self._error = exc

    def _take(self) -> None:
        try:
            while not self._stop.wait(self._poll):
                self.pull()  # type: ignore[misc]
        except BaseException as exc:  # noqa: BLE001 - reported by stop() and the status line
            self._error = exc

    # ------------------------------------------------------------------ status
    def status(self) -> Status:
        now = time.monotonic()
        with self._lock:
            received = list(self._received)
            written = list(self.writer.counts)
            names = [t.name for t in self.writer.topics]
            nbytes, chunks, files = self.writer.bytes_written, self.writer.chunks_closed, len(self.writer.files)
            flushed = self.writer.messages_flushed
            g = self.gaps
            lost, counted, dds_lost, seqs = list(g.lost), list(g.counted), list(g.dds_lost), list(g.last)
        t_last, last = self._last
        dt = max(now - t_last, 1e-9)
        rates = [(r - (last[i] if i < len(last) else 0)) / dt for i, r in enumerate(received)]
        self._last = (now, received)
        topics = tuple(TopicStatus(n, received[i], written[i], rates[i], lost[i], counted[i], dds_lost[i], seqs[i])
                       for i, n in enumerate(names))
        return Status(now - self._t0, sum(received), sum(written), nbytes, sum(rates), topics, chunks, files, flushed,
                      self.late)
