"""sam-sim's ``inject_fault`` parameter: each kind reaches the emulated drive (EMCY, CiA 402 fault,
silence on the bus, limit inputs), bad requests are refused with a reason, the rclpy CLI works."""

from __future__ import annotations

import os
import struct
import subprocess
import sys
import threading
import uuid

import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from sam_node.testing import spin_until, wait_for
from sam_sim.epos4 import Cia402State, od
from sam_sim.epos4.testing import TestMaster

pytestmark = pytest.mark.ros


def _sim(ctx, **params):
    from sam_sim.node import SimNode

    return SimNode(context=ctx, parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])


@pytest.fixture
def rig(ros_context):
    """sam-sim with the emulated drives on a private virtual bus, a test master on the same bus
    (drives OPERATIONAL, heartbeat producers at 10 ms), the physics thread running."""
    channel = f'fault-{uuid.uuid4().hex}'
    sim = _sim(ros_context, winches='epos4', can_interface='virtual', can_channel=channel, rate_hz=500.0)
    master = TestMaster(channel)
    try:
        for n in (1, 2, 3):
            master[n].sdo[od.PRODUCER_HEARTBEAT].raw = 10
        master.network.nmt.send_command(od.NMT_CS_START)
        wait_for(lambda: all(d.nmt_state == 'OPERATIONAL' for d in sim.winches), 2.0, message='drives OPERATIONAL')
        sim.start()
        yield sim, master
    finally:
        sim.destroy_node()
        master.close()


def inject(sim, request: str):
    return sim.set_parameters([Parameter('inject_fault', value=request)])[0]


def emcy_code(master: TestMaster, node_id: int) -> int:
    frame = master.recorder.wait_count(0x80 + node_id, 1, 2.0)[0]
    return struct.unpack('<HB5s', frame.data)[0]


def test_following_error_and_overcurrent_raise_the_drive_fault_and_its_emcy(rig) -> None:
    sim, master = rig
    r = inject(sim, 'following_error 2')
    assert r.successful
    assert sim.winches[2].error_code == od.ERR_FOLLOWING_ERROR == 0x8611
    assert sim.winches[2].state == Cia402State.FAULT
    assert emcy_code(master, 2) == 0x8611
    assert sim.winches[1].error_code == 0 and sim.winches[3].error_code == 0  # the others untouched

    assert inject(sim, 'overcurrent 3').successful
    assert sim.winches[3].error_code == 0x2310 and sim.winches[3].state == Cia402State.FAULT
    assert emcy_code(master, 3) == 0x2310
    assert sim.faults.injected == ['following_error 2', 'overcurrent 3']


def test_stop_heartbeat_silences_one_drive_until_resumed(rig) -> None:
    sim, master = rig
    rec = master.recorder
    rec.wait_count(0x701, 3, 2.0)
    assert inject(sim, 'stop_heartbeat 1').successful
    n1 = rec.count(0x701)
    n2 = rec.count(0x702)
    rec.wait_count(0x702, n2 + 20, 5.0)  # 20 heartbeat periods of the others
    assert rec.count(0x701) <= n1 + 1  # at most one already on its way
    assert inject(sim, 'resume_heartbeat 1').successful
    rec.wait_count(0x701, rec.count(0x701) + 3, 2.0)


def test_leave_bus_silences_everything_of_the_drive_until_it_rejoins(rig) -> None:
    sim, master = rig
    rec = master.recorder
    assert inject(sim, 'leave_bus 3').successful
    n3, n1 = rec.count(0x703), rec.count(0x701)
    assert inject(sim, 'overcurrent 3').successful  # its EMCY stays off the bus too
    rec.wait_count(0x701, n1 + 20, 5.0)
    assert rec.count(0x703) <= n3 + 1 and rec.count(0x83) == 0
    assert sim.winches[3].error_code == 0x2310  # the drive itself is in fault
    assert inject(sim, 'rejoin_bus 3').successful
    rec.wait_count(0x703, rec.count(0x703) + 3, 2.0)


