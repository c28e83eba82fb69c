"""The CAN bus between processes (sam_node.can_bus): channel syntax, isolation, no own frames, and
python-can's own udp_multicast interface as the independent peer on the same bus."""

from __future__ import annotations

import socket
import subprocess
import sys

import can
import pytest

from sam_node.can_bus import (
    DEFAULT_UDP_GROUP,
    DEFAULT_UDP_PORT,
    INTERFACES,
    CanBusError,
    HostMulticastBus,
    bus_counters,
    open_can_bus,
    parse_udp_channel,
)

GROUP = '239.74.163.77'


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(('127.0.0.1', 0))
        return int(s.getsockname()[1])


def _drain(bus: can.BusABC, timeout: float = 0.3) -> list[can.Message]:
    out = []
    while (m := bus.recv(timeout)) is not None:
        out.append(m)
    return out


def _frame(i: int, can_id: int = 0x201) -> can.Message:
    return can.Message(arbitration_id=can_id, data=i.to_bytes(2, 'little') + b'\x0f\x00\x11\x22', is_extended_id=False)


@pytest.mark.parametrize(('channel', 'expected'), [
    ('239.74.163.2:43113', ('239.74.163.2', 43113)),
    ('239.1.2.3', ('239.1.2.3', DEFAULT_UDP_PORT)),
    (':5000', (DEFAULT_UDP_GROUP, 5000)),
    ('[ff15::1]:6000', ('ff15::1', 6000)),
    ('[ff15::1]', ('ff15::1', DEFAULT_UDP_PORT)),
    ('ff15::1', ('ff15::1', DEFAULT_UDP_PORT)),
])
def test_channels_name_a_group_and_a_port(channel: str, expected: tuple[str, int]) -> None:
    assert parse_udp_channel(channel) == expected


@pytest.mark.parametrize(('channel', 'why'), [
    ('127.0.0.1:5000', 'not a multicast address'),
    ('239.1.2.3:0', 'not in 1..65535'),
    ('239.1.2.3:70000', 'not in 1..65535'),
    ('239.1.2.3:http', 'not in 1..65535'),
    ('can0', 'no IP address'),
    ('ws://127.0.0.1:54701/', 'no IP address'),
    ('[ff15::1', 'expected [IPv6 group]:port'),
])
def test_a_bad_channel_is_refused_saying_why(channel: str, why: str) -> None:
    with pytest.raises(CanBusError, match='udp_multicast channel') as exc:
        parse_udp_channel(channel)
    assert why in str(exc.value)
    with pytest.raises(CanBusError):
        open_can_bus('udp_multicast', channel)


def test_an_unknown_interface_is_refused_naming_the_known_ones() -> None:
    with pytest.raises(CanBusError, match='one of socketcan, udp_multicast, remote, virtual'):
        open_can_bus('pcan', 'PCAN_USBBUS1')
    assert INTERFACES == ('socketcan', 'udp_multicast', 'remote', 'virtual')


def _bus(port: int, kernel_filter: bool) -> HostMulticastBus:
    bus = open_can_bus('udp_multicast', f'{GROUP}:{port}') if kernel_filter else \
        HostMulticastBus(GROUP, port, kernel_filter=False)
    assert isinstance(bus, HostMulticastBus)
    return bus


@pytest.mark.parametrize('kernel_filter', [True, False], ids=['kernel-filter', 'echo-matching'])
def test_frames_cross_in_order_and_none_comes_back_to_its_sender(kernel_filter: bool) -> None:
    port = _free_udp_port()
    a, b = _bus(port, kernel_filter), _bus(port, kernel_filter)
    try:
        if sys.platform.startswith('linux'):
            assert a.kernel_filter is kernel_filter  # Linux attaches the socket filter
        n = 1000
        for i in range(n):
            a.send(_frame(i))
        got = _drain(b)
        assert [int.from_bytes(m.data[:2], 'little') for m in got] == list(range(n))  # counted: sent = received
        assert all(m.arbitration_id == 0x201 and not m.is_extended_id and m.dlc == 6 for m in got)
        assert _drain(a, 0.2) == []  # a CAN controller does not receive its own frames
        assert a.echoes_dropped == (0 if a.kernel_filter else n)  # dropped in the kernel, or here
        b.send(_frame(7, 0x181))
        back = _drain(a)
        assert [(m.arbitration_id, bytes(m.data)) for m in back] == [(0x181, bytes(_frame(7).data))]
    finally:
        a.shutdown()
        b.shutdown()


@pytest.mark.parametrize('kernel_filter', [True, False], ids=['kernel-filter', 'echo-matching'])
def test_a_non_blocking_receive_skips_own_echoes_to_the_frame_behind_them(kernel_filter: bool) -> None:
    """The driver drains the bus with recv(0) once per cycle: its own frames ahead of a drive's
    answer must not end the drain (else the reader falls behind by its own echoes)."""
    port = _free_udp_port()
    a, b, observer = _bus(port, kernel_filter), _bus(port, kernel_filter), _bus(port, kernel_filter)
    try:
        for i in range(5):
            a.send(_frame(i))  # without the kernel's filter: five echoes queued on a's socket
        b.send(_frame(9, 0x181))
        seen = _drain(observer)  # the kernel delivered b's frame to every member, a included
        assert [m.arbitration_id for m in seen] == [0x201] * 5 + [0x181]
        first = a.recv(0.0)
        assert first is not None and first.arbitration_id == 0x181
        assert a.recv(0.0) is None
        assert a.echoes_dropped == (0 if a.kernel_filter else 5)
    finally:
        for bus in (a, b, observer):
            bus.shutdown()


