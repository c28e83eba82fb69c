"""SYNC-queued CSP of the emulated EPOS4 (``set_sync_queue``): what ``sam-sim`` uses in real time.

The drives advance in the simulator's time while the master's SYNCs come in wall-clock time.
A stalled simulator receives a burst of SYNCs and then catches up with back-to-back steps; the
queue must replay the real set-point sequence (no following error a real-time drive would not
show), drop a hopeless backlog without a fault, and still fault on set-points the motor cannot
follow. The master is plain canopen over ``interface='virtual'`` (as in ``test_epos4_motion``).
"""

from __future__ import annotations

import math
import uuid

import pytest
from sam_sim.epos4 import Cia402State, Epos4Bank, od
from sam_sim.epos4.errors import Epos4InputError
from sam_sim.epos4.motor import MotorParams
from sam_sim.epos4.testing import TestMaster

from sam_description import load_config

CFG = load_config()
PARAMS = MotorParams.from_config(CFG, 0)
DT = 1e-3
NODE = 1


def _rig(queue_s: float | None) -> tuple[TestMaster, Epos4Bank, int]:
    channel = f'epos4-q-{uuid.uuid4().hex}'
    master = TestMaster(channel)
    bank = Epos4Bank.open(interface='virtual', channel=channel)
    master.configure_csp(NODE, tpdo2_trans_type=None)
    master[NODE].nmt.state = 'OPERATIONAL'
    if queue_s is not None:
        bank.set_sync_queue(queue_s)
    start = int(master[NODE].sdo[od.POSITION_ACTUAL].raw)
    for cw in (0x06, 0x07, 0x0F, 0x0F):
        master.cycle({NODE: start}, bank.advance, controlword=cw)
    assert bank[NODE].state == Cia402State.OPERATION_ENABLED
    return master, bank, start


def _profile(start: int, n: int = 600, v_max: float = 170.0) -> list[int]:
    """Set-points [inc] of an accelerate-cruise-brake move at 0.25 m/s of cable (170 inc/ms)."""
    out, p = [], float(start)
    for k in range(n):
        v = min(0.4 * (k + 1), v_max, 0.4 * (n - k))  # 400 000 inc/s^2, inside the motor's limit
        p += v
        out.append(round(p))
    return out


def _sync_only(master: TestMaster, target: int) -> None:
    """A SYNC whose motion the (stalled) simulator has not stepped yet."""
    master.send_rpdo(NODE, 0x0F, target)
    master.sync()


def _close(master: TestMaster, bank: Epos4Bank) -> None:
    bank.close()
    master.close()


def test_one_sync_per_period_is_bit_identical_to_the_default_mode() -> None:
    """The ClosedLoop pattern (SYNC, then one advance of one period) moves the motor exactly as
    without the queue: the in-process loop is unchanged by the mode."""
    runs = []
    for queue_s in (None, 0.2):
        master, bank, start = _rig(queue_s)
        try:
            trace = []
            for target in _profile(start) + [_profile(start)[-1]] * 50:
                master.cycle({NODE: target}, bank.advance)
                trace.append((bank[NODE].position, bank[NODE].velocity))
            assert bank[NODE].state == Cia402State.OPERATION_ENABLED
            runs.append(trace)
        finally:
            _close(master, bank)
    assert runs[0] == runs[1]


