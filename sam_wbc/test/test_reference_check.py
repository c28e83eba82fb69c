"""sam_wbc.reference_check: what sam-admittance can publish passes, finite nonsense does not."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sam_wbc.reference_check import (
    REANCHOR_REFERENCES,
    REASONS,
    ReferenceCheck,
    ReferenceLimits,
    check_state,
    check_stamp,
    max_jump,
)

from sam_admittance import Admittance, AdmittanceConfig
from sam_description import Rigging, load_config

CFG = load_config()
RATE = 500.0
ADM = AdmittanceConfig.from_description(CFG, rate_hz=RATE)
RIG = Rigging.from_config(CFG)
LIMITS = ReferenceLimits.from_admittance(ADM, RIG)
DT_NS = round(1e9 / RATE)
X0 = np.array(CFG.platform.nominal_position, dtype=float)
Z3 = np.zeros(3)


def _check() -> ReferenceCheck:
    return ReferenceCheck(LIMITS, RIG)


def test_the_limits_are_the_admittance_config_and_the_rigging():
    assert np.array_equal(LIMITS.workspace_min, ADM.workspace_min)
    assert np.array_equal(LIMITS.workspace_max, ADM.workspace_max)
    assert LIMITS.max_speed == ADM.max_speed == CFG.cable.max_rate
    assert LIMITS.dt == ADM.dt
    assert (LIMITS.length_min, LIMITS.length_max) == (RIG.length_min, RIG.length_max)
    with pytest.raises(ValueError, match='jump_tolerance_m'):
        ReferenceLimits.from_admittance(ADM, RIG, jump_tolerance_m=-1.0)


@pytest.mark.parametrize('x, reason', [
    ([5.0, 5.0, 5.0], 'workspace'),  # the fault campaign's values
    ([0.0, 0.0, 0.0], 'workspace'),
    ([0.0, 0.0, -0.2], 'workspace'),
    ([0.39, 0.39, -0.46], 'cable range'),  # a corner of the box that no cable length reaches
])
def test_a_position_outside_the_workspace_or_the_cable_range_is_rejected(x, reason):
    verdict = check_state(np.array(x), Z3, Z3, LIMITS, RIG)
    assert verdict.reason == reason and verdict.detail
    verdict = _check().check(np.array(x), Z3, Z3, 0)
    assert not verdict.ok


def test_speed_and_acceleration_beyond_the_admittance_limits_are_rejected():
    v = np.array([LIMITS.max_speed * 1.01, 0.0, 0.0])
    assert check_state(X0, v, Z3, LIMITS, RIG).reason == 'speed'
    assert check_state(X0, 0.999 * v / 1.01, Z3, LIMITS, RIG).ok
    a = np.array([0.0, 2.1 * LIMITS.max_speed / LIMITS.dt, 0.0])
    assert check_state(X0, Z3, a, LIMITS, RIG).reason == 'acceleration'


def test_a_stamp_far_from_every_clock_is_rejected():
    now = 1_800_000_000 * 10**9
    assert check_stamp(now - 10**8, (now,), LIMITS).ok
    assert check_stamp(0, (now,), LIMITS).reason == 'stamp'
    assert check_stamp(now + 5 * 10**9, (now,), LIMITS).reason == 'stamp'
    # the simulator's stamps on the wall-clock graph: close to the joint states' clock
    assert check_stamp(12 * 10**9, (now, 12 * 10**9 + DT_NS), LIMITS).ok
    assert check_stamp(0, (), LIMITS).ok  # no clock known yet: not checked
    off = ReferenceLimits.from_admittance(ADM, RIG, stamp_tolerance_s=0.0)
    assert check_stamp(0, (now,), off).ok


def test_a_jump_beyond_the_speed_limit_is_rejected_and_the_last_good_one_kept():
    c = _check()
    assert c.check(X0, Z3, Z3, DT_NS).ok
    jump = np.array([0.0, 0.046, 0.0])  # in the box and the cable range
    assert check_state(X0 + jump, Z3, Z3, LIMITS, RIG).ok
    verdict = c.check(X0 + jump, Z3, Z3, 2 * DT_NS)
    assert verdict.reason == 'jump' and '46.0 mm' in verdict.detail
    # the next real reference is continuous with the last good one
    assert c.check(X0 + [0.0, 0.0005, 0.0], Z3, Z3, 3 * DT_NS).ok
    assert c.rejected == {'jump': 1} and c.reanchored == 0
    # the same distance after long enough is reachable
    assert c.check(X0 + jump, Z3, Z3, 3 * DT_NS + round(0.2 * 1e9)).ok


def test_a_continuous_new_stream_replaces_the_last_good_one():
    """The admittance re-anchors on the measured platform (a step) and goes on from there."""
    c = _check()
    assert c.check(X0, Z3, Z3, DT_NS).ok
    x1 = X0 + [0.02, 0.0, 0.0]
    results = [c.check(x1, Z3, Z3, (2 + k) * DT_NS) for k in range(REANCHOR_REFERENCES)]
    assert [r.ok for r in results] == [False] * (REANCHOR_REFERENCES - 1) + [True]
    assert c.reanchored == 1 and c.rejected['jump'] == REANCHOR_REFERENCES - 1


def test_alternating_nonsense_never_re_anchors():
    c = _check()
    assert c.check(X0, Z3, Z3, DT_NS).ok
    for k in range(4 * REANCHOR_REFERENCES):
        x = X0 + ([0.03, 0.0, 0.0] if k % 2 else [-0.03, 0.0, 0.0])
        assert not c.check(x, Z3, Z3, (2 + k) * DT_NS).ok
    assert c.reanchored == 0


def test_every_reference_of_the_admittance_passes():
    """The admittance's own output, with large and clamped forces, is plausible step after step."""
    rng = np.random.default_rng(3)
    adm = Admittance(ADM, RIG)
    c = _check()
    clamped = 0
    for k in range(3000):
        tau = rng.normal(0.0, 40.0, 3) if k % 500 < 400 else np.array([0.0, 300.0, -300.0])
        s = adm.step(tau)
        clamped += s.clamped
        verdict = c.check(s.position, s.velocity, s.acceleration, (k + 1) * DT_NS)
        assert verdict.ok, (k, verdict)
    assert clamped > 0  # the limits acted: their reachable states pass too
    assert c.rejected == {}


finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)
vec3 = st.lists(finite, min_size=3, max_size=3).map(np.array)


@settings(max_examples=300, deadline=None)
@given(x=vec3, v=vec3, a=vec3, stamp=st.integers(min_value=0, max_value=2**62))
def test_finite_nonsense_is_rejected_or_within_every_limit(x, v, a, stamp):
    c = _check()
    now = 1_800_000_000 * 10**9
    assert c.check(X0, Z3, Z3, now).ok
    verdict = c.check(x, v, a, stamp, (now,))
    assert verdict.reason in ('',) + REASONS
    if verdict.ok:  # then it is something the admittance could have published
        assert np.all(x >= LIMITS.workspace_min - 1e-3) and np.all(x <= LIMITS.workspace_max + 1e-3)
        assert RIG.ik(x).lengths.min() >= LIMITS.length_min - 1e-6
        assert np.linalg.norm(v) <= LIMITS.max_speed * (1 + 1e-6)
        assert abs(stamp - now) <= LIMITS.stamp_tolerance_s * 1e9
        t = max(stamp - now, 0) * 1e-9
        assert np.linalg.norm(x - X0) <= max_jump(t, LIMITS) + 1e-12
    else:
        assert c.rejected == {verdict.reason: 1}


@settings(max_examples=200, deadline=None)
@given(dx=st.lists(st.floats(min_value=-0.2, max_value=0.2), min_size=3, max_size=3),
       steps=st.integers(min_value=1, max_value=200))
def test_a_step_is_accepted_exactly_when_the_speed_limit_allows_it(dx, steps):
    c = _check()
    assert c.check(X0, Z3, Z3, DT_NS).ok
    x = X0 + np.array(dx)
    if not check_state(x, Z3, Z3, LIMITS, RIG).ok:
        return
    verdict = c.check(x, Z3, Z3, (1 + steps) * DT_NS)
    d = float(np.linalg.norm(dx))
    bound = LIMITS.max_speed * (steps + 1) * LIMITS.dt + LIMITS.jump_tolerance_m
    assert verdict.ok == (d <= bound + 1e-12) or abs(d - bound) < 1e-9
