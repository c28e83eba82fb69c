"""Node wiring with real rclpy on a private context, against scripted drives on a virtual bus."""

from __future__ import annotations

import sys
import uuid
from collections.abc import Iterator
from typing import Any

import pytest
from sam_node.testing import spin_until

from sam_winch_driver.scripted_drives import ScriptedDrives

pytestmark = [pytest.mark.ros, pytest.mark.timeout(90)]


@pytest.fixture
def setup(ros_context: Any) -> Iterator[tuple[Any, Any, Any, ScriptedDrives]]:
    from rclpy.executors import MultiThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from sam_winch_driver.timing import GIL_SWITCH_INTERVAL_S
    from sam_winch_driver.node import WinchDriverNode

    # as main() does: the SYNC thread shares this process with the executor and the scripted drives
    previous = sys.getswitchinterval()
    sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)
    channel = f'node-{uuid.uuid4().hex[:8]}'
    with ScriptedDrives(channel) as drives:
        node = WinchDriverNode(context=ros_context, parameter_overrides=[
            Parameter('interface', value='virtual'), Parameter('channel', value=channel),
            Parameter('publish_rate_hz', value=50.0),
            # The test's own rclpy entities share this process: creating them can hold the GIL
            # for a few hundred ms on a loaded machine, which would look like a lost heartbeat.
            Parameter('heartbeat_timeout_s', value=1.0)])
        peer = Node('peer', namespace='/sam', context=ros_context)
        ex = MultiThreadedExecutor(num_threads=2, context=ros_context)
        ex.add_node(node)
        ex.add_node(peer)
        try:
            yield node, peer, ex, drives
        finally:
            ex.shutdown()
            node.destroy_node()
            peer.destroy_node()
            sys.setswitchinterval(previous)


def call(ex: Any, cli: Any) -> Any:
    from std_srvs.srv import Trigger

    spin_until(ex, cli.service_is_ready, 10, message=f'{cli.srv_name} service')
    fut = cli.call_async(Trigger.Request())
    spin_until(ex, fut.done, 10, message=f'{cli.srv_name} response')
    return fut.result()


