"""The target profile: limits respected, no overshoot, exact arrival, moving goals, braking."""

from __future__ import annotations

import numpy as np
import pytest
from sam_winch_driver.ramp import brake, track

V, A, DT = 170_000.0, 530_000.0, 1e-3  # the default limits at 1 kHz [inc/s], [inc/s^2]


def run(p: float, v: float, goal: float, v_goal: float = 0.0, steps: int = 5000) -> tuple[np.ndarray, np.ndarray]:
    ps, vs = [p], [v]
    for k in range(1, steps + 1):
        p, v = track(p, v, goal + v_goal * k * DT, v_goal, V, A, DT)
        ps.append(p)
        vs.append(v)
    return np.array(ps), np.array(vs)


@pytest.mark.parametrize('seed', range(20))
def test_random_steps_arrive_exactly_within_limits_without_overshoot(seed: int) -> None:
    rng = np.random.default_rng(seed)
    p0, goal = rng.uniform(-3e5, 3e5, 2)
    v0 = rng.uniform(-0.5, 0.5) * V * (seed % 2)  # half of the cases start moving
    ps, vs = run(p0, v0, goal)
    assert ps[-1] == goal and vs[-1] == 0.0
    assert np.abs(vs).max() <= V + 1e-6
    assert np.abs(np.diff(vs)).max() <= A * DT * (1 + 1e-9)
    # starting at rest, never beyond the goal by a visible amount: targets are rounded to whole
    # increments, and the discrete braking curve overshoots by a small fraction of one
    if v0 == 0.0:
        s = np.sign(goal - p0)
        assert (s * (ps - goal)).max() < 0.1


def test_step_takes_the_minimum_time_of_a_trapezoid() -> None:
    d = 2e5
    ps, _ = run(0.0, 0.0, d)
    arrival = int(np.argmax(ps == d)) * DT
    t_min = d / V + V / A  # accelerate to V, cruise, decelerate
    assert t_min <= arrival <= t_min + 0.01


def test_moving_goal_is_caught_and_followed() -> None:
    ps, vs = run(0.0, 0.0, 5e4, v_goal=50_000.0, steps=3000)
    goal = 5e4 + 50_000.0 * np.arange(len(ps)) * DT
    assert abs(ps[-1] - goal[-1]) < 1e-6 and abs(vs[-1] - 50_000.0) < 1e-6


def test_brake_stops_within_the_acceleration_limit() -> None:
    p, v, n = 0.0, V, 0
    while v != 0.0:
        v_prev = v
        p, v = brake(p, v, A, DT)
        assert abs(v - v_prev) <= A * DT + 1e-9
        n += 1
    assert n == int(np.ceil(V / (A * DT)))
    assert p == pytest.approx(V * V / (2 * A), rel=0.01)  # the braking distance
    assert brake(p, 0.0, A, DT) == (p, 0.0)  # at rest it holds
