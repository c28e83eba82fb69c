"""The driver's receive path (``FrameDispatch``): TPDOs decoded from the frame, the rest to canopen.

The driver decodes its TPDOs straight from the frame instead of through canopen's
``PdoMap.on_message``. These tests pin that the result is the same as canopen's own decoding of
the same frames (a subscribed ``PdoMap`` with the same layout), that bad frames neither stop
reception nor change the drive image, that every other frame still reaches canopen (heartbeat,
EMCY), and that a drive whose TPDOs stop is still detected by the PDO watchdog.
"""

from __future__ import annotations

import random
import struct
import time
import uuid
from collections.abc import Iterator

import can
import canopen
import pytest
from sam_node.testing import wait_for
from sam_winch_driver.cia402 import decode_state
from sam_winch_driver.config import DriverConfig
from sam_winch_driver.dispatch import FrameDispatch
from sam_winch_driver.driver import WinchDriver
from sam_winch_driver.status import Mode

from sam_winch_driver import objects as obj
from sam_winch_driver import pdo

from sam_winch_driver.scripted_drives import ScriptedDrives

pytestmark = pytest.mark.timeout(60)


class FakeClock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


@pytest.fixture
def channel() -> str:
    return f'dispatch-{uuid.uuid4().hex[:8]}'


@pytest.fixture
def drives(channel: str) -> Iterator[ScriptedDrives]:
    with ScriptedDrives(channel) as sd:
        yield sd


@pytest.fixture
def clock() -> FakeClock:
    return FakeClock()


@pytest.fixture
def driver(channel: str, drives: ScriptedDrives, clock: FakeClock) -> Iterator[WinchDriver]:
    """A started driver without its cycle thread: no SYNC, so no TPDO but the ones a test feeds."""
    d = WinchDriver(DriverConfig.from_sam_config(), can.Bus(interface='virtual', channel=channel), clock=clock,
                    own_bus=True)
    d.start(thread=False)
    try:
        yield d
    finally:
        d.stop()


def canopen_maps(node_id: int) -> tuple[canopen.Network, canopen.pdo.base.PdoMap, canopen.pdo.base.PdoMap]:
    """canopen's own reception of the same TPDO layouts (subscribed PdoMaps on a bus-less network)."""
    net = canopen.Network()
    node = canopen.RemoteNode(node_id, obj.master_object_dictionary(node_id))
    net.add_node(node)
    t1 = pdo.install_local_map(node, pdo.tpdo1(), tpdo=True)
    t2 = pdo.install_local_map(node, pdo.tpdo2(10), tpdo=True)
    return net, t1, t2


def frame(cob_id: int, data: bytes, **kw: object) -> can.Message:
    return can.Message(arbitration_id=cob_id, data=data, is_extended_id=False, **kw)  # type: ignore[arg-type]


def test_the_dispatch_replaces_canopens_listener(driver: WinchDriver) -> None:
    assert driver.network is not None and driver.network.listeners == [driver.dispatch]
    assert isinstance(driver.dispatch, FrameDispatch)
    # only the cyclic TPDOs take the fast path; their canopen maps are not subscribed (no double decode)
    assert sorted(driver.dispatch.handlers) == [0x181, 0x182, 0x183, 0x281, 0x282, 0x283]
    assert not set(driver.dispatch.handlers) & set(driver.network.subscribers)


def test_tpdo_payloads_decode_as_canopens_pdo_maps_do(driver: WinchDriver) -> None:
    rnd = random.Random(4)
    extremes = [(0xFFFF, -(2 ** 31)), (0x0000, 2 ** 31 - 1), (0x8237, -1), (0x0208, 0)]
    for node_id, d in zip((1, 2, 3), driver.drives, strict=True):
        net, t1, t2 = canopen_maps(node_id)
        cases = extremes + [(rnd.randrange(0x10000), rnd.randrange(-(2 ** 31), 2 ** 31)) for _ in range(200)]
        for sw, pos in cases:
            data = struct.pack('<Hi', sw, pos)
            msg = frame(0x180 + node_id, data)
            driver.dispatch(msg)  # as the notifier calls it
            net.notify(msg.arbitration_id, bytearray(data), msg.timestamp)
            theirs = tuple(v.raw for v in t1.map)
            assert (d.statusword, d.position) == theirs == (sw, pos)
            assert d.state is decode_state(sw)
        cases2 = [(-(2 ** 31), 0xFFFFFFFF), (2 ** 31 - 1, 0)] + [
            (rnd.randrange(-(2 ** 31), 2 ** 31), rnd.randrange(2 ** 32)) for _ in range(200)]
        for current, di in cases2:
            data = struct.pack('<iI', current, di)
            driver.dispatch(frame(0x280 + node_id, data))
            net.notify(0x280 + node_id, bytearray(data), 0.0)
            assert (d.current_raw, d.digital_inputs) == tuple(v.raw for v in t2.map) == (current, di)
            assert d.limit_negative == bool(di & obj.DI_NEGATIVE_LIMIT)
            assert d.limit_positive == bool(di & obj.DI_POSITIVE_LIMIT)
    # each handled frame is counted once, on its drive only
    assert [d.tpdo1_count for d in driver.drives] == [len(extremes) + 200] * 3
    assert [d.tpdo2_count for d in driver.drives] == [202] * 3


