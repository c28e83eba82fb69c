"""sam-joy wiring: a FIFO stands in for /dev/input/js0; in-process on a private context, and end to end."""

from __future__ import annotations

import errno
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sam_node.testing import spin_until, wait_for
from sam_wbc.joy import (
    JS_EVENT_AXIS,
    JS_EVENT_BUTTON,
    JS_EVENT_INIT,
    JsEvent,
    events_bytes,
)
from sam_wbc.joy_node import JoyNode
from sam_wbc.teleop import ParameterError
from sam_wbc.teleop_node import JOY_QOS, STATE_QOS
from sensor_msgs.msg import Joy

from sam_msgs.msg import WbcState

pytestmark = pytest.mark.ros
#: Test subscribers keep every message (the nodes' keep-last-1 target QoS is for the controller).
RECORD_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)

B, A, INIT = JS_EVENT_BUTTON, JS_EVENT_AXIS, JS_EVENT_INIT


def entry_point(name: str) -> str:
    venv = Path(sys.executable).parent.parent
    for p in (venv / 'bin' / name, venv / 'lib' / 'sam_wbc' / name):
        if p.exists():
            return str(p)
    pytest.fail(f'entry point {name} is not installed (run tools/setup.py)')


def open_writer(path: Path, timeout: float, spin: Any = None) -> int:
    """Open the FIFO's write end once a reader has it open (ENXIO until then)."""
    def attempt() -> int | None:
        if spin is not None:
            spin()
        try:
            return os.open(path, os.O_WRONLY | os.O_NONBLOCK)
        except OSError as exc:
            if exc.errno == errno.ENXIO:
                return None
            raise
    return wait_for(attempt, timeout, message=f'a reader on {path}')


