"""canopen's own CiA 402 master, ``canopen.profiles.p402.BaseNode402``, drives the emulated EPOS4.

A master we did not write: ``setup_402_state_machine`` reads the drive's PDO configuration, the
state walk to OPERATION ENABLED goes by its transition table, ``op_mode`` switches to PROFILED
POSITION (checked against 0x6502 by the library), a move goes by the set-point handshake and
the position is read back from its TPDO cache and by SDO; ``homing()`` runs method 37.

canopen issue #396. ``PdoMap.on_message`` sets ``PdoMap.period`` from the gap between two
receptions, and ``is_periodic`` is then true for any TPDO, also an event-driven one (type 254 /
255). ``BaseNode402.op_mode`` (0x6061) and ``check_statusword`` (0x6041) then wait up to
``TIMEOUT_CHECK_TPDO`` (0.2 s) for the next reception, which an event-driven TPDO never sends
while its values do not change: ``op_mode`` raises ``RuntimeError`` (and its setter only logs
it). :func:`test_an_event_driven_tpdo_is_taken_for_a_periodic_one` pins that behaviour of the
library (it fails once canopen changes it). The two workarounds, each checked here:

- map 0x6041 and 0x6061 in a synchronous TPDO (transmission type 1..240) and run a SYNC
  producer (``network.sync.start``): the TPDO then is periodic, every wait ends at the next SYNC;
- or keep 0x6061 out of every TPDO (as the winch driver's own mapping does): ``op_mode`` reads it
  by SDO; the statusword TPDO still synchronous.
"""

from __future__ import annotations

import time
import uuid
from collections.abc import Callable, Iterator

import canopen
import pytest
from canopen.profiles.p402 import BaseNode402
from sam_sim.epos4 import Cia402State, Epos4Bank, od

pytestmark = pytest.mark.timeout(120)

SW_TARGET_REACHED = 1 << 10
SW_SETPOINT_ACK = 1 << 12
SYNC_PERIOD = 0.002


class Rig:
    """Three emulated drives in real time and a canopen network with one BaseNode402 (node 1)."""

    def __init__(self) -> None:
        channel = f'bn402-{uuid.uuid4().hex}'
        self.bank = Epos4Bank.open(interface='virtual', channel=channel)
        self.bank.start_realtime(1e-3)
        self.network = canopen.Network()
        self.network.NOTIFIER_CYCLE = 0.05
        self.network.connect(interface='virtual', channel=channel)
        self.node = BaseNode402(1, od.load_object_dictionary(1))
        self.network.add_node(self.node)
        self.node.nmt.state = 'PRE-OPERATIONAL'

    def map_pdos(self, tpdos: dict[int, tuple[list[int | tuple[int, int]], int]],
                 rpdos: dict[int, list[int]]) -> None:
        """TPDO n = (objects: index or (index, sub), transmission type), RPDO n = objects (type
        255); the rest disabled."""
        n = self.node
        n.pdo.read()
        for maps, layout in ((n.tpdo, tpdos), (n.rpdo, rpdos)):
            for k in range(1, 5):
                pdo = maps[k]
                if k not in layout:
                    pdo.enabled = False
                    continue
                objects, trans_type = layout[k] if maps is n.tpdo else (layout[k], 255)
                pdo.clear()
                for obj in objects:
                    index, sub = obj if isinstance(obj, tuple) else (obj, 0)
                    pdo.add_variable(index, sub)
                pdo.trans_type = trans_type
                pdo.enabled = True
        n.pdo.save()

    def close(self) -> None:
        self.network.sync.stop()
        self.network.disconnect()
        self.bank.close()


@pytest.fixture
def rig() -> Iterator[Rig]:
    r = Rig()
    try:
        yield r
    finally:
        r.close()


def wait_statusword(node: BaseNode402, cond: Callable[[int], bool], timeout: float, what: str) -> int:
    """``check_statusword`` (one fresh TPDO or an SDO read each) until ``cond``."""
    end = time.monotonic() + timeout
    while True:
        sw = node.check_statusword()
        if cond(sw):
            return sw
        if time.monotonic() > end:
            msg = f'{what}: not within {timeout} s (statusword 0x{sw:04X})'
            raise AssertionError(msg)


def move(node: BaseNode402, target: int, *, relative: bool = False) -> None:
    """A profile position move by the set-point handshake (change set immediately)."""
    node.sdo[od.TARGET_POSITION].raw = target
    mode_bits = 0x20 | (0x40 if relative else 0)
    node.controlword = 0x0F | mode_bits  # bit 4 low first (BaseNode402.homing() leaves it high)
    node.controlword = 0x0F | mode_bits | 0x10  # new set-point: the rising edge
    wait_statusword(node, lambda sw: bool(sw & SW_SETPOINT_ACK), 1.0, 'set-point acknowledge')
    node.controlword = 0x0F | mode_bits  # handshake: bit 4 down ...
    wait_statusword(node, lambda sw: not sw & SW_SETPOINT_ACK, 1.0, 'acknowledge cleared')  # ... bit 12 down
    wait_statusword(node, lambda sw: bool(sw & SW_TARGET_REACHED), 10.0, 'target reached')


