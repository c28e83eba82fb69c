"""The replay of sam_wbc.latency is the admittance's own stepping, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest
from sam_wbc.latency import ReferencePredictor

from sam_admittance import Admittance, AdmittanceConfig
from sam_description import load_config

CFG = load_config()
RATE = 500.0


def _pair() -> tuple[Admittance, ReferencePredictor]:
    config = AdmittanceConfig.from_description(CFG, rate_hz=RATE)
    return Admittance(config), ReferencePredictor(Admittance(config), max_replay=50)


def _run(forces: np.ndarray, delay: int) -> tuple[list[np.ndarray], list[np.ndarray], list[bool], int]:
    """The admittance steps every force; the predictor sees each reference ``delay`` forces late."""
    adm, pred = _pair()
    refs = []  # (stamp, x, v) as published
    truth, predicted, clamped = [], [], []
    for k, tau in enumerate(forces):
        stamp = 1_000_000 + k * 2_000_000
        pred.sent(stamp, tau)
        s = adm.step(tau)
        refs.append((stamp, s.position.copy(), s.velocity.copy()))
        truth.append(np.concatenate((s.position, s.velocity)))
        clamped.append(s.clamped)
        if k >= delay:
            st, x, v = refs[k - delay]
            p = pred.reference(st, x, v)
            assert p.matched and p.replayed == delay
            predicted.append(np.concatenate((p.position, p.velocity)))
        else:
            predicted.append(None)
    return truth, predicted, clamped, pred.replays


@pytest.mark.parametrize('delay', [0, 1, 10, 25])
def test_replay_reproduces_the_admittance_bit_for_bit(delay: int) -> None:
    rng = np.random.default_rng(delay)
    forces = rng.normal(0.0, 3.0, (400, 3))
    truth, predicted, _, replays = _run(forces, delay)
    for k in range(delay, len(forces)):
        assert np.array_equal(predicted[k], truth[k]), k  # exact, not close
    assert replays == 1  # every later reference confirmed the prediction: no replay needed


def test_replay_reproduces_the_clamped_admittance_bit_for_bit() -> None:
    # a large steady force drives the platform into its speed limit and then the box/cable limits
    forces = np.tile([60.0, 40.0, -80.0], (1500, 1))
    truth, predicted, clamped, _ = _run(forces, 20)
    assert any(clamped[20:]), 'the case must exercise the limits'
    for k in range(20, len(forces)):
        assert np.array_equal(predicted[k], truth[k]), k


def test_prediction_follows_the_forces_sent_after_the_reference() -> None:
    adm, pred = _pair()
    stamps = [10, 20, 30, 40]
    forces = [np.array([1.0, 0.0, 0.0]), np.array([2.0, 1.0, 0.0]), np.array([0.0, -1.0, 3.0]),
              np.array([5.0, 5.0, 5.0])]
    s0 = adm.step(forces[0])
    pred.sent(stamps[0], forces[0])
    pred.sent(stamps[1], forces[1])
    p = pred.reference(stamps[0], s0.position, s0.velocity)
    assert p.replayed == 1
    for st, tau in zip(stamps[2:], forces[2:], strict=True):
        pred.sent(st, tau)  # advanced incrementally, as if replayed again
    for tau in forces[1:]:
        s = adm.step(tau)
    assert np.array_equal(pred.prediction.position, s.position)
    assert np.array_equal(pred.prediction.velocity, s.velocity)
    assert pred.prediction.replayed == 3


def test_a_reference_that_differs_from_the_prediction_is_replayed() -> None:
    adm, pred = _pair()
    taus = [np.array([3.0, 0.0, 0.0])] * 6
    refs = []
    for k, tau in enumerate(taus):
        pred.sent(k + 1, tau)
        s = adm.step(tau)
        refs.append((s.position.copy(), s.velocity.copy()))
    pred.reference(1, *refs[0])
    assert pred.replays == 1
    pred.reference(2, *refs[1])
    assert pred.replays == 1  # confirmed
    # sam-admittance was re-anchored (held at rest elsewhere) and integrated forces 4..6 from there
    adm.reset(np.asarray(CFG.platform.nominal_position) + [0.0, 0.01, 0.0])
    s3 = adm.state
    for tau in taus[3:]:
        s = adm.step(tau)
    p = pred.reference(3, s3.position, s3.velocity)
    assert pred.replays == 2 and p.replayed == 3
    assert np.array_equal(p.position, s.position) and np.array_equal(p.velocity, s.velocity)


def test_unknown_or_too_old_stamps_are_used_as_is() -> None:
    _, pred = _pair()
    x, v = np.array(CFG.platform.nominal_position), np.array([0.01, 0.0, 0.0])
    p = pred.reference(5, x, v)  # nothing sent yet (restart)
    assert not p.matched and np.array_equal(p.position, x) and np.array_equal(p.velocity, v)
    for k in range(60):
        pred.sent(100 + k, np.ones(3))
    p = pred.reference(100, x, v)  # evicted: beyond max_replay = 50
    assert not p.matched and p.replayed == 0
    p = pred.reference(150, x, v)  # kept: 9 forces after it
    assert p.matched and p.replayed == 9
    p = pred.reference(150_000, x, v)  # a held reference stamped with the admittance's own clock
    assert not p.matched
    pred.sent(200, np.ones(3))  # not advanced from an unmatched reference
    assert np.array_equal(pred.prediction.position, x)


def test_clock_jump_back_clears_the_history() -> None:
    _, pred = _pair()
    pred.sent(1000, np.zeros(3))
    pred.sent(10, np.zeros(3))
    assert pred.oldest_stamp() == 10
    with pytest.raises(ValueError, match='max_replay'):
        ReferencePredictor(Admittance(), 0)
