"""``sam-sim``: the simulator of SAM as a ROS 2 node (a thin wrapper around :mod:`sam_sim.simulator`).

The suspended platform, the 7-DOF arm and the three winches (emulated EPOS4 drives on CAN, or
no CAN at all), stepped at a fixed rate; stamps are sim time. Names are relative (default
namespace /sam; -r __ns:=/robot2 moves them).

Topics:
  pub  arm/joint_states   sensor_msgs/JointState      lwr_joint_1..7: q [rad], dq [rad/s], applied tau [N m]; every step
  pub  platform/imu       sensor_msgs/Imu             frame platform, best effort; at imu_rate_hz
  pub  sim/ground_truth   sam_msgs/SimGroundTruth     frame world; at ground_truth_rate_hz
  pub  /clock             rosgraph_msgs/Clock         sim time; lockstep: every step (before the joint state),
                          real_time: every step while subscribed (checked every CLOCK_CHECK_STEPS steps)
  pub  /diagnostics       diagnostic_msgs/DiagnosticArray  1 Hz: mode, sim time, real-time factor, overruns
                          (count, per minute, worst lateness, re-anchors, sim time lost), step CPU [us],
                          process CPU [%], drive error codes, CAN set-point backlog / resyncs / drops /
                          gaps, SYNC wait, lockstep timeouts, holds, rejected commands, steps since
                          the first effort command and how many of them had no fresh one
                          (command_steps, commands_missed: the controller's missed cycles), and the
                          wall-clock interval between effort commands over the last 60 s
                          (command_interval_ms_p50 / _p99 / _max: its cycle time as the arm receives it)
  sub  arm/effort_command sensor_msgs/JointState      name + effort [N m]; missing or stale -> the arm holds
  sub  winch/command      sam_msgs/WinchCommand       only with winches:=ideal (lengths [m], rates [m/s])
  sub  /diagnostics       diagnostic_msgs/DiagnosticArray  lockstep: names a node stamping on another clock

Parameters (name, default, unit; read-only after start-up except the two dampings):
  mode                        real_time      real_time | lockstep (below)
  rate_hz                     1000.0         physics step rate [Hz], 100..10000
  duration_s                  -1.0           stop after this sim time [s]; -1 = run until shut down
  max_catch_up_s              0.25           real_time: stall caught up with back-to-back steps up to this [s]
  can_sync_queue              true           real_time + epos4: queue SYNC set-points, steps wait for them
  overrun_report_period_s     5.0            real_time: one overrun log line per this period [s]
  lockstep_timeout_s          10.0           lockstep: wall time to wait for one input of a step; past it the
                                             run stops with an error naming the input (exit code 1) [s]
  lockstep_startup_timeout_s  60.0           lockstep: wall time to wait at t = 0 for the graph [s]
  start_paused                false          lockstep: at t = 0 also wait for a call of ~/start (a recorder
                                             subscribed first: the bag holds the run from its first step)
  progress_period_s           5.0            lockstep: a progress line every this many s of wall time; 0 = none
  command_timeout_s           0.05           effort command older than this (sim time) -> hold [s]
  hold_stiffness              100.0          hold law stiffness [N m/rad] (0: gravity compensation only)
  hold_damping                10.0           hold law damping [N m s/rad]
  winches                     epos4          epos4 (emulated drives on CAN) | frozen (brakes on) | ideal (no CAN)
  can_interface               virtual        virtual (in-process) | remote (sam-can-hub) | socketcan
  can_channel                 ""             "" = sam / ws://127.0.0.1:54701/ / can0 per interface
  initial_arm_position        arm.home_position   q_1..q_7 [rad], within the joint limits
  initial_platform_position   platform.nominal_position   x_p [m] (frame rigging), in the workspace
  initial_cable_lengths       [0.0]          [m]; [0.0] = IK of initial_platform_position
  initial_pendulum            [0.0]          crane roll, pitch, hook roll, pitch [rad]; [0.0] = equilibrium
  crane_damping, hook_damping sam.yaml       viscous damping at O and A [N m s/rad], >= 0, settable
  ee_wrench                   6 x 0.0        external wrench at the EE, world axes [N, N m]
  ee_wrench_start_s           0.0            [s] sim time
  ee_wrench_duration_s        -1.0           [s]; -1 = forever
  payload_mass                0.0            payload gripped [kg], 0..20
  payload_time_s              -1.0           sim time of the pick-up [s]; -1 = never
  payload_com                 3 x 0.0        payload COM in frame ee [m]
  imu_rate_hz                 200.0          [Hz], <= rate_hz; exact on average (500 / 200: every 2nd or 3rd step)
  ground_truth_rate_hz        100.0          [Hz], <= rate_hz
  realtime_priority           0              SCHED_FIFO priority (1..98) of every thread; 0 = normal scheduling
                                             (needs root or CAP_SYS_NICE, else a warning)
An invalid value stops the node at start-up naming the parameter and its range (exit code 1).

Modes:
  real_time  steps at absolute wall-clock deadlines. A step that starts more than one period
             late is an overrun (one log line per overrun_report_period_s with the count and the
             worst lateness). A stall up to max_catch_up_s is caught up with back-to-back steps;
             a longer one re-anchors the schedule (sim time loses it; reported). With
             winches:=epos4 the drives queue one CSP set-point per SYNC and play one per
             interpolation period of sim time, and a step waits (up to 40 ms) for the SYNC of
             its period: a stalled sim replays the real set-point sequence instead of faulting
             the drives, while set-points the motor cannot follow (a jump, a jam) still fault.
  lockstep   simulation time for the whole graph: this node owns /clock, every other node runs
             with use_sim_time. At t = 0 it waits for a controller (and, with winches:=epos4, for
             the CAN master's first SYNC: sam-winch-driver with use_sim_time cycles on /clock;
             with start_paused, for a call of the service ~/start, std_srvs/Trigger);
             then, after publishing /clock and the state of step k, it steps only once (a) an
             effort command answering that state has arrived (stamped with it, or unstamped; a
             reply to an older state answers none) and (b) with the emulated drives, the
             master's SYNC of that period has reached every drive (one per 0x60C2 period, the
             slots at whole multiples of it). The drives' bus timers count sim time. No cycle can
             be missed; the graph runs as fast as it answers (progress lines say how fast).
             While a step waits, its /clock is published again every 0.2 s (a node whose
             subscription matched after the first one was sent still gets it).
             Waiting longer than a second names the input in the log and in /diagnostics
             (waiting_for); past lockstep_timeout_s the run stops with an error naming it. A node
             stamping /diagnostics on another clock (started without use_sim_time) is named once
             in the log and on /diagnostics (wrong_clock). With a
             deterministic controller two runs are bit-identical (the end-of-run log prints a
             SHA-256 digest).

The physics runs in its own thread; the executor (main thread) serves the subscriptions.

Run (one per terminal): sam-can-hub; sam-sim --ros-args -p can_interface:=remote -p rate_hz:=500.0;
sam-winch-driver --ros-args -p interface:=remote -p channel:=ws://127.0.0.1:54701/ -p auto_enable:=true
-p sync_period_s:=0.002. Without CAN: sam-sim --ros-args -p winches:=ideal.
"""

from __future__ import annotations

import hashlib
import math
import sys
import threading
import time
from fractions import Fraction
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import (
    FloatingPointRange,
    ParameterDescriptor,
    ParameterType,
    SetParametersResult,
)
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sam_node import NAMESPACE
from sam_node.cli import run_node
from sam_node.sent import CountedPublisher, sent_values
from sam_node.wire import FixedLayout, RawInput
from sam_node.realtime import (
    MAX_PRIORITY,
    make_node_realtime,
    validate_priority,
)
from sensor_msgs.msg import Imu, JointState
from std_srvs.srv import Trigger

