"""``sam-sim``: the simulator of SAM as a ROS 2 node (a thin wrapper around :mod:`sam_sim.simulator`;
its parameters are :mod:`sam_sim.settings`, its physics thread and schedulers :mod:`sam_sim.stepping`).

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
                          (command_interval_ms_p50 / _p99 / _max: its cycle time as the arm receives it),
                          the CAN bus (can_bus: ok | lost: <cause>, then ERROR), and per control topic
                          its writer check (conflict, conflicts, writers seen, refused, publishers)
  sub  arm/effort_command sensor_msgs/JointState      name + effort [N m]; missing or stale -> the arm holds;
                          one writer: while two send, every command is refused (the arm holds; lockstep:
                          the run stops naming them) and /diagnostics is ERROR (sam_sim.writers)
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
  can_interface               virtual        virtual (in-process) | udp_multicast (between processes) |
                                             remote (sam-can-hub) | socketcan
  can_channel                 ""             "" = sam / 239.74.163.2:43113 / ws://127.0.0.1:54701/ / can0
                                             per interface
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
  inject_fault                ""             run time, winches:=epos4: "<kind> <drive>" injects a fault into an
                                             emulated drive, e.g. "following_error 2" (kinds: python -m
                                             sam_sim.fault_injection --help); a bad request is refused naming it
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

Run (one per terminal): sam-sim --ros-args -p can_interface:=udp_multicast -p rate_hz:=500.0;
sam-winch-driver --ros-args -p interface:=udp_multicast -p channel:=239.74.163.2:43113 -p auto_enable:=true
-p sync_period_s:=0.002. Without CAN: sam-sim --ros-args -p winches:=ideal.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sam_node import NAMESPACE
from sam_node.cli import run_node
from sam_node.params import ParamTable, install_param_validation
from sam_node.sent import CountedPublisher, best_effort, lossless
from sam_node.wire import FixedLayout, RawInput
from sensor_msgs.msg import Imu, JointState
from std_srvs.srv import Trigger

from sam_description import Rigging, RiggingError, load_config
from sam_msgs.msg import SimGroundTruth, WinchCommand

from .errors import SimConfigError, SimError, SimInputError
from .fault_injection import PARAMETER as INJECT_FAULT
from .fault_injection import FaultInjector, FaultRequestError
from .node_diagnostics import CommandIntervals, SimDiagnostics
from .physics import PhysicsParams, SamPhysics
from .settings import SimSettings, build_settings, sim_specs
from .stepping import CLOCK_CHECK_STEPS, Stepping, _ratio, _ticks
from .simulator import Simulator
from .winches import (
    FrozenWinches,
    IdealWinches,
    WinchBackend,
    open_epos4_bank,
)
from sam_node.ownership import with_message_info

from .writers import CheckedTopic

_THROTTLE_S = 2.0


def _stamp(t_ns: int) -> Any:
    from builtin_interfaces.msg import Time

    sec, nanosec = divmod(int(t_ns), 1_000_000_000)
    return Time(sec=sec, nanosec=nanosec)


class SimNode(Stepping, Node):
    """The ``sam_sim`` node. Build with ``SimNode(context=...)``; :meth:`start` launches the loop."""

    def __init__(self, *, context: Any = None, cli_args: list[str] | None = None, **kwargs: Any) -> None:
        kwargs.setdefault('namespace', NAMESPACE)
        super().__init__('sam_sim', context=context, cli_args=cli_args, **kwargs)
        self.cfg = load_config()
        self._last_log: dict[tuple[str, str, int], float] = {}
        self.params = ParamTable(self, sim_specs(self.cfg), SimConfigError)
        #: the validated settings (raises SimConfigError naming the parameter)
        self._settings: SimSettings = build_settings(self.params.values(), self.cfg)
        s = self._settings
        rig = Rigging.from_config(self.cfg)
        lengths = self._initial_lengths(rig)
        self._sim_t = 0.0  #: sim time of the current step [s]: the emulated drives' clock in lockstep
        self.winches = self._make_winches(lengths)
        try:
            physics = SamPhysics(self.winches, params=PhysicsParams(
                dt=1.0 / s.rate_hz, crane_damping=s.crane_damping, hook_damping=s.hook_damping),
                q_arm=s.initial_arm_position, pendulum=s.initial_pendulum)
            self.sim = Simulator(physics, disturbances=s.disturbances, hold=s.hold)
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
        #: the wall-clock intervals between accepted effort commands (/diagnostics)
        self.command_intervals = CommandIntervals(s.rate_hz)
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
        self._diagnostics = SimDiagnostics(self)  #: builds the /diagnostics status (sam_sim.node_diagnostics)
        self._window = [0, 0.0, -math.inf]  # overruns and worst lateness [s] since the last report, its time
        # Real time with the emulated drives: they advance in sim time while the driver's SYNCs
        # come in wall time. Queue one set-point per SYNC (replayed one per period when a stall is
        # caught up), bounded a little above the catch-up limit (the node resyncs first).
        self._queued = s.mode == 'real_time' and s.can_sync_queue and hasattr(self.winches, 'set_sync_queue')
        if self._queued:
            self.winches.set_sync_queue(s.max_catch_up_s + 0.1)  # type: ignore[attr-defined]
        self._thread: threading.Thread | None = None
        self._wall_start = 0.0
        self._lockstep = s.mode == 'lockstep'
        #: lockstep: what the current step waits for ('' = nothing)
        self.waiting_for = ''
        self.lockstep_wait_s = 0.0  #: wall time spent waiting for the graph's inputs [s]
        #: ... per input ('effort_command', 'sync') [s]
        self.lockstep_waits: dict[str, float] = {}
        self.failed = ''  #: why the run stopped on its own (lockstep: an input that never came)
        #: lockstep with the emulated drives: SYNC periods per step divisor (set at the first SYNC)
        self._sync_every = 0
        self._progress = (0.0, 0.0)  # wall [s], sim [s] at the last progress line

        counted = {'publisher_class': CountedPublisher}  # their counts go on /diagnostics (sent = recorded)
        # lockstep: none dropped, a slow subscriber slows the run down (sam_node.sent); the IMU,
        # best effort on the wall clock, is then reliable (best-effort subscribers still match)
        out = lossless if self._lockstep else (lambda q: q)
        imu_qos = lossless(1) if self._lockstep else QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
        self.pub_joints = self.create_publisher(JointState, 'arm/joint_states', out(10), **counted)
        self.pub_imu = self.create_publisher(Imu, 'platform/imu', imu_qos, **counted)
        self.pub_gt = self.create_publisher(SimGroundTruth, 'sim/ground_truth', out(10), **counted)
        self.pub_clock = self.create_publisher(Clock, '/clock', out(10), **counted)
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        # serialized: the fast path of sam_node.wire
        # one writer per control topic (sam_sim.writers): a second one is refused, the arm holds.
        # On the wall clock best effort (sam_node.sent.best_effort), 10 deep: two writers publishing
        # at once are both seen
        self.effort_writer = CheckedTopic(self, 'arm/effort_command')
        self.effort_writer.subscription = self.create_subscription(
            JointState, 'arm/effort_command', with_message_info(self._on_command_raw),
            10 if self._lockstep else best_effort(10), raw=True)
        self.winch_writer: CheckedTopic | None = None
        #: the layout of the last accepted effort command and where its efforts go (None: in order)
        self._cmd_in = RawInput(JointState, 'effort')
        self._cmd_order: list[int] | None = None
        if isinstance(self.winches, IdealWinches):  # no CAN: the sim is the winch driver too
            self.winch_writer = CheckedTopic(self, 'winch/command')
            self.winch_writer.subscription = self.create_subscription(
                WinchCommand, 'winch/command', with_message_info(self._on_winch_command), 10)
        #: the inject_fault parameter's requests (sam_sim.fault_injection)
        self.faults = FaultInjector(list(self.winches) if hasattr(self.winches, 'error_codes') else None)
        install_param_validation(self, self.params, self._run_settings, self._apply_settings,
                                 errors=(FaultRequestError,))
        #: lockstep: nodes seen stamping /diagnostics on another clock (started without use_sim_time)
        self.wrong_clock: set[str] = set()
        if self._lockstep:
            self.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics, 50)
        #: lockstep with start_paused: set by ~/start
        self._start_requested = threading.Event()
        if not s.start_paused:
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
        self._imu_ratio = _ratio(s.imu_rate_hz, s.rate_hz)
        self._gt_ratio = _ratio(s.ground_truth_rate_hz, s.rate_hz)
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
    def _run_settings(self, v: dict[str, Any]) -> tuple[SimSettings, str]:
        """A set-parameters call's values checked as at start-up, and its fault request (parsed
        before anything is done)."""
        if v[INJECT_FAULT] != '':
            self.faults.parse(v[INJECT_FAULT])
        return build_settings({**v, INJECT_FAULT: ''}, self.cfg), v[INJECT_FAULT]

    def _apply_settings(self, settings: tuple[SimSettings, str], changed: frozenset[str]) -> None:
        s, fault = settings
        with self._lock:
            self.sim.physics.set_damping(s.crane_damping, s.hook_damping)
        if INJECT_FAULT in changed and fault != '':  # a request: it acts each time it is set
            done = self.faults.apply(fault)
            self.get_logger().warning(f'{INJECT_FAULT}: {done} at t = {self._sim_t:.3f} s (sim time)')

    # ------------------------------------------------------------------ winches
    def _initial_lengths(self, rig: Rigging) -> np.ndarray:
        s = self._settings
        if s.initial_cable_lengths is not None:
            try:
                rig.fk(s.initial_cable_lengths)
            except RiggingError as exc:
                raise SimConfigError('initial_cable_lengths', s.initial_cable_lengths.tolist(),
                                     f'lengths with a platform position ({exc})') from exc
            return s.initial_cable_lengths
        ik = rig.ik(s.initial_platform_position)
        if not ik.ok:
            raise SimConfigError('initial_platform_position', s.initial_platform_position.tolist(),
                                 f'a position whose cable lengths {ik.lengths.round(4).tolist()} lie in '
                                 f'[{rig.length_min}, {rig.length_max}] m')
        return ik.lengths

    def _make_winches(self, lengths: np.ndarray) -> WinchBackend:
        s = self._settings
        if s.winches == 'frozen':
            return FrozenWinches(lengths)
        if s.winches == 'ideal':
            return IdealWinches(lengths, config=self.cfg)
        # lockstep: the drives' bus timers (heartbeats produced and watched) count sim time, as the
        # master's do with use_sim_time; a paused simulation then times nothing out
        clock = (lambda: self._sim_t) if s.mode == 'lockstep' else None
        bank = open_epos4_bank(lengths, interface=s.can_interface, channel=s.can_channel, config=self.cfg,
                               clock=clock)
        self.get_logger().info(f'3 emulated EPOS4 drives on {s.can_interface}:{s.can_channel} '
                               f'(node ids {list(self.cfg.can.node_ids)})')
        return bank

    # ------------------------------------------------------------------ command input
    def _on_command_raw(self, raw: bytes, info: Any) -> None:
        if not self.effort_writer.accept(info):  # a second writer: not latched, the arm holds
            if self._lockstep:  # two controllers: the run is not reproducible (sam_sim.writers)
                self._abort(f'lockstep: {self.effort_writer.status()}; a run with two controllers is not '
                            'reproducible: stopping the run')
            return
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
            if self._replied_ns == self._state_ns and self._settings.mode == 'lockstep':
                # a second command for the same state (or a late reply after a timeout): it
                # replaces the latched one but does not step the simulation again
                self.late_replies += 1
            elif 0 < stamp_ns < self._state_ns - self._dt_ns and \
                    self._settings.mode == 'lockstep':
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
        self.command_intervals.add(time.monotonic_ns())

    def _on_winch_command(self, msg: WinchCommand, info: Any) -> None:
        if self.winch_writer is not None and not self.winch_writer.accept(info):
            return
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
        msg = DiagnosticArray(status=[self._diagnostics.status()])
        msg.header.stamp = self.get_clock().now().to_msg()
        self.pub_diag.publish(msg)

    # ------------------------------------------------------------------ loop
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
