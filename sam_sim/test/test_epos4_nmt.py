"""NMT, boot-up, heartbeat producer and parameter storage of the emulated EPOS4 (CiA 301)."""

from __future__ import annotations

import itertools
import statistics
import uuid
from collections.abc import Iterator

import pytest
from canopen.sdo import SdoAbortedError, SdoCommunicationError
from sam_node.testing import wait_for
from sam_sim.epos4 import Cia402State, Epos4Bank, od
from sam_sim.epos4.testing import TestMaster


@pytest.fixture
def channel() -> str:
    return f'epos4-{uuid.uuid4().hex}'


@pytest.fixture
def rig(channel: str) -> Iterator[tuple[Epos4Bank, TestMaster]]:
    with TestMaster(channel) as master, Epos4Bank.open(interface='virtual', channel=channel) as bank:
        yield bank, master


def expect_heartbeat(master: TestMaster, node_id: int, state: int) -> None:
    """A heartbeat of ``node_id`` carrying NMT ``state`` arrives (the command is asynchronous:
    one heartbeat with the old state may still be in flight)."""
    master.recorder.wait_for(lambda f: f.cob_id == 0x700 + node_id and f.data == bytes((state,)), 2.0,
                             after=len(master.recorder.frames))


def test_boot_up_message_of_each_drive(channel: str) -> None:
    with TestMaster(channel) as master, Epos4Bank.open(interface='virtual', channel=channel, power_on=False) as bank:
        assert master.recorder.count(0x701) == 0
        assert bank[1].nmt_state == 'INITIALISING'
        bank.power_on()
        for node_id in (1, 2, 3):
            frames = master.recorder.wait_count(0x700 + node_id, 1, 2.0)
            assert frames[0].data == b'\x00'  # boot-up: one byte 0x00
            assert bank[node_id].nmt_state == 'PRE-OPERATIONAL'
        bank.power_on()  # already on: no second boot-up
        assert master[1].sdo[od.DEVICE_TYPE].raw == 0x00020192  # SDO answers in PRE-OPERATIONAL
        assert master.recorder.count(0x701) == 1


def test_unpowered_drive_is_silent(channel: str) -> None:
    with TestMaster(channel) as master, Epos4Bank.open(interface='virtual', channel=channel, power_on=False), \
            pytest.raises(SdoCommunicationError):
        master[1].sdo.upload(od.DEVICE_TYPE, 0)


def test_nmt_commands_and_heartbeat_state_byte(rig: tuple[Epos4Bank, TestMaster]) -> None:
    bank, master = rig
    n = master[1]
    n.sdo[od.PRODUCER_HEARTBEAT].raw = 10  # [ms]
    bank.start_realtime(1e-3)
    expect_heartbeat(master, 1, od.NMT_PRE_OPERATIONAL)
    n.nmt.send_command(od.NMT_CS_START)
    expect_heartbeat(master, 1, od.NMT_OPERATIONAL)
    assert bank[1].nmt_state == 'OPERATIONAL'
    assert bank[2].nmt_state == 'PRE-OPERATIONAL'  # addressed to node 1 only
    n.nmt.send_command(od.NMT_CS_STOP)
    expect_heartbeat(master, 1, od.NMT_STOPPED)
    with pytest.raises(SdoCommunicationError):  # no SDO in STOPPED
        n.sdo.upload(od.STATUSWORD, 0)
    n.nmt.send_command(od.NMT_CS_PRE_OPERATIONAL)
    expect_heartbeat(master, 1, od.NMT_PRE_OPERATIONAL)
    assert n.sdo[od.STATUSWORD].raw & 0x4F == 0x40
    master.network.nmt.send_command(od.NMT_CS_START)  # broadcast (node id 0)
    wait_for(lambda: all(d.nmt_state == 'OPERATIONAL' for d in bank), 2.0, message='broadcast start')


