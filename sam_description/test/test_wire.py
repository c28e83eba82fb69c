"""sam_description.wire: the fixed-layout fast path agrees with rclpy's (de)serializer, and refuses
every message whose layout differs from the learnt one."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest
from geometry_msgs.msg import WrenchStamped
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState

from sam_description.wire import FixedLayout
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
    from sam_description.wire import RawInput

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
