#!/usr/bin/env python3
"""``make bench``: run every ``bench/bench_*.py`` and write ``bench/results.json`` (docs/design.md §13).

Each module exposes ``run(args) -> dict[str, dict]`` returning figures
``{"value": number, "unit": str, "goal": number | None, "better": "lower" | "higher"}``
(extra keys such as ``"reference"`` or ``"note"`` are kept). Every figure is measured in this
run on this machine. The table printed at the end shows value, goal and whether it is met, and
``docs/performance.md`` is rendered from the results.json just written (``bench/report.py``).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import platform
import sys
import time
import traceback
from pathlib import Path

HERE = Path(__file__).resolve().parent


def _load(path: Path):
    spec = importlib.util.spec_from_file_location(path.stem, path)
    mod = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    spec.loader.exec_module(mod)
    return mod


report = _load(HERE / 'report.py')


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--only', nargs='*', default=None, help='run only these bench modules (e.g. rigging)')
    ap.add_argument('--quick', action='store_true', help='fewer samples (smoke run)')
    ap.add_argument('--output', type=Path, default=HERE / 'results.json')
    ap.add_argument('--report', type=Path, default=report.DEFAULT_OUTPUT,
                    help='page rendered from --output after the run (default: %(default)s)')
    args = ap.parse_args(argv)
    modules = sorted(HERE.glob('bench_*.py'))
    if args.only:
        modules = [m for m in modules if m.stem.removeprefix('bench_') in args.only]
    results: dict[str, dict] = {}
    failed = []
    for path in modules:
        name = path.stem.removeprefix('bench_')
        print(f'[bench] {name} ...', flush=True)
        t0 = time.monotonic()
        try:
            figures = _load(path).run(args)
        except Exception:  # noqa: BLE001 -- a broken benchmark must not hide the others
            traceback.print_exc()
            failed.append(name)
            continue
        for k, fig in figures.items():
            if not {'value', 'unit', 'better'} <= fig.keys() or fig['better'] not in ('lower', 'higher'):
                print(f'[bench] {name}: malformed figure {k}: {fig}', file=sys.stderr)
                failed.append(name)
                continue
            results[k] = fig
        print(f'[bench] {name} done in {time.monotonic() - t0:.1f} s', flush=True)
    out = dict(results)
    out['_meta'] = {'machine': platform.node(), 'python': platform.python_version(),
                    'time': time.strftime('%Y-%m-%dT%H:%M:%S%z'), 'failed': failed, 'quick': args.quick,
                    'modules': [m.stem.removeprefix('bench_') for m in modules]}
    # keep figures of modules not run this time (e.g. --only), named in _meta.kept so that the page
    # can tell them from this run's
    if args.only and args.output.exists():
        old = json.loads(args.output.read_text())
        kept = sorted(k for k in old if k not in out)
        for k in kept:
            out[k] = old[k]
        out['_meta']['kept'] = kept
    args.output.write_text(json.dumps(out, indent=2, sort_keys=True) + '\n')
    w = max((len(k) for k in results), default=10)
    print(f'\n{"figure":<{w}}  {"value":>14}  {"unit":<10} {"goal":>10}  met')
    for k in sorted(results):
        f = results[k]
        goal = '' if f.get('goal') is None else f'{f["goal"]:g}'
        print(f'{k:<{w}}  {f["value"]:>14.6g}  {f["unit"]:<10} {goal:>10}  {report.met(f)}')
    print(f'\nwrote {args.output}')
    try:
        report.write(args.output, args.report)
    except report.ReportError as e:
        print(f'[bench] {args.report} not written: {e}', file=sys.stderr)
        return 1
    print(f'wrote {args.report}')
    return 1 if failed else 0


if __name__ == '__main__':
    sys.exit(main())
