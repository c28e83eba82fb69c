"""Post-hoc analysis of a SAM run (the paper's forward-kinematics post-processing), no rclpy.

From a bag: the measured cable lengths (``/sam/winch/joint_states``, position = l_1..l_3 [m])
go through the rigging FK (``sam_description.Rigging.fk``, vectorised) to the platform
position x_p in frame ``hook``; it is compared with the admittance reference x_p^des
(``/sam/platform/reference``). The system COM in ``hook`` comes from the arm joint states and
the FK platform position through the reduced Pinocchio model (one ``centerOfMass`` call per
arm sample: the COM is nonlinear in q). The platform tilt comes from the IMU orientation
(``/sam/platform/imu``) and, in simulation, from ``/sam/sim/ground_truth``; the EE error from
``/sam/wbc/state``. :func:`compute_metrics` reduces it all to the numbers of ``metrics.json``.

Time axis: seconds since the first sample of the run, from the header stamps when every
analysed topic has them on one clock, else from the bag's receive times (a simulator running in
real time stamps with sim time, the other nodes with the wall clock: those stamps cannot be
compared, the receive times can); ``metrics['time_axis']`` says which.

Real samples only: a metric that combines inputs is computed where all of them have samples, from
the latest of their first samples to the earliest of their last ones (no input is held at its
first or last value), and outside their gaps (none is interpolated across one). ``duration_s``
(``start_s`` .. ``end_s``) is the span where every analysed input has samples, ``spans`` each
metric group's own. Each input's coverage (received / expected samples at its nominal rate) and
gaps are in the metrics; low coverage, gaps and the recorder's loss counts (``Bag.losses``)
become warnings (:func:`quality_warnings`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .layout import TopicLoss
from .reader import Bag
from .errors import BagError, LayoutError, TopicNotFoundError

#: Default topic names (docs/design.md §4).
TOPICS = {
    'winch': '/sam/winch/joint_states',
    'reference': '/sam/platform/reference',
    'arm': '/sam/arm/joint_states',
    'imu': '/sam/platform/imu',
    'wbc': '/sam/wbc/state',
    'ground_truth': '/sam/sim/ground_truth',
}
STAMP = ('header.stamp.sec', 'header.stamp.nanosec')
FIELDS = {
    'winch': ['position'],
    'reference': ['position.x', 'position.y', 'position.z', 'clamped'],
    'arm': ['name', 'position'],
    'imu': ['orientation.x', 'orientation.y', 'orientation.z', 'orientation.w'],
    'wbc': ['ee_pose.position.x', 'ee_pose.position.y', 'ee_pose.position.z',
            'ee_target.position.x', 'ee_target.position.y', 'ee_target.position.z', 'ee_error',
            'com.x', 'com.y', 'com.z'],
    'ground_truth': ['platform_tilt', 'com_offset_hook.x', 'com_offset_hook.y', 'com_offset_hook.z'],
}


class AnalysisError(BagError):
    """The bag's content cannot be analysed (wrong shapes, unusable samples)."""


@dataclass
class Stream:
    """One topic's samples: times [s since the run start] and decoded fields."""

    t: np.ndarray
    fields: dict[str, Any]

    def vec(self, *names: str) -> np.ndarray:
        """Stack scalar fields into (n, len(names)) float."""
        return np.stack([np.asarray(self.fields[n], dtype=float) for n in names], axis=-1)


@dataclass
class RunData:
    """The raw material of one run, decoded from a bag."""

    name: str
    streams: dict[str, Stream]
    t0_ns: int
    time_source: str  #: 'header' or 'log'
    notes: list[str] = field(default_factory=list)
    topics: dict[str, str] = field(default_factory=dict)  #: key ('winch', ...) -> topic name
    losses: dict[str, TopicLoss] = field(default_factory=dict)  #: the recorder's record (empty: none)

    def topic(self, key: str) -> str:
        return self.topics.get(key, TOPICS.get(key, key))


