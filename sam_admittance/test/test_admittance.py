"""Admittance core: exact discretisation, steady velocity D^-1 tau, clamping to reachable references."""

from __future__ import annotations

import numpy as np
import pytest

from sam_admittance import Admittance, AdmittanceConfig, AdmittanceConfigError, NonFiniteForceError
from sam_description import Rigging, load_config


@pytest.fixture
def cfg():
    return load_config()


def make(cfg, **overrides) -> Admittance:
    return Admittance(AdmittanceConfig.from_description(cfg, **overrides), Rigging.from_config(cfg))


def test_constant_force_gives_the_analytic_steady_velocity_D_inv_tau(cfg):
    adm = make(cfg, rate_hz=1000.0)
    tau = np.array([0.02, -0.015, 0.01])  # small: stays far from every limit
    for _ in range(12000):  # 12 s = 24 time constants m/d = 0.5 s
        s = adm.step(tau)
    assert not s.clamped
    assert np.allclose(s.velocity, tau / cfg.admittance.damping, rtol=1e-6, atol=1e-9)
    assert np.allclose(s.acceleration, 0.0, atol=1e-4)


@pytest.mark.parametrize('rate_hz', [1000.0, 100.0, 20.0])
def test_discretisation_is_exact_for_a_held_force(cfg, rate_hz):
    """Velocity and position equal the continuous solution at every sample, whatever the step."""
    adm = make(cfg, rate_hz=rate_hz)
    x0 = adm.x.copy()
    tau = np.array([0.05, 0.02, -0.04])
    m, d = cfg.admittance.mass, cfg.admittance.damping
    a, v_inf = d / m, tau / d
    for k in range(1, int(rate_hz) + 1):
        s = adm.step(tau)
        t = k / rate_hz
        assert np.allclose(s.velocity, v_inf * (1 - np.exp(-a * t)), atol=1e-12)
        assert np.allclose(s.position, x0 + v_inf * (t - (1 - np.exp(-a * t)) / a), atol=1e-12)


def test_lengths_and_feed_forward_come_from_the_rigging(cfg):
    adm = make(cfg)
    rig = Rigging.from_config(cfg)
    for _ in range(100):
        s = adm.step(np.array([0.1, 0.0, 0.05]))
    assert np.allclose(s.lengths, rig.ik(s.position).lengths)
    assert np.allclose(s.length_rates, rig.ik_jacobian(s.position) @ s.velocity)


def test_speed_limit_holds_and_is_reported(cfg):
    adm = make(cfg, max_speed=0.1)
    for _ in range(2000):
        s = adm.step(np.array([5.0, 5.0, 0.0]))
        assert np.linalg.norm(s.velocity) <= 0.1 + 1e-12
    assert s.clamped and 'speed' in s.reasons


def test_cable_range_is_never_left_and_the_published_reference_is_reachable(cfg):
    """Push the platform up (cables short) and sideways until the range binds."""
    adm = make(cfg, max_speed=1.0)
    rig = Rigging.from_config(cfg)
    lo, hi = cfg.cable.length_min, cfg.cable.length_max
    seen_cable_clamp = False
    for force in ([0.0, 0.0, 3.0], [3.0, 0.0, 0.0], [0.0, -3.0, -3.0], [0.0, 0.0, -3.0]):
        for _ in range(3000):
            s = adm.step(np.array(force))
            assert np.all(s.lengths >= lo - 1e-12) and np.all(s.lengths <= hi + 1e-12)
            ik = rig.ik(s.position)
            assert ik.ok.all()  # the published position is itself reachable ...
            assert np.allclose(ik.lengths, s.lengths)  # ... and is the one commanded
            seen_cable_clamp |= 'cable' in s.reasons
        # against a limit the admittance does not wind up: the force reversed moves it away at once
        back = adm.step(-np.array(force))
        assert np.dot(back.velocity, -np.array(force)) > 0.0
    assert seen_cable_clamp


def test_workspace_box_is_held(cfg):
    adm = make(cfg, max_speed=1.0, workspace_max=[0.05, 0.4, -0.45])
    for _ in range(3000):
        s = adm.step(np.array([2.0, 0.0, 0.0]))
    assert s.position[0] == pytest.approx(0.05)
    assert s.velocity[0] == 0.0
    assert 'workspace' in s.reasons


def test_bad_force_is_rejected_and_state_kept(cfg):
    adm = make(cfg)
    adm.step(np.array([0.1, 0.0, 0.0]))
    x, v = adm.x.copy(), adm.v.copy()
    for bad in ([np.nan, 0, 0], [0, np.inf, 0], [1.0, 2.0]):
        with pytest.raises(NonFiniteForceError):
            adm.step(np.array(bad))
        assert np.array_equal(adm.x, x) and np.array_equal(adm.v, v)


def test_hold_stops_the_platform(cfg):
    adm = make(cfg)
    for _ in range(50):
        adm.step(np.array([0.2, 0.0, 0.0]))
    x = adm.x.copy()
    s = adm.hold()
    assert np.array_equal(s.position, x) and np.all(s.velocity == 0.0) and np.all(s.length_rates == 0.0)


@pytest.mark.parametrize(('field', 'value', 'match'), [
    ('mass', [0.8, 0.0, 0.8], 'mass'),
    ('damping', [1.6, -1.0, 1.6], 'damping'),
    ('max_speed', 0.0, 'max_speed'),
    ('dt', 1.0, 'dt'),
    ('workspace_min', [0.5, -0.4, -1.25], 'workspace_max'),
])
def test_invalid_configuration_names_the_parameter_and_range(cfg, field, value, match):
    with pytest.raises(AdmittanceConfigError, match=match) as info:
        AdmittanceConfig.from_description(cfg, **{field: value})
    assert 'expected' in str(info.value)


def test_infeasible_start_is_refused(cfg):
    from sam_description import RiggingError

    with pytest.raises(RiggingError):
        Admittance(AdmittanceConfig.from_description(cfg), Rigging.from_config(cfg), x0=[0.0, 0.0, -2.0])
