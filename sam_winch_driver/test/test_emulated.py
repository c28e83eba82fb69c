"""The driver against the three emulated EPOS4 drives (sam_sim.epos4) on an in-process virtual bus.

The emulated drives run in a wall-clock thread (``Epos4Bank.start_realtime``) as they would on
the real bus. The target profile runs at 0.05 m/s here instead of 0.25 m/s: the emulator is
Python sharing the machine with the test, and at full speed a 12 ms scheduling stall of its
thread is already a following error (2000 inc) on its side; the driver logic under test is the
same.
"""

from __future__ import annotations

import time
import uuid
from collections.abc import Iterator

import can
import numpy as np
import pytest
from sam_winch_driver.cia402 import DriveState
from sam_winch_driver.config import DriverConfig
from sam_winch_driver.driver import WinchDriver
from sam_winch_driver.status import Mode
from sam_winch_driver.sdo import SdoConfigurator

from sam_winch_driver import objects as obj

epos4 = pytest.importorskip('sam_sim.epos4')
pytestmark = pytest.mark.timeout(120)

OE = 'OPERATION_ENABLED'
QS = 'QUICK_STOP_ACTIVE'


class Rig:
    """Bank of emulated drives + driver on one virtual channel."""

    def __init__(self, initial_lengths: list[float], **overrides: object) -> None:
        channel = f'emu-{uuid.uuid4().hex[:8]}'
        self.bank = epos4.Epos4Bank.open(interface='virtual', channel=channel, initial_lengths=initial_lengths)
        self.bank.start_realtime(1e-3)
        cfg = DriverConfig.from_sam_config(**{'max_rate': 0.05, **overrides})
        self.driver = WinchDriver(cfg, can.Bus(interface='virtual', channel=channel), own_bus=True)
        self.rig = self.driver.rigging

    def states(self) -> list[str]:
        return [d.state.name for d in self.bank.drives]

    def stream(self, lengths: np.ndarray | list[float], duration: float, velocity: list[float] | None = None,
               period: float = 0.01) -> None:
        """Send the same command every ``period`` for ``duration`` [s] (as sam-admittance would)."""
        end = time.monotonic() + duration
        while time.monotonic() < end:
            self.driver.command(lengths, velocity)
            time.sleep(period)

    def until(self, cond, timeout: float, what: str) -> None:  # type: ignore[no-untyped-def]
        """Wait for ``cond()``; on timeout fail with the drives' and the driver's state."""
        end = time.monotonic() + timeout
        while not cond():
            if time.monotonic() > end:
                st = self.driver.status()
                msg = (f'{what}: not within {timeout} s; positions {self.bank.positions().tolist()}, drives '
                       f'{self.states()}, errors {[hex(d.error_code) for d in self.bank.drives]}, mode '
                       f'{st.mode.value}, status {st.message!r}')
                raise AssertionError(msg)
            time.sleep(0.01)

    def reach(self, lengths: np.ndarray | list[float], timeout: float = 5.0, what: str = 'goal') -> None:
        """Stream ``lengths`` until every motor is within one increment of them (or fail, saying why)."""
        expect = self.rig.lengths_to_increments(np.asarray(lengths, dtype=float))
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self.driver.command(lengths)
            if np.abs(self.bank.positions() - expect).max() <= 1:
                return
            time.sleep(0.01)
        st = self.driver.status()
        msg = (f'{what} not reached in {timeout} s: positions {self.bank.positions().tolist()} expected '
               f'{expect.tolist()}, drives {self.states()}, mode {st.mode.value}, status {st.message!r}')
        raise AssertionError(msg)

    def close(self) -> None:
        self.driver.stop()
        self.bank.close()


@pytest.fixture
def rig() -> Iterator[Rig]:
    r = Rig([0.83, 0.83, 0.83])
    r.driver.start()
    try:
        yield r
    finally:
        r.close()


def test_boot_to_operation_enabled(rig: Rig) -> None:
    assert [d.nmt_state for d in rig.bank.drives] == ['OPERATIONAL'] * 3
    # disabled after start: the cycle walks the drives there (a few SYNCs after they went OPERATIONAL,
    # which they announce at once with a heartbeat)
    rig.until(lambda: rig.states() == ['READY_TO_SWITCH_ON'] * 3, 2.0, 'drives disabled after start')
    rig.driver.enable()
    assert rig.states() == [OE] * 3
    st = rig.driver.status()
    assert st.enabled and all(d.state is DriveState.OPERATION_ENABLED for d in st.drives)
    assert [d.nmt_state for d in st.drives] == ['OPERATIONAL'] * 3
    assert all(d.heartbeat_age < rig.driver.config.heartbeat_timeout_s for d in st.drives)
    # enabling did not move anything: the targets were the actual positions
    assert [d.position_target for d in st.drives] == rig.bank.positions().tolist()