def _stamps(f: dict[str, Any]) -> np.ndarray:
    return np.asarray(f['header.stamp.sec'], dtype=np.int64) * 1_000_000_000 + np.asarray(
        f['header.stamp.nanosec'], dtype=np.int64)


#: Header stamps of two topics are on one clock when their median offsets from the receive times
#: differ by less than this [ns] (latency and stalls are far below; sim time vs wall time is years).
SAME_CLOCK_NS = 1_000_000_000
#: Stamps below this [ns] (~3 years) are simulation time, not the wall clock.
SIM_TIME_MAX_NS = 100_000_000_000_000_000


def _one_header_clock(decoded: dict[str, tuple[np.ndarray, dict[str, Any]]]) -> bool:
    """Whether every topic has header stamps and they are all on one clock (comparable).

    A zero stamp is a missing one, except on simulation time in the first second of a topic: there
    the messages of the first step are stamped t = 0 (and sam-admittance's start reference, sent
    before them, a few ns).
    """
    offsets = []
    for lt, f in decoded.values():
        st = _stamps(f)
        lt = np.asarray(lt, dtype=np.int64)
        stamped = st > 0
        if not stamped.any():
            return False
        if not stamped.all():
            on_sim_time = bool(np.max(st) < SIM_TIME_MAX_NS)
            if not (on_sim_time and np.all(lt[~stamped] - lt.min() < 1_000_000_000)):
                return False
        offsets.append(float(np.median(lt[stamped] - st[stamped])))
    return bool(offsets) and max(offsets) - min(offsets) < SAME_CLOCK_NS


def load_run(bag: Bag, *, topics: dict[str, str] | None = None, time_source: str = 'auto',
             progress: Callable[[int], None] | None = None) -> RunData:
    """Decode the analysed topics of ``bag`` (vectorised where the layout allows).

    Raises:
        TopicNotFoundError: the bag has no winch joint states (nothing to analyse).
    """
    names = dict(TOPICS, **(topics or {}))
    if names['winch'] not in bag.topics:
        raise TopicNotFoundError([names['winch']], sorted(bag.topics))
    present = {k: t for k, t in names.items() if t in bag.topics}
    notes = [f'{names[k]} not in the bag: {k} skipped' for k in names if k not in present]
    usable = {}
    for key, topic in present.items():
        if bag.topics[topic].message_count == 0:
            notes.append(f'{topic} has no messages: {key} skipped')
        else:
            usable[key] = topic
    try:
        cols = bag.read_fields({t: [*STAMP, *FIELDS[k]] for k, t in usable.items()}, progress=progress)
    except LayoutError:
        # one topic of an unexpected type: decode the topics one by one to name it
        cols = {}
        for key, topic in usable.items():
            try:
                cols.update(bag.read_fields({topic: [*STAMP, *FIELDS[key]]}))
            except LayoutError as exc1:
                notes.append(f'{topic} [{bag.topics[topic].msgtype}] cannot be analysed as {key}: {exc1}')
    decoded: dict[str, tuple[np.ndarray, dict[str, Any]]] = {
        key: (cols[topic].log_time, cols[topic].fields) for key, topic in usable.items() if topic in cols}
    if 'winch' not in decoded:
        msg = f'{names["winch"]}: no usable cable lengths ({"; ".join(notes)})'
        raise AnalysisError(msg)
    if time_source == 'auto':
        time_source = 'header' if _one_header_clock(decoded) else 'log'
        if time_source == 'log':
            notes.append('time axis: receive times (the topics\' header stamps are missing or on different '
                         'clocks, e.g. a real-time simulator\'s sim time beside wall-clock nodes)')
    if time_source not in ('header', 'log'):
        msg = f"time source must be 'auto', 'header' or 'log', got {time_source!r}"
        raise AnalysisError(msg)
    abs_t = {k: (_stamps(f) if time_source == 'header' else lt) for k, (lt, f) in decoded.items()}
    t0 = int(min(t[0] if len(t) else 2**62 for t in abs_t.values()))
    streams = {}
    for k, (_lt, f) in decoded.items():
        t = (abs_t[k] - t0) * 1e-9
        order = np.argsort(t, kind='stable')
        if np.any(order != np.arange(len(t))):
            f = {n: (v[order] if isinstance(v, np.ndarray) else [v[i] for i in order]) for n, v in f.items()}
            t = t[order]
        streams[k] = Stream(t, f)
    return RunData(str(bag.path), streams, t0, time_source, notes, {k: usable[k] for k in streams}, bag.losses)


