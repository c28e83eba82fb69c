"""The bag writer: :class:`BagWriter` writes a rosbag2 MCAP bag directory (layout: :mod:`.layout`).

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
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Self

import yaml

from .errors import BagError
from .layout import (
    _VERSION,
    COMPRESSIONS,
    DEFAULT_CHUNK_INTERVAL_S,
    DEFAULT_CHUNK_SIZE,
    MESSAGE_HEADER,
    ROS_DISTRO,
    _topic_metadata,
    build_metadata,
    write_metadata,
)
from .msgdefs import MessageDefinition
from .qos import QosDict, dump_profiles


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
