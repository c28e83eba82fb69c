"""Post-hoc analysis of a SAM run (the paper's forward-kinematics post-processing), no rclpy.

From a bag: the measured cable lengths (``/sam/winch/joint_states``, position = l_1..l_3 [m])
go through the rigging FK (``sam_description.Rigging.fk``, vectorised) to the platform
position x_p in frame ``hook``; it is compared with the admittance reference x_p^des
(``/sam/platform/reference``). The system COM in ``hook`` comes from the arm joint states and
the FK platform position through the reduced Pinocchio model (one ``centerOfMass`` call per
arm sample: the COM is nonlinear in q). The platform tilt comes from the IMU orientation
(``/sam/platform/imu``) and, in simulation, from ``/sam/sim/ground_truth``; the EE error from
``/sam/wbc/state``. :func:`compute_metrics` reduces it all to the numbers of ``metrics.json``.

Real samples only: a metric that combines inputs is computed where all of them have samples, from
the latest of their first samples to the earliest of their last ones (no input is held at its
first or last value), and outside their gaps (none is interpolated across one). ``duration_s``
(``start_s`` .. ``end_s``) is the span where every analysed input has samples, ``spans`` each
metric group's own. Each input's coverage (received / expected samples at its nominal rate) and
gaps are in the metrics; low coverage, gaps and the recorder's loss counts (``Bag.losses``)
become warnings (:func:`.report.quality_warnings`).

The inputs are loaded by :mod:`.run_data`, their coverage is :mod:`.coverage`'s, the text
:mod:`.report`'s.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .coverage import covered, stream_coverage
from .report import loss_notes, quality_warnings, span_notes
from .run_data import AnalysisError, RunData, Stream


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


def compute_metrics(r: RunAnalysis, *, steady_s: float | None = None) -> dict[str, Any]:
    """The numbers of ``metrics.json`` (SI units; keys of :data:`.report.METRICS`, absent when the topic is),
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
