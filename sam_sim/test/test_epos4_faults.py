"""Supervision and fault injection of the emulated EPOS4: heartbeat consumer, bus loss, EMCY."""

from __future__ import annotations

import struct
import uuid
from collections.abc import Iterator

import pytest
from canopen.sdo import SdoAbortedError, SdoCommunicationError
from sam_node.testing import wait_for
from sam_sim.epos4 import Cia402State, Epos4Bank, Epos4InputError, od
from sam_sim.epos4.testing import TestMaster

MASTER_ID = 0x7F  # heartbeat producer id of the test master
DT = 1e-3


class FakeClock:
    """The drives' bus-timer clock, stepped with the simulation (deterministic timeouts)."""

    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


@pytest.fixture
def clock() -> FakeClock:
    return FakeClock()


@pytest.fixture
def rig(clock: FakeClock) -> Iterator[tuple[TestMaster, Epos4Bank]]:
    channel = f'epos4-{uuid.uuid4().hex}'
    with TestMaster(channel) as master, \
            Epos4Bank.open(interface='virtual', channel=channel, clock=clock) as bank:
        for node_id in bank.node_ids:
            master.configure_csp(node_id)
        master.network.nmt.send_command(od.NMT_CS_START)
        wait_for(lambda: all(d.nmt_state == 'OPERATIONAL' for d in bank), 2.0)
        yield master, bank


def emcy(master: TestMaster, node_id: int, n: int = 1) -> tuple[int, int]:
    frame = master.recorder.wait_count(0x80 + node_id, n, 2.0)[n - 1]
    code, register, _ = struct.unpack('<HB5s', frame.data)
    return code, register


def enable(master: TestMaster, bank: Epos4Bank, step, node_ids=(1, 2, 3)) -> dict[int, int]:
    targets = {n: int(master[n].sdo[od.POSITION_ACTUAL].raw) for n in node_ids}
    for cw in (0x06, 0x07, 0x0F, 0x0F):
        master.cycle(targets, step, controlword=cw)
    assert all(bank[n].state == Cia402State.OPERATION_ENABLED for n in node_ids)
    return targets


def test_consumer_heartbeat_lost_stops_the_drive_by_itself(rig: tuple[TestMaster, Epos4Bank],
                                                           clock: FakeClock) -> None:
    master, bank = rig
    for n in bank.node_ids:
        master[n].sdo[od.CONSUMER_HEARTBEAT][1].raw = (MASTER_ID << 16) | 50  # 50 ms

    def step(dt: float) -> None:
        clock.now += dt
        bank.advance(dt)

    start = enable(master, bank, step)
    for k in range(1, 301):  # move all three at 50 000 inc/s while the master's heartbeat is alive
        master.network.send_message(0x700 + MASTER_ID, b'\x05')
        master.cycle({n: start[n] + 50 * k for n in start}, step)
    assert all(d.state == Cia402State.OPERATION_ENABLED and d.velocity > 0 for d in bank)
    # the master's heartbeat stops (its cycle still runs): the drives' own supervision must stop them
    steps = 0
    while steps < 1000 and not all(d.state == Cia402State.FAULT for d in bank):
        master.cycle({n: start[n] + 50 * (301 + steps) for n in start}, step)
        steps += 1
    for n, d in zip(bank.node_ids, bank, strict=True):
        assert d.state == Cia402State.FAULT and d.velocity == 0.0
        assert d.error_code == od.ERR_CAN_HEARTBEAT
        code, register = emcy(master, n)
        assert code == 0x8130 and register == od.ER_GENERIC | od.ER_COMMUNICATION
    # 50 ms until the timeout, then a ramp (fault reaction active) with 0x6085 instead of a dead stop
    decel = bank[1].params.rpm_per_s_to_inc(master[1].sdo[od.QUICK_STOP_DECELERATION].raw)
    assert abs(steps - (50 + 50_000 / decel * 1000)) <= 3


def test_consumer_monitoring_starts_with_the_first_heartbeat(rig: tuple[TestMaster, Epos4Bank],
                                                             clock: FakeClock) -> None:
    master, bank = rig
    master[1].sdo[od.CONSUMER_HEARTBEAT][1].raw = (MASTER_ID << 16) | 20
    for _ in range(100):  # no heartbeat ever seen: nothing to time out (CiA 301)
        clock.now += DT
        bank.advance(DT)
    assert bank[1].state == Cia402State.SWITCH_ON_DISABLED
    master.network.send_message(0x700 + MASTER_ID, b'\x05')
    master.round_trip(1)  # round trip: the heartbeat was received
    for _ in range(25):
        clock.now += DT
        bank.advance(DT)
    assert bank[1].state == Cia402State.FAULT  # not enabled: straight to FAULT
    assert emcy(master, 1) == (0x8130, 0x11)


