"""A CAN bus that dies under the emulated drives (the hub killed): named once, then quiet; no
traceback from the receive thread or the close, a bounded number of log lines however many
frames fail."""

from __future__ import annotations

import logging
import threading
import uuid

import pytest
from sam_node.testing import wait_for
from sam_sim.epos4 import Epos4Bank, od
from sam_sim.epos4.bus_guard import CanBusLost, GuardedBus
from sam_sim.epos4.testing import TestMaster

DT = 1e-3


class FakeClock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


@pytest.fixture
def rig():
    clock = FakeClock()
    channel = f'loss-{uuid.uuid4().hex}'
    with TestMaster(channel) as master, \
            Epos4Bank.open(interface='virtual', channel=channel, clock=clock) as bank:
        for n in bank.node_ids:
            master[n].sdo[od.PRODUCER_HEARTBEAT].raw = 10  # 10 ms: 100 frames per drive and second
        master.network.nmt.send_command(od.NMT_CS_START)
        wait_for(lambda: all(d.nmt_state == 'OPERATIONAL' for d in bank), 2.0)
        yield bank, clock


def _advance(bank: Epos4Bank, clock: FakeClock, seconds: float) -> None:
    for _ in range(round(seconds / DT)):
        clock.now += DT
        bank.advance(DT)


def _lines(caplog: pytest.LogCaptureFixture) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.name.startswith('sam_sim.epos4')
            and r.levelno >= logging.WARNING]


def _kill(bus: GuardedBus) -> None:
    """The hub dies: every receive and send of the real bus fails from now on."""
    def recv(timeout=None):
        raise ConnectionResetError(104, 'Connection reset by peer')

    def send(msg, timeout=None):
        raise BrokenPipeError(32, 'Broken pipe')

    bus._bus.recv, bus._bus.send = recv, send


def test_a_dead_bus_is_named_once_and_the_drives_stay_quiet(rig, caplog) -> None:
    bank, clock = rig
    bus = bank.network.bus
    assert isinstance(bus, GuardedBus) and bank.bus_lost == ''
    reader = next(t for t in bank.network.notifier._readers if isinstance(t, threading.Thread))
    caplog.set_level(logging.WARNING)
    _kill(bus)
    _advance(bank, clock, 2.0)  # heartbeats fail before the receive thread notices (one line per drive)
    wait_for(lambda: bank.bus_lost, 3.0, message='the bus named lost')
    assert bank.bus_lost == 'ConnectionResetError: [Errno 104] Connection reset by peer'
    before = len(_lines(caplog))
    _advance(bank, clock, 5.0)  # 1500 more frames refused: counted, not logged
    lines = _lines(caplog)
    assert len(lines) == before
    assert sum('lost (ConnectionResetError' in m for m in lines) == 1
    assert sum('could not send' in m for m in lines) <= 3  # one per drive in the 2 s before the loss
    assert all(d.send_errors >= 600 for d in bank)
    assert reader.is_alive()  # idle, not dead with a traceback
    with pytest.raises(CanBusLost):
        bus.send(None)


def test_send_errors_log_once_per_period(rig, caplog) -> None:
    bank, clock = rig
    caplog.set_level(logging.WARNING)

    def send(msg, timeout=None):
        raise OSError(105, 'No buffer space available')

    bank.network.bus._bus.send = send  # a transient send error: the bus is not lost
    _advance(bank, clock, 1.0)  # 100 heartbeats per drive, well within one log period of wall time
    lines = [m for m in _lines(caplog) if 'could not send' in m]
    assert len(lines) == 3 and all('(1 send errors so far' in m for m in lines)
    assert all(d.send_errors >= 100 for d in bank) and bank.bus_lost == ''  # heartbeats and TPDOs


def test_closing_a_dead_bus_raises_nothing(rig, caplog) -> None:
    bank, _ = rig
    bus = bank.network.bus

    def shutdown():
        raise OSError(107, 'Transport endpoint is not connected')

    bus._bus.shutdown = shutdown
    caplog.set_level(logging.WARNING)
    bank.close()  # the fixture's close after it is a no-op
    assert [m for m in _lines(caplog) if 'closed with an error' in m]
    assert bus._bus._is_shutdown  # python-can's finaliser does not try again
