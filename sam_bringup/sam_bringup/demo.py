"""``sam-demo`` (``make demo``): the paper's experiments on the simulator, every node a separate process.

Three runs, each a fresh graph of ``sam-sim`` (with the three emulated EPOS4 drives on a CAN bus
of the run's own, python-can's ``udp_multicast``), ``sam-winch-driver``, ``sam-admittance``,
``sam-wbc``, ``sam-state-publisher`` (on simulation time: ``/sam/tf``, ``/sam/tf_static``,
``/sam/robot_description`` in the bags) and ``sam-record``:

1. experiment 1, winches on: ``sam-trajectory`` shifts the arm's weight sideways and back;
2. experiment 1, winches off: the same with the cable lengths frozen (admittance off, COM task off);
3. pick and place by teleoperation: ``sam-replay`` of the Joy bag shipped in ``bags/samples``
   (on ``/sam/joy``, the joystick of the robot under ``/sam``) drives ``sam-teleop``.

Then ``sam-analyze --compare`` of runs 1 and 2 prints the comparison table and writes the plots.
Everything goes to ``out/demo/`` (bags, analysis, one log per process).

By default the graph runs on simulation time: sam-sim in lockstep owns ``/clock`` and every node
runs with ``use_sim_time``, so the figures are the same on any machine and under any load (only
the wall time differs). ``--real-time`` runs the wall-clock graph instead (SCHED_FIFO where
permitted), the hardware-like timing, whose figures depend on the host.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from sam_bags.samples import SAMPLES_DIR
from sam_node.testing import claim_ros_domain, venv_bin
from sam_node.cli import plain_text

from .graph import Graph, Monitor, RunConfig, start_closed_loop

#: the pick and place's Joy stream, on /sam/joy: replayed to the sam-teleop under /sam as it is
JOY_BAG = SAMPLES_DIR / 'pick_and_place_joy'
#: what the processes a run adds send (sam-trajectory's or sam-teleop's targets, sam-replay's
#: joystick): left out of the recording check, as they stop reporting when they finish
ADDED_TOPICS = ('ee/target_pose', 'joy')


def say(msg: str) -> None:
    print(f'[demo] {msg}', flush=True)


def _sim_time(monitor: Monitor) -> float | None:
    """The graph's sim time [s] as of the last ground truth (None before the first)."""
    gt = monitor.get('sim/ground_truth')
    return None if gt is None else gt.header.stamp.sec + gt.header.stamp.nanosec * 1e-9


class Progress:
    """A progress line at least every ``period`` [s] of wall time: sim time, real-time factor, steps."""

    def __init__(self, name: str, monitor: Monitor, period: float = 5.0) -> None:
        self.name, self.monitor, self.period = name, monitor, period
        self._last = (time.monotonic(), _sim_time(monitor) or 0.0)

    def tick(self) -> None:
        now = time.monotonic()
        w0, t0 = self._last
        if now - w0 < self.period:
            return
        t = _sim_time(self.monitor)
        d = self.monitor.diagnostic('sam_sim') or {}
        if t is None:
            say(f'run "{self.name}": waiting for the simulator')
        else:
            wait = f', waiting for {d["waiting_for"]}' if d.get('waiting_for') else ''
            say(f'run "{self.name}": sim time {t:6.1f} s, real-time factor {(t - t0) / (now - w0):.2f}, '
                f'{d.get("command_steps", "?")} controlled steps{wait}')
        self._last = (now, t if t is not None else t0)


def _watch(g: Graph, progress: Progress, done: Any, timeout_s: float, what: str) -> None:
    """Wait until ``done()``, printing progress; a dead process of the graph ends the run with its log."""
    deadline = time.monotonic() + timeout_s
    while not done():
        dead = g.dead()
        if dead:
            raise RuntimeError(f'{dead[0].name} exited with {dead[0].proc.returncode}:\n{dead[0].output()[-3000:]}')
        if time.monotonic() > deadline:
            raise RuntimeError(f'{what} did not finish within {timeout_s:.0f} s of wall time')
        progress.tick()
        time.sleep(0.1)


def _loop_counters(monitor: Monitor) -> dict[str, int] | None:
    """sam-sim's cumulative step counters from its last /diagnostics (1 Hz), None before the first."""
    d = monitor.diagnostic('sam_sim')
    if d is None or 'command_steps' not in d:
        return None
    return {k: int(d[k]) for k in ('command_steps', 'commands_missed', 'overruns')}