def test_a_datagram_that_is_no_frame_is_dropped_and_counted_not_raised() -> None:
    """Another program's datagram to the bus's port (unicast, or garbage to the group) is no bus
    failure: the receiver drops it, counts it and goes on with the next frame."""
    port = _free_udp_port()
    a, b = _bus(port, True), _bus(port, True)
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as other:
            other.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)
            other.sendto(b'RTPS\x02\x03 not a CAN frame', (GROUP, port))
            other.sendto(b'\xff\x00garbage', ('127.0.0.1', port))
        a.send(_frame(3, 0x181))
        got = _drain(b)
        assert [(m.arbitration_id, bytes(m.data)) for m in got] == [(0x181, bytes(_frame(3).data))]
        assert b.foreign_datagrams >= 1  # the unicast one reaches one of the port's sockets only
    finally:
        a.shutdown()
        b.shutdown()


def test_frames_lost_to_a_full_receive_buffer_are_counted() -> None:
    """Counted, not inferred: what the receiver misses while its buffer is full is the kernel's drop
    count of its socket (sent = received + dropped), also on its diagnostics counters."""
    port = _free_udp_port()
    a, b = _bus(port, True), _bus(port, True)
    try:
        b._multicast._socket.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # a few frames
        assert b.receive_drops() == 0 and bus_counters(b) == {'can_foreign_datagrams': 0, 'can_receive_drops': 0}
        n = 2000
        for i in range(n):  # faster than b reads (it does not read meanwhile)
            a.send(_frame(i % 65536))
        got = _drain(b)
        drops = b.receive_drops()
        assert 0 < len(got) < n and drops == n - len(got)
        assert [int.from_bytes(m.data[:2], 'little') for m in got] == sorted(int.from_bytes(m.data[:2], 'little')
                                                                          for m in got)  # in order, some lost
        wrapper = type('Guard', (), {'_bus': b})()  # as sam_sim's GuardedBus holds it
        assert bus_counters(wrapper)['can_receive_drops'] == drops
        assert a.receive_drops() == 0  # the sender's own receiving socket: its frames never arrive
    finally:
        a.shutdown()
        b.shutdown()
    virtual = can.Bus(interface='virtual', channel='counters')
    try:
        assert bus_counters(virtual) == {}
    finally:
        virtual.shutdown()


def test_two_buses_on_one_port_but_different_groups_do_not_share_frames() -> None:
    port = _free_udp_port()
    a = open_can_bus('udp_multicast', f'{GROUP}:{port}')
    other = open_can_bus('udp_multicast', f'239.74.163.78:{port}')
    try:
        a.send(_frame(1))
        assert _drain(other) == []
    finally:
        a.shutdown()
        other.shutdown()


def test_python_cans_own_udp_multicast_interface_shares_the_bus() -> None:
    """The independent peer: a stock ``can.Bus(interface='udp_multicast')`` in another process."""
    port = _free_udp_port()
    ours = open_can_bus('udp_multicast', f'{GROUP}:{port}')
    peer = subprocess.Popen(
        [sys.executable, '-c', f'''
import can, sys
bus = can.Bus(interface="udp_multicast", channel="{GROUP}", port={port}, hop_limit=0)
print("ready", flush=True)
got = []
while len(got) < 5:
    m = bus.recv(10.0)
    if m is None:
        sys.exit("timed out")
    if m.arbitration_id == 0x601:
        got.append(m)
for m in got:  # answer each, as an SDO server would (0x580 + id)
    bus.send(can.Message(arbitration_id=0x581, data=bytes(m.data), is_extended_id=False))
bus.shutdown()
'''], stdout=subprocess.PIPE, text=True)
    try:
        assert peer.stdout.readline().strip() == 'ready'
        sent = [can.Message(arbitration_id=0x601, data=bytes([0x40, 0x41, 0x60, 0, i, 0, 0, 0]), is_extended_id=False)
                for i in range(5)]
        for m in sent:
            ours.send(m)
        answers = [m for m in _drain(ours, 3.0) if m.arbitration_id == 0x581]
        assert [bytes(m.data) for m in answers] == [bytes(m.data) for m in sent]
        assert peer.wait(10) == 0
    finally:
        if peer.poll() is None:
            peer.kill()
            peer.wait(5)
        ours.shutdown()


def test_a_bus_the_other_interfaces_open_is_python_cans_own() -> None:
    bus = open_can_bus('virtual', 'sam-can-bus-test')
    peer = can.Bus(interface='virtual', channel='sam-can-bus-test')
    try:
        bus.send(_frame(3))
        assert peer.recv(1.0).data == _frame(3).data
    finally:
        bus.shutdown()
        peer.shutdown()


def test_a_hub_that_is_not_there_is_named_with_what_to_do() -> None:
    with pytest.raises(CanBusError, match='is sam-can-hub running'):
        open_can_bus('remote', f'ws://127.0.0.1:{_free_udp_port()}/')
