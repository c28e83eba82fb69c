#!/usr/bin/env python3
"""Render ``bench/results.json`` into ``docs/performance.md``, the one page of performance figures.

``make bench`` (``bench/run.py``) writes the page right after results.json; ``python bench/report.py``
renders it again from the committed results.json without running a benchmark. The page says only
what that file says: the figures of one run on one machine, grouped by subsystem, each with its
goal and whether it is met, and the benchmark's own note on the conditions of the measurement.
A key that no group claims goes into the "Other" table, so no figure is ever left out; a figure
that is not in the ``bench/run.py`` format stops the rendering with an error naming it.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any, NamedTuple

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
DEFAULT_INPUT = HERE / 'results.json'
DEFAULT_OUTPUT = ROOT / 'docs' / 'performance.md'

#: the fields of a figure the tables show; every other field is listed in the notes under the table
FIGURE_FIELDS = ('value', 'unit', 'goal', 'better', 'what', 'note', 'table')
META_KEY = '_meta'
NO_GOAL = '—'


class ReportError(ValueError):
    """results.json is not in the ``bench/run.py`` format (the message names every bad figure)."""


class Group(NamedTuple):
    """One table of the page: the keys starting with one of ``prefixes``."""

    title: str
    intro: str
    prefixes: tuple[str, ...]
    #: a figure of the same run that the group's timings are read beside (None: no such figure)
    reference: str | None = None


GROUPS: tuple[Group, ...] = (
    Group('Compute: rigging, Pinocchio, WBC, admittance',
          'The control stack\'s numerical parts in one process: the rigging kinematics, vectorised over '
          'many samples (`bench/bench_rigging.py`), and the whole-body controller step and the admittance '
          '+ inverse kinematics step, timed inside a running closed loop as the nodes call them '
          '(`bench/bench_wbc.py`).',
          ('rigging_', 'pinocchio_', 'wbc_', 'admittance_'), 'pinocchio_all_terms_us'),
    Group('Driver and CAN',
          'The CANopen master (`WinchDriver`) with three emulated EPOS4 drives on python-can\'s virtual bus '
          'in one process, "tuned" (every thread on one CPU, the CPU wake-up latency held at 0) unless '
          'the key says `_untuned`, and the CAN bus load computed from the PDO mapping '
          '(`bench/bench_driver.py`); the emulated drives\' own cost (`bench/bench_epos4.py`).',
          ('driver_', 'can_', 'epos4_', 'sleep_loop_'), 'sleep_loop_late_pct_1khz'),
    Group('Simulator and closed loop',
          'One physics step, one step of the `sam-sim` node with its emulated drives and publishing, and '
          'the whole closed loop (physics, WBC, admittance, driver, three emulated drives) in one process '
          '(`bench/bench_sim.py`).',
          ('sim_step_', 'sim_node_', 'closed_loop_'), 'pinocchio_all_terms_us'),
    Group('Recorder and bags',
          '`sam-record` as a process recording topics published at stepped rates, and `sam-analyze` on a '
          'generated 10-minute bag (`bench/bench_bags.py`); the messages the nodes of the running graph '
          'report sent and the bag lacks, beside a busy loop on every core (`bench/bench_recording.py`).',
          ('recorder_', 'analyze_')),
    Group('ROS graph, real time',
          'The demo\'s graph, every node its own process, on the wall clock at 500 Hz with sam-wbc stepping '
          'once per joint state and the recorder running, as the robot\'s graph runs '
          '(`bench/bench_ros_loop.py`), with a normally scheduled busy loop on each core beside it: every '
          'loop process under SCHED_FIFO where the user may, and normally scheduled for the `_normal_sched` '
          'keys; CAN between the driver and the emulated drives on python-can\'s `udp_multicast`, and through '
          '`sam-can-hub` for the `_hub` keys. Missed cycles and command intervals are the plant\'s count '
          '(`sam-sim`\'s `/diagnostics`).',
          ('ros_loop_',), 'sleep_loop_late_pct_1khz'),
    Group('ROS graph, simulation time',
          'The demo\'s graph in lockstep on simulation time, normally scheduled, without the recorder '
          '(`bench/bench_sim_time_loop.py`): how fast it runs on this host. What a run on simulation time '
          'computes does not depend on the host; how long it takes does.',
          ('sim_time_loop_',), 'pinocchio_all_terms_us'),
    Group('Live view',
          'The real-time graph of `bench/bench_ros_loop.py` with the live view (`sam-state-publisher` and '
          '`sam-foxglove`, normally scheduled, a Foxglove WebSocket client subscribed to every channel) on and '
          'off in alternating windows of one run (`bench/bench_viewer.py`): whether the view loads the loop.',
          ('viewer_',), 'sleep_loop_late_pct_1khz'),
    Group('Wire',
          'CPU per message between two processes at 500 Hz (the control rate), rclpy message objects '
          '(`_objects`) against `sam_node.wire`\'s fixed-layout bytes (`_raw`), the sleep and the '
          'wake-up included (`bench/bench_wire.py`).',
          ('wire_',)),
)
OTHER = Group('Other', 'Figures of results.json that no group above claims.', ())

#: what each known figure measures; within a group the tables follow this order (unknown keys after)
WHAT: dict[str, str] = {
    'rigging_fk_samples_per_s': 'rigging forward kinematics (cable lengths → platform position), vectorised',
    'rigging_ik_samples_per_s': 'rigging inverse kinematics (platform position → cable lengths), vectorised',
    'rigging_increments_samples_per_s': 'cable lengths → drive position increments, vectorised',
    'pinocchio_all_terms_us': 'Pinocchio `computeAllTerms` on the reduced model, median: the reference',
    'wbc_step_median_us': 'WBC control-law step in the closed loop, median wall time',
    'wbc_step_p99_us': 'WBC control-law step in the closed loop, p99 wall time',
    'wbc_step_best_batch_us': 'WBC step, best mean over 50 consecutive steps',
    'wbc_step_cpu_median_us': 'WBC step, thread CPU time, median',
    'wbc_step_cpu_p99_us': 'WBC step, thread CPU time, p99',
    'admittance_ik_step_us': 'admittance + rigging IK step, median',
    'admittance_ik_step_best_batch_us': 'admittance + rigging IK step, best mean over 50 consecutive steps',
    'driver_cycle_cpu_median_us': 'CPU of the SYNC thread per cycle at 1 kHz (the whole loop turn), median',
    'driver_cycle_cpu_p99_us': 'CPU of the SYNC thread per cycle at 1 kHz, p99',
    'driver_cpu_per_cycle_mean_us': 'CPU of all the driver\'s threads per cycle at 1 kHz, mean',
    'driver_cycle_cpu_nullbus_median_us': 'the driver\'s own logic per cycle (`cycle()` on a no-op bus), median',
    'driver_cycle_cpu_median_us_untuned': 'CPU of the SYNC thread per cycle at 1 kHz, median, untuned',
    'driver_late_pct_1khz': 'SYNC cycles at 1 kHz starting more than half a period late',
    'driver_sync_lateness_p99_us': 'SYNC start minus its slot at 1 kHz, p99',
    'driver_sync_lateness_p99_us_untuned': 'SYNC start minus its slot at 1 kHz, p99, untuned',
    'driver_max_sync_hz': 'highest SYNC rate with < 0.1 % late cycles (of 1000, 500, 250, 100 Hz)',
    'driver_max_sync_hz_untuned': 'highest SYNC rate with < 0.1 % late cycles, untuned',
    'driver_max_sync_hz_scripted_peer': 'highest SYNC rate with < 0.1 % late cycles, the tests\' scripted drives',
    'sleep_loop_late_pct_1khz': 'a bare sleep-to-schedule loop at 1 kHz, late as the driver counts: the '
                                'machine\'s floor, the reference',
    'can_bus_load_1khz_pct': 'computed CAN bus load of the PDO mapping at 1 kHz SYNC, 1 Mbit/s',
    'can_bus_load_500hz_pct': 'computed CAN bus load of the PDO mapping at 500 Hz SYNC, 1 Mbit/s',
    'epos4_sync_us_per_drive': 'emulated EPOS4: SYNC handling per drive (CSP, virtual bus)',
    'epos4_sync_nullbus_us_per_drive': 'emulated EPOS4: SYNC handling per drive on a no-op bus (its own share)',
    'epos4_advance_us_per_drive': 'emulated EPOS4: one 1 ms motor advance per drive',
    'epos4_lockstep_cycles_per_s': 'master + three emulated drives in lockstep in one process',
    'sim_step_median_us': 'one physics step, cables moving (FK every step), no CAN, median',
    'sim_step_frozen_median_us': 'one physics step, brakes on (no FK), median',
    'sim_node_step_cpu_us': 'CPU of one `sam-sim` node step at 500 Hz (physics + 3 drives + publishing)',
    'closed_loop_rtf': 'in-process closed loop at 1 kHz: simulated time over wall time',
    'viewer_loop_missed_pct_on': 'simulator steps without a fresh effort command, the live view on',
    'viewer_loop_missed_pct_off': 'the same in the windows with the live view off',
    'viewer_loop_missed_delta_pct': 'missed cycles, view on minus off; goal: the run\'s own noise (two off windows)',
    'viewer_cpu_pct': 'CPU of `sam-state-publisher` + `sam-foxglove` serving a client (per process in the note)',
    'viewer_loop_cpu_pct_on': 'CPU of the five loop processes, the live view on',
    'viewer_loop_cpu_pct_off': 'CPU of the five loop processes, the live view off',
    'recorder_msgs_per_s': 'highest total rate `sam-record` holds with zero loss (5 topics)',
    'recorder_cpu_pct_1khz_5topics': '`sam-record` process CPU at 5 topics × 1 kHz',
    'recorder_in_graph_loss_pct': 'messages sent and missing from the bag, the demo\'s graph on simulation '
                                  'time beside a busy loop per core',
    'recorder_in_graph_loss_pct_real_time': 'the same on the real-time graph at 500 Hz',
    'analyze_10min_bag_s': '`sam-analyze` end to end on a 10-minute 1 kHz bag (6 topics)',
    'analyze_fk_samples_per_s': 'rigging FK of that bag\'s cable-length samples',
    'ros_loop_missed_pct': 'simulator steps without a fresh effort command (SCHED_FIFO, a busy loop per core)',
    'ros_loop_sync_kept_pct': 'SYNCs `sam-winch-driver` sent per second of wall time, over the SYNC rate',
    'ros_loop_cpu_pct': 'CPU of the loop processes together at 500 Hz, CAN on udp_multicast (per process and '
                        'per cycle in the table below)',
    'ros_loop_max_rate_hz': 'the highest control rate with < 1 % missed cycles and ≥ 99 % of its SYNCs sent '
                            '(each rate in the note)',
    'ros_loop_cpu_pct_hub': 'the same with CAN through `sam-can-hub` (its CPU included)',
    'ros_loop_missed_pct_hub': 'missed cycles with CAN through `sam-can-hub`',
    'ros_loop_cycle_p99_ms_hub': 'command interval, p99, with CAN through `sam-can-hub`',
    'ros_loop_cpu_pct_normal_sched': 'the same, normally scheduled',
    'ros_loop_host_reference_ms': 'CPU time of a fixed piece of Python and numpy work, measured with the loop: '
                                  'the host\'s speed in that run',
    'ros_loop_cycle_median_ms': 'interval between effort commands as `sam-sim` receives them, median',
    'ros_loop_cycle_p99_ms': 'interval between effort commands as `sam-sim` receives them, p99',
    'ros_loop_cycle_max_ms': 'interval between effort commands as `sam-sim` receives them, max',
    'ros_loop_missed_pct_normal_sched': 'simulator steps without a fresh effort command, normally scheduled',
    'ros_loop_cycle_median_ms_normal_sched': 'command interval, median, normally scheduled',
    'ros_loop_cycle_p99_ms_normal_sched': 'command interval, p99, normally scheduled',
    'ros_loop_cycle_max_ms_normal_sched': 'command interval, max, normally scheduled',
    'ros_loop_sync_kept_pct_normal_sched': 'SYNCs sent per second over the SYNC rate, normally scheduled',
    'ros_loop_sync_kept_pct_hub': 'SYNCs sent per second over the SYNC rate, CAN through `sam-can-hub`',
    'sim_time_loop_rtf': 'simulated time over wall time at 500 Hz',
    'sim_time_loop_cpu_pct': 'CPU of the five loop processes together (per process in the note)',
    'wire_joint_state_publish_cpu_us_objects': 'JointState (7 joints), publisher CPU per message, message objects',
    'wire_joint_state_publish_cpu_us_raw': 'JointState (7 joints), publisher CPU per message, fixed-layout bytes',
    'wire_joint_state_receive_cpu_us_objects': 'JointState (7 joints), subscriber CPU per message, message objects',
    'wire_joint_state_receive_cpu_us_raw': 'JointState (7 joints), subscriber CPU per message, fixed-layout bytes',
    'wire_wrench_publish_cpu_us_objects': 'WrenchStamped, publisher CPU per message, message objects',
    'wire_wrench_publish_cpu_us_raw': 'WrenchStamped, publisher CPU per message, fixed-layout bytes',
    'wire_wrench_receive_cpu_us_objects': 'WrenchStamped, subscriber CPU per message, message objects',
    'wire_wrench_receive_cpu_us_raw': 'WrenchStamped, subscriber CPU per message, fixed-layout bytes',
}


def _is_number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def fmt_number(x: float, sig: int = 3) -> str:
    """``x`` to ``sig`` significant digits, thousands grouped by spaces, no trailing zeros.

    ``12861619.2`` → ``12 900 000``, ``95.83`` → ``95.8``, ``0.12998`` → ``0.13``; magnitudes below
    0.001 in e-notation (``5.83e-16``); NaN and infinities as Python spells them.
    """
    if not _is_number(x):
        raise TypeError(f'not a number: {x!r}')
    if not math.isfinite(x):
        return str(float(x))
    r = float(f'{x:.{sig}g}')
    if r == 0:
        return '0'
    if abs(r) < 1e-3:
        return f'{r:.{sig - 1}e}'.replace('e-0', 'e-')
    decimals = max(0, sig - 1 - math.floor(math.log10(abs(r))))
    text = f'{r:,.{decimals}f}'
    if '.' in text:
        text = text.rstrip('0').rstrip('.')
    return text.replace(',', ' ')


def met(fig: Mapping[str, Any]) -> str:
    """``yes`` / ``no`` against the figure's goal in the direction of ``better``; ``—`` without a goal."""
    goal = fig.get('goal')
    if goal is None:
        return NO_GOAL
    ok = fig['value'] <= goal if fig['better'] == 'lower' else fig['value'] >= goal
    return 'yes' if ok else 'no'


