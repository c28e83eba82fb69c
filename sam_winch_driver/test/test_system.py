"""Multi-process end to end: emulated drives and sam-winch-driver as separate processes.

The driver and the drives share a bus only between processes, on each transport a graph may use
(the ``bus`` fixture): python-can's ``udp_multicast`` (a group and a port of the test's own) and
``sam-can-hub`` (python-can-remote over a loopback websocket); SocketCAN ``vcan0`` as well where
the kernel has it. The test talks to the driver only through ROS topics and services.
"""

from __future__ import annotations

import signal
import socket
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from sam_node.testing import spin_until, venv_bin

# (the waits of each test, on a loaded machine, within one timeout)
pytestmark = [pytest.mark.ros, pytest.mark.system, pytest.mark.timeout(300)]


def script(name: str) -> str:
    """A console script of this package: the venv's bin/, or lib/sam_winch_driver/ (setup.cfg script_dir)."""
    for path in (venv_bin(name), Path(sys.executable).parent.parent / 'lib' / 'sam_winch_driver' / name):
        if path.exists():
            return str(path)
    pytest.fail(f'{name} is not installed (run `make setup`)')


def start_hub(spawn: Any) -> tuple[Any, str]:
    hub = spawn(script('sam-can-hub'), '--port', '0', name='sam-can-hub')
    url = hub.wait_for_output(r'ws://127\.0\.0\.1:\d+/', 20).group(0)
    return hub, url


def _vcan0_is_up() -> bool:
    try:
        return Path('/sys/class/net/vcan0/operstate').read_text().strip() in ('up', 'unknown')
    except OSError:
        return False


@dataclass(frozen=True)
class Bus:
    """A CAN bus between processes: the driver's ``interface`` and ``channel`` parameters."""

    interface: str
    channel: str

    def open(self) -> Any:
        """A listener of this process on the bus."""
        from sam_node.can_bus import open_can_bus

        return open_can_bus(self.interface, self.channel)


@pytest.fixture(params=['udp_multicast', 'hub', 'vcan'])
def bus(request: pytest.FixtureRequest, spawn: Any) -> Bus:
    if request.param == 'hub':
        return Bus('remote', start_hub(spawn)[1])
    if request.param == 'vcan':
        if not _vcan0_is_up():
            pytest.skip('no vcan0 on this host (sudo modprobe vcan && sudo ip link add dev vcan0 type vcan && '
                        'sudo ip link set vcan0 up)')
        return Bus('socketcan', 'vcan0')
    return Bus('udp_multicast', f'239.74.163.2:{free_udp_port()}')


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(('127.0.0.1', 0))
        return int(s.getsockname()[1])


def start_drives(spawn: Any, bus: Bus, lengths: tuple[float, float, float]) -> Any:
    """The three emulated EPOS4 drives as a process on ``bus``, at these cable lengths [m]."""
    drives = spawn(sys.executable, '-m', 'sam_sim.epos4', '--interface', bus.interface, '--channel', bus.channel,
                   '--initial-lengths', *(str(v) for v in lengths), name='emulated-drives')
    drives.wait_for_output(r'EPOS4 emulator: nodes \[1, 2, 3\]', 30)
    return drives


def driver_args(bus: Bus, *more: str) -> tuple[str, ...]:
    """sam-winch-driver's arguments on ``bus`` at 200 Hz, heartbeats timed out after 1 s."""
    return ('--ros-args', '-p', f'interface:={bus.interface}', '-p', f'channel:={bus.channel}',
            '-p', 'sync_period_s:=0.005', '-p', 'heartbeat_timeout_s:=1.0', *more)


def start_enabled_driver(spawn: Any, bus: Bus) -> Any:
    """sam-winch-driver on ``bus`` at 200 Hz, auto-enabled, its profile at 0.05 m/s (the
    emulator's thread shares the cores with every process of the test), once it has enabled."""
    driver = spawn(script('sam-winch-driver'), *driver_args(bus, '-p', 'auto_enable:=true', '-p', 'max_rate:=0.05'),
                   name='sam-winch-driver')
    driver.wait_for_output('drives enabled', 60)
    return driver


