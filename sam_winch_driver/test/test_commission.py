"""Commissioning (``sam_winch_driver.commission``) against the emulated EPOS4 drives (sam_sim.epos4).

The drives run in a wall-clock thread on an in-process virtual bus. Fresh drives differ from the
driver's configuration in the expected ways only (no error); ``write`` + ``save`` makes them match,
also after a reset node; drives configured wrongly on purpose have each planted misconfiguration
flagged (node id, a drive at another bit rate, error frames on the bus, missing object, object
size, read-only setting, mapping, heartbeat, device type, vendor id, no CSP, a fault and its error
history, a running master). The expected settings are checked
against what a started driver leaves on the drives, so that the commissioning's list and the
driver's configuration cannot drift apart.
"""

from __future__ import annotations

import json
import struct
import threading
import time
import uuid
from collections.abc import Iterator

import can
import pytest
from canopen.objectdictionary import datatypes
from sam_winch_driver.commission import ERROR, INFO, WARNING, CommissionError, CommissionReport, commission
from sam_winch_driver.commission_cli import EXIT_DIFFERENCES, main
from sam_winch_driver.commission_expect import expected_pdos, relied_on_objects
from sam_winch_driver.drive_setup import drive_settings
from sam_winch_driver.config import DriverConfig
from sam_winch_driver.driver import WinchDriver

from sam_winch_driver import objects as obj

epos4 = pytest.importorskip('sam_sim.epos4')
testing = pytest.importorskip('sam_sim.epos4.testing')
pytestmark = pytest.mark.timeout(120)

CFG = DriverConfig.from_sam_config()
LISTEN_S = 0.5


class Bench:
    """Emulated drives in real time on a virtual channel; ``check()`` runs the commissioning."""

    def __init__(self, node_ids: tuple[int, ...] = (1, 2, 3)) -> None:
        self.channel = f'comm-{uuid.uuid4().hex[:8]}'
        self.bank = epos4.Epos4Bank.open(interface='virtual', channel=self.channel, node_ids=node_ids)
        self.bank.start_realtime(1e-3)

    def bus(self) -> can.BusABC:
        return can.Bus(interface='virtual', channel=self.channel)

    def check(self, cfg: DriverConfig = CFG, **kw: object) -> CommissionReport:
        kw.setdefault('listen_s', LISTEN_S)
        return commission(self.bus(), cfg, interface='virtual', channel=self.channel, **kw)  # type: ignore[arg-type]

    def master(self, node_ids: tuple[int, ...] = (1, 2, 3)) -> testing.TestMaster:
        return testing.TestMaster(self.channel, node_ids)

    def close(self) -> None:
        self.bank.close()


@pytest.fixture
def bench() -> Iterator[Bench]:
    b = Bench()
    try:
        yield b
    finally:
        b.close()


def findings(rep: CommissionReport, node_id: int | None, check: str, severity: str | None = None) -> list[str]:
    return [f.message for f in rep.findings
            if f.node_id == node_id and f.check == check and (severity is None or f.severity == severity)]


def test_fresh_drives_differ_in_configuration_only_and_write_save_makes_them_match(bench: Bench) -> None:
    rep = bench.check()
    assert rep.answering_node_ids == [1, 2, 3] and not rep.master_heard
    assert not rep.of(ERROR), [f.message for f in rep.of(ERROR)]
    for node_id in (1, 2, 3):
        d = next(d for d in rep.drives if d.node_id == node_id)
        assert d.answers_sdo and d.vendor_id == 0xFB and d.device_type == 0x00020192 and d.device_name == 'EPOS4'
        assert d.firmware_version == '0x0170' and d.supported_modes == 0xA1 and d.state == 'SWITCH ON DISABLED'
        # the EPOS4 has no 0x1009 / 0x100A (nor has its emulation): named as tried and absent
        assert d.hardware_version == d.software_version == ''
        assert [m.split(': ')[0] for m in d.versions_missing] == ['0x1009 hardware version', '0x100A software version']
        assert all('the drive does not have it (SDO abort 0x06020000' in m for m in d.versions_missing)
        assert d.nmt_state == 'PRE-OPERATIONAL' or d.nmt_state == 'LOST'  # no heartbeat yet (0x1017 = 0)
        assert len(d.objects) == len(relied_on_objects(node_id)) and all(o.present and o.size_ok for o in d.objects)
        assert all(o.writable for o in d.objects if o.write_checked)
        # what a fresh EPOS4 differs in: heartbeats off, mode 0, every PDO valid with type 255
        assert any('0x1017' in m for m in findings(rep, node_id, 'heartbeat', WARNING))
        assert any('0x6060' in m for m in findings(rep, node_id, 'setting', INFO))  # set at every start
        assert len(findings(rep, node_id, 'pdo', WARNING)) == 8
    written = bench.check(write=True, save=True)
    assert written.wrote and written.saved and written.ok, [f.message for f in written.findings]
    d = written.drives[0]
    assert d.written[0] == 'NMT PRE-OPERATIONAL' and any('"save"' in w for w in d.written)
    assert d.heartbeat_ms == 100 and d.heartbeat_measured_ms == pytest.approx(100, abs=15)
    assert all(p.matches for p in d.pdos) and all(s['ok'] for s in d.settings)
    # stored: a reset node keeps it
    with bench.master() as m:
        m.network.nmt.send_command(0x81)
        time.sleep(0.2)
    again = bench.check()
    assert again.ok, [f.message for f in again.findings]