def test_length_profile_is_tracked(rig: Rig) -> None:
    rig.driver.enable()
    start = rig.bank.cable_lengths()
    amp, w = np.array([0.012, -0.01, 0.008]), 2 * np.pi * 0.5  # peak rate 0.038 m/s < max_rate
    t0 = time.monotonic()
    errors, seen = [], []
    while (t := time.monotonic() - t0) < 2.5:
        rig.driver.command(start + amp * np.sin(w * t), amp * w * np.cos(w * t))
        time.sleep(0.005)
        if t > 0.5:  # after the profile has caught up with the start of the sine
            now = rig.bank.cable_lengths()
            errors.append(np.abs(now - (start + amp * np.sin(w * (time.monotonic() - t0)))))
            seen.append(now)
    # the cables really followed the sine (full excursion) and stayed close to it most of the
    # time; a median, not a maximum: the emulator's thread may be starved on a shared machine,
    # and its simulated time then lags the wall clock
    excursion = np.ptp(np.array(seen), axis=0)
    assert np.all(excursion > 1.6 * np.abs(amp)), excursion
    assert np.all(np.median(np.array(errors), axis=0) < 0.1 * np.abs(amp)), np.median(np.array(errors), axis=0)
    goal = start + np.array([0.03, -0.02, 0.01])
    expect = rig.rig.lengths_to_increments(goal)
    rig.reach(goal, 10)
    rig.stream(goal, 0.3)  # settled: stays there
    assert np.abs(rig.bank.positions() - expect).max() <= 1  # within one increment of the command
    st = rig.driver.status()
    assert np.abs(st.lengths - goal).max() <= 1.5 / rig.rig.increments_per_meter
    assert st.enabled and rig.states() == [OE] * 3


def test_pdo_payloads_are_decoded(rig: Rig) -> None:
    rig.driver.enable()
    rig.bank.set_cable_tensions([40.0, 80.0, 120.0])  # currents to decode
    time.sleep(0.2)
    st = rig.driver.status()
    for d, emu in zip(st.drives, rig.bank.drives, strict=True):
        assert d.statusword == emu.statusword
        assert d.position_actual == round(emu.position)
        assert d.current == pytest.approx(emu.current, abs=2e-3)  # mA resolution
        assert d.limit_negative == bool(emu.digital_inputs & 1) and d.limit_positive == bool(emu.digital_inputs & 2)
    assert abs(st.currents[2]) > abs(st.currents[1]) > abs(st.currents[0]) > 0.1  # holding the tensions
    assert st.lengths == pytest.approx(rig.bank.cable_lengths(), abs=2e-6)
    assert st.rates == pytest.approx([0, 0, 0], abs=1e-4)


FAULTS = {
    # injection, expected CiA 402 state of the culprit, text in the status message, error name
    'leave_bus': (lambda d: d.leave_bus(), 'FAULT', 'heartbeat lost', ''),
    'stop_heartbeat': (lambda d: d.stop_heartbeat(), QS, 'heartbeat lost', ''),
    'following_error': (lambda d: d.inject_following_error(), 'FAULT', 'following error', 'following error'),
    'overcurrent': (lambda d: d.inject_overcurrent(), 'FAULT', 'overcurrent', 'overcurrent'),
    'limit_stuck': (lambda d: d.set_limit_sensor_stuck('positive'), QS, 'sensor stuck', 'positive limit switch'),
}
UNDO = {
    'leave_bus': lambda d: d.rejoin_bus(), 'stop_heartbeat': lambda d: d.resume_heartbeat(),
    'limit_stuck': lambda d: d.set_limit_sensor_stuck(None),
}