# ====================================================================================== coverage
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
#: A stream with less than this share of its expected samples [%] is warned about.
COVERAGE_WARN_PCT = 99.0
#: Inputs whose first (or last) samples are further apart than this [s] are named in a note.
SPAN_NOTE_S = 0.1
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


# ================================================================================== computations
def interp_rows(t_src: np.ndarray, values: np.ndarray, t_dst: np.ndarray) -> np.ndarray:
    """Linear interpolation of (n, k) samples at times t_dst (held constant outside the range)."""
    v = np.asarray(values, dtype=float)
    if v.ndim == 1:
        return np.interp(t_dst, t_src, v)
    return np.stack([np.interp(t_dst, t_src, v[:, j]) for j in range(v.shape[1])], axis=-1)


def tilt_from_quaternion(q_xyzw: np.ndarray) -> np.ndarray:
    """Angle between the body z axis and the vertical [rad], for (n, 4) quaternions (x, y, z, w)."""
    q = np.asarray(q_xyzw, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    xy = q[..., 0] ** 2 + q[..., 1] ** 2
    zw = q[..., 2] ** 2 + q[..., 3] ** 2
    # body z in the world frame has vertical component 1 - 2(x²+y²) and horizontal norm
    # 2 sqrt((x²+y²)(z²+w²)); atan2 keeps full precision near 0, where arccos would not
    return np.arctan2(2.0 * np.sqrt(xy * zw), 1.0 - 2.0 * xy)


def rms(x: np.ndarray, axis: int | None = None) -> np.ndarray | float:
    x = np.asarray(x, dtype=float)
    return np.sqrt(np.mean(x * x, axis=axis))


def system_com(model: Any, x_p: np.ndarray, q_arm: np.ndarray,
               progress: Callable[[int], None] | None = None) -> np.ndarray:
    """System COM in ``hook`` [m], (n, 3), for platform positions (n, 3) [m] and arm angles (n, 7) [rad].

    Args:
        model: a ``sam_description.model.SamModel`` of the reduced model (gamma = [x_p, q]).
    """
    import pinocchio as pin

    n = len(x_p)
    q = np.zeros((n, model.model.nq))
    q[:, model.platform_idx] = x_p
    q[:, model.arm_idx] = q_arm
    out = np.empty((n, 3))
    m, d = model.model, model.model.createData()
    com = pin.centerOfMass
    step = 20000
    for a in range(0, n, step):
        for i in range(a, min(a + step, n)):
            out[i] = com(m, d, q[i], False)
        if progress:
            progress(min(step, n - a))
    return out


def arm_positions(stream: Stream, joint_names: tuple[str, ...]) -> np.ndarray:
    """(n, 7) arm angles in the model's joint order, using the message's joint names when given."""
    pos = np.asarray(stream.fields['position'], dtype=float)
    names = stream.fields['name']
    first = tuple(names[0]) if len(names) else ()
    if pos.ndim != 2:
        msg = '/sam/arm/joint_states: the number of joints changes between messages'
        raise AnalysisError(msg)
    if first:
        if len(set(names)) > 1:
            msg = '/sam/arm/joint_states: the joint names change between messages'
            raise AnalysisError(msg)
        missing = [j for j in joint_names if j not in first]
        if missing:
            msg = f'/sam/arm/joint_states lacks joints {missing} (has {list(first)})'
            raise AnalysisError(msg)
        return pos[:, [first.index(j) for j in joint_names]]
    if pos.shape[1] != len(joint_names):
        msg = f'/sam/arm/joint_states has {pos.shape[1]} unnamed positions, expected {len(joint_names)}'
        raise AnalysisError(msg)
    return pos


@dataclass
class RunAnalysis:
    """Everything plotted and reduced to metrics, for one run."""

    label: str
    data: RunData
    t_platform: np.ndarray  #: (n,) [s]
    x_p: np.ndarray  #: (n, 3) platform position from FK of the measured lengths, in hook [m]
    displacement: np.ndarray  #: (n, 3) x_p - x_p[0] [m]
    #: (n, 3) admittance reference at t_platform [m]; NaN outside its span and inside its gaps
    x_ref: np.ndarray | None = None
    t_com: np.ndarray | None = None  #: the arm sample times the cable lengths cover (span, no gap) [s]
    com: np.ndarray | None = None  #: (k, 3) system COM in hook [m] (x, y: offset from the vertical through A)
    t_imu: np.ndarray | None = None
    tilt_imu: np.ndarray | None = None  #: [rad]
    t_gt: np.ndarray | None = None
    tilt_gt: np.ndarray | None = None  #: [rad]
    com_gt: np.ndarray | None = None  #: (j, 3) true COM relative to A (ground truth) [m]
    t_ee: np.ndarray | None = None
    ee_pos: np.ndarray | None = None
    ee_target: np.ndarray | None = None
    ee_error: np.ndarray | None = None  #: (m, 6) [m, rad]
    metrics: dict[str, Any] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)  #: see :func:`quality_warnings`


