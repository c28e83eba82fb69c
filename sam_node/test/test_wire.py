"""sam_node.wire: the fixed-layout fast path agrees with rclpy's (de)serializer, and refuses
every message whose layout differs from the learnt one.

The property tests (hypothesis, at the end) cover every type the fast path packs or unpacks:

- sensor_msgs/JointState: sam_sim publishes (name, position, velocity, effort) and unpacks the
  effort command; sam_wbc publishes the effort command and unpacks the joint state;
- geometry_msgs/WrenchStamped: sam_wbc publishes the platform force, sam_admittance unpacks it;
- sam_msgs/PlatformReference: sam_admittance publishes it, sam_wbc unpacks it;
- sam_msgs/WinchCommand: sam_admittance publishes it, sam_winch_driver unpacks it;
- sam_msgs/WinchStatus (with DriveStatus: uint8/uint16/int32/bool/float64 between strings) and
  sam_msgs/WbcState (fixed arrays, a string sequence): loop messages with a layout (not on the
  fast path);
- rosgraph_msgs/Clock through ``clock_ns``.

rclpy's ``serialize_message`` leaves the alignment padding (and the worst-case slack after the
last field) uninitialised, as Fast-CDR does not write it: "byte-exact" is every byte but those,
each of which is proven to be ignored by rclpy's deserializer.
"""

from __future__ import annotations

import importlib
import math
import random
import struct

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from builtin_interfaces.msg import Time
from geometry_msgs.msg import WrenchStamped
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from rosidl_parser import definition as d
from sensor_msgs.msg import JointState
from std_msgs.msg import Header

from sam_node.wire import FixedLayout, clock_ns
from sam_msgs.msg import DriveStatus, PlatformReference, WbcState, WinchCommand, WinchStatus

NAMES = [f'lwr_joint_{i}' for i in range(1, 8)]


def _js(q=None, names=NAMES, frame='', sec=12, nanosec=345, n_vel=7) -> JointState:
    m = JointState(name=list(names))
    m.header.frame_id = frame
    m.header.stamp.sec, m.header.stamp.nanosec = sec, nanosec
    rng = np.random.default_rng(0)
    m.position = (rng.normal(size=7) if q is None else np.asarray(q, dtype=float)).tolist()
    m.velocity = rng.normal(size=n_vel).tolist()
    m.effort = rng.normal(size=7).tolist()
    return m


def test_unpack_gives_the_numbers_rclpy_deserializes():
    m = _js(frame='hook')
    raw = serialize_message(m)
    layout = FixedLayout.learn(JointState, raw)
    assert layout is not None
    v = layout.unpack(raw)
    assert v[layout.span('header.stamp.sec')] == (12,)
    assert v[layout.span('header.stamp.nanosec')] == (345,)
    for f in ('position', 'velocity', 'effort'):
        assert list(v[layout.span(f)]) == list(getattr(m, f))


def test_every_message_with_the_layout_unpacks_and_packs_like_rclpy():
    layout = FixedLayout.of_message(_js())
    rng = np.random.default_rng(1)
    for _ in range(50):
        m = _js(q=rng.normal(size=7) * 10, sec=int(rng.integers(0, 2**31 - 1)), nanosec=int(rng.integers(0, 10**9)))
        raw = serialize_message(m)
        v = layout.unpack(raw)
        assert v is not None
        back = deserialize_message(layout.pack(v), JointState)
        assert back == m
        assert layout.pack(v)[4:] == raw[4:] or deserialize_message(raw, JointState) == back


def test_random_layouts_are_learnt_and_round_trip():
    rnd = random.Random(2)
    for _ in range(200):
        m = JointState(name=['x' * rnd.randint(0, 13) for _ in range(rnd.randint(0, 8))],
                       position=[rnd.uniform(-9, 9) for _ in range(rnd.randint(0, 8))],
                       velocity=[rnd.uniform(-9, 9) for _ in range(rnd.randint(0, 3))],
                       effort=[rnd.uniform(-9, 9) for _ in range(rnd.randint(0, 8))])
        m.header.frame_id = 'f' * rnd.randint(0, 9)
        raw = serialize_message(m)
        layout = FixedLayout.learn(JointState, raw)
        assert layout is not None, m
        assert deserialize_message(layout.pack(layout.unpack(raw)), JointState) == m


@pytest.mark.parametrize('msg', [WrenchStamped(), PlatformReference(), WinchCommand(length=[0.9, 1.0, 1.1]),
                                 WinchCommand(), WinchStatus(drives=[DriveStatus(), DriveStatus(), DriveStatus()]),
                                 WbcState()], ids=lambda m: type(m).__name__)