def test_write_without_save_is_applied_but_not_stored(bench: Bench) -> None:
    assert bench.check(write=True).ok
    with bench.master() as m:
        m.network.nmt.send_command(0x81)
        time.sleep(0.2)
    rep = bench.check()
    assert not rep.ok and findings(rep, 1, 'pdo', WARNING)


def test_the_expected_settings_are_what_the_driver_writes(bench: Bench) -> None:
    """A started driver leaves on every drive exactly the values commission_expect lists."""
    cfg = DriverConfig.from_sam_config(sync_period_s=0.002, tpdo2_divider=5, following_error_window=3000)
    with WinchDriver(cfg, bench.bus(), own_bus=True) as drv:
        drv.start()
        rep = bench.check(cfg, probe_access=False)
        with pytest.raises(CommissionError, match='winch driver is running'):
            bench.check(cfg, write=True)
    assert rep.master_heard and findings(rep, None, 'master', ERROR)
    for d in rep.drives:
        assert d.nmt_state == 'OPERATIONAL'
        assert [s['key'] for s in d.settings] == [s.key for s in drive_settings(cfg)]
        assert all(s['ok'] for s in d.settings), d.settings
        assert all(p.matches for p in d.pdos), [(p.name, p.entries, p.trans_type) for p in d.pdos]
        assert len(d.pdos) == len(expected_pdos(cfg))
    assert [f for f in rep.findings if f.check != 'master'] == []


def test_a_drive_on_the_wrong_node_id_is_flagged() -> None:
    b = Bench(node_ids=(1, 2, 5))
    try:
        rep = b.check()
    finally:
        b.close()
    assert rep.answering_node_ids == [1, 2, 5]
    (missing,) = findings(rep, 3, 'node id', ERROR)
    assert 'node 3 (winch_3) does not answer' in missing and 'node(s) 5 answer instead' in missing
    (extra,) = findings(rep, 5, 'node id', ERROR)
    assert 'node 5 answers' in extra
    d5 = next(d for d in rep.drives if d.node_id == 5)
    assert not d5.expected and d5.vendor_id == 0xFB, 'an unexpected node is identified'


def test_a_drive_at_another_bit_rate_is_named_with_what_to_check(capsys: pytest.CaptureFixture[str]) -> None:
    """A drive at another bit rate takes no part in the bus: none of its frames reaches the others
    and it takes none of theirs (on a real bus their bits destroy each other's frames, which the
    controllers signal with error frames; a virtual bus carries none). Node 3 off the bus from
    before the scan is such a drive."""
    b = Bench()
    try:
        b.bank[3].leave_bus()
        code = main(['--interface', 'virtual', '--channel', b.channel, '--listen-s', str(LISTEN_S), '--json'])
    finally:
        b.close()
    assert code == EXIT_DIFFERENCES
    report = json.loads(capsys.readouterr().out)
    assert report['answering_node_ids'] == [1, 2] and report['error_frames'] == 0
    (missing,) = [f['message'] for f in report['findings'] if f['node_id'] == 3 and f['check'] == 'node id']
    assert 'node 3 (winch_3) does not answer' in missing
    for cause in ('absent or unpowered', 'on another node id: no node id the driver does not expect answers',
                  'DIP switch SW1', '0x2000 Node-ID', 'at another bit rate', 'error frames',
                  '`ip -details -statistics link show can0`', 'ERROR-PASSIVE',
                  '0x2001 CAN bit rate = 0 for 1000000 bit/s'):
        assert cause in missing, cause
    d3 = next(d for d in report['drives'] if d['node_id'] == 3)
    assert not d3['answers_sdo']
    # nodes 1 and 2 are checked as usual; node 3's is the only error
    assert [(f['node_id'], f['check']) for f in report['findings'] if f['severity'] == 'error'] == [(3, 'node id')]


def test_error_frames_on_the_bus_are_reported() -> None:
    """Error frames as SocketCAN delivers them (bus error, no acknowledgement: what the PC's
    controller sees when a node at another bit rate corrupts the frames) during the scan."""
    b = Bench()

    def send_error_frames() -> None:
        with can.Bus(interface='virtual', channel=b.channel) as bus:
            for _ in range(5):
                time.sleep(0.05)
                bus.send(can.Message(arbitration_id=0x0A0, is_error_frame=True, is_extended_id=False, data=bytes(8)))

    try:
        b.bank[3].leave_bus()
        sender = threading.Thread(target=send_error_frames)
        sender.start()
        rep = b.check()
        sender.join()
    finally:
        b.close()
    assert rep.error_frames >= 1 and rep.error_frame_classes == ['no acknowledgement', 'bus error']
    (errors,) = findings(rep, None, 'bus errors', WARNING)
    assert 'CAN error frame(s) during the scan (no acknowledgement, bus error)' in errors
    assert 'another bit rate' in errors and 'termination' in errors
    (missing,) = findings(rep, 3, 'node id', ERROR)
    assert 'error frame(s) were heard' in missing and not rep.ok


