#!/usr/bin/env python3
"""``make demo``: the paper's experiments on the simulator, every node a separate process.

Three runs, each a fresh graph of ``sam-can-hub``, ``sam-sim`` (with the three emulated EPOS4 drives
on the hub's CAN bus), ``sam-winch-driver``, ``sam-admittance``, ``sam-wbc`` and ``sam-record``:

1. experiment 1, winches on: ``sam-trajectory`` shifts the arm's weight sideways and back;
2. experiment 1, winches off: the same with the cable lengths frozen (admittance off, COM task off);
3. pick and place by teleoperation: ``sam-replay`` of the Joy bag shipped in ``bags/samples``
   drives ``sam-teleop``.

Then ``sam-analyze --compare`` of runs 1 and 2 prints the comparison table and writes the plots.
Everything goes to ``out/demo/`` (bags, analysis, one log per process).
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

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))

from sam_graph import Graph, Monitor, RunConfig, start_closed_loop, wait_exit

from sam_description.testing import claim_ros_domain, venv_bin

JOY_BAG = ROOT / 'bags' / 'samples' / 'pick_and_place_joy'


def say(msg: str) -> None:
    print(f'[demo] {msg}', flush=True)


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
    with Graph(out / 'logs' / run.name, say=lambda m: say(m)) as g:
        procs = start_closed_loop(g, run, bag, monitor)
        say(f'run "{run.name}": loop closed after {time.monotonic() - t0:.1f} s')
        c0 = _wait_counters(monitor)
        if trajectory is not None:
            traj = g.start('sam-trajectory', '--ros-args', *trajectory, name='sam-trajectory', ready=r"trajectory '")
            wait_exit(traj, timeout_s)
            if traj.proc.returncode != 0:
                raise RuntimeError(f'sam-trajectory failed:\n{traj.output()[-2000:]}')
            g.stop(traj)  # finished by design: not a death of the graph below
        if joy_bag is not None:
            g.start('sam-teleop', name='sam-teleop', ready='teleop: hold')
            rep = g.start('sam-replay', str(joy_bag), '--wait-for-subscribers', '10', name='sam-replay', ready=' -> ')
            wait_exit(rep, timeout_s)
            if rep.proc.returncode != 0:
                raise RuntimeError(f'sam-replay failed:\n{rep.output()[-2000:]}')
            g.stop(rep)  # finished by design
        deadline = time.monotonic() + settle_s
        while time.monotonic() < deadline:
            dead = g.dead()
            if dead:
                raise RuntimeError(f'{dead[0].name} died:\n{dead[0].output()[-2000:]}')
            time.sleep(0.2)
        c1 = _wait_counters(monitor, c0)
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
    say(f'run "{run.name}" done in {time.monotonic() - t0:.1f} s -> {bag}')
    return bag, loop


#: the headline of the paper's experiment 1 (issue bars): winches on, horizontal COM and tilt
COM_BAR_M = 1e-3
TILT_BAR_DEG = 0.1
MISSED_BAR_PCT = 1.0


def headline(metrics: dict[str, Any], loops: dict[str, dict[str, Any]]) -> list[str]:
    """Lines comparing the winches-on run with the bars (and winches off beside it)."""
    runs = {r['label']: r['metrics'] for r in metrics['runs']}
    on, off = runs.get('winches on', {}), runs.get('winches off', {})

    def mark(ok: bool) -> str:
        return 'met' if ok else 'NOT met'

    lines = []
    if on:
        com = max(on['com_dx_max_abs_m'], on['com_dy_max_abs_m'])
        tilt = math.degrees(on['tilt_imu_max_rad'])
        lines.append(f'winches on, whole run (the motion included; the bars are for the steady state, which '
                     f'the system tests check at the displaced pose): horizontal COM max '
                     f'{1e3 * on["com_dx_max_abs_m"]:.2f} / {1e3 * on["com_dy_max_abs_m"]:.2f} mm (x / y; bar '
                     f'< {1e3 * COM_BAR_M:g} mm: {mark(com < COM_BAR_M)}), tilt max {tilt:.3f} deg (bar < '
                     f'{TILT_BAR_DEG} deg: {mark(tilt < TILT_BAR_DEG)})')
    if on and 'steady_com_dx_max_abs_m' in on:
        lines.append(f'winches on, back at the start pose (the last {on["steady_window_s"]:g} s): horizontal COM max '
                     f'{1e3 * on["steady_com_dx_max_abs_m"]:.2f} / {1e3 * on["steady_com_dy_max_abs_m"]:.2f} mm, '
                     f'tilt max {math.degrees(on["steady_tilt_imu_max_rad"]):.3f} deg')
    if off:
        lines.append(f'winches off, whole run: horizontal COM max {1e3 * off["com_dx_max_abs_m"]:.2f} / '
                     f'{1e3 * off["com_dy_max_abs_m"]:.2f} mm, tilt max '
                     f'{math.degrees(off["tilt_imu_max_rad"]):.3f} deg')
    for name, loop in loops.items():
        if loop:
            lines.append(f'{name}: {loop["missed_pct"]:.2f} % missed cycles over the run, start-ups of the '
                         f'trajectory / teleop processes included (the < {MISSED_BAR_PCT:g} % bar is for 60 s '
                         f'of steady operation: make bench, ros_loop_missed_pct)')
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    # The defaults are sam-trajectory's experiment 1 (15 cm out and back in 30 s): the slow, smooth
    # motion with which the COM stays within 1 mm of the hook axis (the COM lags a moving EE by
    # ~0.9 v D/K of the COM task); a shorter --duration is quicker but lags proportionally more.
    ap.add_argument('--duration', type=float, default=30.0,
                    help='experiment-1 trajectory duration per run [s] (default 30; shorter = quicker demo, '
                         'larger COM lag during the motion)')
    ap.add_argument('--amplitude', type=float, default=0.15, help='sideways EE displacement [m] (default 0.15)')
    ap.add_argument('--settle', type=float, default=5.0, help='time after the motion, per run [s]')
    ap.add_argument('--skip-teleop', action='store_true', help='only the two experiment-1 runs')
    ap.add_argument('--output', type=Path, default=ROOT / 'out' / 'demo')
    ap.add_argument('--normal-scheduling', action='store_true',
                    help='run every process normally scheduled (the default uses SCHED_FIFO where this user may, '
                         'see the README, Known limits: normally scheduled, the loop misses ~40 %% of its cycles on '
                         'a 2-core machine)')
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
    rt: dict = {'realtime_priority': 0} if args.normal_scheduling else {}
    cfg = RunConfig('probe', **rt)
    from sam_description.realtime import can_use_realtime

    if args.normal_scheduling:
        sched = 'normal scheduling (--normal-scheduling)'
    elif can_use_realtime():
        sched = 'SCHED_FIFO 20 for every process of the loop'
    else:
        sched = 'normal scheduling (this user may not use SCHED_FIFO: expect missed cycles, see the README)'
    pinned = cfg.resolved_driver_cpus()
    say(f'control rate {cfg.control_rate_hz:.0f} Hz, CAN SYNC {cfg.can_rate_hz:.0f} Hz, sam-wbc on '
        f'{cfg.wbc_trigger}, {sched}; sam-winch-driver on CPU {pinned or "any"}, CPU wake-up latency '
        f'{cfg.cpu_latency_us} us while it runs (where permitted)')
    try:
        on, loops['winches_on'] = run_once(RunConfig('winches_on', winches_enabled=True, **rt), out, monitor,
                                           trajectory=traj, joy_bag=None, settle_s=args.settle,
                                           timeout_s=args.duration + 60)
        off, loops['winches_off'] = run_once(RunConfig('winches_off', winches_enabled=False, **rt), out, monitor,
                                             trajectory=traj, joy_bag=None, settle_s=args.settle,
                                             timeout_s=args.duration + 60)
        teleop = None
        if not args.skip_teleop:
            teleop, loops['teleop_pick_and_place'] = run_once(RunConfig('teleop_pick_and_place', **rt), out,
                                                              monitor, trajectory=None, joy_bag=JOY_BAG,
                                                              settle_s=args.settle, timeout_s=120)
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
        lines = headline(json.loads(metrics.read_text()), loops)
        say('headline (experiment 1):\n' + '\n'.join(f'  {x}' for x in lines))
        (out / 'summary.json').write_text(json.dumps({'loops': loops, 'headline': lines, 'scheduling': sched,
                                                      'control_rate_hz': cfg.control_rate_hz}, indent=2) + '\n')
    say(f'total {time.monotonic() - t0:.0f} s')
    return 0


if __name__ == '__main__':
    sys.exit(main())