@pytest.mark.parametrize('fault', list(FAULTS))
def test_injected_fault_stops_all_and_recover_brings_all_back(rig: Rig, fault: str) -> None:
    inject, culprit_state, text, name = FAULTS[fault]
    rig.driver.enable()
    culprit = rig.bank[2]
    inject(culprit)
    rig.until(lambda: rig.driver.mode is Mode.FAULTED, 3, f'{fault} detected')
    # the others quick-stop; the culprit ends in its own fault state (a drive cut off the bus
    # faults by itself through its consumer heartbeat 0x1016: the master's heartbeat is gone)
    rig.until(lambda: rig.states() == [QS, culprit_state, QS], 3, f'states after {fault}')
    st = rig.driver.status()
    assert 'winch_2 (node 2)' in st.message and text in st.message, st.message
    assert 'quick stop of winch_1, winch_3' in st.message
    assert st.drives[1].fault and not st.drives[0].fault and not st.drives[2].fault
    assert st.drives[1].error_name == name
    assert not st.enabled and st.holding
    if fault == 'leave_bus':
        assert st.drives[1].nmt_state == 'LOST'
        assert culprit.error_code == 0x8130  # CAN heartbeat error, raised by the drive itself
    if fault in UNDO:
        UNDO[fault](culprit)
    rig.driver.recover()
    assert rig.states() == [OE] * 3
    st = rig.driver.status()
    assert st.enabled and st.mode is Mode.ENABLED and not any(d.fault for d in st.drives)
    assert all(d.error_code == 0 for d in st.drives)
    # and the winches move again
    rig.reach(rig.bank.cable_lengths() + 0.005, what='motion after recovery')


def test_command_timeout_holds_position(rig: Rig) -> None:
    rig.driver.enable()
    start = rig.bank.cable_lengths()
    rig.stream(start + 0.2, 0.5)  # far goal: still moving at 0.05 m/s when the stream stops
    moving = rig.bank.cable_rates()
    assert np.all(moving > 0.03)
    time.sleep(rig.driver.config.command_timeout_s + 0.3)  # timeout + braking (0.05 m/s at 0.78 m/s^2)
    held = rig.bank.positions()
    time.sleep(0.3)
    assert np.array_equal(rig.bank.positions(), held)
    assert np.all(rig.bank.cable_lengths() < start + 0.04)  # stopped soon after the timeout, not at the goal
    st = rig.driver.status()
    assert st.holding and st.enabled and 'no command within command_timeout_s' in st.message
    assert rig.states() == [OE] * 3  # holding is powered, not a fault


def test_rejected_nan_command_keeps_the_last_good_one(rig: Rig) -> None:
    rig.driver.enable()
    goal = rig.bank.cable_lengths() + np.array([0.01, -0.01, 0.0])
    expect = rig.rig.lengths_to_increments(goal)
    end = time.monotonic() + 5.0
    while time.monotonic() < end and np.abs(rig.bank.positions() - expect).max() > 1:
        rig.driver.command(goal)
        with pytest.raises(ValueError, match='non-finite'):
            rig.driver.command([np.nan, 0.8, 0.8])  # interleaved garbage changes nothing
        time.sleep(0.01)
    assert np.abs(rig.bank.positions() - expect).max() <= 1, (rig.bank.positions(), expect, rig.driver.status().message)


def test_out_of_range_command_is_clamped_and_stops_at_the_range_ends() -> None:
    r = Rig([1.285, 0.83, 0.515])
    r.driver.start()
    try:
        r.driver.enable()
        res = r.driver.command([1.6, 0.83, 0.2])
        assert res.clamped.tolist() == [True, False, True] and res.lengths.tolist() == [1.3, 0.83, 0.5]
        assert 'winch_1: 1.6000 m -> 1.3000 m' in res.message and 'winch_3: 0.2000 m -> 0.5000 m' in res.message
        r.reach([1.3, 0.83, 0.5], what='cables at the range ends')
        r.stream([1.6, 0.83, 0.2], 0.2)
        assert np.array_equal(r.bank.positions(), r.rig.lengths_to_increments([1.3, 0.83, 0.5]))
        st = r.driver.status()
        assert st.command_clamped.tolist() == [True, False, True] and 'clamped' in st.message
        assert st.enabled and r.states() == [OE] * 3
        # the emulated optical sensors sit just outside the range: a clamped command never trips them
        assert not st.drives[0].limit_positive and not st.drives[2].limit_negative
    finally:
        r.close()