def test_hub_prints_its_url_and_stops_cleanly_on_sigterm(spawn: Any) -> None:
    import can

    hub, url = start_hub(spawn)
    a = can.Bus(interface='remote', channel=url)
    b = can.Bus(interface='remote', channel=url)
    try:
        a.send(can.Message(arbitration_id=0x123, data=b'\x01\x02', is_extended_id=False))
        msg = b.recv(5.0)
        assert msg is not None and msg.arbitration_id == 0x123 and bytes(msg.data) == b'\x01\x02'
    finally:
        a.shutdown()
        b.shutdown()
    hub.send_signal(signal.SIGTERM)
    hub.proc.wait(10)
    assert hub.proc.returncode == 0 and 'shutting down' in hub.output()


def test_driver_and_drives_in_separate_processes(spawn: Any, ros_context: Any, bus: Bus) -> None:
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from sensor_msgs.msg import JointState
    from std_srvs.srv import Trigger

    from sam_msgs.msg import DriveStatus, WinchCommand, WinchStatus

    drives = start_drives(spawn, bus, (0.83, 0.83, 0.83))
    driver = start_enabled_driver(spawn, bus)

    node = Node('system_test', namespace='/sam', context=ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    try:
        status: list[WinchStatus] = []
        joints: list[JointState] = []
        node.create_subscription(WinchStatus, 'winch/status', status.append, 10)
        node.create_subscription(JointState, 'winch/joint_states', joints.append, 10)
        diags: list[DiagnosticArray] = []
        node.create_subscription(DiagnosticArray, '/diagnostics', diags.append, 10)
        pub = node.create_publisher(WinchCommand, 'winch/command', 10)
        halt = node.create_client(Trigger, '/sam/sam_winch_driver/halt')
        spin_until(ex, lambda: status and status[-1].enabled, 20, message='enabled status over ROS')
        assert [d.nmt_state for d in status[-1].drives] == ['OPERATIONAL'] * 3

        goal = [0.84, 0.82, 0.85]
        last = [0.0]

        def tracked() -> bool:
            if time.monotonic() - last[0] > 0.02:  # a 50 Hz command stream
                pub.publish(WinchCommand(length=goal))
                last[0] = time.monotonic()
            return bool(joints) and all(abs(a - b) < 3e-6 for a, b in zip(joints[-1].position, goal, strict=True))

        spin_until(ex, tracked, 30, message=f'joint_states at {goal}')
        assert status[-1].enabled and status[-1].bus_load > 0
        if bus.interface == 'udp_multicast':  # the frames lost in this host's receive buffer: counted, none
            def master_values() -> dict[str, str] | None:
                for a in diags:
                    for st in a.status:
                        if st.name.endswith('CANopen master'):
                            return {kv.key: kv.value for kv in st.values}
                return None

            values = spin_until(ex, master_values, 10, message='the driver on /diagnostics')
            assert values['can_receive_drops'] == '0' and values['can_foreign_datagrams'] == '0', values

        # ~/halt over ROS: every emulated drive quick-stops
        spin_until(ex, halt.service_is_ready, 10, message='halt service')
        fut = halt.call_async(Trigger.Request())
        spin_until(ex, fut.done, 10, message='halt response')
        assert fut.result().success
        spin_until(ex, lambda: all(d.state == DriveStatus.STATE_QUICK_STOP_ACTIVE for d in status[-1].drives), 10,
                   message='quick stop over ROS')

        # the drives' process dies: the driver reports every drive lost and stays up
        drives.send_signal(signal.SIGKILL)
        # (a status may show the drives LOST a cycle before the cycle thread latches the fault)
        spin_until(ex, lambda: [d.nmt_state for d in status[-1].drives] == ['LOST'] * 3
                   and 'heartbeat lost' in status[-1].message, 10,
                   message=lambda: f'lost drives reported (last status: {status[-1]})')
        assert not status[-1].enabled
        assert driver.alive()
    finally:
        ex.shutdown()
        node.destroy_node()
    rc = driver.stop()
    assert rc == 0, driver.output()


def test_a_driver_restarted_after_kill_9_resets_the_heartbeat_fault_and_enables_without_a_jump(
        spawn: Any, ros_context: Any, bus: Bus) -> None:
    """kill -9 of sam-winch-driver: the drives fault on the missing master heartbeat (EMCY 0x8130,
    seen on the bus); the same command again (``auto_enable:=true``) resets that fault and enables,
    the cable lengths where they were."""
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from sam_msgs.msg import WinchCommand, WinchStatus

    start_drives(spawn, bus, (0.83, 0.84, 0.85))
    args = ('--ros-args', '-p', f'interface:={bus.interface}', '-p', f'channel:={bus.channel}', '-p', 'sync_period_s:=0.005',
            '-p', 'auto_enable:=true', '-p', 'max_rate:=0.05', '-p', 'heartbeat_timeout_s:=1.0')
    first = spawn(script('sam-winch-driver'), *args, name='sam-winch-driver')
    first.wait_for_output('drives enabled', 60)

    node = Node('restart_test', namespace='/sam', context=ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    monitor = None
    try:
        status: list[WinchStatus] = []
        joints: list[JointState] = []
        node.create_subscription(WinchStatus, 'winch/status', status.append, 10)
        node.create_subscription(JointState, 'winch/joint_states', joints.append, 10)
        pub = node.create_publisher(WinchCommand, 'winch/command', 10)
        spin_until(ex, lambda: status and status[-1].enabled and joints, 20, message='enabled status over ROS')
        before = list(joints[-1].position)

        monitor = bus.open()
        first.send_signal(signal.SIGKILL)
        first.proc.wait(10)
        wait_for_emcy(monitor, 0x8130, {1, 2, 3}, 10)
        monitor.shutdown()
        monitor = None

        status.clear()
        joints.clear()
        second = spawn(script('sam-winch-driver'), *args, name='sam-winch-driver-restarted')
        second.wait_for_output('drives enabled', 60)
        assert 'from before this master started' in second.output()
        spin_until(ex, lambda: status and status[-1].enabled and joints, 20, message='enabled after the restart')
        after = list(joints[-1].position)
        assert max(abs(a - b) for a, b in zip(after, before, strict=True)) < 5e-6, (before, after)  # ~2 increments
        assert all(d.error_code == 0 for d in status[-1].drives)

        goal = [x + 0.002 for x in before]
        last = [0.0]

        def tracked() -> bool:
            if time.monotonic() - last[0] > 0.02:
                pub.publish(WinchCommand(length=goal))
                last[0] = time.monotonic()
            return all(abs(a - b) < 3e-6 for a, b in zip(joints[-1].position, goal, strict=True))

        try:
            spin_until(ex, tracked, 30, message=f'joint_states at {goal} after the restart')
        except TimeoutError as exc:
            raise AssertionError(f'{exc}: {joints[-1].position}, {status[-1].message!r}\n{second.output()[-3000:]}') from None
    finally:
        if monitor is not None:
            monitor.shutdown()
        ex.shutdown()
        node.destroy_node()
    assert second.stop() == 0, second.output()


def test_a_stall_of_the_drives_process_is_recovered_by_itself(spawn: Any, ros_context: Any, bus: Bus) -> None:
    """SIGSTOP of the drives' process for longer than the heartbeat timeout: the driver reports the
    lost heartbeats and quick-stops; after SIGCONT it resets and re-enables every drive by itself
    (a communication fault, auto_recover_max), the cables where they were. The same for a stall
    of the driver itself."""
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from sam_msgs.msg import WinchStatus

    drives = start_drives(spawn, bus, (0.83, 0.84, 0.85))
    driver = start_enabled_driver(spawn, bus)
    node = Node('stall_test', namespace='/sam', context=ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    stopped = stalled = False
    try:
        status: list[WinchStatus] = []
        joints: list[JointState] = []
        node.create_subscription(WinchStatus, 'winch/status', status.append, 10)
        node.create_subscription(JointState, 'winch/joint_states', joints.append, 10)
        spin_until(ex, lambda: status and status[-1].enabled and joints, 20, message='enabled status over ROS')
        before = list(joints[-1].position)
        drives.send_signal(signal.SIGSTOP)
        stopped = True
        spin_until(ex, lambda: 'heartbeat lost' in status[-1].message and not status[-1].enabled, 10,
                   message='the stall reported')
        drives.send_signal(signal.SIGCONT)
        stopped = False
        spin_until(ex, lambda: status[-1].enabled, 15, message='enabled again by itself')
        after = list(joints[-1].position)
        assert max(abs(a - b) for a, b in zip(after, before, strict=True)) < 5e-6, (before, after)
        assert 'automatic recovery' in driver.output() and driver.alive()

        # the driver's own stall: the drives fault on its missing heartbeat (0x8130, seen on the
        # hub) and it resets them and re-enables by itself once it runs again
        monitor = bus.open()
        try:
            driver.send_signal(signal.SIGSTOP)
            stalled = True
            wait_for_emcy(monitor, 0x8130, {1, 2, 3}, 10)
        finally:
            monitor.shutdown()
            driver.send_signal(signal.SIGCONT)
            stalled = False
        spin_until(ex, lambda: status[-1].enabled and all(d.error_code == 0 for d in status[-1].drives)
                   and driver.output().count('automatic recovery') >= 2, 15, message='enabled again after its own stall')
        after = list(joints[-1].position)
        assert max(abs(a - b) for a, b in zip(after, before, strict=True)) < 5e-6, (before, after)
    finally:
        if stopped:
            drives.send_signal(signal.SIGCONT)
        if stalled:
            driver.send_signal(signal.SIGCONT)
        ex.shutdown()
        node.destroy_node()
    assert driver.stop() == 0, driver.output()


def wait_for_emcy(bus: Any, code: int, nodes: set[int], timeout: float) -> None:
    """Read ``bus`` until every node of ``nodes`` has sent an EMCY with ``code``."""
    seen: set[int] = set()
    deadline = time.monotonic() + timeout
    while seen != nodes:
        assert time.monotonic() < deadline, f'EMCY 0x{code:04X} seen from nodes {sorted(seen)} only'
        msg = bus.recv(0.2)
        if msg is not None and msg.arbitration_id - 0x80 in nodes and int.from_bytes(msg.data[:2], 'little') == code:
            seen.add(msg.arbitration_id - 0x80)


def test_a_dead_hub_is_named_as_the_bus_and_logged_throttled(spawn: Any, ros_context: Any) -> None:
    """kill -9 of sam-can-hub: winch/status and /diagnostics name the CAN bus (not three lost
    heartbeats); the driver keeps running and logs a few lines, no traceback; a hub started again
    on the same port is reconnected to (the drives' process, cut off too, stays lost)."""
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    from sam_msgs.msg import WinchStatus

    hub, url = start_hub(spawn)
    port = url.rstrip('/').rsplit(':', 1)[1]
    start_drives(spawn, Bus('remote', url), (0.83, 0.84, 0.85))
    driver = start_enabled_driver(spawn, Bus('remote', url))
    node = Node('bus_test', namespace='/sam', context=ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    try:
        status: list[WinchStatus] = []
        diag: list[DiagnosticArray] = []
        node.create_subscription(WinchStatus, 'winch/status', status.append, 10)
        node.create_subscription(DiagnosticArray, '/diagnostics', diag.append, 10)
        spin_until(ex, lambda: status and status[-1].enabled, 20, message='enabled status over ROS')
        hub.send_signal(signal.SIGKILL)
        hub.proc.wait(10)
        spin_until(ex, lambda: status[-1].message.startswith('CAN bus down ('), 10, message='the bus named')
        assert 'heartbeat lost' not in status[-1].message and not status[-1].enabled

        def master() -> Any:
            found = [s for a in diag[-3:] for s in a.status if s.name.endswith('CANopen master')]
            return found[-1] if found else None

        spin_until(ex, lambda: master() is not None and master().message.startswith('CAN bus down ('), 10,
                   message='the bus named on /diagnostics')
        values = {kv.key: kv.value for kv in master().values}
        assert values['can_bus'].startswith('down: ') and master().level == b'\x02'
        spin_until(ex, lambda: 'CAN bus still down' in driver.output(), 15, message='one throttled line')
        out = driver.output()
        assert 'Traceback' not in out and driver.alive()
        bus_lines = [line for line in out.splitlines() if 'CAN ' in line]
        assert len(bus_lines) <= 8, bus_lines  # down, stopped, a line per 5 s since

        spawn(script('sam-can-hub'), '--port', port, name='sam-can-hub-again').wait_for_output('ws://', 20)
        spin_until(ex, lambda: 'CAN bus reopened' in driver.output(), 15, message='reconnected to the new hub')
        spin_until(ex, lambda: status[-1].message.startswith('CAN bus was down for '), 10,
                   message='the bus up again on winch/status')
        assert not status[-1].enabled and driver.alive()  # the drives were cut off with the old hub
    finally:
        ex.shutdown()
        node.destroy_node()
    assert driver.stop() == 0, driver.output()


def refused_start(spawn: Any, channel: str, *params: str) -> str:
    """Start sam-winch-driver on an empty virtual bus with ``params`` (``name:=value``); it must
    exit 1; its output."""
    args = [a for kv in params for a in ('-p', kv)]
    driver = spawn(script('sam-winch-driver'), '--ros-args', '-p', 'interface:=virtual', '-p', f'channel:={channel}',
                   *args, name='sam-winch-driver')
    driver.proc.wait(60)
    out = driver.output()
    assert driver.proc.returncode == 1, out
    return out


def test_driver_refuses_a_configuration_above_the_bus_budget(spawn: Any) -> None:
    out = refused_start(spawn, 'budget', 'sync_period_s:=0.0005')
    assert 'ERROR: sam-winch-driver: computed CAN bus load 157.4 % exceeds max_bus_load 80.0 %' in out
    assert 'RPDO1: 3 x 6 B every 0.5 ms = 69.0 %' in out and 'Lengthen sync_period_s' in out
    assert 'not properly shut down' not in out


def test_driver_exits_naming_the_silent_drives(spawn: Any) -> None:
    out = refused_start(spawn, 'empty')
    assert 'no boot-up message' in out and 'node 1, node 2, node 3' in out


def test_cpu_affinity_and_wake_up_latency_are_applied_and_released(spawn: Any) -> None:
    """``cpu_affinity``: every thread of the driver (DDS, executor, SYNC) on the CPU given;
    ``cpu_dma_latency_us``: the machine-wide limit held while the driver runs, released when it ends
    (or a warning naming the parameter where this user may not write the device)."""
    import os

    from sam_node.realtime import CpuLatencyRequest, available_cpus, process_affinity

    cpu = max(available_cpus())
    try:
        before = CpuLatencyRequest.current()
        writable = os.access(CpuLatencyRequest.PATH, os.W_OK)
    except OSError:
        before, writable = None, False
    bus = Bus('udp_multicast', f'239.74.163.2:{free_udp_port()}')
    start_drives(spawn, bus, (0.83, 0.83, 0.83))
    driver = spawn(script('sam-winch-driver'), *driver_args(bus, '-p', f'cpu_affinity:=[{cpu}]',
                                                            '-p', 'cpu_dma_latency_us:=0'), name='sam-winch-driver')
    driver.wait_for_output('drives booted', 60)
    assert f'on CPU [{cpu}]' in driver.output()
    masks = process_affinity(driver.proc.pid)
    assert len(masks) > 3 and all(m == {cpu} for m in masks), masks  # the SYNC thread and the DDS threads too
    if writable:
        assert 'CPU wake-up latency held at 0 us' in driver.output()
        assert CpuLatencyRequest.current() == 0
    else:
        assert 'cpu_dma_latency_us: CPU wake-up latency request of 0 us refused' in driver.output()
    assert driver.stop() == 0, driver.output()
    if writable and before:
        # released with the driver (unless another process holds a request of its own meanwhile)
        assert 0 < CpuLatencyRequest.current() <= before


def test_invalid_cpu_affinity_stops_the_driver_naming_it(spawn: Any) -> None:
    out = refused_start(spawn, 'cpus', 'cpu_affinity:=[999]')
    assert 'ERROR: sam-winch-driver: cpu_affinity = [999] is invalid' in out and 'not on this machine' in out