def test_topics_services_and_parameters(setup: tuple[Any, Any, Any, ScriptedDrives]) -> None:
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import JointState
    from std_srvs.srv import Trigger

    from sam_msgs.msg import DriveStatus, WinchCommand, WinchStatus

    node, peer, ex, drives = setup
    joints: list[JointState] = []
    status: list[WinchStatus] = []
    diag: list[DiagnosticArray] = []
    peer.create_subscription(JointState, 'winch/joint_states', joints.append, 10)
    peer.create_subscription(WinchStatus, 'winch/status', status.append, 10)
    peer.create_subscription(DiagnosticArray, '/diagnostics', diag.append, 10)
    pub = peer.create_publisher(WinchCommand, 'winch/command', 10)
    srv = {name: peer.create_client(Trigger, f'/sam/sam_winch_driver/{name}')  # every entity before the drives move
           for name in ('enable', 'disable', 'recover', 'halt')}
    spin_until(ex, lambda: joints and status and diag, 10, message='first messages')
    assert joints[-1].name == ['winch_1', 'winch_2', 'winch_3']
    assert not status[-1].enabled and status[-1].bus_load == pytest.approx(node.driver.bus_load.load)
    assert [d.node_id for d in status[-1].drives] == [1, 2, 3]

    r = call(ex, srv['enable'])
    assert r.success, r.message
    spin_until(ex, lambda: status[-1].enabled, 5, message='enabled status')
    assert all(d.state == DriveStatus.STATE_OPERATION_ENABLED for d in status[-1].drives)
    assert status[-1].drives[0].state_name == 'OPERATION ENABLED'

    goal = [0.8, 0.9, 1.0]

    def tracked() -> bool:
        pub.publish(WinchCommand(length=goal))
        return bool(joints) and all(abs(a - b) < 2e-6 for a, b in zip(joints[-1].position, goal, strict=True))

    try:
        spin_until(ex, tracked, 15, message="joint_states at the commanded lengths")
    except TimeoutError:
        raise AssertionError(f"{joints[-1].position} {[n.position for n in drives.nodes.values()]} {status[-1].message}")
    expect = node.driver.rigging.lengths_to_increments(goal)
    assert [n.position for n in drives.nodes.values()] == expect.tolist()

    # NaN command: rejected, last good command held
    pub.publish(WinchCommand(length=[0.8, float('nan'), 1.0]))
    spin_until(ex, lambda: status[-1].holding, 5, message='hold after the rejected command times out')
    assert [n.position for n in drives.nodes.values()] == expect.tolist()

    # fault -> status names it, diagnostics ERROR, recover service brings all back
    drives.fault(1, 0x2310)
    spin_until(ex, lambda: 'overcurrent' in status[-1].message, 5, message='fault on status')
    assert status[-1].drives[0].error_name == 'overcurrent' and status[-1].drives[0].error_code == 0x2310
    assert status[-1].drives[1].state == DriveStatus.STATE_QUICK_STOP_ACTIVE or \
        spin_until(ex, lambda: status[-1].drives[1].state == DriveStatus.STATE_QUICK_STOP_ACTIVE, 5)
    spin_until(ex, lambda: any(s.level == b'\x02' and 'winch_1' in s.name for s in diag[-1].status), 5,
               message='diagnostics error')
    assert not call(ex, srv['enable']).success  # a latched fault needs recover
    r = call(ex, srv['recover'])
    assert r.success, r.message
    spin_until(ex, lambda: status[-1].enabled and status[-1].drives[0].error_code == 0, 5, message='recovered')

    assert call(ex, srv['halt']).success
    spin_until(ex, lambda: all(d.state == DriveStatus.STATE_QUICK_STOP_ACTIVE for d in status[-1].drives), 5)
    assert call(ex, srv['disable']).success
    spin_until(ex, lambda: all(d.state == DriveStatus.STATE_READY_TO_SWITCH_ON for d in status[-1].drives), 5)

    res = node.set_parameters([Parameter('command_timeout_s', value=1.0)])
    assert not res[0].successful


def test_invalid_parameters_stop_the_node_naming_them(ros_context: Any) -> None:
    from rclpy.exceptions import ParameterException
    from rclpy.parameter import Parameter
    from sam_winch_driver.errors import ConfigurationError
    from sam_winch_driver.node import WinchDriverNode

    with pytest.raises(ConfigurationError, match='interface'):
        WinchDriverNode(context=ros_context, parameter_overrides=[Parameter('interface', value='usb')])
    with pytest.raises(ParameterException, match='sync_period_s'):
        WinchDriverNode(context=ros_context, parameter_overrides=[Parameter('sync_period_s', value=2.0)])
    with pytest.raises(ConfigurationError, match='node_ids'):
        WinchDriverNode(context=ros_context, parameter_overrides=[
            Parameter('interface', value='virtual'), Parameter('node_ids', value=[1, 2, 2])])
    for name, value in (('auto_recover_max', -1), ('auto_recover_window_s', 0.5), ('max_command_jump_m', 2.0)):
        with pytest.raises(ParameterException, match=name):
            WinchDriverNode(context=ros_context, parameter_overrides=[Parameter(name, value=value)])
    with pytest.raises(ConfigurationError, match=r'auto_recover_max_outage_s = 0\.05 is invalid: 0\.1\.\.600 s'):
        WinchDriverNode(context=ros_context, parameter_overrides=[
            Parameter('interface', value='virtual'), Parameter('auto_recover_max_outage_s', value=0.05)])


