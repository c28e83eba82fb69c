"""Simulator step logic without ROS: command latch, stale -> LWR-like hold, scheduled disturbances."""

from __future__ import annotations

import math

import numpy as np
import pytest
from sam_sim.errors import SimConfigError, SimInputError
from sam_sim.physics import PhysicsParams, SamPhysics
from sam_sim.simulator import Disturbances, HoldSettings, Simulator


def _sim(**kw) -> Simulator:
    return Simulator(SamPhysics(params=PhysicsParams(crane_damping=200.0, hook_damping=100.0)), **kw)


def test_fresh_command_is_applied_then_stale_holds_the_pose() -> None:
    s = _sim(hold=HoldSettings(command_timeout_s=0.02))
    assert s.holding or s.command_age() == math.inf
    tau = s.physics.gravity_torque() + np.array([3.0, 0, 0, 0, 0, 0, 0])
    s.command(tau)
    s.step()
    assert not s.holding and np.allclose(s.physics.tau_arm, tau)
    for _ in range(19):
        s.step()
    assert not s.holding  # 20 ms old: still fresh
    s.step()
    s.step()
    assert s.holding and s.hold_events == 1
    q_hold = s.physics.q_arm.copy()
    for _ in range(3000):
        s.step()
    # the hold law (gravity compensation + joint impedance) keeps the pose where the command stopped
    assert np.abs(s.physics.q_arm - q_hold).max() < 0.02
    assert np.abs(s.physics.v_arm).max() < 1e-3


def test_pure_gravity_compensation_hold_keeps_a_resting_arm_at_rest() -> None:
    s = _sim(hold=HoldSettings(stiffness=0.0, damping=0.0))
    q0 = s.physics.q_arm.copy()
    for _ in range(500):
        s.step()
    assert np.abs(s.physics.q_arm - q0).max() < 1e-6  # at equilibrium nothing moves


def test_invalid_commands_are_rejected_and_counted() -> None:
    s = _sim()
    s.command(np.zeros(7))
    for bad in ([np.nan] * 7, [0.0] * 6):
        with pytest.raises(SimInputError):
            s.command(np.array(bad))
    assert s.commands_rejected == 2
    s.step()
    assert np.array_equal(s.physics.tau_arm, np.zeros(7))  # the last good one


def test_wrench_window_and_payload_time() -> None:
    d = Disturbances(ee_wrench=np.array([0.0, 10.0, 0.0, 0.0, 0.0, 0.0]), ee_wrench_start_s=0.01,
                     ee_wrench_duration_s=0.02, payload_mass=1.0, payload_time_s=0.015)
    s = _sim(disturbances=d)
    m0 = s.physics.suspended_mass()
    seen_on = []
    for _ in range(40):
        s.step()
        seen_on.append(bool(s.physics._wrench.any()))
    assert seen_on.index(True) == 10 and seen_on.count(True) == 20  # [0.01, 0.03) s at 1 kHz
    assert s.physics.suspended_mass() == pytest.approx(m0 + 1.0)


@pytest.mark.parametrize(('field', 'value'), [('payload_mass', -1.0), ('ee_wrench_start_s', -0.1),
                                              ('payload_time_s', float('nan'))])
def test_invalid_disturbances_name_the_field(field: str, value: float) -> None:
    with pytest.raises(SimConfigError, match=field):
        Disturbances(**{field: value}).validated()