def test_a_tpdo1_stamps_its_reception_on_the_driver_clock(driver: WinchDriver, clock: FakeClock) -> None:
    clock.t = 2000.5
    driver.dispatch(frame(0x182, struct.pack('<Hi', 0x0237, 42)))
    assert driver.drives[1].tpdo1_time == 2000.5
    assert driver.drives[0].tpdo1_time < 2000.5 and driver.drives[2].tpdo1_time < 2000.5


def test_malformed_tpdos_are_counted_and_reception_goes_on(driver: WinchDriver) -> None:
    d = driver.drives[0]
    driver.dispatch(frame(0x181, struct.pack('<Hi', 0x0221, 777)))
    before = (d.statusword, d.position, d.tpdo1_count, d.tpdo1_time)
    driver.dispatch(frame(0x181, b'\x37\x02'))  # too short: rejected, image unchanged
    driver.dispatch(frame(0x281, b'\x01'))
    assert driver.dispatch.errors == 2
    assert (d.statusword, d.position, d.tpdo1_count, d.tpdo1_time) == before and d.tpdo2_count == 0
    # a remote request or an extended frame with a TPDO's id is not a TPDO: to canopen, no decode
    driver.dispatch(frame(0x181, b'', is_remote_frame=True, dlc=6))
    driver.dispatch(can.Message(arbitration_id=0x181, data=struct.pack('<Hi', 0x0237, 5), is_extended_id=True))
    assert driver.dispatch.errors == 2 and d.position == 777
    driver.dispatch(frame(0x181, struct.pack('<Hi', 0x0237, -5)))
    assert d.position == -5 and d.tpdo1_count == before[2] + 1


def test_heartbeat_and_emcy_frames_still_reach_canopen(driver: WinchDriver, clock: FakeClock) -> None:
    d = driver.drives[2]
    clock.t = 3000.0
    driver.dispatch(frame(0x703, b'\x7f'))  # PRE-OPERATIONAL
    assert d.heartbeat.state == 127 and d.heartbeat.last == 3000.0
    assert d.node.nmt.state == 'PRE-OPERATIONAL'  # canopen's own NMT image is fed too
    driver.dispatch(frame(0x83, struct.pack('<HB5s', 0x2310, 0x03, b'\x00' * 5)))
    assert d.error_code == 0x2310 and d.emcy_log[-1].code == 0x2310
    assert d.node.emcy.active and d.node.emcy.active[-1].code == 0x2310


def test_frames_on_the_bus_take_the_same_path(channel: str, driver: WinchDriver, drives: ScriptedDrives) -> None:
    drives.send(0x183, struct.pack('<Hi', 0x0237, -424242))
    drives.send(0x283, struct.pack('<iI', -1500, obj.DI_POSITIVE_LIMIT))
    d = driver.drives[2]
    wait_for(lambda: d.tpdo1_count == 1 and d.tpdo2_count == 1, 2, message='TPDOs through the notifier thread')
    assert (d.statusword, d.position, d.current_raw, d.limit_positive) == (0x0237, -424242, -1500, True)


