"""sam-sim's settings: its parameters (:func:`sim_specs`, declared through :mod:`sam_node.params`)
and the frozen :class:`SimSettings` they make once validated (:func:`build_settings`).

Every setting but the two dampings is fixed at start-up (read-only); a refusal is one
:class:`~sam_sim.errors.SimConfigError` naming the parameter, its value and what is accepted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from sam_node.params import ParamSpec
from sam_node.realtime import MAX_PRIORITY, validate_priority

from .errors import SimConfigError
from .fault_injection import PARAMETER as INJECT_FAULT
from .simulator import Disturbances, HoldSettings
from .winches import CAN_DEFAULT_CHANNELS, WINCH_KINDS

MODES = ('real_time', 'lockstep')


@dataclass(frozen=True)
class SimSettings:
    """The simulator's validated settings (the parameters of the same names; see the node's docstring)."""

    mode: str
    rate_hz: float
    duration_s: float
    lockstep_timeout_s: float
    lockstep_startup_timeout_s: float
    start_paused: bool
    progress_period_s: float
    hold: HoldSettings
    winches: str
    can_interface: str
    can_channel: str
    initial_arm_position: np.ndarray
    initial_platform_position: np.ndarray
    #: None: the IK of ``initial_platform_position``
    initial_cable_lengths: np.ndarray | None
    #: None: the static equilibrium
    initial_pendulum: np.ndarray | None
    crane_damping: float
    hook_damping: float
    disturbances: Disturbances
    max_catch_up_s: float
    can_sync_queue: bool
    overrun_report_period_s: float
    realtime_priority: int
    imu_rate_hz: float
    ground_truth_rate_hz: float


def sim_specs(cfg: Any) -> list[ParamSpec]:
    """sam-sim's parameters, defaults from the robot description ``cfg``; read-only unless stated."""
    return [
        ParamSpec('mode', 'real_time', 'str', f'stepping mode: {" | ".join(MODES)}', read_only=True),
        ParamSpec('rate_hz', 1000.0, 'float', 'physics step rate [Hz], in [100, 10000]', read_only=True),
        ParamSpec('duration_s', -1.0, 'float', 'stop after this much sim time [s] (-1: run until shut down)', read_only=True),
        ParamSpec('lockstep_timeout_s', 10.0, 'float', 'lockstep: wall time to wait for one input of a step (the effort '
                  "command, the CAN master's SYNC) before the run stops with an error "
                  'naming it [s], > 0', read_only=True),
        ParamSpec('lockstep_startup_timeout_s', 60.0, 'float', 'lockstep: wall time to wait for a controller (and the CAN '
                  "master's first SYNC) at t = 0 [s], > 0", read_only=True),
        ParamSpec('start_paused', False, 'bool', 'lockstep: at t = 0 also wait for a call of ~/start (std_srvs/Trigger), '
                  'e.g. until a recorder has subscribed to every topic', read_only=True),
        ParamSpec('progress_period_s', 5.0, 'float', 'lockstep: a progress line (sim time, steps, real-time factor) every '
                  'this many seconds of wall time [s]; 0 = none', read_only=True),
        ParamSpec('command_timeout_s', 0.05, 'float', 'effort command older than this (sim time) is stale -> hold [s], > 0', read_only=True),
        ParamSpec('hold_stiffness', 100.0, 'float', 'hold law: joint stiffness around the held pose [N m/rad], >= 0', read_only=True),
        ParamSpec('hold_damping', 10.0, 'float', 'hold law: joint damping [N m s/rad], >= 0', read_only=True),
        ParamSpec('winches', 'epos4', 'str', f'winch back-end: {" | ".join(WINCH_KINDS)} (epos4 = emulated drives on CAN)', read_only=True),
        ParamSpec('can_interface', 'virtual', 'str', f'CAN bus of the emulated drives: {" | ".join(CAN_DEFAULT_CHANNELS)}', read_only=True),
        ParamSpec('can_channel', '', 'str', 'CAN channel ("" = default: virtual "sam", udp_multicast '
                  f'"{CAN_DEFAULT_CHANNELS["udp_multicast"]}" (GROUP:PORT), remote '
                  f'"{CAN_DEFAULT_CHANNELS["remote"]}", socketcan "can0")', read_only=True),
        ParamSpec('initial_arm_position', list(cfg.arm.home_position), 'float_array', 'arm q_1..q_7 at start [rad]', read_only=True),
        ParamSpec('initial_platform_position', list(cfg.platform.nominal_position), 'float_array', 'platform centre x_p relative to A at start, frame rigging [m] (used if no initial_cable_lengths)', read_only=True),
        ParamSpec('initial_cable_lengths', [0.0], 'float_array', 'cable lengths at start [m] ([0.0]: IK of initial_platform_position)', read_only=True),
        ParamSpec('initial_pendulum', [0.0], 'float_array', 'crane roll, pitch, hook roll, pitch at start [rad] '
                  '([0.0]: static equilibrium)', read_only=True),
        ParamSpec('crane_damping', cfg.crane.crane_damping, 'float', 'viscous damping at O [N m s/rad], >= 0', read_only=False),
        ParamSpec('hook_damping', cfg.crane.hook_damping, 'float', 'viscous damping at A [N m s/rad], >= 0', read_only=False),
        ParamSpec('ee_wrench', [0.0] * 6, 'float_array', 'external wrench at the EE, world axes: fx fy fz [N] tx ty tz [N m]', read_only=True),
        ParamSpec('ee_wrench_start_s', 0.0, 'float', 'sim time the EE wrench starts [s], >= 0', read_only=True),
        ParamSpec('ee_wrench_duration_s', -1.0, 'float', 'how long the EE wrench acts [s] (-1: forever)', read_only=True),
        ParamSpec('payload_mass', 0.0, 'float', 'payload picked up by the gripper [kg], in [0, 20]', read_only=True),
        ParamSpec('payload_time_s', -1.0, 'float', 'sim time the payload is picked up [s] (-1: never)', read_only=True),
        ParamSpec('payload_com', [0.0, 0.0, 0.0], 'float_array', 'payload COM in frame ee [m]', read_only=True),
        ParamSpec('max_catch_up_s', 0.25, 'float', 'real_time: a stall up to this long is caught up with back-to-back steps '
                  '(the drives replay the SYNC set-points received meanwhile); a longer '
                  'one re-anchors the schedule (sim time loses it) [s], in [0, 10]', read_only=True),
        ParamSpec('can_sync_queue', True, 'bool', 'real_time, winches:=epos4: the drives queue one set-point per SYNC and '
                  'steps wait for it (false: the last SYNC\'s set-point only, no wait; '
                  'stalls of the sim then fault the drives)', read_only=True),
        ParamSpec('overrun_report_period_s', 5.0, 'float', 'real_time: at most one overrun log line per this period, with '
                  'the count and the worst lateness [s], in [0.1, 3600]', read_only=True),
        ParamSpec('imu_rate_hz', 200.0, 'float', 'IMU publication rate [Hz], in (0, rate_hz]', read_only=True),
        ParamSpec('ground_truth_rate_hz', 100.0, 'float', 'ground truth publication rate [Hz], in (0, rate_hz]', read_only=True),
        ParamSpec('realtime_priority', 0, 'int', f'SCHED_FIFO priority of every thread of the process (physics, CAN, '
                  f'executor, DDS), 1..{MAX_PRIORITY}; 0 = normal scheduling', read_only=True),
        ParamSpec(INJECT_FAULT, '', 'str', 'run time, winches:=epos4: "<kind> <drive>" injects a fault into an '
                  'emulated drive (sam_sim.fault_injection), e.g. "following_error 2"; "" at start-up', read_only=False),
    ]


