"""``sam-joy``: Linux joystick device -> ``/sam/joy`` (sensor_msgs/Joy), for installs without ROS ``joy``.

Thin rclpy wrapper around :class:`sam_wbc.joy.JoystickReader`, which runs in its own thread
(it blocks in ``select`` on the device; the executor only serves parameters and diagnostics).
Parameters are named like ``joy_node``'s: ``dev``, ``deadzone``, ``autorepeat_rate``,
``coalesce_interval_ms``.

Topics:

- pub ``joy`` sensor_msgs/Joy (reliable, depth 10, as ROS ``joy_node``), relative: under the
  namespace (default ``/sam``, ``-r __ns:=/sam2`` moves it), where that robot's sam-teleop listens
- pub ``/diagnostics`` diagnostic_msgs/DiagnosticArray

Parameters (name, default: description with the unit in brackets):

- ``dev`` '/dev/input/js0': joystick device (Linux joydev, /dev/input/jsN)
- ``deadzone`` 0.05: axis deadzone as a fraction of full deflection [-], [0, 1); values beyond it are
  rescaled
- ``autorepeat_rate`` 20.0: re-publish the unchanged state at this rate [Hz], [0, 1000]; 0 = only on
  change
- ``coalesce_interval_ms`` 1: combine axis events arriving within this interval into one message [ms],
  [0, 1000]
- ``retry_interval_s`` 1.0: retry period while the device is missing or lost [s], (0, 60]
- ``frame_id`` 'joy': header.frame_id of the published Joy messages

Services: none.
"""

from __future__ import annotations

import sys
import threading
import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.node import Node
from sam_node import NAMESPACE
from sam_node.cli import run_node
from sam_node.diagnostics import diagnostic
from sam_node.params import ParamSpec, ParamTable, install_param_validation
from sam_node.sent import CountedPublisher
from sensor_msgs.msg import Joy

from .joy import JoyConfig, JoySample, JoystickReader, ReaderStatus
from .errors import ParameterError, TeleopError
from .teleop_node import JOY_QOS, JOY_TOPIC

#: Repeats of the same device failure are logged at most this often [s].
REPEAT_LOG_S = 10.0


def joy_specs() -> list[ParamSpec]:
    d = JoyConfig()
    return [
        ParamSpec('dev', '/dev/input/js0', 'str', 'joystick device (Linux joydev, /dev/input/jsN)', read_only=True),
        ParamSpec('deadzone', d.deadzone, 'float',
                  'axis deadzone as a fraction of full deflection [-], [0, 1); values beyond it are rescaled'),
        ParamSpec('autorepeat_rate', d.autorepeat_rate, 'float',
                  're-publish the unchanged state at this rate [Hz], [0, 1000]; 0 = only on change'),
        ParamSpec('coalesce_interval_ms', d.coalesce_interval_ms, 'int',
                  'combine axis events arriving within this interval into one message [ms], [0, 1000]'),
        ParamSpec('retry_interval_s', 1.0, 'float', 'retry period while the device is missing or lost [s], (0, 60]',
                  read_only=True),
        ParamSpec('frame_id', 'joy', 'str', 'header.frame_id of the published Joy messages', read_only=True),
    ]


def joy_config(v: dict[str, Any]) -> JoyConfig:
    if not v['dev']:
        raise ParameterError('dev', v['dev'], 'a device path such as /dev/input/js0')
    if not 0.0 < v['retry_interval_s'] <= 60.0:
        raise ParameterError('retry_interval_s', v['retry_interval_s'], '(0, 60] s')
    return JoyConfig(deadzone=v['deadzone'], autorepeat_rate=v['autorepeat_rate'],
                     coalesce_interval_ms=v['coalesce_interval_ms'])


class JoyNode(Node):
    """Publishes the joystick at ``dev`` on ``joy`` (under the namespace); see the module docstring and README."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('sam_joy', namespace=kwargs.pop('namespace', NAMESPACE), **kwargs)
        self.params = ParamTable(self, joy_specs(), ParameterError)
        values = self.params.values()
        config = joy_config(values)
        self.dev, self.frame_id = values['dev'], values['frame_id']
        self.pub = self.create_publisher(Joy, JOY_TOPIC, JOY_QOS, publisher_class=CountedPublisher)
        self.diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self._status = ReaderStatus('unavailable', f'not opened {self.dev} yet')
        self._repeat_logged = -1e9
        self.reader = JoystickReader(self.dev, config, self._publish, on_status=self._on_status,
                                     retry_interval_s=values['retry_interval_s'])
        install_param_validation(self, self.params, joy_config, self._apply, errors=(TeleopError,))
        self.create_timer(1.0, self._on_diagnostics)
        self._thread = threading.Thread(target=self.reader.run, name='sam-joy-reader', daemon=True)
        self._thread.start()

    def _publish(self, sample: JoySample) -> None:
        msg = Joy()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = self.frame_id
        msg.axes = [float(a) for a in sample.axes]
        msg.buttons = [int(b) for b in sample.buttons]
        self.pub.publish(msg)

    def _on_status(self, status: ReaderStatus) -> None:
        self._status = status
        log = self.get_logger()
        if status.kind == 'opened':
            log.info(status.message)
        elif status.first:
            log.error(status.message)
            self._repeat_logged = self._wall()
        elif self._wall() - self._repeat_logged >= REPEAT_LOG_S:
            log.error(f'still: {status.message}')
            self._repeat_logged = self._wall()

    @staticmethod
    def _wall() -> float:
        return time.monotonic()

    def _apply(self, config: JoyConfig, changed: frozenset[str]) -> None:
        # Attribute assignment is atomic: the reader thread sees either the old or the new config.
        self.reader.config = config
        state = self.reader.state
        if state is not None:
            state.config = config

    def _on_diagnostics(self) -> None:
        ok = self.reader.connected
        self.diag_pub.publish(diagnostic(
            self, DiagnosticStatus.OK if ok else DiagnosticStatus.ERROR,
            f'joystick {self.dev} connected' if ok else self._status.message,
            {'dev': self.dev, 'opened': self.reader.opened, 'samples': self.reader.samples}))

    def destroy_node(self) -> None:
        self.reader.stop()
        self._thread.join(timeout=2.0)
        self.reader.close()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    return run_node('sam-joy', JoyNode, (), args, __doc__, error_code=2)


if __name__ == '__main__':
    sys.exit(main())
