"""Modes of operation of the emulated EPOS4: the EDS, 0x6502 and the behaviour agree.

The advertised modes are read from the EDS file itself (0x6502's default, parsed by canopen),
then every one of them is selected by 0x6060, confirmed on 0x6061 and exercised: profile position
(the set-point handshake, the profile limits, relative, buffered and immediate set-points, halt),
homing method 37 and cyclic synchronous position. A mode the EDS advertises without an exercise
here fails the test; a mode it does not advertise is refused by 0x6060.

The master is plain canopen SDO (and one RPDO); the drives are advanced by hand, 1 ms a step.
"""

from __future__ import annotations

import uuid
from collections.abc import Callable, Iterator

import canopen
import pytest
from canopen.sdo import SdoAbortedError
from sam_sim.epos4 import EDS_PATH, Cia402State, Epos4Bank, od
from sam_sim.epos4.testing import TestMaster

DT = 1e-3
SW_TARGET_REACHED = 1 << 10
SW_BIT12 = 1 << 12  # PPM: set-point acknowledge; HMM: homing attained; CSP: drive follows


@pytest.fixture
def rig() -> Iterator[tuple[Epos4Bank, TestMaster]]:
    channel = f'modes-{uuid.uuid4().hex}'
    with Epos4Bank.open(interface='virtual', channel=channel) as bank, TestMaster(channel) as master:
        yield bank, master


def advertised_modes() -> list[int]:
    bits = canopen.import_od(str(EDS_PATH), 1)[od.SUPPORTED_DRIVE_MODES].default
    return sorted(n + 1 for n in range(32) if bits >> n & 1)


def enable(master: TestMaster, node_id: int = 1) -> None:
    for cw in (0x06, 0x07, 0x0F):
        master[node_id].sdo[od.CONTROLWORD].raw = cw


def run_until(bank: Epos4Bank, cond: Callable[[], bool], max_steps: int, on_step: Callable[[], None] | None = None,
              ) -> int:
    for k in range(1, max_steps + 1):
        bank.advance(DT)
        if on_step is not None:
            on_step()
        if cond():
            return k
    msg = f'not within {max_steps} steps'
    raise AssertionError(msg)