def test_the_loop_messages_have_a_layout(msg):
    raw = serialize_message(msg)
    layout = FixedLayout.learn(type(msg), raw)
    assert layout is not None
    values = list(layout.unpack(raw))
    # change every number (bools stay bools): the packed message deserializes to exactly them
    values = [(not x) if isinstance(x, bool) else x + 1 for x in values]
    back = deserialize_message(layout.pack(values), type(msg))
    assert list(FixedLayout.of_message(back).unpack(serialize_message(back))) == values


@pytest.mark.parametrize('change', ['reordered_names', 'renamed_joint', 'other_frame', 'short_position',
                                    'no_velocity', 'truncated', 'extended'])
def test_another_layout_is_refused(change):
    """Each of these needs rclpy and the full checks: unpack must not pass it off as the learnt one."""
    layout = FixedLayout.of_message(_js())
    if change == 'reordered_names':
        raw = serialize_message(_js(names=[NAMES[1], NAMES[0], *NAMES[2:]]))  # same lengths, same size
    elif change == 'renamed_joint':
        raw = serialize_message(_js(names=[*NAMES[:6], 'lwr_joint_8']))
    elif change == 'other_frame':
        raw = serialize_message(_js(frame='x'))
    elif change == 'short_position':
        m = _js()
        m.position = m.position[:6]
        raw = serialize_message(m)
    elif change == 'no_velocity':
        raw = serialize_message(_js(n_vel=0))
    elif change == 'truncated':
        raw = serialize_message(_js())[:-8]
    else:
        raw = serialize_message(_js()) + b'\0' * 8
    assert layout.unpack(raw) is None


def test_non_finite_numbers_pass_through_for_the_caller_to_check():
    m = _js()
    m.position[2] = math.nan
    m.velocity[0] = math.inf
    layout = FixedLayout.of_message(_js())
    v = layout.unpack(serialize_message(m))
    assert v is not None
    assert math.isnan(v[layout.span('position')][2]) and v[layout.span('velocity')][0] == math.inf
    assert FixedLayout.learn(JointState, serialize_message(m)) is not None  # NaN equals NaN in the proof


def test_pack_refuses_the_wrong_number_of_values():
    layout = FixedLayout.of_message(_js())
    with pytest.raises(ValueError, match='values'):
        layout.pack((1, 2, 3.0))


def test_not_a_cdr_message_is_not_learnt():
    assert FixedLayout.learn(JointState, b'') is None
    assert FixedLayout.learn(JointState, b'\x07\x07\x00\x00' + bytes(40)) is None


def test_a_nested_message_spans_all_its_numbers():
    layout = FixedLayout.of_message(PlatformReference())
    assert layout.span('position') == slice(2, 5)
    assert layout.span('acceleration') == slice(8, 11)
    with pytest.raises(KeyError):
        layout.span('nothing')


def test_raw_input_follows_the_learnt_layout_and_leaves_the_rest_to_rclpy():
    from sam_node.wire import RawInput

    inp = RawInput(WinchCommand, 'length', 'velocity')
    cmd = WinchCommand(length=[0.9, 1.0, 1.1])
    cmd.header.stamp.sec, cmd.header.stamp.nanosec = 7, 8
    raw = serialize_message(cmd)
    assert inp.unpack(raw) is None  # nothing learnt yet
    msg = inp.deserialize(raw)
    assert msg == cmd
    inp.learn(raw, msg)
    v = inp.unpack(raw)
    lengths, rates = inp.spans
    assert list(v[lengths]) == [0.9, 1.0, 1.1] and list(v[rates]) == []  # an empty sequence: empty slice
    assert inp.stamp(v) == (7, 8)
    assert inp.unpack(serialize_message(WinchCommand(length=[1.0, 1.0]))) is None  # other lengths
    inp.learn(b'')  # no usable layout: every message goes to rclpy again
    assert inp.layout is None and inp.unpack(raw) is None


# --- property tests: random messages of every type the fast path packs (see the module docstring) ---

#: the layouts the product packs and unpacks (each type is also drawn with random strings and lengths)
PRODUCT_SHAPES = {
    JointState: [JointState(name=NAMES, position=[0.0] * 7, velocity=[0.0] * 7, effort=[0.0] * 7),
                 JointState(name=NAMES, effort=[0.0] * 7)],
    WrenchStamped: [WrenchStamped(header=Header(frame_id='hook'))],
    PlatformReference: [PlatformReference(header=Header(frame_id='hook'))],
    WinchCommand: [WinchCommand(length=[0.0] * 3, velocity=[0.0] * 3), WinchCommand(length=[0.0] * 3)],
    WinchStatus: [WinchStatus(drives=[DriveStatus(name=f'winch_{i}', nmt_state='OPERATIONAL',
                                                  state_name='Operation enabled') for i in (1, 2, 3)])],
    WbcState: [WbcState(header=Header(frame_id='world'), tasks_enabled=['ee', 'com', 'elbow'])],
}
MAX_SEQUENCE = 6
TEXT = st.text(st.characters(min_codepoint=1, max_codepoint=127), max_size=16)  # ASCII, no NUL, empty too
_INT_BITS = {'int8': 8, 'int16': 16, 'int32': 32, 'int64': 64}
_UINT_BITS = {'uint8': 8, 'uint16': 16, 'uint32': 32, 'uint64': 64}


