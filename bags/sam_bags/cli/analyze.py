"""``sam-analyze``: forward-kinematics post-processing of a SAM bag (plots, metrics.json, table).

    sam-analyze run1                                     # -> run1_analysis/{metrics.json, *.png}
    sam-analyze winches_on --compare winches_off --labels "winches on" "winches off"
    sam-analyze run1 -o /tmp/out --no-plots --time log

Reads ``/sam/winch/joint_states`` (required), ``/sam/platform/reference``, ``/sam/arm/joint_states``,
``/sam/platform/imu``, ``/sam/wbc/state`` and ``/sam/sim/ground_truth`` (each optional). Prints the
time axis and each input's coverage (received / expected samples) under the table, and one
WARNING line on stderr per input with low coverage or gaps and per topic the recorder lost
messages on.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from sam_node.cli import plain_text

from ..analysis import RunAnalysis, analyse
from ..report import format_coverage, format_table
from ..run_data import load_run
from ..reader import Bag
from ..errors import BagError

#: Show progress bars on bags with more chunks than this.
PROGRESS_MIN_CHUNKS = 20


def _progress(total: int, desc: str, enabled: bool):
    if not enabled:
        return None, None
    from tqdm import tqdm

    bar = tqdm(total=total, desc=desc, unit='chunk' if 'read' in desc else 'sample', leave=False, file=sys.stderr,
               dynamic_ncols=True)
    return bar, bar.update


def analyse_bag(path: Path, *, label: str, time_source: str = 'auto', progress: bool = True,
                steady_s: float | None = None) -> RunAnalysis:
    bag = Bag.open(path)
    show = progress and bag.chunk_count > PROGRESS_MIN_CHUNKS
    bar, cb = _progress(bag.chunk_count, f'{label}: read', show)
    try:
        data = load_run(bag, time_source=time_source, progress=cb)
    finally:
        if bar is not None:
            bar.close()
    n_arm = len(data.streams['arm'].t) if 'arm' in data.streams else 0
    bar, cb = _progress(n_arm, f'{label}: COM', show and n_arm > 0)
    try:
        return analyse(data, label=label, progress=cb, steady_s=steady_s)
    finally:
        if bar is not None:
            bar.close()


def analyze_command(bag: Path, *, compare: Path | None = None, labels: Sequence[str] | None = None,
                    output: Path | None = None, plots: bool = True, time_source: str = 'auto',
                    progress: bool = True, steady_s: float | None = None) -> int:
    """Analyse ``bag`` (and ``compare``), write metrics.json + PNGs, print the table; return the exit code."""
    paths = [Path(bag)] + ([Path(compare)] if compare is not None else [])
    labels = list(labels or [])
    if steady_s is not None and not steady_s > 0:
        print(f'ERROR: --steady must be > 0 s, got {steady_s}', file=sys.stderr)
        return 1
    if labels and len(labels) != len(paths):
        print(f'ERROR: --labels needs {len(paths)} label(s), got {len(labels)}', file=sys.stderr)
        return 1
    if not labels:
        labels = [Path(p).name or str(p) for p in paths]
        if len(set(labels)) < len(labels):
            labels = [str(p) for p in paths]
    out = Path(output) if output is not None else Path(f"{Path(bag).name}_analysis")
    t0 = time.perf_counter()
    try:
        runs = [analyse_bag(p, label=lab, time_source=time_source, progress=progress, steady_s=steady_s)
                for p, lab in zip(paths, labels, strict=True)]
    except BagError as exc:
        print(f'ERROR: {exc}', file=sys.stderr)
        return 1
    except Exception as exc:  # noqa: BLE001 - e.g. FK of impossible lengths: one clear line
        print(f'ERROR: {type(exc).__name__}: {exc}', file=sys.stderr)
        return 1
    out.mkdir(parents=True, exist_ok=True)
    report = {'runs': [{'label': r.label, 'bag': str(p), 'time_source': r.data.time_source, 'notes': r.data.notes,
                        'warnings': r.warnings, 'metrics': r.metrics} for r, p in zip(runs, paths, strict=True)]}
    (out / 'metrics.json').write_text(json.dumps(report if len(runs) > 1 else report['runs'][0], indent=2) + '\n')
    for r in runs:
        for note in r.data.notes:
            print(f'note ({r.label}): {note}')
        for warning in r.warnings:
            print(f'WARNING ({r.label}): {warning}', file=sys.stderr)
    print(format_table(runs))
    print(format_coverage(runs))
    files = [out / 'metrics.json']
    if plots:
        from ..plots import write_figures

        files += write_figures(runs, out)
    print(f'wrote {", ".join(str(f) for f in files)} ({time.perf_counter() - t0:.1f} s)')
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog='sam-analyze', description=plain_text(__doc__.split('\n\n')[0]),
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog=plain_text(__doc__.split('\n\n', 1)[1]))
    ap.add_argument('bag', type=Path, help='bag directory (or .mcap file)')
    ap.add_argument('--compare', type=Path, metavar='BAG2', help='a second run to put side by side')
    ap.add_argument('--labels', nargs='+', help='run labels, e.g. "winches on" "winches off"')
    ap.add_argument('-o', '--output', type=Path, help='output directory (default: <bag>_analysis)')
    ap.add_argument('--no-plots', action='store_true', help='metrics and table only')
    ap.add_argument('--time', choices=('auto', 'header', 'log'), default='auto',
                    help='time axis: header stamps, receive times, or header when all topics have stamps')
    ap.add_argument('--no-progress', action='store_true', help='no progress bar')
    ap.add_argument('--steady', type=float, metavar='S',
                    help='also report the COM and tilt maxima of the last S seconds (the steady state)')
    return ap


def main(argv: list[str] | None = None) -> int:
    from rclpy.utilities import remove_ros_args

    full = list(sys.argv if argv is None else argv)
    a = build_parser().parse_args(remove_ros_args(full)[1:])
    return analyze_command(a.bag, compare=a.compare, labels=a.labels, output=a.output, plots=not a.no_plots,
                           time_source=a.time, progress=not a.no_progress, steady_s=a.steady)


if __name__ == '__main__':
    sys.exit(main())
