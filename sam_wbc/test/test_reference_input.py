"""sam_wbc.reference_input without a node: the sim-time wait for the reference, the held reference."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from sam_wbc import reference_input
from sam_wbc.latency import ReferencePredictor
from sam_wbc.reference_check import ReferenceCheck, ReferenceLimits
from sam_wbc.reference_input import ReferenceInput

from sam_admittance import Admittance, AdmittanceConfig
from sam_admittance import stamps as admittance_stamps
from sam_description import Rigging, load_config

CFG = load_config()
RATE = 500.0
X0 = np.array(CFG.platform.nominal_position, dtype=float)
STATE_NS = 5_000_000_000  # the joint state's stamp: the clock the references' stamps are checked on


class _Log:
    def __init__(self) -> None:
        self.lines: list[tuple[str, str]] = []

    def error(self, msg: str, **_: Any) -> None:
        self.lines.append(('error', msg))

    def warning(self, msg: str, **_: Any) -> None:
        self.lines.append(('warning', msg))


def _input(*, sim: bool = True, start_wait_s: float = 10.0) -> tuple[ReferenceInput, dict[str, Any]]:
    adm = AdmittanceConfig.from_description(CFG, rate_hz=RATE)
    rig = Rigging.from_config(CFG)
    t = {'now': 0.0, 'rejected': [], 'log': _Log()}
    ri = ReferenceInput(
        ReferenceCheck(ReferenceLimits.from_admittance(adm, rig), rig), ReferencePredictor(Admittance(adm), 250),
        X0, history=250, sim=sim, on_js_trigger=True, start_wait_s=start_wait_s, timeout_s=0.2, compensate=True,
        throttle_s=1.0, now=lambda: t['now'], clock_ns=lambda: STATE_NS, state_stamp=lambda: divmod(STATE_NS, 10**9),
        com_task_enabled=lambda: True, reject=lambda kind, exc: t['rejected'].append(kind),
        publisher_count=lambda: 1, logger=t['log'])
    return ri, t


def _at_rest(x: np.ndarray = X0) -> np.ndarray:
    return np.concatenate([x, np.zeros(6)])


def test_a_step_waits_for_the_start_reference_then_for_the_answer_to_each_force() -> None:
    ri, _ = _input()
    assert not ri.received
    assert ri.must_wait() and ri.must_wait()  # one wait, however many times it is asked
    assert ri.waits == 1
    assert ri.use(_at_rest(), admittance_stamps.START_NS)  # the answer the waiting state needs: step now
    assert ri.received and not ri.must_wait()
    ri.sent(STATE_NS, np.zeros(3))
    assert ri.last_force_ns == STATE_NS
    assert ri.must_wait() and ri.waits == 2  # the reference answering that force has not come
    assert ri.use(_at_rest(), STATE_NS)
    assert not ri.must_wait()


def test_a_reference_nobody_waits_for_releases_nothing() -> None:
    ri, _ = _input()
    assert not ri.use(_at_rest(), admittance_stamps.START_NS)
    ri, _ = _input(sim=False)
    assert not ri.must_wait()  # on the wall clock a step never waits
    assert not ri.use(_at_rest(), STATE_NS)


def test_a_wait_gives_up_after_the_wall_time_limit(monkeypatch: pytest.MonkeyPatch) -> None:
    wall = [100.0]
    monkeypatch.setattr(reference_input.time, 'monotonic', lambda: wall[0])
    ri, t = _input()
    ri.use(_at_rest(), admittance_stamps.START_NS)
    ri.sent(STATE_NS, np.zeros(3))
    assert ri.must_wait()
    wall[0] += ri.REFERENCE_WAIT_S / 2
    assert not ri.wait_timed_out()
    wall[0] += ri.REFERENCE_WAIT_S
    assert ri.wait_timed_out() and ri.wait_timeouts == 1
    assert not ri.wait_timed_out()  # nothing waits any more
    assert not ri.must_wait()  # and the next states step on until a reference comes again
    assert 'stepping on without it' in t['log'].lines[-1][1]


def test_a_bad_reference_is_rejected_and_the_last_good_one_held() -> None:
    ri, t = _input(sim=False)
    assert ri.use(_at_rest(), STATE_NS) is False and ri.received
    bad = _at_rest()
    bad[0] = np.nan
    ri.use(bad, STATE_NS + 2_000_000)
    ri.use(_at_rest(np.array([5.0, 5.0, 5.0])), STATE_NS + 4_000_000)
    assert t['rejected'][0] == 'platform reference'
    assert t['rejected'][1].startswith('platform reference (')
    assert np.array_equal(ri.x, X0)


def test_a_stale_reference_is_its_position_at_rest() -> None:
    ri, t = _input(sim=False)
    moving = _at_rest()
    moving[3:6] = [0.01, 0.0, 0.0]
    ri.use(moving, STATE_NS)
    x, v, _ = ri.state(0.1)
    assert v[0] == pytest.approx(0.01) and not t['log'].lines
    x, v, a = ri.state(0.3)
    assert np.array_equal(x, X0) and not v.any() and not a.any()
    assert 'no fresh platform reference' in t['log'].lines[-1][1]


def test_the_replay_values_are_those_of_the_window_since_the_last_call() -> None:
    ri, _ = _input(sim=False)
    ri.sent(STATE_NS, np.zeros(3))
    ri.use(_at_rest(), STATE_NS)
    first = ri.replay_values()
    assert first['latency_compensation'] is True and 'reference age last [ms]' in first
    assert 'reference age last [ms]' not in ri.replay_values()
