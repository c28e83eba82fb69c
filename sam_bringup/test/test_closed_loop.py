"""The in-process closed loop (physics + WBC + admittance + driver + 3 EPOS4 on CAN): the paper's physics.

Winches off, the arm's sideways COM shift tilts the platform by the analytic static angle;
winches on, the same motion ends with the platform level and the COM under A. Runs are
bit-identical, and a limit-sensor hit stops its cable while the platform follows the physics.
"""

from __future__ import annotations

import numpy as np
from sam_bringup.closed_loop import ClosedLoop
from sam_sim.physics import SamPhysics
from sam_bringup.scenarios import experiment1, move_ee, summarize, tracking_wbc_config

from sam_description import Rigging, load_config

CFG = load_config()
#: The arm's start pose in these tests (fixed, not sam.yaml's home pose: the scenarios were sized for it).
ARM_POSE = np.array([0.0, 0.5, 0.0, -1.2, 0.0, -0.6, 0.0])
#: "the arm motion": the EE moves 15 cm sideways in 3 s (then holds), which shifts the COM ~25 mm
SHIFT = np.array([0.0, 0.15, 0.0])


def test_winches_on_arm_motion_ends_level_with_com_under_a() -> None:
    with ClosedLoop(q_arm=ARM_POSE, x_p='balanced') as loop:
        loop.run(0.5)
        move_ee(loop, SHIFT, 3.0)
        loop.run(8.0)
        end = summarize(loop.trace, loop.physics.t - 0.5)
        assert end.tilt_max_deg < 0.1, end
        assert end.com_max_mm < 1.0, end
        assert end.ee_error_max_mm < 1.0, end
        # the platform really moved under A, through the drives (actual lengths, FK)
        x_p = loop.physics.x_p
        assert np.linalg.norm(x_p[:2] - loop.trace.x_p[0][:2]) > 0.01
        assert np.allclose(x_p, loop.admittance.state.position, atol=2e-4)


def test_winches_off_same_motion_tilts_by_the_static_angle() -> None:
    # heavier pendulum damping only makes the settling faster: the static angle does not depend on it
    with ClosedLoop(q_arm=ARM_POSE, x_p='balanced', winches_enabled=False, crane_damping=400.0, hook_damping=150.0) as loop:
        lengths0 = loop.physics.cable_lengths.copy()
        loop.run(0.5)
        move_ee(loop, SHIFT, 3.0)
        loop.run(10.0)
        ph = loop.physics
        assert np.array_equal(ph.cable_lengths, lengths0)  # brakes on: frozen
        d = ph.com_in_rigging()
        shift_mm = 1e3 * np.hypot(d[0], d[1])
        assert shift_mm > 10.0
        analytic = np.arctan2(np.hypot(d[0], d[1]), -d[2])  # atan(horizontal COM offset / depth below A)
        tilt = ph.platform_tilt()
        assert abs(tilt - analytic) < 0.05 * analytic, (np.degrees(tilt), np.degrees(analytic))
        ref = Rigging.from_config(CFG).equilibrium_tilt(d - ph.x_p, ph.x_p)
        assert abs(tilt - float(ref.angle)) < 0.05 * float(ref.angle)
        assert summarize(loop.trace, ph.t - 0.5).tilt_final_deg > 1.0


def _experiment1(wbc_config: object | None = None) -> tuple[object, object]:
    with ClosedLoop(q_arm=ARM_POSE, x_p='balanced', wbc_config=wbc_config) as loop:
        loop.run(0.5)
        traj = experiment1(loop)
        t0 = loop.physics.t
        loop.run(traj.total_s + 3.0)  # type: ignore[attr-defined]
        return summarize(loop.trace, t0), summarize(loop.trace, loop.physics.t - 0.5)


def test_experiment1_horizontal_com_stays_within_1mm() -> None:
    """The paper's experiment 1 with COM gains of D/K = 0.01 s (scenarios.TRACKING_COM_GAINS)."""
    during, end = _experiment1(tracking_wbc_config())
    assert during.com_max_mm < 1.0, during
    assert during.tilt_max_deg < 0.1, during
    assert during.ee_error_max_mm < 15.0, during
    assert end.tilt_max_deg < 0.1 and end.com_max_mm < 1.0, end