from sam_description import Rigging, RiggingError, load_config
from sam_msgs.msg import SimGroundTruth, WinchCommand

from .errors import SimConfigError, SimError, SimInputError
from .physics import PhysicsParams, SamPhysics
from .simulator import Disturbances, HoldSettings, Simulator
from .winches import (
    CAN_DEFAULT_CHANNELS,
    WINCH_KINDS,
    FrozenWinches,
    IdealWinches,
    WinchBackend,
    open_epos4_bank,
)

MODES = ('real_time', 'lockstep')


def _ratio(rate_hz: float, step_rate_hz: float) -> tuple[int, int]:
    """``rate_hz / step_rate_hz`` as an exact fraction (numerator, denominator)."""
    r = Fraction(rate_hz).limit_denominator(10**6) / Fraction(step_rate_hz).limit_denominator(10**6)
    return r.numerator, r.denominator


def _ticks(k: int, ratio: tuple[int, int]) -> bool:
    """True at step ``k`` when a stream at ``ratio`` of the step rate is due (integer arithmetic)."""
    n, d = ratio
    return k == 0 or (k * n) // d != ((k - 1) * n) // d
#: real_time with the emulated drives: longest wait of a step for the drives' SYNC set-point [s].
#: Below the drives' stall credit (Epos4Drive.STALL_S): waiting for a silent master must not
#: hide it from their heartbeat supervision.
SYNC_WAIT_MAX_S = 0.04
#: real_time with the emulated drives: more queued set-points than this while on schedule are
#: stale (delivered after a re-anchor, or in a burst) and dropped; fewer are drained.
STALE_BACKLOG = 10
#: the window of the effort-command interval statistics in /diagnostics [s]
COMMAND_WINDOW_S = 60.0
#: lockstep: while a step waits for an input, its /clock is published again this often [s, wall]
CLOCK_REPEAT_S = 0.2
#: /clock is published while it has subscribers, looked up every this many steps (0.1 s at 500 Hz):
#: a node started with use_sim_time gets its first clock within that.
CLOCK_CHECK_STEPS = 50
_THROTTLE_S = 2.0


def _stamp(t_ns: int) -> Any:
    from builtin_interfaces.msg import Time

    sec, nanosec = divmod(int(t_ns), 1_000_000_000)
    return Time(sec=sec, nanosec=nanosec)


