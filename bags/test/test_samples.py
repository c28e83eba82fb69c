"""The shipped sample bags: readable, small, plausible, and reproducible from their script."""

from __future__ import annotations

import numpy as np
from sam_bags.reader import Bag
from sam_bags.cdr import decode_fields
from sam_bags.msgdefs import typestore_from_definition
from sam_bags.samples import DEADMAN_BUTTON, JOY_TOPIC, SAMPLES_DIR, write_pick_and_place_joy


def _joy(path):
    bag = Bag.open(path)
    info = bag.topics[JOY_TOPIC]
    cols = bag.read_raw([JOY_TOPIC])[JOY_TOPIC]
    f = decode_fields(typestore_from_definition(info.msgtype, info.schema_text), info.msgtype, cols.payload,
                      ['header.stamp.sec', 'header.stamp.nanosec', 'axes', 'buttons'])
    return bag, cols, f


def test_pick_and_place_joy_sample_is_a_plausible_teleoperation():
    path = SAMPLES_DIR / 'pick_and_place_joy'
    assert sum(p.stat().st_size for p in path.iterdir()) < 2_000_000
    bag, _cols, f = _joy(path)
    assert JOY_TOPIC == '/sam/joy'  # the joystick of the robot in the default namespace, as sam-record records it
    assert list(bag.topics) == [JOY_TOPIC] and bag.topics[JOY_TOPIC].msgtype == 'sensor_msgs/msg/Joy'
    t_ns = f['header.stamp.sec'].astype(np.int64) * 10**9 + f['header.stamp.nanosec']
    assert np.all(np.diff(t_ns) == 20_000_000)  # 50 Hz
    axes, buttons = f['axes'], f['buttons']
    assert axes.shape[1] == 8 and buttons.shape[1] == 11
    deadman = buttons[:, DEADMAN_BUTTON] == 1
    sticks = np.abs(axes[:, [0, 1, 3, 4]]).max(axis=1)
    assert not deadman[0] and not deadman[-1] and deadman.mean() > 0.7
    assert np.all(sticks[~deadman] == 0.0)  # never a stick command without the deadman
    assert sticks.max() > 0.5 and (sticks > 0.3).mean() > 0.3  # the sticks really move
    assert np.all(np.abs(axes) <= 1.0) and np.all(axes[:, [2, 5]] == 1.0)  # triggers released


def test_sample_is_reproducible_from_its_generator(tmp_path):
    write_pick_and_place_joy(tmp_path / 'joy')
    _b1, c1, _f1 = _joy(tmp_path / 'joy')
    _b2, c2, _f2 = _joy(SAMPLES_DIR / 'pick_and_place_joy')
    assert np.array_equal(c1.log_time, c2.log_time) and np.array_equal(c1.payload, c2.payload)