def test_experiment1_ends_level_with_com_under_a_with_the_default_gains() -> None:
    during, end = _experiment1()
    assert end.tilt_max_deg < 0.1, end
    assert end.com_max_mm < 1.0, end
    assert during.tilt_max_deg < 5.0 and np.isfinite(during.com_max_mm)


def test_closed_loop_runs_are_bit_identical() -> None:
    digests, traces = [], []
    for _ in range(2):
        with ClosedLoop(q_arm=ARM_POSE, x_p='balanced') as loop:
            loop.run(0.2)
            move_ee(loop, SHIFT, 0.5)
            loop.run(0.6)
            digests.append(loop.digest())
            traces.append(loop.trace.array('com_rigging'))
    assert digests[0] == digests[1]
    assert np.array_equal(traces[0], traces[1])


def test_limit_sensor_hit_pauses_that_cable_and_the_platform_follows() -> None:
    """Cable 2 reaches its short-end optical sensor: the drive stops it, the others go on, no crash.

    The platform starts high (cables near 0.5 m) and the EE moves sideways so that cable 2 must
    shorten; its sensor is placed at 0.524 m (the drive's trip point is a public attribute) so it
    trips inside the range where the driver still finds it plausible, before the admittance's own
    cable-range clamp at 0.5 m.
    """
    sensor_m = 0.524
    x0 = SamPhysics(q_arm=ARM_POSE).balanced_platform_position(height=-0.60)
    # gains pinned (not sam_wbc's defaults): the sensor position below is chosen for this motion
    with ClosedLoop(q_arm=ARM_POSE, x_p=x0, wbc_config=tracking_wbc_config()) as loop:
        i = 1
        drive = loop.bank.drives[i]
        drive.negative_limit_at = float(loop.rigging.lengths_to_increments(np.full(3, sensor_m))[i])
        lengths0 = loop.physics.cable_lengths.copy()
        assert lengths0[i] > sensor_m + 0.003
        loop.run(0.2)
        move_ee(loop, [0.0, -0.25, 0.0], 3.0)
        shortest = lengths0.copy()
        for _ in range(5000):
            loop.step()
            shortest = np.minimum(shortest, loop.physics.cable_lengths)
        ph = loop.physics
        assert sensor_m - 5e-5 < shortest[i] < sensor_m  # stopped where the sensor tripped
        assert loop.admittance.state.lengths[i] < sensor_m - 5e-4  # ... although the reference wanted more
        assert abs(ph.cable_lengths[0] - lengths0[0]) > 0.01  # the other winches kept working
        status = loop.driver.status()
        assert status.enabled and status.drives[i].limit_negative
        assert 'limit sensor' in status.message
        assert np.array_equal(ph.x_p, loop.rigging.fk(ph.cable_lengths))  # platform = FK(actual lengths)
        assert np.all(np.isfinite(ph.q)) and np.all(np.isfinite(ph.v))
        # the platform could not shift as far as the COM task asked: the COM stays off A
        assert summarize(loop.trace, ph.t - 0.5).com_final_mm > 0.2


def test_stuck_limit_sensor_stops_the_winches_and_the_platform_follows() -> None:
    """A sensor active far from its range end is implausible: the driver stops every winch safely."""
    with ClosedLoop(q_arm=ARM_POSE, x_p='balanced') as loop:
        loop.run(0.2)
        loop.bank.drives[1].set_limit_sensor_stuck('positive')
        move_ee(loop, SHIFT, 3.0)
        lengths_at_stop = None
        for _ in range(5000):
            loop.step()
            if lengths_at_stop is None and loop.driver.status().mode.value == 'faulted':
                lengths_at_stop = loop.physics.cable_lengths.copy()
        ph = loop.physics
        assert lengths_at_stop is not None
        assert np.abs(ph.cable_lengths - lengths_at_stop).max() < 2e-3  # quick stop, then brakes
        status = loop.driver.status()
        assert 'sensor stuck' in status.message
        assert np.all(np.isfinite(ph.q)) and np.all(np.isfinite(ph.v))
        # winches stopped while the arm moved on: gravity tilts the platform, as with winches off
        assert summarize(loop.trace, ph.t - 0.5).com_final_mm > 10.0
        assert ph.platform_tilt() > np.radians(0.5)
