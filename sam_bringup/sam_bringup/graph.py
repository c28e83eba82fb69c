"""Run SAM's closed loop as separate processes, exactly as a user would in separate terminals.

Used by ``sam-demo`` (:mod:`sam_bringup.demo`), the system tests (``test/test_system.py``,
``test/test_sim_time_graph.py``), the benchmarks, and ``sam-graph`` (:func:`main`), which starts
the loop and keeps it running until Ctrl-C. A :class:`Graph` starts ``sam-sim`` (hosting the three
emulated EPOS4 drives on a CAN bus between processes: python-can's ``udp_multicast`` on a port of
the graph's own, or ``sam-can-hub``), ``sam-winch-driver``, ``sam-admittance``, ``sam-wbc``,
``sam-state-publisher`` (on simulation time) and ``sam-record`` as entry-point subprocesses, waits on conditions observed over
ROS (a :class:`Monitor` node in this process), and ends every process it started by its PID, in
reverse order, with SIGINT first.

One graph is one robot: every ROS process of a :class:`Graph` runs in its ``namespace`` (``/sam``;
``-r __ns:=`` for another) and, on simulation time, follows its simulator's clock. ROS has one
``/clock`` per domain, and each graph has a simulator of its own: two graphs in one ROS domain
give the second its own clock topic (``clock_topic``, e.g. ``/sam2/clock``: ``-r /clock:=...`` on
every process of that graph, the simulator's included), else each node would follow two clocks.
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Self

from sam_bringup.monitor import CLOCK_TOPIC, DEFAULT_NAMESPACE, Monitor
from sam_node.can_bus import DEFAULT_UDP_GROUP as UDP_GROUP
from sam_node.testing import EntryPointProcess, wait_for


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    """A port of 127.0.0.1 free at this moment (TCP, or UDP with ``socket.SOCK_DGRAM``)."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(('127.0.0.1', 0))
        return int(s.getsockname()[1])


#: the CAN transports a graph's driver and emulated drives can share (RunConfig.can_transport)
CAN_TRANSPORTS = ('udp_multicast', 'hub')


def ros_params(params: dict[str, Any]) -> list[str]:
    """``{'a': 1, 'b': [1.0, 2.0]}`` -> ``['-p', 'a:=1', '-p', 'b:=[1.0, 2.0]']``."""
    out: list[str] = []
    for k, v in params.items():
        if isinstance(v, bool):
            v = 'true' if v else 'false'
        elif isinstance(v, (list, tuple)):
            v = '[' + ', '.join(repr(float(x)) if isinstance(x, float) else str(x) for x in v) + ']'
        out += ['-p', f'{k}:={v}']
    return out


#: sam-admittance's /diagnostics status name
ADMITTANCE_DIAGNOSTIC = 'sam_admittance: admittance + rigging IK'
#: the entry points a graph starts that are not ROS nodes (no --ros-args)
NOT_ROS = frozenset({'sam-can-hub'})


