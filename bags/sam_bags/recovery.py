"""Crash recovery: :func:`recover` makes a bag left by a killed recorder readable.

The writer closes a chunk on size or age (:mod:`.writer`), so a ``kill -9`` loses at most the open
chunk: :func:`recover` rewrites every unclosed file from its complete chunks (a scan of the
records from the start: an unclosed file has no summary or index) and regenerates ``metadata.yaml``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from .errors import BagFormatError, BagNotClosedError
from .layout import (
    _VERSION,
    DEFAULT_CHUNK_SIZE,
    MAGIC,
    _mcap_files,
    _read_footer,
    _topic_metadata,
    build_metadata,
    write_metadata,
)
from .qos import load_profiles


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
                inner = [rec]  # a record outside a chunk, or the records of a chunk (its CRC checked)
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
                    elif type(r).__name__ == 'Header':
                        profile, library = r.profile, r.library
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
