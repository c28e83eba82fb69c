"""Node wiring with real rclpy on a private context, against scripted drives on a virtual bus."""

from __future__ import annotations

import sys
import uuid
from collections.abc import Iterator
from typing import Any

import pytest
from sam_node.testing import spin_until

from .scripted import ScriptedDrives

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
