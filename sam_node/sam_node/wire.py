"""Fixed-layout fast path for the control loop's serialized messages (CDR bytes in, numbers out, and back).

Why it exists: rclpy turns every message it takes into Python objects (one class instance per
nested message, one property setter per field) and every message it publishes back into C. That
conversion is a sizeable share of the CPU a message costs a node, it does not shrink with the
message, and the loop's hot topics carry one message per control cycle in every process
(``bench/bench_wire.py`` measures both paths, per message received and published:
docs/performance.md, keys ``wire_*``). So the loop's nodes take and publish those topics
serialized, through this module (their comments say "serialized: the fast path of
sam_node.wire"), with the types and QoS unchanged.

The loop's topics carry messages whose layout never changes from one message to the next (the
same frame_id, the same joint names, the same array lengths), so their numbers sit at the same
offsets in every message. A :class:`FixedLayout` is learnt from one serialized message and
proven on it against rclpy's own deserializer; after that:

- :meth:`FixedLayout.unpack` checks that a message has the layout's length and exactly its fixed
  bytes (every string with its length prefix, every sequence count: together they determine every
  offset) and unpacks all its numbers in one ``struct`` call, or returns None (a different frame,
  different or reordered joint names, other array lengths, a truncated message), and the caller
  deserializes with rclpy and runs its full checks;
- :meth:`FixedLayout.pack` writes the numbers into a copy of the learnt message and returns the
  bytes ``Publisher.publish`` sends as they are: exactly what rmw_fastrtps puts on the wire for
  the same message object (the end of the last field; ``serialize_message``'s buffer can be up
  to 7 bytes per empty sequence longer), with the padding zeroed.

The wire format is what rmw_fastrtps writes: plain CDR (XCDR1), little or big endian by the
encapsulation header, primitives aligned to their size (at most 8) relative to the end of the
4-byte header, strings and sequences prefixed by a uint32 length (strings count their NUL). Padding
bytes are never compared (the serializer need not clear them). rclpy only serializes here (no node,
no context needed): learning a layout is ROS-free.
"""

from __future__ import annotations

import importlib
import math
import struct
from dataclasses import dataclass
from typing import Any

#: rosidl basic type -> struct format character and size
_BASIC: dict[str, tuple[str, int]] = {
    'boolean': ('?', 1), 'octet': ('B', 1), 'char': ('B', 1), 'uint8': ('B', 1), 'int8': ('b', 1),
    'int16': ('h', 2), 'uint16': ('H', 2), 'int32': ('i', 4), 'uint32': ('I', 4),
    'int64': ('q', 8), 'uint64': ('Q', 8), 'float': ('f', 4), 'double': ('d', 8),
}
_HEADER = 4  #: the encapsulation header before the CDR body


class LayoutUnsupported(ValueError):
    """The message holds a type the fast path does not decode (wide strings, long double)."""


@dataclass(frozen=True)
class Leaf:
    """``count`` numbers of one basic type at ``offset`` (absolute, header included)."""

    path: str
    offset: int
    fmt: str
    count: int
    size: int