def build_settings(v: dict[str, Any], cfg: Any) -> SimSettings:
    """The parameter values ``v`` (coerced by :class:`sam_node.params.ParamTable`) as :class:`SimSettings`;
    raises :class:`SimConfigError` naming the first one out of its range."""
    s: dict[str, Any] = {}
    mode = v['mode']
    if mode not in MODES:
        raise SimConfigError('mode', mode, f'one of {list(MODES)}')
    s['mode'] = mode
    rate = float(v['rate_hz'])
    if not (math.isfinite(rate) and 100.0 <= rate <= 10000.0):
        raise SimConfigError('rate_hz', rate, 'a rate in [100, 10000] Hz')
    s['rate_hz'] = rate
    dur = float(v['duration_s'])
    if not (dur == -1.0 or (math.isfinite(dur) and dur > 0.0)):
        raise SimConfigError('duration_s', dur, 'a sim time > 0 s, or -1 (forever)')
    s['duration_s'] = dur
    lt = float(v['lockstep_timeout_s'])
    if not (math.isfinite(lt) and lt > 0.0):
        raise SimConfigError('lockstep_timeout_s', lt, 'a timeout > 0 s')
    s['lockstep_timeout_s'] = lt
    lst = float(v['lockstep_startup_timeout_s'])
    if not (math.isfinite(lst) and lst > 0.0):
        raise SimConfigError('lockstep_startup_timeout_s', lst, 'a timeout > 0 s')
    s['lockstep_startup_timeout_s'] = lst
    sp = v['start_paused']
    if not isinstance(sp, bool):
        raise SimConfigError('start_paused', sp, 'true or false')
    s['start_paused'] = sp
    pp = float(v['progress_period_s'])
    if not (math.isfinite(pp) and pp >= 0.0):
        raise SimConfigError('progress_period_s', pp, 'a period >= 0 s (0 = no progress lines)')
    s['progress_period_s'] = pp
    s['hold'] = HoldSettings(float(v['command_timeout_s']), float(v['hold_stiffness']),
                             float(v['hold_damping'])).validated()
    winches = v['winches']
    if winches not in WINCH_KINDS:
        raise SimConfigError('winches', winches, f'one of {list(WINCH_KINDS)}')
    s['winches'] = winches
    iface = v['can_interface']
    if iface not in CAN_DEFAULT_CHANNELS:
        raise SimConfigError('can_interface', iface, f'one of {list(CAN_DEFAULT_CHANNELS)}')
    s['can_interface'] = iface
    s['can_channel'] = str(v['can_channel']) or CAN_DEFAULT_CHANNELS[iface]
    if iface == 'udp_multicast':
        from sam_node.can_bus import CanBusError, parse_udp_channel

        try:
            parse_udp_channel(s['can_channel'])
        except CanBusError as exc:
            raise SimConfigError('can_channel', s['can_channel'], f'GROUP:PORT ({exc})') from None
    q_arm = np.asarray(v['initial_arm_position'], dtype=float)
    lim = cfg.arm.position_limit
    if q_arm.shape != (7,) or not np.all(np.isfinite(q_arm)) or np.any(np.abs(q_arm) > lim):
        raise SimConfigError('initial_arm_position', q_arm.tolist(),
                             f'7 angles within +-{np.round(lim, 3).tolist()} rad')
    s['initial_arm_position'] = q_arm
    x_p = np.asarray(v['initial_platform_position'], dtype=float)
    lo, hi = cfg.platform.workspace_min, cfg.platform.workspace_max
    if x_p.shape != (3,) or not np.all(np.isfinite(x_p)) or np.any(x_p < lo) or np.any(x_p > hi):
        raise SimConfigError('initial_platform_position', x_p.tolist(),
                             f'3 coordinates within {lo.tolist()}..{hi.tolist()} m')
    s['initial_platform_position'] = x_p
    cl = np.asarray(v['initial_cable_lengths'], dtype=float)
    if cl.tolist() == [0.0]:
        s['initial_cable_lengths'] = None
    elif cl.shape != (3,) or not np.all((cl >= cfg.cable.length_min) & (cl <= cfg.cable.length_max)):
        raise SimConfigError('initial_cable_lengths', cl.tolist(),
                             f'3 lengths in [{cfg.cable.length_min}, {cfg.cable.length_max}] m, '
                             'or [0.0]')
    else:
        s['initial_cable_lengths'] = cl
    pend = np.asarray(v['initial_pendulum'], dtype=float)
    if pend.tolist() == [0.0]:
        s['initial_pendulum'] = None
    elif pend.shape != (4,) or not np.all(np.abs(pend) < 1.0):
        raise SimConfigError('initial_pendulum', pend.tolist(), '4 angles in (-1, 1) rad, or [0.0]')
    else:
        s['initial_pendulum'] = pend
    for name in ('crane_damping', 'hook_damping'):
        x = float(v[name])
        if not (math.isfinite(x) and x >= 0.0):
            raise SimConfigError(name, x, 'a finite damping >= 0 N m s/rad')
        s[name] = x
    wrench = np.asarray(v['ee_wrench'], dtype=float)
    if wrench.shape != (6,) or not np.all(np.isfinite(wrench)):
        raise SimConfigError('ee_wrench', wrench.tolist(), '6 finite numbers [N, N m]')
    dur_w = float(v['ee_wrench_duration_s'])
    t_pay = float(v['payload_time_s'])
    com = np.asarray(v['payload_com'], dtype=float)
    if com.shape != (3,):
        raise SimConfigError('payload_com', com.tolist(), '3 finite numbers [m]')
    s['disturbances'] = Disturbances(
        ee_wrench=wrench, ee_wrench_start_s=float(v['ee_wrench_start_s']),
        ee_wrench_duration_s=math.inf if dur_w == -1.0 else dur_w,
        payload_mass=float(v['payload_mass']), payload_time_s=math.inf if t_pay == -1.0 else t_pay,
        payload_com_ee=com).validated()
    mc = float(v['max_catch_up_s'])
    if not (math.isfinite(mc) and 0.0 <= mc <= 10.0):
        raise SimConfigError('max_catch_up_s', mc, 'a time in [0, 10] s')
    s['max_catch_up_s'] = mc
    q = v['can_sync_queue']
    if not isinstance(q, bool):
        raise SimConfigError('can_sync_queue', q, 'true or false')
    s['can_sync_queue'] = q
    orp = float(v['overrun_report_period_s'])
    if not (math.isfinite(orp) and 0.1 <= orp <= 3600.0):
        raise SimConfigError('overrun_report_period_s', orp, 'a period in [0.1, 3600] s')
    s['overrun_report_period_s'] = orp
    prio = v['realtime_priority']
    try:
        s['realtime_priority'] = validate_priority(prio)
    except ValueError:
        raise SimConfigError('realtime_priority', prio, f'0 (normal scheduling) or 1..{MAX_PRIORITY}') from None
    for name in ('imu_rate_hz', 'ground_truth_rate_hz'):
        x = float(v[name])
        if not (math.isfinite(x) and 0.0 < x <= rate):
            raise SimConfigError(name, x, f'a rate in (0, rate_hz = {rate}] Hz')
        s[name] = x
    if v.get(INJECT_FAULT, ''):
        raise SimConfigError(INJECT_FAULT, v[INJECT_FAULT], '"" at start-up (a fault is injected at run time)')
    return SimSettings(**s)
