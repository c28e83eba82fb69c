"""rosbag2-layout MCAP bags: writer, reader and crash recovery (no rclpy).

Layout (what ``ros2 bag record -s mcap`` writes in Jazzy, metadata version 9)::

    my_bag/
      metadata.yaml        rosbag2_bagfile_information, storage_identifier 'mcap'
      my_bag_0.mcap        profile 'ros2'; schemas 'ros2msg' with full dependency text;
      my_bag_1.mcap        channels 'cdr' with metadata offered_qos_profiles + topic_type_hash

Crash safety. Messages go into MCAP chunks that are closed (written and flushed to the OS)
when they reach ``chunk_size`` bytes or are ``chunk_interval_s`` old, whichever comes first;
schemas and channels are written inside the chunk that precedes their first message. A
``kill -9`` therefore loses at most the open chunk; :func:`recover` rewrites the summary of
every unclosed file from its complete chunks and regenerates ``metadata.yaml``.

Why the ``mcap`` Writer and not ``rosbags.rosbag2.Writer``. rosbags' MCAP storage (version 9)
closes a chunk only past a fixed 1 MiB, has no time bound, offers zstd only (as
``CompressionMode.STORAGE``), and keeps schemas and channels in the pending chunk of a
buffered file that is never flushed before ``close()``: a killed recorder could lose up to a
MiB per chunk and everything not yet flushed. ``mcap.writer.Writer`` takes any chunk size,
none/zstd/lz4, and its public ``flush()`` closes the chunk and flushes the stream; we give it
an unreachable chunk size and apply our size-or-age policy through ``flush()``. rosbags is
used for what it does well: parsing message definitions, type hashes, and as an independent
reader in the tests.

The fast column reader (:meth:`Bag.read_raw`) uses the MCAP chunk and message indexes to
gather every message of a topic into one ``(n, size)`` byte array with numpy, without a Python
call per message, which is what makes a 10-minute 1 kHz bag analysable in seconds.
"""

from __future__ import annotations

import heapq
import mmap
import os
import struct
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any, NamedTuple, Self

import numpy as np
import yaml

from .cdr import message_rows
from .errors import BagError, BagFormatError, BagNotClosedError, TopicNotFoundError
from .msgdefs import MessageDefinition
from .qos import QosDict, dump_profiles, load_profiles

MAGIC = b'\x89MCAP0\r\n'
FOOTER_RECORD_SIZE = 1 + 8 + 8 + 8 + 4
#: Opcode + length + channel id + sequence + log time + publish time before a message's data.
MESSAGE_HEADER = 1 + 8 + 2 + 4 + 8 + 8
#: rosbag2_storage_mcap's default chunk size (McapWriterOptions.chunkSize).
DEFAULT_CHUNK_SIZE = 768 * 1024
DEFAULT_CHUNK_INTERVAL_S = 1.0
COMPRESSIONS = ('none', 'zstd', 'lz4')
ROS_DISTRO = 'jazzy'
METADATA_VERSION = 9

try:
    _VERSION = version('sam_bags')
except PackageNotFoundError:  # running from a source checkout
    _VERSION = '0.1.0'


@dataclass(frozen=True)
class TopicSpec:
    """A topic to record: name, type, full definition and the QoS its publishers offer."""

    name: str
    msgtype: str  #: 'pkg/msg/Type'
    definition: MessageDefinition
    offered_qos: tuple[QosDict, ...] = ()
    serialization_format: str = 'cdr'


@dataclass
class _FileStats:
    path: Path
    count: int = 0
    start: int = 2**63 - 1
    end: int = 0

    def add(self, t: int) -> None:
        self.count += 1
        self.start = min(self.start, t)
        self.end = max(self.end, t)


def _topic_metadata(name: str, msgtype: str, fmt: str, qos: list[QosDict], type_hash: str) -> dict[str, Any]:
    return {'name': name, 'type': msgtype, 'serialization_format': fmt,
            'offered_qos_profiles': list(qos), 'type_description_hash': type_hash}