def validate(results: Any) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
    """Split results.json's object into its run information and its figures, or raise :class:`ReportError`.

    A figure needs a numeric ``value``, a string ``unit``, ``better`` of ``lower`` / ``higher`` and a
    ``goal`` that is a number or null (or absent); every bad figure is named in one error.
    """
    if not isinstance(results, Mapping):
        raise ReportError(f'results must be a JSON object of figures, not {type(results).__name__}')
    meta = results.get(META_KEY, {})
    if not isinstance(meta, Mapping):
        raise ReportError(f'{META_KEY} must be an object, not {type(meta).__name__}')
    errors: list[str] = []
    figures: dict[str, dict[str, Any]] = {}
    for key, fig in results.items():
        if key == META_KEY:
            continue
        if not isinstance(fig, Mapping):
            errors.append(f'{key}: a figure must be an object, not {type(fig).__name__}')
            continue
        problems = []
        if 'value' not in fig:
            problems.append("no 'value'")
        elif not _is_number(fig['value']):
            problems.append(f"'value' is not a number: {fig['value']!r}")
        if not isinstance(fig.get('unit'), str):
            problems.append(f"'unit' must be a string, got {fig.get('unit')!r}")
        if fig.get('better') not in ('lower', 'higher'):
            problems.append(f"'better' must be 'lower' or 'higher', got {fig.get('better')!r}")
        if fig.get('goal') is not None and not _is_number(fig['goal']):
            problems.append(f"'goal' must be a number or null, got {fig['goal']!r}")
        if problems:
            errors.append(f'{key}: ' + '; '.join(problems))
        else:
            figures[key] = dict(fig)
    if errors:
        raise ReportError('malformed figures in results: ' + ' | '.join(errors))
    return dict(meta), figures