class SimNode(Node):
    """The ``sam_sim`` node. Build with ``SimNode(context=...)``; :meth:`start` launches the loop."""

    def __init__(self, *, context: Any = None, cli_args: list[str] | None = None, **kwargs: Any) -> None:
        kwargs.setdefault('namespace', NAMESPACE)
        super().__init__('sam_sim', context=context, cli_args=cli_args, **kwargs)
        self.cfg = load_config()
        self._last_log: dict[tuple[str, str, int], float] = {}
        self._declare_parameters()
        self._settings = self._read_settings()  # raises SimConfigError naming the parameter
        s = self._settings
        rig = Rigging.from_config(self.cfg)
        lengths = self._initial_lengths(rig)
        self._sim_t = 0.0  #: sim time of the current step [s]: the emulated drives' clock in lockstep
        self.winches = self._make_winches(lengths)
        try:
            physics = SamPhysics(self.winches, params=PhysicsParams(
                dt=1.0 / s['rate_hz'], crane_damping=s['crane_damping'], hook_damping=s['hook_damping']),
                q_arm=s['initial_arm_position'], pendulum=s['initial_pendulum'])
            self.sim = Simulator(physics, disturbances=s['disturbances'], hold=s['hold'])
        except BaseException:
            self._close_winches()
            raise
        self._dt_ns = round(physics.dt * 1e9)
        self._joint_names = list(self.cfg.arm.joint_names)
        self._lock = threading.Lock()
        self._state_ns = -1  # stamp of the last published state [ns of sim time]
        self._replied_ns = -2  # stamp of the state the last accepted lockstep command answers
        self.late_replies = 0
        self._cmd_seq = 0  # effort commands accepted so far
        self._cmd_seq_stepped = 0  # ... as of the previous step
        self.command_steps = 0  #: steps since the first effort command
        self.commands_missed = 0  #: of which no fresh effort command had arrived since the step before
        #: wall-clock intervals between accepted effort commands [ms], the last COMMAND_WINDOW_S of
        #: them (a ring): the controller's cycle time as the arm receives it
        self._cmd_intervals = np.zeros(max(1, int(COMMAND_WINDOW_S * float(self._settings['rate_hz']))))
        self._cmd_intervals_n = 0
        self._cmd_last_ns = 0
        self._cmd_cond = threading.Condition(self._lock)
        self._stop = threading.Event()
        self.finished = threading.Event()  #: set when ``duration_s`` of sim time has run
        self.overruns = 0  #: real-time steps that started more than one period late
        self.max_lateness = 0.0  #: worst start delay of a real-time step [s]
        self.reanchors = 0  #: times the schedule was re-anchored after a stall > max_catch_up_s
        self.time_lost_s = 0.0  #: wall time the re-anchors gave up (sim time is behind by this) [s]
        self.can_setpoints_dropped = 0  #: SYNC set-points the drives skipped at re-anchors / overflows
        self.sync_gaps = 0  #: steps taken without the drives' set-point (none came within SYNC_WAIT_MAX_S)
        self.sync_wait_s = 0.0  #: wall time the steps waited for the master's SYNCs [s]
        self.lockstep_timeouts = 0
        self.step_cpu_ns = 0  #: CPU of the physics thread in steps (physics, drives, publishing) [ns]
        self.step_count = 0
        self._diag_cpu = (0, 0, time.process_time(), time.monotonic())  # steps, step ns, process s, wall s
        self._fault_seen: dict[int, int] = {}
        self._window = [0, 0.0, -math.inf]  # overruns and worst lateness [s] since the last report, its time
        # Real time with the emulated drives: they advance in sim time while the driver's SYNCs
        # come in wall time. Queue one set-point per SYNC (replayed one per period when a stall is
        # caught up), bounded a little above the catch-up limit (the node resyncs first).
        self._queued = s['mode'] == 'real_time' and s['can_sync_queue'] and hasattr(self.winches, 'set_sync_queue')
        if self._queued:
            self.winches.set_sync_queue(s['max_catch_up_s'] + 0.1)  # type: ignore[attr-defined]
        self._thread: threading.Thread | None = None
        self._wall_start = 0.0
        self._lockstep = s['mode'] == 'lockstep'
        #: lockstep: what the current step waits for ('' = nothing)
        self.waiting_for = ''
        self.lockstep_wait_s = 0.0  #: wall time spent waiting for the graph's inputs [s]
        #: ... per input ('effort_command', 'sync') [s]
        self.lockstep_waits: dict[str, float] = {}
        self.failed = ''  #: why the run stopped on its own (lockstep: an input that never came)
        #: lockstep with the emulated drives: SYNC periods per step divisor (set at the first SYNC)
        self._sync_every = 0
        self._progress = (0.0, 0.0)  # wall [s], sim [s] at the last progress line

        best_effort = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
        counted = {'publisher_class': CountedPublisher}  # their counts go on /diagnostics (sent = recorded)
        self.pub_joints = self.create_publisher(JointState, 'arm/joint_states', 10, **counted)
        self.pub_imu = self.create_publisher(Imu, 'platform/imu', best_effort, **counted)
        self.pub_gt = self.create_publisher(SimGroundTruth, 'sim/ground_truth', 10, **counted)
        self.pub_clock = self.create_publisher(Clock, '/clock', 10, **counted)
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        # serialized: the fast path of sam_node.wire
        self.create_subscription(JointState, 'arm/effort_command', self._on_command_raw, 10, raw=True)
        #: the layout of the last accepted effort command and where its efforts go (None: in order)
        self._cmd_in = RawInput(JointState, 'effort')
        self._cmd_order: list[int] | None = None
        if isinstance(self.winches, IdealWinches):  # no CAN: the sim is the winch driver too
            self.create_subscription(WinchCommand, 'winch/command', self._on_winch_command, 10)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        #: lockstep: nodes seen stamping /diagnostics on another clock (started without use_sim_time)
        self.wrong_clock: set[str] = set()
        if self._lockstep:
            self.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics, 50)
        #: lockstep with start_paused: set by ~/start
        self._start_requested = threading.Event()
        if not s['start_paused']:
            self._start_requested.set()
        self.create_service(Trigger, '~/start', self._on_start)
        # the joint state, serialized once; each step writes its numbers into a copy
        self._js_layout = FixedLayout.of_message(JointState(name=self._joint_names, position=[0.0] * len(self._joint_names),
                                                            velocity=[0.0] * len(self._joint_names), effort=[0.0] * len(self._joint_names)))
        self._clock_msg = Clock()
        self._clock_subscribed = True  # until the first check (step 0)
        self._imu_msg = Imu()
        self._imu_msg.header.frame_id = 'platform'
        self._gt_msg = SimGroundTruth()
        self._gt_msg.header.frame_id = 'world'
        # decimation by step count: step k publishes when floor(k * f / rate_hz) advances, so the
        # average rate is f exactly also when rate_hz / f is not an integer (500 / 200: every 2nd
        # or 3rd step), not the nearest integer divisor's
        self._imu_ratio = _ratio(s['imu_rate_hz'], s['rate_hz'])
        self._gt_ratio = _ratio(s['ground_truth_rate_hz'], s['rate_hz'])
        self.create_timer(1.0, self._publish_diagnostics)

    def _throttled(self, level: str, text: str) -> None:
        """Log at most once per _THROTTLE_S per call site and level.

        rclpy's own ``throttle_duration_sec`` inspects the caller's frame on every call, too slow
        for a 1 kHz loop; this checks the clock first.
        """
        import sys as _sys

        frame = _sys._getframe(1)
        key = (level, frame.f_code.co_filename, frame.f_lineno)
        now = time.monotonic()
        if now - self._last_log.get(key, -math.inf) < _THROTTLE_S:
            return
        self._last_log[key] = now
        # one rclpy call site per severity (rclpy refuses a call site that changes severity)
        if level == 'error':
            self.get_logger().error(text)
        else:
            self.get_logger().warning(text)

    # ------------------------------------------------------------------ parameters
    def _declare_parameters(self) -> None:
        c = self.cfg
        d = self.declare_parameter

        def desc(text: str, *, read_only: bool = True, lo: float | None = None, hi: float | None = None,
                 kind: int | None = None) -> ParameterDescriptor:
            pd = ParameterDescriptor(description=text, read_only=read_only)
            if lo is not None and hi is not None:
                pd.floating_point_range = [FloatingPointRange(from_value=lo, to_value=hi, step=0.0)]
            if kind is not None:
                pd.type = kind
            return pd

        dbl_arr = ParameterType.PARAMETER_DOUBLE_ARRAY
        d('mode', 'real_time', desc(f'stepping mode: {" | ".join(MODES)}'))
        d('rate_hz', 1000.0, desc('physics step rate [Hz], in [100, 10000]'))
        d('duration_s', -1.0, desc('stop after this much sim time [s] (-1: run until shut down)'))
        d('lockstep_timeout_s', 10.0, desc('lockstep: wall time to wait for one input of a step (the effort '
                                           "command, the CAN master's SYNC) before the run stops with an error "
                                           'naming it [s], > 0'))
        d('lockstep_startup_timeout_s', 60.0, desc('lockstep: wall time to wait for a controller (and the CAN '
                                                   "master's first SYNC) at t = 0 [s], > 0"))
        d('start_paused', False, desc('lockstep: at t = 0 also wait for a call of ~/start (std_srvs/Trigger), '
                                      'e.g. until a recorder has subscribed to every topic'))
        d('progress_period_s', 5.0, desc('lockstep: a progress line (sim time, steps, real-time factor) every '
                                         'this many seconds of wall time [s]; 0 = none'))
        d('command_timeout_s', 0.05, desc('effort command older than this (sim time) is stale -> hold [s], > 0'))
        d('hold_stiffness', 100.0, desc('hold law: joint stiffness around the held pose [N m/rad], >= 0'))
        d('hold_damping', 10.0, desc('hold law: joint damping [N m s/rad], >= 0'))
        d('winches', 'epos4', desc(f'winch back-end: {" | ".join(WINCH_KINDS)} (epos4 = emulated drives on CAN)'))
        d('can_interface', 'virtual', desc(f'CAN bus of the emulated drives: {" | ".join(CAN_DEFAULT_CHANNELS)}'))
        d('can_channel', '', desc('CAN channel ("" = default: virtual "sam", remote '
                                  f'"{CAN_DEFAULT_CHANNELS["remote"]}", socketcan "can0")'))
        d('initial_arm_position', list(c.arm.home_position), desc('arm q_1..q_7 at start [rad]', kind=dbl_arr))
        d('initial_platform_position', list(c.platform.nominal_position),
          desc('platform centre x_p relative to A at start, frame rigging [m] (used if no initial_cable_lengths)',
               kind=dbl_arr))
        d('initial_cable_lengths', [0.0], desc('cable lengths at start [m] ([0.0]: IK of initial_platform_position)',
                                               kind=dbl_arr))
        d('initial_pendulum', [0.0], desc('crane roll, pitch, hook roll, pitch at start [rad] '
                                          '([0.0]: static equilibrium)', kind=dbl_arr))
        d('crane_damping', c.crane.crane_damping, desc('viscous damping at O [N m s/rad], >= 0', read_only=False))
        d('hook_damping', c.crane.hook_damping, desc('viscous damping at A [N m s/rad], >= 0', read_only=False))
        d('ee_wrench', [0.0] * 6, desc('external wrench at the EE, world axes: fx fy fz [N] tx ty tz [N m]',
                                       kind=dbl_arr))
        d('ee_wrench_start_s', 0.0, desc('sim time the EE wrench starts [s], >= 0'))
        d('ee_wrench_duration_s', -1.0, desc('how long the EE wrench acts [s] (-1: forever)'))
        d('payload_mass', 0.0, desc('payload picked up by the gripper [kg], in [0, 20]'))
        d('payload_time_s', -1.0, desc('sim time the payload is picked up [s] (-1: never)'))
        d('payload_com', [0.0, 0.0, 0.0], desc('payload COM in frame ee [m]', kind=dbl_arr))
        d('max_catch_up_s', 0.25, desc('real_time: a stall up to this long is caught up with back-to-back steps '
                                       '(the drives replay the SYNC set-points received meanwhile); a longer '
                                       'one re-anchors the schedule (sim time loses it) [s], in [0, 10]'))
        d('can_sync_queue', True, desc('real_time, winches:=epos4: the drives queue one set-point per SYNC and '
                                       'steps wait for it (false: the last SYNC\'s set-point only, no wait; '
                                       'stalls of the sim then fault the drives)'))
        d('overrun_report_period_s', 5.0, desc('real_time: at most one overrun log line per this period, with '
                                                'the count and the worst lateness [s], in [0.1, 3600]'))
        d('imu_rate_hz', 200.0, desc('IMU publication rate [Hz], in (0, rate_hz]'))
        d('ground_truth_rate_hz', 100.0, desc('ground truth publication rate [Hz], in (0, rate_hz]'))
        d('realtime_priority', 0, desc(f'SCHED_FIFO priority of every thread of the process (physics, CAN, '
                                       f'executor, DDS), 1..{MAX_PRIORITY}; 0 = normal scheduling'))

    def _p(self, name: str) -> Any:
        return self.get_parameter(name).value

    def _read_settings(self) -> dict[str, Any]:
        s: dict[str, Any] = {}
        mode = self._p('mode')
        if mode not in MODES:
            raise SimConfigError('mode', mode, f'one of {list(MODES)}')
        s['mode'] = mode
        rate = float(self._p('rate_hz'))
        if not (math.isfinite(rate) and 100.0 <= rate <= 10000.0):
            raise SimConfigError('rate_hz', rate, 'a rate in [100, 10000] Hz')
        s['rate_hz'] = rate
        dur = float(self._p('duration_s'))
        if not (dur == -1.0 or (math.isfinite(dur) and dur > 0.0)):
            raise SimConfigError('duration_s', dur, 'a sim time > 0 s, or -1 (forever)')
        s['duration_s'] = dur
        lt = float(self._p('lockstep_timeout_s'))
        if not (math.isfinite(lt) and lt > 0.0):
            raise SimConfigError('lockstep_timeout_s', lt, 'a timeout > 0 s')
        s['lockstep_timeout_s'] = lt
        lst = float(self._p('lockstep_startup_timeout_s'))
        if not (math.isfinite(lst) and lst > 0.0):
            raise SimConfigError('lockstep_startup_timeout_s', lst, 'a timeout > 0 s')
        s['lockstep_startup_timeout_s'] = lst
        sp = self._p('start_paused')
        if not isinstance(sp, bool):
            raise SimConfigError('start_paused', sp, 'true or false')
        s['start_paused'] = sp
        pp = float(self._p('progress_period_s'))
        if not (math.isfinite(pp) and pp >= 0.0):
            raise SimConfigError('progress_period_s', pp, 'a period >= 0 s (0 = no progress lines)')
        s['progress_period_s'] = pp
        s['hold'] = HoldSettings(float(self._p('command_timeout_s')), float(self._p('hold_stiffness')),
                                 float(self._p('hold_damping'))).validated()
        winches = self._p('winches')
        if winches not in WINCH_KINDS:
            raise SimConfigError('winches', winches, f'one of {list(WINCH_KINDS)}')
        s['winches'] = winches
        iface = self._p('can_interface')
        if iface not in CAN_DEFAULT_CHANNELS:
            raise SimConfigError('can_interface', iface, f'one of {list(CAN_DEFAULT_CHANNELS)}')
        s['can_interface'] = iface
        s['can_channel'] = str(self._p('can_channel')) or CAN_DEFAULT_CHANNELS[iface]
        q_arm = np.asarray(self._p('initial_arm_position'), dtype=float)
        lim = self.cfg.arm.position_limit
        if q_arm.shape != (7,) or not np.all(np.isfinite(q_arm)) or np.any(np.abs(q_arm) > lim):
            raise SimConfigError('initial_arm_position', q_arm.tolist(),
                                 f'7 angles within +-{np.round(lim, 3).tolist()} rad')
        s['initial_arm_position'] = q_arm
        x_p = np.asarray(self._p('initial_platform_position'), dtype=float)
        lo, hi = self.cfg.platform.workspace_min, self.cfg.platform.workspace_max
        if x_p.shape != (3,) or not np.all(np.isfinite(x_p)) or np.any(x_p < lo) or np.any(x_p > hi):
            raise SimConfigError('initial_platform_position', x_p.tolist(),
                                 f'3 coordinates within {lo.tolist()}..{hi.tolist()} m')
        s['initial_platform_position'] = x_p
        cl = np.asarray(self._p('initial_cable_lengths'), dtype=float)
        if cl.tolist() == [0.0]:
            s['initial_cable_lengths'] = None
        elif cl.shape != (3,) or not np.all((cl >= self.cfg.cable.length_min) & (cl <= self.cfg.cable.length_max)):
            raise SimConfigError('initial_cable_lengths', cl.tolist(),
                                 f'3 lengths in [{self.cfg.cable.length_min}, {self.cfg.cable.length_max}] m, '
                                 'or [0.0]')
        else:
            s['initial_cable_lengths'] = cl
        pend = np.asarray(self._p('initial_pendulum'), dtype=float)
        if pend.tolist() == [0.0]:
            s['initial_pendulum'] = None
        elif pend.shape != (4,) or not np.all(np.abs(pend) < 1.0):
            raise SimConfigError('initial_pendulum', pend.tolist(), '4 angles in (-1, 1) rad, or [0.0]')
        else:
            s['initial_pendulum'] = pend
        for name in ('crane_damping', 'hook_damping'):
            v = float(self._p(name))
            if not (math.isfinite(v) and v >= 0.0):
                raise SimConfigError(name, v, 'a finite damping >= 0 N m s/rad')
            s[name] = v
        wrench = np.asarray(self._p('ee_wrench'), dtype=float)
        if wrench.shape != (6,) or not np.all(np.isfinite(wrench)):
            raise SimConfigError('ee_wrench', wrench.tolist(), '6 finite numbers [N, N m]')
        dur_w = float(self._p('ee_wrench_duration_s'))
        t_pay = float(self._p('payload_time_s'))
        com = np.asarray(self._p('payload_com'), dtype=float)
        if com.shape != (3,):
            raise SimConfigError('payload_com', com.tolist(), '3 finite numbers [m]')
        s['disturbances'] = Disturbances(
            ee_wrench=wrench, ee_wrench_start_s=float(self._p('ee_wrench_start_s')),
            ee_wrench_duration_s=math.inf if dur_w == -1.0 else dur_w,
            payload_mass=float(self._p('payload_mass')), payload_time_s=math.inf if t_pay == -1.0 else t_pay,
            payload_com_ee=com).validated()
        mc = float(self._p('max_catch_up_s'))
        if not (math.isfinite(mc) and 0.0 <= mc <= 10.0):
            raise SimConfigError('max_catch_up_s', mc, 'a time in [0, 10] s')
        s['max_catch_up_s'] = mc
        q = self._p('can_sync_queue')
        if not isinstance(q, bool):
            raise SimConfigError('can_sync_queue', q, 'true or false')
        s['can_sync_queue'] = q
        orp = float(self._p('overrun_report_period_s'))
        if not (math.isfinite(orp) and 0.1 <= orp <= 3600.0):
            raise SimConfigError('overrun_report_period_s', orp, 'a period in [0.1, 3600] s')
        s['overrun_report_period_s'] = orp
        prio = self._p('realtime_priority')
        try:
            s['realtime_priority'] = validate_priority(prio)
        except ValueError:
            raise SimConfigError('realtime_priority', prio, f'0 (normal scheduling) or 1..{MAX_PRIORITY}') from None
        for name in ('imu_rate_hz', 'ground_truth_rate_hz'):
            v = float(self._p(name))
            if not (math.isfinite(v) and 0.0 < v <= rate):
                raise SimConfigError(name, v, f'a rate in (0, rate_hz = {rate}] Hz')
            s[name] = v
        return s

    def _on_set_parameters(self, params: list[Any]) -> SetParametersResult:
        damping = {'crane_damping': self.sim.physics.params.crane_damping,
                   'hook_damping': self.sim.physics.params.hook_damping}
        damping = {k: float(self._p(k)) for k in damping}
        for p in params:
            if p.name in damping:
                v = p.value
                if not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0.0:
                    return SetParametersResult(successful=False,
                                               reason=f'{p.name} must be a finite damping >= 0 N m s/rad')
                damping[p.name] = float(v)
        with self._lock:
            self.sim.physics.set_damping(damping['crane_damping'], damping['hook_damping'])
        return SetParametersResult(successful=True)

    # ------------------------------------------------------------------ winches
    def _initial_lengths(self, rig: Rigging) -> np.ndarray:
        s = self._settings
        if s['initial_cable_lengths'] is not None:
            try:
                rig.fk(s['initial_cable_lengths'])
            except RiggingError as exc:
                raise SimConfigError('initial_cable_lengths', s['initial_cable_lengths'].tolist(),
                                     f'lengths with a platform position ({exc})') from exc
            return s['initial_cable_lengths']
        ik = rig.ik(s['initial_platform_position'])
        if not ik.ok:
            raise SimConfigError('initial_platform_position', s['initial_platform_position'].tolist(),
                                 f'a position whose cable lengths {ik.lengths.round(4).tolist()} lie in '
                                 f'[{rig.length_min}, {rig.length_max}] m')
        return ik.lengths

    def _make_winches(self, lengths: np.ndarray) -> WinchBackend:
        s = self._settings
        if s['winches'] == 'frozen':
            return FrozenWinches(lengths)
        if s['winches'] == 'ideal':
            return IdealWinches(lengths, config=self.cfg)
        # lockstep: the drives' bus timers (heartbeats produced and watched) count sim time, as the
        # master's do with use_sim_time; a paused simulation then times nothing out
        clock = (lambda: self._sim_t) if s['mode'] == 'lockstep' else None
        bank = open_epos4_bank(lengths, interface=s['can_interface'], channel=s['can_channel'], config=self.cfg,
                               clock=clock)
        self.get_logger().info(f'3 emulated EPOS4 drives on {s["can_interface"]}:{s["can_channel"]} '
                               f'(node ids {list(self.cfg.can.node_ids)})')
        return bank

    # ------------------------------------------------------------------ command input
    def _on_command_raw(self, raw: bytes) -> None:
        cmd = self._cmd_in
        v = cmd.unpack(raw)
        if v is None:  # the first command, or another layout: rclpy and every check
            msg = cmd.deserialize(raw)
            if self._on_command(msg):
                cmd.learn(raw, msg)
            return
        # the names and length of an accepted command: only the numbers are new
        (effort,) = cmd.spans
        tau = np.array(v[effort], dtype=float)
        if self._cmd_order is not None:
            tau = tau[self._cmd_order]
        if not math.isfinite(tau.sum()) and not np.all(np.isfinite(tau)):  # cheap pre-check, then exact
            self._reject_efforts(tau)
            return
        sec, nanosec = cmd.stamp(v)
        self._apply_command(tau, sec * 1_000_000_000 + nanosec)

    def _on_command(self, msg: JointState) -> bool:
        """A deserialized effort command, checked in full; True when accepted."""
        tau = self._parse_command(msg)
        if tau is None:
            return False
        self._apply_command(tau, msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)
        return True

    def _apply_command(self, tau: np.ndarray, stamp_ns: int) -> None:
        with self._cmd_cond:
            if self._replied_ns == self._state_ns and self._settings['mode'] == 'lockstep':
                # a second command for the same state (or a late reply after a timeout): it
                # replaces the latched one but does not step the simulation again
                self.late_replies += 1
            elif 0 < stamp_ns < self._state_ns - self._dt_ns and \
                    self._settings['mode'] == 'lockstep':
                self._throttled('warn', f'lockstep: effort command stamped {stamp_ns * 1e-9:.6f} s for the state of '
                                        f'{self._state_ns * 1e-9:.6f} s (controllers should copy the joint state stamp)')
            try:
                self.sim.command(tau)
            except SimInputError as exc:
                self._throttled('error', f'rejected effort command: {exc}; holding the last good one')
                return
            if not (self._lockstep and 0 < stamp_ns < self._state_ns):  # a reply to an older state answers none
                self._replied_ns = self._state_ns
            self._cmd_seq += 1
            self._cmd_cond.notify_all()
        now = time.monotonic_ns()
        if self._cmd_last_ns:
            self._cmd_intervals[self._cmd_intervals_n % self._cmd_intervals.size] = (now - self._cmd_last_ns) * 1e-6
            self._cmd_intervals_n += 1
        self._cmd_last_ns = now

    def _on_winch_command(self, msg: WinchCommand) -> None:
        lengths = np.asarray(msg.length, dtype=float)
        rates = np.asarray(msg.velocity, dtype=float) if len(msg.velocity) else None
        try:
            with self._lock:
                clamped = self.winches.command(lengths, rates)  # type: ignore[attr-defined]
        except SimInputError as exc:
            self._throttled('error', f'rejected winch command: {exc}; holding the last good one')
            return
        if clamped.any():
            self._throttled('warn', f'winch command {lengths.round(4).tolist()} m clamped into the cable range '
                                    f'[{self.cfg.cable.length_min}, {self.cfg.cable.length_max}] m')

    def _parse_command(self, msg: JointState) -> np.ndarray | None:
        eff = np.asarray(msg.effort, dtype=float)
        names = list(msg.name)
        if names:
            if len(names) != len(eff) or sorted(names) != sorted(self._joint_names):
                self.sim.commands_rejected += 1
                self._throttled('error', 
                    f'rejected effort command: names {names} / {len(eff)} efforts must cover exactly '
                    f'{self._joint_names}; holding the last good one')
                return None
            order: list[int] | None = [names.index(n) for n in self._joint_names]
            eff = eff[order]
        else:
            order = None
        if eff.shape != (7,) or not np.all(np.isfinite(eff)):
            self._reject_efforts(eff)
            return None
        self._cmd_order = order
        return eff

    def _reject_efforts(self, eff: np.ndarray) -> None:
        self.sim.commands_rejected += 1
        self._throttled('error', f'rejected effort command: need 7 finite efforts [N m], got {eff.tolist()}; '
                                 'holding the last good one')

    # ------------------------------------------------------------------ outputs
    def _publish_state(self) -> None:
        """Publish the state of the current step (called under the lock by the physics thread).

        Hot path (every step): the joint state is packed into its serialized layout
        (sam_node.wire, no message object); the others are built once and updated in place
        (a message's constructor costs more than its publication), the stamp field by field.
        """
        ph = self.sim.physics
        self._state_ns = t_ns = ph.steps * self._dt_ns  # exact integer sim time (no float round-off)
        self._sim_t = t_ns * 1e-9
        sec, nanosec = divmod(t_ns, 1_000_000_000)
        k = ph.steps
        if self._lockstep:
            # the graph's time: the CAN master's SYNC of this period answers it, as the controller
            # answers the joint state (both paths in parallel)
            self._publish_clock(sec, nanosec)
        # first: the controller's input, the loop's critical path
        self.pub_joints.publish(self._js_layout.pack((sec, nanosec, *ph.q_arm.tolist(), *ph.v_arm.tolist(),
                                                      *ph.tau_arm.tolist())))
        if not self._lockstep:
            if k % CLOCK_CHECK_STEPS == 0:  # a publication costs CPU: none while nobody listens
                self._clock_subscribed = self.pub_clock.get_subscription_count() > 0
            if self._clock_subscribed:
                self._publish_clock(sec, nanosec)
        if _ticks(k, self._imu_ratio):
            r = ph.imu()
            m = self._imu_msg
            st = m.header.stamp
            st.sec, st.nanosec = sec, nanosec
            o, w, a = m.orientation, m.angular_velocity, m.linear_acceleration
            o.x, o.y, o.z, o.w = r.orientation.tolist()
            w.x, w.y, w.z = r.angular_velocity.tolist()
            a.x, a.y, a.z = r.linear_acceleration.tolist()
            # noise-free simulation: covariances unknown-but-zero are reported as 0
            self.pub_imu.publish(m)
        if _ticks(k, self._gt_ratio):
            self.pub_gt.publish(self._ground_truth_msg(sec, nanosec))

    #: a /diagnostics stamp this far [s] from the sim time is on another clock (the wall clock reads
    #: ~1.8e9 s; a simulation does not run for 11 days)
    WRONG_CLOCK_S = 1e6

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        """Lockstep: name a node that stamps its /diagnostics on another clock than /clock."""
        t = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        if abs(t - self._sim_t) < self.WRONG_CLOCK_S or not msg.status:
            return
        names = sorted({st.name.split(':', 1)[0] for st in msg.status} - {'sam_sim'})
        new = [n for n in names if n not in self.wrong_clock]
        if new:
            self.wrong_clock.update(new)
            self.get_logger().error(
                f'{", ".join(new)}: /diagnostics stamped {t:.1f} s while /clock reads {self._sim_t:.3f} s: a node '
                'on another clock in a lockstep graph (started without use_sim_time:=true?); its timeouts and '
                'stamps do not follow the simulation')

    def _publish_clock(self, sec: int, nanosec: int) -> None:
        clk = self._clock_msg.clock
        clk.sec, clk.nanosec = sec, nanosec
        self.pub_clock.publish(self._clock_msg)

    def _ground_truth_msg(self, sec: int, nanosec: int) -> SimGroundTruth:
        g = self.sim.physics.ground_truth()
        m = self._gt_msg
        st = m.header.stamp
        st.sec, st.nanosec = sec, nanosec
        p = m.platform_pose
        p.position.x, p.position.y, p.position.z = g.platform_position.tolist()
        p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = g.platform_quaternion.tolist()
        e = m.ee_pose
        e.position.x, e.position.y, e.position.z = g.ee_position.tolist()
        e.orientation.x, e.orientation.y, e.orientation.z, e.orientation.w = g.ee_quaternion.tolist()
        m.hook_position.x, m.hook_position.y, m.hook_position.z = g.hook_position.tolist()
        m.crane_angles = g.crane_angles.tolist()
        m.hook_angles = g.hook_angles.tolist()
        m.platform_tilt = float(g.platform_tilt)
        m.com.x, m.com.y, m.com.z = g.com.tolist()
        m.com_offset_hook.x, m.com_offset_hook.y, m.com_offset_hook.z = g.com_offset_hook.tolist()
        m.cable_lengths = g.cable_lengths.tolist()
        m.platform_translation.x, m.platform_translation.y, m.platform_translation.z = g.platform_translation.tolist()
        m.energy = float(g.energy)
        return m

    def _publish_diagnostics(self) -> None:
        ph = self.sim.physics
        wall = time.monotonic() - self._wall_start if self._wall_start else 0.0
        rtf = ph.t / wall if wall > 0 else 0.0
        level = DiagnosticStatus.OK
        message = 'running'
        # CPU of the physics thread per step and of the whole process, since the last report
        n0, ns0, p0, w0 = self._diag_cpu
        now_p, now_w = time.process_time(), time.monotonic()
        steps = self.step_count - n0
        step_us = 1e-3 * (self.step_cpu_ns - ns0) / steps if steps else 0.0
        proc_pct = 100.0 * (now_p - p0) / (now_w - w0) if now_w > w0 else 0.0
        self._diag_cpu = (self.step_count, self.step_cpu_ns, now_p, now_w)
        extra: list[KeyValue] = []
        if hasattr(self.winches, 'error_codes'):
            codes = self.winches.error_codes()  # type: ignore[attr-defined]
            extra.append(KeyValue(key='drive_errors', value=' '.join(f'0x{c:04X}' for c in codes)))
            if any(codes):
                level, message = DiagnosticStatus.WARN, 'an emulated drive is in fault (see drive_errors)'
            for d, code in zip(self.winches, codes, strict=True):  # type: ignore[call-overload]
                if code and self._fault_seen.get(d.node_id) != code:
                    ctx = f': {d.fault_context}' if code == 0x8611 and d.fault_context else ''
                    self.get_logger().warning(f'emulated drive {d.node_id} in fault 0x{code:04X} at t = {ph.t:.3f} s '
                                              f'(sim time){ctx}')
                self._fault_seen[d.node_id] = code
        if self._queued:
            st = self.winches.sync_stats()  # type: ignore[attr-defined]
            extra += [KeyValue(key='can_setpoint_backlog', value=str(self.winches.sync_backlog())),  # type: ignore[attr-defined]
                      KeyValue(key='can_resyncs', value=str(st['resyncs'])),
                      KeyValue(key='can_setpoints_dropped', value=str(st['dropped'])),
                      KeyValue(key='can_sync_gaps', value=str(self.sync_gaps)),
                      KeyValue(key='sync_wait_s', value=f'{self.sync_wait_s:.3f}')]
        if self.sim.holding:
            level, message = DiagnosticStatus.WARN, 'no fresh effort command: arm holding (gravity compensation)'
        if self.waiting_for:
            level, message = DiagnosticStatus.WARN, f'lockstep: waiting for {self.waiting_for}'
        if self.wrong_clock:
            level, message = DiagnosticStatus.ERROR, f'on another clock than /clock: {" ".join(sorted(self.wrong_clock))}'
        if self.failed:
            level, message = DiagnosticStatus.ERROR, self.failed
        st = DiagnosticStatus(level=level, name='sam_sim', message=message, hardware_id='simulator', values=[
            KeyValue(key='mode', value=self._settings['mode']),
            KeyValue(key='sim_time_s', value=f'{ph.t:.3f}'),
            KeyValue(key='real_time_factor', value=f'{rtf:.3f}'),
            KeyValue(key='overruns', value=str(self.overruns)),
            KeyValue(key='max_lateness_ms', value=f'{1e3 * self.max_lateness:.2f}'),
            KeyValue(key='overruns_per_min', value=f'{60.0 * self.overruns / wall if wall > 0 else 0.0:.1f}'),
            KeyValue(key='reanchors', value=str(self.reanchors)),
            KeyValue(key='time_lost_s', value=f'{self.time_lost_s:.3f}'),
            KeyValue(key='step_cpu_us', value=f'{step_us:.1f}'),
            KeyValue(key='process_cpu_percent', value=f'{proc_pct:.1f}'),
            KeyValue(key='lockstep_timeouts', value=str(self.lockstep_timeouts)),
            KeyValue(key='waiting_for', value=self.waiting_for),
            KeyValue(key='wrong_clock', value=' '.join(sorted(self.wrong_clock))),
            KeyValue(key='lockstep_wait_s', value=f'{self.lockstep_wait_s:.3f}'),
            KeyValue(key='lockstep_waits', value=str({k: round(v, 3) for k, v in self.lockstep_waits.items()})),
            KeyValue(key='late_replies', value=str(self.late_replies)),
            KeyValue(key='command_steps', value=str(self.command_steps)),
            KeyValue(key='commands_missed', value=str(self.commands_missed)),
            *self._command_interval_values(),
            *sent_values(self),
            KeyValue(key='hold_events', value=str(self.sim.hold_events)),
            KeyValue(key='commands_rejected', value=str(self.sim.commands_rejected)),
            KeyValue(key='fk_failures', value=str(ph.fk_failures)),
            *extra,
        ])
        msg = DiagnosticArray(status=[st])
        msg.header.stamp = self.get_clock().now().to_msg()
        self.pub_diag.publish(msg)

    def _command_interval_values(self) -> list[KeyValue]:
        """Median, p99 and max of the command intervals of the last COMMAND_WINDOW_S (diagnostics)."""
        n = min(self._cmd_intervals_n, self._cmd_intervals.size)
        if n == 0:
            return []
        w = self._cmd_intervals[:n]
        p50, p99 = np.percentile(w, (50.0, 99.0))
        return [KeyValue(key='command_intervals', value=str(n)),
                KeyValue(key='command_interval_ms_p50', value=f'{p50:.3f}'),
                KeyValue(key='command_interval_ms_p99', value=f'{p99:.3f}'),
                KeyValue(key='command_interval_ms_max', value=f'{w.max():.3f}')]

    # ------------------------------------------------------------------ loop
    def start(self) -> None:
        """Start the physics thread (publishes the initial state first)."""
        s = self._settings
        self.get_logger().info(
            f'sam-sim running: mode={s["mode"]} rate={s["rate_hz"]:g} Hz winches={s["winches"]} '
            f'dt={self.sim.physics.dt:g} s')
        self._thread = threading.Thread(target=self._run, name='sam-sim-physics', daemon=True)
        self._thread.start()
        prio = s['realtime_priority']
        make_node_realtime(self, prio)  # every thread, the physics thread included

    def _step(self) -> bool:
        """One locked step; False when the simulation must stop."""
        with self._lock:
            if self._cmd_seq:
                # the controller's missed cycles as the arm sees them: a step without a command
                # newer than the one the previous step had
                self.command_steps += 1
                if self._cmd_seq == self._cmd_seq_stepped:
                    self.commands_missed += 1
                self._cmd_seq_stepped = self._cmd_seq
            try:
                self.sim.step()
            except SimError as exc:
                self._throttled('error', f'physics step rejected: {exc}')
                return True
            if self.sim.holding:
                age = self.sim.command_age()
                what = 'no effort command received yet' if math.isinf(age) else \
                    f'last effort command {age:.3f} s old (sim time)'
                self._throttled("warn",
                    f'{what}, timeout {self.sim.hold.command_timeout_s} s: the arm holds with gravity '
                    'compensation')
            self._publish_state()
        dur = self._settings['duration_s']
        return dur < 0 or self.sim.physics.t < dur - 0.5 * self.sim.physics.dt

    def _run(self) -> None:
        try:
            if self._settings['mode'] == 'lockstep':
                self._run_lockstep()
            else:
                self._run_real_time()
        except Exception as exc:  # noqa: BLE001 - a crash of the loop must be visible, not a silent stop
            if not self.context.ok():  # Ctrl-C shut the context down under a publish: a normal stop
                return
            self.get_logger().fatal(f'physics loop crashed: {exc!r}')
        finally:
            if self.context.ok():
                self._report_end()
            self.finished.set()

    def _run_real_time(self) -> None:
        dt = self.sim.physics.dt
        catch_up = self._settings['max_catch_up_s']
        bank: Any = self.winches if self._queued else None
        draining: bool | None = None
        cpu = time.thread_time_ns
        win = self._window
        with self._lock:
            self._publish_state()
        self._wall_start = t0 = time.monotonic()
        k = 0
        while not self._stop.is_set():
            k += 1
            deadline = t0 + k * dt
            now = time.monotonic()
            late = now - deadline
            if late < 0.0:
                time.sleep(-late)
            elif late > dt:
                self.overruns += 1
                self.max_lateness = max(self.max_lateness, late)
                win[0] += 1
                win[1] = max(win[1], late)
                if late > catch_up:  # too far behind to catch up: re-anchor, sim time loses the stall
                    t0 = now - k * dt
                    self.reanchors += 1
                    self.time_lost_s += late
                    if bank is not None:  # the drives skip the set-points of the lost time
                        self.can_setpoints_dropped += bank.resync_sync_queue()
            if bank is not None:
                # on schedule: drain latency left by SYNCs received late; catching up: replay
                on_time = late <= dt
                if on_time is not draining:
                    bank.set_sync_drain(1 if on_time else None)
                    draining = on_time
                if on_time and bank.sync_backlog() > STALE_BACKLOG:
                    # On schedule with a pile of set-points: the receive thread delivered the
                    # SYNCs of a stall after the schedule re-anchored (or in a burst). They are
                    # past: drop them, the drives catch up on the newest.
                    self.can_setpoints_dropped += bank.resync_sync_queue()
                # The drives' time is the SYNCs' (the EPOS4's loop is locked to them): a step
                # never outruns the set-points. Catching up, this process's CAN receive thread
                # may not have handled SYNCs sent long ago; on time, the SYNC may be late (hub,
                # a driver starved of CPU, slots it skipped). Wait for it up to SYNC_WAIT_MAX_S
                # and let the schedule follow (that lateness is the master's, not an overrun);
                # then step anyway (the drives hold, as on missing SYNCs) and count a gap.
                w0 = time.monotonic()
                if not bank.wait_for_setpoints(SYNC_WAIT_MAX_S):
                    self.sync_gaps += 1
                waited = time.monotonic() - w0
                t0 += waited
                self.sync_wait_s += waited
            if win[0] and now - win[2] >= self._settings['overrun_report_period_s']:
                self._report_overruns(now)
            c0 = cpu()
            if not self._step():
                return
            self.step_cpu_ns += cpu() - c0
            self.step_count += 1

    def _report_overruns(self, now: float) -> None:
        """One log line per report period: late steps and worst lateness since the last one."""
        win = self._window
        period = now - win[2]
        since = 'since start' if math.isinf(period) else f'in the last {period:.1f} s'
        dropped = f', {self.can_setpoints_dropped} CAN set-points skipped' if self._queued else ''
        self.get_logger().warning(
            f'real-time overrun: {win[0]} step(s) started more than one period late {since} (worst '
            f'{1e3 * win[1]:.1f} ms); {self.overruns} in total, {self.reanchors} stall(s) beyond max_catch_up_s = '
            f'{self._settings["max_catch_up_s"]:g} s re-anchored the schedule ({self.time_lost_s:.3f} s of sim '
            f'time lost{dropped})')
        win[0], win[1], win[2] = 0, 0.0, now

    def _on_start(self, request: Any, response: Any) -> Any:
        """``~/start``: end the pause at t = 0 of ``start_paused`` (lockstep)."""
        if not self._lockstep:
            response.success, response.message = False, 'only mode:=lockstep starts paused'
        elif self._start_requested.is_set():
            response.success, response.message = True, 'already started (or not paused)'
        else:
            self._start_requested.set()
            response.success, response.message = True, 'starting at t = 0 once the graph is there'
            self.get_logger().info('lockstep: ~/start called')
        return response

    def _wait_for_graph(self, bank: Any, timeout: float) -> bool:
        """Lockstep start at t = 0: wait until the graph is there, so that no step runs without it.

        A controller connected both ways (a subscriber of ``arm/joint_states``, a publisher of
        ``arm/effort_command``) and, with the emulated drives, the CAN master's first SYNC (its
        cycle runs on this clock). /clock = 0 is published meanwhile, so that nodes on sim time
        have a time. False (and :attr:`failed` set) when ``timeout`` [s, wall] passes first.
        """
        topic = self.resolve_topic_name('arm/effort_command')
        t0 = time.monotonic()
        deadline = t0 + timeout
        self.get_logger().info(f'lockstep: waiting up to {timeout:g} s for a controller on {topic}'
                               + (' and the CAN master\'s SYNC' if bank is not None else ''))
        connected_at = None
        while not self._stop.is_set():
            now = time.monotonic()
            controller = self.pub_joints.get_subscription_count() > 0 and self.count_publishers(topic) > 0
            if controller and connected_at is None:
                connected_at = now
            master = bank is None or bank.sync_count() >= 1
            started = self._start_requested.is_set()
            # 0.3 s after the controller appeared: discovery in the other direction is done as well
            if master and started and connected_at is not None and now - connected_at >= 0.3:
                if bank is not None:
                    return self._check_sync_period(bank)
                return True
            missing = [what for what, ok in ((f'a controller on {topic} (sam-wbc)', controller),
                                             ("the CAN master's first SYNC (sam-winch-driver)", master),
                                             ('a call of ~/start (start_paused)', started)) if not ok]
            self.waiting_for = ' and '.join(missing)
            if now > deadline:
                self._fail(f'lockstep: no {self.waiting_for} within lockstep_startup_timeout_s = {timeout:g} s')
                return False
            if now - t0 > 5.0:
                self._throttled('warn', f'lockstep: still waiting for {self.waiting_for} ({now - t0:.0f} s)')
            self._publish_clock(0, 0)
            self._stop.wait(0.05)
        return False

    def _check_sync_period(self, bank: Any) -> bool:
        """The master's SYNC period (0x60C2, which it configured) must be a whole number of steps."""
        dt = self.sim.physics.dt
        period = float(bank.interpolation_period())
        n = round(period / dt)
        if n < 1 or abs(n * dt - period) > 1e-9:
            self._fail(f'lockstep: the CAN master\'s SYNC period {period:g} s (0x60C2) is not a whole number of '
                       f'steps of {dt:g} s: give sam-winch-driver sync_period_s = a multiple of 1 / rate_hz')
            return False
        self._sync_every = n
        return True

    def _fail(self, why: str) -> None:
        self.failed = why
        self.waiting_for = ''
        self.get_logger().fatal(why)

    def _await(self, key: str, describe: Any, wait: Any, timeout: float) -> bool:
        """Wait for one input of the step (``wait(seconds)`` -> arrived); False after ``timeout``.

        Past a second it is named (``describe()``) in the log (throttled) and in /diagnostics
        (``waiting_for``); past ``timeout`` [s, wall] the run stops with an error naming it. The
        wait is summed under ``key`` (``lockstep_waits``).
        """
        if wait(0.0):
            return True
        what = describe()
        t0 = time.monotonic()
        while not self._stop.is_set():
            left = t0 + timeout - time.monotonic()
            if left <= 0.0:
                self.lockstep_timeouts += 1
                self._fail(f'lockstep: no {what} within lockstep_timeout_s = {timeout:g} s; stopping the run')
                return False
            if wait(min(left, CLOCK_REPEAT_S)):
                waited = time.monotonic() - t0
                self.lockstep_wait_s += waited
                self.lockstep_waits[key] = self.lockstep_waits.get(key, 0.0) + waited
                self.waiting_for = ''
                return True
            # the same /clock again: a node whose subscription matched after it was sent (a
            # discovery race) would otherwise never answer; one that had it sees no change
            self._publish_clock(*divmod(self._state_ns, 1_000_000_000))
            if time.monotonic() - t0 >= 1.0:
                self.waiting_for = what
                self._throttled('warn', f'lockstep: waiting for {what} ({time.monotonic() - t0:.0f} s)')
        return False

    def _run_lockstep(self) -> None:
        timeout = self._settings['lockstep_timeout_s']
        bank = self.winches if hasattr(self.winches, 'wait_for_syncs') else None
        if not self._wait_for_graph(bank, self._settings['lockstep_startup_timeout_s']):
            return
        with self._lock:
            self._publish_state()
        self._wall_start = time.monotonic()
        self._progress = (self._wall_start, 0.0)
        cond, stop = self._cmd_cond, self._stop.is_set
        topic = self.resolve_topic_name('arm/effort_command')
        need = 0  # SYNCs the drives must have taken before this step

        def answered(seconds: float) -> bool:
            with cond:
                return cond.wait_for(lambda: self._replied_ns == self._state_ns or stop(), seconds) and not stop()

        def synced(seconds: float) -> bool:
            return bank.wait_for_syncs(need, seconds, stop)

        def effort_missing() -> str:
            return f'{topic} answering the state of t = {self.sim.physics.t:.3f} s (sam-wbc)'

        def sync_missing() -> str:
            return f"the CAN master's SYNC of t = {self.sim.physics.t:.3f} s (sam-winch-driver)"

        period = self._settings['progress_period_s']
        k = 0
        while not self._stop.is_set():
            if not self._await('effort_command', effort_missing, answered, timeout):
                return
            if bank is not None:
                need = k // self._sync_every + 1
                if not self._await('sync', sync_missing, synced, timeout):
                    return
            c0 = time.thread_time_ns()
            if not self._step():
                return
            self.step_cpu_ns += time.thread_time_ns() - c0
            self.step_count += 1
            k += 1
            if period > 0 and k % 50 == 0:
                self._report_progress(period)

    def _report_progress(self, period: float) -> None:
        """A progress line every ``period`` [s, wall]: sim time, steps, real-time factor."""
        now = time.monotonic()
        w0, t0 = self._progress
        if now - w0 < period:
            return
        ph = self.sim.physics
        dur = self._settings['duration_s']
        total = f' of {dur:g}' if dur > 0 else ''
        self.get_logger().info(f'sim time {ph.t:.1f}{total} s, {ph.steps} steps, real-time factor '
                               f'{(ph.t - t0) / (now - w0):.2f} over the last {now - w0:.1f} s')
        self._progress = (now, ph.t)

    def state_digest(self) -> str:
        """SHA-256 of the exact state bytes (q, v, cable lengths): equal digests = bit-identical runs."""
        ph = self.sim.physics
        h = hashlib.sha256()
        for a in (ph.q, ph.v, ph.cable_lengths):
            h.update(np.ascontiguousarray(a, dtype=float).tobytes())
        return h.hexdigest()

    def _report_end(self) -> None:
        ph = self.sim.physics
        if self._window[0]:
            self._report_overruns(time.monotonic())
        wall = time.monotonic() - self._wall_start if self._wall_start else 0.0
        self.get_logger().info(
            f'sam-sim finished: t={ph.t:.6f} s steps={ph.steps} wall={wall:.3f} s '
            f'rtf={(ph.t / wall if wall > 0 else 0.0):.3f} overruns={self.overruns} '
            f'max_lateness_ms={1e3 * self.max_lateness:.2f} reanchors={self.reanchors} '
            f'time_lost_s={self.time_lost_s:.3f} step_cpu_us={1e-3 * self.step_cpu_ns / max(self.step_count, 1):.1f} '
            f'lockstep_timeouts={self.lockstep_timeouts} digest={self.state_digest()}')

    def stop(self) -> None:
        """Stop the physics thread and release the CAN bus."""
        self._stop.set()
        with self._cmd_cond:
            self._cmd_cond.notify_all()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self._close_winches()

    def _close_winches(self) -> None:
        close = getattr(self.winches, 'close', None)
        if close is not None:
            close()

    def destroy_node(self) -> None:
        self.stop()
        super().destroy_node()


def _start(node: SimNode) -> None:
    if node._queued or node._lockstep:
        # the CAN receive thread (and in lockstep the executor) must get the interpreter
        # promptly while the physics steps (as the standalone drive runner and the driver do)
        sys.setswitchinterval(5e-4)
    node.start()


def main(args: list[str] | None = None) -> int:
    return run_node('sam-sim', SimNode, (SimError, RiggingError), args, __doc__, before_spin=_start,
                    until=lambda n: n.finished.is_set(), failure=lambda n: n.failed or None)


if __name__ == '__main__':
    sys.exit(main())