class _Walker:
    """Walks one serialized message along its type, recording numeric leaves and fixed regions."""

    def __init__(self, raw: bytes, endian: str) -> None:
        self.raw = raw
        self.u32 = struct.Struct(endian + 'I')
        self.pos = 0  #: relative to the end of the encapsulation header
        self.leaves: list[Leaf] = []
        self.fixed: list[tuple[int, int]] = []  #: absolute [start, end) of length prefixes and strings
        self.empty = 0  #: empty sequences of numbers

    def align(self, n: int) -> None:
        self.pos += -self.pos % n

    def length(self) -> int:
        self.align(4)
        start = _HEADER + self.pos
        if start + 4 > len(self.raw):
            raise ValueError('message shorter than its layout')
        (n,) = self.u32.unpack_from(self.raw, start)
        self.fixed.append((start, start + 4))
        self.pos += 4
        return int(n)

    def message(self, cls: type, path: str) -> None:
        for (name, _), t in zip(cls.get_fields_and_field_types().items(), cls.SLOT_TYPES, strict=True):
            self.value(t, f'{path}{name}')

    def value(self, t: Any, path: str) -> None:
        from rosidl_parser import definition as d

        if isinstance(t, d.NamespacedType):
            self.message(_message_class(t), path + '.')
        elif isinstance(t, d.BasicType):
            self.numbers(t, path, 1)
        elif isinstance(t, (d.UnboundedString, d.BoundedString)):
            start = _HEADER + self.pos + (-self.pos % 4)
            n = self.length()
            if _HEADER + self.pos + n > len(self.raw):
                raise ValueError('message shorter than its layout')
            self.fixed[-1] = (start, _HEADER + self.pos + n)
            self.pos += n
        elif isinstance(t, d.AbstractNestedType):  # Array, BoundedSequence, UnboundedSequence
            n = t.size if isinstance(t, d.Array) else self.length()
            vt = t.value_type
            if isinstance(vt, d.BasicType):
                self.numbers(vt, path, n)
            else:
                for i in range(n):
                    self.value(vt, f'{path}[{i}]')
        else:
            raise LayoutUnsupported(f'{path}: type {t!r} is not decoded by the fixed-layout fast path')

    def numbers(self, t: Any, path: str, n: int) -> None:
        if t.typename not in _BASIC:
            raise LayoutUnsupported(f'{path}: {t.typename} is not decoded by the fixed-layout fast path')
        fmt, size = _BASIC[t.typename]
        if n:  # Fast-CDR does not align an empty sequence's (absent) data
            self.align(size)
            self.leaves.append(Leaf(path, _HEADER + self.pos, fmt, n, size))
            self.pos += n * size
        else:
            self.empty += 1
        if _HEADER + self.pos > len(self.raw):
            raise ValueError('message shorter than its layout')


def _message_class(t: Any) -> type:
    return getattr(importlib.import_module('.'.join(t.namespaces)), t.name)


def _merge(regions: list[tuple[int, int]]) -> list[tuple[int, int]]:
    out: list[tuple[int, int]] = []
    for s, e in regions:
        if out and out[-1][1] == s:
            out[-1] = (out[-1][0], e)
        else:
            out.append((s, e))
    return out