def group_of(key: str) -> Group:
    """The first group whose prefix the key starts with, else :data:`OTHER`."""
    for group in GROUPS:
        if key.startswith(group.prefixes):
            return group
    return OTHER


def _cell(text: str) -> str:
    return text.replace('|', '\\|').replace('\n', ' ')


def _detail(value: Any) -> str:
    """An extra field of a figure on one line: ``a 1, b 2`` for an object, ``x (a 1, b 2); y (...)`` nested."""
    if isinstance(value, Mapping):
        if any(isinstance(v, Mapping) for v in value.values()):
            return '; '.join(f'{k} ({_detail(v)})' for k, v in value.items())
        return ', '.join(f'{k} {_detail(v)}' for k, v in value.items())
    if isinstance(value, (list, tuple)):
        return ', '.join(_detail(v) for v in value)
    if isinstance(value, int) and not isinstance(value, bool):
        return f'{value:,}'.replace(',', ' ')
    if _is_number(value):
        return fmt_number(value)
    return str(value)


def _goal(fig: Mapping[str, Any]) -> str:
    if fig.get('goal') is None:
        return NO_GOAL
    sign = '≤' if fig['better'] == 'lower' else '≥'
    return f'{sign} {fmt_number(fig["goal"], sig=6)} {fig["unit"]}'


