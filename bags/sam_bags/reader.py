"""The bag reader: :class:`Bag` opens a rosbag2 MCAP bag (layout: :mod:`.layout`) and reads its
messages one by one (:meth:`Bag.iter_messages`), as byte columns (:meth:`Bag.read_raw`) or as
decoded fields (:meth:`Bag.read_fields`), the last two through the chunk iterator of :mod:`.chunks`.
"""

from __future__ import annotations

import heapq
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import yaml

from .cdr import message_rows
from .chunks import UnindexedFile, iter_chunks
from .errors import BagFormatError, BagNotClosedError, TopicNotFoundError
from .layout import LOSSES_KEY, MESSAGE_HEADER, TopicLoss, _mcap_files, _read_footer, parse_losses
from .qos import QosDict, load_profiles


class TopicInfo(NamedTuple):
    """A topic of a bag, from the MCAP channel + schema (and metadata.yaml when present)."""

    name: str
    msgtype: str
    schema_encoding: str
    schema_text: str
    offered_qos: list[QosDict]
    type_hash: str
    message_count: int
    serialization_format: str


class RawMessage(NamedTuple):
    topic: str
    msgtype: str
    log_time: int  #: receive time [ns]
    publish_time: int  #: send time [ns]
    data: bytes  #: CDR bytes


@dataclass
class RawColumns:
    """Every message of one topic, time-ordered.

    ``payload`` is an ``(n, size)`` uint8 array when all messages have the same size (the
    usual case for fixed-layout topics), else a list of ``bytes``.
    """

    topic: str
    msgtype: str
    log_time: np.ndarray  #: (n,) int64 [ns]
    payload: np.ndarray | list[bytes]

    def __len__(self) -> int:
        return len(self.log_time)

    def message(self, i: int) -> bytes:
        p = self.payload
        return bytes(p[i]) if isinstance(p, np.ndarray) else p[i]


@dataclass
class FieldColumns:
    """Decoded fields of every message of one topic, in receive-time order."""

    topic: str
    msgtype: str
    log_time: np.ndarray  #: (n,) int64 [ns]
    fields: dict[str, Any]  #: path -> (n,) or (n, k) array, or list of str / tuples of str

    def __len__(self) -> int:
        return len(self.log_time)


class _TopicDecoder:
    """Accumulates one topic's decoded chunks for :meth:`Bag.read_fields`."""

    def __init__(self, info: TopicInfo, fields: list[str]) -> None:
        from .msgdefs import typestore_from_definition

        self.info, self.fields = info, fields
        self.typestore = typestore_from_definition(info.msgtype, info.schema_text)
        self.layout: Any = None  # None: not compiled yet; False: no common layout
        self.parts: list[dict[str, Any]] = []
        self.times: list[np.ndarray] = []

    def add(self, buf: np.ndarray, start: np.ndarray, size: np.ndarray, t: np.ndarray) -> None:
        from .cdr import LayoutError, compile_layout, decode_at

        if self.layout is None:
            try:
                self.layout = compile_layout(self.typestore, self.info.msgtype,
                                             buf[start[0]:start[0] + size[0]].tobytes())
            except LayoutError:
                self.layout = False
        part = None
        if self.layout and np.all(size == self.layout.size):
            try:
                part = decode_at(self.layout, buf, start, self.fields)
            except LayoutError:
                part = None
        if part is None:
            self.add_messages(t, [buf[a:a + n].tobytes() for a, n in zip(start.tolist(), size.tolist(), strict=True)])
            return
        self.parts.append(part)
        self.times.append(t)

    def add_messages(self, t: np.ndarray, msgs: list[bytes]) -> None:
        from .cdr import decode_slow

        self.parts.append(decode_slow(self.typestore, self.info.msgtype, msgs, self.fields))
        self.times.append(np.asarray(t, dtype=np.int64))

    def result(self) -> FieldColumns:
        from .cdr import concat_columns

        t = np.concatenate(self.times) if self.times else np.zeros(0, dtype=np.int64)
        cols = concat_columns(self.parts, self.fields, self.info.msgtype)
        if len(t) > 1 and np.any(np.diff(t) < 0):
            order = np.argsort(t, kind='stable')
            t = t[order]
            cols = {k: (v[order] if isinstance(v, np.ndarray) else [v[i] for i in order]) for k, v in cols.items()}
        return FieldColumns(self.info.name, self.info.msgtype, t, cols)