@dataclass
class RunConfig:
    """One closed-loop run. Rates: the WBC and the simulator at ``control_rate_hz``, CAN at ``can_rate_hz``."""

    name: str
    winches_enabled: bool = True
    #: simulation time (the default): sam-sim in lockstep owns /clock, every node runs with
    #: use_sim_time, the driver's SYNC follows /clock; the result does not depend on the machine's
    #: speed or load, and no cycle can be missed. False: the real-time (wall-clock) graph, with
    #: the real-time host knobs below.
    sim_time: bool = True
    control_rate_hz: float = 500.0
    can_rate_hz: float = 500.0
    sim: dict[str, Any] = field(default_factory=dict)
    wbc: dict[str, Any] = field(default_factory=dict)
    admittance: dict[str, Any] = field(default_factory=dict)
    driver: dict[str, Any] = field(default_factory=dict)
    record: bool = True
    #: SCHED_FIFO priority of every process of the graph (every thread of sam-can-hub, sam-sim,
    #: sam-winch-driver, sam-admittance, sam-wbc through their own parameters; what the run starts
    #: later one below, through :attr:`Graph.realtime_priority`; not sam-record), None = 20 where this process
    #: may use SCHED_FIFO, else 0 (normal scheduling). One priority for all: SCHED_FIFO does not preempt
    #: within a priority, so each process runs until it blocks on its next message, and none
    #: starves another (with the driver's ROS side below the rest, its winch states and status
    #: starved). Normally scheduled, a loaded machine makes the graph miss cycles
    #: (docs/performance.md: ros_loop_missed_pct against ros_loop_missed_pct_normal_sched).
    realtime_priority: int | None = None
    #: sam-wbc's trigger: 'joint_state' (one step per simulator state: phase-locked to the plant,
    #: as the LWR's FRI pairs them) or 'timer' (its own rate_hz; the phase to the plant's steps
    #: drifts and jitter near a step boundary counts as a missed cycle)
    wbc_trigger: str = 'joint_state'
    #: sam-winch-driver's ``cpu_affinity``: None = the machine's last CPU where it has more than
    #: one, [] = all CPUs. Pinned, its SYNC thread, CAN receive thread and DDS threads never wake
    #: one another across CPUs (docs/performance.md: driver_cycle_cpu_median_us against its
    #: _untuned). Only the driver is pinned: sam-can-hub pinned beside it does not lower the
    #: graph's missed cycles.
    driver_cpus: list[int] | None = None
    #: sam-winch-driver's ``cpu_dma_latency_us`` (held machine-wide while it runs: idle CPUs
    #: poll instead of halting); -1 = no request
    cpu_latency_us: int = 0
    #: the CAN bus between sam-winch-driver and sam-sim's emulated drives: 'udp_multicast'
    #: (python-can's, no broker; a multicast group and a UDP port of this graph's own) or 'hub'
    #: (sam-can-hub, python-can-remote's websocket server, one more process every frame passes
    #: through). docs/performance.md measures both (ros_loop_cpu_pct, ros_loop_cpu_pct_hub).
    can_transport: str = 'udp_multicast'
    #: start sam-state-publisher (tf, tf_static, robot_description under the namespace, in the bag
    #: too): None = on simulation time (a viewer there costs wall time only: its subscriptions are
    #: best effort and the loop never waits for it), not on real time, where every process of a
    #: 2-core machine costs the loop missed cycles
    state_publisher: bool | None = None

    def starts_state_publisher(self) -> bool:
        """:attr:`state_publisher` with None resolved."""
        return self.sim_time if self.state_publisher is None else self.state_publisher

    def resolved_driver_cpus(self) -> list[int]:
        """:attr:`driver_cpus` with None resolved ([] = all CPUs)."""
        if self.driver_cpus is not None:
            return list(self.driver_cpus)
        from sam_node.realtime import available_cpus

        cpus = sorted(available_cpus())
        return cpus[-1:] if len(cpus) > 1 else []


