"""PDOs of the emulated EPOS4: mapping configured by SDO, transmission types, CiA 301 rules.

The master side is canopen's own PDO API (``node.tpdo[n].add_variable`` ... ``save()``), i.e.
the SDO sequence a real master sends: COB-ID invalid, transmission type, sub 0 = 0, entries,
sub 0 = n, COB-ID valid.
"""

from __future__ import annotations

import itertools
import struct
import uuid
from collections.abc import Iterator

import pytest
from canopen.sdo import SdoAbortedError
from sam_node.testing import wait_for
from sam_sim.epos4 import Cia402State, Epos4Bank, od
from sam_sim.epos4.testing import TestMaster


@pytest.fixture
def rig() -> Iterator[tuple[Epos4Bank, TestMaster]]:
    channel = f'epos4-{uuid.uuid4().hex}'
    with TestMaster(channel) as master, Epos4Bank.open(interface='virtual', channel=channel) as bank:
        yield bank, master


def test_tpdo_contents_after_sdo_mapping(rig: tuple[Epos4Bank, TestMaster]) -> None:
    bank, master = rig
    master.configure_csp(1)
    n = master[1]
    n.nmt.state = 'OPERATIONAL'
    wait_for(lambda: bank[1].nmt_state == 'OPERATIONAL', 1.0)
    drive = bank[1]
    drive.motor.position = 123_456.4
    drive.set_limit_sensor_stuck('positive')
    drive.motor.tension = 140.0
    drive.motor.current = 1.234  # as the last advance() would have left it
    master.sync()
    t1 = master.recorder.wait_count(0x181, 1, 2.0)[0]
    sw, pos = struct.unpack('<Hi', t1.data)
    assert len(t1.data) == 6
    assert pos == 123_456
    assert sw & 0x4F == 0x40 and sw & od.SW_INTERNAL_LIMIT  # switch on disabled, limit active
    # canopen's decoding of the same frame through its PDO map
    n.tpdo[1].wait_for_reception(1.0)
    assert n.tpdo[1]['Position actual value'].raw == 123_456
    # TPDO2 (every 10th SYNC): current [mA] + digital inputs
    for _ in range(9):
        master.sync()
    t2 = master.recorder.wait_count(0x281, 1, 2.0)[0]
    current_ma, di = struct.unpack('<iI', t2.data)
    assert current_ma == 1234
    assert di == od.DI_POSITIVE_LIMIT
    assert master.recorder.count(0x381) == 0 and master.recorder.count(0x481) == 0  # disabled


@pytest.mark.parametrize('n_sync', [1, 3, 7])
def test_transmission_type_n_is_every_nth_sync(rig: tuple[Epos4Bank, TestMaster], n_sync: int) -> None:
    bank, master = rig
    master.configure_csp(2, tpdo_trans_type=1, tpdo2_trans_type=n_sync)
    master[2].nmt.state = 'OPERATIONAL'
    wait_for(lambda: bank[2].nmt_state == 'OPERATIONAL', 1.0)
    for k in range(1, 22):
        master.sync()
        master.recorder.wait_count(0x182, k, 2.0)  # TPDO1 (type 1): one per SYNC
    assert master.recorder.count(0x282) == 21 // n_sync
    assert master.recorder.count(0x181) == 0  # node 1 is still PRE-OPERATIONAL: no PDOs


def test_no_pdo_outside_operational_and_invalid_cob_id(rig: tuple[Epos4Bank, TestMaster]) -> None:
    bank, master = rig
    master.configure_csp(1)
    n = master[1]
    for _ in range(3):
        master.sync()
    master.round_trip(1)  # round trip: the SYNCs have been handled
    assert master.recorder.count(0x181) == 0  # PRE-OPERATIONAL
    n.nmt.state = 'OPERATIONAL'
    wait_for(lambda: bank[1].nmt_state == 'OPERATIONAL', 1.0)
    master.sync()
    master.recorder.wait_count(0x181, 1, 2.0)
    n.sdo[od.TPDO_COMM][1].raw = 0x181 | od.PDO_INVALID  # bit 31: not valid
    before = master.recorder.count(0x181)
    for _ in range(3):
        master.sync()
    master.round_trip(1)
    assert master.recorder.count(0x181) == before
    n.sdo[od.TPDO_COMM][1].raw = 0x181  # valid again
    n.nmt.state = 'STOPPED'
    wait_for(lambda: bank[1].nmt_state == 'STOPPED', 1.0)
    master.sync()
    n.nmt.state = 'PRE-OPERATIONAL'  # an SDO round trip needs PRE-OPERATIONAL
    wait_for(lambda: bank[1].nmt_state == 'PRE-OPERATIONAL', 1.0)
    master.round_trip(1)
    assert master.recorder.count(0x181) == before  # nothing in STOPPED either


