"""CiA 402 state machine of the emulated EPOS4: pure transition table and over CAN (SDO).

The over-CAN tests decode the statusword with canopen's own ``State402.SW_MASK`` and drive the
transitions with its ``State402.TRANSITIONTABLE`` controlwords, so the emulator is checked
against an independent reading of CiA 402, not against itself.
"""

from __future__ import annotations

import uuid
from collections.abc import Iterator

import pytest
from canopen.profiles.p402 import State402
from sam_sim.epos4 import Cia402State, Epos4Bank, od, state_from_statusword
from sam_sim.epos4.cia402 import (
    STATE_BITS,
    Action,
    Command,
    decode_command,
    statusword,
    transition,
)
from sam_sim.epos4.testing import TestMaster

S = Cia402State
NAMES = {S.NOT_READY_TO_SWITCH_ON: 'NOT READY TO SWITCH ON', S.SWITCH_ON_DISABLED: 'SWITCH ON DISABLED',
         S.READY_TO_SWITCH_ON: 'READY TO SWITCH ON', S.SWITCHED_ON: 'SWITCHED ON',
         S.OPERATION_ENABLED: 'OPERATION ENABLED', S.QUICK_STOP_ACTIVE: 'QUICK STOP ACTIVE',
         S.FAULT_REACTION_ACTIVE: 'FAULT REACTION ACTIVE', S.FAULT: 'FAULT'}


def canopen_state(sw: int) -> str:
    """The state canopen's p402 profile reads from a statusword."""
    matches = [name for name, (mask, value) in State402.SW_MASK.items() if sw & mask == value]
    assert len(matches) == 1, f'statusword 0x{sw:04X} matches {matches}'
    return matches[0]


# ====================================================================== pure
@pytest.mark.parametrize('state', list(S))
def test_statusword_of_every_state_decodes_to_that_state(state: Cia402State) -> None:
    for flags in ({}, {'warning': True, 'target_reached': True, 'internal_limit': True, 'drive_follows': True,
                       'following_error': True}):
        sw = statusword(state, **flags)
        assert canopen_state(sw) == NAMES[state]
        assert state_from_statusword(sw) == state


def test_statusword_flag_bits() -> None:
    base = statusword(S.OPERATION_ENABLED, homed=False)
    assert base == 0x0237  # remote + EPOS4's "operation enabled" 0x37
    assert statusword(S.OPERATION_ENABLED, homed=False, warning=True) == base | 0x0080
    assert statusword(S.OPERATION_ENABLED, homed=False, target_reached=True) == base | 0x0400
    assert statusword(S.OPERATION_ENABLED, homed=False, internal_limit=True) == base | 0x0800
    assert statusword(S.OPERATION_ENABLED, homed=False, drive_follows=True) == base | 0x1000
    assert statusword(S.OPERATION_ENABLED, homed=False, following_error=True) == base | 0x2000
    assert statusword(S.OPERATION_ENABLED) == base | 0x8000
    assert statusword(S.NOT_READY_TO_SWITCH_ON, homed=False) == 0x0000  # not remote before T1
    # voltage enabled (bit 4) exactly in the powered states
    for state, bits in STATE_BITS.items():
        assert bool(bits & od.SW_VOLTAGE_ENABLED) == (state in (S.OPERATION_ENABLED, S.QUICK_STOP_ACTIVE,
                                                                S.FAULT_REACTION_ACTIVE))


@pytest.mark.parametrize(('cw', 'cmd'), [
    (0x0006, Command.SHUTDOWN), (0x000E, Command.SHUTDOWN), (0x0007, Command.SWITCH_ON),
    (0x000F, Command.ENABLE_OPERATION), (0x0000, Command.DISABLE_VOLTAGE), (0x000D, Command.DISABLE_VOLTAGE),
    (0x0002, Command.QUICK_STOP), (0x000B, Command.QUICK_STOP), (0x010F, Command.ENABLE_OPERATION),
])
def test_controlword_command_coding(cw: int, cmd: Command) -> None:
    assert decode_command(cw) == cmd


def test_transition_table_matches_canopen_p402() -> None:
    """Every transition canopen's p402 knows is reproduced with the controlword it uses."""
    by_name = {v: k for k, v in NAMES.items()}
    checked = 0
    for (src, dst), cw in State402.TRANSITIONTABLE.items():
        if src == 'START' or cw == 0x00 and src in ('NOT READY TO SWITCH ON', 'FAULT REACTION ACTIVE'):
            continue  # automatic transitions 0, 1, 14: the drive's own, no controlword
        if src == 'FAULT':
            continue  # fault reset is an edge of bit 7, tested over CAN
        new, _ = transition(by_name[src], decode_command(cw), 6)
        if dst == 'QUICK STOP ACTIVE':
            assert new == S.QUICK_STOP_ACTIVE
        else:
            assert new == by_name[dst], f'{src} --0x{cw:04X}--> {new.name}, expected {dst}'
        checked += 1
    assert checked >= 12


