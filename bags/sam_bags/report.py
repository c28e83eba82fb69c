"""The text of an analysis: the metrics table, the coverage lines, the quality warnings and the notes
(what ``sam-analyze`` prints)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from .analysis import RunAnalysis

#: A stream with less than this share of its expected samples [%] is warned about.
COVERAGE_WARN_PCT = 99.0
#: Inputs whose first (or last) samples are further apart than this [s] are named in a note.
SPAN_NOTE_S = 0.1

#: metrics.json keys in table order: key -> (label, unit shown, scale from SI to the unit shown).
METRICS: dict[str, tuple[str, str, float]] = {
    'duration_s': ('duration (every input has samples)', 's', 1.0),
    'start_s': ('  from (latest first sample)', 's', 1.0),
    'end_s': ('  to (earliest last sample)', 's', 1.0),
    'platform_samples': ('cable-length samples', '', 1.0),
    'platform_displacement_max_x_m': ('platform |Δx| max (FK)', 'mm', 1e3),
    'platform_displacement_max_y_m': ('platform |Δy| max (FK)', 'mm', 1e3),
    'platform_displacement_max_z_m': ('platform |Δz| max (FK)', 'mm', 1e3),
    'platform_tracking_rmse_m': ('platform tracking RMSE |x_p - x_p^des|', 'mm', 1e3),
    'platform_tracking_max_m': ('platform tracking max |x_p - x_p^des|', 'mm', 1e3),
    'com_dx_max_abs_m': ('COM max |Δx_com|', 'mm', 1e3),
    'com_dy_max_abs_m': ('COM max |Δy_com|', 'mm', 1e3),
    'com_dx_rmse_m': ('COM RMSE Δx_com', 'mm', 1e3),
    'com_dy_rmse_m': ('COM RMSE Δy_com', 'mm', 1e3),
    'com_horizontal_rmse_m': ('COM RMSE horizontal offset', 'mm', 1e3),
    'tilt_imu_max_rad': ('tilt max (IMU)', 'deg', 180 / np.pi),
    'tilt_imu_rmse_rad': ('tilt RMSE (IMU)', 'deg', 180 / np.pi),
    'tilt_gt_max_rad': ('tilt max (ground truth)', 'deg', 180 / np.pi),
    'tilt_gt_rmse_rad': ('tilt RMSE (ground truth)', 'deg', 180 / np.pi),
    'com_gt_horizontal_max_m': ('COM horizontal offset max (ground truth)', 'mm', 1e3),
    'ee_position_error_max_m': ('EE position error max', 'mm', 1e3),
    'ee_position_error_rmse_m': ('EE position error RMSE', 'mm', 1e3),
    'ee_orientation_error_max_rad': ('EE orientation error max', 'deg', 180 / np.pi),
    'ee_orientation_error_rmse_rad': ('EE orientation error RMSE', 'deg', 180 / np.pi),
    'steady_window_s': ('steady state: the last', 's', 1.0),
    'steady_com_dx_max_abs_m': ('steady state: COM max |Δx_com|', 'mm', 1e3),
    'steady_com_dy_max_abs_m': ('steady state: COM max |Δy_com|', 'mm', 1e3),
    'steady_tilt_imu_max_rad': ('steady state: tilt max (IMU)', 'deg', 180 / np.pi),
    'steady_tilt_gt_max_rad': ('steady state: tilt max (ground truth)', 'deg', 180 / np.pi),
}


def span_notes(r: RunAnalysis) -> list[str]:
    """Notes naming the inputs whose late start (or early end) sets where the metrics begin (end)."""
    m = r.metrics
    streams = m.get('streams', {})
    if not streams:
        return []
    firsts = {t: s['first_s'] for t, s in streams.items() if s['first_s'] is not None}
    lasts = {t: s['last_s'] for t, s in streams.items() if s['last_s'] is not None}
    notes = []
    if firsts and max(firsts.values()) - min(firsts.values()) > SPAN_NOTE_S:
        late = max(firsts, key=firsts.__getitem__)
        notes.append(f'{late} starts {firsts[late] - min(firsts.values()):.3f} s after the first input: the metrics '
                     f'combining it start at t = {firsts[late]:.3f} s (its first sample)')
    if lasts and max(lasts.values()) - min(lasts.values()) > SPAN_NOTE_S:
        early = min(lasts, key=lasts.__getitem__)
        notes.append(f'{early} ends {max(lasts.values()) - lasts[early]:.3f} s before the last input: the metrics '
                     f'combining it end at t = {lasts[early]:.3f} s (its last sample)')
    if m.get('end_s', 0.0) < m.get('start_s', 0.0):
        notes.append('the inputs have no common span (one ends before another starts): duration_s is 0')
    return notes


def _loss_text(loss: dict[str, Any]) -> str:
    parts = []
    if loss['lost'] > 0:
        parts.append(f'{loss["lost"]} message(s) missing from the publisher\'s sequence numbers')
    if not loss['counted']:
        parts.append('sequence-number gaps not countable (several publishers)')
    if loss['dds_lost'] > 0:
        parts.append(f'{loss["dds_lost"]} reported lost by DDS')
    return ', '.join(parts)


def quality_warnings(m: dict[str, Any]) -> list[str]:
    """One line per analysed input with coverage below :data:`COVERAGE_WARN_PCT` or gaps, and per
    topic the recorder's loss record (``metrics['losses']``) says lost messages on."""
    out = []
    for topic, s in m.get('streams', {}).items():
        cov, g = m['coverage_pct'].get(topic), m['gaps'].get(topic, {})
        if cov is None or (cov >= COVERAGE_WARN_PCT and not g.get('count')):
            continue
        text = (f'{topic}: coverage {cov:.1f} % ({s["samples"]} of {s["expected_samples"]} expected samples at '
                f'{s["rate_hz"]:.4g} Hz over {s["first_s"]:.3f}..{s["last_s"]:.3f} s)')
        if g.get('count'):
            text += (f', {g["count"]} gap(s) longer than {1e3 * g["threshold_s"]:.0f} ms, {g["total_s"]:.3f} s in '
                     f'all (longest {g["longest_s"]:.3f} s, from t = {g["longest_from_s"]:.3f} s)')
        else:
            text += f', no gap longer than {1e3 * g["threshold_s"]:.0f} ms (scattered missing samples)'
        out.append(text)
    for topic, loss in m.get('losses', {}).items():
        if loss['lost'] > 0 or loss['dds_lost'] > 0:
            where = 'an analysed input' if loss['analysed'] else 'not analysed'
            out.append(f'{topic} ({where}): the recorder lost messages: {_loss_text(loss)}')
    return out