def _number(t: d.BasicType) -> st.SearchStrategy:
    """Any value of a basic type: every double (NaN, +-inf, -0.0, subnormals), every integer in range."""
    name = t.typename
    if name == 'boolean':
        return st.booleans()
    if name == 'double':
        return st.floats()
    if name == 'float':
        return st.floats(width=32)
    if name in _INT_BITS:
        b = _INT_BITS[name]
        return st.integers(-(2 ** (b - 1)), 2 ** (b - 1) - 1)
    return st.integers(0, 2 ** _UINT_BITS[name] - 1)


def _class(t: d.NamespacedType) -> type:
    return getattr(importlib.import_module('.'.join(t.namespaces)), t.name)


def _fields(cls: type):
    return zip(cls.get_fields_and_field_types(), cls.SLOT_TYPES, strict=True)


def _fill(draw, cls: type, like=None):
    """A ``cls`` with random numbers; strings and sequence lengths those of ``like`` (random without)."""
    msg = cls()
    for name, t in _fields(cls):
        setattr(msg, name, _value(draw, t, None if like is None else getattr(like, name)))
    return msg


def _value(draw, t, like):
    if isinstance(t, d.NamespacedType):
        return _fill(draw, _class(t), like)
    if isinstance(t, d.BasicType):
        return draw(_number(t))
    if isinstance(t, (d.UnboundedString, d.BoundedString)):
        if like is not None:
            return like
        s = draw(TEXT)
        return s[:t.maximum_size] if isinstance(t, d.BoundedString) else s
    assert isinstance(t, d.AbstractNestedType), t
    if isinstance(t, d.Array):
        n = t.size
    elif like is not None:
        n = len(like)
    else:
        n = draw(st.integers(0, min(MAX_SEQUENCE, getattr(t, 'maximum_size', MAX_SEQUENCE))))
    items = [None] * n if like is None or isinstance(t.value_type, d.BasicType) else list(like)
    return [_value(draw, t.value_type, x) for x in items]


def _reshaped(draw, msg):
    """A copy of ``msg`` with another layout: one of its strings or sequence lengths changed."""
    out = deserialize_message(serialize_message(msg), type(msg))
    sites = []  # (current value, setter, type)

    def walk(m):
        for name, t in _fields(type(m)):
            v = getattr(m, name)
            if isinstance(t, d.NamespacedType):
                walk(v)
                continue
            if isinstance(t, (d.UnboundedString, d.BoundedString, d.UnboundedSequence, d.BoundedSequence)):
                sites.append((v, lambda x, m=m, name=name: setattr(m, name, x), t))
            if isinstance(t, d.AbstractNestedType) and not isinstance(t.value_type, d.BasicType):
                for i, x in enumerate(v):
                    if isinstance(t.value_type, d.NamespacedType):
                        walk(x)
                    else:  # a string in a sequence or array of strings
                        sites.append((x, lambda s, v=v, i=i: v.__setitem__(i, s), t.value_type))

    walk(out)
    old, put, t = draw(st.sampled_from(sites))
    if isinstance(t, (d.UnboundedString, d.BoundedString)):
        put(draw(TEXT.filter(lambda s: s != old)))
    else:
        n = draw(st.integers(0, min(MAX_SEQUENCE + 1, getattr(t, 'maximum_size', MAX_SEQUENCE + 1))).filter(
            lambda n: n != len(old)))
        put([*list(old)[:n], *(_value(draw, t.value_type, None) for _ in range(n - len(old)))])
    return out


@st.composite
def _three_messages(draw, cls: type):
    """Two messages of one layout (a product one or a random one) with different numbers, and a
    message of another layout."""
    shape = draw(st.sampled_from([None, *PRODUCT_SHAPES[cls]]))
    first = _fill(draw, cls, shape)
    second = _fill(draw, cls, first)
    return first, second, _reshaped(draw, second)


