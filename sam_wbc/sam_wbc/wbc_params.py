"""sam-wbc's parameters: the node's own (:func:`node_specs`, checked by :func:`node_values`) and
the controller's gains (:data:`GAIN_PARAMETERS`, :class:`~sam_wbc.config.WbcConfig` fields, checked
by it), one :mod:`sam_node.params` table (:func:`wbc_specs`)."""

from __future__ import annotations

from typing import Any

import numpy as np
from sam_node.params import ParamSpec
from sam_node.realtime import MAX_PRIORITY, validate_priority

from .config import WbcConfig
from .errors import WbcConfigError
from .reference_check import JUMP_TOLERANCE_M, STAMP_TOLERANCE_S
from .target_ramp import RAMP_ANGULAR_SPEED_RPS, RAMP_SPEED_MPS

#: Default stale-joint-state timeout [s]. It detects a dead arm driver, not jitter: the simulator
#: (and the LWR's FRI) publish at 1 kHz, but on a loaded machine without dedicated cores an rclpy
#: process can be descheduled for up to ~0.1 s, and after such a stall the timer can run before the
#: joint-state callback already waiting in the queue. 0.2 s is twice such a stall and still a
#: 200-sample loss at 1 kHz; on the robot (real-time kernel, dedicated cores) 0.02 s is appropriate.
JOINT_STATE_TIMEOUT_S = 0.2
#: longest reference latency the admittance replay covers [s] (0.5 s: twice the stalls of
#: sam-admittance on a loaded machine, ~0.25 s; a reference older than the bound is used as is,
#: uncompensated, and the stiff COM loop rings on it. A long history costs nothing per cycle: a
#: replay runs only when a reference disagrees with the prediction, at worst max_replay_s *
#: rate_hz admittance steps once, after a reset of sam-admittance.)
MAX_REPLAY_S = 0.5

#: WbcConfig fields exposed as parameters, with their descriptions (units).
GAIN_PARAMETERS: dict[str, str] = {
    'ee_stiffness': 'task 1 stiffness x y z [N/m], rx ry rz [N m/rad]',
    'ee_damping': 'task 1 damping x y z [N s/m], rx ry rz [N m s/rad]',
    'com_stiffness': 'task 2 (COM) stiffness [N/m]',
    'com_damping': 'task 2 (COM) damping [N s/m]',
    'elbow_stiffness': 'task 3 (arm joint 3) stiffness [N m/rad], 0 = pure damping',
    'elbow_damping': 'task 3 (arm joint 3) damping [N m s/rad]',
    'com_task_enabled': 'COM task on; false = winches off (platform locked, tau_p = 0)',
    'target_velocity_feedforward': 'track the EE target stream\'s velocity (from its stamps); false = regulation',
    'com_target_xy': 'horizontal COM target relative to the hook [m]',
    'com_height': 'COM height target in hook [m]; NaN = hold the start value',
    'com_target_rate_mps': 'speed of the COM target from the measured start COM to its goal [m/s]; 0 = a step',
    'pivot_threshold': 'regularise when the smallest pivot of J M^-1 J^T is below this [1/kg]',
    'regularization': 'maximal damping added to J M^-1 J^T near singularities [1/kg]',
    'ee_workspace_min': 'EE target box, lower corner in hook [m]',
    'ee_workspace_max': 'EE target box, upper corner in hook [m]',
    'ee_max_reach': 'max distance of an EE target from the shoulder (joint 2) [m]',
    'quaternion_tolerance': 'accepted | |q| - 1 | of target quaternions [-]',
}

