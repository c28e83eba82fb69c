"""Which forces are admittance steps (sam_admittance.guards): the stamps' schedule, the node's clock, the bound."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sam_admittance.guards import CLOCK_RATE_MARGIN, StepRate, default_max_force, force_plausible
from sam_description import load_config

RATE = 500.0
P_NS = 2_000_000


class Clock:
    def __init__(self, t: float = 0.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


class Guard:
    """A StepRate fed with a test clock's time."""

    def __init__(self, tolerance: float, catch_up_s: float, clock: Clock) -> None:
        self.rate, self.clock = StepRate(RATE, tolerance, catch_up_s), clock

    def admit(self, stamp_ns: int) -> bool:
        return self.rate.admit(stamp_ns, self.clock())

    def __getattr__(self, name: str):
        return getattr(self.rate, name)


def guard(tolerance: float = 0.0, catch_up_s: float = 0.25, clock: Clock | None = None) -> Guard:
    return Guard(tolerance, catch_up_s, clock if clock is not None else Clock())


@given(n=st.integers(1, 3000), start=st.integers(0, 10**12), catch_up=st.sampled_from([0.0, 0.01, 0.25]))
@settings(max_examples=60, deadline=None)
def test_one_force_per_period_is_always_a_step(n, start, catch_up):
    """The normal graph: stamps whole periods apart, arriving one per period of the node's clock."""
    clock = Clock(100.0)
    g = guard(0.0, catch_up, clock)
    for k in range(n):
        clock.t = 100.0 + k / RATE
        assert g.admit(start + 1 + k * P_NS), k
    assert g.dropped == 0


@given(gaps=st.lists(st.integers(1, 5), min_size=1, max_size=400))
@settings(max_examples=60, deadline=None)
def test_stamps_whole_periods_apart_with_missed_ones_are_all_steps(gaps):
    """A sender that skipped states (a loaded sam-wbc on real time): intervals of 1..5 periods."""
    clock = Clock()
    g = guard(clock=clock)
    t_ns = 10**9
    for gap in gaps:
        t_ns += gap * P_NS
        clock.t = t_ns * 1e-9
        assert g.admit(t_ns)


def test_period_is_never_longer_than_the_simulators_whole_ns_step():
    for rate in (300.0, 333.0, 500.0, 700.0, 1000.0, 3000.0):
        g = StepRate(rate, 0.0, 0.0)
        assert g.period_ns <= round(1e9 / rate)
        assert g.period_ns <= int(1e9 / rate)


@given(rate=st.sampled_from([300.0, 333.0, 700.0]), n=st.integers(1, 2000))
@settings(max_examples=20, deadline=None)
def test_a_simulator_at_an_odd_rate_is_on_the_schedule(rate, n):
    dt_ns = round(1e9 / rate)  # sam-sim's step
    g = StepRate(rate, 0.0, 0.25)
    for k in range(1, n + 1):
        assert g.admit(k * dt_ns, k * dt_ns * 1e-9)


@given(burst=st.integers(2, 20000), spacing_ns=st.integers(0, P_NS - 1),
       tolerance=st.sampled_from([0.0, 0.5, 0.9, 3.0]))
@settings(max_examples=60, deadline=None)
def test_a_burst_of_densely_stamped_forces_is_a_few_steps(burst, spacing_ns, tolerance):
    """Forces stamped closer than a period: the steps follow the stamps' span, plus the tolerance."""
    g = guard(tolerance, catch_up_s=100.0)  # the node clock's credits are not what limits here
    t0 = 10**9
    steps = sum(g.admit(t0 + k * spacing_ns) for k in range(burst))
    span_ns = (burst - 1) * spacing_ns
    assert steps <= 1 + (span_ns + round(tolerance * P_NS)) // P_NS
    assert g.early == burst - steps