def _canon(x):
    """``x`` for comparison: floats by their bits (-0.0 is not 0.0), every NaN equal to every NaN."""
    if hasattr(type(x), 'get_fields_and_field_types'):
        return tuple(_canon(getattr(x, f)) for f in type(x).get_fields_and_field_types())
    if isinstance(x, (bool, np.bool_)):
        return 'bool', bool(x)  # not equal to 0 or 1
    if isinstance(x, float):
        return 'nan' if math.isnan(x) else struct.pack('<d', x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, str):
        return x
    return tuple(_canon(v) for v in x)


def _numbers(msg) -> list:
    """(path, numbers) of every field and nested message of ``msg`` in FixedLayout.span's naming."""
    out = []

    def walk(v, t, path):
        if isinstance(t, d.NamespacedType):
            nums = [n for name, ft in _fields(type(v)) for n in walk(getattr(v, name), ft, f'{path}.{name}')]
        elif isinstance(t, d.BasicType):
            nums = [v]
        elif isinstance(t, (d.UnboundedString, d.BoundedString)):
            nums = []
        elif isinstance(t.value_type, d.BasicType):
            nums = list(v)
        else:
            nums = [n for i, x in enumerate(v) for n in walk(x, t.value_type, f'{path}[{i}]')]
        out.append((path, nums))
        return nums

    for name, t in _fields(type(msg)):
        walk(getattr(msg, name), t, name)
    return out


def _msgtype(cls: type) -> str:
    pkg = cls.__module__.split('.')[0]
    return f'{pkg}/msg/{cls.__name__}'


_TYPESTORE: list = []


def _rosbags():
    """rosbags' Jazzy typestore plus sam_msgs, parsed from the repository's .msg files."""
    if not _TYPESTORE:
        from pathlib import Path

        from rosbags.typesys import Stores, get_types_from_msg, get_typestore

        ts = get_typestore(Stores.ROS2_JAZZY)
        msg_dir = Path(__file__).resolve().parents[2] / 'sam_msgs' / 'msg'
        types = {}
        for f in sorted(msg_dir.glob('*.msg')):
            types.update(get_types_from_msg(f.read_text(), f'sam_msgs/msg/{f.stem}'))
        ts.register(types)
        _TYPESTORE.append(ts)
    return _TYPESTORE[0]


@pytest.mark.parametrize('cls', list(PRODUCT_SHAPES), ids=lambda c: c.__name__)
@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_random_messages_pack_byte_exact_like_rclpy(cls, data):
    first, second, other = data.draw(_three_messages(cls))
    layout = FixedLayout.of_message(first)  # learnt from serialize_message(first), proven on it
    assert FixedLayout.learn(cls, serialize_message(first)) is not None
    raw = serialize_message(second)
    values = layout.unpack(raw)
    assert values is not None and len(values) == layout.n_values
    packed = layout.pack(values)
    # as long as the data (what rmw_fastrtps sends); serialize_message's buffer may be longer
    assert isinstance(packed, bytes) and len(packed) == layout.size <= len(raw)
    assert packed[:4] == raw[:4]  # the encapsulation header
    # byte for byte, but for the bytes serialize_message leaves uninitialised (padding, slack at the
    # end): each of those rclpy's deserializer must ignore
    reference = _canon(deserialize_message(raw, cls))
    for i in (i for i in range(len(raw)) if i >= len(packed) or packed[i] != raw[i]):
        flipped = bytearray(raw)
        flipped[i] ^= 0xFF
        assert _canon(deserialize_message(bytes(flipped), cls)) == reference, f'byte {i} of {len(raw)} differs'
    # an independent CDR implementation (rosbags) reads the packed bytes as the same message (it
    # refuses a message with bytes after its data) and writes exactly them back (padding zeroed)
    ts = _rosbags()
    msgtype = _msgtype(cls)
    assert bytes(ts.serialize_cdr(ts.deserialize_cdr(packed, msgtype), msgtype)) == packed
    # and the packed message is the second message again, every number in its place
    assert _canon(deserialize_message(packed, cls)) == _canon(second)
    assert reference == _canon(second)
    assert _canon(layout.unpack(packed)) == _canon(values)
    for path, nums in _numbers(second):
        if nums:
            assert _canon(values[layout.span(path)]) == _canon(nums), path
        else:
            with pytest.raises(KeyError):
                layout.span(path)
    # another layout (a string or a sequence length changed): refused, for rclpy and the full checks
    assert layout.unpack(serialize_message(other)) is None


@settings(max_examples=200, deadline=None)
@given(sec=st.integers(-(2 ** 31), 2 ** 31 - 1), nanosec=st.integers(0, 2 ** 32 - 1))
def test_clock_ns_reads_any_clock(sec, nanosec):
    raw = serialize_message(Clock(clock=Time(sec=sec, nanosec=nanosec)))
    assert clock_ns(raw) == sec * 1_000_000_000 + nanosec
    assert clock_ns(raw[:11]) is None