class Graph:
    """The processes of one run, one robot's; a context manager that always ends them.

    ``namespace``: every ROS process it starts runs there (``-r __ns:=NS`` added unless it is the
    default ``/sam``). ``clock_topic``: the clock every ROS process it starts follows and its
    simulator publishes (``-r /clock:=TOPIC`` added unless it is ``/clock``): a second graph in
    the same ROS domain needs a clock of its own (module doc).
    """

    def __init__(self, log_dir: Path, *, env: dict[str, str] | None = None,
                 say: Callable[[str], None] = print, namespace: str = DEFAULT_NAMESPACE,
                 clock_topic: str = CLOCK_TOPIC) -> None:
        for what, name in (('namespace', namespace), ('clock_topic', clock_topic)):
            if not name.startswith('/') or name.endswith('/') or '//' in name:
                msg = f'{what} {name!r}: an absolute ROS name such as /sam2 is needed'
                raise ValueError(msg)
        self.log_dir = log_dir
        self.env = env
        self.say = say
        self.namespace = namespace
        self.clock_topic = clock_topic
        self.procs: list[EntryPointProcess] = []
        #: SCHED_FIFO priority given to every process started from now on (0 = normal scheduling);
        #: set by :func:`start_closed_loop`, so that the processes a run adds later (trajectory,
        #: teleop, replay) are not starved by the loop
        self.realtime_priority = 0
        log_dir.mkdir(parents=True, exist_ok=True)

    def remaps(self) -> list[str]:
        """The ROS arguments that put a process in this graph's namespace and on its clock."""
        out: list[str] = []
        if self.namespace != DEFAULT_NAMESPACE:
            out += ['-r', f'__ns:={self.namespace}']
        if self.clock_topic != CLOCK_TOPIC:
            out += ['-r', f'{CLOCK_TOPIC}:={self.clock_topic}']
        return out

    def ros_args(self, cmd: str, args: Sequence[str]) -> list[str]:
        """``args`` of entry point ``cmd`` with :meth:`remaps` (right after ``--ros-args``; a ROS
        node without ``--ros-args`` gets them as its own)."""
        args = list(args)
        remaps = self.remaps()
        if not remaps or Path(cmd).name in NOT_ROS:
            return args
        if '--ros-args' in args:
            i = args.index('--ros-args') + 1
            return [*args[:i], *remaps, *args[i:]]
        return [*args, '--ros-args', *remaps]

    def start(self, cmd: str, *args: str, name: str | None = None, ready: str | None = None,
              timeout: float = 60.0, realtime_priority: int | None = None) -> EntryPointProcess:
        """Start an entry point (a ROS one in the graph's namespace, on its clock: :meth:`ros_args`);
        wait for ``ready`` (a regex of its output); then put it under SCHED_FIFO
        ``realtime_priority`` (None = :attr:`realtime_priority`; 0 = normal scheduling)."""
        p = EntryPointProcess(cmd, self.ros_args(cmd, args), log_dir=self.log_dir, env=self.env, name=name)
        self.procs.append(p)
        self.say(f'  started {p.name} (pid {p.pid})')
        if ready:
            p.wait_for_output(ready, timeout)
        prio = self.realtime_priority if realtime_priority is None else realtime_priority
        if prio:
            # after `ready`: a process importing its modules under SCHED_FIFO holds a CPU for a
            # second or more, and that CPU's real-time share then trips the kernel's throttle
            # (every SCHED_FIFO task on it stalls, the loop's included, whatever their priority)
            from sam_node.realtime import make_process_realtime

            why = make_process_realtime(prio, pid=p.pid)
            if why:
                self.say(f'  {p.name}: SCHED_FIFO {prio} refused ({why}): normal scheduling')
        return p

    def dead(self) -> list[EntryPointProcess]:
        return [p for p in self.procs if not p.alive()]

    def stop(self, p: EntryPointProcess, grace: float = 10.0) -> int:
        rc = p.stop(grace=grace)
        if p in self.procs:
            self.procs.remove(p)
        return rc

    def stop_all(self) -> dict[str, int]:
        codes: dict[str, int] = {}
        for p in reversed(list(self.procs)):
            codes[p.name] = self.stop(p)
        return codes

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop_all()