def build_metadata(files: list[tuple[str, int, int, int]], topics: list[tuple[dict[str, Any], int]], *,
                   custom_data: dict[str, str] | None = None) -> dict[str, Any]:
    """``metadata.yaml`` content (rosbag2 version 9).

    Args:
        files: (relative path, message count, start [ns], end [ns]) per MCAP file.
        topics: (topic_metadata dict, message count) per topic.
    """
    counted = [f for f in files if f[1] > 0]
    start = min((f[2] for f in counted), default=0)
    end = max((f[3] for f in counted), default=0)
    return {'rosbag2_bagfile_information': {
        'version': METADATA_VERSION,
        'storage_identifier': 'mcap',
        'duration': {'nanoseconds': max(0, end - start)},
        'starting_time': {'nanoseconds_since_epoch': start},
        'message_count': sum(f[1] for f in files),
        'topics_with_message_count': [{'topic_metadata': tm, 'message_count': n} for tm, n in topics],
        # MCAP chunk compression is internal to the storage: rosbag2 leaves these empty.
        'compression_format': '',
        'compression_mode': '',
        'relative_file_paths': [f[0] for f in files],
        'files': [{'path': f[0], 'starting_time': {'nanoseconds_since_epoch': f[2] if f[1] else 0},
                   'duration': {'nanoseconds': max(0, f[3] - f[2]) if f[1] else 0}, 'message_count': f[1]}
                  for f in files],
        'custom_data': dict(custom_data) if custom_data else None,
        'ros_distro': ROS_DISTRO,
    }}


def write_metadata(bag_dir: Path, metadata: dict[str, Any]) -> Path:
    """Write ``metadata.yaml`` atomically (temp file + rename)."""
    path = Path(bag_dir) / 'metadata.yaml'
    tmp = path.with_suffix('.yaml.tmp')
    tmp.write_text(yaml.safe_dump(metadata, sort_keys=False, default_flow_style=False))
    os.replace(tmp, path)
    return path