# ====================================================================== one exercise per mode
def exercise_profile_position(bank: Epos4Bank, master: TestMaster) -> None:
    n, d = master[1], bank[1]
    sdo = n.sdo
    enable(master)
    p0 = sdo[od.POSITION_ACTUAL].raw
    sw = sdo[od.STATUSWORD].raw
    assert sw & SW_TARGET_REACHED and not sw & SW_BIT12, 'at rest, no set-point yet'
    sdo[od.PROFILE_VELOCITY].raw = 3000  # rpm = 100 000 inc/s
    sdo[od.PROFILE_ACCELERATION].raw = 10000  # rpm/s = 333 333 inc/s^2
    sdo[od.PROFILE_DECELERATION].raw = 5000
    v_max, a_acc, a_dec = 100_000.0, 10000 / 60 * 2000, 5000 / 60 * 2000
    sdo[od.TARGET_POSITION].raw = p0 + 100_000
    # the handshake: bit 4 up -> acknowledged (bit 12), bit 4 down -> bit 12 down
    sdo[od.CONTROLWORD].raw = 0x1F
    sw = sdo[od.STATUSWORD].raw
    assert sw & SW_BIT12 and not sw & SW_TARGET_REACHED
    sdo[od.CONTROLWORD].raw = 0x0F
    assert not sdo[od.STATUSWORD].raw & SW_BIT12
    speeds: list[float] = []
    steps = run_until(bank, lambda: bool(sdo[od.STATUSWORD].raw & SW_TARGET_REACHED), 5000,
                      lambda: speeds.append(d.velocity))
    assert sdo[od.POSITION_ACTUAL].raw == p0 + 100_000 and d.velocity == 0.0
    assert max(speeds) == pytest.approx(v_max)
    accels = [(b - a) / DT for a, b in zip([0.0, *speeds], speeds, strict=False)]
    assert max(accels) <= a_acc * (1 + 1e-9) and min(accels) >= -a_dec * (1 + 1e-9)
    # trapezoid: accelerate 0.3 s, decelerate 0.6 s, cruise the rest of 100 000 inc
    t_ideal = v_max / a_acc / 2 + v_max / a_dec / 2 + 100_000 / v_max
    assert steps * DT == pytest.approx(t_ideal, abs=0.01)
    assert d.state is Cia402State.OPERATION_ENABLED and d.error_code == 0

    # relative (bit 6): to the preceding set-point
    sdo[od.TARGET_POSITION].raw = -20_000
    sdo[od.CONTROLWORD].raw = 0x5F
    sdo[od.CONTROLWORD].raw = 0x4F
    run_until(bank, lambda: bool(sdo[od.STATUSWORD].raw & SW_TARGET_REACHED), 5000)
    assert sdo[od.POSITION_ACTUAL].raw == p0 + 80_000

    # buffered (bit 5 clear): the second set-point waits for the first; a third is not acknowledged
    sdo[od.TARGET_POSITION].raw = p0 + 100_000
    sdo[od.CONTROLWORD].raw = 0x1F
    sdo[od.CONTROLWORD].raw = 0x0F
    bank.advance(DT)
    sdo[od.TARGET_POSITION].raw = p0 + 60_000
    sdo[od.CONTROLWORD].raw = 0x1F
    assert sdo[od.STATUSWORD].raw & SW_BIT12, 'buffered: acknowledged'
    sdo[od.CONTROLWORD].raw = 0x0F
    sdo[od.TARGET_POSITION].raw = p0
    sdo[od.CONTROLWORD].raw = 0x1F
    assert not sdo[od.STATUSWORD].raw & SW_BIT12, 'buffer full: not acknowledged'
    sdo[od.CONTROLWORD].raw = 0x0F
    peak = [d.position]
    run_until(bank, lambda: bool(sdo[od.STATUSWORD].raw & SW_TARGET_REACHED), 10000,
              lambda: peak.append(d.position))
    assert d.home_shift == 0
    assert max(peak) == pytest.approx(p0 + 100_000, abs=0.5), 'went to the first one first'
    assert sdo[od.POSITION_ACTUAL].raw == p0 + 60_000

    # change set immediately (bit 5): the running set-point is replaced at once
    sdo[od.TARGET_POSITION].raw = p0 + 160_000
    sdo[od.CONTROLWORD].raw = 0x1F
    sdo[od.CONTROLWORD].raw = 0x0F
    for _ in range(200):
        bank.advance(DT)
    sdo[od.TARGET_POSITION].raw = p0 + 70_000
    sdo[od.CONTROLWORD].raw = 0x3F
    sdo[od.CONTROLWORD].raw = 0x2F
    positions: list[float] = []
    run_until(bank, lambda: bool(sdo[od.STATUSWORD].raw & SW_TARGET_REACHED), 10000,
              lambda: positions.append(d.position))
    assert max(positions) < p0 + 100_000, 'turned back long before the first set-point'
    assert sdo[od.POSITION_ACTUAL].raw == p0 + 70_000 and d.error_code == 0

    # halt (bit 8): stops on 0x6084, target reached while halted; released, the move goes on
    sdo[od.TARGET_POSITION].raw = p0 + 170_000
    sdo[od.CONTROLWORD].raw = 0x1F
    sdo[od.CONTROLWORD].raw = 0x0F
    for _ in range(300):
        bank.advance(DT)
    sdo[od.CONTROLWORD].raw = 0x10F
    run_until(bank, lambda: d.velocity == 0.0, 1000)
    halted = sdo[od.POSITION_ACTUAL].raw
    assert p0 + 70_000 < halted < p0 + 170_000 and sdo[od.STATUSWORD].raw & SW_TARGET_REACHED
    sdo[od.CONTROLWORD].raw = 0x0F
    run_until(bank, lambda: bool(sdo[od.STATUSWORD].raw & SW_TARGET_REACHED), 5000)
    assert sdo[od.POSITION_ACTUAL].raw == p0 + 170_000