def test_another_vendor_id_is_flagged(bench: Bench) -> None:
    bench.bank[2].node.object_dictionary[0x1018][1].value = 0x12345678
    rep = bench.check(probe_access=False)
    (vendor,) = findings(rep, 2, 'identity', WARNING)
    assert "vendor id 0x12345678 is not maxon's (0x000000FB)" in vendor
    assert not findings(rep, 1, 'identity') and not findings(rep, 3, 'identity') and not rep.ok


def test_each_planted_misconfiguration_is_flagged(bench: Bench) -> None:
    assert bench.check(write=True).ok
    d1, d2, d3 = bench.bank[1], bench.bank[2], bench.bank[3]
    # node 1: 0x6065 of another size; a CiA 401 device type; TPDO2 event-driven
    d1.node.object_dictionary[obj.FOLLOWING_ERROR_WINDOW].data_type = datatypes.UNSIGNED16
    d1.node.data_store[obj.FOLLOWING_ERROR_WINDOW][0] = struct.pack('<H', CFG.following_error_window)
    d1.node.object_dictionary[obj.DEVICE_TYPE].value = 0x000F0191
    with bench.master() as m:
        sdo = m[1].sdo
        sdo[obj.TPDO_COMM + 1][1].raw = 0x80000281
        sdo[obj.TPDO_COMM + 1][2].raw = 255
        sdo[obj.TPDO_COMM + 1][1].raw = 0x281
        # node 2: heartbeat 500 ms, a following error in its history (and still in FAULT)
        m[2].sdo[obj.PRODUCER_HEARTBEAT].raw = 500
    d2.inject_following_error()
    # node 2 lacks 0x60FD; node 3: 0x605A read-only, no CSP in 0x6502
    del d2.node.object_dictionary[obj.DIGITAL_INPUTS]
    d3.node.object_dictionary[obj.QUICK_STOP_OPTION].access_type = 'ro'
    d3.node.object_dictionary[0x6502].value = 0x21
    rep = bench.check(listen_s=1.3)  # a few of node 2's 500 ms heartbeats

    (size,) = findings(rep, 1, 'object', ERROR)
    assert '0x6065:00' in size and '2 bytes' in size and 'UNSIGNED32' in size
    assert any('not a CiA 402 drive' in m for m in findings(rep, 1, 'identity', ERROR))
    (tpdo2,) = findings(rep, 1, 'pdo', WARNING)
    assert tpdo2.startswith('TPDO2: transmission type 255, the driver uses 10')

    hb = findings(rep, 2, 'heartbeat', WARNING)
    assert any('0x1017:00 producer heartbeat time [ms] is 500, the driver writes 100' in m for m in hb)
    d2r = next(d for d in rep.drives if d.node_id == 2)
    assert d2r.heartbeat_measured_ms == pytest.approx(500, abs=60)
    (fault,) = findings(rep, 2, 'state', WARNING)
    assert 'FAULT' in fault and '0x8611 following error' in fault
    (history,) = findings(rep, 2, 'error history', INFO)
    assert '0x8611 following error' in history and d2r.error_history == ['0x8611 following error']
    (missing,) = findings(rep, 2, 'object', ERROR)
    assert '0x60FD:00' in missing and 'missing' in missing

    (read_only,) = findings(rep, 3, 'object', ERROR)
    assert '0x605A:00' in read_only and 'read-only' in read_only
    assert any('no cyclic synchronous position' in m for m in findings(rep, 3, 'identity', ERROR))

    # nothing else is flagged: each finding is one of the planted ones
    assert len(rep.of(ERROR)) == 5 and len(rep.of(WARNING)) == 3, [(f.node_id, f.message) for f in rep.findings]
    assert not rep.ok
    json_ready = rep.to_dict()
    assert json_ready['errors'] == 5 and json_ready['ok'] is False


def test_access_probe_off_writes_nothing(bench: Bench) -> None:
    bench.bank[3].node.object_dictionary[obj.QUICK_STOP_OPTION].access_type = 'ro'
    rep = bench.check(probe_access=False)
    assert not findings(rep, 3, 'object')
    assert not any(o.write_checked for d in rep.drives for o in d.objects)


def test_save_needs_write_and_a_silent_bus_is_named() -> None:
    channel = f'empty-{uuid.uuid4().hex[:8]}'
    with pytest.raises(CommissionError, match='write=True'):
        commission(can.Bus(interface='virtual', channel=channel), CFG, save=True, listen_s=0.1)
    rep = commission(can.Bus(interface='virtual', channel=channel), CFG, interface='virtual', channel=channel,
                     listen_s=0.1, sdo_timeout=0.05)
    (silent,) = findings(rep, None, 'node id', ERROR)
    assert 'no node answers' in silent and 'termination' in silent and 'bit rate' in silent
    assert [d.answers_sdo for d in rep.drives] == [False, False, False]
