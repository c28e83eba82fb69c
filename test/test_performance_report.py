"""bench/report.py renders results.json into docs/performance.md, and the committed page is its rendering.

The synthetic results cover every column the page computes (met in both directions of ``better``,
the goal equal to the value, no goal), a key no group claims, a kept figure of an earlier run, the
number formatting, and the errors a malformed figure gives.
"""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path
from types import ModuleType

import pytest

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / 'bench' / 'results.json'
PAGE = ROOT / 'docs' / 'performance.md'


def _load_report() -> ModuleType:
    name = 'sam_bench_report'
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, ROOT / 'bench' / 'report.py')
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


report = _load_report()

SYNTHETIC = {
    '_meta': {'machine': 'testbox', 'python': '3.11.0', 'time': '2000-01-01T00:00:00+0000', 'failed': []},
    'pinocchio_all_terms_us': {'value': 4.2, 'unit': 'us', 'goal': None, 'better': 'lower', 'note': 'reference'},
    'wbc_step_median_us': {'value': 42.0, 'unit': 'us', 'goal': 50.0, 'better': 'lower', 'reference': 4.2},
    'wbc_step_p99_us': {'value': 151.0, 'unit': 'us', 'goal': 150.0, 'better': 'lower'},
    'driver_max_sync_hz': {'value': 1000, 'unit': 'Hz', 'goal': 1000, 'better': 'higher'},
    'closed_loop_rtf': {'value': 1.5, 'unit': 'x', 'goal': 2.0, 'better': 'higher'},
    'rigging_fk_samples_per_s': {'value': 12861619.16, 'unit': 'samples/s', 'goal': 1e6, 'better': 'higher'},
    'sim_time_loop_cpu_pct': {'value': 147.2, 'unit': '% of one core', 'goal': None, 'better': 'lower',
                              'per_process': {'sim': 40.4, 'wbc': 31.3}},
    'recorder_in_graph_loss_pct': {'value': 0.0, 'unit': '%', 'goal': 0.0, 'better': 'lower',
                                   'per_topic': {'/sam/a': {'missing': 0, 'sent': 10001}}},
    'wire_new_figure_us': {'value': 80.0, 'unit': 'us', 'goal': None, 'better': 'lower', 'what': 'a new wire figure'},
    'zz_unknown_figure': {'value': 3.14159, 'unit': 'm', 'goal': 3.0, 'better': 'lower', 'note': 'no group has it'},
}


def _sections(text: str) -> dict[str, str]:
    """The page split at its ``## `` headings: title -> body."""
    out = {}
    for part in text.split('\n## ')[1:]:
        title, _, body = part.partition('\n')
        out[title] = body
    return out


def _row(text: str, key: str) -> list[str]:
    rows = [line for line in text.splitlines() if line.startswith(f'| `{key}` |')]
    assert len(rows) == 1, (key, rows)
    return [cell.strip() for cell in rows[0].strip('|').split(' | ')]


def test_every_key_in_one_table_and_met_from_goal_and_better() -> None:
    text = report.render(SYNTHETIC)
    for key in SYNTHETIC:
        if key != '_meta':
            _row(text, key)
    assert _row(text, 'wbc_step_median_us')[2:] == ['42 us', '≤ 50 us', 'yes']
    assert _row(text, 'wbc_step_p99_us')[2:] == ['151 us', '≤ 150 us', 'no']
    assert _row(text, 'driver_max_sync_hz')[2:] == ['1 000 Hz', '≥ 1 000 Hz', 'yes']  # equal meets
    assert _row(text, 'closed_loop_rtf')[2:] == ['1.5 x', '≥ 2 x', 'no']
    assert _row(text, 'recorder_in_graph_loss_pct')[2:] == ['0 %', '≤ 0 %', 'yes']
    assert _row(text, 'pinocchio_all_terms_us')[3:] == ['—', '—']
    assert _row(text, 'rigging_fk_samples_per_s')[2] == '12 900 000 samples/s'
    assert _row(text, 'wire_new_figure_us')[1] == 'a new wire figure'
    assert 'Run 2000-01-01T00:00:00+0000 on `testbox`, Python 3.11.0.' in text
    assert '10 figures, 7 with a goal, 4 of those met.' in text
    assert 'do not edit it by hand' in text and '`make bench`' in text and '`bench/results.json`' in text


def test_groups_reference_and_other() -> None:
    sections = _sections(report.render(SYNTHETIC))
    assert '`zz_unknown_figure`' in sections['Other']
    assert sum('`zz_unknown_figure`' in body for body in sections.values()) == 1
    assert '`wire_new_figure_us`' in sections['Wire']  # a new key with a group's prefix lands in that group
    assert '`sim_time_loop_cpu_pct`' in sections['ROS graph, simulation time']
    compute = sections['Compute: rigging, Pinocchio, WBC, admittance']
    assert 'read beside `pinocchio_all_terms_us`' in compute and '(4.2 us)' in compute
    # the driver's reference is not in these results: no sentence naming it
    assert 'sleep_loop_late_pct_1khz' not in sections['Driver and CAN']
    # the notes keep what the table does not show
    assert '- `zz_unknown_figure`: no group has it' in sections['Other']
    assert 'per_process: sim 40.4, wbc 31.3' in sections['ROS graph, simulation time']
    assert 'per_topic: /sam/a (missing 0, sent 10 001)' in sections['Recorder and bags']
    assert 'reference: 4.2' in compute