def spin_for(ex: SingleThreadedExecutor, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        ex.spin_once(timeout_sec=0.01)


def xbox_init() -> bytes:
    """INIT burst of an 8-axis, 11-button pad at rest (triggers at -32767 like xpad reports them)."""
    ev = [JsEvent(1, 0, B | INIT, i) for i in range(11)]
    ev += [JsEvent(1, -32767 if i in (2, 5) else 0, A | INIT, i) for i in range(8)]
    return events_bytes(ev)


def test_joy_node_publishes_the_device_state_and_survives_an_unplug(ros_context: Any, tmp_path: Path,
                                                                    capfd: pytest.CaptureFixture[str]) -> None:
    import rclpy

    dev = tmp_path / 'js0'
    os.mkfifo(dev)
    node = JoyNode(context=ros_context, parameter_overrides=[
        Parameter('dev', value=str(dev)), Parameter('autorepeat_rate', value=0.0),
        Parameter('retry_interval_s', value=0.05), Parameter('deadzone', value=0.1)])
    tester = rclpy.create_node('joy_tester', context=ros_context)
    got: list[Joy] = []
    tester.create_subscription(Joy, '/sam/joy', got.append, JOY_QOS)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    ex.add_node(tester)
    try:
        w = open_writer(dev, 10.0, spin=lambda: ex.spin_once(timeout_sec=0.01))
        os.write(w, xbox_init())
        spin_until(ex, lambda: got, 10.0, message='the INIT state on /sam/joy')
        m = got[-1]
        assert m.header.frame_id == 'joy'
        assert len(m.axes) == 8 and len(m.buttons) == 11
        assert m.axes[2] == pytest.approx(1.0) and m.axes[0] == 0.0  # flipped: a released trigger reads +1
        # LB pressed, left stick pushed fully up, a little drift inside the deadzone on axis 0
        os.write(w, events_bytes([JsEvent(2, 1, B, 4), JsEvent(3, -32767, A, 1), JsEvent(3, 2000, A, 0)]))
        spin_until(ex, lambda: got[-1].buttons[4] == 1 and got[-1].axes[1] == pytest.approx(1.0), 10.0)
        assert got[-1].axes[0] == 0.0
        n = len(got)
        os.close(w)  # unplug
        # EOF -> 'lost' -> retried: a FIFO reopens at once (a real js0 would wait to reappear)
        spin_until(ex, lambda: node.reader.opened == 2, 10.0, message='the loss and the reopen')
        assert 'lost (end of file: device closed or unplugged); retrying every 0.05 s' in capfd.readouterr().err
        w = open_writer(dev, 10.0, spin=lambda: ex.spin_once(timeout_sec=0.01))  # re-plug
        os.write(w, xbox_init())
        spin_until(ex, lambda: len(got) > n, 10.0, message='state after re-plug')
        assert got[-1].buttons[4] == 0 and got[-1].axes[1] == 0.0  # fresh state, nothing stuck
        os.close(w)
    finally:
        ex.shutdown()
        node.destroy_node()
        tester.destroy_node()


def test_runtime_parameter_changes(ros_context: Any, tmp_path: Path) -> None:
    node = JoyNode(context=ros_context, parameter_overrides=[Parameter('dev', value=str(tmp_path / 'missing'))])
    try:
        r = node.set_parameters([Parameter('deadzone', value=1.5)])[0]
        assert not r.successful and "'deadzone'" in r.reason and '[0, 1)' in r.reason
        r = node.set_parameters([Parameter('dev', value='/dev/input/js1')])[0]
        assert not r.successful and 'read-only' in r.reason  # fixed at start-up
        r = node.set_parameters([Parameter('deadzone', value=0.2)])[0]
        assert r.successful and node.reader.config.deadzone == 0.2
    finally:
        node.destroy_node()


@pytest.mark.parametrize(('name', 'value', 'valid'), [
    ('deadzone', 1.0, '[0, 1)'), ('autorepeat_rate', -5.0, '[0, 1000] Hz'),
    ('coalesce_interval_ms', 1.5, 'an integer'), ('retry_interval_s', 0.0, '(0, 60] s'), ('dev', '', 'device path'),
])
def test_invalid_parameters_stop_the_node_at_start_up(ros_context: Any, name: str, value: Any, valid: str) -> None:
    with pytest.raises(ParameterError) as e:
        JoyNode(context=ros_context, parameter_overrides=[Parameter(name, value=value)])
    assert e.value.name == name and valid in str(e.value)


@pytest.mark.system
def test_fake_device_to_sam_joy_to_sam_teleop(ros_context: Any, spawn: Any, tmp_path: Path) -> None:
    """End to end through both entry points: js_event records -> sam-joy -> /sam/joy -> sam-teleop -> target."""
    import rclpy

    dev = tmp_path / 'js0'
    joy_proc = spawn(entry_point('sam-joy'), '--ros-args', '-p', f'dev:={dev}', '-p', 'retry_interval_s:=0.1',
                     name='sam-joy')
    # the device is not there yet: a clear message, and the node keeps retrying
    joy_proc.wait_for_output(rf'cannot open joystick {dev}: no such device.*retrying every 0.1 s', 30.0)
    teleop = spawn(entry_point('sam-teleop'), '--ros-args', '-p', 'scale_linear.y:=0.2', '-p', 'max_lead_m:=0.0',
                   name='sam-teleop')
    teleop.wait_for_output(r'teleop: hold button', 30.0)

    tester = rclpy.create_node('e2e_tester', context=ros_context)
    targets: list[PoseStamped] = []
    tester.create_subscription(PoseStamped, '/sam/ee/target_pose', targets.append, RECORD_QOS)
    state_pub = tester.create_publisher(WbcState, '/sam/wbc/state', STATE_QOS)
    state = WbcState()
    state.header.frame_id = 'hook'
    state.platform_position.z = -0.9
    state.ee_pose.position.x, state.ee_pose.position.z = -0.7, -1.7
    state.ee_pose.orientation.w = 1.0
    tester.create_timer(0.02, lambda: state_pub.publish(state))
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(tester)
    w = -1
    try:
        spin_until(ex, lambda: targets, 30.0, message='the anchored target')
        os.mkfifo(dev)  # plug in
        w = open_writer(dev, 10.0, spin=lambda: ex.spin_once(timeout_sec=0.01))
        os.write(w, xbox_init())
        spin_until(ex, lambda: 'opened joystick' in joy_proc.output(), 10.0, message='sam-joy to open the device')
        # hold LB and push the left stick fully left (kernel -32767 on axis 0 -> Joy +1 -> +y)
        os.write(w, events_bytes([JsEvent(10, 1, B, 4), JsEvent(10, -32767, A, 0)]))
        spin_until(ex, lambda: targets[-1].pose.position.y > 0.03, 20.0, message='the target to move +y')
        p = targets[-1].pose.position
        assert p.x == pytest.approx(-0.7, abs=1e-9) and p.z == pytest.approx(-1.7, abs=1e-9)
        # release LB: holds (autorepeat keeps /joy alive, so this is the deadman, not the timeout)
        os.write(w, JsEvent(20, 0, B, 4).pack())
        spin_for(ex, 0.3)  # the release reaches sam-teleop, targets in flight arrive
        held = targets[-1].pose.position.y
        spin_for(ex, 0.5)
        assert targets[-1].pose.position.y == pytest.approx(held, abs=1e-12)
        assert 'timeout' not in teleop.output()
        assert np.isfinite(held)
    finally:
        if w >= 0:
            os.close(w)
        ex.shutdown()
        tester.destroy_node()
    assert teleop.stop() == 0
    assert joy_proc.stop() == 0