def test_leave_bus_and_rejoin(rig: tuple[TestMaster, Epos4Bank]) -> None:
    master, bank = rig
    drive = bank[2]
    master[2].sdo[od.PRODUCER_HEARTBEAT].raw = 5
    for _ in range(20):
        drive.advance(DT)
    drive.leave_bus()
    assert not drive.on_bus
    with pytest.raises(SdoCommunicationError):
        master[2].sdo.upload(od.STATUSWORD, 0)
    hb, tpdo = master.recorder.count(0x702), master.recorder.count(0x182)
    for _ in range(20):
        master.sync()
        drive.advance(DT)
    master.round_trip(1)  # round trip on the bus (node 1 still answers)
    assert master.recorder.count(0x702) == hb and master.recorder.count(0x182) == tpdo  # silent
    drive.inject_overcurrent()
    master.round_trip(1)
    assert master.recorder.count(0x82) == 0  # not even an EMCY
    drive.rejoin_bus()
    assert master[2].sdo[od.ERROR_CODE].raw == od.ERR_OVERCURRENT  # it kept working off the bus
    drive.advance(DT)
    master.recorder.wait_count(0x702, hb + 1, 2.0)


def test_stop_and_resume_heartbeat(rig: tuple[TestMaster, Epos4Bank], clock: FakeClock) -> None:
    master, bank = rig
    drive = bank[3]
    master[3].sdo[od.PRODUCER_HEARTBEAT].raw = 10

    def run_ms(ms: int) -> None:
        for _ in range(ms):
            clock.now += DT
            drive.advance(DT)

    run_ms(100)
    master.round_trip(3)
    assert 9 <= master.recorder.count(0x703) - 1 <= 11  # boot-up + one per 10 ms
    drive.stop_heartbeat()
    n = master.recorder.count(0x703)
    run_ms(100)
    assert master[3].sdo[od.STATUSWORD].raw & 0x4F == 0x40  # SDO still works
    assert master.recorder.count(0x703) == n
    drive.resume_heartbeat()
    run_ms(50)
    master.round_trip(3)
    assert 5 <= master.recorder.count(0x703) - n <= 6


def test_injected_following_error_and_overcurrent(rig: tuple[TestMaster, Epos4Bank]) -> None:
    master, bank = rig
    bank[1].inject_following_error()
    assert emcy(master, 1) == (0x8611, od.ER_GENERIC | od.ER_DEVICE_PROFILE)
    sw = master[1].sdo[od.STATUSWORD].raw
    assert sw & 0x4F == 0x08 and sw & od.SW_FOLLOWING_ERROR
    bank[2].inject_overcurrent()
    assert emcy(master, 2) == (0x2310, od.ER_GENERIC | od.ER_CURRENT)
    assert master[2].sdo[od.ERROR_CODE].raw == 0x2310
    bank[2].inject_fault(od.ERR_FOLLOWING_ERROR)  # a second error while in FAULT: logged, no new EMCY
    master.round_trip(2)
    assert master.recorder.count(0x82) == 1
    bank[3].inject_fault(od.ERR_UNDERVOLTAGE)
    assert emcy(master, 3) == (0x3220, od.ER_GENERIC | od.ER_VOLTAGE)


def test_fault_reset_clears_and_reports(rig: tuple[TestMaster, Epos4Bank], clock: FakeClock) -> None:
    master, bank = rig

    def step(dt: float) -> None:
        clock.now += dt
        bank.advance(dt)

    start = enable(master, bank, step, (1,))
    bank[1].inject_following_error()
    master.cycle(start, step)
    assert master.tpdo1(1)[0] & 0x4F == 0x08
    master.cycle(start, step, controlword=0x80)  # fault reset edge (via RPDO, at the SYNC)
    assert bank[1].state == Cia402State.SWITCH_ON_DISABLED
    assert emcy(master, 1, 2) == (0x0000, 0x00)  # "error reset" EMCY
    assert master[1].sdo[od.ERROR_CODE].raw == 0 and master[1].sdo[od.ERROR_REGISTER].raw == 0
    assert not master[1].sdo[od.STATUSWORD].raw & od.SW_FOLLOWING_ERROR
    enable(master, bank, step, (1,))  # and it can be enabled again


def test_a_fault_reset_keeps_the_master_supervised(rig: tuple[TestMaster, Epos4Bank], clock: FakeClock) -> None:
    """A fault reset is CiA 402, the heartbeat consumer CiA 301: the reset does not stop the
    supervision of a master whose heartbeat it has been receiving. A master that dies right after
    the reset still faults the drive (0x8130) one consumer timeout after its last heartbeat."""
    master, bank = rig
    master[1].sdo[od.CONSUMER_HEARTBEAT][1].raw = (MASTER_ID << 16) | 50  # 50 ms

    def step(dt: float) -> None:
        clock.now += dt
        bank.advance(dt)

    def beat() -> None:
        master.network.send_message(0x700 + MASTER_ID, b'\x05')
        master.round_trip(1)

    beat()
    start = enable(master, bank, step, (1,))
    bank[1].inject_following_error()
    beat()
    master.cycle(start, step)
    beat()  # the master's last heartbeat
    master.cycle(start, step, controlword=0x80)  # fault reset; then the master dies, before its next heartbeat
    assert bank[1].state == Cia402State.SWITCH_ON_DISABLED and bank[1].error_code == 0
    for _ in range(60):  # the master is gone: 60 ms of silence
        master.cycle(start, step, controlword=0x00)
    assert bank[1].state == Cia402State.FAULT and bank[1].error_code == od.ERR_CAN_HEARTBEAT