# ====================================================================================== writer
class BagWriter:
    """Writes a rosbag2 MCAP bag directory. Not thread-safe: use it from one (writer) thread.

    Args:
        path: bag directory to create (must not exist).
        compression: chunk compression, 'none', 'zstd' or 'lz4'.
        chunk_size: close the open chunk once it holds this many bytes (uncompressed) [B].
        chunk_interval_s: ... or once its first message is this old (see :meth:`poll`) [s].
        max_file_size: start a new ``.mcap`` file at this size; 0 = never [B].
        max_file_duration_s: start a new file when its messages span this long; 0 = never [s].
        custom_data: strings stored in ``metadata.yaml`` ``custom_data``.
    """

    def __init__(self, path: Path | str, *, compression: str = 'none', chunk_size: int = DEFAULT_CHUNK_SIZE,
                 chunk_interval_s: float = DEFAULT_CHUNK_INTERVAL_S, max_file_size: int = 0,
                 max_file_duration_s: float = 0.0, custom_data: dict[str, str] | None = None) -> None:
        from mcap.writer import CompressionType

        self.path = Path(path)
        if compression not in COMPRESSIONS:
            msg = f'compression must be one of {", ".join(COMPRESSIONS)}, got {compression!r}'
            raise BagError(msg)
        if chunk_size < 1024:
            msg = f'chunk_size must be >= 1024 B, got {chunk_size}'
            raise BagError(msg)
        if chunk_interval_s <= 0:
            msg = f'chunk_interval_s must be > 0 s, got {chunk_interval_s}'
            raise BagError(msg)
        if max_file_size < 0 or max_file_duration_s < 0:
            msg = 'max_file_size and max_file_duration_s must be >= 0 (0 = no split)'
            raise BagError(msg)
        if self.path.exists():
            msg = f'{self.path} exists already; not overwriting'
            raise BagError(msg)
        self.path.mkdir(parents=True)
        self._compression = {'none': CompressionType.NONE, 'zstd': CompressionType.ZSTD,
                             'lz4': CompressionType.LZ4}[compression]
        self.compression = compression
        self.chunk_size = int(chunk_size)
        self.chunk_interval_s = float(chunk_interval_s)
        self.max_file_size = int(max_file_size)
        self.max_file_duration_ns = int(max_file_duration_s * 1e9)
        self.custom_data = dict(custom_data or {})
        self.topics: list[TopicSpec] = []
        self.counts: list[int] = []
        self.files: list[_FileStats] = []
        self.bytes_written = 0  #: message payload bytes written so far [B]
        self.chunks_closed = 0
        self.messages_flushed = 0  #: messages in closed chunks: what a kill -9 now would keep
        self._mcap: Any = None
        self._stream: Any = None
        self._schema_ids: dict[str, int] = {}
        self._channel_ids: dict[int, int] = {}  # topic id -> channel id in the current file
        self._chunk_bytes = 0
        self._chunk_opened: float | None = None  # monotonic time of the open chunk's first message
        self._closed = False
        self._open_file()

    # ------------------------------------------------------------------ files
    def _open_file(self) -> None:
        from mcap.writer import IndexType, Writer

        name = f'{self.path.name}_{len(self.files)}.mcap'
        self._stream = (self.path / name).open('xb')
        # chunk_size is ours (see write/poll): the mcap Writer must never close a chunk by itself,
        # so every chunk close goes through flush() and reaches the OS immediately.
        self._mcap = Writer(self._stream, chunk_size=2**62, compression=self._compression,
                            index_types=IndexType.ALL, repeat_channels=True, repeat_schemas=True,
                            use_chunking=True, use_statistics=True, use_summary_offsets=True)
        self._mcap.start(profile='ros2', library=f'sam_bags-{_VERSION}')
        self._stream.flush()
        self.files.append(_FileStats(self.path / name))
        self._schema_ids = {}
        self._channel_ids = {}
        self._chunk_bytes = 0
        self._chunk_opened = None
        for tid in range(len(self.topics)):
            self._register(tid)

    def _register(self, tid: int) -> None:
        spec = self.topics[tid]
        sid = self._schema_ids.get(spec.msgtype)
        if sid is None:
            sid = self._mcap.register_schema(spec.msgtype, spec.definition.encoding, spec.definition.text.encode())
            self._schema_ids[spec.msgtype] = sid
        self._channel_ids[tid] = self._mcap.register_channel(
            spec.name, spec.serialization_format, sid,
            {'offered_qos_profiles': dump_profiles(list(spec.offered_qos)),
             'topic_type_hash': spec.definition.type_hash})

    def _finish_file(self) -> None:
        # as rosbag2's writer: the bag's metadata so far (every file up to this one, the topics'
        # counts, the custom data) in a 'rosbag2' metadata record; a reader takes the last one
        info = self._metadata()
        self._mcap.add_metadata('rosbag2', {
            'serialized_metadata': yaml.safe_dump(info['rosbag2_bagfile_information'], sort_keys=False),
            'ROS_DISTRO': ROS_DISTRO})
        self._mcap.finish()
        self._stream.flush()
        os.fsync(self._stream.fileno())
        self._stream.close()
        self.messages_flushed = self.message_count

    def _topic_entries(self) -> list[tuple[dict[str, Any], int]]:
        return [(_topic_metadata(t.name, t.msgtype, t.serialization_format, list(t.offered_qos),
                                 t.definition.type_hash), n)
                for t, n in zip(self.topics, self.counts, strict=True)]

    def _metadata(self) -> dict[str, Any]:
        return build_metadata([(f.path.name, f.count, f.start, f.end) for f in self.files], self._topic_entries(),
                              custom_data=self.custom_data)

    # ------------------------------------------------------------------ public API
    def add_topic(self, spec: TopicSpec) -> int:
        """Register a topic (schema + channel in the open chunk); return its topic id."""
        if any(t.name == spec.name for t in self.topics):
            msg = f'topic {spec.name} is already in the bag'
            raise BagError(msg)
        self.topics.append(spec)
        self.counts.append(0)
        tid = len(self.topics) - 1
        self._register(tid)
        return tid

    def write(self, tid: int, log_time: int, data: bytes | memoryview, publish_time: int | None = None,
              sequence: int = 0) -> None:
        """Append one serialized message of topic ``tid`` (times in ns since the epoch).

        ``sequence`` goes into the MCAP message's ``sequence`` field: sam-record stores the
        publisher's sequence number there (modulo 2**32), so that a reader can see a gap;
        0 means unknown (rosbag2 writes 0).
        """
        f = self.files[-1]
        if f.count and ((self.max_file_size and self._stream.tell() + self._chunk_bytes >= self.max_file_size)
                        or (self.max_file_duration_ns and log_time - f.start >= self.max_file_duration_ns)):
            self.split()
            f = self.files[-1]
        self._mcap.add_message(self._channel_ids[tid], log_time, data,
                               log_time if publish_time is None else publish_time, sequence & 0xFFFFFFFF)
        n = len(data)
        self.counts[tid] += 1
        self.bytes_written += n
        f.add(log_time)
        self._chunk_bytes += n + MESSAGE_HEADER
        if self._chunk_opened is None:
            self._chunk_opened = time.monotonic()
        if self._chunk_bytes >= self.chunk_size:
            self.close_chunk()

    def close_chunk(self) -> None:
        """Write the open chunk (with its message indexes) and flush it to the OS."""
        if self._chunk_opened is None:
            return
        self._mcap.flush()
        self._chunk_bytes = 0
        self._chunk_opened = None
        self.chunks_closed += 1
        self.messages_flushed = self.message_count

    def poll(self, now: float | None = None) -> None:
        """Close the open chunk if it is older than ``chunk_interval_s`` (call it regularly)."""
        t = time.monotonic() if now is None else now
        if self._chunk_opened is not None and t - self._chunk_opened >= self.chunk_interval_s:
            self.close_chunk()

    def split(self) -> None:
        """Close the current ``.mcap`` file and continue in a new one."""
        self._finish_file()
        self._open_file()
        self.write_metadata()

    def write_metadata(self) -> Path:
        return write_metadata(self.path, self._metadata())

    def close(self) -> Path:
        """Finish the open file and write ``metadata.yaml``; return its path."""
        if self._closed:
            return self.path / 'metadata.yaml'
        self._closed = True
        self._finish_file()
        return self.write_metadata()

    @property
    def message_count(self) -> int:
        return sum(self.counts)

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ====================================================================================== reader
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