def test_heartbeat_producer_period(rig: tuple[Epos4Bank, TestMaster]) -> None:
    bank, master = rig
    master[2].sdo[od.PRODUCER_HEARTBEAT].raw = 20
    bank.start_realtime(1e-3)
    frames = master.recorder.wait_count(0x702, 26, 5.0)[-25:]
    gaps = [b.t - a.t for a, b in itertools.pairwise(frames)]
    assert statistics.median(gaps) == pytest.approx(0.020, abs=0.003)
    assert master.recorder.count(0x701) == 1  # 0x1017 = 0 on node 1: only its boot-up
    master[2].sdo[od.PRODUCER_HEARTBEAT].raw = 0
    n = master.recorder.count(0x702)
    with pytest.raises(TimeoutError):
        master.recorder.wait_count(0x702, n + 2, 0.2)  # at most one in flight, then silence


def test_reset_node_restores_defaults_unless_stored(rig: tuple[Epos4Bank, TestMaster]) -> None:
    bank, master = rig
    n = master[1]
    n.sdo[od.FOLLOWING_ERROR_WINDOW].raw = 5000
    n.sdo[od.CONTROLWORD].raw = 0x06
    assert bank[1].state == Cia402State.READY_TO_SWITCH_ON
    boots = master.recorder.count(0x701)
    n.nmt.send_command(od.NMT_CS_RESET_NODE)
    master.recorder.wait_count(0x701, boots + 1, 2.0)
    assert bank[1].nmt_state == 'PRE-OPERATIONAL'
    assert bank[1].state == Cia402State.SWITCH_ON_DISABLED
    assert n.sdo[od.FOLLOWING_ERROR_WINDOW].raw == 2000  # EDS default
    n.sdo[od.FOLLOWING_ERROR_WINDOW].raw = 5000
    n.sdo[od.STORE_PARAMETERS][1].raw = od.SAVE_SIGNATURE
    n.nmt.send_command(od.NMT_CS_RESET_NODE)
    master.recorder.wait_count(0x701, boots + 2, 2.0)
    assert n.sdo[od.FOLLOWING_ERROR_WINDOW].raw == 5000  # stored
    n.sdo[od.RESTORE_DEFAULTS][1].raw = od.LOAD_SIGNATURE
    n.nmt.send_command(od.NMT_CS_RESET_NODE)
    master.recorder.wait_count(0x701, boots + 3, 2.0)
    assert n.sdo[od.FOLLOWING_ERROR_WINDOW].raw == 2000
    with pytest.raises(SdoAbortedError) as info:
        n.sdo[od.STORE_PARAMETERS][1].raw = 0x12345678
    assert info.value.code == od.ABORT_CANNOT_STORE


def test_reset_communication_keeps_the_application(rig: tuple[Epos4Bank, TestMaster]) -> None:
    bank, master = rig
    n = master[1]
    n.sdo[od.PRODUCER_HEARTBEAT].raw = 50
    n.sdo[od.FOLLOWING_ERROR_WINDOW].raw = 4000
    n.sdo[od.CONTROLWORD].raw = 0x06
    boots = master.recorder.count(0x701)
    n.nmt.send_command(od.NMT_CS_RESET_COMMUNICATION)
    master.recorder.wait_count(0x701, boots + 1, 2.0)
    assert n.sdo[od.PRODUCER_HEARTBEAT].raw == 0  # communication parameter: reset
    assert n.sdo[od.FOLLOWING_ERROR_WINDOW].raw == 4000  # application parameter: kept
    assert bank[1].state == Cia402State.READY_TO_SWITCH_ON  # the drive kept its state


def test_identity_and_device_objects(rig: tuple[Epos4Bank, TestMaster]) -> None:
    _, master = rig
    n = master[3]
    assert n.sdo[od.IDENTITY][1].raw == 0x000000FB  # maxon
    assert n.sdo[od.IDENTITY][2].raw >> 16 == 0x6150  # EPOS4 Compact 50/5 CAN hardware
    assert n.sdo[od.IDENTITY][3].raw >> 16 == 0x0170  # firmware 0x0170
    assert n.sdo[od.IDENTITY][4].raw & 0xFF == 3  # per-node serial
    assert n.sdo[0x1008].raw == 'EPOS4'
    assert n.sdo[od.COB_ID_SYNC].raw == 0x80
    assert n.sdo[od.COB_ID_EMCY].raw == 0x83
    assert 0x1006 not in n.object_dictionary  # the master owns the cycle
    with pytest.raises(SdoAbortedError) as info:
        n.sdo.upload(0x1006, 0)
    assert info.value.code == od.ABORT_NOT_IN_OD
    with pytest.raises(SdoAbortedError) as info:
        n.sdo[od.COB_ID_SYNC].raw = 0x40000080  # the EPOS4 cannot produce SYNC
    assert info.value.code == od.ABORT_VALUE_RANGE
    with pytest.raises(SdoAbortedError) as info:
        n.sdo.download(od.STATUSWORD, 0, b'\x00\x00')  # read-only
    assert info.value.code == 0x06010002