def walk_and_move(rig: Rig) -> None:
    """The sequence both workarounds run: state walk, PROFILED POSITION, two moves, homing."""
    node, drive = rig.node, rig.bank[1]
    node.setup_402_state_machine(read_pdos=True)
    node.nmt.state = 'OPERATIONAL'
    rig.network.sync.start(SYNC_PERIOD)
    node.state = 'SWITCH ON DISABLED'
    node.state = 'OPERATION ENABLED'
    assert node.state == 'OPERATION ENABLED' and drive.state is Cia402State.OPERATION_ENABLED
    assert node.is_op_mode_supported('PROFILED POSITION') and node.is_op_mode_supported('HOMING')
    assert not node.is_op_mode_supported('PROFILED VELOCITY')
    node.op_mode = 'PROFILED POSITION'
    assert node.op_mode == 'PROFILED POSITION' and node.sdo[od.MODES_OF_OPERATION_DISPLAY].raw == od.MODE_PP
    node.sdo[od.PROFILE_VELOCITY].raw = 2000
    start = node.sdo[od.POSITION_ACTUAL].raw
    move(node, start + 30_000)
    assert node.sdo[od.POSITION_ACTUAL].raw == start + 30_000
    if od.POSITION_ACTUAL in node.tpdo_pointers:
        node.check_statusword()
        assert node.tpdo_values[od.POSITION_ACTUAL] == start + 30_000
    move(node, -10_000, relative=True)
    assert node.sdo[od.POSITION_ACTUAL].raw == start + 20_000
    assert drive.error_code == 0
    # homing method 37 through the library's own homing(): 0x6064 becomes the home offset
    node.sdo[od.HOME_OFFSET].raw = 100
    assert node.homing(timeout=5) is True
    assert node.op_mode == 'HOMING' and node.sdo[od.POSITION_ACTUAL].raw == 100
    node.op_mode = 'PROFILED POSITION'
    move(node, 5100)
    assert node.sdo[od.POSITION_ACTUAL].raw == 5100
    node.state = 'SWITCH ON DISABLED'
    assert drive.state is Cia402State.SWITCH_ON_DISABLED and drive.error_code == 0


def test_workaround_synchronous_tpdo_with_the_mode_display(rig: Rig) -> None:
    """0x6041, 0x6061 and 0x6064 in TPDO1 at every SYNC; controlword and mode by RPDO."""
    rig.map_pdos(tpdos={1: ([od.STATUSWORD, od.MODES_OF_OPERATION_DISPLAY, od.POSITION_ACTUAL], 1)},
                 rpdos={1: [od.CONTROLWORD], 2: [od.MODES_OF_OPERATION]})
    walk_and_move(rig)


def test_workaround_mode_display_by_sdo_with_the_winch_drivers_tpdos(rig: Rig) -> None:
    """The winch driver's TPDOs (TPDO1 = statusword + position every SYNC, TPDO2 = current +
    digital inputs every 10th): no 0x6061 in a TPDO, so op_mode reads it by SDO."""
    rig.map_pdos(tpdos={1: ([od.STATUSWORD, od.POSITION_ACTUAL], 1),
                        2: ([(od.CURRENT_ACTUAL_VALUES, 2), od.DIGITAL_INPUTS], 10)},
                 rpdos={1: [od.CONTROLWORD]})
    walk_and_move(rig)


def test_an_event_driven_tpdo_is_taken_for_a_periodic_one(rig: Rig) -> None:
    """canopen issue #396 on the emulator's default mapping (every TPDO event-driven, TPDO2 =
    statusword + 0x6061): after two receptions TPDO2 counts as periodic and ``op_mode`` times
    out while the mode does not change."""
    node = rig.node
    node.setup_402_state_machine(read_pdos=True)
    tpdo2 = node.tpdo_pointers[od.MODES_OF_OPERATION_DISPLAY].pdo_parent
    assert tpdo2.trans_type == 255 and not tpdo2.is_periodic
    node.nmt.state = 'OPERATIONAL'  # reception 1: the drive sends its event-driven TPDOs once
    end = time.monotonic() + 2.0
    while tpdo2.timestamp is None and time.monotonic() < end:
        time.sleep(0.01)
    node.sdo[od.CONTROLWORD].raw = 0x06  # reception 2: the statusword changed
    while tpdo2.period is None and time.monotonic() < end:
        time.sleep(0.01)
    assert tpdo2.period is not None and tpdo2.is_periodic, (
        'canopen no longer takes an event-driven TPDO for a periodic one (issue #396 fixed?): '
        'revisit the workaround in sam_winch_driver/README.md and this module')
    with pytest.raises(RuntimeError, match='mode of operation'):
        _ = node.op_mode
    assert node.sdo[od.MODES_OF_OPERATION_DISPLAY].raw == od.MODE_NONE  # the drive is fine