def test_transitions_and_actions() -> None:
    assert transition(S.SWITCH_ON_DISABLED, Command.SWITCH_ON, 6).state == S.SWITCH_ON_DISABLED  # not allowed
    assert transition(S.READY_TO_SWITCH_ON, Command.ENABLE_OPERATION, 6) == (S.OPERATION_ENABLED, Action.ENABLE)
    assert transition(S.OPERATION_ENABLED, Command.SWITCH_ON, 6) == (S.SWITCHED_ON, Action.BRAKE)
    assert transition(S.OPERATION_ENABLED, Command.QUICK_STOP, 6) == (S.QUICK_STOP_ACTIVE, Action.QUICK_STOP)
    assert transition(S.OPERATION_ENABLED, Command.QUICK_STOP, 0) == (S.SWITCH_ON_DISABLED, Action.BRAKE)
    assert transition(S.QUICK_STOP_ACTIVE, Command.ENABLE_OPERATION, 6) == (S.OPERATION_ENABLED, Action.ENABLE)
    assert transition(S.QUICK_STOP_ACTIVE, Command.ENABLE_OPERATION, 2).state == S.QUICK_STOP_ACTIVE  # no 16
    assert transition(S.QUICK_STOP_ACTIVE, Command.DISABLE_VOLTAGE, 6) == (S.SWITCH_ON_DISABLED, Action.BRAKE)
    for cmd in Command:
        assert transition(S.FAULT, cmd, 6).state == S.FAULT  # only a fault reset leaves FAULT
        assert transition(S.FAULT_REACTION_ACTIVE, cmd, 6).state == S.FAULT_REACTION_ACTIVE


# ====================================================================== over CAN
@pytest.fixture
def rig() -> Iterator[tuple[Epos4Bank, TestMaster]]:
    channel = f'epos4-{uuid.uuid4().hex}'
    with TestMaster(channel) as master, Epos4Bank.open(interface='virtual', channel=channel) as bank:
        yield bank, master


def sw_state(master: TestMaster, node_id: int = 1) -> str:
    return canopen_state(master[node_id].sdo[od.STATUSWORD].raw)


def go(master: TestMaster, cw: int, node_id: int = 1) -> str:
    master[node_id].sdo[od.CONTROLWORD].raw = cw
    return sw_state(master, node_id)


def to_enabled(master: TestMaster, node_id: int = 1) -> None:
    assert go(master, 0x06, node_id) == 'READY TO SWITCH ON'
    assert go(master, 0x07, node_id) == 'SWITCHED ON'
    assert go(master, 0x0F, node_id) == 'OPERATION ENABLED'


def test_power_up_state_is_switch_on_disabled(rig: tuple[Epos4Bank, TestMaster]) -> None:
    bank, master = rig
    for node_id in bank.node_ids:
        sw = master[node_id].sdo[od.STATUSWORD].raw
        assert canopen_state(sw) == 'SWITCH ON DISABLED'
        assert sw & od.SW_REMOTE
        assert bank[node_id].state == S.SWITCH_ON_DISABLED


def test_every_controlword_transition_over_can(rig: tuple[Epos4Bank, TestMaster]) -> None:
    bank, master = rig
    assert go(master, 0x07) == 'SWITCH ON DISABLED'  # switch on is not allowed from SOD
    assert go(master, 0x06) == 'READY TO SWITCH ON'  # 2
    assert go(master, 0x00) == 'SWITCH ON DISABLED'  # 7 disable voltage
    assert go(master, 0x06) == 'READY TO SWITCH ON'
    assert go(master, 0x02) == 'SWITCH ON DISABLED'  # 7 quick stop
    assert go(master, 0x06) == 'READY TO SWITCH ON'
    assert go(master, 0x07) == 'SWITCHED ON'  # 3
    assert go(master, 0x06) == 'READY TO SWITCH ON'  # 6
    assert go(master, 0x07) == 'SWITCHED ON'
    assert go(master, 0x00) == 'SWITCH ON DISABLED'  # 10 disable voltage
    go(master, 0x06), go(master, 0x07)
    assert go(master, 0x02) == 'SWITCH ON DISABLED'  # 10 quick stop
    to_enabled(master)  # 2, 3, 4
    assert go(master, 0x07) == 'SWITCHED ON'  # 5 disable operation
    assert go(master, 0x0F) == 'OPERATION ENABLED'  # 4
    assert go(master, 0x06) == 'READY TO SWITCH ON'  # 8
    assert go(master, 0x0F) == 'OPERATION ENABLED'  # 3+4 in one write (EPOS4 accepts it)
    assert go(master, 0x00) == 'SWITCH ON DISABLED'  # 9
    to_enabled(master)
    assert go(master, 0x02) == 'QUICK STOP ACTIVE'  # 11
    bank.advance(1e-3)  # at rest: option 6 stays in quick stop active
    sw = master[1].sdo[od.STATUSWORD].raw
    assert canopen_state(sw) == 'QUICK STOP ACTIVE'
    assert not sw & od.SW_QUICK_STOP and sw & od.SW_TARGET_REACHED  # stopped
    assert go(master, 0x0F) == 'OPERATION ENABLED'  # 16 (option 6)
    go(master, 0x02)
    assert go(master, 0x00) == 'SWITCH ON DISABLED'  # 12


