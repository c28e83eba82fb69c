"""Vectorised CDR decoding and encoding of fixed-layout topics (no rclpy, no per-message Python).

A topic such as ``/sam/winch/joint_states`` sends messages that all share one byte layout:
same joint names, same array lengths, so every field sits at the same offset in every
message. :func:`compile_layout` walks one sample message (XCDR1 little endian, alignment
relative to the 4-byte encapsulation header, as rmw_fastrtps writes it) and records the
offset of every leaf field and of every length prefix (string lengths, sequence counts).
If every message of the topic has the same size and the same length prefixes, the offsets
are identical for all of them (each offset is a function of the prefixes before it), and a
field of all ``n`` messages is one numpy slice of the ``(n, size)`` payload array. When the
check fails (:class:`LayoutError`), :func:`decode_fields` falls back to rosbags' per-message
deserialiser, with the same output.

Field paths: ``header.stamp.sec``, ``position`` (a float64[] -> (n, k)), ``ee_error`` (float64[6]),
``drives[1].current``, ``name`` (string[] -> list of per-message tuples of str).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .errors import LayoutError, UnknownTypeError

#: (numpy dtype, size) of the ROS 2 base types.
BASE_TYPES: dict[str, np.dtype] = {
    'bool': np.dtype('?'), 'byte': np.dtype('u1'), 'char': np.dtype('u1'), 'octet': np.dtype('u1'),
    'int8': np.dtype('i1'), 'uint8': np.dtype('u1'), 'int16': np.dtype('<i2'), 'uint16': np.dtype('<u2'),
    'int32': np.dtype('<i4'), 'uint32': np.dtype('<u4'), 'int64': np.dtype('<i8'), 'uint64': np.dtype('<u8'),
    'float32': np.dtype('<f4'), 'float64': np.dtype('<f8'),
}
CDR_LE = b'\x00\x01'


@dataclass(frozen=True)
class Leaf:
    """A leaf field at a fixed offset: ``count`` numbers of ``dtype``, or strings."""

    path: str
    offset: int  #: byte offset in the message (including the 4-byte encapsulation header)
    dtype: np.dtype | None  #: None for strings
    count: int  #: number of elements (1 for a scalar)
    vector: bool  #: True for arrays/sequences (decoded as (n, count))
    strings: tuple[tuple[int, int], ...] = ()  #: (offset, length) of each string (strings only)


@dataclass
class Layout:
    """Byte layout of one message, valid for every message with the same size and prefixes."""

    msgtype: str
    size: int
    leaves: dict[str, Leaf] = field(default_factory=dict)
    prefix_positions: list[int] = field(default_factory=list)  #: offsets of uint32 length prefixes
    sample: bytes = b''

    def check(self, payload: np.ndarray) -> None:
        """Raise LayoutError unless every row of ``payload`` (n, size) has this layout."""
        if payload.ndim != 2 or payload.shape[1] != self.size:
            msg = f'{self.msgtype}: messages have {payload.shape[1:]} bytes, the layout {self.size}'
            raise LayoutError(msg)
        self.check_rows(payload)

    def check_rows(self, rows: np.ndarray) -> None:
        """Raise LayoutError unless every row of ``rows`` (n, size) shares the sample's prefixes."""
        if self.sample[:2] != CDR_LE:
            msg = f'{self.msgtype}: not little-endian CDR'
            raise LayoutError(msg)
        if not len(rows):
            return
        # the encapsulation header, then every uint32 length prefix: equal prefixes = equal offsets
        pos = np.array([0, 1] + [p + k for p in self.prefix_positions for k in range(4)], dtype=np.int64)
        if not np.all(rows[:, pos] == np.frombuffer(self.sample, dtype=np.uint8)[pos]):
            msg = f'{self.msgtype}: messages differ in string or sequence lengths'
            raise LayoutError(msg)


