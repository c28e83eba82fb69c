"""sam_wbc.target_ramp: after a start or a hold, a far target is approached at a bounded speed."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sam_wbc.target_ramp import RAMP_RISE_S, TargetRamp, _exp, _rotvec

DT = 0.002


def _ramp(speed: float = 0.05, angular_speed: float = 0.2) -> TargetRamp:
    r = TargetRamp(speed, angular_speed)
    r.hold()
    r.start(np.zeros(3), np.eye(3))
    return r


def test_a_near_first_target_is_taken_at_once_exactly():
    r = _ramp()
    p, R, v = np.array([1e-5, 0.0, 0.0]), _exp(np.array([0.0, 0.0, 1e-5])), np.array([0.01, 0, 0, 0, 0, 0])
    out = r.advance(p, R, v, DT)
    assert out.engaged and out.position is p and out.rotation is R and out.velocity is v
    assert r.engaged and r.ramps == 0
    # engaged: every later target is tracked directly
    q = np.array([0.5, 0.0, 0.0])
    assert r.advance(q, np.eye(3), None, DT).position is q


def test_a_far_fixed_target_is_reached_at_the_bounded_speed_and_acceleration():
    r = _ramp(speed=0.05)
    goal = np.array([0.046, 0.0, 0.0])  # the restart case: the trajectory's target 46 mm away
    positions = [np.zeros(3)]
    while True:
        out = r.advance(goal, np.eye(3), None, DT)
        positions.append(out.position)
        if out.engaged:
            break
        assert np.allclose(out.velocity[:3], (positions[-1] - positions[-2]) / DT)
    v = np.linalg.norm(np.diff(positions, axis=0), axis=1) / DT
    assert v.max() <= 0.05 + 1e-12  # the speed bound
    a = 0.05 / RAMP_RISE_S
    assert np.abs(np.diff(v)).max() / DT <= 3.0 * a  # no velocity step: the rise and the fall
    assert v[0] <= a * DT + 1e-12 and v[-1] < 0.002  # starts and ends at (nearly) rest
    t = len(v) * DT
    assert 0.046 / 0.05 <= t <= 0.046 / 0.05 + 2.0 * RAMP_RISE_S
    assert r.ramps == 1


def test_a_moving_stream_is_caught_up_whatever_its_speed():
    """The tracked target moves with the stream plus the closing speed."""
    r = _ramp(speed=0.05)
    stream_v = np.array([0.0, 0.2, 0.0])  # faster than the ramp itself
    gap0 = np.array([0.03, 0.0, 0.0])
    gaps = [0.03]
    for k in range(10_000):
        goal = gap0 + stream_v * k * DT
        out = r.advance(goal, np.eye(3), np.concatenate((stream_v, np.zeros(3))), DT)
        if out.engaged:
            break
        gaps.append(float(np.linalg.norm(goal - out.position)))
        # relative to the stream, the tracked target moves at the closing speed, toward it
        rel = out.velocity[:3] - stream_v
        assert np.linalg.norm(rel) <= 0.05 + 1e-12 and rel[0] > 0.0
    assert np.all(np.diff(gaps) < 0.0)
    assert k * DT <= 0.03 / 0.05 + 2.0 * RAMP_RISE_S


def test_the_orientation_gap_closes_at_the_angular_speed():
    r = _ramp(angular_speed=0.2)
    R_goal = _exp(np.array([0.0, 0.1, 0.0]))
    angles = [0.1]
    while True:
        out = r.advance(np.zeros(3), R_goal, None, DT)
        if out.engaged:
            break
        angles.append(np.linalg.norm(_rotvec(out.rotation @ R_goal.T)))
        assert np.linalg.norm(out.velocity[3:]) <= 0.2 + 1e-9
    steps = -np.diff(angles)
    assert np.all(steps > 0.0) and steps.max() <= 0.2 * DT + 1e-9


def test_a_hold_starts_a_new_approach():
    r = _ramp()
    assert r.advance(np.zeros(3), np.eye(3), None, DT).engaged
    r.hold()
    assert not r.engaged and not r.started
    with pytest.raises(RuntimeError):
        r.advance(np.ones(3), np.eye(3), None, DT)
    r.start(np.zeros(3), np.eye(3))
    assert not r.advance(np.array([0.01, 0.0, 0.0]), np.eye(3), None, DT).engaged


@pytest.mark.parametrize('bad', [0.0, -1.0, math.nan, math.inf])
def test_speeds_must_be_positive_and_finite(bad):
    with pytest.raises(ValueError, match='speed'):
        TargetRamp(bad, 0.2)
    with pytest.raises(ValueError, match='angular_speed'):
        TargetRamp(0.05, bad)


@settings(max_examples=200, deadline=None)
@given(w=st.lists(st.floats(min_value=-3.0, max_value=3.0), min_size=3, max_size=3))
def test_rotation_vector_and_exponential_are_inverse(w):
    w = np.array(w)
    if np.linalg.norm(w) >= math.pi - 1e-6:
        return
    assert np.allclose(_rotvec(_exp(w)), w, atol=1e-8)