class Bag:
    """A rosbag2 MCAP bag (directory with ``metadata.yaml``, or a single ``.mcap`` file), read-only.

    Raises (from :meth:`open`):
        BagFormatError: not a bag, or a file is not MCAP / not ros2.
        BagNotClosedError: a file has no footer (recorder killed): run :func:`recover`.
    """

    def __init__(self, path: Path, files: list[Path], metadata: dict[str, Any] | None) -> None:
        self.path = path
        self.files = files
        self.metadata = metadata
        self._summaries: list[Any] = []
        self.topics: dict[str, TopicInfo] = {}
        self.start_ns = 2**63 - 1
        self.end_ns = 0
        self.message_count = 0
        self.chunk_count = 0
        from mcap.reader import make_reader

        counts: dict[str, int] = {}
        for f in files:
            _read_footer(f)
            with f.open('rb') as fh:
                try:
                    reader = make_reader(fh)
                    header = reader.get_header()
                    summary = reader.get_summary()
                except Exception as exc:  # mcap raises several types for corrupt data
                    msg = f'{f}: cannot read the MCAP summary: {exc}'
                    raise BagFormatError(msg) from exc
            if header.profile != 'ros2':
                msg = f'{f}: MCAP profile is {header.profile!r}, expected "ros2"'
                raise BagFormatError(msg)
            if summary is None:
                raise BagNotClosedError(f, 'no summary section')
            self._summaries.append(summary)
            st = summary.statistics
            if st is not None and st.message_count:
                self.start_ns = min(self.start_ns, st.message_start_time)
                self.end_ns = max(self.end_ns, st.message_end_time)
                self.message_count += st.message_count
            self.chunk_count += len(summary.chunk_indexes)
            for cid, ch in summary.channels.items():
                n = st.channel_message_counts.get(cid, 0) if st is not None else 0
                counts[ch.topic] = counts.get(ch.topic, 0) + n
                if ch.topic in self.topics:
                    continue
                schema = summary.schemas.get(ch.schema_id)
                self.topics[ch.topic] = TopicInfo(
                    ch.topic, schema.name if schema else '', schema.encoding if schema else '',
                    schema.data.decode() if schema else '', load_profiles(ch.metadata.get('offered_qos_profiles')),
                    ch.metadata.get('topic_type_hash', ''), 0, ch.message_encoding)
        self.topics = {k: v._replace(message_count=counts.get(k, 0)) for k, v in self.topics.items()}
        if self.start_ns > self.end_ns:
            self.start_ns = self.end_ns = 0

    @classmethod
    def open(cls, path: Path | str) -> Bag:
        path = Path(path)
        if path.is_file():
            if path.suffix != '.mcap':
                msg = f'{path}: expected a bag directory or an .mcap file'
                raise BagFormatError(msg)
            return cls(path, [path], None)
        if not path.is_dir():
            msg = f'{path}: no such bag (directory or .mcap file)'
            raise BagFormatError(msg)
        meta_path = path / 'metadata.yaml'
        metadata = None
        if meta_path.is_file():
            try:
                metadata = yaml.safe_load(meta_path.read_text())
                info = metadata['rosbag2_bagfile_information']
                files = [path / p for p in info['relative_file_paths']]
            except (yaml.YAMLError, KeyError, TypeError) as exc:
                msg = f'{meta_path} is not a rosbag2 metadata file: {exc}'
                raise BagFormatError(msg) from exc
            if info.get('storage_identifier') != 'mcap':
                msg = f'{path}: storage {info.get("storage_identifier")!r} is not supported (only mcap)'
                raise BagFormatError(msg)
            missing = [str(f) for f in files if not f.is_file()]
            if missing:
                msg = f'{path}: files listed in metadata.yaml are missing: {", ".join(missing)}'
                raise BagFormatError(msg)
        else:
            files = _mcap_files(path)
            if not files:
                msg = f'{path}: no metadata.yaml and no .mcap file: not a bag'
                raise BagFormatError(msg)
            for f in files:
                _read_footer(f)
            # All files closed but metadata.yaml missing: a crash between the two, recoverable.
            raise BagNotClosedError(path, 'metadata.yaml missing')
        return cls(path, files, metadata)

    # ------------------------------------------------------------------ queries
    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) * 1e-9

    @property
    def losses(self) -> dict[str, TopicLoss]:
        """What the recorder counted as lost per topic (``metadata.yaml`` custom data
        ``losses``, written by sam-record); empty for a bag that does not say."""
        info = (self.metadata or {}).get('rosbag2_bagfile_information') or {}
        return parse_losses((info.get('custom_data') or {}).get(LOSSES_KEY))

    def require(self, topics: Iterable[str]) -> list[str]:
        """Return ``topics``, or raise TopicNotFoundError naming those the bag lacks."""
        topics = list(topics)
        missing = [t for t in topics if t not in self.topics]
        if missing:
            raise TopicNotFoundError(missing, sorted(self.topics))
        return topics

    def iter_messages(self, topics: Iterable[str] | None = None, *, start_ns: int | None = None) -> Iterator[RawMessage]:
        """Messages of ``topics`` (all if None) in receive-time order across all files."""
        from mcap.reader import make_reader

        wanted = None if topics is None else self.require(topics)

        def one(f: Path) -> Iterator[tuple[int, int, RawMessage]]:
            with f.open('rb') as fh:
                for k, (schema, channel, m) in enumerate(make_reader(fh).iter_messages(
                        topics=wanted, starting_at=start_ns, log_time_order=True)):
                    yield (m.log_time, k, RawMessage(channel.topic, schema.name if schema else '', m.log_time,
                                                     m.publish_time, bytes(m.data)))

        if len(self.files) == 1:
            for _t, _k, msg in one(self.files[0]):
                yield msg
            return
        for _t, _k, msg in heapq.merge(*(one(f) for f in self.files), key=lambda x: (x[0], x[1])):
            yield msg

    def read_raw(self, topics: Iterable[str], *, progress: Callable[[int], None] | None = None) -> dict[str, RawColumns]:
        """Every message of each topic as :class:`RawColumns`, gathered with numpy from the indexes.

        Args:
            topics: topic names (must be in the bag).
            progress: called with the number of chunks processed since the last call.
        """
        topics = self.require(topics)
        parts: dict[str, list[tuple[np.ndarray, np.ndarray | list[bytes]]]] = {t: [] for t in topics}
        for chunk in iter_chunks(self.files, self._summaries, parts, progress=progress):
            if isinstance(chunk, UnindexedFile):
                for t, batch in chunk.parts.items():
                    parts[t].extend(batch)
                continue
            for t, idx in chunk.indexes:
                parts[t].append(_gather(chunk.records, idx))
        out: dict[str, RawColumns] = {}
        for t in topics:
            out[t] = _concat(t, self.topics[t].msgtype, parts[t])
        return out

    def read_fields(self, requests: dict[str, Sequence[str]], *,
                    progress: Callable[[int], None] | None = None) -> dict[str, FieldColumns]:
        """Decode the named fields of every message of each requested topic, chunk by chunk.

        The streaming form of :meth:`read_raw` + :func:`sam_bags.cdr.decode_fields`: each chunk is
        decompressed once, only the requested fields' bytes are gathered (with the layout of the
        topic's first message, checked per chunk), and the chunk is dropped, so memory stays
        proportional to the decoded columns, not to the bag. Chunks whose messages do not share
        the layout are decoded per message instead, with the same result.

        Args:
            requests: topic -> field paths (see :mod:`sam_bags.cdr`).
            progress: called with the number of chunks processed since the last call.
        """
        topics = self.require(requests)
        decoders = {t: _TopicDecoder(self.topics[t], list(requests[t])) for t in topics}
        for chunk in iter_chunks(self.files, self._summaries, decoders, progress=progress):
            if isinstance(chunk, UnindexedFile):
                for t, batch in chunk.parts.items():
                    for times, msgs in batch:
                        decoders[t].add_messages(times, msgs)
                continue
            records = chunk.records
            for t, idx in chunk.indexes:
                offs = idx['o'].astype(np.int64)
                reclen = message_rows(records, offs + 1, 8).view('<u8').ravel()
                decoders[t].add(records, offs + MESSAGE_HEADER, reclen.astype(np.int64) - (MESSAGE_HEADER - 9),
                                idx['t'].astype(np.int64))
        return {t: d.result() for t, d in decoders.items()}