def loss_notes(m: dict[str, Any]) -> list[str]:
    """Topics whose losses the recorder could not count and that DDS reports none lost on."""
    return [f'{topic}: lost messages not countable (several publishers); DDS reported none lost'
            for topic, loss in m.get('losses', {}).items()
            if not loss['counted'] and not (loss['lost'] > 0 or loss['dds_lost'] > 0)]


def format_coverage(runs: list[RunAnalysis]) -> str:
    """The time axis and one coverage line per analysed input of each run."""
    axis = {'header_stamp': 'header stamps (every input stamped, one clock)',
            'log_time': 'receive (log) times'}
    lines = []
    for r in runs:
        m = r.metrics
        lines.append(f'{r.label}: time axis {m["time_axis"]}: {axis[m["time_axis"]]}; metrics from '
                     f'{m["start_s"]:.3f} to {m["end_s"]:.3f} s')
    w = max((len(t) for r in runs for t in r.metrics['streams']), default=0)
    wl = max(len(r.label) for r in runs) + 1
    lines.append('coverage (received / expected samples over each input\'s span, at its nominal rate):')
    for r in runs:
        m = r.metrics
        for topic, s in m['streams'].items():
            cov, g = m['coverage_pct'][topic], m['gaps'][topic]
            head = f'  {r.label + ":":<{wl}} {topic:<{w}}' if len(runs) > 1 else f'  {topic:<{w}}'
            if cov is None:
                lines.append(f'{head}  {s["samples"]} sample(s): too few to tell a rate')
                continue
            gaps = ('no gaps' if not g['count'] else
                    f'{g["count"]} gap(s) > {1e3 * g["threshold_s"]:.0f} ms, {g["total_s"]:.3f} s')
            lines.append(f'{head}  {cov:7.2f} %  {s["samples"]:>7} / {s["expected_samples"]:<7} at '
                         f'{s["rate_hz"]:7.4g} Hz, {s["first_s"]:.3f}..{s["last_s"]:.3f} s, {gaps}')
    return '\n'.join(lines)


def format_table(runs: list[RunAnalysis]) -> str:
    """The metrics of one or more runs side by side, in display units."""
    labels = [r.label for r in runs]
    w0 = max(len(v[0]) + len(v[1]) + 3 for v in METRICS.values())
    wc = max(12, *(len(lab) for lab in labels))
    lines = [f'{"metric":<{w0}}' + ''.join(f'  {lab:>{wc}}' for lab in labels), '-' * (w0 + (wc + 2) * len(runs))]
    for key, (name, unit, scale) in METRICS.items():
        vals = [r.metrics.get(key) for r in runs]
        if all(v is None for v in vals):
            continue
        head = f'{name} [{unit}]' if unit else name
        digits = 0 if key == 'platform_samples' else 3
        cells = ''.join(f'  {"—" if v is None else f"{v * scale:.{digits}f}":>{wc}}' for v in vals)
        lines.append(f'{head:<{w0}}{cells}')
    return '\n'.join(lines)