def start_closed_loop(graph: Graph, run: RunConfig, bag_dir: Path | None, monitor: Monitor,
                      timeout: float = 90.0,
                      ready: Sequence[tuple[EntryPointProcess, str]] = ()) -> dict[str, EntryPointProcess]:
    """Start sim, driver, admittance, wbc (the hub with ``can_transport='hub'``, and the recorder);
    return when the loop is closed.

    ``ready``: processes started before (e.g. sam-trajectory on simulation time) with the regex of
    their output that says they are up; the simulation starts only once each printed it, and they
    start up meanwhile beside the loop's processes instead of one after the other.

    With ``run.sim['winches'] == 'ideal'`` the simulator tracks ``winch/command`` itself: no hub, no
    driver. sam-admittance then has no ``winch/joint_states`` to start from, so it is given the
    simulator's initial platform position explicitly (``initial_position``); with the EPOS4 drives
    it starts from the FK of the lengths the driver measures.
    """
    ideal = run.sim.get('winches') == 'ideal'
    if monitor.namespace != graph.namespace.rstrip('/'):
        msg = f'the monitor watches {monitor.namespace}, the graph runs in {graph.namespace}'
        raise ValueError(msg)
    # a monitor shared by consecutive runs would otherwise count the previous graph's messages
    # (e.g. the last ground truth of the previous run taken as this run's start)
    monitor.reset()
    prio = run.realtime_priority
    if prio is None and run.sim_time:
        prio = 0  # lockstep: nothing to be late for; normally scheduled, beside whatever else runs
    if prio is None:
        from sam_node.realtime import can_use_realtime

        prio = 20 if can_use_realtime() else 0
    sim_time = {'use_sim_time': True} if run.sim_time else {}
    p: dict[str, EntryPointProcess] = {}
    url = ''
    driver_cpus = run.resolved_driver_cpus()
    if run.can_transport not in CAN_TRANSPORTS:
        msg = f'can_transport {run.can_transport!r}: one of {", ".join(CAN_TRANSPORTS)}'
        raise ValueError(msg)
    can_interface = 'udp_multicast' if run.can_transport == 'udp_multicast' else 'remote'
    if ideal:
        pass
    elif run.can_transport == 'udp_multicast':
        # a port of this graph's own: every graph on the host is a bus of its own
        url = f'{UDP_GROUP}:{free_port(socket.SOCK_DGRAM)}'
    else:
        port = free_port()
        url = f'ws://127.0.0.1:{port}/'
        p['hub'] = graph.start('sam-can-hub', '--port', str(port), '--realtime-priority', str(prio), name='sam-can-hub',
                               ready=r'ws://127\.0\.0\.1')
    if bag_dir is not None and run.record:
        # normally scheduled: at the loop's priority it costs the loop missed cycles, and the loop's
        # reliable writers (SCHED_FIFO) resend to a reader that falls behind, which can starve it
        # for good; beside a busy loop per core it then gets too little CPU to take everything the
        # real-time graph sends (it counts what it misses: sam_bags.completeness, README)
        p['record'] = graph.start('sam-record', '-o', str(bag_dir), '--status-interval', '5',
                                  *(['--ros-args', *ros_params(sim_time)] if sim_time else []), name='sam-record',
                                  ready=r'(?i)record', realtime_priority=0)
    recording = bag_dir is not None and run.record
    if run.starts_state_publisher():
        # the robot's tf, tf_static and robot_description (in the bag too), normally scheduled as a
        # viewer: its subscriptions are best effort, so the loop's writers never wait for it
        p['state_publisher'] = graph.start('sam-state-publisher', '--ros-args', *ros_params(sim_time),
                                           name='sam-state-publisher', realtime_priority=0)
    sim: dict[str, Any] = {'mode': 'lockstep' if run.sim_time else 'real_time', 'rate_hz': run.control_rate_hz,
                           'realtime_priority': prio}
    if run.sim_time and recording:
        # t = 0 only once the recorder subscribed to every topic of the graph: the bag then holds
        # the run from its first step, in every run (it discovers topics on a timer)
        sim['start_paused'] = True
    if not ideal:
        sim.update(can_interface=can_interface, can_channel=url)
    sim.update(run.sim)

    def wait_ready() -> None:
        for proc, pattern in ready:
            proc.wait_for_output(pattern, timeout)

    if not sim.get('start_paused'):
        wait_ready()  # the simulation starts as soon as the loop answers
    p['sim'] = graph.start('sam-sim', '--ros-args', *ros_params(sim), name='sam-sim')
    if not ideal:
        drv = {'interface': can_interface, 'channel': url, 'sync_period_s': 1.0 / run.can_rate_hz, 'auto_enable': True,
               'heartbeat_timeout_s': 1.0, 'realtime_priority': prio,
               'process_realtime_priority': prio, **sim_time}
        if not run.sim_time:  # the real-time host knobs
            drv['cpu_dma_latency_us'] = run.cpu_latency_us
            if driver_cpus:
                drv['cpu_affinity'] = list(driver_cpus)
        drv.update(run.driver)
        p['driver'] = graph.start('sam-winch-driver', '--ros-args', *ros_params(drv), name='sam-winch-driver')
    # one admittance step per platform force, replayed by sam-wbc with the same dt: one rate for both
    adm: dict[str, Any] = {'winches_enabled': run.winches_enabled, 'rate_hz': run.control_rate_hz,
                           'realtime_priority': prio, **sim_time}
    if ideal or run.sim_time:
        # ideal: no winch/joint_states to start from; sim time: the start position known at t = 0
        # (the simulator's), so that the admittance's start does not wait for a measurement
        from sam_description import load_config

        adm['initial_position'] = [float(v) for v in
                                   run.sim.get('initial_platform_position', load_config().platform.nominal_position)]
    adm.update(run.admittance)
    p['admittance'] = graph.start('sam-admittance', '--ros-args', *ros_params(adm), name='sam-admittance')
    wbc = {'rate_hz': run.control_rate_hz, 'trigger': run.wbc_trigger, 'com_task_enabled': run.winches_enabled,
           'realtime_priority': prio, **sim_time}
    wbc.update(run.wbc)
    p['wbc'] = graph.start('sam-wbc', '--ros-args', *ros_params(wbc), name='sam-wbc')

    def closed() -> bool:
        dead = graph.dead()
        if dead:
            raise RuntimeError(f'{dead[0].name} exited with {dead[0].proc.returncode}:\n{dead[0].output()[-3000:]}')
        st = monitor.get('winch/status')
        ws = monitor.get('wbc/state')
        drives_ok = ideal or bool(st is not None and st.enabled)
        # the WBC controls (not the gravity hold it keeps until the platform reference arrives)
        # the admittance integrates (it reports 'started' once it has the measured start position)
        adm = monitor.diagnostic(ADMITTANCE_DIAGNOSTIC)
        return bool(drives_ok and ws is not None and ws.tasks_enabled and monitor.n('wbc/state') > 10
                    and monitor.n('sim/ground_truth') > 10 and adm is not None and adm.get('started') == 'True')

    if sim.get('start_paused'):
        loop_topics = ['arm/joint_states', 'arm/effort_command', 'wbc/platform_force', 'wbc/state',
                       'platform/reference', 'winch/command', 'sim/ground_truth']
        if not ideal:
            loop_topics += ['winch/joint_states', 'winch/status']
        if 'state_publisher' in p:
            loop_topics += ['tf', 'tf_static', 'robot_description']
        wait_ready()  # first: their topics are recorded as well
        monitor.wait_until_recorded(loop_topics, timeout, dead=graph.dead, clock_topic=graph.clock_topic)
        monitor.call_trigger('sam_sim/start', timeout)
    wait_for(closed, timeout, interval=0.1, message='the closed loop (drives enabled, WBC and sim publishing)')
    # what the run starts later (trajectory, teleop, replay) one below the loop, once started (see
    # Graph.start): not starved by the normally scheduled rest, and never delaying the loop
    graph.realtime_priority = max(prio - 1, 1) if prio else 0
    return p