def test_limit_sensors_stuck_and_back(rig) -> None:
    sim, _ = rig
    d = sim.winches[1]
    assert d.digital_inputs == 0  # mid-range: neither sensor
    assert inject(sim, 'limit_negative 1').successful
    assert d.digital_inputs == od.DI_NEGATIVE_LIMIT
    assert inject(sim, 'limit_positive 1').successful
    assert d.digital_inputs == od.DI_POSITIVE_LIMIT
    assert inject(sim, 'limit_normal 1').successful
    assert d.digital_inputs == 0
    assert inject(sim, 'limit_off all').successful
    assert all(x._limit_stuck == 'off' for x in sim.winches)
    assert inject(sim, 'clear all').successful  # undoes every condition the simulator injected
    assert all(x._limit_stuck is None and x._on_bus and x._heartbeat_enabled for x in sim.winches)


@pytest.mark.parametrize(('request_', 'reason'), [
    ('melt 1', "unknown fault kind 'melt'"),
    ('following_error 9', "unknown drive '9'; drives (CAN node ids): 1, 2, 3 or all"),
    ('following_error two', "unknown drive 'two'"),
    ('following_error', 'expected "<kind> <drive>"'),
    ('following_error 1 2', 'expected "<kind> <drive>"'),
    (3, 'expected a string'),
])
def test_bad_requests_are_refused_naming_the_problem(rig, request_, reason) -> None:
    sim, _ = rig
    r = inject(sim, request_)
    assert not r.successful and reason in r.reason
    assert all(d.error_code == 0 and d._on_bus for d in sim.winches)  # nothing done
    assert sim.faults.injected == []


def test_without_emulated_drives_every_request_is_refused(ros_context) -> None:
    sim = _sim(ros_context, winches='frozen')
    try:
        r = inject(sim, 'following_error 1')
        assert not r.successful and 'no emulated drives' in r.reason
        assert inject(sim, '').successful  # the empty request does nothing
    finally:
        sim.destroy_node()


def test_a_fault_requested_at_start_up_is_refused(ros_context) -> None:
    from sam_sim.errors import SimConfigError

    with pytest.raises(SimConfigError, match='inject_fault'):
        _sim(ros_context, winches='frozen', inject_fault='following_error 1')


def test_a_ros_client_gets_the_refusal_and_the_cli_injects(rig, ros_context, ros_domain_id) -> None:
    """Through the graph: a parameter client's answer, and ``python -m sam_sim.fault_injection``."""
    sim, master = rig
    client_node = rclpy.create_node('fault_client', context=ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(sim)
    ex.add_node(client_node)
    try:
        client = AsyncParameterClient(client_node, '/sam/sam_sim')
        spin_until(ex, lambda: client.services_are_ready(), 10.0, message='parameter services')
        fut = client.set_parameters([Parameter('inject_fault', value='melt 2')])
        spin_until(ex, fut.done, 10.0, message='answer')
        res = fut.result().results[0]
        assert not res.successful and "unknown fault kind 'melt'" in res.reason

        stop = threading.Event()
        spinner = threading.Thread(target=lambda: [ex.spin_once(0.05) for _ in iter(stop.is_set, True)])
        spinner.start()
        try:
            env = {**os.environ, 'ROS_DOMAIN_ID': str(ros_domain_id)}
            bad = subprocess.run([sys.executable, '-m', 'sam_sim.fault_injection', 'overcurrent', '7'],
                                 capture_output=True, text=True, timeout=60, env=env)
            assert bad.returncode == 1 and "ERROR: inject_fault: unknown drive '7'" in bad.stderr
            assert 'Traceback' not in bad.stderr
            ok = subprocess.run([sys.executable, '-m', 'sam_sim.fault_injection', 'overcurrent', '1'],
                                capture_output=True, text=True, timeout=60, env=env)
            assert ok.returncode == 0, ok.stderr
            assert ok.stdout.strip() == "/sam/sam_sim: inject_fault = 'overcurrent 1' done"
        finally:
            stop.set()
            spinner.join(5.0)
        assert sim.winches[1].error_code == 0x2310
        assert emcy_code(master, 1) == 0x2310
    finally:
        client_node.destroy_node()
