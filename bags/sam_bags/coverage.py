"""Coverage of a run's input streams: each one's nominal sampling interval, its gaps, and the samples
another stream's span covers."""

from __future__ import annotations

from typing import Any

import numpy as np

#: A stream's nominal interval is the median interval, taken over k consecutive intervals (then
#: divided by k) for the first k of RATE_WINDOWS at which those spans are regular (interquartile
#: range within RATE_REGULAR of the median). k = 1 (the plain median interval) for a regular
#: stream, also with missing samples; a larger k where single intervals follow a pattern (a 200 Hz
#: stream on a 2 ms simulator step alternates 4 and 6 ms) or jitter (receive times).
RATE_WINDOWS = (1, 2, 3, 4, 6, 8, 12, 16, 24, 32, 48)
RATE_REGULAR = 0.01
#: A gap: an interval longer than GAP_INTERVALS nominal intervals and than GAP_MIN_S [s].
GAP_INTERVALS = 5
GAP_MIN_S = 0.05
#: At most this many gaps per stream are listed in the metrics.
GAPS_LISTED = 20


def nominal_interval(t: np.ndarray) -> float | None:
    """The stream's nominal sampling interval [s] (see :data:`RATE_WINDOWS`); None below 3 samples."""
    t = np.asarray(t, dtype=float)
    n = len(t)
    if n < 3:
        return None
    dt = 0.0
    for k in RATE_WINDOWS:
        if k > 1 and (n - 1) // k < 4:
            break
        q1, dt, q3 = np.percentile((t[k:] - t[:-k]) / k, [25, 50, 75])
        if dt > 0 and q3 - q1 <= RATE_REGULAR * dt:
            break
    return float(dt) if dt > 0 else None


def gap_threshold(dt: float) -> float:
    """The shortest interval [s] that is a gap, for a stream of nominal interval ``dt`` [s]."""
    return max(GAP_INTERVALS * dt, GAP_MIN_S)


def covered(t_src: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Whether each time of ``t`` lies within the samples ``t_src`` [s] (sorted): inside their span
    and not strictly inside one of their gaps (where interpolating them would invent data)."""
    t_src, t = np.asarray(t_src, dtype=float), np.asarray(t, dtype=float)
    ok = (t >= t_src[0]) & (t <= t_src[-1])
    dt = nominal_interval(t_src)
    if dt is not None:
        big = np.flatnonzero(np.diff(t_src) > gap_threshold(dt))
        if len(big):
            i = np.clip(np.searchsorted(t_src, t, side='right') - 1, 0, len(t_src) - 1)
            ok &= ~np.isin(i, big) | (t == t_src[i])
    return ok


def stream_coverage(t: np.ndarray) -> dict[str, Any]:
    """Samples, span, nominal rate, expected samples, coverage [%] and gaps of one stream's times [s].

    Expected samples = span / nominal interval + 1 (both ends are samples); coverage = received /
    expected (above 100 % when a stream has more samples than its rate explains, e.g. repeats).
    ``rate_hz``, ``expected_samples`` and ``coverage_pct`` are None when the rate cannot be told.
    """
    t = np.asarray(t, dtype=float)
    n = len(t)
    out: dict[str, Any] = {'samples': n, 'first_s': float(t[0]) if n else None, 'last_s': float(t[-1]) if n else None,
                           'rate_hz': None, 'expected_samples': None, 'coverage_pct': None,
                           'gaps': {'count': 0, 'total_s': 0.0, 'longest_s': 0.0, 'longest_from_s': None,
                                    'threshold_s': None, 'intervals': []}}
    dt = nominal_interval(t)
    if dt is None:
        return out
    expected = round((t[-1] - t[0]) / dt) + 1
    threshold = gap_threshold(dt)
    d = np.diff(t)
    big = np.flatnonzero(d > threshold)
    out.update(rate_hz=1.0 / dt, expected_samples=int(expected), coverage_pct=100.0 * n / expected)
    longest = int(big[np.argmax(d[big])]) if len(big) else None
    out['gaps'] = {'count': len(big), 'total_s': float(d[big].sum()),
                   'longest_s': 0.0 if longest is None else float(d[longest]),
                   'longest_from_s': None if longest is None else float(t[longest]), 'threshold_s': threshold,
                   'intervals': [[float(t[i]), float(t[i + 1])] for i in big[:GAPS_LISTED]]}
    return out