@given(burst=st.integers(1, 5000), tolerance=st.sampled_from([0.0, 0.5, 0.99]))
@settings(max_examples=30, deadline=None)
def test_with_a_tolerance_below_one_period_a_burst_within_one_period_is_one_step(burst, tolerance):
    g = guard(tolerance, catch_up_s=100.0)
    span = P_NS - round(tolerance * P_NS) - 1
    assert sum(g.admit(10**9 + span * k // burst) for k in range(burst)) == 1


def test_identical_stamps_are_one_step():
    g = guard(0.5)
    assert g.admit(5 * P_NS)
    assert not any(g.admit(5 * P_NS) for _ in range(100))
    assert g.early == 100


@given(jitter=st.lists(st.floats(0.0, 0.9), min_size=2, max_size=300))
@settings(max_examples=60, deadline=None)
def test_a_timer_senders_lateness_within_the_tolerance_is_no_drop(jitter):
    """trigger:=timer: each stamp up to 0.9 periods late on its tick; tolerance one period."""
    g = guard(tolerance=1.0)
    for k, late in enumerate(jitter):
        assert g.admit(10**9 + k * P_NS + round(late * P_NS)), k


def test_a_stamp_older_than_the_last_step_starts_a_new_schedule():
    g = guard()
    for k in range(1, 11):
        assert g.admit(10**9 + k * P_NS)
    assert g.admit(P_NS)  # the sender's clock restarted
    assert g.restarts == 1
    assert not g.admit(P_NS + P_NS // 2)
    assert g.admit(2 * P_NS)


@given(n=st.integers(1, 20000), catch_up=st.sampled_from([0.0, 0.05, 0.25]),
       window_s=st.sampled_from([0.0, 0.01, 1.0]))
@settings(max_examples=60, deadline=None)
def test_fabricated_stamps_cannot_outrun_the_node_clock(n, catch_up, window_s):
    """Stamps one period apart but n of them within window_s of the node's clock: credits limit them."""
    clock = Clock(50.0)
    g = guard(0.0, catch_up, clock)
    steps = 0
    for k in range(n):
        clock.t = 50.0 + window_s * k / n
        steps += g.admit(10**9 + k * P_NS)
    elapsed = window_s * (n - 1) / n
    assert steps <= math.floor(1.0 + catch_up * RATE + elapsed * RATE * (1.0 + CLOCK_RATE_MARGIN) + 1e-9)
    assert steps >= min(n, math.floor(1.0 + catch_up * RATE + 1e-9))  # the catch-up is there at once
    assert g.over_budget == n - steps


@given(n=st.integers(1, 3000))
@settings(max_examples=30, deadline=None)
def test_unstamped_forces_are_scheduled_on_their_arrival(n):
    clock = Clock()
    g = guard(0.5, 0.0, clock)
    for k in range(n):
        clock.t = k / RATE
        assert g.admit(0)
    assert not g.admit(0)  # a second one in the same period
    assert g.early == 1
    g = guard(0.5, 0.25, clock)
    assert sum(g.admit(0) for _ in range(n)) == 1  # a burst arriving at once


def test_a_stall_up_to_catch_up_is_caught_up_in_full_and_the_credits_recover():
    """The node stalls; the forces sent meanwhile arrive at once and each is a step."""
    clock = Clock()
    g = guard(0.0, 0.25, clock)
    t_ns = 10**9
    for stall_periods in (100, 124, 124, 124):
        for _ in range(500):  # 1 s of the normal graph
            t_ns += P_NS
            clock.t = t_ns * 1e-9
            assert g.admit(t_ns)
        clock.t = (t_ns + stall_periods * P_NS) * 1e-9  # everything sent during the stall arrives now
        for _ in range(stall_periods):
            t_ns += P_NS
            assert g.admit(t_ns)
    assert g.dropped == 0


def test_a_restarted_simulation_clock_earns_from_its_new_time():
    clock = Clock(1000.0)
    g = guard(0.0, 0.0, clock)
    assert g.admit(10**9)
    clock.t = 0.0
    assert not g.admit(10**9 + P_NS)
    assert g.over_budget == 1
    clock.t = 1.0 / RATE
    assert g.admit(10**9 + 2 * P_NS)


@pytest.mark.parametrize(('args', 'match'), [((0.0, 0.0, 0.0), 'rate_hz'), ((RATE, -1.0, 0.0), 'stamp_tolerance'),
                                             ((RATE, 0.0, math.inf), 'catch_up')])
def test_invalid_settings_are_refused(args, match):
    with pytest.raises(ValueError, match=match):
        StepRate(*args)


def test_the_default_bound_is_the_weight_on_the_cables():
    cfg = load_config()
    w = default_max_force(cfg)
    assert w == pytest.approx(cfg.system_mass * cfg.gravity)
    assert 300.0 < w < 500.0
    assert force_plausible(w, 0.0, 0.0, w)
    assert not force_plausible(w * 0.6, w * 0.6, w * 0.6, w)


@given(f=st.tuples(*[st.floats(-1e4, 1e4)] * 3), bound=st.floats(1e-3, 1e4))
def test_plausible_is_the_norm_within_the_bound(f, bound):
    norm = math.sqrt(sum(v * v for v in f))
    if not math.isclose(norm, bound, rel_tol=1e-9):
        assert force_plausible(*f, bound) == (norm <= bound)