def test_a_second_writer_on_winch_command_is_refused_and_implausible_commands_rejected(
        setup: tuple[Any, Any, Any, ScriptedDrives]) -> None:
    """Two writers sending on winch/command: every command refused (the driver holds, as on a command
    timeout), ERROR on /diagnostics with the publisher count, until one has sent alone for the
    window. A jump no producer within the cable speed limit makes, or a rate beyond twice it, is
    rejected and counted; the last good command is held."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from std_srvs.srv import Trigger

    from sam_msgs.msg import WinchCommand, WinchStatus

    node, peer, ex, drives = setup
    status: list[WinchStatus] = []
    diag: list[DiagnosticArray] = []
    peer.create_subscription(WinchStatus, 'winch/status', status.append, 10)
    peer.create_subscription(DiagnosticArray, '/diagnostics', diag.append, 10)
    first = peer.create_publisher(WinchCommand, 'winch/command', 10)
    second = peer.create_publisher(WinchCommand, 'winch/command', 10)
    enable = peer.create_client(Trigger, '/sam/sam_winch_driver/enable')
    spin_until(ex, lambda: status and node._cmd_sub.get_publisher_count() == 2, 10, message='both publishers matched')
    assert call(ex, enable).success
    rig = node.driver.rigging
    here = rig.increments_to_lengths([float(n.position) for n in drives.nodes.values()])
    goal = [float(x) + 0.01 for x in here]

    def at(lengths: list[float]) -> bool:
        return [n.position for n in drives.nodes.values()] == rig.lengths_to_increments(lengths).tolist()

    spin_until(ex, lambda: (first.publish(WinchCommand(length=goal)), at(goal))[1], 10, message='first goal')

    # implausible: a 0.2 m jump within the stream, a rate of 1 m/s; neither applied
    far = [x + 0.2 for x in goal]
    for bad in (WinchCommand(length=far), WinchCommand(length=goal, velocity=[1.0, 0.0, 0.0])):
        rejected = node.commands_rejected
        first.publish(bad)  # one at a time: the subscription keeps the newest command only
        spin_until(ex, lambda n=rejected: node.commands_rejected > n, 5, message='implausible command rejected')
        first.publish(WinchCommand(length=goal))
        spin_until(ex, lambda: node.driver.status().message == '', 5, message='the good command again')
        assert at(goal)

    # a second writer sending: refused (the driver holds although commands keep coming), diagnostics
    # ERROR with the publisher count. Both send where the cables are: the one command the first
    # switch of writers lets through (a restart, sam_node.ownership) moves nothing.
    turn = [0]

    def both() -> None:  # one writer after the other (the subscription keeps the newest command only)
        (first, second)[turn[0] % 2].publish(WinchCommand(length=goal))
        turn[0] += 1

    spin_until(ex, lambda: (both(), node._writer.in_conflict and 'two writers are sending' in status[-1].message
                            and status[-1].holding)[1], 10, message='conflict on winch/status')
    assert '(2 publishers in the graph)' in status[-1].message
    refused = node._writer.refused

    def conflict_on_diagnostics() -> bool:
        both()
        master = [s for s in diag[-1].status if s.name.endswith('CANopen master')] if diag else []
        return bool(master) and master[0].level == DiagnosticStatus.ERROR and 'two writers' in master[0].message

    spin_until(ex, conflict_on_diagnostics, 10, message='conflict on /diagnostics')
    master = next(s for s in diag[-1].status if s.name.endswith('CANopen master'))
    values = {kv.key: kv.value for kv in master.values}
    assert values['/sam/winch/command publishers'] == '2' and values['/sam/winch/command writer conflict'] == 'true'
    spin_until(ex, lambda: (both(), node._writer.refused > refused + 5)[1], 5, message='commands refused')
    assert status[-1].holding and node._writer.in_conflict  # refused while they came: held

    # one writer alone for the window: followed again
    other = [x - 0.005 for x in goal]
    spin_until(ex, lambda: (first.publish(WinchCommand(length=other)), at(other))[1], 10,
               message='the one writer followed again')
    assert not node._writer.in_conflict