def _wait_counters(monitor: Monitor, after: dict[str, int] | None = None, timeout: float = 5.0) -> dict[str, int] | None:
    """The next counters (newer than ``after``): the sim reports once per second."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        c = _loop_counters(monitor)
        if c is not None and (after is None or c['command_steps'] > after['command_steps']):
            return c
        time.sleep(0.05)
    return None


def run_once(run: RunConfig, out: Path, monitor: Monitor, *, trajectory: list[str] | None,
             joy_bag: Path | None, settle_s: float, timeout_s: float) -> tuple[Path, dict[str, Any]]:
    bag = out / run.name
    if bag.exists():
        shutil.rmtree(bag)
    t0 = time.monotonic()
    say(f'run "{run.name}": starting the graph')
    # the processes a run adds on simulation time take the graph's clock as well
    clock = ['-p', 'use_sim_time:=true'] if run.sim_time else []
    with Graph(out / 'logs' / run.name, say=lambda m: say(m)) as g:
        traj = None
        #: started before the loop, up before its simulation starts (start_closed_loop waits)
        first: list[tuple[Any, str]] = []
        if trajectory is not None and run.sim_time:
            # before the loop: it anchors at a fixed sim time and sends its targets ahead, so that
            # the run is the same whenever its process got going (sam-trajectory, simulation time)
            traj = g.start('sam-trajectory', '--ros-args', *trajectory, *clock, '-p', f'anchor_at_s:={ANCHOR_AT_S}',
                           '-p', f'lead_s:={TARGET_LEAD_S}', name='sam-trajectory')
            first.append((traj, r"trajectory '"))
        rep = None
        if joy_bag is not None and run.sim_time:
            # the same way: sam-teleop anchors at a fixed sim time and integrates the sticks on their
            # stamps; sam-replay plays the bag from a fixed sim time, each message ahead, stamped
            first.append((g.start('sam-teleop', '--ros-args', *clock, '-p', f'anchor_at_s:={ANCHOR_AT_S}',
                                  '-p', f'lead_s:={TARGET_LEAD_S}', name='sam-teleop'), 'teleop: hold'))
            # its first messages are due at once (/clock = 0): sam-teleop, starting beside it, must
            # have subscribed (60 s: the graph's processes all start up at the same time)
            rep = g.start('sam-replay', str(joy_bag), '--wait-for-subscribers', '60', '--start-at', f'{JOY_START_S}',
                          '--lead', f'{JOY_LEAD_S}', '--restamp', '--ros-args', *clock, name='sam-replay')
            first.append((rep, ' -> '))
        procs = start_closed_loop(g, run, bag, monitor, ready=first)
        say(f'run "{run.name}": loop closed after {time.monotonic() - t0:.1f} s')
        progress = Progress(run.name, monitor)
        c0 = _wait_counters(monitor)
        if trajectory is not None:
            if traj is None:
                traj = g.start('sam-trajectory', '--ros-args', *trajectory, *clock, name='sam-trajectory',
                               ready=r"trajectory '")
            _watch(g, progress, lambda: not traj.alive(), timeout_s, 'sam-trajectory')
            if traj.proc.returncode != 0:
                raise RuntimeError(f'sam-trajectory failed:\n{traj.output()[-2000:]}')
            g.stop(traj)  # finished by design: not a death of the graph below
        if joy_bag is not None:
            if rep is None:  # real time: the operator's stream as it comes
                g.start('sam-teleop', name='sam-teleop', ready='teleop: hold')
                rep = g.start('sam-replay', str(joy_bag), '--wait-for-subscribers', '10', name='sam-replay',
                              ready=' -> ')
            _watch(g, progress, lambda: not rep.alive(), timeout_s, 'sam-replay')
            if rep.proc.returncode != 0:
                raise RuntimeError(f'sam-replay failed:\n{rep.output()[-2000:]}')
            g.stop(rep)  # finished by design
        # settle: sim time on simulation time, wall time else
        if run.sim_time:
            t_end = (_sim_time(monitor) or 0.0) + settle_s
            _watch(g, progress, lambda: (_sim_time(monitor) or 0.0) >= t_end, timeout_s, 'the settling time')
        else:
            deadline = time.monotonic() + settle_s
            _watch(g, progress, lambda: time.monotonic() >= deadline, settle_s + 10.0, 'the settling time')
        c1 = _wait_counters(monitor, c0)
        # the loop's counts of what it sent, once the recorder has received all of it: the bag
        # must hold every message (the processes a run added may have stopped reporting)
        counted: dict[str, int] = {}
        if 'record' in procs:
            added = {f'{monitor.namespace}/{t}' for t in ADDED_TOPICS}
            loop_topics = [t for t in monitor.sent() if t.startswith(monitor.namespace + '/') and t not in added]
            try:
                counted = monitor.counted_window(loop_topics, timeout=60.0)
            except TimeoutError as exc:
                say(f'run "{run.name}": the recording could not be checked against the counts sent: {exc}')
        # the recorder first: the bag ends with the settled loop, not with its shutdown
        rec_code = g.stop(procs['record']) if 'record' in procs else 0
        codes = {'sam-record': rec_code, **g.stop_all()}
    bad = {k: v for k, v in codes.items() if v not in (0, -2, 130)}
    if bad:
        say(f'run "{run.name}": processes ended with {bad} (logs in {out / "logs" / run.name})')
    loop: dict[str, Any] = {}
    if c0 is not None and c1 is not None:
        steps = c1['command_steps'] - c0['command_steps']
        missed = c1['commands_missed'] - c0['commands_missed']
        loop = {'sim_steps': steps, 'missed_cycles': missed, 'missed_pct': 100.0 * missed / max(steps, 1),
                'overruns': c1['overruns'] - c0['overruns']}
        say(f'run "{run.name}": the loop missed {loop["missed_pct"]:.2f} % of its cycles ({missed} of {steps} '
            f'simulator steps without a fresh effort command), {loop["overruns"]} simulator overruns')
    else:
        say(f'run "{run.name}": no simulator diagnostics received: missed cycles unknown')
    if counted:
        from sam_bags.completeness import completeness

        report = completeness(bag, counted)
        sent, missing = sum(c.sent for c in report.values()), sum(c.missing for c in report.values())
        loop['recording'] = {'topics': len(report), 'sent': sent, 'missing': missing,
                             'missing_by_topic': {t: c.missing for t, c in report.items() if c.missing}}
        if missing:
            say(f'run "{run.name}": WARNING: the bag lacks {missing} of the {sent} messages the loop sent: '
                + '; '.join(c.line() for c in report.values() if c.missing))
        else:
            say(f'run "{run.name}": the bag holds every one of the {sent} messages the loop sent on '
                f'{len(report)} topics (counted: the nodes\' sent counts against the sequence numbers in the bag)')
    say(f'run "{run.name}" done in {time.monotonic() - t0:.1f} s -> {bag}')
    return bag, loop


#: simulation time: sam-trajectory anchors on the state of this sim time [s] (the loop settled), and
#: sends each target this long ahead of its time [s] (sam-wbc applies it at its stamp)
ANCHOR_AT_S = 1.0
TARGET_LEAD_S = 0.5
#: simulation time: the Joy bag plays from this sim time [s] (sam-teleop's grid starts at
#: ANCHOR_AT_S + 2 TARGET_LEAD_S), each message this far ahead [s] (more than TARGET_LEAD_S)
JOY_START_S = 1.0
JOY_LEAD_S = 1.0

#: the headline: the paper's hardware figures (experiment 1 winches on, and the pick and place):
#: horizontal COM max per axis (x, y), tilt max, and the pick and place's COM RMSE
COM_BAR_M = (0.77e-3, 0.85e-3)
TILT_BAR_DEG = 0.1
RMSE_BAR_M = 0.13e-3
MISSED_BAR_PCT = 1.0


def headline(metrics: dict[str, Any], loops: dict[str, dict[str, Any]],
             teleop: dict[str, Any] | None = None) -> list[str]:
    """Lines comparing the runs with the paper's hardware figures (COM per axis, tilt, RMSE)."""
    runs = {r['label']: r['metrics'] for r in metrics['runs']}
    on, off = runs.get('winches on', {}), runs.get('winches off', {})

    def mark(ok: bool) -> str:
        return 'met' if ok else 'NOT met'

    def com(m: dict[str, Any]) -> str:
        x, y = m['com_dx_max_abs_m'], m['com_dy_max_abs_m']
        return (f'horizontal COM max {1e3 * x:.2f} / {1e3 * y:.2f} mm (x / y; bar < {1e3 * COM_BAR_M[0]:g} / '
                f'{1e3 * COM_BAR_M[1]:g} mm: {mark(x < COM_BAR_M[0] and y < COM_BAR_M[1])})')

    lines = []
    if on:
        tilt = math.degrees(on['tilt_imu_max_rad'])
        lines.append(f'experiment 1, winches on, whole run (the motion included): {com(on)}, tilt max {tilt:.3f} deg '
                     f'(bar < {TILT_BAR_DEG} deg: {mark(tilt < TILT_BAR_DEG)})')
    if on and 'steady_com_dx_max_abs_m' in on:
        lines.append(f'experiment 1, winches on, back at the start pose (the last {on["steady_window_s"]:g} s): '
                     f'horizontal COM max {1e3 * on["steady_com_dx_max_abs_m"]:.2f} / '
                     f'{1e3 * on["steady_com_dy_max_abs_m"]:.2f} mm, tilt max '
                     f'{math.degrees(on["steady_tilt_imu_max_rad"]):.3f} deg')
    if off:
        lines.append(f'experiment 1, winches off, whole run: horizontal COM max {1e3 * off["com_dx_max_abs_m"]:.2f} / '
                     f'{1e3 * off["com_dy_max_abs_m"]:.2f} mm, tilt max '
                     f'{math.degrees(off["tilt_imu_max_rad"]):.3f} deg (the platform tilts)')
    if teleop:
        rx, ry = teleop['com_dx_rmse_m'], teleop['com_dy_rmse_m']
        lines.append(f'teleoperated pick and place, whole run: {com(teleop)}, COM RMSE {1e3 * rx:.3f} / '
                     f'{1e3 * ry:.3f} mm (bar < {1e3 * RMSE_BAR_M:g} mm: {mark(max(rx, ry) < RMSE_BAR_M)})')
    for name, loop in loops.items():
        if loop:
            lines.append(f'{name}: {loop["missed_pct"]:.2f} % missed cycles over the run ({loop["missed_cycles"]} of '
                         f'{loop["sim_steps"]} simulator steps without a fresh effort command)')
        rec = loop.get('recording') if loop else None
        if rec:
            lines.append(f'{name}: the bag lacks {rec["missing"]} of the {rec["sent"]} messages the loop sent on '
                         f'{rec["topics"]} topics' + ('' if rec['missing'] else ' (complete)'))
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog='sam-demo', description=plain_text(__doc__.split('\n\n')[0]))
    # The defaults are sam-trajectory's experiment 1 (15 cm out and back in 30 s), the paper's slow,
    # smooth motion; a shorter --duration is quicker, with larger accelerations of the EE.
    ap.add_argument('--duration', type=float, default=30.0,
                    help='experiment-1 trajectory duration per run [s] (default 30; shorter = quicker demo, '
                         'a faster motion)')
    ap.add_argument('--amplitude', type=float, default=0.15, help='sideways EE displacement [m] (default 0.15)')
    ap.add_argument('--settle', type=float, default=5.0, help='time after the motion, per run [s]')
    ap.add_argument('--skip-teleop', action='store_true', help='only the two experiment-1 runs')
    ap.add_argument('--output', type=Path, default=Path('out') / 'demo',
                    help='where the bags, the analysis and the logs go (default out/demo, under the current directory)')
    ap.add_argument('--real-time', action='store_true',
                    help='the wall-clock graph instead of simulation time: hardware-like timing, SCHED_FIFO where '
                         'this user may; its figures depend on the machine and its load')
    ap.add_argument('--normal-scheduling', action='store_true',
                    help='with --real-time: every process normally scheduled (expect missed cycles on a 2-core '
                         'machine)')
    ap.add_argument('--timeout', type=float, default=900.0,
                    help='wall time a run may take at most [s] (default 900: a loaded machine is slow, not wrong)')
    args = ap.parse_args(argv)
    if args.duration <= 0 or args.settle < 0:
        ap.error('--duration must be > 0 and --settle >= 0')
    domain = claim_ros_domain()
    out = args.output
    out.mkdir(parents=True, exist_ok=True)
    say(f'output in {out}; ROS_DOMAIN_ID={domain}, discovery on localhost only')
    t0 = time.monotonic()
    traj = ['-p', 'shape:=lateral', '-p', f'amplitude_m:={args.amplitude}', '-p', f'duration_s:={args.duration}',
            '-p', 'repetitions:=1', '-p', 'start_delay_s:=1.0']
    monitor = Monitor()
    loops: dict[str, dict[str, Any]] = {}
    rt: dict = {'sim_time': not args.real_time}
    if args.normal_scheduling:
        rt['realtime_priority'] = 0
    cfg = RunConfig('probe', **rt)
    from sam_node.realtime import can_use_realtime

    if not args.real_time:
        say(f'simulation time: sam-sim in lockstep at {cfg.control_rate_hz:.0f} Hz owns /clock, every node on '
            f'use_sim_time, the CAN SYNC every {1e3 / cfg.can_rate_hz:g} ms of it; normally scheduled (the figures '
            'do not depend on the machine; --real-time for the wall-clock graph)')
    else:
        if args.normal_scheduling:
            sched = 'normal scheduling (--normal-scheduling)'
        elif can_use_realtime():
            sched = 'SCHED_FIFO 20 for every process of the loop'
        else:
            sched = 'normal scheduling (this user may not use SCHED_FIFO: expect missed cycles, see the README)'
        pinned = cfg.resolved_driver_cpus()
        say(f'real time: control rate {cfg.control_rate_hz:.0f} Hz, CAN SYNC {cfg.can_rate_hz:.0f} Hz, sam-wbc on '
            f'{cfg.wbc_trigger}, {sched}; sam-winch-driver on CPU {pinned or "any"}, CPU wake-up latency '
            f'{cfg.cpu_latency_us} us while it runs (where permitted)')
    try:
        on, loops['winches_on'] = run_once(RunConfig('winches_on', winches_enabled=True, **rt), out, monitor,
                                           trajectory=traj, joy_bag=None, settle_s=args.settle,
                                           timeout_s=args.timeout)
        off, loops['winches_off'] = run_once(RunConfig('winches_off', winches_enabled=False, **rt), out, monitor,
                                             trajectory=traj, joy_bag=None, settle_s=args.settle,
                                             timeout_s=args.timeout)
        teleop = None
        if not args.skip_teleop:
            teleop, loops['teleop_pick_and_place'] = run_once(RunConfig('teleop_pick_and_place', **rt), out,
                                                              monitor, trajectory=None, joy_bag=JOY_BAG,
                                                              settle_s=args.settle, timeout_s=args.timeout)
    finally:
        monitor.close()
    say('analysing: sam-analyze winches_on --compare winches_off')
    rc = subprocess.run([str(venv_bin('sam-analyze')), str(on), '--compare', str(off), '--labels', 'winches on',
                         'winches off', '-o', str(out / 'analysis'), '--no-progress',
                         *(['--steady', f'{args.settle:g}'] if args.settle > 0 else [])]).returncode
    if rc != 0:
        say('ERROR: sam-analyze failed')
        return rc
    if teleop is not None:
        rc = subprocess.run([str(venv_bin('sam-analyze')), str(teleop), '-o', str(out / 'analysis_teleop'),
                             '--no-progress'], stdout=subprocess.DEVNULL).returncode
        if rc != 0:
            say('ERROR: sam-analyze of the teleoperation run failed')
            return rc
    pngs = sorted((out / 'analysis').glob('*.png')) + sorted((out / 'analysis_teleop').glob('*.png'))
    say('plots:\n' + '\n'.join(f'  {p}' for p in pngs))
    metrics = out / 'analysis' / 'metrics.json'
    if metrics.exists():
        say(f'metrics: {metrics}')
        tele = out / 'analysis_teleop' / 'metrics.json'
        tele_m = json.loads(tele.read_text())['metrics'] if teleop is not None and tele.exists() else None
        lines = headline(json.loads(metrics.read_text()), loops, tele_m)
        say('headline (experiment 1):\n' + '\n'.join(f'  {x}' for x in lines))
        (out / 'summary.json').write_text(json.dumps({'loops': loops, 'headline': lines,
                                                      'clock': 'real time' if args.real_time else 'simulation time',
                                                      'control_rate_hz': cfg.control_rate_hz}, indent=2) + '\n')
    say(f'total {time.monotonic() - t0:.0f} s')
    return 0


if __name__ == '__main__':
    sys.exit(main())