def test_kept_figures_and_quick_run_are_said() -> None:
    results = json.loads(json.dumps(SYNTHETIC))
    results['_meta'].update(modules=['wbc'], kept=['closed_loop_rtf'], quick=True, failed=['wire'])
    text = report.render(results)
    assert _row(text, 'closed_loop_rtf')[2] == '1.5 x *(earlier run)*'
    assert _row(text, 'wbc_step_median_us')[2] == '42 us'
    assert 'It ran only the benchmark modules `wbc`; the 1 figure marked *(earlier run)*' in text
    assert '`--quick`' in text and '`wire`' in text


def test_a_reference_from_another_run_than_its_group_is_said() -> None:
    results = json.loads(json.dumps(SYNTHETIC))
    results['_meta'].update(modules=['wbc'], kept=['pinocchio_all_terms_us'])
    compute = _sections(report.render(results))['Compute: rigging, Pinocchio, WBC, admittance']
    assert 'measured in the same run' not in compute
    assert 'the reference on this page is from an earlier run (4.2 us)' in compute
    # the whole group kept with its reference: the same run again
    results['_meta']['kept'] = ['pinocchio_all_terms_us', 'wbc_step_median_us', 'wbc_step_p99_us',
                                'rigging_fk_samples_per_s']
    compute = _sections(report.render(results))['Compute: rigging, Pinocchio, WBC, admittance']
    assert 'a reference measured in the same run (4.2 us)' in compute


def test_without_meta() -> None:
    text = report.render({'wbc_step_median_us': SYNTHETIC['wbc_step_median_us']})
    assert 'results.json holds no run information' in text
    _row(text, 'wbc_step_median_us')


@pytest.mark.parametrize(('value', 'sig', 'text'), [
    (12861619.16, 3, '12 900 000'), (1e6, 6, '1 000 000'), (1454.37, 3, '1 450'), (999.7, 3, '1 000'),
    (95.83, 3, '95.8'), (0.12998, 3, '0.13'), (2.0, 3, '2'), (0, 3, '0'), (-3.456, 3, '-3.46'),
    (5.83e-16, 3, '5.83e-16'), (2.2, 6, '2.2'), (float('nan'), 3, 'nan'),
])
def test_fmt_number(value: float, sig: int, text: str) -> None:
    assert report.fmt_number(value, sig) == text


@pytest.mark.parametrize(('fig', 'message'), [
    ({'unit': 'us', 'goal': 1.0, 'better': 'lower'}, "bad_figure: no 'value'"),
    ({'value': '12', 'unit': 'us', 'goal': 1.0, 'better': 'lower'}, "'value' is not a number"),
    ({'value': True, 'unit': 'us', 'goal': 1.0, 'better': 'lower'}, "'value' is not a number"),
    ({'value': 1.0, 'goal': 1.0, 'better': 'lower'}, "'unit' must be a string"),
    ({'value': 1.0, 'unit': 'us', 'goal': 1.0, 'better': 'less'}, "'better' must be 'lower' or 'higher'"),
    ({'value': 1.0, 'unit': 'us', 'goal': '1', 'better': 'lower'}, "'goal' must be a number or null"),
    (3.0, 'bad_figure: a figure must be an object'),
])
def test_malformed_figure_is_named(fig: object, message: str) -> None:
    with pytest.raises(report.ReportError, match='bad_figure') as info:
        report.render({**SYNTHETIC, 'bad_figure': fig})
    assert message in str(info.value)


def test_not_an_object() -> None:
    with pytest.raises(report.ReportError, match='JSON object'):
        report.render([1, 2])


def test_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    src = tmp_path / 'results.json'
    src.write_text(json.dumps(SYNTHETIC))
    out = tmp_path / 'docs' / 'performance.md'
    assert report.main(['--input', str(src), '--output', str(out)]) == 0
    assert out.read_text() == report.render(SYNTHETIC)
    src.write_text(json.dumps({'x': {'unit': 'us', 'better': 'lower'}}))
    assert report.main(['--input', str(src), '--output', str(tmp_path / 'bad.md')]) == 1
    assert "x: no 'value'" in capsys.readouterr().err
    assert not (tmp_path / 'bad.md').exists()
    with pytest.raises(SystemExit) as info:
        report.main(['--help'])
    assert info.value.code == 0
    assert '--input' in capsys.readouterr().out


def test_committed_page_is_the_rendering_of_committed_results() -> None:
    expected = report.render(json.loads(RESULTS.read_text()))
    assert PAGE.read_text() == expected, 'docs/performance.md is stale: run python bench/report.py'


def test_a_figures_table_is_drawn_under_its_group() -> None:
    results = {'ros_loop_cpu_pct': {
        'value': 90.0, 'unit': '% of one core', 'goal': 100.0, 'better': 'lower', 'per_process': {'sim': 40.0},
        'table': {'title': 'Per control cycle', 'columns': ['process', 'CPU [µs/cycle]'],
                  'rows': [['sim', '800'], ['wbc', '1 000 | x'], ['too', 'many', 'cells']]}}}
    sections = _sections(report.render(results))
    body = sections['ROS graph, real time']
    lines = body.splitlines()
    start = lines.index('Per control cycle:')
    assert lines[start + 2:start + 6] == ['| process | CPU [µs/cycle] |', '|---|---|', '| sim | 800 |',
                                          '| wbc | 1 000 \\| x |']
    assert 'table:' not in body  # not repeated in the notes
    assert '- `ros_loop_cpu_pct`: per_process: sim 40' in body
    assert report.render({'ros_loop_cpu_pct': {**results['ros_loop_cpu_pct'], 'table': 'not a table'}})