@pytest.mark.parametrize('queued', [True, False])
def test_a_stall_replays_the_set_point_sequence(queued: bool) -> None:
    """25 ms stalls at full cable speed (4250 inc behind each, > the 2000 inc window): queued,
    the catch-up steps follow the exact trajectory of an unstalled run; unqueued, the drive jumps
    to the newest set-point and faults with 0x8611 (the artefact this mode removes)."""
    reference = []
    master, bank, start = _rig(0.2)
    try:
        targets = _profile(start)
        for t in targets:
            master.cycle({NODE: t}, bank.advance)
            reference.append(bank[NODE].position)
    finally:
        _close(master, bank)

    master, bank, start = _rig(0.2 if queued else None)
    drive = bank[NODE]
    try:
        assert _profile(start) == targets
        stalled = []
        for k0 in range(0, len(targets), 25):
            chunk = targets[k0:k0 + 25]
            for t in chunk:  # the simulator is stalled: SYNCs arrive, no time passes
                _sync_only(master, t)
            master.round_trip(NODE)  # every SYNC of the burst handled
            if queued:
                assert drive.sync_backlog == len(chunk)
            for _ in chunk:  # back-to-back catch-up steps
                bank.advance(DT)
                stalled.append(drive.position)
            if drive.state == Cia402State.FAULT:
                break
        if queued:
            assert drive.state == Cia402State.OPERATION_ENABLED, hex(drive.error_code)
            assert stalled == reference  # bit for bit the real-time trajectory
            assert bank.sync_stats() == {'overflows': 0, 'resyncs': 0, 'dropped': 0}
        else:
            assert drive.state == Cia402State.FAULT and drive.error_code == od.ERR_FOLLOWING_ERROR
    finally:
        _close(master, bank)


def test_a_backlog_beyond_the_bound_is_dropped_and_caught_up_without_a_fault() -> None:
    """A 150 ms stall at full speed with a 50 ms bound: the backlog is dropped (counted), the
    demand converges onto the live set-points within the motor's limits, no fault."""
    master, bank, start = _rig(0.05)
    drive = bank[NODE]
    try:
        targets = _profile(start, n=1500)
        for t in targets[:200]:
            master.cycle({NODE: t}, bank.advance)
        for t in targets[200:350]:  # stall: 150 SYNCs, no advance
            _sync_only(master, t)
        master.round_trip(NODE)
        stats = bank.sync_stats()
        assert stats['overflows'] >= 1 and stats['dropped'] >= 100
        assert drive.sync_backlog <= 51 and drive.catching_up
        v_max = a_max = 0.0
        handed_back = None
        for k, t in enumerate(targets[350:], start=350):
            v0 = drive.velocity
            if 400 <= k < 405:  # SYNCs missing while catching up: the chaser rides over the held reference
                bank.advance(DT)
                continue
            master.cycle({NODE: t}, bank.advance)
            v_max = max(v_max, abs(drive.velocity))
            a_max = max(a_max, abs(drive.velocity - v0) / DT)
            assert drive.state == Cia402State.OPERATION_ENABLED, f'{hex(drive.error_code)} at {k}'
            if handed_back is None and not drive.catching_up:
                handed_back = k
        assert handed_back is not None, 'the demand never came back onto the set-points'
        assert v_max <= PARAMS.max_speed * (1 + 1e-9) and a_max <= PARAMS.max_acceleration * (1 + 1e-9)
        for _ in range(100):
            master.cycle({NODE: targets[-1]}, bank.advance)
        assert abs(drive.position - targets[-1]) < 0.5
    finally:
        _close(master, bank)


def test_explicit_resync_drops_all_but_the_newest_set_point() -> None:
    master, bank, start = _rig(1.0)
    drive = bank[NODE]
    try:
        targets = _profile(start, n=300)
        for t in targets[:100]:
            master.cycle({NODE: t}, bank.advance)
        for t in targets[100:140]:
            _sync_only(master, t)
        master.round_trip(NODE)
        assert drive.sync_backlog == 40
        assert bank.resync_sync_queue() == 39
        assert drive.sync_backlog == 0 and drive.catching_up  # the newest is the live segment's end
        assert bank.sync_stats() == {'overflows': 0, 'resyncs': 1, 'dropped': 39}
        for t in targets[140:]:
            master.cycle({NODE: t}, bank.advance)
            assert drive.state == Cia402State.OPERATION_ENABLED
        assert bank.resync_sync_queue() == 0  # nothing queued beyond the newest: no-op
    finally:
        _close(master, bank)


