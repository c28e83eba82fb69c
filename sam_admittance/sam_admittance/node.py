"""``sam-admittance``: platform force -> platform reference + cable lengths (thin node, docs/design.md §8).

Topics (relative, default namespace ``/sam``; QoS in parentheses):

- sub ``wbc/platform_force`` geometry_msgs/WrenchStamped, force = tau_p in ``hook`` (reliable,
  keep last ``FORCE_QOS_DEPTH`` = 500, i.e. 1 s at 500 Hz: a stall of the node never drops one).
  Each received force is integrated as exactly one admittance step of ``dt = 1 / rate_hz``, in
  arrival order, and the resulting reference is published at once, stamped with the force's
  stamp: sam-wbc replays the forces it sent after that stamp through the same core
  (:mod:`sam_wbc.latency`) to know the reference that its next force will act on. What is not a
  step (published nothing for, counted on ``/diagnostics``): a force from a second writer
  (:mod:`sam_node.ownership`: two writers sending are a conflict, ERROR on ``/diagnostics`` with
  the publisher count, and the reference is held at rest until one writer alone has sent for
  1 s; a restarted sam-wbc is accepted); a non-finite force, or one larger than ``max_force_n``;
  a force faster than the admittance's clock (:mod:`sam_admittance.guards`: stamped before one
  step per period allows, beyond ``stamp_tolerance_periods``, or beyond one step per period of the
  node's clock plus ``catch_up_s``). One force per period, the normal graph, is never dropped.
- sub ``winch/joint_states`` sensor_msgs/JointState (``winch_1..3``, position = cable length [m]):
  at start-up, to start the admittance where the platform really is (FK of the measured
  lengths) unless ``initial_position`` overrides it; nothing is published until then. Later, to
  supervise the winches (with ``winch/status``): while they do not follow (driver not enabled,
  e.g. a drive fault, or no ``winch/joint_states`` for ``winch_timeout_s``) the reference is
  re-anchored on FK of the measured lengths, at rest, so sam-wbc's model stays the real platform
- sub ``winch/status`` sam_msgs/WinchStatus (``enabled``, ``message``)
- pub ``platform/reference`` sam_msgs/PlatformReference (reliable, keep last 1).
  ``header.stamp`` = the stamp of the tau_p whose step produced it. A held reference is stamped
  with the current time (it matches no force sam-wbc sent, so sam-wbc uses it as is): one per
  received force while the winches are off or not following, and while no fresh force arrives
  (stale, ``force_timeout_s``), and during a writer conflict, one per tick of a watchdog timer at
  ``HOLD_WATCHDOG_HZ`` = 50 Hz (``rate_hz`` if lower). Nothing is published before the start
  position is known.
- pub ``winch/command`` sam_msgs/WinchCommand: lengths from ``Rigging.ik``, rates from
  ``Rigging.ik_jacobian`` (reliable, keep last 1)
- pub ``/diagnostics`` diagnostic_msgs/DiagnosticArray (1 Hz)

Parameters (name, default, unit):

- ``rate_hz`` 1000.0 Hz: the admittance step ``dt = 1 / rate_hz``. Must equal sam-wbc's ``rate_hz`` (one step
  per force, and sam-wbc replays with the same dt; give both the same value, as sam_bringup.graph
  and the params files do). A sender faster than dt (lower quartile of the force-stamp intervals
  below dt / 1.5) is reported as a rate mismatch (error log, diagnostics); what it sends beyond one
  step per period is dropped (above). Start-up only.
- ``winches_enabled`` true: false = winches off (lengths frozen, reference held)
- ``force_timeout_s`` 0.1 s: an older force -> hold
- ``max_speed_mps`` sam.yaml ``cable.max_rate`` m/s: platform speed limit
- ``initial_position`` [0.0] m: start x_p in ``hook``; [0.0] = FK of the measured lengths. Start-up only.
- ``log_throttle_s`` 1.0 s: minimum period of repeated warnings
- ``realtime_priority`` 0: SCHED_FIFO priority (1..98) of every thread of the process, 0 = normal
  scheduling; needs root or CAP_SYS_NICE, else a warning (:mod:`sam_node.realtime`). Start-up only.
- ``winch_timeout_s`` 0.5 s: ``winch/joint_states`` older than this -> winches not following; 0 = never
- ``max_force_n`` sam.yaml ``system_mass * gravity`` (about 400 N) N: a larger |tau_p| is rejected
- ``stamp_tolerance_periods`` 0.5: how much earlier than one step per period a force may be stamped
  and still be a step, in periods (the sender's jitter: none with sam-wbc's ``trigger:=joint_state``;
  forces stamped within 1 - stamp_tolerance_periods periods are one step). Start-up only.
- ``catch_up_s`` 0.25 s: the steps beyond one per period of the node's clock that may come at once
  (a stall of this node up to this long is caught up in full). Start-up only.

Services: none (besides rclpy's parameter services).
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import WrenchStamped
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sam_node import NAMESPACE
from sam_node.params import ParamSpec, ParamTable, install_param_validation
from sam_node.cli import quiet_after_shutdown, run_node
from sam_node.ownership import SingleWriter, sequence_number, with_message_info
from sam_node.sent import CountedPublisher, best_effort, lossless, sent_values
from sam_node.wire import FixedLayout, RawInput
from sam_node.realtime import (
    MAX_PRIORITY,
    make_node_realtime,
    validate_priority,
)
from sensor_msgs.msg import JointState
from std_msgs.msg import Header

from sam_description import Rigging, RiggingError, load_config
from sam_msgs.msg import PlatformReference, WinchCommand, WinchStatus

from . import stamps
from .admittance import Admittance, AdmittanceConfig, AdmittanceState
from .errors import AdmittanceConfigError, AdmittanceError, NonFiniteForceError
from .guards import StepRate, default_max_force, force_plausible

#: Winch names in ``winch/joint_states`` (sam-winch-driver's order: node ids of sam.yaml).
WINCH_NAMES = ('winch_1', 'winch_2', 'winch_3')
#: Depth of the platform-force queue (reliable, both ends): 1 s at 500 Hz, so a stall of either
#: node never drops a force (each one is an admittance step that sam-wbc replays).
FORCE_QOS_DEPTH = 500
FORCE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=FORCE_QOS_DEPTH, reliability=ReliabilityPolicy.RELIABLE)
#: Force stamps whose intervals are checked against dt (the lower quartile of the last ones).
RATE_CHECK_SAMPLES = 101
#: The check runs once per this many forces (0.1 s at 500 Hz): a quartile on every force would be a
#: large share of this node's CPU.
RATE_CHECK_EVERY = 50
#: Accepted ratio between the median force interval and dt (beyond: sam-wbc runs at another rate).
RATE_CHECK_FACTOR = 1.5
#: the rate of the timer that detects a stale force and then publishes held references [Hz]
#: (at most rate_hz); while forces arrive, each one is a step and publishes its reference
HOLD_WATCHDOG_HZ = 50.0
COMMAND_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE)


@dataclass(frozen=True)
class RunSettings:
    """The parameters of sam-admittance that may change at run time, checked."""

    config: AdmittanceConfig
    force_timeout_s: float
    log_throttle_s: float
    winch_timeout_s: float
    winches_enabled: bool
    max_force_n: float


class AdmittanceNode(Node):
    """One admittance step of ``1 / rate_hz`` per received force; a timer holds when it is stale."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('sam_admittance', namespace=NAMESPACE, **kwargs)
        cfg = load_config()
        self.params = ParamTable(self, [
            ParamSpec('rate_hz', 1000.0, 'float', 'admittance step dt = 1/rate_hz and hold-timer rate [Hz]; must '
                      'equal sam-wbc rate_hz', read_only=True),
            ParamSpec('winches_enabled', True, 'bool', 'false = winches off: lengths frozen, reference held'),
            ParamSpec('force_timeout_s', 0.1, 'float', 'older force input -> hold [s]'),
            ParamSpec('max_speed_mps', float(cfg.cable.max_rate), 'float', 'platform speed limit [m/s]'),
            ParamSpec('initial_position', [0.0], 'float_array', 'start position x_p of the platform centre in hook '
                      '[m]; [0.0] = from the measured cable lengths (FK of winch/joint_states)', read_only=True),
            ParamSpec('log_throttle_s', 1.0, 'float', 'minimum period of repeated warnings [s]'),
            ParamSpec('winch_timeout_s', 0.5, 'float', 'winch/joint_states older than this [s] (once received) -> the '
                      'winches are not following: re-anchor on the measured lengths; 0 = never'),
            ParamSpec('realtime_priority', 0, 'int',
                      f'SCHED_FIFO priority of the whole process, 1..{MAX_PRIORITY}; 0 = normal scheduling',
                      read_only=True),
            ParamSpec('max_force_n', default_max_force(cfg), 'float', 'largest plausible platform force |tau_p|; '
                      'a larger one is rejected (default: the weight on the cables, sam.yaml)', 'N', (1e-3, 1e6)),
            ParamSpec('stamp_tolerance_periods', 0.5, 'float', 'how much earlier than one step per period a force '
                      'may be stamped and still be a step (the sender\'s stamp jitter), in periods', '', (0.0, 10.0),
                      read_only=True),
            ParamSpec('catch_up_s', 0.25, 'float', 'steps beyond one per period of the node clock that may be '
                      'integrated at once, as time (a stall this long is caught up in full)', 's', (0.0, 10.0),
                      read_only=True),
        ], AdmittanceConfigError)
        values = self.params.values()
        prio = values['realtime_priority']
        try:
            validate_priority(prio)
        except ValueError:
            raise AdmittanceConfigError('realtime_priority', prio, f'0 (normal scheduling) or 1..{MAX_PRIORITY}') from None
        self.rigging = Rigging.from_config(cfg)
        rate = values['rate_hz']
        if not 1.0 <= rate <= 5000.0:
            raise AdmittanceConfigError('rate_hz', rate, '1 .. 5000 Hz')
        settings = self._settings(values)
        self._timeout, self._throttle = settings.force_timeout_s, settings.log_throttle_s
        self._winch_timeout, self._max_force = settings.winch_timeout_s, settings.max_force_n
        self._measured: np.ndarray | None = None  # last valid measured lengths [m]
        self._measured_time = -math.inf
        self._driver_enabled: bool | None = None  # None: no winch/status seen (ideal winches, tests)
        self._driver_message = ''
        self._not_following_steps = 0
        x0 = self._initial_position(values['initial_position'])
        self.core = Admittance(settings.config, self.rigging, x0 if x0 is not None else cfg.platform.nominal_position)
        #: False until the start position is known (measured lengths, or initial_position)
        self.started = x0 is not None
        self._rejected_lengths = 0
        self.winches_enabled = settings.winches_enabled
        self._force_time = -math.inf
        self._dt = 1.0 / rate
        self._force_stamps: deque[int] = deque(maxlen=RATE_CHECK_SAMPLES)  # [ns], sender's clock
        self._rate_checks = 0
        self._rate_mismatch = ''
        self._held = True  # the last published reference was a held one (the timer publishes)
        self._steps = 0
        self._clamped_steps = 0
        self._rejected = 0
        self._implausible = 0
        self._reason = 'waiting for wbc/platform_force'
        #: simulation time (use_sim_time): every input is taken at the step its stamp says. The
        #: driver's winch/joint_states and winch/status stamped s act on the forces stamped after
        #: s (in lockstep they always arrive before those forces); the supervision counts the
        #: forces' stamps; held references carry the stamps of sam_admittance.stamps. So a run
        #: does not depend on the processes' scheduling.
        self._sim = bool(self.get_parameter('use_sim_time').value)
        self._inputs: deque[tuple[int, Any, Any]] = deque()  # sim time: (stamp [ns], apply, msg) in arrival order
        self._force_ns = -1  # stamp of the last force received [ns]
        #: which forces are steps (sam_admittance.guards): their stamps' schedule, the node's clock
        self.rate = StepRate(rate, values['stamp_tolerance_periods'], values['catch_up_s'])
        #: the node's clock at the event being handled (a force, a timer tick) [s]: read once per event
        #: (on simulation time a read costs more than the writer check)
        self._event_t = self._clock_s()
        #: one writer on wbc/platform_force (sam_node.ownership); its window counts the node's clock
        self.writer = SingleWriter(self.resolve_topic_name('wbc/platform_force'), now=lambda: self._event_t)
        self._writers_logged = 1
        out_qos = lossless(COMMAND_QOS) if self._sim else COMMAND_QOS  # sim time: none dropped (sam_node.sent)
        self.pub_ref = self.create_publisher(PlatformReference, 'platform/reference', out_qos,
                                             publisher_class=CountedPublisher)
        self.pub_cmd = self.create_publisher(WinchCommand, 'winch/command', out_qos,
                                             publisher_class=CountedPublisher)
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        # serialized: the fast path of sam_node.wire; both outputs are packed the same way
        self._force_in = RawInput(WrenchStamped, 'wrench.force')
        self.force_sub = self.create_subscription(WrenchStamped, 'wbc/platform_force',
                                                  with_message_info(self._on_force_raw), FORCE_QOS, raw=True)
        self._ref_layout = FixedLayout.of_message(PlatformReference(header=Header(frame_id='hook')))
        self._cmd_layout = FixedLayout.of_message(WinchCommand(length=[0.0] * 3, velocity=[0.0] * 3))
        if not self.started:
            self._reason = 'waiting for winch/joint_states (measured cable lengths) to start'
        # the newest lengths and status are what counts; on simulation time every one (sam_node.sent)
        measured = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE) if self._sim else best_effort()
        self.create_subscription(JointState, 'winch/joint_states', self._stamped(self._on_lengths), measured)
        self.create_subscription(WinchStatus, 'winch/status', self._stamped(self._on_winch_status), measured)
        if self._sim and self.started:
            # sim time: the start reference before any force and any time (the graph waits at
            # t = 0 for sam-wbc, which waits for it), on the wall clock until the first force
            from rclpy.clock import Clock, ClockType

            self._bootstrap = self.create_timer(0.1, self._publish_start, clock=Clock(clock_type=ClockType.STEADY_TIME))
        # a watchdog, not the step clock (each force is one step): 50 Hz, or rate_hz if lower
        self.create_timer(1.0 / min(rate, HOLD_WATCHDOG_HZ), self._step)
        self.create_timer(1.0, self._publish_diagnostics)
        install_param_validation(self, self.params, self._settings, self._apply_settings,
                                 errors=(AdmittanceError, ValueError, TypeError))
        make_node_realtime(self, prio)
        where = (f'x_p = {self.core.x.tolist()} m (initial_position)' if self.started else
                 'waiting for winch/joint_states to start from the measured cable lengths')
        self.get_logger().info(f'sam-admittance ready at {rate:g} Hz, winches '
                               f'{"enabled" if self.winches_enabled else "OFF (lengths frozen)"}, {where}')

    # ------------------------------------------------------------------ parameters
    def _settings(self, v: dict[str, Any]) -> RunSettings:
        """The parameters that may change at run time, from the table's values ``v``, checked."""
        for name in ('force_timeout_s', 'log_throttle_s'):
            if not 0.0 < v[name] <= 60.0:
                raise AdmittanceConfigError(name, v[name], '0 < value <= 60 s')
        if not 0.0 <= v['winch_timeout_s'] <= 60.0:
            raise AdmittanceConfigError('winch_timeout_s', v['winch_timeout_s'], '0 <= value <= 60 s (0 = never)')
        speed = v['max_speed_mps']
        if not speed > 0.0:
            raise AdmittanceConfigError('max_speed_mps', speed, 'a finite speed > 0 m/s')
        # M_adm and D_adm come from sam.yaml only (SAM_CONFIG selects another file): sam-wbc
        # predicts the platform acceleration from the same values for its coupling compensation.
        config = AdmittanceConfig.from_description(rate_hz=v['rate_hz'], max_speed=speed)
        return RunSettings(config, v['force_timeout_s'], v['log_throttle_s'], v['winch_timeout_s'],
                           v['winches_enabled'], v['max_force_n'])

    def _apply_settings(self, s: RunSettings, changed: frozenset[str]) -> None:
        x, v = self.core.x, self.core.v
        self.core = Admittance(s.config, self.rigging, x)
        self.core.v = v
        self._timeout, self._throttle, self._winch_timeout = s.force_timeout_s, s.log_throttle_s, s.winch_timeout_s
        self._max_force = s.max_force_n
        if 'winches_enabled' in changed:
            self.winches_enabled = s.winches_enabled
            self.get_logger().info(f'winches {"enabled" if self.winches_enabled else "OFF: lengths frozen"}')

    def _initial_position(self, value: list[float]) -> np.ndarray | None:
        """The ``initial_position`` override, or None (= start from the measured lengths)."""
        x0 = np.array(value, dtype=float)
        if x0.shape == (1,) and x0[0] == 0.0:
            return None
        if x0.shape != (3,):
            raise AdmittanceConfigError('initial_position', x0.tolist(),
                                        '[0.0] (from the measured cable lengths) or 3 finite numbers [m]')
        ik = self.rigging.ik(x0)
        if not ik.ok:
            raise AdmittanceConfigError('initial_position', x0.tolist(),
                                        f'a position whose cable lengths {ik.lengths.round(4).tolist()} lie in '
                                        f'[{self.rigging.length_min}, {self.rigging.length_max}] m')
        return x0

    # ------------------------------------------------------------------ loop
    def _stamped(self, apply: Any) -> Any:
        """A subscription callback: at once, or on sim time queued until a later force (see __init__)."""
        if not self._sim:
            return apply

        def queue(msg: Any) -> None:
            self._inputs.append((msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec, apply, msg))

        return queue

    def _take_inputs(self, before_ns: int) -> None:
        """Sim time: apply the queued driver messages stamped before ``before_ns``."""
        q = self._inputs
        while q and q[0][0] < before_ns:
            _, apply, msg = q.popleft()
            apply(msg)

    def _now(self) -> float:
        """The supervision's time [s]: the last force's stamp on sim time, else the monotonic clock."""
        return self._force_ns * 1e-9 if self._sim else time.monotonic()

    def _clock_s(self) -> float:
        """The force watchdog's clock [s]: the node's clock on sim time (a force stamped t comes
        before /clock passes t + dt in lockstep), else the monotonic clock."""
        return self.get_clock().now().nanoseconds * 1e-9 if self._sim else time.monotonic()

    def _publish_start(self) -> None:
        """Sim time, until the first force: the start reference, at rest (the bootstrap timer)."""
        if self._force_ns >= 0:
            self._bootstrap.cancel()
            return
        self._publish(self.core.hold(), None)

    def _on_lengths(self, msg: JointState) -> None:
        """Measured cable lengths: the start position (FK) and the winch supervision."""
        try:
            names = list(msg.name)
            if names and sorted(names) != sorted(WINCH_NAMES):
                raise ValueError(f'names {names}, expected {list(WINCH_NAMES)}')
            if len(msg.position) != 3:
                raise ValueError(f'{len(msg.position)} positions, expected 3')
            order = [names.index(n) for n in WINCH_NAMES] if names else [0, 1, 2]
            lengths = np.asarray(msg.position, dtype=float)[order]
            if not np.all(np.isfinite(lengths)):
                raise ValueError(f'non-finite lengths {lengths.tolist()}')
            self.rigging.require_in_range(lengths)
            x0 = self.rigging.fk(lengths) if not self.started else None
            if x0 is not None:
                self.core.reset(x0)
        except (ValueError, RiggingError) as exc:
            self._rejected_lengths += 1
            self.get_logger().error(f'rejected winch/joint_states: {exc} (ignored)', throttle_duration_sec=self._throttle)
            return
        self._measured = lengths
        self._measured_time = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9 if self._sim else time.monotonic()
        if x0 is not None:
            self.started = True
            self._reason = ''
            self.get_logger().info(f'started from the measured cable lengths {lengths.round(4).tolist()} m: '
                                   f'x_p = {x0.round(4).tolist()} m')

    def _on_winch_status(self, msg: WinchStatus) -> None:
        self._driver_enabled, self._driver_message = bool(msg.enabled), msg.message

    def _winches_not_following(self) -> str:
        """Why the winches do not follow the commands ('' when they do, or nothing tells otherwise)."""
        if self._driver_enabled is False:
            return f'winch driver not enabled ({self._driver_message or "no reason given"})'
        if self._winch_timeout > 0.0 and self._measured is not None:
            age = self._now() - self._measured_time
            if age > self._winch_timeout:
                return f'winch/joint_states stale ({age:.2f} s > {self._winch_timeout} s)'
        return ''

    def _check_rate(self, stamp_ns: int) -> None:
        """Report a sender whose force interval (sender's stamps) does not match this node's dt.

        A diagnostic, not a refusal: on a loaded machine sam-wbc's timer runs late and its median
        interval grows (beyond 1.5 dt, for seconds) although both
        nodes are configured alike; refusing then would stop the loop exactly when it is stressed.
        The rate is made consistent by construction instead: one ``rate_hz`` for both (sam_bringup.graph,
        sam_description/config/*.params.yaml). What this catches is a sender configured *faster*
        than dt, the one mismatch load cannot produce: the lower quartile of its intervals is below dt / 1.5.
        """
        stamps = self._force_stamps
        if stamp_ns <= 0 or (stamps and stamp_ns <= stamps[-1]):
            return  # unstamped (tests, tools) or out of order: no rate to measure
        stamps.append(stamp_ns)
        self._rate_checks += 1
        if len(stamps) < RATE_CHECK_SAMPLES or self._rate_checks % RATE_CHECK_EVERY:
            return
        low = float(np.percentile(np.diff(np.asarray(stamps, dtype=np.int64)), 25)) * 1e-9
        if low < self._dt / RATE_CHECK_FACTOR:
            if not self._rate_mismatch:
                self.get_logger().error(
                    f'wbc/platform_force arrives every {low * 1e3:.2f} ms (lower quartile of the stamps) but '
                    f'rate_hz = {1.0 / self._dt:g} Hz (dt {self._dt * 1e3:.2f} ms): sam-wbc and sam-admittance must '
                    'use the same rate_hz (one admittance step per force, replayed by sam-wbc with the same dt)')
            self._rate_mismatch = f'rate mismatch: forces every {low * 1e3:.2f} ms, dt {self._dt * 1e3:.2f} ms'
        elif self._rate_mismatch:
            self.get_logger().info('force rate matches rate_hz again')
            self._rate_mismatch = ''

    def _hold_reason(self) -> str:
        """Why no step may be integrated now ('' = integrate), winches first."""
        if not self.started:
            return self._reason
        if not self.winches_enabled:
            return 'winches off: lengths frozen'
        why = self._winches_not_following()
        if why:
            return f'{why}: reference held at the measured platform position'
        return ''

    @quiet_after_shutdown
    def _on_force_raw(self, raw: bytes, info: Any) -> None:
        self._event_t = self._clock_s()
        if not self._one_writer(info):
            return
        force = self._force_in
        v = force.unpack(raw)
        if v is None:  # the first force, or another layout (frame_id): rclpy
            msg = force.deserialize(raw)
            force.learn(raw, msg)
            self._on_force(msg, self._event_t)
            return
        (f,) = force.spans
        self._integrate(np.array(v[f], dtype=float), force.stamp(v), self._event_t)

    def _one_writer(self, info: Any) -> bool:
        """The writer check of ``wbc/platform_force`` (sam_node.ownership): False = refused, not a step."""
        w = self.writer
        ok = w.accept(sequence_number(info))
        if ok and w.writers_seen > self._writers_logged:
            self._writers_logged = w.writers_seen
            self.get_logger().info(f'{w.topic}: a new writer (its producer restarted); accepted')
        elif not ok:
            self._writers_logged = w.writers_seen
            self._reason = w.describe(self.force_sub.get_publisher_count())
            self.get_logger().error(f'{self._reason}; {w.refused} force(s) refused (not integrated)',
                                    throttle_duration_sec=self._throttle)
        return ok

    def _on_force(self, msg: WrenchStamped, t: float | None = None) -> None:
        """One admittance step with this force, received at ``t`` (node clock [s]; None: now);
        the reference carries the force's stamp."""
        self._integrate(np.array([msg.wrench.force.x, msg.wrench.force.y, msg.wrench.force.z]),
                        (msg.header.stamp.sec, msg.header.stamp.nanosec), self._clock_s() if t is None else t)

    def _integrate(self, f: np.ndarray, stamp: tuple[int, int], t: float) -> None:
        fx, fy, fz = f.tolist()
        if not (math.isfinite(fx) and math.isfinite(fy) and math.isfinite(fz)):
            self._rejected += 1
            self.get_logger().error(f'rejected platform force: {NonFiniteForceError(f)} (not integrated)',
                                    throttle_duration_sec=self._throttle)
            return
        if not force_plausible(fx, fy, fz, self._max_force):
            self._implausible += 1
            self.get_logger().error(
                f'rejected platform force {f.tolist()} N: |tau_p| = {math.sqrt(fx * fx + fy * fy + fz * fz):.4g} N '
                f'> max_force_n = {self._max_force:g} N (not integrated)', throttle_duration_sec=self._throttle)
            return
        stamp_ns = stamp[0] * 1_000_000_000 + stamp[1]
        self._check_rate(stamp_ns)
        if not self.rate.admit(stamp_ns, t):
            self.get_logger().warning(
                f'wbc/platform_force faster than rate_hz = {1.0 / self._dt:g} Hz: {self.rate.early} force(s) stamped '
                f'early and {self.rate.over_budget} beyond the node clock dropped (not steps)',
                throttle_duration_sec=self._throttle)
            return
        if self._sim:
            self._force_ns = max(self._force_ns, stamp_ns)
            self._take_inputs(stamp_ns)
        self._force_time = t
        if self._hold_reason():
            if self.started:  # winches off or not following: one held reference per force
                self._publish_held()
            return
        try:
            state = self.core.step(f)
        except (AdmittanceError, RiggingError) as exc:
            self._reason = f'admittance step failed: {exc}: holding'
            self.get_logger().error(self._reason, throttle_duration_sec=self._throttle)
            self._publish(self.core.hold(), None)
            return
        self._reason = ''
        self._held = False
        if state.clamped:
            self._clamped_steps += 1
            self.get_logger().warning(f'reference limited by {", ".join(state.reasons)}: publishing the '
                                      'reachable one', throttle_duration_sec=self._throttle)
        self._steps += 1
        self._publish(state, stamp)

    @quiet_after_shutdown
    def _step(self) -> None:
        """Watchdog timer: while no fresh force arrives, hold and publish held references."""
        if not self.started:
            # Publishing a guessed position would make sam-wbc latch its hold pose on it and the
            # winches drive the platform there: publish nothing until it is measured.
            self.get_logger().warning(f'{self._reason} (set initial_position to override)',
                                      throttle_duration_sec=max(self._throttle, 5.0))
            return
        self._event_t = now = self._clock_s()
        if now - self._force_time <= self._timeout and not self.writer.in_conflict:
            return  # fresh forces: each one is integrated, or held, and published by _integrate
        self._publish_held()

    def _publish_held(self) -> None:
        """Publish a held reference: winches off, winches not following, or a stale force."""
        age = self._clock_s() - self._force_time
        why = self._winches_not_following() if self.winches_enabled else ''
        if self.writer.in_conflict:
            # two writers on wbc/platform_force: neither is integrated; at rest where the reference is
            state = self.core.hold()
            self._reason = self.writer.describe(self.force_sub.get_publisher_count())
        elif not self.winches_enabled:
            state = self.core.hold()
            self._reason = 'winches off: lengths frozen'
        elif why:
            # Integrating on would move the reference (and sam-wbc's model of the platform) away from
            # the real, stopped platform. Stay at rest where the cables say the platform is, and
            # command exactly those lengths, so re-enabled drives do not jump.
            self._not_following_steps += 1
            state = self.core.hold()
            if self._measured is not None:
                try:
                    state = self.core.reset(self.rigging.fk(self._measured))
                except RiggingError:
                    pass
            self._reason = f'{why}: reference held at the measured platform position'
            self.get_logger().warning(self._reason, throttle_duration_sec=self._throttle)
        else:
            state = self.core.hold()
            self._reason = (f'platform force stale ({age:.3f} s > {self._timeout} s): holding'
                            if math.isfinite(age) else 'waiting for wbc/platform_force: holding')
            if math.isfinite(age):
                self.get_logger().warning(self._reason, throttle_duration_sec=self._throttle)
        self._held = True
        self._publish(state, None)

    def _publish(self, s: AdmittanceState, stamp: tuple[int, int] | None) -> None:
        """Reference + winch command; ``stamp`` = (sec, nanosec) of the integrated force (None: now, held)."""
        if stamp is None and self._sim:  # held: a stamp no force has (sam_admittance.stamps)
            stamp = divmod(stamps.held_ns(self._force_ns), 1_000_000_000)
        elif stamp is None:
            stamp = self.get_clock().now().seconds_nanoseconds()
        self.pub_ref.publish(self._ref_layout.pack((*stamp, *s.position.tolist(), *s.velocity.tolist(),
                                                    *s.acceleration.tolist(), bool(s.clamped))))
        self.pub_cmd.publish(self._cmd_layout.pack((*stamp, *np.asarray(s.lengths, dtype=float).tolist(),
                                                    *np.asarray(s.length_rates, dtype=float).tolist())))

    def _publish_diagnostics(self) -> None:
        st = DiagnosticStatus(name='sam_admittance: admittance + rigging IK', hardware_id='sam')
        self._event_t = self._clock_s()
        if self.writer.in_conflict:
            st.level = DiagnosticStatus.ERROR
            st.message = self.writer.describe(self.force_sub.get_publisher_count())
        else:
            st.level = DiagnosticStatus.OK if not self._reason else DiagnosticStatus.WARN
            st.message = self._reason or ('clamped' if self.core.state.clamped else 'following tau_p')
        values = {'started': self.started, 'steps': self._steps, 'clamped_steps': self._clamped_steps,
                  'rejected_forces': self._rejected, 'implausible_forces': self._implausible,
                  'max_force_n': f'{self._max_force:g}', **self.rate.values(), **self.writer.values(),
                  f'{self.writer.topic} publishers': self.force_sub.get_publisher_count(),
                  'rejected_lengths': self._rejected_lengths,
                  'not_following_steps': self._not_following_steps, 'held': self._held,
                  'rate_mismatch': self._rate_mismatch or 'no',
                  'winches_enabled': self.winches_enabled, 'position': self.core.x.round(5).tolist(),
                  'lengths': self.core.state.lengths.round(5).tolist()}
        st.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()] + sent_values(self)
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = self.get_clock().now().to_msg()
        self.pub_diag.publish(arr)


def main(args: list[str] | None = None) -> int:
    return run_node('sam-admittance', AdmittanceNode, (AdmittanceError,), args, __doc__)


if __name__ == '__main__':
    raise SystemExit(main())