#: ``metadata.yaml`` custom data key of the recorder's loss counts (a JSON object per topic).
LOSSES_KEY = 'losses'


class TopicLoss(NamedTuple):
    """Messages of one topic the recorder knows it did not receive.

    ``lost`` counts the gaps in the publishers' sequence numbers (a middleware queue that
    overflowed, a sample DDS dropped); it is exact while the topic has one publisher, and
    ``counted`` is False for a topic on which several publishers were seen (their numbers
    interleave), where ``lost`` is 0 and only ``dds_lost`` (DDS's own message-lost count)
    is known.
    """

    lost: int
    dds_lost: int = 0
    counted: bool = True

    @property
    def total(self) -> int:
        """The messages lost: the sequence gaps (DDS's count is part of them) where counted."""
        return max(self.lost, self.dds_lost) if self.counted else self.dds_lost

    @property
    def any(self) -> bool:
        return self.total > 0


def format_losses(losses: dict[str, TopicLoss]) -> str:
    """The custom-data string of :data:`LOSSES_KEY` (JSON, topics sorted)."""
    import json

    return json.dumps({t: {'lost': v.lost, 'dds_lost': v.dds_lost, 'counted': v.counted}
                       for t, v in sorted(losses.items())}, separators=(',', ':'))


def parse_losses(text: str | None) -> dict[str, TopicLoss]:
    """:func:`format_losses` back; an absent or unreadable record is no record (empty)."""
    import json

    if not text:
        return {}
    try:
        raw = json.loads(text)
        return {str(t): TopicLoss(int(v['lost']), int(v.get('dds_lost', 0)), bool(v.get('counted', True)))
                for t, v in raw.items()}
    except (ValueError, TypeError, KeyError, AttributeError):
        return {}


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