def test_quick_stop_option_2_ends_in_switch_on_disabled(rig: tuple[Epos4Bank, TestMaster]) -> None:
    bank, master = rig
    master[1].sdo[od.QUICK_STOP_OPTION].raw = 2
    to_enabled(master)
    assert go(master, 0x02) == 'QUICK STOP ACTIVE'
    bank.advance(1e-3)
    assert sw_state(master) == 'SWITCH ON DISABLED'


def test_quick_stop_option_0_disables_at_once(rig: tuple[Epos4Bank, TestMaster]) -> None:
    _, master = rig
    master[1].sdo[od.QUICK_STOP_OPTION].raw = 0
    to_enabled(master)
    assert go(master, 0x02) == 'SWITCH ON DISABLED'


def test_unsupported_quick_stop_option_is_an_sdo_abort(rig: tuple[Epos4Bank, TestMaster]) -> None:
    from canopen.sdo import SdoAbortedError

    _, master = rig
    with pytest.raises(SdoAbortedError) as info:
        master[1].sdo[od.QUICK_STOP_OPTION].raw = 3
    assert info.value.code == od.ABORT_VALUE_RANGE
    assert master[1].sdo[od.QUICK_STOP_OPTION].raw == 6


def test_fault_and_fault_reset_edge(rig: tuple[Epos4Bank, TestMaster]) -> None:
    bank, master = rig
    to_enabled(master)
    bank[1].inject_overcurrent()
    sw = master[1].sdo[od.STATUSWORD].raw
    assert canopen_state(sw) == 'FAULT'
    assert master[1].sdo[od.ERROR_CODE].raw == od.ERR_OVERCURRENT
    assert master[1].sdo[od.ERROR_REGISTER].raw == od.ER_GENERIC | od.ER_CURRENT
    assert go(master, 0x06) == 'FAULT'  # commands are ignored in FAULT
    assert go(master, 0x0F) == 'FAULT'
    assert go(master, 0x80) == 'SWITCH ON DISABLED'  # 15 on the 0 -> 1 edge of bit 7
    assert master[1].sdo[od.ERROR_CODE].raw == 0
    assert master[1].sdo[od.ERROR_REGISTER].raw == 0
    # bit 7 still high is no new edge; the next command is evaluated normally
    assert go(master, 0x86) == 'READY TO SWITCH ON'
    bank[1].inject_overcurrent()
    assert go(master, 0x86) == 'FAULT'  # bit 7 was already 1: no edge, no reset
    go(master, 0x06)
    assert go(master, 0x80) == 'SWITCH ON DISABLED'


def test_fault_reaction_active_then_fault(rig: tuple[Epos4Bank, TestMaster]) -> None:
    """A ramped fault reaction passes FAULT REACTION ACTIVE while the motor still turns."""
    bank, master = rig
    drive = bank[1]
    to_enabled(master)
    drive.motor.velocity = 50_000.0  # as if moving (the CSP tests move it for real)
    drive.inject_fault(od.ERR_CAN_HEARTBEAT, ramp=True)
    assert sw_state(master) == 'FAULT REACTION ACTIVE'
    assert drive.state == S.FAULT_REACTION_ACTIVE
    for _ in range(1000):
        bank.advance(1e-3)
        if drive.state == S.FAULT:
            break
    assert sw_state(master) == 'FAULT'
    assert drive.velocity == 0.0


def test_modes_of_operation_display_and_unemulated_mode(rig: tuple[Epos4Bank, TestMaster]) -> None:
    from canopen.sdo import SdoAbortedError

    _, master = rig
    assert master[1].sdo[od.SUPPORTED_DRIVE_MODES].raw & (1 << 7)  # CSP
    master[1].sdo[od.MODES_OF_OPERATION].raw = 8
    assert master[1].sdo[od.MODES_OF_OPERATION_DISPLAY].raw == 8
    with pytest.raises(SdoAbortedError) as info:
        master[1].sdo[od.MODES_OF_OPERATION].raw = 3  # profile velocity: a real EPOS4 mode, neither emulated nor in 0x6502
    assert info.value.code == od.ABORT_VALUE_RANGE
    assert not master[1].sdo[od.SUPPORTED_DRIVE_MODES].raw & (1 << 2)
    assert master[1].sdo[od.MODES_OF_OPERATION_DISPLAY].raw == 8


