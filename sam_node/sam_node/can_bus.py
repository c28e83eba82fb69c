"""The CAN bus of the driver and of the emulated drives: python-can's interfaces, opened the one way.

``open_can_bus(interface, channel)`` opens what the ``interface``/``channel`` parameters of
``sam-winch-driver``, ``sam-sim`` and ``sam-winch-commission`` name:

- ``socketcan``: a kernel CAN interface, ``can0`` on the robot or ``vcan0`` on a host with the
  ``vcan`` module; every process on the host that opens it shares the bus.
- ``udp_multicast``: python-can's UDP multicast interface, for processes on one host without
  SocketCAN: every process that opens the same group and port shares the bus, with no broker
  process. ``channel`` is ``GROUP:PORT`` (``[GROUP]:PORT`` for IPv6), ``GROUP`` alone taking
  python-can's port (43113). Opened here with a time-to-live of 0 (the frames never leave the
  host), taking only its own group's datagrams (``IP_MULTICAST_ALL`` off), with a larger receive
  buffer, and without its own frames (below). The kernel sends a multicast datagram out of the
  interface its routes choose for the group and loops it back to the host's members; a host with
  no such route (no default route, and a loopback interface without the MULTICAST flag, as
  Linux' is by default) refuses to send (``Network is unreachable``): ``sudo ip link set lo
  multicast on && sudo ip route add 239.0.0.0/8 dev lo`` gives it one. Same wire format as python-can's own, so ``can.Bus(interface='udp_multicast', ...)``
  in any other process (``can.viewer``, ``can.logger``) sees the same bus.
- ``remote``: a python-can-remote websocket server (``sam-can-hub``), ``ws://127.0.0.1:PORT/``.
- ``virtual``: python-can's in-process bus (tests, one process).

A CAN controller does not receive the frames it sends; python-can's ``udp_multicast`` does (the
kernel loops a multicast datagram back to every member on the host, the sender included, and
the interface does not implement ``receive_own_messages``). :class:`HostMulticastBus` sends
from a socket of its own (an ephemeral source port) and attaches a socket filter to its
receiving socket that drops the datagrams from that port in the kernel, so its own frames never
wake its receive thread. Where no socket filter can be attached (not Linux), it keeps the bytes
of what it sent until their echo arrives (the datagram carries the frame and its timestamp, so
the bytes are the frame's identity) and drops them on receipt.
Frames are datagrams: one that arrives while the receiver's socket buffer is full is lost, as a
CAN controller loses a frame when its receive FIFO is full; the buffer holds about
:data:`RECEIVE_BUFFER_BYTES` / 1 kB frames (the kernel may cap it at ``net.core.rmem_max``).
The receiving socket is bound to the port on every address, so another program's datagram to
that port (a unicast one, which the group filter does not stop) can arrive: what does not
unpack as a classic CAN frame is dropped and counted (``foreign_datagrams``), as a controller
drops a malformed frame, never raised as a failure of the bus. The frames lost to a full buffer
are counted too: :meth:`HostMulticastBus.receive_drops` reads the kernel's drop counter of the
receiving socket (Linux' ``/proc/net/udp``), and :func:`bus_counters` gives these counters of any
bus for a node's ``/diagnostics``.
"""

from __future__ import annotations

import ctypes
import ipaddress
import os
import socket
import struct
import threading
import time
from collections import OrderedDict
from typing import Any

import can
import can.interfaces.udp_multicast
from can.interfaces.udp_multicast.utils import pack_message, unpack_message

#: the interfaces the stack's CAN nodes open, in the order of their ``--help``
INTERFACES = ('socketcan', 'udp_multicast', 'remote', 'virtual')
#: python-can's udp_multicast port, taken when a channel names the group only
DEFAULT_UDP_PORT = 43113
#: the IPv4 group of a udp_multicast bus when a channel is only ``:PORT``
DEFAULT_UDP_GROUP = '239.74.163.2'
#: receive buffer asked for each udp_multicast socket [bytes] (Linux' default is 208 kB)
RECEIVE_BUFFER_BYTES = 4 * 1024 * 1024
#: sent frames remembered until their echo arrives, at most (a lost echo is forgotten after these)
MAX_PENDING_ECHOES = 4096

_IP_MULTICAST_ALL = 49  # Linux <linux/in.h>; not exported by Python's socket module
_IPV6_MULTICAST_ALL = 29  # Linux <linux/in6.h>
_SO_ATTACH_FILTER = 26  # Linux <asm-generic/socket.h>


def _drop_source_port_filter(port: int) -> bytes:
    """A ``struct sock_fprog`` (classic BPF) that drops the UDP datagrams from source ``port``.

    A UDP socket's filter sees the datagram from its UDP header on, whose first 16 bits are the
    source port. The kernel copies the program when it is attached; ``_FILTER_KEEP`` holds the
    instructions until then.
    """
    insns = (
        (0x28, 0, 0, 0),  # ldh [0]: the source port
        (0x15, 0, 1, port),  # jeq #port: next (drop), else skip it (accept)
        (0x06, 0, 0, 0),  # ret #0: drop
        (0x06, 0, 0, 0xFFFFFFFF),  # ret #-1: the whole datagram
    )
    code = ctypes.create_string_buffer(b''.join(struct.pack('HBBI', *i) for i in insns))
    _FILTER_KEEP.append(code)
    del _FILTER_KEEP[:-8]
    return struct.pack('HL', len(insns), ctypes.addressof(code))


