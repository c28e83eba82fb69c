"""Cyclic synchronous position mode of the emulated EPOS4: tracking, limits, faults, sensors, brake.

The master is plain canopen (RPDO1 = controlword + target, TPDO1 = statusword + position,
SYNC) in lockstep with ``advance(dt)``: each cycle sends the RPDO and the SYNC, waits for the
drives' TPDO1 answers, then advances the drives by 1 ms.
"""

from __future__ import annotations

import math
import struct
import uuid
from collections.abc import Iterator

import numpy as np
import pytest
from sam_sim.epos4 import Cia402State, Epos4Bank, od
from sam_sim.epos4.motor import MotorModel, MotorParams
from sam_sim.epos4.testing import TestMaster

from sam_description import Rigging, load_config

CFG = load_config()
RIG = Rigging.from_config(CFG)
PARAMS = MotorParams.from_config(CFG, 0)
DT = 1e-3


# ====================================================================== pure motor model
def test_params_from_config_units() -> None:
    assert PARAMS.max_speed == pytest.approx(6000.0 / 60.0 * 2000.0)  # 6000 rpm in inc/s
    assert PARAMS.max_acceleration == pytest.approx(20000.0 / 60.0 * 2000.0)  # 20000 rpm/s in inc/s^2
    assert PARAMS.rpm(PARAMS.max_speed) == pytest.approx(6000.0)
    assert PARAMS.rpm_per_s_to_inc(10000.0) == pytest.approx(10000.0 / 60.0 * 2000.0)


def test_motor_reaches_random_set_points_exactly_within_limits() -> None:
    rng = np.random.default_rng(7)
    m = MotorModel(PARAMS, 0.0)
    for _ in range(20):
        goal = float(rng.uniform(-300_000, 300_000))
        v_max = a_max = 0.0
        for _ in range(5000):
            v0 = m.velocity
            m.track(DT, goal, goal)
            v_max = max(v_max, abs(m.velocity))
            a_max = max(a_max, abs(m.velocity - v0) / DT)
            if m.position == goal and m.velocity == 0.0:
                break
        assert m.position == pytest.approx(goal, abs=1e-6) and m.velocity == 0.0, 'settles exactly'
        assert v_max <= PARAMS.max_speed * (1 + 1e-12)
        assert a_max <= PARAMS.max_acceleration * (1 + 1e-9)


def test_motor_tracks_a_ramp_without_lag() -> None:
    m = MotorModel(PARAMS, 0.0)
    v = 50_000.0  # inc/s, well inside the limits
    ref = 0.0
    for _ in range(2000):
        m.track(DT, ref, ref + v * DT)
        ref += v * DT
    assert m.position == pytest.approx(ref, abs=1e-6)
    assert m.velocity == pytest.approx(v)


def test_motor_blocked_direction_and_current_estimate() -> None:
    m = MotorModel(PARAMS, 0.0)
    m.track(DT, 0.0, -1000.0, block_negative=True)
    assert m.position == 0.0 and m.velocity == 0.0
    m.track(DT, 0.0, 1000.0, block_negative=True)
    assert m.position > 0.0  # away from the limit is allowed
    # holding against a cable tension: tau = T r / N, current = -tau / kt (winch 1 pays out with +inc)
    m = MotorModel(PARAMS, 0.0)
    m.tension = 140.0
    m.track(DT, 0.0, 0.0)
    expected = -140.0 * CFG.winch.spool_radius / CFG.winch.gear_ratio / CFG.winch.motor_torque_constant
    assert m.current == pytest.approx(expected)
    m.track(DT, 0.0, 100.0)  # accelerating adds J * alpha / kt
    alpha = m.acceleration * 2 * math.pi / PARAMS.increments_per_turn
    assert m.current == pytest.approx(expected + PARAMS.rotor_inertia * alpha / PARAMS.torque_constant)


# ====================================================================== over CAN
def open_rig(initial_lengths: list[float] | None = None) -> tuple[TestMaster, Epos4Bank]:
    channel = f'epos4-{uuid.uuid4().hex}'
    master = TestMaster(channel)
    bank = Epos4Bank.open(interface='virtual', channel=channel, initial_lengths=initial_lengths)
    for node_id in bank.node_ids:
        master.configure_csp(node_id)
    master.network.nmt.send_command(od.NMT_CS_START)
    return master, bank