class FixedLayout:
    """The byte layout of one serialized message of ``msg_class``; see the module docstring.

    The numbers come out (and go in) as one flat tuple in field order; :meth:`span` gives a field's
    slice of it (``'header.stamp.sec'``, ``'position'``, ``'wrench.force.x'``).
    """

    def __init__(self, msg_class: type, raw: bytes) -> None:
        if len(raw) < _HEADER or raw[0] != 0 or raw[1] not in (0, 1):
            raise ValueError('not a plain-CDR serialized message (encapsulation header)')
        endian = '<' if raw[1] == 1 else '>'
        w = _Walker(raw, endian)
        w.message(msg_class, '')
        self.msg_class = msg_class
        # rclpy's serialize_message sizes its buffer by an estimate that aligns each empty sequence's
        # data and the end: up to 7 bytes for each may follow the data there, never on the wire
        slack = 7 * (1 + w.empty)
        if not 0 <= len(raw) - (_HEADER + w.pos) <= slack:
            raise ValueError(f'{msg_class.__name__}: the walk ends at {_HEADER + w.pos} bytes, the message has {len(raw)}')
        #: the message's length: the end of its last field, what rmw_fastrtps sends
        self.size = _HEADER + w.pos
        self._max_size = self.size + slack
        self.leaves = tuple(w.leaves)
        #: the bytes every message of this layout carries unchanged, as (offset, bytes)
        self.fixed = tuple((s, raw[s:e]) for s, e in _merge(w.fixed))
        self.fixed = ((0, raw[:_HEADER]), *self.fixed)
        # what pack() fills in: the fixed bytes and the learnt numbers, padding zeroed (as the CDR
        # serializers that clear it write it; serialize_message leaves it uninitialised)
        template = bytearray(self.size)
        for off, b in self.fixed:
            template[off:off + len(b)] = b
        for leaf in self.leaves:
            end = leaf.offset + leaf.count * leaf.size
            template[leaf.offset:end] = raw[leaf.offset:end]
        self.template = bytes(template)
        fmt, pos = endian, 0
        self._spans: dict[str, slice] = {}
        k = 0
        # the numbers in one struct: pad bytes ('x') over everything between them
        groups: list[tuple[int, list[Leaf]]] = []
        for leaf in self.leaves:
            fmt += f'{leaf.offset - pos}x' if leaf.offset > pos else ''
            fmt += f'{leaf.count}{leaf.fmt}'
            pos = leaf.offset + leaf.count * leaf.size
            self._spans[leaf.path] = slice(k, k + leaf.count)
            k += leaf.count
            if groups and groups[-1][0] + sum(x.count * x.size for x in groups[-1][1]) == leaf.offset:
                groups[-1][1].append(leaf)
            else:
                groups.append((leaf.offset, [leaf]))
        self.n_values = k
        self._unpack = struct.Struct(fmt).unpack_from
        #: contiguous runs of numbers for packing: (struct, offset, first value, end value)
        self._pack_groups = []
        k = 0
        for off, ls in groups:
            n = sum(x.count for x in ls)
            self._pack_groups.append((struct.Struct(endian + ''.join(f'{x.count}{x.fmt}' for x in ls)), off, k, k + n))
            k += n

    @classmethod
    def learn(cls, msg_class: type, raw: bytes, msg: Any = None) -> FixedLayout | None:
        """The layout of ``raw``, proven against rclpy's deserializer on it (``msg``: ``raw`` already
        deserialized); None when it cannot be used."""
        try:
            layout = cls(msg_class, raw)
        except (ValueError, struct.error):
            return None
        if msg is None:
            from rclpy.serialization import deserialize_message

            msg = deserialize_message(raw, msg_class)
        return layout if layout.matches(msg, raw) else None

    @classmethod
    def of_message(cls, msg: Any) -> FixedLayout:
        """The layout of ``msg`` as rclpy serializes it (a publisher's template)."""
        from rclpy.serialization import serialize_message

        layout = cls.learn(type(msg), serialize_message(msg))
        if layout is None:
            raise LayoutUnsupported(f'{type(msg).__name__}: no fixed layout for this message')
        return layout

    def matches(self, msg: Any, raw: bytes) -> bool:
        """True when :meth:`unpack` of ``raw`` gives exactly the numbers of ``msg`` (NaN equal to NaN)."""
        values = self.unpack(raw)
        if values is None:
            return False
        for leaf in self.leaves:
            got = values[self._spans[leaf.path]]
            want = _get(msg, leaf.path)
            want = [want] if leaf.count == 1 and not hasattr(want, '__len__') else list(want)
            if len(want) != len(got):
                return False
            for a, b in zip(got, want, strict=True):
                if not (a == b or (isinstance(a, float) and math.isnan(a) and math.isnan(b))):
                    return False
        return True

    @property
    def paths(self) -> frozenset[str]:
        """The numeric fields of this layout (an empty sequence has none)."""
        return frozenset(self._spans)

    def span(self, path: str) -> slice:
        """The slice of the flat value tuple holding field ``path``: a number, an array, or a nested
        message (all its numbers: they are contiguous). KeyError when it holds none."""
        s = self._spans.get(path)
        if s is not None:
            return s
        inside = [sl for p, sl in self._spans.items() if p.startswith((path + '.', path + '['))]
        if not inside:
            raise KeyError(path)
        return slice(inside[0].start, inside[-1].stop)

    def unpack(self, raw: bytes) -> tuple | None:
        """Every number of ``raw`` in field order, or None when ``raw`` does not have this layout.

        ``raw`` is as long as the layout (as every publisher sends it), or has up to the slack
        that ``serialize_message`` leaves after the data; its fixed bytes (every string with its
        length, every sequence count) decide the rest."""
        if not self.size <= len(raw) <= self._max_size:
            return None
        for off, b in self.fixed:
            if not raw.startswith(b, off):
                return None
        return self._unpack(raw)

    def pack(self, values: tuple | list) -> bytes:
        """The learnt message with its numbers replaced by ``values`` (flat, in field order)."""
        if len(values) != self.n_values:
            raise ValueError(f'{self.msg_class.__name__}: {len(values)} values for a layout of {self.n_values}')
        buf = bytearray(self.template)
        for st, off, a, b in self._pack_groups:
            st.pack_into(buf, off, *values[a:b])
        return bytes(buf)