def _read_footer(path: Path) -> None:
    """Raise BagNotClosedError unless the file ends with a footer record and the magic."""
    size = path.stat().st_size
    with path.open('rb') as f:
        head = f.read(8)
        if head != MAGIC:
            msg = f'{path} is not an MCAP file (bad magic {head!r})'
            raise BagFormatError(msg)
        if size < 8 + FOOTER_RECORD_SIZE + 8:
            raise BagNotClosedError(path, f'only {size} bytes')
        f.seek(size - 8 - FOOTER_RECORD_SIZE)
        tail = f.read()
    if tail[-8:] != MAGIC or tail[0] != 0x02:
        raise BagNotClosedError(path, 'no footer')


def _mcap_files(path: Path) -> list[Path]:
    files = sorted(path.glob('*.mcap'), key=lambda p: (len(p.stem), p.stem))
    return files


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
        for f, summary in zip(self.files, self._summaries, strict=True):
            cids = {cid: ch.topic for cid, ch in summary.channels.items() if ch.topic in parts}
            if not cids:
                continue
            chunk_indexes = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
            if any(ci.message_index_length == 0 for ci in chunk_indexes):
                self._read_raw_slow(f, cids, parts)
                if progress:
                    progress(len(chunk_indexes))
                continue
            with f.open('rb') as fh, mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as mm:
                for ci in chunk_indexes:
                    want = [c for c in ci.message_index_offsets if c in cids]
                    if want:
                        records = np.frombuffer(_chunk_records(mm, ci), dtype=np.uint8)
                        for cid in want:
                            idx = _message_index(mm, ci.message_index_offsets[cid])
                            if len(idx):
                                parts[cids[cid]].append(_gather(records, idx))
                    if progress:
                        progress(1)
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
        for f, summary in zip(self.files, self._summaries, strict=True):
            cids = {cid: ch.topic for cid, ch in summary.channels.items() if ch.topic in decoders}
            if not cids:
                continue
            chunk_indexes = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
            if any(ci.message_index_length == 0 for ci in chunk_indexes):
                parts: dict[str, list] = {t: [] for t in cids.values()}
                self._read_raw_slow(f, cids, parts)
                for t, chunks in parts.items():
                    for times, msgs in chunks:
                        decoders[t].add_messages(times, msgs)
                if progress:
                    progress(len(chunk_indexes))
                continue
            with f.open('rb') as fh, mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as mm:
                for ci in chunk_indexes:
                    want = [c for c in ci.message_index_offsets if c in cids]
                    if want:
                        records = np.frombuffer(_chunk_records(mm, ci), dtype=np.uint8)
                        for cid in want:
                            idx = _message_index(mm, ci.message_index_offsets[cid])
                            if len(idx):
                                offs = idx['o'].astype(np.int64)
                                reclen = message_rows(records, offs + 1, 8).view('<u8').ravel()
                                decoders[cids[cid]].add(records, offs + MESSAGE_HEADER,
                                                        reclen.astype(np.int64) - (MESSAGE_HEADER - 9),
                                                        idx['t'].astype(np.int64))
                    if progress:
                        progress(1)
        return {t: d.result() for t, d in decoders.items()}

    @staticmethod
    def _read_raw_slow(f: Path, cids: dict[int, str], parts: dict[str, list]) -> None:
        from mcap.reader import make_reader

        acc: dict[str, tuple[list[int], list[bytes]]] = {t: ([], []) for t in cids.values()}
        with f.open('rb') as fh:
            for _s, ch, m in make_reader(fh).iter_messages(topics=list(acc), log_time_order=False):
                acc[ch.topic][0].append(m.log_time)
                acc[ch.topic][1].append(bytes(m.data))
        for t, (ts, data) in acc.items():
            if ts:
                parts[t].append((np.asarray(ts, dtype=np.int64), data))