def test_event_driven_tpdo_sends_on_change_only() -> None:
    """Type 255 is event driven: one frame per change, none while nothing changes (no period),
    never faster than the inhibit time (on the drive's clock, simulated here)."""
    channel = f'epos4-{uuid.uuid4().hex}'
    now = [0.0]
    with TestMaster(channel) as master, Epos4Bank.open(interface='virtual', channel=channel,
                                                       clock=lambda: now[0]) as bank:
        master.configure_csp(1)
        n = master[1]
        t3 = n.tpdo[3]
        t3.clear()
        t3.add_variable(od.POSITION_ACTUAL)
        t3.trans_type = 255
        t3.inhibit_time = 50  # x 100 us = 5 ms
        t3.enabled = True
        t3.save()
        n.nmt.state = 'OPERATIONAL'
        wait_for(lambda: bank[1].nmt_state == 'OPERATIONAL', 1.0)

        def tick() -> None:
            now[0] += 1e-3
            bank.advance(1e-3)

        for _ in range(5):
            tick()
        first = master.recorder.wait_count(0x381, 1, 2.0)
        assert struct.unpack('<i', first[0].data)[0] == bank.positions()[0]
        for _ in range(50):
            tick()  # nothing moves
        master.round_trip(1)  # round trip: everything sent has arrived
        assert master.recorder.count(0x381) == 1
        drive = bank[1]
        for _ in range(200):  # the position changes every ms
            drive.motor.position += 10.0
            tick()
        master.round_trip(1)
        frames = master.recorder.of(0x381)
        assert 1 + 200 // 5 - 1 <= len(frames) <= 1 + 200 // 5 + 1  # one per inhibit time
        values = [struct.unpack('<i', f.data)[0] for f in frames[1:]]
        assert all(b - a == 50 for a, b in itertools.pairwise(values))  # 5 changes of 10 inc apart


def test_sync_rpdo_takes_effect_at_sync_async_at_once(rig: tuple[Epos4Bank, TestMaster]) -> None:
    bank, master = rig
    master.configure_csp(1)
    n = master[1]
    n.nmt.state = 'OPERATIONAL'
    wait_for(lambda: bank[1].nmt_state == 'OPERATIONAL', 1.0)
    start = bank[1].state
    assert start == Cia402State.SWITCH_ON_DISABLED
    master.send_rpdo(1, 0x06, 4242)
    assert n.sdo[od.TARGET_POSITION].raw != 4242  # type 1: buffered until the SYNC
    assert bank[1].state == Cia402State.SWITCH_ON_DISABLED
    master.sync()
    wait_for(lambda: bank[1].state == Cia402State.READY_TO_SWITCH_ON, 1.0)
    assert n.sdo[od.TARGET_POSITION].raw == 4242
    # asynchronous RPDO (type 255): applied on reception
    r1 = n.rpdo[1]
    r1.trans_type = 255
    r1.save()
    master.send_rpdo(1, 0x07, 777)
    wait_for(lambda: bank[1].state == Cia402State.SWITCHED_ON, 1.0)
    assert n.sdo[od.TARGET_POSITION].raw == 777


def test_short_rpdo_is_ignored(rig: tuple[Epos4Bank, TestMaster]) -> None:
    bank, master = rig
    master.configure_csp(1)
    n = master[1]
    n.nmt.state = 'OPERATIONAL'
    wait_for(lambda: bank[1].nmt_state == 'OPERATIONAL', 1.0)
    master.network.send_message(0x201, b'\x06\x00\x01')  # 3 of 6 bytes
    master.sync()
    master.round_trip(1)
    assert bank[1].state == Cia402State.SWITCH_ON_DISABLED