def test_limit_sensor_stuck_on_and_off(clock: FakeClock) -> None:
    channel = f'epos4-{uuid.uuid4().hex}'
    with TestMaster(channel) as master, Epos4Bank.open(interface='virtual', channel=channel, clock=clock,
                                                       initial_lengths=[0.83, 0.83, 0.5]) as bank:
        for n in bank.node_ids:
            master.configure_csp(n)
        master.network.nmt.send_command(od.NMT_CS_START)
        wait_for(lambda: all(d.nmt_state == 'OPERATIONAL' for d in bank), 2.0)
        start = enable(master, bank, bank.advance)
        d1, d3 = bank[1], bank[3]
        d1.set_limit_sensor_stuck('negative')  # mid-range, the sensor reports the short end
        assert master[1].sdo[od.DIGITAL_INPUTS].raw == od.DI_NEGATIVE_LIMIT
        for k in range(1, 51):
            master.cycle({1: start[1] - 20 * k, 3: start[3] - 20 * k}, bank.advance)
        assert d1.position == start[1]  # blocked towards negative
        assert master.tpdo1(1)[0] & od.SW_INTERNAL_LIMIT
        for k in range(1, 301):  # a ramp, then hold
            master.cycle({1: start[1] + min(20 * k, 1000), 3: start[3]}, bank.advance)
        moved = d1.position
        # positive is allowed (the stop after the ramp overshoots and cannot come back: negative is blocked)
        assert start[1] + 1000 <= moved < start[1] + 2000
        d1.set_limit_sensor_stuck('positive')
        for _ in range(20):
            master.cycle({1: start[1] + 3000, 3: start[3]}, bank.advance)
        assert d1.position == moved  # now positive is blocked
        d1.set_limit_sensor_stuck(None)
        for _ in range(300):
            master.cycle({1: start[1] + 1100, 3: start[3]}, bank.advance)
        assert d1.position == pytest.approx(start[1] + 1100)
        # winch 3 starts at the range end (0.5 m); with its sensor dead it runs past the trip point
        d3.set_limit_sensor_stuck('off')
        for k in range(1, 501):
            master.cycle({1: start[1] + 1100, 3: start[3] - min(30 * k, 6000)}, bank.advance)
        assert d3.position == pytest.approx(start[3] - 6000)
        assert d3.position < d3.negative_limit_at
        assert master[3].sdo[od.DIGITAL_INPUTS].raw == 0
        d3.set_limit_sensor_stuck(None)
        assert master[3].sdo[od.DIGITAL_INPUTS].raw == od.DI_NEGATIVE_LIMIT  # it is past the end
        with pytest.raises(Epos4InputError):
            d3.set_limit_sensor_stuck('sideways')  # type: ignore[arg-type]


def test_bad_calls_are_rejected(rig: tuple[TestMaster, Epos4Bank]) -> None:
    _, bank = rig
    d = bank[1]
    for bad in (0.0, -1e-3, float('nan'), float('inf'), 'x'):
        with pytest.raises(Epos4InputError):
            d.advance(bad)  # type: ignore[arg-type]
    for bad in (-1.0, float('nan')):
        with pytest.raises(Epos4InputError):
            d.set_cable_tension(bad)
    for bad in (0, 0x10000, 1.5):
        with pytest.raises(Epos4InputError):
            d.inject_fault(bad)  # type: ignore[arg-type]
    with pytest.raises(Epos4InputError):
        bank.set_cable_tensions([1.0, 2.0])
    assert d.state == Cia402State.SWITCH_ON_DISABLED  # nothing happened


def test_error_history_0x1003(rig: tuple[TestMaster, Epos4Bank]) -> None:
    master, bank = rig
    sdo = master[1].sdo
    assert sdo[od.ERROR_HISTORY][0].raw == 0
    with pytest.raises(SdoAbortedError) as info:
        sdo.upload(od.ERROR_HISTORY, 1)  # no entry yet
    assert info.value.code == od.ABORT_NO_DATA
    bank[1].inject_overcurrent()
    bank[1].inject_following_error()  # while in fault: logged, not a new fault
    assert sdo[od.ERROR_HISTORY][0].raw == 2
    assert sdo[od.ERROR_HISTORY][1].raw == 0x8611 and sdo[od.ERROR_HISTORY][2].raw == 0x2310  # newest first
    assert sdo[od.ERROR_CODE].raw == 0x2310  # the active fault is the first one
    for _ in range(10):
        bank[1].inject_fault(od.ERR_UNDERVOLTAGE)
    assert sdo[od.ERROR_HISTORY][0].raw == 8  # 8 entries kept
    with pytest.raises(SdoAbortedError) as info:
        sdo[od.ERROR_HISTORY][0].raw = 3
    assert info.value.code == od.ABORT_VALUE_RANGE
    sdo[od.ERROR_HISTORY][0].raw = 0  # clear
    assert sdo[od.ERROR_HISTORY][0].raw == 0