def _chunk_records(mm: mmap.mmap, ci: Any) -> bytes:
    """Uncompressed records of the chunk indexed by ``ci``."""
    o = ci.chunk_start_offset + 1 + 8 + 8 + 8 + 8 + 4  # opcode, length, start, end, size, crc
    (clen,) = struct.unpack_from('<I', mm, o)
    o += 4
    compression = mm[o:o + clen].decode()
    o += clen
    (rlen,) = struct.unpack_from('<Q', mm, o)
    o += 8
    data = mm[o:o + rlen]
    if compression == '':
        return data
    if compression == 'zstd':
        import zstandard

        return zstandard.ZstdDecompressor().decompress(data, max_output_size=ci.uncompressed_size)
    if compression == 'lz4':
        import lz4.frame

        return lz4.frame.decompress(data)
    msg = f'unsupported MCAP chunk compression {compression!r}'
    raise BagFormatError(msg)


_INDEX_DTYPE = np.dtype([('t', '<u8'), ('o', '<u8')])


def _message_index(mm: mmap.mmap, offset: int) -> np.ndarray:
    (n,) = struct.unpack_from('<I', mm, offset + 1 + 8 + 2)
    return np.frombuffer(mm, dtype=_INDEX_DTYPE, count=n // 16, offset=offset + 1 + 8 + 2 + 4).copy()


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


# ====================================================================================== recovery
@dataclass
class RecoveryReport:
    """What :func:`recover` did, per file."""

    bag: Path
    recovered: dict[str, int] = field(default_factory=dict)  #: file -> messages kept (files rewritten)
    intact: list[str] = field(default_factory=list)  #: files that were already closed
    lost_bytes: dict[str, int] = field(default_factory=dict)  #: file -> bytes of the incomplete tail

    def __str__(self) -> str:
        lines = [f'recovered {self.bag}:']
        for f, n in self.recovered.items():
            lines.append(f'  {f}: rewritten, {n} messages kept, {self.lost_bytes.get(f, 0)} B incomplete tail dropped')
        lines.extend(f'  {f}: intact' for f in self.intact)
        return '\n'.join(lines)


def _is_closed(path: Path) -> bool:
    try:
        _read_footer(path)
    except BagNotClosedError:
        return False
    return True


def _salvage(path: Path) -> tuple[int, int]:
    """Rewrite an unclosed MCAP file from its complete chunks; return (messages kept, bytes lost)."""
    from mcap.records import Channel, Chunk, Message, Schema
    from mcap.stream_reader import StreamReader, breakup_chunk
    from mcap.writer import CompressionType, IndexType, Writer

    size = path.stat().st_size
    schemas: dict[int, Any] = {}
    channels: dict[int, Any] = {}
    messages: list[Any] = []
    compression = ''
    good_end = 8
    profile, library = 'ros2', ''
    with path.open('rb') as fh:
        if fh.read(8) != MAGIC:
            msg = f'{path} is not an MCAP file (bad magic)'
            raise BagFormatError(msg)
        fh.seek(0)
        reader = StreamReader(fh, emit_chunks=True, validate_crcs=True)
        it = reader.records
        try:
            for rec in it:
                if isinstance(rec, Chunk):
                    compression = compression or rec.compression
                    inner = breakup_chunk(rec, validate_crc=True)
                    for r in inner:
                        if isinstance(r, Schema):
                            schemas[r.id] = r
                        elif isinstance(r, Channel):
                            channels[r.id] = r
                        elif isinstance(r, Message):
                            messages.append(r)
                elif isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    channels[rec.id] = rec
                elif isinstance(rec, Message):
                    messages.append(rec)
                elif type(rec).__name__ == 'Header':
                    profile, library = rec.profile, rec.library
                good_end = fh.tell()
        except Exception:  # noqa: BLE001, S110 - the incomplete tail (truncated record, bad CRC): the end
            pass
    tmp = path.with_suffix('.mcap.recovering')
    ctype = {'': CompressionType.NONE, 'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4}.get(
        compression, CompressionType.NONE)
    with tmp.open('wb') as out:
        w = Writer(out, chunk_size=DEFAULT_CHUNK_SIZE, compression=ctype, index_types=IndexType.ALL)
        w.start(profile=profile or 'ros2', library=library or f'sam_bags-{_VERSION}')
        sid_map: dict[int, int] = {}
        for sid, s in sorted(schemas.items()):
            sid_map[sid] = w.register_schema(s.name, s.encoding, s.data)
        cid_map: dict[int, int] = {}
        for cid, c in sorted(channels.items()):
            cid_map[cid] = w.register_channel(c.topic, c.message_encoding, sid_map.get(c.schema_id, 0),
                                              dict(c.metadata))
        kept = 0
        for m in messages:
            if m.channel_id in cid_map:
                w.add_message(cid_map[m.channel_id], m.log_time, m.data, m.publish_time, m.sequence)
                kept += 1
        w.finish()
        out.flush()
        os.fsync(out.fileno())
    os.replace(tmp, path)
    return kept, max(0, size - good_end)


def recover(bag_dir: Path | str) -> RecoveryReport:
    """Make a bag left by a killed recorder readable: rewrite unclosed files, regenerate metadata.

    Every complete chunk is kept (the open chunk at the time of the kill is lost by design);
    ``metadata.yaml`` is rebuilt from the MCAP summaries (topics, QoS, type hashes, counts).
    Idempotent: a bag that is already closed is left as it is apart from ``metadata.yaml``.
    """
    bag_dir = Path(bag_dir)
    if not bag_dir.is_dir():
        msg = f'{bag_dir}: not a bag directory'
        raise BagFormatError(msg)
    files = _mcap_files(bag_dir)
    if not files:
        msg = f'{bag_dir}: no .mcap file to recover'
        raise BagFormatError(msg)
    report = RecoveryReport(bag_dir)
    for f in files:
        if _is_closed(f):
            report.intact.append(f.name)
        else:
            kept, lost = _salvage(f)
            report.recovered[f.name] = kept
            report.lost_bytes[f.name] = lost
    # rebuild metadata.yaml from the (now closed) files
    from mcap.reader import make_reader

    file_rows: list[tuple[str, int, int, int]] = []
    topic_meta: dict[str, dict[str, Any]] = {}
    topic_counts: dict[str, int] = {}
    custom: dict[str, str] | None = None
    old = bag_dir / 'metadata.yaml'
    if old.is_file():
        try:
            custom = (yaml.safe_load(old.read_text()) or {}).get('rosbag2_bagfile_information', {}).get('custom_data')
        except yaml.YAMLError:
            custom = None
    for f in files:
        with f.open('rb') as fh:
            summary = make_reader(fh).get_summary()
        st = summary.statistics if summary else None
        n = st.message_count if st else 0
        file_rows.append((f.name, n, st.message_start_time if n else 0, st.message_end_time if n else 0))
        if summary is None:
            continue
        for cid, ch in summary.channels.items():
            schema = summary.schemas.get(ch.schema_id)
            topic_meta.setdefault(ch.topic, _topic_metadata(
                ch.topic, schema.name if schema else '', ch.message_encoding,
                load_profiles(ch.metadata.get('offered_qos_profiles')), ch.metadata.get('topic_type_hash', '')))
            topic_counts[ch.topic] = topic_counts.get(ch.topic, 0) + (st.channel_message_counts.get(cid, 0) if st else 0)
    write_metadata(bag_dir, build_metadata(file_rows, [(topic_meta[t], topic_counts[t]) for t in topic_meta],
                                           custom_data=custom))
    return report