class _Walker:
    def __init__(self, typestore: Any, data: bytes) -> None:
        self.ts = typestore
        self.data = data
        self.pos = 4
        self.layout_leaves: dict[str, Leaf] = {}
        self.prefixes: list[int] = []

    def align(self, n: int) -> None:
        self.pos += (-(self.pos - 4)) % n

    def u32(self) -> int:
        self.align(4)
        self.prefixes.append(self.pos)
        v = int.from_bytes(self.data[self.pos:self.pos + 4], 'little')
        self.pos += 4
        return v

    def string(self) -> tuple[int, int]:
        n = self.u32()  # length including the terminating NUL
        off = self.pos
        self.pos += n
        return off, max(0, n - 1)

    def message(self, msgtype: str, prefix: str) -> None:
        try:
            _consts, fields = self.ts.fielddefs[msgtype]
        except KeyError as exc:
            raise UnknownTypeError(msgtype, 'not in the typestore built from the bag') from exc
        for name, desc in fields:
            self.field(f'{prefix}{name}', desc)

    def field(self, path: str, desc: tuple) -> None:
        from rosbags.interfaces import Nodetype

        kind, arg = desc
        if kind == Nodetype.BASE:
            typ = arg[0]
            if typ == 'string' or typ == 'wstring':
                s = self.string()
                self.layout_leaves[path] = Leaf(path, s[0], None, 1, False, (s,))
            else:
                dt = BASE_TYPES[typ]
                self.align(dt.itemsize)
                self.layout_leaves[path] = Leaf(path, self.pos, dt, 1, False)
                self.pos += dt.itemsize
        elif kind == Nodetype.NAME:
            self.message(arg, f'{path}.')
        elif kind in (Nodetype.ARRAY, Nodetype.SEQUENCE):
            elem, length = arg
            n = length if kind == Nodetype.ARRAY else self.u32()
            ekind, earg = elem
            if ekind == Nodetype.BASE and earg[0] not in ('string', 'wstring'):
                dt = BASE_TYPES[earg[0]]
                if n:  # an empty sequence is not aligned (Fast CDR, rosbags)
                    self.align(dt.itemsize)
                self.layout_leaves[path] = Leaf(path, self.pos, dt, n, True)
                self.pos += dt.itemsize * n
            elif ekind == Nodetype.BASE:
                strings = tuple(self.string() for _ in range(n))
                self.layout_leaves[path] = Leaf(path, strings[0][0] if strings else self.pos, None, n, True, strings)
            else:
                for i in range(n):
                    self.field(f'{path}[{i}]', elem)
        else:  # pragma: no cover - rosbags has no other node types
            msg = f'unsupported field kind {kind} at {path}'
            raise LayoutError(msg)


def compile_layout(typestore: Any, msgtype: str, sample: bytes) -> Layout:
    """Layout of ``sample`` (one CDR message of ``msgtype``) for vectorised access."""
    if sample[:2] != CDR_LE:
        msg = f'{msgtype}: sample is not little-endian CDR (header {sample[:4]!r})'
        raise LayoutError(msg)
    w = _Walker(typestore, sample)
    w.message(msgtype, '')
    # rmw_fastrtps hands out buffers padded to the worst-case alignment: up to 8 trailing bytes
    if not (len(sample) - 8 <= w.pos <= len(sample)):
        msg = f'{msgtype}: layout walk ended at byte {w.pos}, the message has {len(sample)}'
        raise LayoutError(msg)
    return Layout(msgtype, len(sample), w.layout_leaves, w.prefixes, bytes(sample))


def message_rows(buf: np.ndarray, start: np.ndarray, size: int) -> np.ndarray:
    """(n, size) copy of the ``size``-byte messages at offsets ``start`` of the 1-D ``buf``.

    A row gather on a sliding-window view of ``buf``: one contiguous copy per message, no
    (n, size) index array (which would cost 8x the data).
    """
    if len(buf) < size:
        return np.zeros((0, size), dtype=np.uint8)
    window = np.lib.stride_tricks.as_strided(buf, shape=(len(buf) - size + 1, size), strides=(1, 1),
                                             writeable=False)
    return window[start]


def _numeric(rows: np.ndarray, leaf: Leaf) -> np.ndarray:
    assert leaf.dtype is not None
    nbytes = leaf.dtype.itemsize * leaf.count
    block = np.ascontiguousarray(rows[:, leaf.offset:leaf.offset + nbytes])
    out = block.view(leaf.dtype).reshape(len(rows), leaf.count)
    return out if leaf.vector else out[:, 0]


def _strings(rows: np.ndarray, leaf: Leaf) -> list:
    if not len(rows):
        return []
    first = [bytes(rows[0, o:o + n]).decode() for o, n in leaf.strings]
    lo = min((o for o, _ in leaf.strings), default=0)
    hi = max((o + n for o, n in leaf.strings), default=0)
    if hi > lo and not np.all(rows[:, lo:hi] == rows[0, lo:hi]):
        per_row = [[bytes(r[o:o + n]).decode() for o, n in leaf.strings] for r in rows]
        return [tuple(r) for r in per_row] if leaf.vector else [r[0] for r in per_row]
    return [tuple(first) if leaf.vector else first[0]] * len(rows)  # the common case: one value


def decode_rows(layout: Layout, rows: np.ndarray, fields: Iterable[str]) -> dict[str, Any]:
    """Decode ``fields`` of the messages ``rows`` (n, layout.size), after checking the layout."""
    layout.check_rows(rows)
    out: dict[str, Any] = {}
    for f in fields:
        leaf = layout.leaves.get(f)
        if leaf is None:
            msg = f'{layout.msgtype} has no leaf field {f!r} (fields: {", ".join(layout.leaves)})'
            raise LayoutError(msg)
        out[f] = _strings(rows, leaf) if leaf.dtype is None else _numeric(rows, leaf)
    return out