class RawInput:
    """One subscription's serialized messages: unpacked with the layout last learnt, the rest left to rclpy.

    The nodes subscribe with ``raw=True`` and, per message::

        v = self._in.unpack(raw)
        if v is None:  # the first message, or another layout: rclpy and the node's full checks
            msg = self._in.deserialize(raw)
            if <msg accepted>:
                self._in.learn(raw, msg)  # its successors take the fast path
            return
        <the numbers: v[span] for span in self._in.spans, self._in.stamp(v)>

    ``fields``: the fields the node reads; :attr:`spans` holds their slices of the unpacked values
    (a nested message's are all its numbers; a field without numbers, e.g. an empty sequence, is
    an empty slice).
    """

    def __init__(self, msg_class: type, *fields: str) -> None:
        self.msg_class = msg_class
        self.fields = fields
        self.layout: FixedLayout | None = None
        self.spans: tuple[slice, ...] = ()
        self._sec = -1

    def unpack(self, raw: bytes) -> tuple | None:
        """The numbers of ``raw`` if it has the learnt layout, else None."""
        layout = self.layout
        return layout.unpack(raw) if layout is not None else None

    def deserialize(self, raw: bytes) -> Any:
        from rclpy.serialization import deserialize_message

        return deserialize_message(raw, self.msg_class)

    def learn(self, raw: bytes, msg: Any = None) -> None:
        """Take the layout of ``raw`` (``msg``: it deserialized) for the messages that follow;
        none when it has no usable one (they all go through rclpy then)."""
        layout = FixedLayout.learn(self.msg_class, raw, msg)
        if layout is not None:
            self.spans = tuple(_span_or_empty(layout, f) for f in self.fields)
            self._sec = layout.span('header.stamp.sec').start if 'header.stamp.sec' in layout.paths else -1
        self.layout = layout

    def stamp(self, values: tuple) -> tuple[int, int]:
        """``header.stamp`` (sec, nanosec) of unpacked ``values``."""
        i = self._sec
        if i < 0:
            raise KeyError(f'{self.msg_class.__name__} has no header.stamp')
        return values[i], values[i + 1]


def _span_or_empty(layout: FixedLayout, path: str) -> slice:
    try:
        return layout.span(path)
    except KeyError:
        return slice(0, 0)


def _get(msg: Any, path: str) -> Any:
    for part in path.split('.'):
        if part.endswith(']'):
            name, idx = part[:-1].split('[')
            msg = getattr(msg, name)[int(idx)]
        else:
            msg = getattr(msg, part)
    return msg


__all__ = ['FixedLayout', 'LayoutUnsupported', 'Leaf', 'RawInput']


_CLOCK_LE, _CLOCK_BE = struct.Struct('<iI'), struct.Struct('>iI')


def clock_ns(raw: bytes) -> int | None:
    """The time of a serialized ``rosgraph_msgs/Clock`` [ns] (CDR: 4-byte header, then
    builtin_interfaces/Time: int32 sec, uint32 nanosec), None if it is too short to be one."""
    if len(raw) < 12:
        return None
    sec, nanosec = (_CLOCK_LE if raw[1] == 1 else _CLOCK_BE).unpack_from(raw, 4)
    return sec * 1_000_000_000 + nanosec