def test_a_set_point_jump_still_faults_when_queued() -> None:
    master, bank, start = _rig(0.2)
    try:
        master.cycle({NODE: start + 50_000}, bank.advance)  # 50k inc in one period: not followable
        assert bank[NODE].state == Cia402State.FAULT and bank[NODE].error_code == od.ERR_FOLLOWING_ERROR
    finally:
        _close(master, bank)


def test_a_jammed_spool_faults_while_catching_up() -> None:
    """Supervision stays on during the catch-up after a resync: a blocked spool still faults."""
    master, bank, start = _rig(0.05)
    drive = bank[NODE]
    try:
        targets = _profile(start, n=1000)
        for t in targets[:200]:
            master.cycle({NODE: t}, bank.advance)
        for t in targets[200:300]:
            _sync_only(master, t)
        master.round_trip(NODE)
        assert drive.catching_up
        drive.set_jammed(True)
        for t in targets[300:330]:
            master.cycle({NODE: t}, bank.advance)
        assert drive.state == Cia402State.FAULT and drive.error_code == od.ERR_FOLLOWING_ERROR
    finally:
        _close(master, bank)


def test_queue_is_cleared_on_enable_and_can_be_switched_off() -> None:
    master, bank, start = _rig(0.2)
    drive = bank[NODE]
    try:
        for _ in range(5):
            _sync_only(master, start)
        master.round_trip(NODE)
        assert drive.sync_backlog == 5
        for cw in (0x06, 0x07, 0x0F):  # disable and enable again: a fresh start at the actual position
            master.cycle({NODE: start}, bank.advance, controlword=cw)
        assert drive.state == Cia402State.OPERATION_ENABLED and drive.sync_backlog <= 1
        bank.set_sync_queue(None)
        assert not drive.sync_queued and drive.sync_backlog == 0
        for _ in range(50):
            master.cycle({NODE: start + 10}, bank.advance)
        assert drive.position == pytest.approx(start + 10) and drive.sync_backlog == 0
    finally:
        _close(master, bank)


@pytest.mark.parametrize('bad', [0.0, -1.0, math.nan, 'x'])
def test_invalid_backlog_bound_is_rejected(bad: object) -> None:
    master, bank, _ = _rig(None)
    try:
        with pytest.raises(Epos4InputError, match='max_backlog_s'):
            bank[NODE].set_sync_queue(bad)  # type: ignore[arg-type]
    finally:
        _close(master, bank)


def test_drain_removes_a_latency_backlog_and_keeps_following() -> None:
    """Steps that found the queue empty (a SYNC received late) leave latency behind; draining
    plays segments 10 % faster until at most ``keep`` set-points wait, without a fault."""
    master, bank, start = _rig(1.0)
    drive = bank[NODE]
    try:
        targets = _profile(start, n=900)
        for t in targets[:100]:
            master.cycle({NODE: t}, bank.advance)
        for t in targets[100:110]:  # 10 SYNCs ahead of the steps: 10 periods of latency
            _sync_only(master, t)
        master.round_trip(NODE)
        for t in targets[110:200]:
            master.cycle({NODE: t}, bank.advance)
        assert drive.sync_backlog == 10  # without draining the latency stays
        bank.set_sync_drain(1)
        for t in targets[200:]:
            master.cycle({NODE: t}, bank.advance)
            assert drive.state == Cia402State.OPERATION_ENABLED, hex(drive.error_code)
        assert drive.sync_backlog <= 1
        assert bank.sync_stats()['dropped'] == 0  # nothing skipped: every set-point was played
        for _ in range(100):
            master.cycle({NODE: targets[-1]}, bank.advance)
        assert abs(drive.position - targets[-1]) < 0.5
        with pytest.raises(Epos4InputError, match='keep'):
            drive.set_sync_drain(-1)
    finally:
        _close(master, bank)