def _ordered(keys: list[str]) -> list[str]:
    order = {k: i for i, k in enumerate(WHAT)}
    return sorted(keys, key=lambda k: (order.get(k, len(order)), k))


def _run_lines(meta: Mapping[str, Any], figures: Mapping[str, Mapping[str, Any]]) -> list[str]:
    lines = []
    if meta:
        run = 'Run' + (f' {meta["time"]}' if meta.get('time') else '')
        run += f' on `{meta["machine"]}`' if meta.get('machine') else ''
        run += f', Python {meta["python"]}' if meta.get('python') else ''
        lines.append(run + '.')
    else:
        lines.append('results.json holds no run information (`_meta`).')
    if meta.get('quick'):
        lines.append('It was a quick (smoke) run, `--quick`: fewer samples than a full run.')
    kept = meta.get('kept') or []
    if kept:
        ran = ', '.join(f'`{m}`' for m in meta.get('modules') or [])
        figures_word = 'figure' if len(kept) == 1 else 'figures'
        lines.append((f'It ran only the benchmark modules {ran}; ' if ran else 'It ran no benchmark module; ')
                     + f'the {len(kept)} {figures_word} marked *(earlier run)* are kept from the results.json '
                     'it replaced, every other figure is from this run.')
    else:
        lines.append('Every figure below is from this run.')
    failed = meta.get('failed')
    if failed:
        lines.append('Benchmark modules that failed in this run (their figures are missing or from an earlier '
                     'run): ' + ', '.join(f'`{m}`' for m in failed) + '.')
    with_goal = [f for f in figures.values() if f.get('goal') is not None]
    n_met = sum(met(f) == 'yes' for f in with_goal)
    lines.append(f'{len(figures)} figures, {len(with_goal)} with a goal, {n_met} of those met.')
    return lines


