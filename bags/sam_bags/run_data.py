"""The inputs of a run's analysis: the analysed topics and fields of a bag, decoded into
:class:`Stream` objects of a :class:`RunData` on one time axis (:func:`load_run`).

Time axis: seconds since the first sample of the run, from the header stamps when every
analysed topic has them on one clock, else from the bag's receive times (a simulator running in
real time stamps with sim time, the other nodes with the wall clock: those stamps cannot be
compared, the receive times can); ``metrics['time_axis']`` says which.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .errors import BagError, LayoutError, TopicNotFoundError
from .layout import TopicLoss
from .reader import Bag

#: Default topic names (docs/design.md §4).
TOPICS = {
    'winch': '/sam/winch/joint_states',
    'reference': '/sam/platform/reference',
    'arm': '/sam/arm/joint_states',
    'imu': '/sam/platform/imu',
    'wbc': '/sam/wbc/state',
    'ground_truth': '/sam/sim/ground_truth',
}
STAMP = ('header.stamp.sec', 'header.stamp.nanosec')
FIELDS = {
    'winch': ['position'],
    'reference': ['position.x', 'position.y', 'position.z', 'clamped'],
    'arm': ['name', 'position'],
    'imu': ['orientation.x', 'orientation.y', 'orientation.z', 'orientation.w'],
    'wbc': ['ee_pose.position.x', 'ee_pose.position.y', 'ee_pose.position.z',
            'ee_target.position.x', 'ee_target.position.y', 'ee_target.position.z', 'ee_error',
            'com.x', 'com.y', 'com.z'],
    'ground_truth': ['platform_tilt', 'com_offset_hook.x', 'com_offset_hook.y', 'com_offset_hook.z'],
}


class AnalysisError(BagError):
    """The bag's content cannot be analysed (wrong shapes, unusable samples)."""


@dataclass
class Stream:
    """One topic's samples: times [s since the run start] and decoded fields."""

    t: np.ndarray
    fields: dict[str, Any]

    def vec(self, *names: str) -> np.ndarray:
        """Stack scalar fields into (n, len(names)) float."""
        return np.stack([np.asarray(self.fields[n], dtype=float) for n in names], axis=-1)


@dataclass
class RunData:
    """The raw material of one run, decoded from a bag."""

    name: str
    streams: dict[str, Stream]
    t0_ns: int
    time_source: str  #: 'header' or 'log'
    notes: list[str] = field(default_factory=list)
    topics: dict[str, str] = field(default_factory=dict)  #: key ('winch', ...) -> topic name
    losses: dict[str, TopicLoss] = field(default_factory=dict)  #: the recorder's record (empty: none)

    def topic(self, key: str) -> str:
        return self.topics.get(key, TOPICS.get(key, key))


def _stamps(f: dict[str, Any]) -> np.ndarray:
    return np.asarray(f['header.stamp.sec'], dtype=np.int64) * 1_000_000_000 + np.asarray(
        f['header.stamp.nanosec'], dtype=np.int64)


#: Header stamps of two topics are on one clock when their median offsets from the receive times
#: differ by less than this [ns] (latency and stalls are far below; sim time vs wall time is years).
SAME_CLOCK_NS = 1_000_000_000
#: Stamps below this [ns] (~3 years) are simulation time, not the wall clock.
SIM_TIME_MAX_NS = 100_000_000_000_000_000


def _one_header_clock(decoded: dict[str, tuple[np.ndarray, dict[str, Any]]]) -> bool:
    """Whether every topic has header stamps and they are all on one clock (comparable).

    A zero stamp is a missing one, except on simulation time in the first second of a topic: there
    the messages of the first step are stamped t = 0 (and sam-admittance's start reference, sent
    before them, a few ns).
    """
    offsets = []
    for lt, f in decoded.values():
        st = _stamps(f)
        lt = np.asarray(lt, dtype=np.int64)
        stamped = st > 0
        if not stamped.any():
            return False
        if not stamped.all():
            on_sim_time = bool(np.max(st) < SIM_TIME_MAX_NS)
            if not (on_sim_time and np.all(lt[~stamped] - lt.min() < 1_000_000_000)):
                return False
        offsets.append(float(np.median(lt[stamped] - st[stamped])))
    return bool(offsets) and max(offsets) - min(offsets) < SAME_CLOCK_NS


def load_run(bag: Bag, *, topics: dict[str, str] | None = None, time_source: str = 'auto',
             progress: Callable[[int], None] | None = None) -> RunData:
    """Decode the analysed topics of ``bag`` (vectorised where the layout allows).

    Raises:
        TopicNotFoundError: the bag has no winch joint states (nothing to analyse).
    """
    names = dict(TOPICS, **(topics or {}))
    if names['winch'] not in bag.topics:
        raise TopicNotFoundError([names['winch']], sorted(bag.topics))
    present = {k: t for k, t in names.items() if t in bag.topics}
    notes = [f'{names[k]} not in the bag: {k} skipped' for k in names if k not in present]
    usable = {}
    for key, topic in present.items():
        if bag.topics[topic].message_count == 0:
            notes.append(f'{topic} has no messages: {key} skipped')
        else:
            usable[key] = topic
    try:
        cols = bag.read_fields({t: [*STAMP, *FIELDS[k]] for k, t in usable.items()}, progress=progress)
    except LayoutError:
        # one topic of an unexpected type: decode the topics one by one to name it
        cols = {}
        for key, topic in usable.items():
            try:
                cols.update(bag.read_fields({topic: [*STAMP, *FIELDS[key]]}))
            except LayoutError as exc1:
                notes.append(f'{topic} [{bag.topics[topic].msgtype}] cannot be analysed as {key}: {exc1}')
    decoded: dict[str, tuple[np.ndarray, dict[str, Any]]] = {
        key: (cols[topic].log_time, cols[topic].fields) for key, topic in usable.items() if topic in cols}
    if 'winch' not in decoded:
        msg = f'{names["winch"]}: no usable cable lengths ({"; ".join(notes)})'
        raise AnalysisError(msg)
    if time_source == 'auto':
        time_source = 'header' if _one_header_clock(decoded) else 'log'
        if time_source == 'log':
            notes.append('time axis: receive times (the topics\' header stamps are missing or on different '
                         'clocks, e.g. a real-time simulator\'s sim time beside wall-clock nodes)')
    if time_source not in ('header', 'log'):
        msg = f"time source must be 'auto', 'header' or 'log', got {time_source!r}"
        raise AnalysisError(msg)
    abs_t = {k: (_stamps(f) if time_source == 'header' else lt) for k, (lt, f) in decoded.items()}
    t0 = int(min(t[0] if len(t) else 2**62 for t in abs_t.values()))
    streams = {}
    for k, (_lt, f) in decoded.items():
        t = (abs_t[k] - t0) * 1e-9
        order = np.argsort(t, kind='stable')
        if np.any(order != np.arange(len(t))):
            f = {n: (v[order] if isinstance(v, np.ndarray) else [v[i] for i in order]) for n, v in f.items()}
            t = t[order]
        streams[k] = Stream(t, f)
    return RunData(str(bag.path), streams, t0, time_source, notes, {k: usable[k] for k in streams}, bag.losses)