def abort_code(fn) -> int:
    with pytest.raises(SdoAbortedError) as info:
        fn()
    return info.value.code


def test_pdo_configuration_rules_are_sdo_aborts(rig: tuple[Epos4Bank, TestMaster]) -> None:
    _, master = rig
    sdo = master[1].sdo
    tcomm, tmap, rmap = sdo[od.TPDO_COMM], sdo[od.TPDO_MAP], sdo[od.RPDO_MAP]
    # the default TPDO1 is valid: its mapping cannot change
    assert abort_code(lambda: setattr(tmap[0], 'raw', 0)) == od.ABORT_UNSUPPORTED_ACCESS
    # nor its COB-ID
    assert abort_code(lambda: setattr(tcomm[1], 'raw', 0x190)) == od.ABORT_VALUE_RANGE
    assert abort_code(lambda: setattr(tcomm[1], 'raw', 0x181 | od.PDO_EXTENDED)) == od.ABORT_VALUE_RANGE
    assert abort_code(lambda: setattr(tcomm[2], 'raw', 250)) == od.ABORT_VALUE_RANGE  # reserved type
    tcomm[1].raw = 0x181 | od.PDO_INVALID
    tcomm[1].raw = 0x190 | od.PDO_INVALID | od.PDO_NO_RTR  # a new id while invalid: fine
    # entries only with sub 0 = 0
    assert abort_code(lambda: setattr(tmap[1], 'raw', 0x60640020)) == od.ABORT_UNSUPPORTED_ACCESS
    tmap[0].raw = 0
    assert abort_code(lambda: setattr(tmap[1], 'raw', 0x60650020)) == od.ABORT_NOT_MAPPABLE  # not PDO-mappable
    assert abort_code(lambda: setattr(tmap[1], 'raw', 0x60640010)) == od.ABORT_NOT_MAPPABLE  # wrong length
    assert abort_code(lambda: setattr(tmap[1], 'raw', 0x20000020)) == od.ABORT_NOT_IN_OD
    for k in (1, 2, 3):
        tmap[k].raw = 0x60640020
    assert abort_code(lambda: setattr(tmap[0], 'raw', 3)) == od.ABORT_PDO_LENGTH  # 96 bits
    assert abort_code(lambda: setattr(tmap[0], 'raw', 9)) == od.ABORT_VALUE_RANGE
    tmap[0].raw = 2
    tcomm[1].raw = 0x190
    assert tmap[0].raw == 2 and tcomm[1].raw == 0x190
    # RPDOs map writable objects only
    sdo[od.RPDO_COMM][1].raw = 0x201 | od.PDO_INVALID
    rmap[0].raw = 0
    assert abort_code(lambda: setattr(rmap[1], 'raw', 0x60410010)) == od.ABORT_NOT_MAPPABLE  # statusword


def test_reset_node_drops_unsaved_pdo_mapping(rig: tuple[Epos4Bank, TestMaster]) -> None:
    bank, master = rig
    master.configure_csp(1, tpdo2_trans_type=None)
    n = master[1]
    assert n.sdo[od.TPDO_MAP][2].raw == 0x60640020
    boots = master.recorder.count(0x701)
    n.nmt.send_command(od.NMT_CS_RESET_NODE)
    master.recorder.wait_count(0x701, boots + 1, 2.0)
    assert n.sdo[od.TPDO_MAP][0].raw == 1 and n.sdo[od.TPDO_MAP][2].raw == 0  # EDS default: statusword only
    assert n.sdo[od.MODES_OF_OPERATION].raw == 0
    master.configure_csp(1, tpdo2_trans_type=None)
    n.sdo[od.STORE_PARAMETERS][1].raw = od.SAVE_SIGNATURE
    n.nmt.send_command(od.NMT_CS_RESET_NODE)
    master.recorder.wait_count(0x701, boots + 2, 2.0)
    assert n.sdo[od.TPDO_MAP][2].raw == 0x60640020
    n.nmt.state = 'OPERATIONAL'
    wait_for(lambda: bank[1].nmt_state == 'OPERATIONAL', 1.0)
    master.sync()
    assert len(master.recorder.wait_count(0x181, 1, 2.0)[0].data) == 6