def _reference_sentence(group: Group, figures: Mapping[str, Mapping[str, Any]], kept: set[str],
                        keys: list[str]) -> str:
    ref = group.reference
    if ref is None or ref not in figures:
        return ''
    fig = figures[ref]
    value = f'{fmt_number(fig["value"])} {fig["unit"]}'
    if (ref in kept) != all(k in kept for k in keys if k != ref):
        # the group's figures and its reference come from different runs: say so, not "the same run"
        return (f' Timings are this host\'s figures, to be read beside `{ref}`; the reference on this page is '
                f'from {"an earlier run" if ref in kept else "this run"} ({value}), not from the run of '
                f'{"these" if ref in kept else "the earlier"} figures.')
    return (f' Timings are this host\'s figures, to be read beside `{ref}`, a reference measured in the same '
            f'run ({value}).')


def render(results: Any) -> str:
    """The Markdown page for one results.json object (raises :class:`ReportError` on a bad figure)."""
    meta, figures = validate(results)
    kept = set(meta.get('kept') or ())
    out = [
        '# Performance',
        '',
        ('This file is generated by `make bench` from `bench/results.json` on the machine it ran on; do not '
         'edit it by hand (`python bench/report.py` renders it again from results.json).'),
        '',
        ' '.join(_run_lines(meta, figures)),
        '',
        ('Columns: the key in results.json, what it measures, the value, the goal (≤ where lower is better, '
         '≥ where higher is) and whether the value meets it (— where the figure has no goal). The notes '
         'under each table are the benchmarks\' own: the conditions of the measurement and its details.'),
    ]
    by_group: dict[Group, list[str]] = {}
    for key in figures:
        by_group.setdefault(group_of(key), []).append(key)
    for group in (*GROUPS, OTHER):
        keys = by_group.get(group)
        if not keys:
            continue
        out += ['', f'## {group.title}', '', group.intro + _reference_sentence(group, figures, kept, keys), '',
                '| key | what it measures | value | goal | met? |', '|---|---|---|---|---|']
        notes = []
        for key in _ordered(keys):
            fig = figures[key]
            what = fig.get('what') if isinstance(fig.get('what'), str) else WHAT.get(key, NO_GOAL)
            value = f'{fmt_number(fig["value"])} {fig["unit"]}'
            if key in kept:
                value += ' *(earlier run)*'
            out.append(f'| `{key}` | {_cell(what)} | {_cell(value)} | {_cell(_goal(fig))} | {met(fig)} |')
            details = [str(fig['note'])] if fig.get('note') else []
            details += [f'{k}: {_detail(v)}' for k, v in fig.items() if k not in FIGURE_FIELDS]
            if details:
                notes.append(f'- `{key}`: ' + '; '.join(details).replace('\n', ' '))
        if notes:
            out += ['', *notes]
        for key in _ordered(keys):
            out += _table(figures[key].get('table'))
    return '\n'.join(out) + '\n'


