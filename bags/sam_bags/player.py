"""The replay schedule behind ``sam-replay`` (no rclpy): original timing, rate, offset, loop, /clock.

Message ``k`` of the bag (receive time ``t_k``) is published at wall time
``T0 + (t_k - t_start) / rate`` where ``t_start`` is the bag start plus the start offset and
``T0`` the wall time playback began; ``/clock`` ticks are interleaved on the same bag-time axis
at ``clock_hz`` (in bag time, so a faster rate publishes them faster, as rosbag2 does).
"""

from __future__ import annotations

import itertools
import queue
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field

from .reader import Bag, RawMessage

#: Longest single sleep, so a stop request is noticed quickly [s].
MAX_SLEEP_S = 0.1
#: Events read ahead of the playing thread.
PREFETCH = 20000


@dataclass
class PlayStats:
    published: dict[str, int] = field(default_factory=dict)
    clock_ticks: int = 0
    loops: int = 0
    lateness_s: list[float] = field(default_factory=list)  #: publish time minus target time, per message [s]

    @property
    def total(self) -> int:
        return sum(self.published.values())


class Player:
    """Publishes the messages of ``bag`` through callbacks with the recorded timing.

    Args:
        bag: the bag to play.
        topics: topics to play (already filtered; must be in the bag).
        publish: ``publish(topic, cdr_bytes)``.
        rate: playback speed factor (2.0 = twice as fast) [-].
        start_offset_s: skip this much of the bag's beginning [s].
        loop: start again at the end, until stopped.
        clock_hz: publish the bag time this often in bag time through ``publish_clock(ns)``; 0 = off.
        on_progress: called with (bag time [ns], messages published) about once per second.
        clock: the playback clock [s] (default the monotonic wall clock); e.g. a node's ROS time
            on simulated time, so that a bag plays in step with a simulation, whatever its speed.
        play_at: the :attr:`clock` time [s] at which the (offset) bag start plays; None = when
            playback begins. With a simulation's clock this fixes where in the run the bag plays,
            whenever this process got going.
        lead_s: publish each message this long [s] before its play time (a consumer that applies
            messages at their stamps gets them ahead, whatever its latency); /clock ticks are not led.
        restamp: ``restamp(topic, cdr, play_time_ns) -> cdr``: the bytes to publish for a message
            (e.g. its header stamp set to its play time, so the stream is on the playback clock).
    """

    def __init__(self, bag: Bag, topics: Iterable[str], publish: Callable[[str, bytes], None], *, rate: float = 1.0,
                 start_offset_s: float = 0.0, loop: bool = False, clock_hz: float = 0.0,
                 publish_clock: Callable[[int], None] | None = None,
                 on_progress: Callable[[int, int], None] | None = None, record_lateness: bool = False,
                 clock: Callable[[], float] | None = None, play_at: float | None = None, lead_s: float = 0.0,
                 restamp: Callable[[str, bytes, int], bytes] | None = None) -> None:
        if not rate > 0:
            msg = f'rate must be > 0, got {rate}'
            raise ValueError(msg)
        if start_offset_s < 0:
            msg = f'start offset must be >= 0 s, got {start_offset_s}'
            raise ValueError(msg)
        if clock_hz < 0:
            msg = f'clock frequency must be >= 0 Hz, got {clock_hz}'
            raise ValueError(msg)
        if not lead_s >= 0:
            msg = f'lead must be >= 0 s, got {lead_s}'
            raise ValueError(msg)
        if lead_s > 0 and clock_hz > 0:
            msg = 'a lead needs the consumers on another clock than the bag\'s own /clock'
            raise ValueError(msg)
        if play_at is not None and loop:
            msg = 'play_at plays one pass at a fixed time: not with loop'
            raise ValueError(msg)
        self.bag = bag
        self.topics = list(topics)
        self.publish = publish
        self.rate = float(rate)
        self.start_ns = bag.start_ns + int(start_offset_s * 1e9)
        self.loop = loop
        self.clock_period_ns = int(1e9 / clock_hz) if clock_hz > 0 else 0
        self.publish_clock = publish_clock
        self.on_progress = on_progress
        self.record_lateness = record_lateness
        self.clock = clock if clock is not None else time.monotonic
        self.play_at, self.lead_s, self.restamp = play_at, float(lead_s), restamp
        #: longest single wait [s]: on another clock than the wall clock, the wait is a poll
        self._max_wait = MAX_SLEEP_S if clock is None else 0.002
        self.stop_event = threading.Event()
        self.stats = PlayStats({t: 0 for t in self.topics})

    def stop(self) -> None:
        self.stop_event.set()

    def _sleep_until(self, target: float) -> bool:
        """Sleep until ``target`` on :attr:`clock`; False if stopped meanwhile."""
        while True:
            dt = target - self.clock()
            if dt <= 0:
                return not self.stop_event.is_set()
            if self.stop_event.wait(min(dt, self._max_wait)):
                return False

    def _events(self) -> Iterator[tuple[int, RawMessage | None]]:
        """(bag time, message or None for a /clock tick), in time order, for one pass."""
        msgs = self.bag.iter_messages(self.topics, start_ns=self.start_ns)
        nxt = next(msgs, None)
        tick = self.start_ns if self.clock_period_ns else None
        while nxt is not None or (tick is not None and tick <= self.bag.end_ns):
            if tick is not None and (nxt is None or tick <= nxt.log_time):
                yield tick, None
                tick += self.clock_period_ns
                if nxt is None and tick > self.bag.end_ns:
                    tick = None
            else:
                assert nxt is not None
                yield nxt.log_time, nxt
                nxt = next(msgs, None)

    def _prefetched(self) -> Iterator[tuple[int, RawMessage | None]]:
        """:meth:`_events` read ahead by a thread, so decompressing a chunk never delays a publish."""
        q: queue.Queue = queue.Queue(maxsize=PREFETCH)
        done = object()
        failure: list[BaseException] = []

        def offer(item: object) -> bool:
            """Put ``item`` unless playback stops first."""
            while not self.stop_event.is_set():
                try:
                    q.put(item, timeout=MAX_SLEEP_S)
                    return True
                except queue.Full:
                    continue
            return False

        def reader() -> None:
            try:
                for ev in self._events():
                    if not offer(ev):
                        return
            except BaseException as exc:  # noqa: BLE001 - re-raised in the playing thread
                failure.append(exc)
            offer(done)

        th = threading.Thread(target=reader, name='sam-replay-reader', daemon=True)
        th.start()
        while True:
            try:
                ev = q.get(timeout=MAX_SLEEP_S)
            except queue.Empty:
                if self.stop_event.is_set():
                    return
                continue
            if ev is done:
                if failure:
                    raise failure[0]
                return
            yield ev

    def run(self) -> PlayStats:
        """Play (blocking) until the end (or forever with ``loop``) or :meth:`stop`."""
        while not self.stop_event.is_set():
            events = self._prefetched()
            first = next(events, None)  # the clock starts once the first chunk is decoded
            if first is None:
                break
            t0 = self.clock() if self.play_at is None else self.play_at
            last_report = t0
            for t_bag, msg in itertools.chain([first], events):
                target = t0 + (t_bag - self.start_ns) / self.rate * 1e-9
                if msg is None:
                    if not self._sleep_until(target):
                        return self.stats
                    if self.publish_clock is not None:
                        self.publish_clock(t_bag)
                        self.stats.clock_ticks += 1
                    continue
                if not self._sleep_until(target - self.lead_s):
                    return self.stats
                data = msg.data
                if self.restamp is not None:
                    data = self.restamp(msg.topic, data, round(target * 1e9))
                self.publish(msg.topic, data)
                self.stats.published[msg.topic] += 1
                if self.record_lateness:
                    self.stats.lateness_s.append(self.clock() - (target - self.lead_s))
                if self.on_progress is not None and target - last_report >= 1.0:
                    last_report = target
                    self.on_progress(t_bag, self.stats.total)
            self.stats.loops += 1
            if not self.loop:
                break
        return self.stats