def exercise_homing(bank: Epos4Bank, master: TestMaster) -> None:
    n, d = master[1], bank[1]
    sdo = n.sdo
    assert sdo[od.HOMING_METHOD].raw == od.HOMING_ACTUAL_POSITION
    enable(master)
    lengths = bank.cable_lengths()
    sw = sdo[od.STATUSWORD].raw
    assert sw & SW_TARGET_REACHED and not sw & SW_BIT12, 'HMM: not started'
    sdo[od.HOME_OFFSET].raw = -1234
    sdo[od.CONTROLWORD].raw = 0x1F  # homing operation start
    sw = sdo[od.STATUSWORD].raw
    assert sw & SW_BIT12 and sw & SW_TARGET_REACHED, 'homing attained, target reached'
    assert sdo[od.POSITION_ACTUAL].raw == -1234 and sdo[od.POSITION_DEMAND].raw == -1234
    assert sdo[od.TARGET_POSITION].raw == -1234
    for _ in range(50):
        bank.advance(DT)
    assert (bank.cable_lengths() == lengths).all(), 'no motion: only the position frame moved'
    sdo[od.CONTROLWORD].raw = 0x0F
    assert sdo[od.STATUSWORD].raw & SW_BIT12, 'homing attained stays'
    # the new frame holds in the other modes: a profile move in it
    sdo[od.MODES_OF_OPERATION].raw = od.MODE_PP
    sdo[od.TARGET_POSITION].raw = 10_000
    sdo[od.CONTROLWORD].raw = 0x1F
    sdo[od.CONTROLWORD].raw = 0x0F
    run_until(bank, lambda: bool(sdo[od.STATUSWORD].raw & SW_TARGET_REACHED), 5000)
    assert sdo[od.POSITION_ACTUAL].raw == 10_000
    assert round(d.position) + d.home_shift == 10_000


def exercise_csp(bank: Epos4Bank, master: TestMaster) -> None:
    master.configure_csp(1, tpdo2_trans_type=None)
    master[1].nmt.state = 'OPERATIONAL'
    d = bank[1]
    p0 = master[1].sdo[od.POSITION_ACTUAL].raw
    master[1].sdo[od.TARGET_POSITION].raw = p0
    enable(master)
    for k in range(1, 201):  # 20 inc per ms = 40 000 inc/s
        master.cycle({1: p0 + 20 * k}, bank.advance)
    for _ in range(300):  # the motor overshoots the end of the ramp a little and settles
        master.cycle({1: p0 + 4000}, bank.advance)
    sw, pos = master.tpdo1(1)
    assert pos == p0 + 4000 and sw & SW_BIT12 and sw & SW_TARGET_REACHED
    assert d.state is Cia402State.OPERATION_ENABLED and d.error_code == 0


EXERCISES: dict[int, Callable[[Epos4Bank, TestMaster], None]] = {
    od.MODE_PP: exercise_profile_position,
    od.MODE_HMM: exercise_homing,
    od.MODE_CSP: exercise_csp,
}


def test_the_eds_advertises_exactly_the_emulated_modes() -> None:
    modes = advertised_modes()
    assert modes, 'the EDS advertises no mode'
    assert set(modes) == od.EMULATED_MODES - {od.MODE_NONE}
    assert od.supported_drive_modes() == canopen.import_od(str(EDS_PATH), 1)[od.SUPPORTED_DRIVE_MODES].default
    assert od.modes_of_supported(od.supported_drive_modes()) == set(modes)