def test_limit_sensor_pauses_motion_into_it_and_resumes() -> None:
    """A sensor that trips early (calibration drift) near its end: motion into it pauses, not faults."""
    r = Rig([1.285, 0.83, 0.515])
    r.driver.start()
    try:
        r.driver.enable()
        r.bank[1].set_limit_sensor_stuck('positive')  # long end of cable 1
        r.bank[3].set_limit_sensor_stuck('negative')  # short end of cable 3
        r.until(lambda: r.driver.status().drives[0].limit_positive and r.driver.status().drives[2].limit_negative,
                2, 'sensors seen by the driver')
        start = r.bank.positions()
        goal = np.array([1.295, 0.84, 0.505])  # further into both sensors; cable 2 free
        r.stream(goal, 0.8)
        paused = r.bank.positions()
        assert abs(paused[0] - start[0]) <= 2 and abs(paused[2] - start[2]) <= 2  # paused at the sensors
        assert paused[1] == r.rig.lengths_to_increments(goal)[1]  # the free cable went on
        st = r.driver.status()
        assert st.enabled and r.states() == [OE] * 3 and st.mode is Mode.ENABLED  # a pause, not a fault
        assert 'winch_1 at its long-end limit sensor' in st.message and 'winch_3 at its short-end' in st.message
        assert abs(st.drives[0].position_target - paused[0]) <= 2  # the master holds the target too
        # moving out of a sensor is allowed while it is active
        back = r.rig.lengths_to_increments([1.28, 0.84, 0.52])
        r.until(lambda: (r.driver.command([1.28, 0.84, 0.52]),
                         r.bank.positions()[0] < back[0] + 100 and r.bank.positions()[2] > back[2] - 100)[1],
                5, 'motion out of the sensors')  # (exactness is checked below: the stuck
        # sensor would block a correction of any overshoot back into it)
        # sensors clear: the paused command resumes
        r.bank[1].set_limit_sensor_stuck(None)
        r.bank[3].set_limit_sensor_stuck(None)
        r.reach(goal, what='resumed to the goal')
        st = r.driver.status()
        assert not st.drives[0].limit_positive and not st.drives[2].limit_negative and st.message == ''
    finally:
        r.close()


def test_stop_releases_the_drives_without_a_fault(rig: Rig) -> None:
    rig.driver.enable()
    rig.driver.stop()
    time.sleep(0.6)  # longer than the drives' consumer heartbeat timeout
    assert [d.nmt_state for d in rig.bank.drives] == ['PRE-OPERATIONAL'] * 3
    assert all(d.error_code == 0 for d in rig.bank.drives)
    assert rig.states() == ['READY_TO_SWITCH_ON'] * 3


def test_a_drive_whose_tpdo1_stops_is_detected_and_recovered(rig: Rig) -> None:
    """Node 2 keeps its heartbeat but its TPDO1 is switched off (COB-ID bit 31): the PDO watchdog."""
    rig.driver.enable()
    d2 = rig.driver.drives[1]
    sdo = SdoConfigurator(d2.node)
    sdo.write(obj.TPDO_COMM, 1, 0x182 | obj.PDO_NOT_VALID)
    count = d2.tpdo1_count
    rig.until(lambda: rig.driver.mode is Mode.FAULTED, 3, 'PDO watchdog')
    st = rig.driver.status()
    assert 'winch_2 (node 2): no TPDO1' in st.message and 'heartbeat is fine' in st.message, st.message
    assert st.drives[1].nmt_state == 'OPERATIONAL' and d2.tpdo1_count <= count + 2
    assert rig.driver.drives[0].tpdo1_count > count + 100  # the others went on being decoded
    sdo.write(obj.TPDO_COMM, 1, 0x182)
    rig.driver.recover()
    assert rig.states() == [OE] * 3 and rig.driver.status().enabled
    rig.reach(rig.bank.cable_lengths() - 0.005, what='motion after recovery')


def test_sync_spin_keeps_the_schedule_and_tracks() -> None:
    """sync_spin_s > 0: the thread sleeps short of the slot, receives, spins to it; the cycle works as before."""
    r = Rig([0.83, 0.83, 0.83], sync_spin_s=2e-4)
    r.driver.start()
    try:
        r.driver.enable()
        goal = r.bank.cable_lengths() + np.array([0.01, -0.01, 0.005])
        r.reach(goal, 10)
        st = r.driver.stats
        n = min(st.count, st.size)
        # never a SYNC before its slot (the spin ends at it) and the per-cycle CPU includes the spin
        assert st.lateness[:n].min() >= 0.0
        assert np.median(st.cpu[:n]) > 0.0 and np.median(st.busy[:n]) > 0.0
        assert r.driver.status().enabled
    finally:
        r.close()