def _table(table: Any) -> list[str]:
    """A figure's ``table`` ({'title', 'columns', 'rows'}) as Markdown lines under its group (none if absent)."""
    if not isinstance(table, Mapping):
        return []
    cols = [str(c) for c in table.get('columns', ())]
    rows = [[_cell(str(v)) for v in row] for row in table.get('rows', ()) if len(row) == len(cols)]
    if not cols or not rows:
        return []
    return ['', f'{table.get("title", "")}:', '', '| ' + ' | '.join(cols) + ' |', '|' + '---|' * len(cols),
            *('| ' + ' | '.join(r) + ' |' for r in rows)]


def write(input_path: Path = DEFAULT_INPUT, output_path: Path = DEFAULT_OUTPUT) -> str:
    """Render ``input_path`` (a results.json) into ``output_path``; returns the text written."""
    try:
        results = json.loads(Path(input_path).read_text())
    except json.JSONDecodeError as e:
        raise ReportError(f'{input_path} is not JSON: {e}') from e
    text = render(results)
    output_path = Path(output_path)
    output_path.parent.mkdir(parents=True, exist_ok=True)
    output_path.write_text(text)
    return text


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--input', type=Path, default=DEFAULT_INPUT, help='results.json to render (default: %(default)s)')
    ap.add_argument('--output', type=Path, default=DEFAULT_OUTPUT, help='page to write (default: %(default)s)')
    args = ap.parse_args(argv)
    try:
        write(args.input, args.output)
    except (OSError, ReportError) as e:
        print(f'report: {e}', file=sys.stderr)
        return 1
    print(f'wrote {args.output}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