@pytest.mark.parametrize('mode', advertised_modes())
def test_every_advertised_mode_is_accepted_and_behaves(rig: tuple[Epos4Bank, TestMaster], mode: int) -> None:
    bank, master = rig
    sdo = master[1].sdo
    assert sdo[od.SUPPORTED_DRIVE_MODES].raw == canopen.import_od(str(EDS_PATH), 1)[od.SUPPORTED_DRIVE_MODES].default
    assert mode in EXERCISES, f'mode {mode} is advertised in 0x6502 but has no exercise here'
    sdo[od.MODES_OF_OPERATION].raw = mode
    assert sdo[od.MODES_OF_OPERATION_DISPLAY].raw == mode
    EXERCISES[mode](bank, master)


@pytest.mark.parametrize('mode', [m for m in range(-3, 16) if m not in od.EMULATED_MODES])
def test_a_mode_not_advertised_is_refused(rig: tuple[Epos4Bank, TestMaster], mode: int) -> None:
    _, master = rig
    sdo = master[1].sdo
    assert mode <= 0 or not sdo[od.SUPPORTED_DRIVE_MODES].raw >> (mode - 1) & 1
    sdo[od.MODES_OF_OPERATION].raw = od.MODE_CSP
    with pytest.raises(SdoAbortedError) as info:
        sdo[od.MODES_OF_OPERATION].raw = mode
    assert info.value.code == od.ABORT_VALUE_RANGE
    assert sdo[od.MODES_OF_OPERATION_DISPLAY].raw == od.MODE_CSP


def test_profile_and_homing_parameters_are_validated(rig: tuple[Epos4Bank, TestMaster]) -> None:
    _, master = rig
    sdo = master[1].sdo
    for index in (od.PROFILE_VELOCITY, od.PROFILE_ACCELERATION, od.PROFILE_DECELERATION):
        with pytest.raises(SdoAbortedError) as info:
            sdo[index].raw = 0
        assert info.value.code == od.ABORT_VALUE_RANGE
    for method in (0, 1, 17, 35, -4):
        with pytest.raises(SdoAbortedError):
            sdo[od.HOMING_METHOD].raw = method
    sdo[od.HOMING_METHOD].raw = 37
    sdo[od.HOME_OFFSET].raw = -(1 << 31)
    assert sdo[od.HOME_OFFSET].raw == -(1 << 31)


def test_profile_velocity_is_clipped_to_the_motor(rig: tuple[Epos4Bank, TestMaster]) -> None:
    bank, master = rig
    sdo, d = master[1].sdo, bank[1]
    sdo[od.MODES_OF_OPERATION].raw = od.MODE_PP
    enable(master)
    sdo[od.PROFILE_VELOCITY].raw = 100_000  # rpm, far beyond the motor's 6000
    sdo[od.PROFILE_ACCELERATION].raw = 1_000_000
    sdo[od.PROFILE_DECELERATION].raw = 1_000_000
    p0 = sdo[od.POSITION_ACTUAL].raw
    sdo[od.TARGET_POSITION].raw = p0 - 100_000  # inside the limit sensors
    sdo[od.CONTROLWORD].raw = 0x1F
    sdo[od.CONTROLWORD].raw = 0x0F
    speeds: list[float] = []
    run_until(bank, lambda: bool(sdo[od.STATUSWORD].raw & SW_TARGET_REACHED), 5000,
              lambda: speeds.append(abs(d.velocity)))
    assert max(speeds) == pytest.approx(d.params.max_speed)
    assert sdo[od.POSITION_ACTUAL].raw == p0 - 100_000 and d.error_code == 0, 'tracked without a following error'


def test_a_new_setpoint_in_an_rpdo_takes_the_target_of_the_same_rpdo(rig: tuple[Epos4Bank, TestMaster]) -> None:
    """RPDO3 (default: controlword + target, applied on reception): the edge of bit 4 and the new
    target arrive in one frame, and the set-point is the new target."""
    bank, master = rig
    n = master[1]
    n.sdo[od.MODES_OF_OPERATION].raw = od.MODE_PP
    enable(master)
    n.nmt.state = 'OPERATIONAL'
    n.rpdo.read()
    r3 = n.rpdo[3]
    p0 = n.sdo[od.POSITION_ACTUAL].raw
    r3['Controlword'].raw = 0x1F
    r3['Target position'].raw = p0 + 5000
    r3.transmit()
    master.round_trip(1)
    assert n.sdo[od.STATUSWORD].raw & SW_BIT12
    run_until(bank, lambda: bool(n.sdo[od.STATUSWORD].raw & SW_TARGET_REACHED), 5000)
    assert n.sdo[od.POSITION_ACTUAL].raw == p0 + 5000