def analyse(data: RunData, *, rigging: Any = None, model: Any = None, label: str = '',
            progress: Callable[[int], None] | None = None, steady_s: float | None = None) -> RunAnalysis:
    """Run the FK, COM, tilt and EE computations on decoded run data (``steady_s``: see
    :func:`compute_metrics`)."""
    from sam_description.model import load_reduced_model

    from sam_description import Rigging

    rig = rigging if rigging is not None else Rigging.from_config()
    s = data.streams
    lengths = np.asarray(s['winch'].fields['position'], dtype=float)
    if lengths.ndim != 2 or lengths.shape[1] != 3:
        msg = f'/sam/winch/joint_states position must hold 3 cable lengths, got shape {lengths.shape[1:]}'
        raise AnalysisError(msg)
    t_p = s['winch'].t
    good = np.isfinite(lengths).all(axis=1)
    if not good.all():
        data.notes.append(f'{int((~good).sum())} winch samples with NaN/Inf lengths dropped')
        lengths, t_p = lengths[good], t_p[good]
    if not len(lengths):
        msg = 'no finite cable length sample'
        raise AnalysisError(msg)
    x_p = rig.fk(lengths)
    res = RunAnalysis(label or data.name, data, t_p, x_p, x_p - x_p[0])
    # metrics that combine inputs use the times where all have samples: no input held constant
    # before its first or after its last sample, none interpolated across one of its gaps
    if 'reference' in s:
        r = s['reference']
        inside = covered(r.t, t_p)
        if inside.any():
            res.x_ref = interp_rows(r.t, r.vec('position.x', 'position.y', 'position.z'), t_p)
            res.x_ref[~inside] = np.nan
        else:
            data.notes.append(f'{data.topic("reference")} and {data.topic("winch")} do not overlap in time: '
                              'platform tracking skipped')
    if 'arm' in s:
        mdl = model if model is not None else load_reduced_model()
        q = arm_positions(s['arm'], tuple(mdl.config.arm.joint_names))
        inside = covered(t_p, s['arm'].t)
        if inside.any():
            res.t_com = s['arm'].t[inside]
            res.com = system_com(mdl, interp_rows(t_p, x_p, res.t_com), q[inside], progress=progress)
        else:
            data.notes.append(f'{data.topic("arm")} and {data.topic("winch")} do not overlap in time: COM skipped')
    if 'imu' in s:
        res.t_imu = s['imu'].t
        res.tilt_imu = tilt_from_quaternion(s['imu'].vec('orientation.x', 'orientation.y', 'orientation.z',
                                                         'orientation.w'))
    if 'ground_truth' in s:
        g = s['ground_truth']
        res.t_gt, res.tilt_gt = g.t, np.asarray(g.fields['platform_tilt'], dtype=float)
        res.com_gt = g.vec('com_offset_hook.x', 'com_offset_hook.y', 'com_offset_hook.z')
    if 'wbc' in s:
        w = s['wbc']
        res.t_ee = w.t
        res.ee_pos = w.vec('ee_pose.position.x', 'ee_pose.position.y', 'ee_pose.position.z')
        res.ee_target = w.vec('ee_target.position.x', 'ee_target.position.y', 'ee_target.position.z')
        res.ee_error = np.asarray(w.fields['ee_error'], dtype=float).reshape(len(w.t), 6)
    res.metrics = compute_metrics(res, steady_s=steady_s)
    data.notes.extend(span_notes(res))
    res.warnings = quality_warnings(res.metrics)
    data.notes.extend(loss_notes(res.metrics))
    return res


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


