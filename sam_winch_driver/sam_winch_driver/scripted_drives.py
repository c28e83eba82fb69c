"""Scripted CANopen drives for the driver's frame-level tests (no canopen on this side).

:class:`ScriptedDrives` sits on a ``can.Bus(interface='virtual')`` peer and answers the master
with hand-built frames, the way canopen's own tests script a node: NMT boot-up, expedited SDO
(with scripted abort codes or silence per object), heartbeats, a minimal CiA 402 state machine
driven by the RPDO controlword, TPDO1/TPDO2 after SYNC, and EMCY frames on demand. Because it
is written from the CiA 301/402 frame layouts directly, it checks the driver's framing
independently of canopen's encoders.
"""

from __future__ import annotations

import struct
import threading
from dataclasses import dataclass, field
from typing import Self

import can

# Sizes [bytes] of the objects the scripted drive serves (anything else: abort "object does not exist").
SIZES: dict[tuple[int, int], int] = {
    (0x1000, 0): 4, (0x1001, 0): 1, (0x1005, 0): 4, (0x1016, 1): 4, (0x1017, 0): 2,
    (0x603F, 0): 2, (0x6040, 0): 2, (0x6041, 0): 2, (0x605A, 0): 2, (0x6060, 0): 1, (0x6061, 0): 1,
    (0x6064, 0): 4, (0x6065, 0): 4, (0x607A, 0): 4, (0x60C2, 1): 1, (0x60C2, 2): 1, (0x60FD, 0): 4,
    (0x30D1, 2): 4,
}
for _n in range(4):
    for _base in (0x1400, 0x1800):
        SIZES[(_base + _n, 1)] = 4
        SIZES[(_base + _n, 2)] = 1
    for _base in (0x1600, 0x1A00):
        SIZES[(_base + _n, 0)] = 1
        for _s in range(1, 9):
            SIZES[(_base + _n, _s)] = 4

SW = {'SWITCH ON DISABLED': 0x0240, 'READY TO SWITCH ON': 0x0221, 'SWITCHED ON': 0x0223,
      'OPERATION ENABLED': 0x0237, 'QUICK STOP ACTIVE': 0x0217, 'FAULT': 0x0208}


@dataclass
class ScriptedNode:
    node_id: int
    values: dict[tuple[int, int], int] = field(default_factory=dict)
    aborts: dict[tuple[int, int], int] = field(default_factory=dict)  #: object -> abort code
    silent_sdo: set[tuple[int, int]] = field(default_factory=set)  #: objects that get no answer
    silent: bool = False  #: answers nothing at all (not even boot-up)
    heartbeat: bool = True
    tpdo: bool = True  #: answers SYNC with its TPDOs
    nmt: int = 0  #: 0 boot, 127 pre-op, 5 operational
    state: str = 'SWITCH ON DISABLED'
    controlword: int = 0
    target: int = 0
    position: int = 1000
    digital_inputs: int = 0
    current_ma: int = 0
    writes: list[tuple[int, int, int]] = field(default_factory=list)  #: every SDO download (index, sub, value)
    controlwords: list[int] = field(default_factory=list)  #: every RPDO controlword
    fault_code: int = 0
    mode_display_follows: bool = True  #: 0x6061 mirrors 0x6060 (False: stays 0, a broken drive)

    def __post_init__(self) -> None:
        self.values.setdefault((0x1000, 0), 0x00020192)
        self.values.setdefault((0x6061, 0), 0)