def interrupt(p: EntryPointProcess) -> None:
    if p.alive():
        os.kill(p.pid, signal.SIGINT)


def wait_exit(p: EntryPointProcess, timeout: float) -> int:
    wait_for(lambda: not p.alive(), timeout, interval=0.1, message=f'{p.name} to finish')
    return p.proc.returncode


def _sim_time_s(monitor: Monitor) -> float:
    gt = monitor.get('sim/ground_truth')
    return 0.0 if gt is None else gt.header.stamp.sec + gt.header.stamp.nanosec * 1e-9


def main(argv: Sequence[str] | None = None) -> int:
    """``sam-graph``: the closed loop as separate processes, on this terminal, until Ctrl-C."""
    ap = argparse.ArgumentParser(
        prog='sam-graph',
        description='Start the closed loop as separate processes (sam-sim with the emulated EPOS4 '
                    'drives on a CAN bus between processes, sam-winch-driver, sam-admittance, sam-wbc, and sam-record with --record) and keep it '
                    'running until Ctrl-C or --duration. EE targets come from another terminal: sam-trajectory '
                    'or sam-teleop (with -p use_sim_time:=true on simulation time). The processes use this '
                    "shell's ROS_DOMAIN_ID. A second robot in the same ROS domain: --namespace /sam2 --clock-topic "
                    '/sam2/clock (its nodes in /sam2, its simulator and nodes on /sam2/clock).')
    ap.add_argument('--real-time', action='store_true',
                    help='the wall-clock graph (SCHED_FIFO where this user may) instead of simulation time')
    ap.add_argument('--normal-scheduling', action='store_true', help='with --real-time: no SCHED_FIFO')
    ap.add_argument('--winches-off', action='store_true',
                    help='cable lengths frozen (admittance holds, COM task off), as in the comparison experiment')
    ap.add_argument('--rate', type=float, default=500.0, help='control and CAN rate [Hz] (default 500)')
    ap.add_argument('--can-transport', choices=CAN_TRANSPORTS, default='udp_multicast',
                    help="the CAN bus between sam-winch-driver and the emulated drives: python-can's udp_multicast "
                         '(default; no broker) or hub (sam-can-hub, a websocket server)')
    ap.add_argument('--record', type=Path, metavar='BAG',
                    help='record every topic under the namespace to this bag directory')
    ap.add_argument('--tf', action=argparse.BooleanOptionalAction, default=None,
                    help='start sam-state-publisher (tf, tf_static, robot_description; in the bag too): by default '
                         'on simulation time, not with --real-time, where on a 2-core machine every process more '
                         'costs the loop missed cycles')
    ap.add_argument('--namespace', default=DEFAULT_NAMESPACE,
                    help='the robot\'s namespace: every node of the graph runs there (default /sam)')
    ap.add_argument('--clock-topic', default=CLOCK_TOPIC,
                    help='the clock of the graph on simulation time (default /clock, one per ROS domain; another '
                         'robot in the same domain needs its own, e.g. /sam2/clock)')
    ap.add_argument('--logs', type=Path, default=Path('out') / 'graph' / 'logs',
                    help='one log per process (default out/graph/logs)')
    ap.add_argument('--duration', type=float, default=0.0,
                    help='stop after this many seconds: of simulation time, or wall time with --real-time '
                         '(default 0: run until Ctrl-C)')
    args = ap.parse_args(argv)
    if args.rate <= 0 or args.duration < 0:
        ap.error('--rate must be > 0 and --duration >= 0')
    if args.record is not None and args.record.exists():
        ap.error(f'--record: {args.record} exists')
    for opt, name in (('--namespace', args.namespace), ('--clock-topic', args.clock_topic)):
        if not name.startswith('/') or name.endswith('/') or '//' in name:
            ap.error(f'{opt} {name!r}: an absolute ROS name such as /sam2 is needed')
    run = RunConfig('graph', winches_enabled=not args.winches_off, sim_time=not args.real_time,
                    control_rate_hz=args.rate, can_rate_hz=args.rate, record=args.record is not None,
                    realtime_priority=0 if args.normal_scheduling else None, can_transport=args.can_transport,
                    state_publisher=args.tf)
    # SIGTERM ends the graph as Ctrl-C does: every process by its PID, in reverse order
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    monitor = Monitor(args.namespace)
    try:
        with Graph(args.logs, namespace=args.namespace, clock_topic=args.clock_topic) as g:
            start_closed_loop(g, run, args.record, monitor, timeout=180.0)
            clock = 'simulation time' if run.sim_time else 'real time'
            print(f'sam-graph: loop closed ({clock}, {args.rate:g} Hz, winches {"off" if args.winches_off else "on"}) '
                  f'in {args.namespace}; logs in {args.logs}; Ctrl-C ends it', flush=True)
            t0, w0 = _sim_time_s(monitor), time.monotonic()
            while True:
                dead = g.dead()
                if dead:
                    p = dead[0]
                    print(f'sam-graph: {p.name} exited with {p.proc.returncode}:\n{p.output()[-3000:]}',
                          file=sys.stderr, flush=True)
                    return 1
                elapsed = _sim_time_s(monitor) - t0 if run.sim_time else time.monotonic() - w0
                if args.duration and elapsed >= args.duration:
                    break
                time.sleep(0.1)
    except KeyboardInterrupt:
        pass
    finally:
        monitor.close()
    print('sam-graph: stopped', flush=True)
    return 0


__all__ = ['CLOCK_TOPIC', 'DEFAULT_NAMESPACE', 'Graph', 'Monitor', 'RunConfig', 'free_port', 'interrupt', 'main', 'ros_params', 'start_closed_loop',
           'time', 'wait_exit']


if __name__ == '__main__':
    sys.exit(main())
