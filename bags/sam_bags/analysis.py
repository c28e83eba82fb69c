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
compared, the receive times can).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .bag import Bag
from .errors import BagError, LayoutError, TopicNotFoundError

#: Default topic names (DESIGN §4).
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
    return RunData(str(bag.path), streams, t0, time_source, notes)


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
    x_ref: np.ndarray | None = None  #: (n, 3) admittance reference at t_platform [m]
    t_com: np.ndarray | None = None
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
    metrics: dict[str, float] = field(default_factory=dict)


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
    if 'reference' in s:
        r = s['reference']
        res.x_ref = interp_rows(r.t, r.vec('position.x', 'position.y', 'position.z'), t_p)
    if 'arm' in s:
        mdl = model if model is not None else load_reduced_model()
        q = arm_positions(s['arm'], tuple(mdl.config.arm.joint_names))
        res.t_com = s['arm'].t
        res.com = system_com(mdl, interp_rows(t_p, x_p, res.t_com), q, progress=progress)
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
    return res


#: metrics.json keys in table order: key -> (label, unit shown, scale from SI to the unit shown).
METRICS: dict[str, tuple[str, str, float]] = {
    'duration_s': ('duration', 's', 1.0),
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


def compute_metrics(r: RunAnalysis, *, steady_s: float | None = None) -> dict[str, float]:
    """The numbers of ``metrics.json`` (SI units; keys of :data:`METRICS`, absent when the topic is).

    Δx_com, Δy_com are the horizontal COM coordinates in ``hook``: the offset from the vertical
    through the suspension point A, which the COM task drives to zero. With ``steady_s``, the
    ``steady_*`` keys repeat the COM and tilt maxima over the run's last ``steady_s`` seconds
    (the steady state after a motion; the whole-run maxima include the COM task's lag behind it).
    """
    m: dict[str, float] = {}
    ts = [t for t in (r.t_platform, r.t_com, r.t_imu, r.t_gt, r.t_ee) if t is not None and len(t)]
    m['duration_s'] = float(max(t[-1] for t in ts) - min(t[0] for t in ts))
    m['platform_samples'] = float(len(r.t_platform))
    for j, ax in enumerate('xyz'):
        m[f'platform_displacement_max_{ax}_m'] = float(np.max(np.abs(r.displacement[:, j])))
    if r.x_ref is not None:
        e = np.linalg.norm(r.x_p - r.x_ref, axis=1)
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
        t_from = max(t[-1] for t in ts) - steady_s
        m['steady_window_s'] = float(steady_s)
        for key, t, v in (('com_dx_max_abs_m', r.t_com, None if r.com is None else r.com[:, 0]),
                          ('com_dy_max_abs_m', r.t_com, None if r.com is None else r.com[:, 1]),
                          ('tilt_imu_max_rad', r.t_imu, r.tilt_imu), ('tilt_gt_max_rad', r.t_gt, r.tilt_gt)):
            if v is not None and np.any(t >= t_from):
                m[f'steady_{key}'] = float(np.max(np.abs(v[t >= t_from])))
    return m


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