def compute_metrics(r: RunAnalysis, *, steady_s: float | None = None) -> dict[str, Any]:
    """The numbers of ``metrics.json`` (SI units; keys of :data:`METRICS`, absent when the topic is),
    with the time axis, each metric group's span, and each input's coverage, gaps and losses.

    Times are seconds on the run's time axis (``time_axis``: ``'header_stamp'`` or ``'log_time'``)
    from its origin ``time_origin_ns`` (the earliest first sample of the analysed inputs).
    ``start_s`` .. ``end_s`` (``duration_s``) is where every analysed input has samples; a metric
    group's own span, from the latest first sample of its inputs to the earliest last one, is in
    ``spans``. Per input topic: ``coverage_pct`` (received / expected samples over the stream's
    span, at its nominal rate), ``gaps`` (intervals longer than ``GAP_INTERVALS`` nominal
    intervals and ``GAP_MIN_S``) and ``streams`` (samples, span, rate); ``losses`` repeats the
    recorder's loss record when the bag has one.

    Δx_com, Δy_com are the horizontal COM coordinates in ``hook``: the offset from the vertical
    through the suspension point A, which the COM task drives to zero. With ``steady_s``, the
    ``steady_*`` keys repeat the COM and tilt maxima over the last ``steady_s`` seconds of
    ``start_s`` .. ``end_s`` (the steady state after a motion; the whole-run maxima include the
    COM task's lag behind it).
    """
    d = r.data
    m: dict[str, Any] = {}
    inputs = {'winch': r.t_platform, **{k: st.t for k, st in d.streams.items() if k != 'winch' and len(st.t)}}
    start = max(float(t[0]) for t in inputs.values())
    end = min(float(t[-1]) for t in inputs.values())
    m['duration_s'] = _s(max(0.0, end - start))
    m['start_s'], m['end_s'] = _s(start), _s(end)
    m['time_axis'] = 'header_stamp' if d.time_source == 'header' else 'log_time'
    m['time_origin_ns'] = int(d.t0_ns)
    m['platform_samples'] = float(len(r.t_platform))
    for j, ax in enumerate('xyz'):
        m[f'platform_displacement_max_{ax}_m'] = float(np.max(np.abs(r.displacement[:, j])))
    t_track = None
    if r.x_ref is not None:
        ok = np.isfinite(r.x_ref).all(axis=1)
        t_track = r.t_platform[ok]
        e = np.linalg.norm(r.x_p[ok] - r.x_ref[ok], axis=1)
        m['platform_tracking_rmse_m'] = float(rms(e))
        m['platform_tracking_max_m'] = float(np.max(e))
    if r.com is not None:
        dx, dy = r.com[:, 0], r.com[:, 1]
        m['com_dx_max_abs_m'] = float(np.max(np.abs(dx)))
        m['com_dy_max_abs_m'] = float(np.max(np.abs(dy)))
        m['com_dx_rmse_m'] = float(rms(dx))
        m['com_dy_rmse_m'] = float(rms(dy))
        m['com_horizontal_rmse_m'] = float(rms(np.hypot(dx, dy)))
    if r.tilt_imu is not None:
        m['tilt_imu_max_rad'] = float(np.max(r.tilt_imu))
        m['tilt_imu_rmse_rad'] = float(rms(r.tilt_imu))
    if r.tilt_gt is not None:
        m['tilt_gt_max_rad'] = float(np.max(np.abs(r.tilt_gt)))
        m['tilt_gt_rmse_rad'] = float(rms(r.tilt_gt))
        m['com_gt_horizontal_max_m'] = float(np.max(np.hypot(r.com_gt[:, 0], r.com_gt[:, 1])))
    if r.ee_error is not None:
        ep = np.linalg.norm(r.ee_error[:, :3], axis=1)
        eo = np.linalg.norm(r.ee_error[:, 3:], axis=1)
        m['ee_position_error_max_m'] = float(np.max(ep))
        m['ee_position_error_rmse_m'] = float(rms(ep))
        m['ee_orientation_error_max_rad'] = float(np.max(eo))
        m['ee_orientation_error_rmse_rad'] = float(rms(eo))
    if steady_s is not None:
        if not steady_s > 0:
            msg = f'steady-state window must be > 0 s, got {steady_s}'
            raise AnalysisError(msg)
        t_from = end - steady_s
        m['steady_window_s'] = float(steady_s)
        m['steady_from_s'] = _s(t_from)
        for key, t, v in (('com_dx_max_abs_m', r.t_com, None if r.com is None else r.com[:, 0]),
                          ('com_dy_max_abs_m', r.t_com, None if r.com is None else r.com[:, 1]),
                          ('tilt_imu_max_rad', r.t_imu, r.tilt_imu), ('tilt_gt_max_rad', r.t_gt, r.tilt_gt)):
            if v is not None:
                sel = (t >= t_from) & (t <= end)
                if sel.any():
                    m[f'steady_{key}'] = float(np.max(np.abs(v[sel])))
    spans = {}
    for group, t, keys in (('platform', r.t_platform, ('winch',)), ('tracking', t_track, ('winch', 'reference')),
                           ('com', r.t_com, ('winch', 'arm')), ('tilt_imu', r.t_imu, ('imu',)),
                           ('ground_truth', r.t_gt, ('ground_truth',)), ('ee', r.t_ee, ('wbc',))):
        if t is not None and len(t):
            spans[group] = {'start_s': _s(t[0]), 'end_s': _s(t[-1]), 'duration_s': _s(t[-1] - t[0]),
                            'samples': len(t), 'inputs': [d.topic(k) for k in keys]}
    m['spans'] = spans
    cov = {d.topic(k): dict(stream_coverage(st.t), input=k) for k, st in d.streams.items()}
    m['coverage_pct'] = {t: c['coverage_pct'] for t, c in cov.items()}
    m['gaps'] = {t: c.pop('gaps') for t, c in cov.items()}
    m['streams'] = {t: {k: c[k] for k in ('input', 'samples', 'first_s', 'last_s', 'rate_hz', 'expected_samples')}
                    for t, c in cov.items()}
    if d.losses:
        m['losses'] = {t: {'lost': v.lost, 'dds_lost': v.dds_lost, 'counted': v.counted, 'analysed': t in cov}
                       for t, v in sorted(d.losses.items())}
    return m


def _s(x: float) -> float:
    """A time [s] rounded to the nanosecond (the resolution of the stamps)."""
    return round(float(x), 9)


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
