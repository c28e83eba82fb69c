"""Trajectory core: shapes are continuous, start/end at the anchor, honour their parameters (no ROS)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sam_wbc.teleop import ParameterError, Pose
from sam_wbc.trajectory import PEAK_RATE, Trajectory, TrajectoryConfig, blend

ANCHOR = Pose.validated([-0.737, 0.0, -1.717], [0.0, 0.9, 0.0, 0.43])
DT = 1e-3

CONFIGS = {
    'lateral_mj': TrajectoryConfig(),
    'lateral_sin_sym': TrajectoryConfig(timing='sinusoidal', symmetric=True, amplitude_m=0.2, repetitions=3,
                                        duration_s=6.0),
    'pick_mj': TrajectoryConfig(shape='pick_and_place', amplitude_m=0.25, duration_s=12.0, repetitions=2),
    'pick_sin': TrajectoryConfig(shape='pick_and_place', timing='sinusoidal', lift_m=0.0, duration_s=6.0,
                                 start_delay_s=0.0, direction=(1.0, 1.0, 0.5)),
}


def dense(tr: Trajectory, margin: float = 1.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = np.arange(-margin, tr.total_s + margin, DT)
    d, v = tr.displacement(t)
    return t, tr.anchor.position + d, v


@pytest.mark.parametrize('timing', ['minimum_jerk', 'sinusoidal'])
def test_blend_boundary_values_and_derivative(timing: str) -> None:
    tau = np.linspace(0.0, 1.0, 10001)
    s, ds = blend(tau, timing)
    assert s[0] == 0.0 and s[-1] == pytest.approx(1.0, abs=1e-15)
    assert ds[0] == pytest.approx(0.0, abs=1e-15) and ds[-1] == pytest.approx(0.0, abs=1e-12)
    assert np.all(np.diff(s) >= 0.0)  # monotone: never overshoots a waypoint
    assert np.gradient(s, tau)[1:-1] == pytest.approx(ds[1:-1], abs=1e-6)
    assert ds.max() == pytest.approx(PEAK_RATE[timing], rel=1e-6)


@pytest.mark.parametrize('name', list(CONFIGS))
def test_shapes_start_and_end_at_the_anchor_and_are_continuous(name: str) -> None:
    tr = Trajectory(CONFIGS[name], ANCHOR)
    t, p, v = dense(tr)
    assert p[0] == pytest.approx(ANCHOR.position, abs=1e-15)
    assert tr.positions(0.0) == pytest.approx(ANCHOR.position, abs=1e-15)
    assert tr.positions(tr.total_s) == pytest.approx(ANCHOR.position, abs=1e-12)
    assert p[-1] == pytest.approx(ANCHOR.position, abs=1e-12)
    # C0: no jump bigger than peak speed * dt; C1: velocity continuous and equal to the derivative
    steps = np.linalg.norm(np.diff(p, axis=0), axis=1)
    assert steps.max() <= tr.peak_speed_mps * DT * (1 + 1e-9)
    dv = np.linalg.norm(np.diff(v, axis=0), axis=1)
    acc_bound = max(PEAK_ACC[tr.config.timing] * s.length / s.duration ** 2 for s in tr.segments if s.length)
    assert dv.max() <= acc_bound * DT * 1.01
    fd = np.gradient(p, t, axis=0)
    assert fd[2:-2] == pytest.approx(v[2:-2], abs=acc_bound * DT * 2)
    # at rest before the start and after the end
    assert np.all(v[t < tr.config.start_delay_s] == 0.0)
    assert np.all(v[t > tr.total_s] == 0.0)
    # orientation held
    assert np.array_equal(tr.sample(0.37 * tr.total_s).pose.orientation, ANCHOR.orientation)


#: Peak |d2s/dtau2| of the timing laws: 10/sqrt(3) for minimum jerk, pi^2/2 for the cosine.
PEAK_ACC = {'minimum_jerk': 10.0 / np.sqrt(3.0), 'sinusoidal': np.pi ** 2 / 2.0}


@pytest.mark.parametrize('name', list(CONFIGS))
def test_velocity_is_bounded_by_the_analytic_peak_and_max_speed(name: str) -> None:
    tr = Trajectory(CONFIGS[name], ANCHOR)
    _, _, v = dense(tr, margin=0.0)
    speed = np.linalg.norm(v, axis=1)
    assert speed.max() <= tr.peak_speed_mps * (1 + 1e-9)
    assert speed.max() == pytest.approx(tr.peak_speed_mps, rel=1e-4)  # the bound is reached: it is tight
    assert tr.peak_speed_mps <= tr.config.max_speed_mps


def test_lateral_amplitude_duration_and_repetitions_are_honoured() -> None:
    cfg = TrajectoryConfig(amplitude_m=0.2, duration_s=5.0, repetitions=3, start_delay_s=2.0)
    tr = Trajectory(cfg, ANCHOR)
    assert tr.cycle_s == pytest.approx(5.0) and tr.total_s == pytest.approx(17.0)
    t, p, _ = dense(tr)
    d = p - ANCHOR.position
    # sideways only (direction y), by exactly the amplitude
    assert np.abs(d[:, [0, 2]]).max() == 0.0
    assert d[:, 1].max() == pytest.approx(0.2, abs=1e-12) and d[:, 1].min() == pytest.approx(0.0, abs=1e-15)
    # the peak of each repetition, at the middle of each cycle
    for k in range(3):
        assert tr.positions(2.0 + 5.0 * k + 2.5)[1] - ANCHOR.position[1] == pytest.approx(0.2, abs=1e-12)
        assert tr.positions(2.0 + 5.0 * k)[1] == pytest.approx(ANCHOR.position[1], abs=1e-12)
    # start delay: at rest at the anchor
    assert np.all(d[(t >= 0) & (t < 2.0)] == 0.0)
    # exactly three excursions
    peaks = np.sum((d[1:-1, 1] > d[:-2, 1]) & (d[1:-1, 1] >= d[2:, 1]) & (d[1:-1, 1] > 0.1))
    assert peaks == 3


def test_symmetric_lateral_goes_both_ways() -> None:
    tr = Trajectory(TrajectoryConfig(symmetric=True, amplitude_m=0.1, direction=(0.0, -2.0, 0.0)), ANCHOR)
    _, p, _ = dense(tr)
    dy = p[:, 1] - ANCHOR.position[1]
    assert dy.min() == pytest.approx(-0.1, abs=1e-12) and dy.max() == pytest.approx(0.1, abs=1e-12)
    # direction (0, -1, 0): the first excursion is towards -y
    first = dy[np.argmax(np.abs(dy) > 0.05)]
    assert first < 0


def test_pick_and_place_visits_its_waypoints_in_order() -> None:
    cfg = TrajectoryConfig(shape='pick_and_place', amplitude_m=0.2, lift_m=0.08, grasp_pause_s=1.5,
                           duration_s=10.0, start_delay_s=0.0)
    tr = Trajectory(cfg, ANCHOR)
    assert [s.label for s in tr.segments] == ['approach', 'descend', 'grasp', 'lift', 'transfer', 'place',
                                              'release', 'lift', 'return']
    a = ANCHOR.position
    pick = a + [0, -0.1, -0.08]
    place = a + [0, 0.1, -0.08]
    t0, visits = 0.0, {}
    for s in tr.segments:
        visits.setdefault(s.label, []).append((t0, t0 + s.duration))
        t0 += s.duration
    assert t0 == pytest.approx(10.0)
    (g0, g1), = visits['grasp']
    (r0, r1), = visits['release']
    assert g1 - g0 == pytest.approx(1.5) and r1 - r0 == pytest.approx(1.5)
    for t in np.linspace(g0, g1, 7):  # the grasp pause holds still at the pick point
        assert tr.positions(t) == pytest.approx(pick, abs=1e-12)
        assert np.linalg.norm(tr.displacement(t)[1]) == pytest.approx(0.0, abs=1e-12)
    for t in np.linspace(r0, r1, 7):
        assert tr.positions(t) == pytest.approx(place, abs=1e-12)
    # the transfer happens at the lifted height: never lower than lift_m below the anchor
    _, p, _ = dense(tr, margin=0.0)
    assert p[:, 2].min() == pytest.approx(a[2] - 0.08, abs=1e-12)
    (x0, x1), = visits['transfer']
    for t in np.linspace(x0, x1, 11):
        assert tr.positions(t)[2] == pytest.approx(a[2], abs=1e-12)
    # the labels reported by sample() follow the segments
    assert tr.sample((g0 + g1) / 2).segment == 'grasp'
    assert tr.sample((x0 + x1) / 2).segment == 'transfer'


def test_sample_bookkeeping() -> None:
    tr = Trajectory(TrajectoryConfig(duration_s=4.0, repetitions=2, start_delay_s=1.0), ANCHOR)
    s = tr.sample(0.5)
    assert (s.repetition, s.segment, s.done) == (0, 'start_delay', False)
    assert tr.sample(1.5).repetition == 1 and tr.sample(1.5).segment == 'out'
    assert tr.sample(4.5).repetition == 1 and tr.sample(4.5).segment == 'back'
    assert tr.sample(5.5).repetition == 2
    end = tr.sample(9.0)
    assert end.done and end.progress == 1.0 and end.segment == 'done'
    assert not tr.sample(8.999).done
    assert tr.sample(4.5).progress == pytest.approx(0.5)


@settings(max_examples=60, deadline=None)
@given(amplitude=st.floats(0.01, 0.3), duration=st.floats(2.0, 30.0), reps=st.integers(1, 4),
       timing=st.sampled_from(['minimum_jerk', 'sinusoidal']), shape=st.sampled_from(['lateral', 'pick_and_place']),
       t=st.floats(-1.0, 200.0))
def test_any_valid_configuration_stays_within_its_envelope(amplitude: float, duration: float, reps: int,
                                                           timing: str, shape: str, t: float) -> None:
    cfg = TrajectoryConfig(shape=shape, timing=timing, amplitude_m=amplitude, duration_s=duration, repetitions=reps,
                           grasp_pause_s=min(1.0, duration / 4), max_speed_mps=2.0)
    tr = Trajectory(cfg, ANCHOR)
    d, v = tr.displacement(t)
    reach = np.hypot(amplitude / 2 if shape == 'pick_and_place' else amplitude, cfg.lift_m if shape != 'lateral' else 0)
    assert np.linalg.norm(d) <= reach + 1e-12
    assert np.linalg.norm(v) <= tr.peak_speed_mps * (1 + 1e-9)
    assert np.all(np.isfinite(d)) and np.all(np.isfinite(v))


@pytest.mark.parametrize(('kwargs', 'name'), [
    ({'shape': 'circle'}, 'shape'),
    ({'timing': 'linear'}, 'timing'),
    ({'amplitude_m': 0.0}, 'amplitude_m'),
    ({'amplitude_m': 1.5}, 'amplitude_m'),
    ({'duration_s': -1.0}, 'duration_s'),
    ({'repetitions': 0}, 'repetitions'),
    ({'repetitions': 2.5}, 'repetitions'),
    ({'start_delay_s': float('nan')}, 'start_delay_s'),
    ({'direction': (0.0, 0.0, 0.0)}, 'direction'),
    ({'shape': 'pick_and_place', 'direction': (0.0, 0.0, 1.0)}, 'direction'),
    ({'shape': 'pick_and_place', 'duration_s': 2.0, 'grasp_pause_s': 1.0}, 'duration_s'),
    ({'max_speed_mps': 0.0}, 'max_speed_mps'),
])
def test_invalid_configuration_names_the_parameter(kwargs: dict[str, object], name: str) -> None:
    with pytest.raises(ParameterError) as e:
        TrajectoryConfig(**kwargs)
    assert e.value.name == name and 'expected' in str(e.value)


def test_too_fast_a_path_is_refused_naming_the_duration_it_needs() -> None:
    cfg = TrajectoryConfig(amplitude_m=0.3, duration_s=2.0, max_speed_mps=0.25)
    with pytest.raises(ParameterError) as e:
        Trajectory(cfg, ANCHOR)
    assert e.value.name == 'duration_s'
    need = float(str(e.value).split('>= ')[1].split(' s')[0])
    # the duration it asks for is enough, and just enough
    assert Trajectory(TrajectoryConfig(amplitude_m=0.3, duration_s=need * 1.001), ANCHOR).peak_speed_mps <= 0.25
    with pytest.raises(ParameterError):
        Trajectory(TrajectoryConfig(amplitude_m=0.3, duration_s=need * 0.99), ANCHOR)
