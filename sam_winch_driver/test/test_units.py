"""Pure unit tests: bus-load arithmetic, 0x60C2 encoding, CiA 402 decoding, EMCY names, config checks."""

from __future__ import annotations

import copy
import math
import struct
import uuid

import can
import canopen
import pytest
from canopen.objectdictionary.eds import import_eds
from sam_winch_driver.busload import cyclic_bus_load, frame_bits
from sam_winch_driver.cia402 import (
    CW_DISABLE_VOLTAGE,
    CW_ENABLE_OPERATION,
    CW_QUICK_STOP,
    CW_SHUTDOWN,
    CW_SWITCH_ON,
    DriveState,
    controlword_quick_stop,
    controlword_towards_enabled,
    decode_state,
)
from sam_winch_driver.config import DriverConfig, bus_load_of
from sam_winch_driver.cycle import CyclicFrame
from sam_winch_driver.emcy import error_name
from sam_winch_driver.errors import (
    BusLoadError,
    ConfigurationError,
    SdoConfigError,
    abort_meaning,
)

from sam_winch_driver import objects as obj
from sam_winch_driver import pdo


def test_frame_bits_match_the_design_formula() -> None:
    # 8n + 47 + floor((34 + 8n - 1) / 4): SYNC (0 B) 55, 6-byte PDO 115, 8-byte PDO 135.
    assert [frame_bits(n) for n in (0, 1, 6, 8)] == [55, 65, 115, 135]
    with pytest.raises(ValueError):
        frame_bits(9)


def test_design_example_sync_plus_three_rpdo_and_tpdo_is_745_bits() -> None:
    load = cyclic_bus_load(bitrate=1_000_000, n_drives=3, sync_period_s=1e-3, rpdo_bytes=6, tpdo_bytes=(6,),
                           tpdo_dividers=(1,), heartbeat_period_s=math.inf)
    assert load.bits_per_s * 1e-3 == pytest.approx(745.0)
    assert load.load == pytest.approx(0.745)


def test_default_mapping_fits_the_budget_at_1khz_and_not_at_2khz() -> None:
    cfg = DriverConfig.from_sam_config()
    l1k = bus_load_of(cfg)
    # 745 bits per cycle + TPDO2 (3 x 135 bits every 10th cycle) + 4 heartbeats (65 bits) per 100 ms.
    expected = (745 + 3 * 135 / 10) / 1e-3 + 4 * 65 / 0.1
    assert l1k.bits_per_s == pytest.approx(expected)
    assert l1k.load < cfg.max_bus_load
    l500 = bus_load_of(DriverConfig.from_sam_config(sync_period_s=2e-3))
    assert l500.load == pytest.approx(((745 + 40.5) / 2e-3 + 2600) / 1e6)
    assert bus_load_of(DriverConfig.from_sam_config(sync_period_s=5e-4)).load > 1.0
    assert 'TPDO2' in l1k.describe() and 'SYNC' in l1k.describe()


def test_bus_load_error_says_why() -> None:
    err = BusLoadError(1.49, 0.8, 'SYNC: ...')
    assert '149.0 %' in str(err) and '80.0 %' in str(err) and 'sync_period_s' in str(err)


@pytest.mark.parametrize(('period', 'encoded'), [(1e-3, (1, -3)), (2e-3, (2, -3)), (5e-4, (5, -4)),
                                                   (0.01, (10, -3)), (2.5e-4, (25, -5))])
def test_interpolation_period_encoding(period: float, encoded: tuple[int, int]) -> None:
    value, index = obj.interpolation_period(period)
    assert (value, index) == encoded
    assert value * 10.0 ** index == pytest.approx(period)


def test_interpolation_period_without_encoding_is_refused() -> None:
    with pytest.raises(ValueError, match='no 0x60C2 encoding'):
        obj.interpolation_period(1e-3 / 3)
    with pytest.raises(ConfigurationError, match='sync_period_s'):
        DriverConfig(sync_period_s=1e-3 / 3).validate()


