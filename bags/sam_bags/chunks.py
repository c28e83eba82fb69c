"""The chunk iterator of the reader: the messages of chosen topics, chunk by chunk, from the MCAP chunk
and message indexes (a file without message indexes is read through ``mcap`` in one batch).

The fast column reader (:meth:`Bag.read_raw`) uses the MCAP chunk and message indexes to
gather every message of a topic into one ``(n, size)`` byte array with numpy, without a Python
call per message, which is what makes a 10-minute 1 kHz bag analysable in seconds.
"""

from __future__ import annotations

import mmap
import struct
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from .errors import BagFormatError


class IndexedChunk(NamedTuple):
    """One chunk's uncompressed records and, per wanted channel in it, the topic and the message index
    (``(log time, offset in records)`` rows) of its messages there."""

    records: np.ndarray  #: uint8
    indexes: list[tuple[str, np.ndarray]]


class UnindexedFile(NamedTuple):
    """Every message of the wanted topics of a file without message indexes, per topic as
    ``[(log times, data)]`` (an empty list for a topic without messages)."""

    parts: dict[str, list[tuple[np.ndarray, list[bytes]]]]


def iter_chunks(files: Sequence[Path], summaries: Sequence[Any], topics: Iterable[str], *,
                progress: Callable[[int], None] | None = None) -> Iterator[IndexedChunk | UnindexedFile]:
    """The chunks of ``files`` (with their MCAP ``summaries``) that hold messages of ``topics``, in file
    and offset order; ``progress`` is called with the number of chunks done after each is consumed."""
    wanted = set(topics)
    for f, summary in zip(files, summaries, strict=True):
        cids = {cid: ch.topic for cid, ch in summary.channels.items() if ch.topic in wanted}
        if not cids:
            continue
        chunk_indexes = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
        if any(ci.message_index_length == 0 for ci in chunk_indexes):
            parts: dict[str, list] = {t: [] for t in cids.values()}
            _read_unindexed(f, cids, parts)
            yield UnindexedFile(parts)
            if progress:
                progress(len(chunk_indexes))
            continue
        with f.open('rb') as fh, mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as mm:
            for ci in chunk_indexes:
                want = [c for c in ci.message_index_offsets if c in cids]
                if want:
                    records = np.frombuffer(_chunk_records(mm, ci), dtype=np.uint8)
                    indexes = []
                    for cid in want:
                        idx = _message_index(mm, ci.message_index_offsets[cid])
                        if len(idx):
                            indexes.append((cids[cid], idx))
                    yield IndexedChunk(records, indexes)
                if progress:
                    progress(1)


def _read_unindexed(f: Path, cids: dict[int, str], parts: dict[str, list]) -> None:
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