def decode_at(layout: Layout, buf: np.ndarray, start: np.ndarray, fields: Iterable[str]) -> dict[str, Any]:
    """Decode ``fields`` of the messages of ``layout.size`` bytes at offsets ``start`` of ``buf`` (checked)."""
    return decode_rows(layout, message_rows(buf, start, layout.size), fields)


def decode_layout(layout: Layout, payload: np.ndarray, fields: Iterable[str]) -> dict[str, Any]:
    """Decode ``fields`` of all rows of ``payload`` (n, size) with a checked layout."""
    if payload.ndim != 2 or payload.shape[1] != layout.size:
        msg = f'{layout.msgtype}: messages have {payload.shape[1:]} bytes, the layout {layout.size}'
        raise LayoutError(msg)
    return decode_rows(layout, payload, fields)


def concat_columns(parts: list[dict[str, Any]], fields: Iterable[str], msgtype: str = '') -> dict[str, Any]:
    """Join per-chunk decoded columns (arrays are concatenated, lists of strings joined)."""
    out: dict[str, Any] = {}
    for f in fields:
        vals = [p[f] for p in parts]
        if not vals:
            out[f] = np.zeros(0)
        elif isinstance(vals[0], list):
            out[f] = [x for v in vals for x in (v if isinstance(v, list) else list(v))]
        else:
            try:
                out[f] = np.concatenate([np.asarray(v) for v in vals])
            except ValueError as exc:
                msg = f'{msgtype}.{f}: the length changes between messages, cannot make a column'
                raise LayoutError(msg) from exc
    return out


def _get_path(msg: Any, path: str) -> Any:
    obj = msg
    for part in path.split('.'):
        if '[' in part:
            name, rest = part.split('[', 1)
            obj = getattr(obj, name)
            for idx in rest.rstrip(']').split(']['):
                obj = obj[int(idx)]
        else:
            obj = getattr(obj, part)
    return obj


def decode_slow(typestore: Any, msgtype: str, messages: Sequence[bytes], fields: Iterable[str],
                progress: Callable[[int], None] | None = None) -> dict[str, Any]:
    """Per-message fallback of :func:`decode_fields` (rosbags deserialiser), same output."""
    fields = list(fields)
    cols: dict[str, list] = {f: [] for f in fields}
    for k, raw in enumerate(messages):
        m = typestore.deserialize_cdr(raw, msgtype)
        for f in fields:
            try:
                cols[f].append(_get_path(m, f))
            except (AttributeError, IndexError) as exc:
                msg = f'{msgtype} has no field {f!r}'
                raise LayoutError(msg) from exc
        if progress and k % 10000 == 9999:
            progress(10000)
    out: dict[str, Any] = {}
    for f, vals in cols.items():
        if vals and isinstance(vals[0], str):
            out[f] = vals
        elif vals and isinstance(vals[0], list) and (not vals[0] or isinstance(vals[0][0], str)):
            out[f] = [tuple(v) for v in vals]
        else:
            try:
                out[f] = np.asarray(vals)
            except ValueError as exc:
                msg = f'{msgtype}.{f}: the length changes between messages, cannot make a column'
                raise LayoutError(msg) from exc
    return out


def decode_fields(typestore: Any, msgtype: str, payload: np.ndarray | list[bytes], fields: Iterable[str],
                  progress: Callable[[int], None] | None = None) -> dict[str, Any]:
    """Decode ``fields`` of every message of one topic: vectorised when the layout allows, else per message."""
    fields = list(fields)
    if isinstance(payload, np.ndarray) and len(payload):
        try:
            layout = compile_layout(typestore, msgtype, payload[0].tobytes())
            return decode_layout(layout, payload, fields)
        except LayoutError:
            pass
    rows = [r.tobytes() for r in payload] if isinstance(payload, np.ndarray) else payload
    return decode_slow(typestore, msgtype, rows, fields, progress)


def encode_rows(layout: Layout, n: int, values: dict[str, np.ndarray]) -> np.ndarray:
    """``n`` messages (n, size) uint8: the layout's sample with numeric ``values`` written in.

    ``values[path]`` has shape (n,) for scalars or (n, count) for arrays; other fields keep
    the sample's content. The inverse of :func:`decode_layout`, used to synthesise bags fast.
    """
    out = np.tile(np.frombuffer(layout.sample, dtype=np.uint8), (n, 1))
    for path, v in values.items():
        leaf = layout.leaves.get(path)
        if leaf is None or leaf.dtype is None:
            msg = f'{layout.msgtype}: {path!r} is not a numeric leaf'
            raise LayoutError(msg)
        a = np.ascontiguousarray(np.asarray(v, dtype=leaf.dtype).reshape(n, leaf.count))
        out[:, leaf.offset:leaf.offset + a.itemsize * leaf.count] = a.view(np.uint8).reshape(n, -1)
    return out
