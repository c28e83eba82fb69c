"""Message definitions and the vectorised CDR layout against rosbags' (independent) deserialiser."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
from sam_bags.cdr import (
    LayoutError,
    compile_layout,
    decode_fields,
    decode_layout,
    decode_slow,
    encode_rows,
)
from sam_bags.errors import UnknownTypeError
from sam_bags.msgdefs import (
    SEPARATOR,
    find_msg_file,
    message_definition,
    typestore_from_definition,
)
from sam_bags.synthetic import serialize


def _store(msgtype: str):
    return typestore_from_definition(msgtype, message_definition(msgtype).text)


def test_definition_embeds_every_dependency_once():
    d = message_definition('sam_msgs/msg/WinchStatus')
    sections = d.text.split(SEPARATOR + '\n')
    names = [s.split('\n', 1)[0] for s in sections[1:]]
    assert names == ['MSG: std_msgs/Header', 'MSG: builtin_interfaces/Time', 'MSG: sam_msgs/DriveStatus']
    # the top-level text is the installed .msg verbatim, comments included (as rosbag2 embeds it)
    assert sections[0].strip() == find_msg_file('sam_msgs/msg/WinchStatus').read_text().strip()
    # parseable from the text alone, and the hash equals rosidl's own (the .json next to the .msg)
    ts = typestore_from_definition('sam_msgs/msg/WinchStatus', d.text)
    assert ts.hash_rihs01('sam_msgs/msg/WinchStatus') == d.type_hash
    data = json.loads(find_msg_file('sam_msgs/msg/WinchStatus').with_suffix('.json').read_text())
    assert d.type_hash in {h['hash_string'] for h in data['type_hashes']}


def test_unknown_type_is_named():
    with pytest.raises(UnknownTypeError, match='nosuch_msgs/msg/Thing'):
        message_definition('nosuch_msgs/msg/Thing')
    with pytest.raises(UnknownTypeError, match='pkg/msg/Type'):
        message_definition('not a type')


def _messages():
    from sensor_msgs.msg import Imu, JointState, Joy

    from sam_msgs.msg import (
        DriveStatus,
        PlatformReference,
        SimGroundTruth,
        WbcState,
        WinchStatus,
    )

    rng = np.random.default_rng(1)
    js = JointState(name=['winch_1', 'w2', 'winch_three'], position=rng.normal(size=3).tolist(),
                    velocity=[], effort=rng.normal(size=3).tolist())
    js.header.frame_id = 'platform'
    js.header.stamp.sec, js.header.stamp.nanosec = 17, 123456789
    ref = PlatformReference(clamped=True)
    ref.position.x, ref.position.z = 0.1, -0.9
    wbc = WbcState(ee_error=rng.normal(size=6).tolist(), tasks_enabled=['ee_pose', 'com'], sigma_min=0.25,
                   holding=True)
    status = WinchStatus(drives=[DriveStatus(node_id=i, name=f'winch_{i}', current=0.5 * i, statusword=0x27)
                                 for i in (1, 2, 3)], message='ok')
    gt = SimGroundTruth(platform_tilt=0.01, crane_angles=[0.1, -0.2], cable_lengths=[0.8, 0.9, 1.0])
    imu = Imu()
    imu.orientation.x, imu.orientation.w = 0.1, 0.99
    joy = Joy(axes=[0.5, -1.0, 0.0], buttons=[0, 1, 0, 0, 1])
    return [js, ref, wbc, status, gt, imu, joy]


@pytest.mark.parametrize('msg', _messages(), ids=lambda m: type(m).__name__)
def test_layout_decode_equals_rosbags(msg):
    msgtype = f'{type(msg).__module__.split(".")[0]}/msg/{type(msg).__name__}'
    ts = _store(msgtype)
    raw = serialize(msg)
    ts.deserialize_cdr(raw, msgtype)  # the trimmed bytes are a valid message for rosbags
    layout = compile_layout(ts, msgtype, raw)
    payload = np.tile(np.frombuffer(raw, dtype=np.uint8), (4, 1))
    fields = list(layout.leaves)
    fast = decode_layout(layout, payload, fields)
    slow = decode_slow(ts, msgtype, [raw] * 4, fields)
    for f in fields:
        if isinstance(fast[f], list):
            assert fast[f] == slow[f], f
        else:
            np.testing.assert_array_equal(fast[f], slow[f], err_msg=f)


def test_encode_then_decode_round_trip_and_rosbags_agrees():
    from sensor_msgs.msg import JointState

    ts = _store('sensor_msgs/msg/JointState')
    layout = compile_layout(ts, 'sensor_msgs/msg/JointState',
                            serialize(JointState(name=['a', 'b', 'c'], position=[0.0] * 3)))
    rng = np.random.default_rng(2)
    pos = rng.normal(size=(500, 3))
    sec = rng.integers(0, 2**31 - 1, 500).astype(np.int32)
    rows = encode_rows(layout, 500, {'position': pos, 'header.stamp.sec': sec})
    out = decode_fields(ts, 'sensor_msgs/msg/JointState', rows, ['position', 'header.stamp.sec', 'name'])
    np.testing.assert_array_equal(out['position'], pos)
    np.testing.assert_array_equal(out['header.stamp.sec'], sec)
    assert out['name'][0] == ('a', 'b', 'c') and len(out['name']) == 500
    m = ts.deserialize_cdr(rows[123].tobytes(), 'sensor_msgs/msg/JointState')
    np.testing.assert_array_equal(m.position, pos[123])


def test_layout_check_rejects_different_prefixes_and_fallback_decodes():
    from sensor_msgs.msg import JointState

    ts = _store('sensor_msgs/msg/JointState')
    # same total size, different layout: name lengths 'ab'+'c' vs 'a'+'bc' keep the size but
    # a longer first name moves the second one; the prefix check must catch it
    a = serialize(JointState(name=['ab', 'c'], position=[1.0, 2.0]))
    b = serialize(JointState(name=['a', 'bcd'], position=[3.0, 4.0]))
    assert len(a) == len(b)
    payload = np.stack([np.frombuffer(a, np.uint8), np.frombuffer(b, np.uint8)])
    layout = compile_layout(ts, 'sensor_msgs/msg/JointState', a)
    with pytest.raises(LayoutError):
        layout.check(payload)
    out = decode_fields(ts, 'sensor_msgs/msg/JointState', payload, ['name', 'position'])
    assert out['name'] == [('ab', 'c'), ('a', 'bcd')]
    np.testing.assert_array_equal(out['position'], [[1.0, 2.0], [3.0, 4.0]])


def test_varying_lengths_fall_back_to_per_message_decoding():
    from sensor_msgs.msg import Joy

    ts = _store('sensor_msgs/msg/Joy')
    msgs = [serialize(Joy(axes=[0.1] * k, buttons=[1] * 3)) for k in (2, 3, 2)]
    out = decode_fields(ts, 'sensor_msgs/msg/Joy', msgs, ['buttons'])
    np.testing.assert_array_equal(out['buttons'], [[1, 1, 1]] * 3)
    with pytest.raises(LayoutError, match='length changes'):
        decode_fields(ts, 'sensor_msgs/msg/Joy', msgs, ['axes'])


def test_big_endian_sample_is_refused():
    ts = _store('sensor_msgs/msg/Joy')
    with pytest.raises(LayoutError, match='little-endian'):
        compile_layout(ts, 'sensor_msgs/msg/Joy', b'\x00\x00\x00\x00' + bytes(20))


def test_modules_without_rclpy():
    """The core (writer, reader, recovery, cdr, msgdefs, analysis, plots) must not import rclpy."""
    import subprocess

    code = ('import sys; import sam_bags.writer, sam_bags.reader, sam_bags.recovery, sam_bags.cdr, sam_bags.msgdefs, '
            'sam_bags.analysis, sam_bags.plots, sam_bags.recorder, sam_bags.player; print("rclpy" in sys.modules)')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, check=True,
                         cwd=Path(__file__).parent)
    assert out.stdout.strip() == 'False'
