"""The bank of three drives (simulator API) and the standalone runner (``python -m sam_sim.epos4``)."""

from __future__ import annotations

import socket
import sys
import threading
import time
import uuid
from collections.abc import Iterator

import canopen
import numpy as np
import pytest
from sam_node.testing import wait_for
from sam_sim.epos4 import Cia402State, Epos4Bank, Epos4ConfigError, od
from sam_sim.epos4.__main__ import command
from sam_sim.epos4.testing import TestMaster

from sam_description import Rigging, load_config

CFG = load_config()
RIG = Rigging.from_config(CFG)


def test_initial_lengths_set_the_power_up_positions() -> None:
    lengths = np.array([0.61, 0.83, 1.2])
    with Epos4Bank.open(channel=f'epos4-{uuid.uuid4().hex}', initial_lengths=lengths) as bank:
        assert bank.node_ids == tuple(CFG.can.node_ids)
        np.testing.assert_array_equal(bank.positions(), RIG.lengths_to_increments(lengths))
        np.testing.assert_allclose(bank.cable_lengths(), lengths, atol=1.0 / CFG.winch.increments_per_meter)
        np.testing.assert_array_equal(bank.cable_rates(), 0.0)
        assert [d.winch_index for d in bank] == [0, 1, 2]
        assert bank[2] is bank.drives[1] and len(bank) == 3
        with pytest.raises(KeyError, match='node id 9'):
            bank[9]


def test_default_initial_lengths_are_the_nominal_pose() -> None:
    with Epos4Bank.open(channel=f'epos4-{uuid.uuid4().hex}') as bank:
        expected = RIG.ik(CFG.platform.nominal_position).lengths
        np.testing.assert_allclose(bank.cable_lengths(), expected, atol=2e-6)


@pytest.mark.parametrize(('kwargs', 'name'), [
    ({'node_ids': [1, 2]}, 'node_ids'), ({'node_ids': [1, 1, 2]}, 'node_ids'), ({'node_ids': [0, 1, 2]}, 'node_ids'),
    ({'initial_lengths': [0.8, float('nan'), 0.8]}, 'initial_lengths'), ({'initial_lengths': [0.8]}, 'initial_lengths'),
])
def test_invalid_bank_arguments(kwargs: dict, name: str) -> None:
    with pytest.raises(Epos4ConfigError, match=name):
        Epos4Bank.open(channel=f'epos4-{uuid.uuid4().hex}', **kwargs)


def test_close_leaves_a_shared_network_clean() -> None:
    """A bank on the caller's network unsubscribes everything and leaves the network open."""
    channel = f'epos4-{uuid.uuid4().hex}'
    with TestMaster(channel) as master:
        network = canopen.Network()
        network.NOTIFIER_CYCLE = 0.05
        network.connect(interface='virtual', channel=channel)
        try:
            before = set(network.subscribers)
            with Epos4Bank(network) as bank:
                assert master[1].sdo[od.DEVICE_TYPE].raw == 0x00020192
                assert len(network.subscribers) > len(before)
                bank.start_realtime(1e-3)
                assert bank.realtime_running
            assert not bank.realtime_running
            assert set(network.subscribers) == before
            assert network.nodes == {}
            assert network.bus is not None  # not ours to close
            master[1].sdo.RESPONSE_TIMEOUT = 0.2
            with pytest.raises(canopen.SdoCommunicationError):
                master[1].sdo.upload(od.DEVICE_TYPE, 0)
        finally:
            network.disconnect()


def test_realtime_thread_advances_with_the_wall_clock() -> None:
    channel = f'epos4-{uuid.uuid4().hex}'
    with TestMaster(channel) as master, Epos4Bank.open(interface='virtual', channel=channel) as bank:
        master[1].sdo[od.PRODUCER_HEARTBEAT].raw = 10
        with pytest.raises(Epos4ConfigError):
            bank.start_realtime(0.0)
        bank.start_realtime(1e-3)
        master.recorder.wait_count(0x701, 1 + 20, 3.0)  # boot-up + 20 heartbeats (~0.2 s)
        # enable over SDO and let the thread move it: CSP without SYNC holds, so check the brake release
        n = master[1]
        n.sdo[od.MODES_OF_OPERATION].raw = od.MODE_CSP
        for cw in (0x06, 0x07, 0x0F):
            n.sdo[od.CONTROLWORD].raw = cw
        wait_for(lambda: bank[1].state == Cia402State.OPERATION_ENABLED, 1.0)
        bank.stop_realtime()
        assert not bank.realtime_running


def test_set_cable_tensions_reaches_every_drive() -> None:
    with Epos4Bank.open(channel=f'epos4-{uuid.uuid4().hex}') as bank:
        bank.set_cable_tensions([10.0, 20.0, 30.0])
        assert [d.motor.tension for d in bank] == [10.0, 20.0, 30.0]
        np.testing.assert_array_equal(bank.currents(), 0.0)  # braked: no current