_FILTER_KEEP: list[ctypes.Array] = []


class CanBusError(ValueError):
    """A CAN bus that cannot be opened as named (the message says why and what to try)."""


def parse_udp_channel(channel: str) -> tuple[str, int]:
    """``GROUP:PORT``, ``[GROUP6]:PORT``, ``GROUP`` or ``:PORT`` -> (multicast group, port)."""
    text = channel.strip()
    group, port = text, DEFAULT_UDP_PORT
    if text.startswith('['):
        end = text.find(']')
        if end < 0 or (text[end + 1:] and not text[end + 1:].startswith(':')):
            msg = f'udp_multicast channel {channel!r}: expected [IPv6 group]:port'
            raise CanBusError(msg)
        group, rest = text[1:end], text[end + 2:]
        port = _port(rest, channel) if rest else DEFAULT_UDP_PORT
    elif text.count(':') == 1:
        group, rest = text.split(':')
        group = group or DEFAULT_UDP_GROUP
        port = _port(rest, channel)
    try:
        address = ipaddress.ip_address(group)
    except ValueError:
        msg = (f'udp_multicast channel {channel!r}: {group!r} is no IP address '
               f'(expected GROUP:PORT, e.g. {DEFAULT_UDP_GROUP}:{DEFAULT_UDP_PORT})')
        raise CanBusError(msg) from None
    if not address.is_multicast:
        msg = f'udp_multicast channel {channel!r}: {group} is not a multicast address (224.0.0.0/4 or ff00::/8)'
        raise CanBusError(msg)
    return group, port


def _port(text: str, channel: str) -> int:
    try:
        port = int(text)
    except ValueError:
        port = -1
    if not 1 <= port <= 65535:
        msg = f'udp_multicast channel {channel!r}: port {text!r} is not in 1..65535'
        raise CanBusError(msg)
    return port