def test_drive_statusword_agrees_with_the_pure_function(rig: tuple[Epos4Bank, TestMaster]) -> None:
    """The drive's inlined 0x6041 equals cia402.statusword for every state and flag combination."""
    import itertools

    bank, _ = rig
    d = bank[1]
    d.set_cable_tension(0.0)
    for state, limit, jam, fe, moving, csp in itertools.product(list(S), (0, od.DI_POSITIVE_LIMIT), (False, True),
                                                                (False, True), (False, True), (False, True)):
        d._state, d._digital_inputs, d._jammed, d._following_error = state, limit, jam, fe
        d._mode = od.MODE_CSP if csp else 0
        d.motor.velocity = 100.0 if moving else 0.0
        d._ref_to = d.motor.position
        reached = not moving and state in (S.OPERATION_ENABLED, S.QUICK_STOP_ACTIVE)
        assert d.statusword == statusword(
            state, target_reached=reached, internal_limit=bool(limit), following_error=fe,
            drive_follows=state == S.OPERATION_ENABLED and csp and not limit and not jam), (state, limit, jam, fe)


def test_canopen_p402_master_drives_the_emulated_drive() -> None:
    """canopen's own CiA 402 master (BaseNode402) enables, disables and fault-resets a drive.

    Its TPDO handling waits for periodic TPDOs, so the statusword TPDO is synchronous here (an
    event-driven one would be taken for periodic by canopen, docs/design.md §9 / canopen issue #396).
    """
    import canopen

    channel = f'epos4-{uuid.uuid4().hex}'
    net = canopen.Network()
    net.NOTIFIER_CYCLE = 0.05
    net.connect(interface='virtual', channel=channel)
    try:
        with Epos4Bank.open(interface='virtual', channel=channel) as bank:
            bank.start_realtime(1e-3)
            node = canopen.BaseNode402(1, od.load_object_dictionary(1))
            net.add_node(node)
            node.nmt.state = 'PRE-OPERATIONAL'
            node.tpdo.read()
            node.tpdo[1].trans_type = 1  # statusword, every SYNC
            for k in (2, 3, 4):
                node.tpdo[k].enabled = False
            node.tpdo.save()
            node.setup_402_state_machine(read_pdos=True)
            node.nmt.state = 'OPERATIONAL'
            net.sync.start(0.002)
            node.state = 'OPERATION ENABLED'
            assert node.state == 'OPERATION ENABLED' and bank[1].state == S.OPERATION_ENABLED
            node.state = 'SWITCH ON DISABLED'
            assert bank[1].state == S.SWITCH_ON_DISABLED
            node.state = 'OPERATION ENABLED'
            bank[1].inject_overcurrent()
            node.check_statusword()
            node.check_statusword()
            assert node.is_faulted()
            node.reset_from_fault()  # 0x00, then the 0 -> 1 edge of bit 7, then on to OPERATION ENABLED
            assert node.state == 'OPERATION ENABLED' and bank[1].error_code == 0
    finally:
        net.sync.stop()
        net.disconnect()


def test_random_controlword_sequences_follow_canopen_transition_table() -> None:
    """Seeded random controlword streams: every step lands where canopen's TRANSITIONTABLE says
    (or stays, if the table has no such transition), and the statusword always decodes."""
    import random

    rng = random.Random(402)
    by_name = {v: k for k, v in NAMES.items()}
    table = {(src, cw): dst for (src, dst), cw in State402.TRANSITIONTABLE.items() if src != 'START'}
    commands = [0x00, 0x02, 0x06, 0x07, 0x0F]
    for _ in range(200):
        state = S.SWITCH_ON_DISABLED
        for _ in range(30):
            cw = rng.choice(commands)
            new, _ = transition(state, decode_command(cw), 6)
            expected = table.get((NAMES[state], cw))
            if expected is None:
                # not in canopen's table: either ignored, or a CiA 402 shortcut canopen routes in two
                # steps (0x0F from READY TO SWITCH ON, quick stop / disable voltage with option 6)
                assert new == state or (state, cw) in {(S.READY_TO_SWITCH_ON, 0x0F),
                                                       (S.READY_TO_SWITCH_ON, 0x02),
                                                       (S.SWITCHED_ON, 0x02),
                                                       (S.QUICK_STOP_ACTIVE, 0x0F)}, (state, cw, new)
            else:
                assert new == by_name[expected], (state, hex(cw), new)
            state = new
            assert state_from_statusword(statusword(state)) == state