def _gather(records: np.ndarray, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray | list[bytes]]:
    offs = idx['o'].astype(np.int64)
    reclen = message_rows(records, offs + 1, 8).view('<u8').ravel().astype(np.int64)
    size = reclen - (MESSAGE_HEADER - 9)
    start = offs + MESSAGE_HEADER
    if size.size and np.all(size == size[0]):
        payload: np.ndarray | list[bytes] = message_rows(records, start, int(size[0]))
    else:
        payload = [records[s:s + n].tobytes() for s, n in zip(start, size, strict=True)]
    return idx['t'].astype(np.int64), payload


def _concat(topic: str, msgtype: str, parts: list[tuple[np.ndarray, np.ndarray | list[bytes]]]) -> RawColumns:
    if not parts:
        return RawColumns(topic, msgtype, np.zeros(0, dtype=np.int64), np.zeros((0, 0), dtype=np.uint8))
    t = np.concatenate([p[0] for p in parts])
    arrays = [p[1] for p in parts]
    if all(isinstance(a, np.ndarray) for a in arrays) and len({a.shape[1] for a in arrays}) == 1:
        payload: np.ndarray | list[bytes] = np.concatenate(arrays)
    else:
        payload = [bytes(r) for a in arrays for r in a]
    order = np.argsort(t, kind='stable')
    if np.any(order != np.arange(len(t))):
        t = t[order]
        payload = payload[order] if isinstance(payload, np.ndarray) else [payload[i] for i in order]
    return RawColumns(topic, msgtype, t, payload)