class HostMulticastBus(can.interfaces.udp_multicast.UdpMulticastBus):
    """python-can's ``udp_multicast`` bus kept on this host and without its own frames (module doc).

    Args:
        channel: the multicast group (IPv4 or IPv6).
        port: the UDP port every member binds.
    """

    def __init__(self, channel: str, port: int = DEFAULT_UDP_PORT, *, kernel_filter: bool = True,
                 **kwargs: Any) -> None:
        super().__init__(channel=channel, port=port, hop_limit=0, fd=False, **kwargs)
        self.channel_info = f'udp_multicast {channel}:{port}'
        mc = self._multicast
        sock: socket.socket = mc._socket
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER_BYTES)
        except OSError:
            pass  # the default buffer then
        v4 = mc.ip_version == 4
        try:  # only this group's datagrams, not every group joined on the host with this port
            if v4:
                sock.setsockopt(socket.IPPROTO_IP, _IP_MULTICAST_ALL, 0)
            else:
                sock.setsockopt(socket.IPPROTO_IPV6, _IPV6_MULTICAST_ALL, 0)
        except OSError:
            pass  # not Linux: the kernel filters by group already
        self._pending: OrderedDict[bytes, int] = OrderedDict()
        self._pending_lock = threading.Lock()
        self.echoes_dropped = 0  #: own frames received back and dropped here (without the kernel's filter)
        #: datagrams on the port that are no classic CAN frame (another program's, an FD frame), dropped
        self.foreign_datagrams = 0
        # the sending socket: its own source port, which the receiving socket's filter drops
        self._tx = socket.socket(socket.AF_INET if v4 else socket.AF_INET6, socket.SOCK_DGRAM)
        try:
            if v4:
                self._tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)
            else:
                self._tx.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_HOPS, 0)
            self._tx.bind(('' if v4 else '::', 0))
        except OSError:
            self._tx.close()
            super().shutdown()
            raise
        self._tx_destination = mc._send_destination
        self._tx_timeout: float | None = None
        self._sent = 0  # frames sent: their echoes are the kernel filter's drops (receive_drops)
        #: whether the kernel drops this bus's own frames (else :meth:`_is_echo` does)
        self.kernel_filter = False
        if kernel_filter:
            try:
                sock.setsockopt(socket.SOL_SOCKET, _SO_ATTACH_FILTER,
                                _drop_source_port_filter(self._tx.getsockname()[1]))
                self.kernel_filter = True
            except OSError:
                pass

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if msg.is_fd:
            msg_ = 'cannot send a CAN FD frame on this bus (classic CAN, as the EPOS4)'
            raise can.CanOperationError(msg_)
        data = pack_message(msg)
        if not self.kernel_filter:
            with self._pending_lock:
                self._pending[data] = self._pending.get(data, 0) + 1
                while len(self._pending) > MAX_PENDING_ECHOES:
                    self._pending.popitem(last=False)
        if timeout != self._tx_timeout:
            self._tx.settimeout(timeout)
            self._tx_timeout = timeout
        try:
            if self._tx.sendto(data, self._tx_destination) < len(data):
                raise can.CanTimeoutError()
            with self._pending_lock:  # sent from several threads (the driver's cycle, SDO)
                self._sent += 1
        except TimeoutError:
            raise can.CanTimeoutError() from None
        except OSError as exc:
            msg_ = 'failed to send via socket'
            raise can.CanOperationError(msg_) from exc

    def shutdown(self) -> None:
        try:
            self._tx.close()
        finally:
            super().shutdown()

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        # An own echo is skipped and the next datagram taken within the same timeout: returning
        # None for it would end a non-blocking ``recv(0)`` with frames still waiting behind it
        # (a reader that drains the bus once per cycle would fall behind by its own echoes).
        deadline = None if timeout is None else time.monotonic() + timeout
        remaining = timeout
        while True:
            result = self._multicast.recv(remaining)
            if not result:
                return None, False
            data, _, timestamp = result
            if self.kernel_filter or not self._is_echo(data):
                try:
                    frame = unpack_message(data, replace={'timestamp': timestamp}, check=True)
                except Exception:  # noqa: BLE001  # not a frame: another program's datagram to this port
                    frame = None
                if frame is not None and not frame.is_fd:
                    return frame, False
                self.foreign_datagrams += 1  # dropped, as a CAN controller drops a malformed frame
            if deadline is not None:
                remaining = max(0.0, deadline - time.monotonic())

    def receive_drops(self) -> int | None:
        """Frames the kernel dropped for the receiving socket since it was opened, its buffer full
        (frames this bus lost), from ``/proc/net/udp`` or ``udp6``; None where unknown. The kernel
        counts the datagrams the socket filter drops there too: this bus's own echoes, one per
        frame sent, are left out (an echo still on its way back can hide a loss for that long)."""
        sock: socket.socket = self._multicast._socket
        try:
            inode = str(os.fstat(sock.fileno()).st_ino)
        except OSError:
            return None
        table = '/proc/net/udp' if self._multicast.ip_version == 4 else '/proc/net/udp6'
        try:
            with open(table, encoding='ascii') as f:
                next(f, None)  # the header
                for line in f:
                    cols = line.split()
                    if len(cols) > 12 and cols[9] == inode:
                        return max(0, int(cols[12]) - (self._sent if self.kernel_filter else 0))
        except (OSError, ValueError):
            return None
        return None

    def _is_echo(self, data: bytes) -> bool:
        """Whether ``data`` is the echo of a frame this bus sent (then forgotten once)."""
        with self._pending_lock:
            n = self._pending.get(data)
            if n is None:
                return False
            if n > 1:
                self._pending[data] = n - 1
            else:
                del self._pending[data]
            self.echoes_dropped += 1
            return True


def bus_counters(bus: Any) -> dict[str, int]:
    """The loss counters of ``bus`` or of the bus it wraps (an attribute ``bus`` or ``_bus``, a few
    levels down) for ``/diagnostics``: for a :class:`HostMulticastBus`, ``can_receive_drops`` (frames
    the kernel dropped, the receive buffer full) where known and ``can_foreign_datagrams``; empty for
    other buses."""
    for _ in range(4):
        if isinstance(bus, HostMulticastBus):
            out = {'can_foreign_datagrams': bus.foreign_datagrams}
            drops = bus.receive_drops()
            if drops is not None:
                out['can_receive_drops'] = drops
            return out
        bus = getattr(bus, 'bus', None) or getattr(bus, '_bus', None)
        if bus is None:
            break
    return {}


def open_can_bus(interface: str, channel: str, *, bitrate: int | None = None) -> can.BusABC:
    """Open the bus ``interface``/``channel`` name (module doc); CanBusError says why not.

    ``bitrate`` is for SocketCAN's hint only: its bit rate is set with ``ip link``.
    """
    if interface not in INTERFACES:
        msg = f'interface {interface!r}: one of {", ".join(INTERFACES)}'
        raise CanBusError(msg)
    try:
        if interface == 'udp_multicast':
            group, port = parse_udp_channel(channel)
            return HostMulticastBus(group, port)
        return can.Bus(interface=interface, channel=channel)
    except CanBusError:
        raise
    except (OSError, can.CanError, ValueError, ImportError) as exc:
        hint = {
            'socketcan': f' (is it up? sudo ip link set {channel} up type can bitrate {bitrate or 1000000}; '
                         'for a virtual one: sudo ip link add dev vcan0 type vcan && sudo ip link set vcan0 up)',
            'remote': ' (is sam-can-hub running? it prints the URL to use)',
        }.get(interface, '')
        msg = f'cannot open CAN {interface} channel {channel!r}: {exc}{hint}'
        raise CanBusError(msg) from exc