# ====================================================================== standalone runner
def test_command_runs_until_stopped(capsys: pytest.CaptureFixture[str]) -> None:
    channel = f'epos4-{uuid.uuid4().hex}'
    stop = threading.Event()
    result: list[int] = []
    with TestMaster(channel) as master:
        thread = threading.Thread(target=lambda: result.append(
            command(interface='virtual', channel=channel, initial_lengths=[0.7, 0.8, 0.9], stop=stop)))
        thread.start()
        try:
            master.recorder.wait_count(0x703, 1, 5.0)  # boot-up
            assert master[2].sdo[od.POSITION_ACTUAL].raw == RIG.lengths_to_increments(np.array([0.7, 0.8, 0.9]))[1]
        finally:
            stop.set()
            thread.join(10.0)
    assert result == [0]
    out = capsys.readouterr().out
    assert 'EPOS4 emulator: nodes [1, 2, 3]' in out and 'closed' in out


def test_command_reports_a_bad_bus(capsys: pytest.CaptureFixture[str]) -> None:
    assert command(interface='no-such-interface', channel='x') == 1
    assert 'ERROR: cannot open the CAN bus' in capsys.readouterr().err
    assert command(interface='virtual', channel='x', node_ids=[1, 2]) == 1
    assert 'ERROR: node_ids' in capsys.readouterr().err


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


@pytest.fixture
def hub() -> Iterator[str]:
    """A python-can-remote server on 127.0.0.1 joining its clients on one virtual bus."""
    from can_remote import RemoteServer

    server = RemoteServer('127.0.0.1', _free_port(), interface='virtual', channel=f'hub-{uuid.uuid4().hex}')
    thread = threading.Thread(target=server.serve_forever, kwargs={'poll_interval': 0.05}, daemon=True)
    thread.start()
    try:
        yield f'ws://127.0.0.1:{server.server_port}/'
    finally:
        server.shutdown()
        server.server_close()
        thread.join(5.0)


@pytest.mark.system
def test_standalone_runner_in_another_process_over_the_remote_bus(spawn, hub: str) -> None:
    proc = spawn(sys.executable, '-m', 'sam_sim.epos4', '--interface', 'remote', '--channel', hub,
                 '--initial-lengths', '0.6', '0.83', '1.1', name='epos4-runner')
    proc.wait_for_output(r'EPOS4 emulator: nodes \[1, 2, 3\]', 30.0)
    master = TestMaster(hub, interface='remote')
    try:
        for n in (1, 2, 3):
            master[n].sdo.RESPONSE_TIMEOUT = 2.0
        expected = RIG.lengths_to_increments(np.array([0.6, 0.83, 1.1]))
        assert [master[n].sdo[od.POSITION_ACTUAL].raw for n in (1, 2, 3)] == list(expected)
        master[3].sdo[od.PRODUCER_HEARTBEAT].raw = 20
        frames = master.recorder.wait_count(0x703, 10, 10.0)  # the runner's thread produces them
        assert all(f.data == b'\x7f' for f in frames)
        master.configure_csp(1, tpdo2_trans_type=None)
        master[1].nmt.state = 'OPERATIONAL'
        master[1].sdo[od.CONTROLWORD].raw = 0x06
        master.sync()
        frame = master.recorder.wait_for(lambda f: f.cob_id == 0x181, 10.0)
        assert frame.data[0] & 0x6F == 0x21  # ready to switch on
    finally:
        master.close()
    assert proc.stop() == 0  # SIGINT: a clean exit
    assert 'EPOS4 emulator: closed' in proc.log_path.read_text()


def _bursty_full_speed_run(locked: bool) -> tuple[Epos4Bank, TestMaster, list[int]]:
    """Full cable speed (150 inc/ms) with the set-points delivered in bursts of 25 every 25 ms,
    as a stalled receive thread would see them; returns after the run (drives still open)."""
    channel = f'epos4-{uuid.uuid4().hex}'
    master = TestMaster(channel)
    bank = Epos4Bank.open(interface='virtual', channel=channel)
    master.configure_csp(1, tpdo2_trans_type=None)
    master[1].nmt.state = 'OPERATIONAL'
    bank.start_realtime(1e-3, sync_locked=locked)
    start = int(master[1].sdo[od.POSITION_ACTUAL].raw)
    for cw in (0x06, 0x07, 0x0F, 0x0F):
        master.cycle({1: start}, lambda dt: None, controlword=cw)
    targets, p = [], float(start)
    for k in range(950):  # 400 000 inc/s^2 up to 150 000 inc/s, cruise, and down again
        v = min(0.4 * (k + 1), 150.0, 0.4 * (950 - k))
        p += v
        targets.append(round(p))
        master.send_rpdo(1, 0x0F, targets[-1])
        master.sync()
        if k % 25 == 24:
            master.round_trip(1)
            time.sleep(0.025)
    for _ in range(300):
        master.send_rpdo(1, 0x0F, targets[-1])
        master.sync()
        time.sleep(1e-3)
    master.round_trip(1)
    return bank, master, targets


@pytest.mark.parametrize('locked', [True, False])
def test_sync_locked_realtime_rides_out_late_set_points(locked: bool) -> None:
    bank, master, targets = _bursty_full_speed_run(locked)
    try:
        drive = bank[1]
        if locked:  # stepped per SYNC: the bursts are followed as if they had come on time
            assert drive.state == Cia402State.OPERATION_ENABLED, hex(drive.error_code)
            wait_for(lambda: abs(drive.position - targets[-1]) < 0.5, 2.0, message='settled on the last target')
        else:  # wall-clock motion: each burst is a 25-set-point jump -> following error
            assert drive.state == Cia402State.FAULT and drive.error_code == od.ERR_FOLLOWING_ERROR
    finally:
        bank.close()
        master.close()