def test_homing_frame_survives_a_reset_node_and_csp_starts_without_a_jump(rig: tuple[Epos4Bank, TestMaster]) -> None:
    bank, master = rig
    sdo, d = master[1].sdo, bank[1]
    sdo[od.MODES_OF_OPERATION].raw = od.MODE_HMM
    enable(master)
    sdo[od.HOME_OFFSET].raw = 500
    sdo[od.CONTROLWORD].raw = 0x1F
    assert sdo[od.POSITION_ACTUAL].raw == 500
    master[1].nmt.send_command(0x81)  # reset node
    master[1].nmt.wait_for_bootup(2.0)
    assert sdo[od.POSITION_ACTUAL].raw == 500 and sdo[od.TARGET_POSITION].raw == 500
    exercise_csp_from(bank, master, 500)
    assert d.error_code == 0


def exercise_csp_from(bank: Epos4Bank, master: TestMaster, p0: int) -> None:
    master.configure_csp(1, tpdo2_trans_type=None)
    master[1].nmt.state = 'OPERATIONAL'
    enable(master)
    for k in range(1, 101):
        master.cycle({1: p0 + 10 * k}, bank.advance)
    for _ in range(300):
        master.cycle({1: p0 + 1000}, bank.advance)
    assert master.tpdo1(1)[1] == p0 + 1000


def test_profile_position_is_supervised_as_csp(rig: tuple[Epos4Bank, TestMaster]) -> None:
    """A profile into a limit sensor waits at it (no following error, no target reached) and a
    set-point away from it is followed; a jammed spool during a move is a following error."""
    bank, master = rig
    sdo, d = master[1].sdo, bank[1]
    sdo[od.MODES_OF_OPERATION].raw = od.MODE_PP
    enable(master)
    sdo[od.PROFILE_VELOCITY].raw = 6000
    sdo[od.PROFILE_ACCELERATION].raw = 20000
    sdo[od.PROFILE_DECELERATION].raw = 20000
    p0 = sdo[od.POSITION_ACTUAL].raw
    beyond = round(d.negative_limit_at) - 20_000
    sdo[od.TARGET_POSITION].raw = beyond
    sdo[od.CONTROLWORD].raw = 0x1F
    sdo[od.CONTROLWORD].raw = 0x0F
    run_until(bank, lambda: bool(d.digital_inputs & od.DI_NEGATIVE_LIMIT) and d.velocity == 0.0, 5000)
    for _ in range(200):
        bank.advance(DT)
    sw = sdo[od.STATUSWORD].raw
    assert sw & (1 << 11) and not sw & SW_TARGET_REACHED, 'at the sensor: internal limit, target not reached'
    assert d.error_code == 0 and sdo[od.POSITION_ACTUAL].raw > beyond
    sdo[od.TARGET_POSITION].raw = p0
    sdo[od.CONTROLWORD].raw = 0x3F
    sdo[od.CONTROLWORD].raw = 0x2F
    run_until(bank, lambda: bool(sdo[od.STATUSWORD].raw & SW_TARGET_REACHED), 5000)
    assert sdo[od.POSITION_ACTUAL].raw == p0 and d.error_code == 0
    sdo[od.TARGET_POSITION].raw = p0 + 50_000
    sdo[od.CONTROLWORD].raw = 0x1F
    sdo[od.CONTROLWORD].raw = 0x0F
    for _ in range(20):
        bank.advance(DT)
    d.set_jammed(True)
    run_until(bank, lambda: d.state is Cia402State.FAULT, 1000)
    assert d.error_code == od.ERR_FOLLOWING_ERROR
