"""``sam-winch-driver``: the ROS 2 node around :class:`~sam_winch_driver.driver.WinchDriver`.

Topics (relative, namespace ``/sam`` by default):

- sub ``winch/command`` (sam_msgs/WinchCommand, reliable): desired cable lengths [m] + rates [m/s];
  one writer (``sam_node.ownership``): while two writers send, every command is refused and the
  driver holds (as on a command timeout), ERROR on ``/diagnostics`` with the publisher count;
  implausible commands (a jump, a rate beyond twice ``max_rate``) are rejected
- pub ``winch/joint_states`` (sensor_msgs/JointState): ``winch_1..3``, position = cable length [m],
  velocity = cable rate [m/s], effort = motor current [A]
- pub ``winch/status`` (sam_msgs/WinchStatus), ``/diagnostics`` (diagnostic_msgs/DiagnosticArray)
- services ``~/enable``, ``~/disable``, ``~/recover``, ``~/halt`` (std_srvs/Trigger); they block the
  node's (single-threaded) executor until they answer (recover: the drives reboot), the SYNC thread runs on

The SYNC cycle runs in the driver's own thread on a monotonic schedule, never in the executor:
the node only hands commands in (``driver.command``) and snapshots out (``driver.status``).

With ``use_sim_time:=true`` the cycle runs on simulated time instead (``/clock``, e.g. from sam-sim
in lockstep): one SYNC per ``sync_period_s`` of that clock, at its whole multiples; each cycle
first waits for the drives' answers to the last SYNC and, while commands come one per period, for
the command stamped with the last period (:meth:`WinchDriver._loop_sim`); every timeout
(heartbeat, TPDO, command, enable) counts simulated time; the commands' stamps are their time.
With ``auto_enable`` the drives are enabled in the first cycles (not awaited at start-up).
"""

from __future__ import annotations

import math
import sys
import threading
import time
from collections.abc import Callable

import can
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from builtin_interfaces.msg import Time
from rosgraph_msgs.msg import Clock
from sam_node import NAMESPACE
from sam_node.cli import detach_time_source, make_executor, quiet_after_shutdown, run_node
from sam_node.ownership import SingleWriter, sequence_number, with_message_info
from sam_node.params import ParamSpec, ParamTable, install_param_validation
from sam_node.realtime import make_node_realtime, tune_node_cpus, validate_cpus, validate_latency
from sam_node.sent import CountedPublisher, best_effort, lossless, sent_values
from sam_node.can_bus import INTERFACES, CanBusError, bus_counters, open_can_bus, parse_udp_channel
from sam_node.wire import RawInput, clock_ns
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from sam_description.config import load_config
from sam_msgs.msg import DriveStatus as DriveStatusMsg
from sam_msgs.msg import WinchCommand, WinchStatus

from .cia402 import DriveState
from .config import DriverConfig
from .driver import WinchDriver
from .status import DriverStatus, Mode
from .timing import GIL_SWITCH_INTERVAL_S, SimClock, freeze_gc
from .errors import BusOpenError, CommandError, ConfigurationError, WinchError

def open_bus(interface: str, channel: str, bitrate: int) -> can.BusABC:
    """Open the python-can bus the parameters describe (``sam_node.can_bus``)."""
    if interface not in INTERFACES:
        raise ConfigurationError('interface', interface, f'one of {", ".join(INTERFACES)}')
    try:
        return open_can_bus(interface, channel, bitrate=bitrate)
    except CanBusError as exc:
        raise BusOpenError(str(exc)) from exc



def _spec(name: str, default: object, description: str, *, range: tuple[float, float] | None = None) -> ParamSpec:
    """A driver parameter: fixed at start-up (every one shapes the bus configuration), its kind
    that of its default (None: a list of integers, unset)."""
    kind = {bool: 'bool', int: 'int', float: 'float', str: 'str'}.get(type(default), 'int_array')
    return ParamSpec(name, default, kind, description, range=range, read_only=True)