def test_a_drive_whose_tpdos_stop_is_detected_by_the_watchdog(driver: WinchDriver, drives: ScriptedDrives,
                                                              clock: FakeClock) -> None:
    """Cycles on a fake clock; drive 3 keeps its heartbeat but stops answering SYNC with TPDOs."""
    drives.nodes[3].tpdo = False
    timeout = driver.config.heartbeat_timeout_s
    dt = 0.05
    counts = [d.tpdo1_count for d in driver.drives]
    for k in range(int(timeout / dt) - 1):  # still within the timeout: no fault
        n_sync = drives.sync_count
        clock.t += dt
        driver.cycle(clock.t)
        wait_for(lambda n=n_sync: drives.sync_count > n, 2, message='SYNC answered')
        time.sleep(0.005)
        assert driver.mode is not Mode.FAULTED, f'cycle {k}: {driver.status().message}'
    wait_for(lambda: driver.drives[1].tpdo1_count > counts[1] + 3, 2, message='TPDOs of drives 1 and 2')
    assert driver.drives[2].tpdo1_count == counts[2]
    for _ in range(10):
        clock.t += dt
        driver.cycle(clock.t)
        if driver.mode is Mode.FAULTED:
            break
        time.sleep(0.005)
    st = driver.status()
    assert driver.mode is Mode.FAULTED
    assert 'winch_3 (node 3): no TPDO1' in st.message and 'heartbeat is fine' in st.message
    assert 'winch_1' not in st.message.split('->')[0] and 'winch_2' not in st.message.split('->')[0]


# ---------------------------------------------------------------- reception in the cycle thread
def running_driver(channel: str, **overrides: object) -> WinchDriver:
    d = WinchDriver(DriverConfig.from_sam_config(**overrides), can.Bus(interface='virtual', channel=channel),
                    own_bus=True)
    d.start()
    return d


def test_the_cycle_thread_is_the_only_reader_while_it_runs(channel: str, drives: ScriptedDrives) -> None:
    d = running_driver(channel)
    try:
        assert d.network is not None and d.network.notifier is None  # canopen's notifier handed over
        drives.nodes[1].position = 31337
        wait_for(lambda: d.drives[0].position == 31337, 2, message='TPDO1 received by the cycle thread')
        ages = [dr.heartbeat.age(time.monotonic()) for dr in d.drives]
        assert max(ages) < 3 * drives.HEARTBEAT_PERIOD  # heartbeats go on arriving
    finally:
        d.stop()
    assert d.network is None


def test_sdo_answers_wait_at_most_a_poll_step_at_a_slow_sync_rate(channel: str, drives: ScriptedDrives) -> None:
    """0.2 s SYNC: the cycle thread sleeps in steps of RECEIVE_POLL_S and takes in frames after each."""
    from sam_winch_driver.sdo import SdoConfigurator

    d = running_driver(channel, sync_period_s=0.2, command_timeout_s=0.5, heartbeat_timeout_s=1.0)
    try:
        sdo = SdoConfigurator(d.drives[1].node)
        times = []
        for _ in range(10):
            t0 = time.monotonic()
            assert sdo.read(obj.DEVICE_TYPE) == 0x00020192
            times.append(time.monotonic() - t0)
        # a whole SYNC period (0.2 s) per answer would be the cost of draining only at the slot
        assert sorted(times)[5] < 10 * WinchDriver.RECEIVE_POLL_S, times
    finally:
        d.stop()


def test_reception_goes_back_to_canopens_notifier_when_the_cycle_thread_stops(channel: str,
                                                                               drives: ScriptedDrives) -> None:
    from sam_winch_driver.sdo import SdoConfigurator

    d = running_driver(channel)
    try:
        d._stop.set()  # as a caller taking over the cycle (lock-step) would
        d._thread.join(2.0)  # type: ignore[union-attr]
        assert d.network is not None and d.network.notifier is not None
        assert SdoConfigurator(d.drives[0].node).read(obj.DEVICE_TYPE) == 0x00020192
        d._thread = None
    finally:
        d.stop()  # clean release by SDO, through the notifier
    assert [n.values[(0x1016, 1)] for n in drives.nodes.values()] == [0, 0, 0]


def test_a_failing_bus_recv_does_not_stop_the_sync(channel: str, drives: ScriptedDrives) -> None:
    bus = can.Bus(interface='virtual', channel=channel)
    real_recv, failing = bus.recv, [False]
    calls = [0]

    def recv(timeout: float | None = None) -> can.Message | None:
        calls[0] += 1
        if failing[0] and calls[0] % 7 == 0:
            msg = 'bus error (test)'
            raise can.CanOperationError(msg)
        return real_recv(timeout)

    bus.recv = recv  # type: ignore[method-assign]
    d = WinchDriver(DriverConfig.from_sam_config(), bus, own_bus=True)
    d.start()
    try:
        failing[0] = True
        n_sync = drives.sync_count
        wait_for(lambda: d.receive_errors >= 20, 5, message='receive errors')
        assert drives.sync_count > n_sync + 20 and d.mode is Mode.DISABLED  # SYNCs go on, no fault
        position = d.drives[0].tpdo1_count
        wait_for(lambda: d.drives[0].tpdo1_count > position + 20, 2, message='reception goes on')
    finally:
        failing[0] = False
        d.stop()
