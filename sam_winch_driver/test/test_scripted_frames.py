"""The driver against scripted drives on a virtual CAN bus: boot, SDO, PDO frames, state machine, faults."""

from __future__ import annotations

import struct
import time
import uuid
from collections.abc import Iterator

import can
import numpy as np
import pytest
from sam_node.testing import wait_for
from sam_winch_driver.cia402 import DriveState
from sam_winch_driver.config import DriverConfig
from sam_winch_driver.driver import WinchDriver
from sam_winch_driver.status import Mode
from sam_winch_driver.errors import (
    BusLoadError,
    CommandError,
    DriveNotRespondingError,
    DriverStateError,
    SdoConfigError,
    VerificationError,
)
from sam_winch_driver.sdo import SdoConfigurator

from sam_winch_driver.scripted_drives import ScriptedDrives

pytestmark = pytest.mark.timeout(60)


@pytest.fixture
def channel() -> str:
    return f'scripted-{uuid.uuid4().hex[:8]}'


@pytest.fixture
def drives(channel: str) -> Iterator[ScriptedDrives]:
    with ScriptedDrives(channel) as sd:
        yield sd


@pytest.fixture
def fast_timeouts(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(WinchDriver, 'BOOT_TIMEOUT', 0.3)
    monkeypatch.setattr(SdoConfigurator, 'RESPONSE_TIMEOUT', 0.05)
    monkeypatch.setattr(SdoConfigurator, 'RETRIES', 1)


def make_driver(channel: str, **overrides: object) -> WinchDriver:
    cfg = DriverConfig.from_sam_config(**overrides)
    return WinchDriver(cfg, can.Bus(interface='virtual', channel=channel), own_bus=True)


@pytest.fixture
def driver(channel: str, drives: ScriptedDrives) -> Iterator[WinchDriver]:
    d = make_driver(channel)
    d.start()
    try:
        yield d
    finally:
        d.stop()


def test_boot_resets_communication_and_configures_each_drive_by_sdo(driver: WinchDriver,
                                                                   drives: ScriptedDrives) -> None:
    nmt = [bytes(m.data) for m in drives.frames if m.arbitration_id == 0]
    for node_id in (1, 2, 3):
        assert bytes([0x82, node_id]) in nmt  # reset communication, one node at a time
        assert bytes([0x01, node_id]) in nmt  # then start
        w = drives.sdo_writes(node_id)
        assert w[(0x6060, 0)] == 8  # CSP
        assert w[(0x60C2, 1)] == 1 and w[(0x60C2, 2)] == 0xFD  # 1 * 10^-3 s (INTEGER8 -3)
        assert w[(0x1017, 0)] == 100  # producer heartbeat [ms]
        assert w[(0x1016, 1)] == 0x7F << 16 | 350  # consume the master's (id 0x7F) heartbeat, 350 ms
        assert w[(0x605A, 0)] == 6
        assert w[(0x6065, 0)] == 2000
        # PDO mapping: RPDO1 = 0x6040 + 0x607A; TPDO1 = 0x6041 + 0x6064; TPDO2 = 0x30D1:02 + 0x60FD.
        assert (w[(0x1600, 1)], w[(0x1600, 2)], w[(0x1600, 0)]) == (0x60400010, 0x607A0020, 2)
        assert (w[(0x1A00, 1)], w[(0x1A00, 2)], w[(0x1A00, 0)]) == (0x60410010, 0x60640020, 2)
        assert (w[(0x1A01, 1)], w[(0x1A01, 2)], w[(0x1A01, 0)]) == (0x30D10220, 0x60FD0020, 2)
        assert w[(0x1400, 2)] == 1 and w[(0x1800, 2)] == 1 and w[(0x1801, 2)] == 10
        assert w[(0x1400, 1)] == 0x200 + node_id and w[(0x1800, 1)] == 0x180 + node_id
        for unused in (0x1401, 0x1402, 0x1403, 0x1802, 0x1803):  # switched off (bit 31)
            assert w[(unused, 1)] & 0x80000000
    # the mapping sequence obeys CiA 301: invalidate, count 0, entries, count, validate
    seq = [(i, s, v) for i, s, v in drives.nodes[1].writes if i in (0x1400, 0x1600)]
    assert seq == [(0x1400, 1, 0x80000201), (0x1400, 2, 1), (0x1600, 0, 0), (0x1600, 1, 0x60400010),
                   (0x1600, 2, 0x607A0020), (0x1600, 0, 2), (0x1400, 1, 0x201)]
    assert driver.mode is Mode.DISABLED


def test_cycle_sends_rpdo_before_sync_and_master_heartbeat(driver: WinchDriver, drives: ScriptedDrives) -> None:
    wait_for(lambda: drives.sync_count > 250, 5, message='250 SYNCs')
    frames = list(drives.frames)
    ids = [m.arbitration_id for m in frames]
    last_sync = max(i for i, c in enumerate(ids) if c == 0x80)
    window = ids[last_sync - 3:last_sync + 1]
    assert window == [0x201, 0x202, 0x203, 0x80]  # the targets of a cycle precede its SYNC
    assert all(len(m.data) == 0 for m in frames if m.arbitration_id == 0x80)
    assert all(len(m.data) == 6 for m in frames if m.arbitration_id in (0x201, 0x202, 0x203))
    hb = [m for m in frames if m.arbitration_id == 0x700 + 0x7F]
    assert hb and all(bytes(m.data) == b'\x05' for m in hb)
    # sync period close to 1 ms on average (loose: the machine may be loaded)
    syncs = [m.timestamp for m in frames if m.arbitration_id == 0x80]
    assert np.mean(np.diff(syncs[-200:])) == pytest.approx(1e-3, rel=0.2)


def test_enable_walks_the_cia402_sequence_with_targets_at_actual(driver: WinchDriver,
                                                                 drives: ScriptedDrives) -> None:
    for n in drives.nodes.values():
        n.position = 5000 + n.node_id
    driver.enable()
    st = driver.status()
    assert st.enabled and all(d.state is DriveState.OPERATION_ENABLED for d in st.drives)
    cws = drives.nodes[1].controlwords
    firsts = [cw for i, cw in enumerate(cws) if i == 0 or cws[i - 1] != cw]
    assert firsts[-3:] == [0x06, 0x07, 0x0F]  # shutdown, switch on, enable operation
    assert [d.position_target for d in st.drives] == [5001, 5002, 5003]  # no jump on enable
    assert st.holding and 'no command' in st.message


def test_tpdo_payloads_are_decoded(driver: WinchDriver, drives: ScriptedDrives) -> None:
    drives.nodes[2].position = -123456
    drives.nodes[2].current_ma = -2500
    drives.nodes[2].digital_inputs = 0b10
    wait_for(lambda: driver.status().drives[1].position_actual == -123456, 2, message='TPDO1 decode')
    wait_for(lambda: driver.status().drives[1].limit_positive, 2, message='TPDO2 decode')
    s = driver.status().drives[1]
    assert s.statusword == 0x0221 and s.state is DriveState.READY_TO_SWITCH_ON  # disabled = shutdown
    assert s.current == pytest.approx(-2.5)
    assert not s.limit_negative
    assert driver.status().lengths[1] == pytest.approx(driver.rigging.increments_to_lengths([0, -123456, 0])[1])


def test_command_is_converted_ramped_and_tracked(driver: WinchDriver, drives: ScriptedDrives) -> None:
    driver.enable()
    goal = np.array([0.80, 0.85, 0.90])
    expect = driver.rigging.lengths_to_increments(goal)

    def stream() -> bool:
        driver.command(goal)
        return [n.position for n in drives.nodes.values()] == expect.tolist()

    wait_for(stream, 10, message='positions at the commanded increments')
    # the target profile respected the rate and acceleration limits (1 inc of rounding per step)
    frames = [m for m in list(drives.frames) if m.arbitration_id == 0x201]
    targets = np.array([struct.unpack('<Hi', m.data)[1] for m in frames if m.data[0] == 0x0F], dtype=float)
    ipm, dt = driver.rigging.increments_per_meter, driver.config.sync_period_s
    steps = np.diff(targets)
    assert np.abs(steps).max() <= driver.config.max_rate * ipm * dt + 1
    assert np.abs(np.diff(steps)).max() <= driver.config.max_accel * ipm * dt * dt + 2
    assert np.abs(steps).max() > 0.5 * driver.config.max_rate * ipm * dt  # and it did move fast
    st = driver.status()
    assert st.lengths == pytest.approx(goal, abs=2e-6)
    assert st.enabled and not st.holding and st.message == ''


def test_command_timeout_holds_position(driver: WinchDriver, drives: ScriptedDrives) -> None:
    driver.enable()
    start = drives.nodes[1].position
    driver.command([1.2, 1.2, 1.2])  # far away: the ramp needs seconds, the command expires in 0.1 s
    time.sleep(0.4)
    held = drives.nodes[1].position
    assert held != start
    time.sleep(0.2)
    assert drives.nodes[1].position == held
    st = driver.status()
    assert st.holding and 'no command within' in st.message and st.mode is Mode.ENABLED


def test_bad_commands_are_rejected_or_clamped(driver: WinchDriver) -> None:
    driver.enable()
    with pytest.raises(CommandError, match='non-finite'):
        driver.command([0.8, np.nan, 0.8])
    with pytest.raises(CommandError, match='expected 3'):
        driver.command([0.8, 0.8])
    r = driver.command([0.3, 0.9, 1.7])
    assert r.clamped.tolist() == [True, False, True]
    assert r.lengths.tolist() == [0.5, 0.9, 1.3]
    assert 'winch_1: 0.3000 m -> 0.5000 m' in r.message and 'winch_3' in r.message
    assert 'clamped' in driver.status().message


def test_fault_with_emcy_quick_stops_the_others_and_recover_brings_all_back(driver: WinchDriver,
                                                                           drives: ScriptedDrives) -> None:
    driver.enable()
    drives.fault(2, 0x8611)
    wait_for(lambda: driver.mode is Mode.FAULTED, 2, message='fault latched')
    wait_for(lambda: [d.state for d in driver.status().drives] ==
             [DriveState.QUICK_STOP_ACTIVE, DriveState.FAULT, DriveState.QUICK_STOP_ACTIVE], 2, message='quick stop')
    st = driver.status()
    assert st.drives[1].error_code == 0x8611 and st.drives[1].error_name == 'following error'
    assert 'winch_2 (node 2)' in st.message and 'following error' in st.message
    assert 'quick stop of winch_1, winch_3' in st.message
    assert not st.enabled and st.holding
    with pytest.raises(DriverStateError, match='recover'):
        driver.enable()
    driver.recover()
    st = driver.status()
    assert st.enabled and st.message.startswith('holding') and st.drives[1].error_code == 0
    assert 0x80 in drives.nodes[2].controlwords  # fault reset was sent


def test_lost_heartbeat_is_detected_and_the_drive_rebooted_on_recover(driver: WinchDriver,
                                                                     drives: ScriptedDrives) -> None:
    driver.enable()
    drives.nodes[3].heartbeat = False
    wait_for(lambda: driver.mode is Mode.FAULTED, 2, message='lost drive detected')
    st = driver.status()
    assert 'winch_3 (node 3): heartbeat lost' in st.message
    assert st.drives[2].nmt_state == 'LOST'
    # the quick stop is commanded when the loss is latched; the drives' statuswords confirm it a cycle later
    wait_for(lambda: [d.state for d in driver.status().drives][:2] ==
             [DriveState.QUICK_STOP_ACTIVE, DriveState.QUICK_STOP_ACTIVE], 2, message='quick stop of the others')
    drives.nodes[3].heartbeat = True
    resets_before = sum(1 for m in list(drives.frames) if m.arbitration_id == 0 and bytes(m.data) == b'\x82\x03')
    driver.recover()
    resets = sum(1 for m in list(drives.frames) if m.arbitration_id == 0 and bytes(m.data) == b'\x82\x03')
    assert resets == resets_before + 1  # the lost drive was reset and reconfigured
    assert driver.status().enabled


def test_halt_and_disable(driver: WinchDriver, drives: ScriptedDrives) -> None:
    driver.enable()
    driver.halt()
    wait_for(lambda: all(n.state == 'QUICK STOP ACTIVE' for n in drives.nodes.values()), 2, message='halt')
    assert driver.status().holding and 'halted' in driver.status().message
    driver.enable()
    driver.disable()
    wait_for(lambda: all(n.state == 'READY TO SWITCH ON' for n in drives.nodes.values()), 2, message='disable')
    assert not driver.status().enabled


def test_sdo_abort_names_node_object_and_meaning(channel: str, drives: ScriptedDrives, fast_timeouts: None) -> None:
    drives.nodes[2].aborts[(0x6060, 0)] = 0x06090030
    d = make_driver(channel)
    with pytest.raises(SdoConfigError) as info:
        d.start()
    e = info.value
    assert (e.node_id, e.index, e.subindex, e.abort_code) == (2, 0x6060, 0, 0x06090030)
    assert 'node 2' in str(e) and '0x6060:00' in str(e) and 'Value range of parameter exceeded' in str(e)
    assert d.mode is Mode.OFF


def test_op_mode_is_verified_through_0x6061(channel: str, drives: ScriptedDrives, fast_timeouts: None,
                                            monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(SdoConfigurator, 'VERIFY_TIMEOUT', 0.1)
    drives.nodes[1].mode_display_follows = False
    with pytest.raises(VerificationError, match=r'node 1: SDO verification of 0x6061:00 .*expected 8, read back 0'):
        make_driver(channel).start()


def test_a_drive_that_never_answers_is_named(channel: str, drives: ScriptedDrives, fast_timeouts: None) -> None:
    drives.nodes[3].silent = True
    t0 = time.monotonic()
    with pytest.raises(DriveNotRespondingError, match='node 3 does not respond: no boot-up message') as info:
        make_driver(channel).start()
    assert info.value.node_id == 3
    assert time.monotonic() - t0 < 2.0


def test_a_drive_that_boots_but_ignores_sdo_is_named_with_the_object(channel: str, drives: ScriptedDrives,
                                                                    fast_timeouts: None) -> None:
    drives.nodes[1].silent_sdo.add((0x1017, 0))
    with pytest.raises(DriveNotRespondingError) as info:
        make_driver(channel).start()
    msg = str(info.value)
    assert 'node 1' in msg and '0x1017:00 Producer heartbeat time' in msg and '2 attempts' in msg


def test_refuses_to_start_above_the_bus_budget(channel: str, drives: ScriptedDrives) -> None:
    d = make_driver(channel, sync_period_s=5e-4)
    with pytest.raises(BusLoadError, match=r'exceeds max_bus_load 80.0 %.*RPDO1') as info:
        d.start()
    assert info.value.load > 1.0
    assert not drives.frames  # nothing was sent


def test_a_drive_faulted_before_start_by_another_fault_is_named_and_needs_recover(channel: str,
                                                                                   drives: ScriptedDrives) -> None:
    drives.nodes[1].state = 'FAULT'
    drives.nodes[1].values[(0x603F, 0)] = 0x8611
    d = make_driver(channel)
    d.start()
    try:
        wait_for(lambda: d.mode is Mode.FAULTED, 2, message='pre-existing fault latched')
        st = d.status()
        assert st.drives[0].error_code == 0x8611 and st.drives[0].error_name == 'following error'
        assert 'winch_1 (node 1): FAULT: following error' in st.message
        with pytest.raises(DriverStateError, match='recover'):
            d.enable()
        d.recover()
        assert d.status().enabled and drives.nodes[1].state == 'OPERATION ENABLED'
    finally:
        d.stop()


def test_a_heartbeat_fault_from_before_start_is_reset_by_enable(channel: str, drives: ScriptedDrives) -> None:
    """The previous master died: the drive's heartbeat consumer faulted it (0x8130). Not a fault of
    this master: named in the status, not latched, and reset by the enable sequence."""
    drives.nodes[1].state = 'FAULT'
    drives.nodes[1].values[(0x603F, 0)] = 0x8130
    d = make_driver(channel)
    d.start()
    try:
        wait_for(lambda: d.status().cycles > 20, 2, message='cycles')
        st = d.status()
        assert d.mode is Mode.DISABLED and not st.drives[0].fault
        assert 'winch_1 in FAULT from before this master started (CAN heartbeat / life guard error, 0x8130)' \
            in st.message
        d.enable()
        st = d.status()
        assert st.enabled and drives.nodes[1].state == 'OPERATION ENABLED' and 'FAULT' not in st.message
        assert 0x80 in drives.nodes[1].controlwords  # the fault reset edge
        assert st.drives[0].position_target == drives.nodes[1].position  # no jump
    finally:
        d.stop()


def test_recover_names_a_drive_that_is_still_silent(driver: WinchDriver, drives: ScriptedDrives,
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(WinchDriver, 'BOOT_TIMEOUT', 0.3)
    driver.enable()
    drives.nodes[2].silent = True
    wait_for(lambda: driver.mode is Mode.FAULTED, 2, message='lost drive detected')
    with pytest.raises(DriveNotRespondingError, match='node 2 does not respond: no boot-up message'):
        driver.recover()
    assert driver.mode is Mode.FAULTED and 'winch_2 (node 2): heartbeat lost' in driver.status().message
    drives.nodes[2].silent = False
    driver.recover()
    assert driver.status().enabled


def test_a_drive_alive_but_without_tpdos_is_a_fault(driver: WinchDriver, drives: ScriptedDrives) -> None:
    driver.enable()
    drives.nodes[3].tpdo = False  # heartbeats go on, the cyclic data stops
    wait_for(lambda: driver.mode is Mode.FAULTED, 2, message='PDO watchdog')
    st = driver.status()
    assert 'winch_3 (node 3): no TPDO1' in st.message and st.drives[2].nmt_state == 'OPERATIONAL'
    drives.nodes[3].tpdo = True
    driver.recover()
    assert driver.status().enabled


def test_disable_during_a_fault_powers_off_and_keeps_the_fault(driver: WinchDriver, drives: ScriptedDrives) -> None:
    driver.enable()
    drives.fault(1, 0x2310)
    wait_for(lambda: drives.nodes[2].state == 'QUICK STOP ACTIVE', 2, message='quick stop')
    driver.disable()
    wait_for(lambda: [drives.nodes[i].state for i in (2, 3)] == ['READY TO SWITCH ON'] * 2, 2, message='power off')
    assert driver.mode is Mode.FAULTED and 'overcurrent' in driver.status().message
    driver.recover()
    assert driver.status().enabled
