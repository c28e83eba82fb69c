"""Rigging kinematics: IK/FK round trips, known poses, equilibrium tilt, increments, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sam_description import (NoIntersectionError, NonFiniteInputError, Rigging, RiggingError,
                             RiggingShapeError, load_config)
from sam_description.errors import CableRangeError

CFG = load_config()
RIG = Rigging.from_config(CFG)
LO, HI = CFG.platform.workspace_min, CFG.platform.workspace_max

coord = st.tuples(st.floats(LO[0], HI[0]), st.floats(LO[1], HI[1]), st.floats(LO[2], HI[2]))


@settings(max_examples=300, deadline=None)
@given(coord)
def test_fk_of_ik_is_identity(x: tuple[float, float, float]) -> None:
    x_p = np.array(x)
    lengths = RIG.ik(x_p).lengths
    np.testing.assert_allclose(RIG.fk(lengths), x_p, atol=1e-9, rtol=0)


def test_fk_of_ik_vectorised_over_many_samples() -> None:
    rng = np.random.default_rng(1)
    x = rng.uniform(LO, HI, size=(20_000, 3))
    err = np.abs(RIG.fk(RIG.ik(x).lengths) - x).max()
    assert err < 1e-9


def test_ik_of_fk_is_identity_for_lengths() -> None:
    rng = np.random.default_rng(2)
    x = rng.uniform(LO, HI, size=(1000, 3))
    lengths = RIG.ik(x).lengths
    np.testing.assert_allclose(RIG.ik(RIG.fk(lengths)).lengths, lengths, atol=1e-12)


def test_leading_dimensions_preserved() -> None:
    x = np.tile(CFG.platform.nominal_position, (4, 5, 1))
    res = RIG.ik(x)
    assert res.lengths.shape == (4, 5, 3) and res.in_range.shape == (4, 5, 3) and res.ok.shape == (4, 5)
    assert RIG.fk(res.lengths).shape == (4, 5, 3)


def test_fk_of_lengths_from_a_known_pose() -> None:
    # Platform centred 0.9 m under A: every cable runs from A to a_i = (r cos, r sin, h) + (0, 0, -0.9),
    # so all three lengths equal sqrt(r^2 + (0.9 - h)^2), computed here by hand.
    r = 0.30
    h = 0.125
    l_hand = math.sqrt(r * r + (0.9 - h) ** 2)
    np.testing.assert_allclose(RIG.fk(np.full(3, l_hand)), [0.0, 0.0, -0.9], atol=1e-12)
    # Shift the platform 0.1 m along +y (attachment 1 sits at +y): cable 1 lengthens, by hand:
    x = np.array([0.0, 0.1, -0.9])
    l1 = math.sqrt(0.0 ** 2 + (0.1 + r) ** 2 + (0.9 - h) ** 2)
    l2 = math.sqrt((r * math.cos(math.radians(210))) ** 2 + (0.1 + r * math.sin(math.radians(210))) ** 2
                   + (0.9 - h) ** 2)
    res = RIG.ik(x)
    np.testing.assert_allclose(res.lengths[0], l1, atol=1e-12)
    np.testing.assert_allclose(res.lengths[1], l2, atol=1e-12)
    np.testing.assert_allclose(RIG.fk(res.lengths), x, atol=1e-12)


def test_ik_jacobian_matches_finite_differences() -> None:
    rng = np.random.default_rng(3)
    for x in rng.uniform(LO, HI, size=(20, 3)):
        J = RIG.ik_jacobian(x)
        eps = 1e-7
        fd = np.stack([(RIG.ik(x + eps * e).lengths - RIG.ik(x - eps * e).lengths) / (2 * eps)
                       for e in np.eye(3)], axis=1)
        np.testing.assert_allclose(J, fd, atol=1e-7)


def test_ik_flags_out_of_range_per_sample_and_cable() -> None:
    x = np.array([CFG.platform.nominal_position, [0.0, 0.0, -0.3], [0.0, 0.0, -1.4]])
    res = RIG.ik(x)
    assert res.ok.tolist() == [True, False, False]
    assert res.in_range[1].tolist() == [False, False, False]  # too short
    assert (res.lengths[2] > CFG.cable.length_max).all()  # too long
    # one cable out only: platform high and far to -y brings attachment 1 (at +y) close to A
    res = RIG.ik(np.array([0.0, -0.35, -0.45]))
    assert res.in_range.tolist() == [False, True, True]


def test_clamp_and_require_in_range() -> None:
    clamped, mask = RIG.clamp(np.array([0.4, 0.9, 1.5]))
    assert clamped.tolist() == [CFG.cable.length_min, 0.9, CFG.cable.length_max]
    assert mask.tolist() == [True, False, True]
    with pytest.raises(CableRangeError, match=r'outside \[0.5, 1.3\] m at samples \[1\]'):
        RIG.require_in_range(np.array([[0.8, 0.8, 0.8], [0.8, 1.4, 0.8]]))


def test_no_intersection_names_the_offending_samples() -> None:
    good = RIG.ik(CFG.platform.nominal_position).lengths
    bad = np.array([good, [0.5, 0.5, 1.3], good, [0.1, 0.1, 0.1]])  # spheres do not meet
    with pytest.raises(NoIntersectionError) as exc:
        RIG.fk(bad)
    assert exc.value.indices.tolist() == [1, 3]
    assert '0.5' in str(exc.value) and 'samples [1, 3]' in str(exc.value)
    assert isinstance(exc.value, RiggingError)


def test_bad_input_nan_inf_and_shapes() -> None:
    with pytest.raises(NonFiniteInputError, match=r'lengths has non-finite values at samples \[1\]'):
        RIG.fk(np.array([[0.8, 0.8, 0.8], [np.nan, 0.8, 0.8]]))
    with pytest.raises(NonFiniteInputError, match='x_p'):
        RIG.ik(np.array([0.0, np.inf, -0.9]))
    with pytest.raises(RiggingShapeError, match=r'lengths must have shape \(\.\.\., 3\), got \(4,\)'):
        RIG.fk(np.ones(4))
    with pytest.raises(RiggingShapeError):
        RIG.ik(np.ones((5, 2)))
    with pytest.raises(RiggingShapeError):
        RIG.ik(3.0)
    with pytest.raises(NoIntersectionError):
        RIG.fk(np.array([0.8, -0.8, 0.8]))


def test_tilt_zero_when_com_under_hook() -> None:
    x_p = np.array([0.05, -0.03, -0.9])
    com = np.array([-0.05, 0.03, -0.4])  # COM at (0, 0, -1.3) in hook: straight under A
    t = RIG.equilibrium_tilt(com, x_p)
    assert abs(t.angle) < 1e-12 and abs(t.roll) < 1e-12 and abs(t.pitch) < 1e-12


@pytest.mark.parametrize('offset', [0.01, 0.05, -0.08])
def test_tilt_sign_and_magnitude_for_a_known_offset(offset: float) -> None:
    x_p = np.array([0.0, 0.0, -0.9])
    depth = 1.2  # COM depth below A
    com = np.array([offset, 0.0, -(depth - 0.9)])
    t = RIG.equilibrium_tilt(com, x_p)
    assert t.angle == pytest.approx(math.atan(abs(offset) / depth), rel=1e-12)
    assert t.pitch == pytest.approx(math.atan(offset / depth), rel=1e-12)  # +x heavy side goes down
    assert abs(t.roll) < 1e-12
    # the rotation really puts the COM straight below A
    R = Rigging.tilt_rotation(t)
    d = R @ (com + x_p)
    np.testing.assert_allclose(d[:2], 0.0, atol=1e-12)
    assert d[2] < 0
    # y offset -> roll, heavy side down
    t = RIG.equilibrium_tilt(np.array([0.0, offset, -(depth - 0.9)]), x_p)
    assert t.roll == pytest.approx(-math.atan(offset / depth), rel=1e-12)
    d = Rigging.tilt_rotation(t) @ (np.array([0.0, offset, -(depth - 0.9)]) + x_p)
    np.testing.assert_allclose(d[:2], 0.0, atol=1e-12)


def test_tilt_vectorised() -> None:
    rng = np.random.default_rng(4)
    com = rng.normal(scale=0.05, size=(1000, 3)) + [0, 0, -0.3]
    x_p = rng.uniform(LO, HI, size=(1000, 3))
    t = RIG.equilibrium_tilt(com, x_p)
    d = np.einsum('nij,nj->ni', Rigging.tilt_rotation(t), com + x_p)
    np.testing.assert_allclose(d[:, :2], 0.0, atol=1e-12)


def test_increments_round_trip_and_resolution() -> None:
    inc_per_m = CFG.winch.gear_ratio * CFG.winch.increments_per_turn / (2 * math.pi * CFG.winch.spool_radius)
    assert RIG.increments_per_meter == pytest.approx(inc_per_m)
    assert CFG.winch.increments_per_turn == 4 * CFG.winch.encoder_counts_per_turn
    l = np.array([0.5, 0.9, 1.3])
    inc = RIG.lengths_to_increments(l)
    assert inc.dtype == np.int64 and inc[0] == 0
    assert inc[2] == round(0.8 * inc_per_m)
    back = RIG.increments_to_lengths(inc)
    assert np.abs(back - l).max() <= 0.5 / inc_per_m + 1e-15
    np.testing.assert_allclose(RIG.increments_to_rates(RIG.rates_to_increments(np.array([0.1, -0.2, 0.0]))),
                               [0.1, -0.2, 0.0])


def test_direction_sign_is_honoured() -> None:
    rig = Rigging(CFG.platform.attachments, length_min=0.5, length_max=1.3,
                  increments_per_meter=1000.0, length_ref=0.5, direction=np.array([1, -1, 1]))
    assert rig.lengths_to_increments(np.array([0.6, 0.6, 0.6])).tolist() == [100, -100, 100]
    np.testing.assert_allclose(rig.increments_to_lengths(np.array([100, -100, 100])), 0.6)


def test_collinear_attachments_rejected() -> None:
    with pytest.raises(RiggingError, match='collinear'):
        Rigging(np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0]]), length_min=0.5, length_max=1.3,
                increments_per_meter=1.0, length_ref=0.5)


def test_ik_with_jacobian_equals_the_separate_calls() -> None:
    rng = np.random.default_rng(5)
    x = rng.uniform(LO, HI, size=(50, 3))
    res, J = RIG.ik_with_jacobian(x)
    np.testing.assert_allclose(res.lengths, RIG.ik(x).lengths, rtol=1e-15)
    np.testing.assert_array_equal(res.in_range, RIG.ik(x).in_range)
    np.testing.assert_allclose(J, RIG.ik_jacobian(x), rtol=1e-15)
    res1, J1 = RIG.ik_with_jacobian(x[0])
    assert res1.lengths.shape == (3,) and J1.shape == (3, 3)
    with pytest.raises(NonFiniteInputError):
        RIG.ik_with_jacobian(np.array([np.nan, 0.0, -0.9]))


def test_single_sample_fk_path_equals_the_vectorised_one() -> None:
    rng = np.random.default_rng(6)
    x = rng.uniform(LO, HI, size=(200, 3))
    lengths = RIG.ik(x).lengths
    batch = RIG.fk(lengths)
    for k in range(len(x)):
        np.testing.assert_allclose(RIG.fk(lengths[k]), batch[k], atol=1e-15)
    # bad single samples still raise the specific errors
    with pytest.raises(NoIntersectionError):
        RIG.fk(np.array([0.5, 0.5, 1.3]))
    with pytest.raises(NonFiniteInputError):
        RIG.fk(np.array([0.8, np.nan, 0.8]))
    with pytest.raises(NoIntersectionError):
        RIG.fk(np.array([0.8, 0.0, 0.8]))