@pytest.fixture
def rig() -> Iterator[tuple[TestMaster, Epos4Bank]]:
    master, bank = open_rig()
    try:
        yield master, bank
    finally:
        bank.close()
        master.close()


def enable(master: TestMaster, bank: Epos4Bank, node_ids: tuple[int, ...] = (1, 2, 3)) -> dict[int, int]:
    """Enable operation in CSP the way a master must: target = actual position first."""
    targets = {n: int(master[n].sdo[od.POSITION_ACTUAL].raw) for n in node_ids}
    for cw in (0x06, 0x07, 0x0F):
        master.cycle(targets, bank.advance, controlword=cw)
    master.cycle(targets, bank.advance)
    for n in node_ids:
        assert bank[n].state == Cia402State.OPERATION_ENABLED
    return targets


def test_csp_tracks_a_profile_within_one_increment(rig: tuple[TestMaster, Epos4Bank]) -> None:
    master, bank = rig
    start = enable(master, bank)
    amplitude = {1: 0.10, 2: -0.08, 3: 0.05}  # [m] of cable
    inc = {n: amplitude[n] * CFG.winch.increments_per_meter for n in start}
    worst = 0.0
    for k in range(1, 1001):  # smooth 1 s move (peak 107k inc/s, 337k inc/s^2: inside the limits)
        s = (1.0 - math.cos(math.pi * k / 1000)) / 2.0
        targets = {n: start[n] + round(inc[n] * s) for n in start}
        master.cycle(targets, bank.advance)
        worst = max(worst, *(abs(bank[n].position - targets[n]) for n in start))
        assert all(master.tpdo1(n)[0] & od.SW_DRIVE_FOLLOWS for n in start)
    assert worst < 200.0  # < 0.3 mm of cable while moving
    for _ in range(50):
        master.cycle(targets, bank.advance)
    for n in start:
        sw, pos = master.tpdo1(n)
        assert abs(pos - targets[n]) <= 1
        assert sw & 0x6F == 0x27 and sw & od.SW_TARGET_REACHED and not sw & od.SW_FOLLOWING_ERROR
        assert abs(master[n].sdo[od.FOLLOWING_ERROR_ACTUAL].raw) <= 1
    lengths = bank.cable_lengths()
    np.testing.assert_allclose(lengths - RIG.increments_to_lengths(np.array([start[1], start[2], start[3]])),
                               [amplitude[1], amplitude[2], amplitude[3]], atol=2e-6)


def test_velocity_and_acceleration_limits_are_honoured(rig: tuple[TestMaster, Epos4Bank]) -> None:
    master, bank = rig
    n, drive = 2, bank[2]
    start = enable(master, bank, (n,))[n]
    master[n].sdo[od.FOLLOWING_ERROR_WINDOW].raw = 0xFFFFFFFF  # off: we command a jump on purpose
    goal = start + 300_000
    v_max = a_max = 0.0
    rpm_max = 0
    steps = 0
    while steps < 4000:
        v0 = drive.velocity
        master.cycle({n: goal}, bank.advance)
        steps += 1
        v_max = max(v_max, abs(drive.velocity))
        a_max = max(a_max, abs(drive.velocity - v0) / DT)
        if steps == 1000:
            rpm_max = master[n].sdo[od.VELOCITY_ACTUAL].raw  # cruising
        if drive.position == goal and drive.velocity == 0.0:
            break
    assert v_max == pytest.approx(PARAMS.max_speed)  # reached, not exceeded
    assert a_max <= PARAMS.max_acceleration * (1 + 1e-9)
    assert rpm_max == 6000
    t_min = 300_000 / PARAMS.max_speed + PARAMS.max_speed / PARAMS.max_acceleration  # bang-coast-bang
    assert t_min <= steps * DT <= t_min + 0.01