class ScriptedDrives:
    """A virtual-bus peer that plays the drives ``node_ids`` (context manager)."""

    HEARTBEAT_PERIOD = 0.05  # [s] regardless of 0x1017: what the master sees is what matters here

    def __init__(self, channel: str, node_ids: tuple[int, ...] = (1, 2, 3)) -> None:
        self.bus = can.Bus(interface='virtual', channel=channel)
        self.nodes = {i: ScriptedNode(i) for i in node_ids}
        self.frames: list[can.Message] = []  #: everything the master sent
        self.sync_count = 0
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._rx = threading.Thread(target=self._receive, daemon=True)
        self._hb = threading.Thread(target=self._heartbeats, daemon=True)

    def __enter__(self) -> Self:
        self._rx.start()
        self._hb.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._rx.join(2)
        self._hb.join(2)
        self.bus.shutdown()

    # ---------------------------------------------------------------- helpers for tests
    def send(self, can_id: int, data: bytes) -> None:
        self.bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))

    def emcy(self, node_id: int, code: int, register: int = 0x01) -> None:
        self.send(0x80 + node_id, struct.pack('<HB5s', code, register, b''))

    def fault(self, node_id: int, code: int) -> None:
        """Drive goes to FAULT with an EMCY, as an EPOS4 does on e.g. a following error."""
        n = self.nodes[node_id]
        with self._lock:
            n.state = 'FAULT'
            n.fault_code = code
        self.emcy(node_id, code)

    def sdo_writes(self, node_id: int) -> dict[tuple[int, int], int]:
        return {(i, s): v for i, s, v in self.nodes[node_id].writes}

    # ---------------------------------------------------------------- threads
    def _heartbeats(self) -> None:
        while not self._stop.wait(self.HEARTBEAT_PERIOD):
            for n in self.nodes.values():
                if n.heartbeat and not n.silent and n.nmt != 0:
                    self.send(0x700 + n.node_id, bytes([n.nmt]))

    def _receive(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(0.05)
            if msg is None:
                continue
            self.frames.append(msg)
            try:
                self._handle(msg)
            except Exception as exc:  # noqa: BLE001 - a broken script must show up, not hang the test
                print('scripted drive error:', repr(exc))

    def _handle(self, msg: can.Message) -> None:
        cid, data = msg.arbitration_id, bytes(msg.data)
        if cid == 0x000:
            cmd, target = data[0], data[1]
            for n in self.nodes.values():
                if target in (0, n.node_id) and not n.silent:
                    self._nmt(n, cmd)
        elif cid == 0x080:
            self.sync_count += 1
            for n in self.nodes.values():
                if n.nmt == 5 and not n.silent:
                    self._sync(n)
        elif 0x600 < cid <= 0x67F:
            n = self.nodes.get(cid - 0x600)
            if n is not None and not n.silent:
                self._sdo(n, data)
        elif 0x200 < cid <= 0x27F:
            n = self.nodes.get(cid - 0x200)
            if n is not None and n.nmt == 5 and not n.silent:
                n.controlword, n.target = struct.unpack('<Hi', data)
                n.controlwords.append(n.controlword)

    def _nmt(self, n: ScriptedNode, cmd: int) -> None:
        if cmd in (0x81, 0x82):
            n.nmt = 127
            self.send(0x700 + n.node_id, b'\x00')  # boot-up
        elif cmd == 0x01:
            n.nmt = 5
            self.send(0x700 + n.node_id, b'\x05')
        elif cmd == 0x80:
            n.nmt = 127
        elif cmd == 0x02:
            n.nmt = 4

    def _sdo(self, n: ScriptedNode, data: bytes) -> None:
        ccs = data[0] >> 5
        if ccs == 4:
            return  # a client abort (canopen sends it after a timeout) is never answered
        index, sub = struct.unpack_from('<HB', data, 1)
        key = (index, sub)
        if key in n.silent_sdo:
            return
        head = data[1:4]
        if key in n.aborts or key not in SIZES:
            code = n.aborts.get(key, 0x06020000)
            self.send(0x580 + n.node_id, bytes([0x80]) + head + struct.pack('<I', code))
            return
        size = SIZES[key]
        if ccs == 1:  # initiate download, expedited
            value = int.from_bytes(data[4:4 + size], 'little', signed=False)
            n.values[key] = value
            n.writes.append((index, sub, value))
            if key == (0x6060, 0) and n.mode_display_follows:
                n.values[(0x6061, 0)] = value
            self.send(0x580 + n.node_id, bytes([0x60]) + head + b'\x00' * 4)
        elif ccs == 2:  # initiate upload
            if key == (0x6064, 0):
                value = n.position & 0xFFFFFFFF
            elif key == (0x6041, 0):
                value = SW[n.state]
            else:
                value = n.values.get(key, 0)
            cs = 0x43 | ((4 - size) << 2)
            self.send(0x580 + n.node_id, bytes([cs]) + head + value.to_bytes(4, 'little'))

    def _sync(self, n: ScriptedNode) -> None:
        if not n.tpdo:
            return
        with self._lock:
            cw, s = n.controlword, n.state
            # Minimal CiA 402 device control (transitions 2, 3, 4, 7, 8, 9, 11, 12, 15).
            if s == 'FAULT':
                if cw & 0x80:
                    s = 'SWITCH ON DISABLED'
                    n.fault_code = 0
            elif cw & 0x02 == 0:  # disable voltage
                s = 'SWITCH ON DISABLED'
            elif cw & 0x04 == 0:  # quick stop
                s = 'QUICK STOP ACTIVE' if s in ('OPERATION ENABLED', 'QUICK STOP ACTIVE') else 'SWITCH ON DISABLED'
            elif cw & 0x0F == 0x06:
                s = 'READY TO SWITCH ON' if s != 'QUICK STOP ACTIVE' else s
            elif cw & 0x0F == 0x07 and s in ('READY TO SWITCH ON', 'OPERATION ENABLED'):
                s = 'SWITCHED ON'
            elif cw & 0x0F == 0x0F and s in ('SWITCHED ON', 'OPERATION ENABLED'):
                s = 'OPERATION ENABLED'
            n.state = s
            if s == 'OPERATION ENABLED':
                n.position = n.target  # an ideal CSP drive
        self.send(0x180 + n.node_id, struct.pack('<Hi', SW[n.state], n.position))
        divider = n.values.get((0x1801, 2), 0)
        if 1 <= divider <= 240 and self.sync_count % divider == 0:
            self.send(0x280 + n.node_id, struct.pack('<iI', n.current_ma, n.digital_inputs))