def node_specs() -> list[ParamSpec]:
    """The node's own parameters (not the controller's gains)."""
    return [
        ParamSpec('rate_hz', 1000.0, 'float', 'control rate [Hz] (trigger = timer)', read_only=True),
        ParamSpec('trigger', 'timer', 'str', "'timer' (rate_hz) or 'joint_state' (each message)", read_only=True),
        ParamSpec('joint_state_timeout_s', JOINT_STATE_TIMEOUT_S, 'float',
                  'joint states older than this [s] -> gravity-compensation hold'),
        ParamSpec('platform_timeout_s', 0.2, 'float', 'platform reference older than this [s] -> treated as at rest'),
        ParamSpec('latency_compensation', True, 'bool',
                  'replay the admittance over the forces sent after the reference stamp'),
        ParamSpec('max_replay_s', MAX_REPLAY_S, 'float', 'longest reference latency replayed [s]', read_only=True),
        ParamSpec('start_reference_timeout_s', 10.0, 'float',
                  "sim time: wall time the first step waits for sam-admittance's start reference [s], "
                  '0..600; 0 = no wait (no admittance in the graph)'),
        ParamSpec('reference_jump_tolerance_m', JUMP_TOLERANCE_M, 'float',
                  'platform reference: allowed travel beyond the admittance speed limit between two '
                  'references [m], 0..0.5 (sam_wbc.reference_check)'),
        ParamSpec('reference_stamp_tolerance_s', STAMP_TOLERANCE_S, 'float',
                  "platform reference: largest distance of its stamp from the node's clock or the joint "
                  'states\' stamps [s], 0..3600; 0 = stamps not checked'),
        ParamSpec('target_ramp_speed_mps', RAMP_SPEED_MPS, 'float',
                  'after a start or a hold: largest speed closing the gap between the hold pose and a far '
                  'first target [m/s], 0 < value <= 1 (sam_wbc.target_ramp)'),
        ParamSpec('target_ramp_angular_speed_rps', RAMP_ANGULAR_SPEED_RPS, 'float',
                  'after a start or a hold: largest angular speed closing the orientation gap [rad/s], '
                  '0 < value <= 5'),
        ParamSpec('state_decimation', 10, 'int', 'publish wbc/state every N steps [-]'),
        ParamSpec('log_throttle_s', 1.0, 'float', 'minimum period of repeated warnings [s]'),
        ParamSpec('realtime_priority', 0, 'int',
                  f'SCHED_FIFO priority of the whole process, 1..{MAX_PRIORITY}; 0 = normal scheduling',
                  read_only=True),
    ]


def gain_specs(defaults: WbcConfig) -> list[ParamSpec]:
    """The controller's gains as parameters, their defaults from ``defaults`` (checked by
    :class:`~sam_wbc.config.WbcConfig`; NaN has a meaning in some, e.g. ``com_height``)."""
    specs = []
    for name, text in GAIN_PARAMETERS.items():
        value = getattr(defaults, name)
        if isinstance(value, np.ndarray):
            value = [float(v) for v in value]
        kind = 'bool' if isinstance(value, bool) else 'float_array' if isinstance(value, list) else 'float'
        specs.append(ParamSpec(name, value, kind, text, finite=False))
    return specs


def wbc_specs(defaults: WbcConfig) -> list[ParamSpec]:
    """Every parameter of sam-wbc: the node's own, then the gains."""
    return node_specs() + gain_specs(defaults)


def node_values(values: dict[str, Any]) -> dict[str, Any]:
    """The node's own parameters out of ``values`` (coerced by the table), checked; raises
    :class:`WbcConfigError` naming the first one out of its range."""
    p = {s.name: values[s.name] for s in node_specs()}
    if not 1.0 <= p['rate_hz'] <= 5000.0:
        raise WbcConfigError('rate_hz', p['rate_hz'], '1 .. 5000 Hz')
    if p['trigger'] not in ('timer', 'joint_state'):
        raise WbcConfigError('trigger', p['trigger'], "'timer' or 'joint_state'")
    for name in ('joint_state_timeout_s', 'platform_timeout_s', 'log_throttle_s', 'max_replay_s'):
        if not 0.0 < p[name] <= 60.0:
            raise WbcConfigError(name, p[name], '0 < value <= 60 s')
    if not 0.0 <= p['reference_jump_tolerance_m'] <= 0.5:
        raise WbcConfigError('reference_jump_tolerance_m', p['reference_jump_tolerance_m'], '0..0.5 m')
    if not 0.0 <= p['reference_stamp_tolerance_s'] <= 3600.0:
        raise WbcConfigError('reference_stamp_tolerance_s', p['reference_stamp_tolerance_s'], '0..3600 s')
    if not 0.0 < p['target_ramp_speed_mps'] <= 1.0:
        raise WbcConfigError('target_ramp_speed_mps', p['target_ramp_speed_mps'], '0 < value <= 1 m/s')
    if not 0.0 < p['target_ramp_angular_speed_rps'] <= 5.0:
        raise WbcConfigError('target_ramp_angular_speed_rps', p['target_ramp_angular_speed_rps'],
                             '0 < value <= 5 rad/s')
    if p['state_decimation'] < 1:
        raise WbcConfigError('state_decimation', p['state_decimation'], 'an integer >= 1')
    if not 0.0 <= p['start_reference_timeout_s'] <= 600.0:
        raise WbcConfigError('start_reference_timeout_s', p['start_reference_timeout_s'], '0..600 s')
    try:
        validate_priority(p['realtime_priority'])
    except ValueError as exc:
        raise WbcConfigError('realtime_priority', p['realtime_priority'], str(exc)) from None
    return p