def test_following_error_faults_with_emcy_8611(rig: tuple[TestMaster, Epos4Bank]) -> None:
    master, bank = rig
    start = enable(master, bank, (1,))[1]
    drive = bank[1]
    master.cycle({1: start + 50_000}, bank.advance)  # a 50k inc jump cannot be followed in 1 ms
    emcy = master.recorder.wait_count(0x81, 1, 2.0)[0]
    code, register, _ = struct.unpack('<HB5s', emcy.data)
    assert code == od.ERR_FOLLOWING_ERROR
    assert register & od.ER_GENERIC and register == master[1].sdo[od.ERROR_REGISTER].raw
    assert drive.state == Cia402State.FAULT
    assert master[1].sdo[od.ERROR_CODE].raw == 0x8611
    frozen = drive.position
    master.cycle({1: start + 50_000}, bank.advance)
    sw, _ = master.tpdo1(1)
    assert sw & 0x4F == 0x08 and sw & od.SW_FOLLOWING_ERROR
    assert drive.position == frozen and drive.velocity == 0.0  # brake
    assert bank[2].state == Cia402State.SWITCH_ON_DISABLED  # the others are not affected by themselves


def test_jammed_spool_builds_up_a_following_error(rig: tuple[TestMaster, Epos4Bank]) -> None:
    master, bank = rig
    start = enable(master, bank, (3,))[3]
    drive = bank[3]
    drive.set_jammed(True)
    for k in range(1, 400):
        master.cycle({3: start + 20 * k}, bank.advance)  # 20 000 inc/s, easily followed when free
        if drive.state == Cia402State.FAULT:
            break
    assert drive.error_code == od.ERR_FOLLOWING_ERROR
    assert 2000 / 20 <= k <= 2000 / 20 + 2  # exactly when |demand - actual| passed the 2000 inc window
    assert abs(drive.current) == pytest.approx(0.0)  # power stage off after the fault
    assert struct.unpack('<H', master.recorder.wait_count(0x83, 1, 2.0)[0].data[:2])[0] == od.ERR_FOLLOWING_ERROR


def test_limit_sensor_pauses_and_releases() -> None:
    master, bank = open_rig([CFG.cable.length_min, 0.83, 0.83])  # winch 1 at the short end of the range
    try:
        start = enable(master, bank, (1,))[1]
        drive = bank[1]
        assert start == 0
        trip = drive.negative_limit_at
        assert RIG.increments_to_lengths(np.full(3, trip))[0] == pytest.approx(
            CFG.cable.length_min - CFG.winch.limit_sensor_margin, abs=2e-6)
        for k in range(1, 201):  # command 10 000 inc past the range end at 50 inc/ms
            master.cycle({1: -50 * k}, bank.advance)
        assert drive.state == Cia402State.OPERATION_ENABLED  # paused, not faulted
        assert trip - 50 <= drive.position <= trip  # stopped within one step of the trip point
        assert drive.velocity == 0.0
        sw, _ = master.tpdo1(1)
        assert sw & od.SW_INTERNAL_LIMIT and not sw & od.SW_DRIVE_FOLLOWS
        assert master[1].sdo[od.DIGITAL_INPUTS].raw == od.DI_NEGATIVE_LIMIT
        assert abs(master[1].sdo[od.FOLLOWING_ERROR_ACTUAL].raw) <= 1  # demand held: no following error
        paused_at = drive.position
        for _ in range(50):  # further into the limit: nothing moves
            master.cycle({1: -20_000}, bank.advance)
        assert drive.position == paused_at
        back = round(paused_at)
        master.cycle({1: back}, bank.advance)  # the master re-synchronises its target first
        for k in range(1, 201):  # back out of the range end (17 inc/ms): allowed
            master.cycle({1: round(back * (1 - k / 200))}, bank.advance)
        for _ in range(100):
            master.cycle({1: 0}, bank.advance)
        assert abs(drive.position) < 0.5
        assert master[1].sdo[od.DIGITAL_INPUTS].raw == 0
        sw, _ = master.tpdo1(1)
        assert not sw & od.SW_INTERNAL_LIMIT and drive.state == Cia402State.OPERATION_ENABLED
    finally:
        bank.close()
        master.close()