@pytest.mark.parametrize(('sw', 'state'), [
    (0x0000, DriveState.NOT_READY_TO_SWITCH_ON), (0x0240, DriveState.SWITCH_ON_DISABLED),
    (0x0221, DriveState.READY_TO_SWITCH_ON), (0x0233, DriveState.SWITCHED_ON),
    (0x1637, DriveState.OPERATION_ENABLED), (0x0217, DriveState.QUICK_STOP_ACTIVE),
    (0x021F, DriveState.FAULT_REACTION_ACTIVE), (0x0208, DriveState.FAULT), (0x0218, DriveState.FAULT)])
def test_statusword_decoding(sw: int, state: DriveState) -> None:
    assert decode_state(sw) is state


def test_enable_path_from_every_state_reaches_operation_enabled() -> None:
    # Apply the CiA 402 transition each controlword triggers (device control, CiA 402 Table 27).
    def transit(state: DriveState, cw: int) -> DriveState:
        table = {(DriveState.SWITCH_ON_DISABLED, CW_SHUTDOWN): DriveState.READY_TO_SWITCH_ON,
                 (DriveState.READY_TO_SWITCH_ON, CW_SWITCH_ON): DriveState.SWITCHED_ON,
                 (DriveState.SWITCHED_ON, CW_ENABLE_OPERATION): DriveState.OPERATION_ENABLED,
                 (DriveState.QUICK_STOP_ACTIVE, CW_DISABLE_VOLTAGE): DriveState.SWITCH_ON_DISABLED,
                 (DriveState.OPERATION_ENABLED, CW_ENABLE_OPERATION): DriveState.OPERATION_ENABLED}
        return table.get((state, cw), state)

    for start in (DriveState.SWITCH_ON_DISABLED, DriveState.READY_TO_SWITCH_ON, DriveState.SWITCHED_ON,
                  DriveState.QUICK_STOP_ACTIVE, DriveState.OPERATION_ENABLED):
        s = start
        for _ in range(5):
            s = transit(s, controlword_towards_enabled(s))
        assert s is DriveState.OPERATION_ENABLED, start
    # A fault is never reset implicitly by the enable path.
    assert controlword_towards_enabled(DriveState.FAULT) & 0x80 == 0
    assert controlword_quick_stop(DriveState.OPERATION_ENABLED) == CW_QUICK_STOP


@pytest.mark.parametrize(('code', 'name'), [(0x8611, 'following error'), (0x2310, 'overcurrent'),
                                            (0x8130, 'CAN heartbeat / life guard error'),
                                            (0x8A80, 'negative limit switch'), (0x8A81, 'positive limit switch'),
                                            (0x81FD, 'CAN bus off'), (0xFF02, 'watchdog'), (0x7320, 'position sensor error')])
def test_emcy_names_of_epos4_codes(code: int, name: str) -> None:
    assert error_name(code) == name


def test_unknown_emcy_codes_are_named_by_their_class() -> None:
    assert error_name(0x4321) == 'temperature error 0x4321'
    assert error_name(0x8299) == 'protocol error 0x8299'
    assert 'device specific' in error_name(0xFF77)


def test_sdo_abort_meanings_and_message_names_node_and_object() -> None:
    assert abort_meaning(0x06090030) == 'Value range of parameter exceeded'
    assert abort_meaning(0x12345678) == 'unknown abort code'
    err = SdoConfigError(2, 0x6060, 0, 'Modes of operation', 'download', 0x06090030, abort_meaning(0x06090030))
    assert str(err) == ('node 2: SDO download of 0x6060:00 Modes of operation failed (abort code 0x06090030): '
                        'Value range of parameter exceeded')


@pytest.mark.parametrize(('field', 'value'), [('node_ids', (1, 1, 2)), ('node_ids', (1, 2)), ('node_ids', (0, 1, 2)),
                                              ('bitrate', 5), ('sync_period_s', 0.0), ('sync_period_s', math.nan),
                                              ('heartbeat_timeout_s', 0.1), ('command_timeout_s', -1.0),
                                              ('max_bus_load', 1.5), ('tpdo2_divider', 0), ('master_node_id', 2),
                                              ('realtime_priority', 100), ('max_accel', 0.0),
                                              ('sync_spin_s', -1e-6), ('sync_spin_s', 3e-4), ('sync_spin_s', math.inf),
                                              ('eds_path', '/nonexistent.eds')])
