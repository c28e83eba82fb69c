"""Winch back-ends without CAN: frozen and ideal (rate/acceleration limited) cables."""

from __future__ import annotations

import numpy as np
import pytest
from sam_sim.errors import SimInputError
from sam_sim.winches import FrozenWinches, IdealWinches, WinchBackend

from sam_description import load_config

CFG = load_config()
DT = 1e-3


def test_backends_satisfy_the_protocol() -> None:
    assert isinstance(FrozenWinches(np.full(3, 0.8)), WinchBackend)
    assert isinstance(IdealWinches(np.full(3, 0.8), config=CFG), WinchBackend)


def test_frozen_winches_never_move() -> None:
    w = FrozenWinches(np.array([0.8, 0.9, 1.0]))
    for _ in range(10):
        w.advance(DT)
    assert np.array_equal(w.cable_lengths(), [0.8, 0.9, 1.0])
    with pytest.raises(SimInputError):
        FrozenWinches(np.array([0.8, -0.1, 0.8]))


def test_ideal_winches_reach_the_target_within_rate_and_acceleration_limits() -> None:
    w = IdealWinches(np.full(3, 0.8), config=CFG)
    w.command(np.array([1.0, 0.7, 0.8]))
    prev_l, prev_v = w.cable_lengths().copy(), np.zeros(3)
    for _ in range(3000):
        w.advance(DT)
        v = (w.cable_lengths() - prev_l) / DT
        assert np.all(np.abs(v) <= w.max_rate + 1e-9)
        assert np.all(np.abs(v - prev_v) <= w.max_acceleration * DT + 1e-6)
        prev_l, prev_v = w.cable_lengths().copy(), v
    assert np.allclose(w.cable_lengths(), [1.0, 0.7, 0.8], atol=1e-9)
    assert np.all(np.abs(w.cable_rates()) < 1e-9)


def test_ideal_winches_clamp_and_brake() -> None:
    w = IdealWinches(np.full(3, 0.8), config=CFG)
    clamped = w.command(np.array([2.0, 0.8, 0.1]), np.array([0.1, 0.1, 0.1]))
    assert clamped.tolist() == [True, False, True]
    for _ in range(8000):
        w.advance(DT)
    assert w.cable_lengths()[0] == pytest.approx(CFG.cable.length_max)
    assert w.cable_lengths()[2] == pytest.approx(CFG.cable.length_min)
    w.command(np.full(3, 0.9))
    w.set_brake(True)
    before = w.cable_lengths().copy()
    for _ in range(100):
        w.advance(DT)
    assert np.array_equal(w.cable_lengths(), before)
    with pytest.raises(SimInputError):
        w.command(np.array([np.nan, 0.8, 0.8]))
