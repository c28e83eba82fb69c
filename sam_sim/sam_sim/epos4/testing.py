"""Test helpers: a plain-``canopen`` master and a frame recorder for exercising the emulated drives.

Not a driver: everything here is the canopen library's own API (``RemoteNode``, SDO, PDO
maps, ``SyncProducer``), so tests of the emulator do not depend on ``sam_winch_driver``.
"""

from __future__ import annotations

import struct
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from types import TracebackType
from typing import Self

import can
import canopen

from . import od


@dataclass(frozen=True)
class Frame:
    """One received CAN frame."""

    t: float  #: reception time, ``time.monotonic`` [s]
    cob_id: int
    data: bytes


class FrameRecorder(can.Listener):
    """Records every frame a network receives; lets tests wait for one with a timeout."""

    def __init__(self) -> None:
        self.frames: list[Frame] = []
        self._counts: dict[int, int] = {}
        self._last: dict[int, Frame] = {}
        self._cond = threading.Condition()

    def on_message_received(self, msg: can.Message) -> None:
        if msg.is_error_frame or msg.is_remote_frame:
            return
        frame = Frame(time.monotonic(), msg.arbitration_id, bytes(msg.data))
        with self._cond:
            self.frames.append(frame)
            self._counts[frame.cob_id] = self._counts.get(frame.cob_id, 0) + 1
            self._last[frame.cob_id] = frame
            self._cond.notify_all()

    def clear(self) -> None:
        with self._cond:
            self.frames.clear()
            self._counts.clear()
            self._last.clear()

    def of(self, cob_id: int) -> list[Frame]:
        with self._cond:
            return [f for f in self.frames if f.cob_id == cob_id]

    def count(self, cob_id: int) -> int:
        return self._counts.get(cob_id, 0)

    def last(self, cob_id: int) -> Frame | None:
        return self._last.get(cob_id)

    def wait_for(self, predicate: Callable[[Frame], bool], timeout: float, *, after: int = 0) -> Frame:
        """First frame (from index ``after``) matching ``predicate``; TimeoutError if none in time."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                for f in self.frames[after:]:
                    if predicate(f):
                        return f
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    msg = f'no matching frame within {timeout} s ({len(self.frames)} frames seen)'
                    raise TimeoutError(msg)
                self._cond.wait(remaining)

    def wait_count(self, cob_id: int, n: int, timeout: float) -> list[Frame]:
        """Wait until at least ``n`` frames with ``cob_id`` were recorded; return them."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                have = self._counts.get(cob_id, 0)
                if have >= n:
                    return [f for f in self.frames if f.cob_id == cob_id]
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    msg = f'{have} of {n} frames 0x{cob_id:03X} within {timeout} s'
                    raise TimeoutError(msg)
                self._cond.wait(remaining)

    def wait_n(self, cob_id: int, n: int, timeout: float) -> None:
        """Like :meth:`wait_count` without building the list (hot loops)."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while self._counts.get(cob_id, 0) < n:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    msg = f'{self._counts.get(cob_id, 0)} of {n} frames 0x{cob_id:03X} within {timeout} s'
                    raise TimeoutError(msg)
                self._cond.wait(remaining)

    def stop(self) -> None:
        """can.Listener API."""


class TestMaster:
    """A canopen master (``RemoteNode`` per drive from the same EDS) on its own bus.

    Args:
        channel: python-can channel (``virtual`` interface unless ``interface`` is given).
        node_ids: the drives to add as ``RemoteNode``.
    """

    __test__ = False  # not a pytest test class

    SDO_TIMEOUT = 1.0  #: [s] short enough for tests of a silent drive, long enough on a loaded machine

    def __init__(self, channel: str, node_ids: Iterable[int] = (1, 2, 3), *, interface: str = 'virtual') -> None:
        self.network = canopen.Network()
        self.network.NOTIFIER_CYCLE = 0.05  # fast disconnect in tests
        self.recorder = FrameRecorder()
        self.network.listeners.append(self.recorder)
        self.network.connect(interface=interface, channel=channel)
        self.nodes: dict[int, canopen.RemoteNode] = {}
        for node_id in node_ids:
            node = self.network.add_node(node_id, od.load_object_dictionary(node_id))
            node.sdo.RESPONSE_TIMEOUT = self.SDO_TIMEOUT
            node.sdo.MAX_RETRIES = 1  # canopen counts attempts: 1 = no retry
            self.nodes[node_id] = node

    def __getitem__(self, node_id: int) -> canopen.RemoteNode:
        return self.nodes[node_id]

    def configure_csp(self, node_id: int, *, tpdo_trans_type: int = 1, tpdo2_trans_type: int | None = 10) -> None:
        """Map RPDO1 = controlword + target (sync), TPDO1 = statusword + position (every
        ``tpdo_trans_type``-th SYNC), TPDO2 = current + digital inputs (or disabled); others off;
        0x6060 = 8. Plain canopen PDO API (SDO writes under the hood)."""
        n = self.nodes[node_id]
        n.rpdo.read()
        n.tpdo.read()
        r1 = n.rpdo[1]
        r1.clear()
        r1.add_variable(od.CONTROLWORD)
        r1.add_variable(od.TARGET_POSITION)
        r1.trans_type = 1
        r1.enabled = True
        t1 = n.tpdo[1]
        t1.clear()
        t1.add_variable(od.STATUSWORD)
        t1.add_variable(od.POSITION_ACTUAL)
        t1.trans_type = tpdo_trans_type
        t1.enabled = True
        t2 = n.tpdo[2]
        t2.clear()
        if tpdo2_trans_type is not None:
            t2.add_variable(od.CURRENT_ACTUAL_VALUES, 2)
            t2.add_variable(od.DIGITAL_INPUTS)
            t2.trans_type = tpdo2_trans_type
            t2.enabled = True
        else:
            t2.enabled = False
        for k in (2, 3, 4):
            n.rpdo[k].enabled = False
        for k in (3, 4):
            n.tpdo[k].enabled = False
        n.rpdo.save()
        n.tpdo.save()
        n.sdo[od.MODES_OF_OPERATION].raw = od.MODE_CSP

    def send_rpdo(self, node_id: int, controlword: int, target: int) -> None:
        r1 = self.nodes[node_id].rpdo[1]
        r1['Controlword'].raw = controlword
        r1['Target position'].raw = target
        r1.transmit()

    def sync(self) -> None:
        self.network.sync.transmit()

    def round_trip(self, node_id: int) -> None:
        """An SDO exchange with ``node_id``: every frame sent to it before has been handled, and
        every frame it sent before answering has been received."""
        self.nodes[node_id].sdo.upload(od.STATUSWORD, 0)

    def cycle(self, targets: dict[int, int], advance: Callable[[float], None], *, controlword: int = 0x0F,
              dt: float = 1e-3, timeout: float = 2.0) -> None:
        """One CSP control cycle in lockstep: RPDO1 (controlword, target) to each node, SYNC,
        wait for every node's TPDO1 answer (so the SYNC was handled), then ``advance(dt)``.

        Needs :meth:`configure_csp` with TPDO1 type 1 and the nodes OPERATIONAL.
        """
        expect = {}
        for node_id, target in targets.items():
            self.send_rpdo(node_id, controlword, target)
            expect[node_id] = self.recorder.count(0x180 + node_id) + 1
        self.sync()
        for node_id, n in expect.items():
            self.recorder.wait_n(0x180 + node_id, n, timeout)
        advance(dt)

    def tpdo1(self, node_id: int) -> tuple[int, int]:
        """(statusword, position actual) of the last TPDO1 of ``node_id`` (``configure_csp`` mapping)."""
        frame = self.recorder.last(0x180 + node_id)
        if frame is None:
            msg = f'no TPDO1 from node {node_id} yet'
            raise LookupError(msg)
        sw, pos = struct.unpack_from('<Hi', frame.data)
        return sw, pos

    def close(self) -> None:
        self.network.disconnect()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()