def test_invalid_settings_name_the_field(field: str, value: object) -> None:
    with pytest.raises(ConfigurationError, match=field):
        DriverConfig.from_sam_config(**{field: value}).validate()


def test_sync_spin_accepts_up_to_a_quarter_period() -> None:
    assert DriverConfig.from_sam_config(sync_spin_s=2.5e-4).validate().sync_spin_s == 2.5e-4
    assert DriverConfig.from_sam_config(sync_period_s=2e-3, sync_spin_s=5e-4).validate().sync_spin_s == 5e-4


_FIELDS = [s for s in can.Message.__slots__ if s != '__weakref__']


def test_cyclic_frame_copy_equals_python_cans_copy() -> None:
    """The virtual backend's copy of a driver frame: a plain Message, field by field python-can's own."""
    for data in (b'\x0f\x00\x10\x27\x00\x00', b'', bytearray(b'\x05')):
        kw = {'arbitration_id': 0x201, 'dlc': len(data), 'is_extended_id': False, 'channel': 'c', 'timestamp': 1.5}
        frame, msg = CyclicFrame(**kw), can.Message(**kw)
        frame.data, msg.data = data, data
        mine, theirs = copy.deepcopy(frame), copy.deepcopy(msg)
        assert type(mine) is can.Message
        assert {f: getattr(mine, f) for f in _FIELDS} == {f: getattr(theirs, f) for f in _FIELDS}
        if isinstance(data, bytearray):
            assert mine.data is not data  # a mutable payload is not shared
    channel = f'frame-{uuid.uuid4().hex[:8]}'
    with can.Bus(interface='virtual', channel=channel) as tx, can.Bus(interface='virtual', channel=channel) as rx:
        frame = CyclicFrame(arbitration_id=0x181, dlc=2, is_extended_id=False)
        frame.data = b'\x37\x06'
        tx.send(frame)
        got = rx.recv(1.0)
        assert got is not None and got.arbitration_id == 0x181 and bytes(got.data) == b'\x37\x06' and got.is_rx
        assert got.dlc == 2 and not got.is_extended_id


def test_master_object_dictionary_agrees_with_the_emulated_epos4_eds() -> None:
    """Every object the master maps or writes has the same data type as in the EPOS4 EDS subset."""
    epos4 = pytest.importorskip('sam_sim.epos4')
    eds = import_eds(str(epos4.EDS_PATH), 1)
    mine = obj.master_object_dictionary(1)
    checked = 0
    for index in mine:
        ours = mine[index]
        subs = [ours] if isinstance(ours, canopen.objectdictionary.ODVariable) else list(ours.values())
        for var in subs:
            theirs = eds.get_variable(var.index, var.subindex)
            if theirs is None and var.index in (obj.VELOCITY_ACTUAL, obj.ERROR_REGISTER):
                continue
            assert theirs is not None, f'0x{var.index:04X}:{var.subindex} missing from the EPOS4 EDS'
            assert theirs.data_type == var.data_type, f'0x{var.index:04X}:{var.subindex} {var.name}'
            checked += 1
    assert checked > 60


def test_pdo_codec_agrees_with_canopen_variable_decoding() -> None:
    node = canopen.RemoteNode(3, obj.master_object_dictionary(3))
    net = canopen.Network()
    net.add_node(node)
    for layout, tpdo, values in ((pdo.tpdo1(), True, (0x1637, -123456)), (pdo.rpdo1(), False, (0x000F, 987654)),
                                 (pdo.tpdo2(10), True, (-2500, 0b011))):
        m = pdo.install_local_map(node, layout, tpdo=tpdo)
        s = pdo.map_struct(m)
        assert s.size == layout.n_bytes
        m.data = bytearray(s.pack(*values))
        assert tuple(v.raw for v in m.map) == values
        assert m.cob_id == (0x180 if tpdo else 0x200) + 0x100 * (layout.number - 1) + 3
    assert struct.calcsize('<Hi') == pdo.rpdo1().n_bytes == 6