class WinchDriverNode(Node):
    """Thin ROS wrapper: parameters -> DriverConfig, topics/services <-> the driver core."""

    def __init__(self, *, bus: can.BusABC | None = None, **kwargs: object) -> None:
        kwargs.setdefault('namespace', NAMESPACE)
        super().__init__('sam_winch_driver', **kwargs)  # type: ignore[arg-type]
        cfg = load_config()
        d = DriverConfig.from_sam_config(cfg)
        self.params = ParamTable(self, [
            _spec('interface', 'socketcan', f'CAN backend: {" | ".join(INTERFACES)}'),
            _spec('channel', 'can0', 'CAN channel: can0 / vcan0 (socketcan), GROUP:PORT such as '
                      '239.74.163.2:43113 (udp_multicast: every process on the host with the same group and '
                      'port), ws://127.0.0.1:PORT/ (remote, see sam-can-hub), a name (virtual)'),
            _spec('bitrate', d.bitrate, 'CAN bit rate [bit/s] for the bus-load budget (SocketCAN: set it '
                      'with ip link)', range=(10_000, 1_000_000)),
            _spec('node_ids', list(d.node_ids), 'CANopen node ids of winch 1..3 (1..127)'),
            _spec('sync_period_s', d.sync_period_s, 'SYNC / control period [s]', range=(1e-4, 0.255)),
            _spec('heartbeat_period_s', d.heartbeat_period_s,
                      'producer heartbeat period of the drives and the master [s]', range=(0.01, 10.0)),
            _spec('heartbeat_timeout_s', d.heartbeat_timeout_s,
                      'heartbeat consumer timeout, master and drives [s] (>= 2 periods)', range=(0.02, 60.0)),
            _spec('command_timeout_s', d.command_timeout_s, 'no command for this long -> hold position [s]',
                      range=(1e-4, 10.0)),
            _spec('max_bus_load', d.max_bus_load, 'refuse to start above this computed bus load [0..1]',
                      range=(0.01, 1.0)),
            _spec('tpdo2_divider', d.tpdo2_divider, 'TPDO2 (current, limit sensors) every n-th SYNC',
                      range=(1, 240)),
            _spec('max_rate', d.max_rate, 'cable rate limit of the target profile [m/s] '
                      '(default: min(cable.max_rate, 90 % of the motor speed))', range=(1e-3, 1.0)),
            _spec('max_accel', d.max_accel, 'cable acceleration limit of the target profile [m/s^2] '
                      '(default: 80 % of the motor acceleration)', range=(1e-3, 10.0)),
            _spec('auto_enable', False, 'enable the drives right after start-up'),
            _spec('publish_rate_hz', 100.0, 'rate of joint_states and status [Hz]', range=(1.0, 1000.0)),
            _spec('diagnostics_period_s', 1.0, 'period of /diagnostics [s] (also sent at once when the '
                      'status message changes)', range=(0.01, 60.0)),
            _spec('realtime_priority', 0, 'SCHED_FIFO priority of the SYNC thread, 0 = normal scheduling '
                      '(needs CAP_SYS_NICE)', range=(0, 99)),
            _spec('sync_spin_s', d.sync_spin_s, 'busy-wait this long before each SYNC instead of sleeping '
                      '(after taking in the received frames) [s]; 0 = sleep to the slot; at most 1/4 of '
                      'sync_period_s; costs that much CPU per cycle', range=(0.0, 0.06375)),
            _spec('process_realtime_priority', 0, 'SCHED_FIFO priority of every other thread of the process '
                      '(executor, DDS, CAN receive), 0 = normal scheduling (needs CAP_SYS_NICE)', range=(0, 98)),
            _spec('cpu_affinity', None, 'CPUs for every thread of the process, '
                      'e.g. [1] (as taskset -a -c); unset = all CPUs'),
            _spec('cpu_dma_latency_us', -1, 'hold this CPU wake-up latency limit [us] machine-wide while the '
                      'driver runs (/dev/cpu_dma_latency, needs write access); 0 = no deep idle; -1 = no request',
                      range=(-1, 2_000_000_000)),
            _spec('eds_path', '', 'vendor EDS of the drives; empty = built-in EPOS4 object subset'),
            _spec('auto_recover_max', d.auto_recover_max, 'automatic re-enables after a communication fault '
                      '(heartbeat, TPDO silence, 0x8130, the bus down) per auto_recover_window_s; 0 = every fault '
                      'waits for ~/recover; never after any other fault', range=(0, 100)),
            _spec('auto_recover_window_s', d.auto_recover_window_s, 'the window of auto_recover_max [s]',
                      range=(1.0, 3600.0)),
            _spec('auto_recover_max_outage_s', d.auto_recover_max_outage_s, 'a communication outage longer '
                      'than this [s] (from the fault to every drive answering) waits for ~/recover',
                      range=(0.01, 600.0)),
            _spec('max_command_jump_m', d.max_command_jump_m, 'a command farther than max_rate x (time since '
                      'the last one) + this [m] from the last accepted one (within command_timeout_s) is '
                      'rejected; 0 = no check', range=(0.0, 1.0)),
        ])
        # every parameter shapes the bus configuration written to the drives at start-up
        install_param_validation(self, self.params, dict, None, fixed_reason='read-only while running; restart the driver')

        v = self.params.values()
        iface = v['interface']
        if iface not in INTERFACES:
            raise ConfigurationError('interface', iface, f'one of {", ".join(INTERFACES)}')
        if iface == 'udp_multicast':
            try:
                parse_udp_channel(v['channel'])
            except CanBusError as exc:
                raise ConfigurationError('channel', v['channel'], f'GROUP:PORT ({exc})') from None
        ids = tuple(int(i) for i in v['node_ids'])
        cpus: list[int] | None = None if v['cpu_affinity'] is None else list(v['cpu_affinity'])  # None: all CPUs
        for name, check in (('cpu_affinity', lambda: validate_cpus(cpus)),
                            ('cpu_dma_latency_us',
                             lambda: validate_latency(v['cpu_dma_latency_us'], allow_none=True))):
            try:
                check()
            except ValueError as exc:
                raise ConfigurationError(name, v[name], str(exc)) from None
        self.config = DriverConfig.from_sam_config(
            cfg, node_ids=ids, bitrate=v['bitrate'], sync_period_s=v['sync_period_s'],
            heartbeat_period_s=v['heartbeat_period_s'], heartbeat_timeout_s=v['heartbeat_timeout_s'],
            command_timeout_s=v['command_timeout_s'], max_bus_load=v['max_bus_load'],
            tpdo2_divider=v['tpdo2_divider'], max_rate=v['max_rate'], max_accel=v['max_accel'],
            realtime_priority=v['realtime_priority'], sync_spin_s=v['sync_spin_s'],
            eds_path=v['eds_path'], auto_recover_max=v['auto_recover_max'],
            auto_recover_window_s=v['auto_recover_window_s'],
            auto_recover_max_outage_s=v['auto_recover_max_outage_s'],
            max_command_jump_m=v['max_command_jump_m']).validate()
        self.names = self.config.names

        #: on simulated time (use_sim_time): the cycle's clock, set from /clock
        self.sim_clock: SimClock | None = None
        self._clock_stop = False
        if self.get_parameter('use_sim_time').value:
            self.sim_clock = SimClock(self.get_clock().now().nanoseconds * 1e-9)
            # raw: wire.clock_ns per tick (builtin_interfaces/Time after the 4-byte CDR header).
            # It is the node's only clock on simulated time (every stamp is a cycle's slot), so
            # rclpy's time source, which would take every /clock as well, is detached. It is taken
            # on a node and thread of its own: a service blocks the node's executor until it
            # answers (recover waits for the drives' fresh TPDO2s), and the cycle it waits for runs
            # on this clock.
            self._clock_node = Node(f'{self.get_name()}_clock', namespace=self.get_namespace(), context=self.context,
                                    start_parameter_services=False, enable_rosout=False)
            self._clock_node.create_subscription(Clock, '/clock', self._on_clock_raw,
                                                 QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE), raw=True)
            self._clock_executor = make_executor(self.context)
            self._clock_executor.add_node(self._clock_node)
            self._clock_thread = threading.Thread(target=self._spin_clock, name='sim-clock', daemon=True)
            self._clock_thread.start()
            detach_time_source(self)
        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        out_qos = lossless(reliable) if self.sim_clock is not None else reliable  # sim time: none dropped (sam_node.sent)
        self.pub_joints = self.create_publisher(JointState, 'winch/joint_states', out_qos,
                                                publisher_class=CountedPublisher)
        self.pub_status = self.create_publisher(WinchStatus, 'winch/status', out_qos, publisher_class=CountedPublisher)
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', reliable)
        # serialized: the fast path of sam_node.wire
        self._cmd_in = RawInput(WinchCommand, 'length', 'velocity')
        # on simulated time every command counts (the cycle takes the one of its period): a queue,
        # not the newest only
        self._cmd_sub = self.create_subscription(WinchCommand, 'winch/command', with_message_info(self._on_command_raw),
                                                 QoSProfile(depth=16, reliability=ReliabilityPolicy.RELIABLE)
                                                 if self.sim_clock is not None else best_effort(), raw=True)
        #: one writer on winch/command (sam_node.ownership); its clock is the driver's (set below)
        self._writer = SingleWriter(self.resolve_topic_name('winch/command'), now=lambda: self.driver.now())
        self.commands_rejected = 0  #: commands rejected as invalid or implausible
        self._can_drops_logged = 0  # CAN frames lost to a full receive buffer, as last logged
        # Services may block (recover reboots drives): their own group, so publishing goes on.
        services = MutuallyExclusiveCallbackGroup()
        for name, fn in (('~/enable', self._enable), ('~/disable', self._disable),
                         ('~/recover', self._recover), ('~/halt', self._halt)):
            self.create_service(Trigger, name, self._trigger(fn), callback_group=services)

        channel = v['channel']
        self.driver = WinchDriver(self.config, bus if bus is not None else open_bus(iface, channel, self.config.bitrate),
                                  own_bus=bus is None, sim_clock=self.sim_clock)
        if bus is None and iface == 'remote':
            # the hub's websocket is dead once the hub is gone: a new connection, once it is back
            self.driver.reopen_bus = lambda: open_bus(iface, channel, self.config.bitrate)
        self.get_logger().info(f'CAN {iface}:{channel}, drives {list(ids)}, SYNC {1e3 * self.config.sync_period_s:g} ms, '
                               f'computed bus load {100 * self.driver.bus_load.load:.1f} % '
                               f'(max {100 * self.config.max_bus_load:.0f} %)')
        prio = int(v['process_realtime_priority'])
        # before start(): the SYNC thread sets its own realtime_priority
        make_node_realtime(self, prio, 'process_realtime_priority')
        # also before start(): the SYNC thread inherits the CPU mask
        self._latency_request = tune_node_cpus(self, cpus, int(v['cpu_dma_latency_us']))
        self._last_message = ''
        self._diag_due = 0.0
        self._diag_period = float(v['diagnostics_period_s'])
        if self.sim_clock is not None:
            # simulated time: published from the cycle (before its SYNC), stamped with its slot, so
            # that every run publishes the same snapshots at the same times
            every = max(1, round(1.0 / (v['publish_rate_hz'] * self.config.sync_period_s)))
            self.driver.sim_cycle_hook = (every, self._publish_at)
            self.driver.sim_start_hook = self._wait_for_consumers
        freeze_gc()  # the node's start-up objects: not traversed by the collector while the SYNC runs
        auto = bool(v['auto_enable'])
        # simulated time: enabling takes cycles, and cycles take simulated time, which the
        # simulator advances once this node runs: the enable sequence is set before the first
        # cycle and not waited for here (its timeout counts simulated time)
        self.driver.start(enable=auto and self.sim_clock is not None)
        freeze_gc()  # the driver's (object dictionaries, canopen), once, while the drives are disabled
        self.get_logger().info('drives booted, configured and OPERATIONAL (CSP, CiA 402 disabled)')
        if auto and self.sim_clock is None:
            self.driver.enable()
            self.get_logger().info('drives enabled (OPERATION ENABLED)')
        elif auto:
            self.get_logger().info('on simulated time: SYNC per period of /clock; enabling the drives in the first '
                                   'cycles')
        if self.sim_clock is None:
            self.create_timer(1.0 / v['publish_rate_hz'], self._publish)

    # ---------------------------------------------------------------- parameters
    # ---------------------------------------------------------------- inputs
    def _spin_clock(self) -> None:
        try:
            while self.context.ok() and not self._clock_stop:
                self._clock_executor.spin_once(timeout_sec=0.1)
        except Exception as exc:  # noqa: BLE001  # the context shut down under it: the node is ending
            if self.context.ok() and not self._clock_stop:
                self.get_logger().error(f'the /clock thread ended: {type(exc).__name__}: {exc}')

    def _on_clock_raw(self, raw: bytes) -> None:
        t = clock_ns(raw)
        if t is not None:
            self.sim_clock.set(t * 1e-9)  # type: ignore[union-attr]

    @quiet_after_shutdown
    def _on_command_raw(self, raw: bytes, info: object) -> None:
        if not self._writer_ok(info):
            return
        cmd = self._cmd_in
        v = cmd.unpack(raw)
        if v is None:  # the first command, or other lengths: rclpy (the driver checks every command)
            msg = cmd.deserialize(raw)
            cmd.learn(raw, msg)
            self._on_command(msg)
            return
        lengths, rates = cmd.spans
        sec, nanosec = cmd.stamp(v)
        self._command(list(v[lengths]), list(v[rates]), sec + nanosec * 1e-9)

    def _on_command(self, msg: WinchCommand) -> None:
        self._command(list(msg.length), list(msg.velocity), msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9)

    def _writer_ok(self, info: object) -> bool:
        """The writer check of winch/command (sam_node.ownership): False while two writers send;
        the driver then holds, as on a command timeout."""
        w = self._writer
        seen = w.writers_seen
        if w.accept(sequence_number(info)):
            if w.writers_seen > seen > 0:
                self.get_logger().warning(f'{w.topic}: a new writer (sam-admittance restarted?); a second one '
                                          'sending would be refused')
            return True
        why = w.describe(self._cmd_sub.get_publisher_count())
        self.driver.hold_commands(f'{why} (commands refused)')
        self.get_logger().error(f'{why}: winch command refused, holding position', throttle_duration_sec=1.0)
        return False

    def _command(self, lengths: list[float], rates: list[float], stamp: float) -> None:
        try:
            # on simulated time the message's stamp (the step it answers), else the time of arrival
            r = self.driver.command(lengths, rates, stamp if self.sim_clock is not None else None)
        except CommandError as exc:
            self.commands_rejected += 1
            self.get_logger().error(f'winch command rejected ({self.commands_rejected} so far): {exc}',
                                    throttle_duration_sec=1.0)
            return
        if r.message:
            self.get_logger().warning(r.message, throttle_duration_sec=1.0)

    def _trigger(self, fn: Callable[[], str]) -> Callable[[Trigger.Request, Trigger.Response], Trigger.Response]:
        def cb(request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
            try:
                response.message = fn()
                response.success = True
            except WinchError as exc:
                response.success, response.message = False, str(exc)
                self.get_logger().error(str(exc))
            except Exception as exc:  # noqa: BLE001  # e.g. the bus down under an SDO transfer: one line
                response.success, response.message = False, f'{type(exc).__name__}: {exc}'
                self.get_logger().error(f'{response.message}' + (f' (CAN bus down: {self.driver.bus_error})'
                                                                 if self.driver.bus_error else ''))
            return response

        return cb

    def _enable(self) -> str:
        self.driver.enable()
        return 'all drives OPERATION ENABLED'

    def _disable(self) -> str:
        self.driver.disable()
        return 'drives disabled (READY TO SWITCH ON)'

    def _halt(self) -> str:
        self.driver.halt()
        return 'quick stop of all drives; ~/enable or ~/recover resumes'

    def _recover(self) -> str:
        self.driver.recover()
        return 'faults reset, all drives OPERATION ENABLED'

    # ---------------------------------------------------------------- outputs
    #: simulated time: longest wall-time wait before the first cycle for the command's publisher
    #: and the status's subscriber (sam-admittance) [s]
    CONSUMER_WAIT_S = 10.0

    def _wait_for_consumers(self) -> None:
        """Simulated time, before the first cycle: wait until sam-admittance is connected both ways.

        The first cycle's status must reach it before the forces of the steps after it (it acts
        on them by stamp), which a subscriber not yet matched would not get. The simulation waits
        at t = 0 for this node's first SYNC meanwhile. Without an admittance: the cycle starts
        after CONSUMER_WAIT_S.
        """
        topic = self.resolve_topic_name('winch/command')
        deadline = time.monotonic() + self.CONSUMER_WAIT_S
        while time.monotonic() < deadline:
            if self.pub_status.get_subscription_count() > 0 and self.pub_joints.get_subscription_count() > 0 \
                    and self.count_publishers(topic) > 0:
                time.sleep(0.3)  # discovery in the other direction as well
                return
            time.sleep(0.02)
        self.get_logger().warning(f'no winch/status subscriber and {topic} publisher after '
                                  f'{self.CONSUMER_WAIT_S:g} s: cycling without them')

    def _publish_at(self, t: float) -> None:
        sec, nanosec = divmod(round(t * 1e9), 1_000_000_000)
        self._publish(Time(sec=sec, nanosec=nanosec))

    @quiet_after_shutdown
    def _publish(self, stamp: Time | None = None) -> None:
        st = self.driver.status()
        if stamp is None:
            stamp = self.get_clock().now().to_msg()
        js = JointState()
        js.header.stamp = stamp
        js.name = list(self.names)
        js.position = [float(x) for x in st.lengths]
        js.velocity = [float(x) for x in st.rates]
        js.effort = [float(x) for x in st.currents]
        self.pub_joints.publish(js)
        self.pub_status.publish(self.status_message(st, stamp))
        now = time.monotonic()
        if now >= self._diag_due or st.message != self._last_message:
            self.pub_diag.publish(self.diagnostics(st, stamp))
            self._diag_due = now + self._diag_period
        if st.message != self._last_message:
            # a fault latches (one line each); other notes may change with every command (a
            # clamped length): at most one line a second of those
            if st.mode is Mode.FAULTED:
                self.get_logger().error(st.message)
            else:
                self.get_logger().info(st.message or 'all drives OK', throttle_duration_sec=1.0)
            self._last_message = st.message

    @staticmethod
    def status_message(st: DriverStatus, stamp: object) -> WinchStatus:
        msg = WinchStatus()
        msg.header.stamp = stamp
        for d in st.drives:
            m = DriveStatusMsg()
            m.node_id, m.name, m.nmt_state = d.node_id, d.name, d.nmt_state
            m.state, m.state_name, m.statusword = int(d.state), d.state.label, d.statusword
            m.error_code, m.error_name = d.error_code, d.error_name
            m.position_actual, m.position_target = int(d.position_actual), int(d.position_target)
            m.current = float(d.current)
            m.limit_negative, m.limit_positive = d.limit_negative, d.limit_positive
            m.heartbeat_age = float(d.heartbeat_age)
            msg.drives.append(m)
        msg.enabled, msg.holding = st.enabled, st.holding
        msg.bus_load = float(st.bus_load)
        msg.message = st.message
        return msg

    def diagnostics(self, st: DriverStatus, stamp: object) -> DiagnosticArray:
        arr = DiagnosticArray()
        arr.header.stamp = stamp
        ok, warn, error = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR
        for d in st.drives:
            s = DiagnosticStatus(name=f'{self.get_name()}: {d.name}', hardware_id=f'canopen node {d.node_id}')
            if d.fault:
                s.level, s.message = error, d.fault
            elif d.state is DriveState.FAULT:
                s.level, s.message = warn, f'{d.state.label}: {d.error_name}' if d.error_name else d.state.label
            elif d.state is not DriveState.OPERATION_ENABLED:
                s.level, s.message = (warn if st.mode is Mode.ENABLED else ok), d.state.label
            elif d.limit_negative or d.limit_positive:
                s.level, s.message = warn, 'at a cable-range limit sensor'
            else:
                s.level, s.message = ok, d.state.label
            s.values = [KeyValue(key=k, value=v) for k, v in (
                ('nmt_state', d.nmt_state), ('cia402_state', d.state.label), ('statusword', f'0x{d.statusword:04X}'),
                ('error', f'0x{d.error_code:04X} {d.error_name}'.strip()), ('position_actual_inc', str(d.position_actual)),
                ('position_target_inc', str(d.position_target)), ('current_A', f'{d.current:.3f}'),
                ('limit_negative', str(d.limit_negative)), ('limit_positive', str(d.limit_positive)),
                ('heartbeat_age_s', f'{d.heartbeat_age:.3f}' if math.isfinite(d.heartbeat_age) else 'never'))]
            arr.status.append(s)
        bus = DiagnosticStatus(name=f'{self.get_name()}: CANopen master', hardware_id='can')
        counters = bus_counters(self.driver.bus)  # frames lost in this host's receive buffer
        drops = counters.get('can_receive_drops', 0)
        if drops > self._can_drops_logged:
            self.get_logger().warning(f'{drops - self._can_drops_logged} CAN frame(s) lost to a full receive '
                                      f'buffer ({drops} in all): the driver fell behind the bus')
            self._can_drops_logged = drops
        w = self._writer
        conflict = w.in_conflict
        bus_error = self.driver.bus_error
        level = error if st.mode is Mode.FAULTED or conflict or bus_error else \
            warn if st.holding and st.mode is Mode.ENABLED else ok
        bus.level = level
        bus.message = st.message or st.mode.value
        if bus_error and 'CAN bus down' not in bus.message:
            bus.message = f'CAN bus down ({bus_error}); {bus.message}'
        if conflict and w.topic not in bus.message:
            bus.message = f'{w.describe(self._cmd_sub.get_publisher_count())}; {bus.message}'
        bus.values = [KeyValue(key=k, value=v) for k, v in (
            ('mode', st.mode.value), ('bus_load_pct', f'{100 * st.bus_load:.1f}'), ('cycles', str(st.cycles)),
            ('late_cycles', str(st.late_cycles)), ('sync_period_s', f'{self.config.sync_period_s:g}'),
            ('can_bus', f'down: {bus_error}' if bus_error else 'up'), ('can_bus_errors', str(self.driver.bus_errors)),
            ('auto_recoveries', str(self.driver.auto_recoveries)), ('commands_rejected', str(self.commands_rejected)),
            (f'{w.topic} publishers', str(self._cmd_sub.get_publisher_count())),
            *w.values().items(), *((k, str(v)) for k, v in counters.items()))]
        bus.values += sent_values(self)
        arr.status.append(bus)
        return arr

    def destroy_node(self) -> None:
        self._clock_stop = True
        thread = getattr(self, '_clock_thread', None)
        if thread is not None:
            thread.join(timeout=2.0)
            self._clock_executor.shutdown()
            self._clock_node.destroy_node()
        driver = getattr(self, 'driver', None)
        if driver is not None:
            driver.stop()
        request = getattr(self, '_latency_request', None)
        if request is not None:
            request.close()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)
    # the C++ executor: winch/command at the control rate costs a fraction of what it costs in
    # the Python executors. One thread: a service that blocks (recover reboots the drives) holds
    # the topics until it answers; the SYNC thread and the drives' supervision go on.
    # Invalid parameters, a silent drive, a bus that cannot open: say which, exit 1.
    return run_node('sam-winch-driver', WinchDriverNode, (WinchError, ParameterException, can.CanError, OSError),
                    args, __doc__)


if __name__ == '__main__':
    sys.exit(main())