def test_brake_freezes_the_position_when_not_operation_enabled(rig: tuple[TestMaster, Epos4Bank]) -> None:
    master, bank = rig
    start = enable(master, bank, (1,))[1]
    drive = bank[1]
    for k in range(1, 201):
        master.cycle({1: start + 50 * k}, bank.advance)
    assert drive.velocity > 0.0
    master.cycle({1: start + 50 * 201}, bank.advance, controlword=0x07)  # disable operation mid-motion
    assert drive.state == Cia402State.SWITCHED_ON
    frozen = drive.position
    for k in range(202, 300):
        master.cycle({1: start + 50 * k}, bank.advance, controlword=0x07)
    assert drive.position == frozen and drive.velocity == 0.0
    master.cycle({1: start}, bank.advance, controlword=0x00)  # switch on disabled: still frozen
    for _ in range(20):
        master.cycle({1: start}, bank.advance, controlword=0x00)
    assert drive.position == frozen
    assert master.tpdo1(1)[1] == round(frozen)


def test_quick_stop_decelerates_with_6085_and_holds(rig: tuple[TestMaster, Epos4Bank]) -> None:
    master, bank = rig
    start = enable(master, bank, (1,))[1]
    drive = bank[1]
    v, a = 100_000.0, 250_000.0  # inc/s (3000 rpm), inc/s^2: inside the limits
    t_acc = v / a
    for k in range(1, 601):  # accelerate, then cruise
        t = k * DT
        p = 0.5 * a * t * t if t <= t_acc else 0.5 * a * t_acc ** 2 + v * (t - t_acc)
        master.cycle({1: start + round(p)}, bank.advance)
    assert drive.velocity == pytest.approx(v, rel=0.02)  # (targets are rounded to increments)
    v = drive.velocity
    decel = PARAMS.rpm_per_s_to_inc(master[1].sdo[od.QUICK_STOP_DECELERATION].raw)
    target = start + round(p)
    steps = 0
    while drive.velocity > 0.0 and steps < 2000:
        master.cycle({1: target}, bank.advance, controlword=0x02)
        steps += 1
    assert drive.state == Cia402State.QUICK_STOP_ACTIVE
    assert abs(steps - v / (decel * DT)) <= 1  # the 0x6085 ramp, not the 20 000 rpm/s limit
    held = drive.position
    for _ in range(20):
        master.cycle({1: target}, bank.advance, controlword=0x02)
    assert drive.position == held
    sw, _ = master.tpdo1(1)
    assert sw & 0x6F == 0x07 and sw & od.SW_TARGET_REACHED
    # 16: enable operation again (option 6), from the actual position
    master.cycle({1: round(held)}, bank.advance, controlword=0x0F)
    master.cycle({1: round(held) + 10}, bank.advance)
    assert drive.state == Cia402State.OPERATION_ENABLED
    for _ in range(10):
        master.cycle({1: round(held) + 10}, bank.advance)
    assert drive.position == pytest.approx(round(held) + 10)


def test_current_in_tpdo_follows_tension(rig: tuple[TestMaster, Epos4Bank]) -> None:
    master, bank = rig
    start = enable(master, bank, (1,))[1]
    bank.set_cable_tensions([140.0, 140.0, 140.0])
    for _ in range(60):  # TPDO2 (current, inputs) comes every 10th SYNC; the average settles
        master.cycle({1: start}, bank.advance)
    frame = master.recorder.last(0x281)
    current_ma, di = struct.unpack('<iI', frame.data)
    expected = -140.0 * CFG.winch.spool_radius / CFG.winch.gear_ratio / CFG.winch.motor_torque_constant
    assert current_ma == pytest.approx(expected * 1000.0, abs=2)
    assert master[1].sdo[od.CURRENT_ACTUAL_VALUES][1].raw == pytest.approx(expected * 1000.0, abs=2)
    assert di == 0


def test_limit_sensors_can_sit_inside_the_range(monkeypatch: pytest.MonkeyPatch) -> None:
    from sam_sim.epos4 import Epos4Drive

    monkeypatch.setattr(Epos4Drive, 'LIMIT_SENSORS_OUTSIDE_RANGE', False)
    with Epos4Bank.open(channel=f'epos4-{uuid.uuid4().hex}') as bank:
        d = bank[2]
        neg = RIG.increments_to_lengths(np.full(3, d.negative_limit_at))[d.winch_index]
        pos = RIG.increments_to_lengths(np.full(3, d.positive_limit_at))[d.winch_index]
        assert neg == pytest.approx(CFG.cable.length_min + CFG.winch.limit_sensor_margin, abs=2e-6)
        assert pos == pytest.approx(CFG.cable.length_max - CFG.winch.limit_sensor_margin, abs=2e-6)