def test_emcy_cob_id_and_sync_cob_id_are_honoured(rig: tuple[Epos4Bank, TestMaster]) -> None:
    bank, master = rig
    n = master[1]
    n.sdo[od.COB_ID_EMCY].raw = 0x0A1  # moved
    bank[1].inject_overcurrent()
    master.recorder.wait_count(0x0A1, 1, 2.0)
    assert master.recorder.count(0x81) == 0
    n.sdo[od.CONTROLWORD].raw = 0x80  # fault reset: the "error reset" EMCY on the new id too
    master.recorder.wait_count(0x0A1, 2, 2.0)
    n.sdo[od.COB_ID_EMCY].raw = 0x0A1 | (1 << 31)  # EMCY disabled
    bank[1].inject_overcurrent()
    master.round_trip(1)
    assert master.recorder.count(0x0A1) == 2
    # SYNC on another COB-ID: the drive follows its 0x1005
    master.configure_csp(2, tpdo2_trans_type=None)
    master[2].sdo[od.COB_ID_SYNC].raw = 0x090
    master[2].nmt.state = 'OPERATIONAL'
    wait_for(lambda: bank[2].nmt_state == 'OPERATIONAL', 1.0)
    master.sync()  # 0x80: not its SYNC any more
    master.round_trip(2)
    assert master.recorder.count(0x182) == 0
    master.network.send_message(0x090, b'')
    master.recorder.wait_count(0x182, 1, 2.0)


def test_frames_leave_in_the_order_they_were_queued_whichever_thread_flushes(rig, monkeypatch) -> None:
    """The heartbeat timer and the NMT handler flush from different threads: an outbox taken
    first is sent first, so a master never sees a drive's old NMT state after its new one (a
    PRE-OPERATIONAL heartbeat sent after the OPERATIONAL one an NMT start answers with made the
    driver take an OPERATIONAL drive for one that left OPERATIONAL)."""
    import threading

    bank, master = rig
    drive = bank[1]
    bus = drive.network.bus
    send, in_send, release = bus.send, threading.Event(), threading.Event()

    def slow_old_state(msg, timeout=None):
        if msg.arbitration_id == 0x701 and bytes(msg.data) == bytes((od.NMT_PRE_OPERATIONAL,)):
            in_send.set()
            release.wait(5.0)  # the timer thread loses the CPU halfway through its send
        return send(msg, timeout)

    monkeypatch.setattr(bus, 'send', slow_old_state)
    with drive._lock:
        drive._queue(0x701, bytes((od.NMT_PRE_OPERATIONAL,)))
    timer = threading.Thread(target=drive._flush)
    timer.start()
    assert in_send.wait(5.0)
    with drive._lock:
        drive._queue(0x701, bytes((od.NMT_OPERATIONAL,)))
    nmt = threading.Thread(target=drive._flush)
    nmt.start()
    nmt.join(0.2)
    release.set()
    timer.join(5.0)
    nmt.join(5.0)
    master.recorder.wait_for(lambda f: f.cob_id == 0x701 and bytes(f.data) == bytes((od.NMT_OPERATIONAL,)), 5.0)
    beats = [bytes(f.data) for f in master.recorder.frames if f.cob_id == 0x701]
    assert beats[-2:] == [bytes((od.NMT_PRE_OPERATIONAL,)), bytes((od.NMT_OPERATIONAL,))], beats
