"""A picture of the live Foxglove view, drawn headlessly from a bag: ``python -m sam_viz.render BAG``.

It reads the measured state at one moment of a recorded run and draws what ``sam-foxglove``'s
3D panel shows at that state, with the same code: the platform position from
:meth:`sam_viz.frames.Frames.platform_position` (rigging FK of the cable lengths), its tilt
about the hook from :func:`sam_viz.frames.tilt_angles` of the IMU, the cables and the COM from
:class:`sam_viz.foxglove_scene.SceneModel` (``cables``, ``com``: sam-analyze's system COM), the
COM offset and tilt numbers from ``com_document`` and ``tilt_document``, the arm's link origins
from :meth:`sam_viz.frames.Frames.placements` (the placements ``tf`` carries). Plain Python and
matplotlib (Agg backend), no ROS and no display.

Inputs (sam_bags' reader):

- ``/sam/winch/joint_states`` (required): the three cable lengths [m];
- ``/sam/arm/joint_states`` (required): the arm joints, by name;
- ``/sam/platform/imu`` (optional): the platform's tilt; without it the platform is drawn level,
  as the live view does without an IMU.

The state at time t is, per topic, its newest sample received at or before t (the bag's receive
times): what the live view holds at that moment. A sample the live view rejects (a NaN or an Inf
in the cable lengths or the arm joints, cable lengths with no platform position, an IMU
orientation that is no finite unit quaternion) is skipped the same way: the newest good sample
before it is drawn, and a note says so. No good sample at or before t is an error.

The picture (frame ``hook``: the hook A at the origin, z up, gravity aligned): the hook and the
chain above it, the hook vertical down to the ground plane, the three cables from A to the
platform's attachment points, the platform's attachment triangle, the arm as the chain of its
frames' origins (arm_base, lwr_link_1..7, ee), the system COM (red) with its vertical, its ground
projection and the live view's label; on the right, over the whole bag, the COM's horizontal
offset from the hook vertical [mm], the platform tilt [deg] and the COM's ground track seen from
above [mm], the drawn moment marked.

Options:

- ``--at SECONDS``: the moment, seconds from the bag's start (its first receive time, as
  sam-replay's ``--start-offset``); a time outside the bag is an error. ``--at middle`` (the
  default) is the middle of the bag: a moment of the run itself, away from its first moments,
  in which a simulated run's arm and controller settle. ``--at max-com`` is the moment of the largest
  horizontal COM offset of the bag (the arm sample, with the cable lengths held at its time, whose
  COM is farthest from the hook vertical), start included.
- ``--out PNG``: the picture, 1200 x 750 px (default ``docs/images/live_view.png``, from the working
  directory; its folder is made).
- ``--ground-depth M``: depth of the drawn ground plane below A (default 2.5 m, sam-foxglove's
  ``ground_depth_m``).

Prints the moment, the cable lengths, the platform position, the COM offset [mm] and the tilt
[deg] it drew, and the file written; an error is one ``ERROR:`` line on stderr (exit status 1).

Example::

    python -m sam_viz.render out/demo/winches_on --out docs/images/live_view.png
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sam_bags.analysis import arm_positions, system_com, tilt_from_quaternion
from sam_bags.errors import BagError
from sam_bags.reader import Bag
from sam_bags.run_data import TOPICS, Stream
from sam_description import load_config
from sam_node.cli import plain_text

from .foxglove_scene import (
    CABLE_RGBA,
    COM_RGBA,
    HOOK_RGBA,
    SceneModel,
    ViewInputError,
    com_document,
    com_label,
    tilt_document,
)
from .frames import ARM_LINKS, ATTACHMENTS, FrameError, Frames, tilt_angles

WINCH, ARM, IMU = TOPICS['winch'], TOPICS['arm'], TOPICS['imu']
#: the message type each input topic must have
TYPES = {WINCH: 'sensor_msgs/msg/JointState', ARM: 'sensor_msgs/msg/JointState', IMU: 'sensor_msgs/msg/Imu'}
ORIENTATION = ('orientation.x', 'orientation.y', 'orientation.z', 'orientation.w')
STAMP = ('header.stamp.sec', 'header.stamp.nanosec')
#: the picture's size [in] and resolution: FIGSIZE * DPI pixels
FIGSIZE = (12.0, 7.5)
DPI = 100
DEFAULT_OUT = Path('docs/images/live_view.png')
DEFAULT_GROUND_DEPTH = 2.5
#: the arm drawn as the chain of these frames' origins
ARM_CHAIN = ('arm_base', *ARM_LINKS, 'ee')


class RenderError(ValueError):
    """A bag or a time the picture cannot be drawn from (the message says why)."""


# ---------------------------------------------------------------------- the bag's inputs
@dataclass
class Input:
    """One input topic: receive times [s from the bag start], values (n, k), and which samples the
    live view takes (``good``)."""

    topic: str
    t_ns: np.ndarray  #: (n,) int64 receive times [ns from the bag start]
    values: np.ndarray
    good: np.ndarray
    why_bad: str
    stamp_ns: np.ndarray | None = None  #: (n,) int64 header stamps [ns] (the graph's clock)

    @property
    def t(self) -> np.ndarray:
        """(n,) receive times [s from the bag start]."""
        return self.t_ns * 1e-9

    def at(self, t: float, what: str) -> tuple[int, str | None]:
        """The index of the sample drawn at time ``t`` [s] (the newest good one received at or
        before ``t``, to the nanosecond) and a note when the newest one at ``t`` was rejected;
        RenderError without a good one."""
        newest = int(np.searchsorted(self.t_ns, round(t * 1e9), side='right')) - 1
        if newest < 0:
            msg = f'{self.topic}: no {what} at or before t = {t:.3f} s (its first sample is at {self.t[0]:.3f} s)'
            raise RenderError(msg)
        if self.good[newest]:
            return newest, None
        good = np.flatnonzero(self.good[:newest + 1])
        if not len(good):
            msg = (f'{self.topic}: the {what} up to t = {t:.3f} s are all rejected ({self.why_bad}): '
                   'no good sample to draw')
            raise RenderError(msg)
        k = int(good[-1])
        return k, (f'{self.topic}: the sample at {self.t[newest]:.3f} s is rejected ({self.why_bad}); '
                   f'drawn: the last good one, at {self.t[k]:.3f} s (as the live view holds it)')


@dataclass
class BagInputs:
    """The inputs of the picture, read from a bag."""

    path: Path
    duration_s: float
    start_ns: int
    winch: Input
    x_p: np.ndarray  #: (n, 3) rigging FK of the winch samples (NaN where rejected)
    arm: Input
    imu: Input | None
    notes: list[str] = field(default_factory=list)


def _check_topic(bag: Bag, topic: str, required: bool) -> bool:
    info = bag.topics.get(topic)
    if info is None:
        if required:
            msg = (f'{bag.path}: no topic {topic} ({TYPES[topic]}), which the picture needs '
                   f'(the bag has: {", ".join(sorted(bag.topics)) or "no topics"})')
            raise RenderError(msg)
        return False
    if info.msgtype != TYPES[topic]:
        msg = f'{bag.path}: {topic} is {info.msgtype}, expected {TYPES[topic]}'
        raise RenderError(msg)
    if info.message_count == 0:
        if required:
            msg = f'{bag.path}: {topic} has no messages'
            raise RenderError(msg)
        return False
    return True


def read_inputs(path: Path | str, frames: Frames) -> BagInputs:
    """The cable lengths, arm joints and (when recorded) IMU orientations of a bag, with the
    samples the live view would reject marked."""
    bag = Bag.open(path)
    _check_topic(bag, WINCH, True)
    _check_topic(bag, ARM, True)
    has_imu = _check_topic(bag, IMU, False)
    requests = {WINCH: ['position', *STAMP], ARM: ['name', 'position', *STAMP]}
    if has_imu:
        requests[IMU] = [*ORIENTATION, *STAMP]
    cols = bag.read_fields(requests)
    start = bag.start_ns

    def since_start(topic: str) -> np.ndarray:
        return np.asarray(cols[topic].log_time, dtype=np.int64) - start

    def stamps(topic: str) -> np.ndarray:
        f = cols[topic].fields
        return (np.asarray(f[STAMP[0]], dtype=np.int64) * 1_000_000_000
                + np.asarray(f[STAMP[1]], dtype=np.int64))

    lengths = np.asarray(cols[WINCH].fields['position'], dtype=float)
    if lengths.ndim != 2 or lengths.shape[1] != 3:
        msg = f'{WINCH}: position must hold the 3 cable lengths, got shape {lengths.shape[1:]}'
        raise RenderError(msg)
    x_p = np.full_like(lengths, np.nan)
    good_l = np.isfinite(lengths).all(axis=1)
    idx = np.flatnonzero(good_l)
    while len(idx):  # the rigging FK, vectorised; samples whose spheres do not meet are rejected
        try:
            x_p[idx] = frames.rigging.fk(lengths[idx])
            break
        except ValueError as exc:
            bad = np.asarray(getattr(exc, 'indices', ()), dtype=int)
            if not len(bad):
                raise
            good_l[idx[bad]] = False
            idx = np.flatnonzero(good_l)
    winch = Input(WINCH, since_start(WINCH), lengths, good_l, 'a non-finite cable length, or lengths with no platform position',
                  stamps(WINCH))
    arm_t = since_start(ARM)
    q = arm_positions(Stream(arm_t * 1e-9, cols[ARM].fields), tuple(frames.config.arm.joint_names))
    arm = Input(ARM, arm_t, q, np.isfinite(q).all(axis=1), 'a non-finite joint position', stamps(ARM))
    imu = None
    if has_imu:
        o = np.stack([np.asarray(cols[IMU].fields[f], dtype=float) for f in ORIENTATION], axis=-1)
        with np.errstate(invalid='ignore'):
            unit = np.abs(np.linalg.norm(o, axis=1) - 1.0) <= 1e-3
        imu = Input(IMU, since_start(IMU), o, np.isfinite(o).all(axis=1) & unit,
                    'an orientation that is no finite unit quaternion', stamps(IMU))
    notes = [] if has_imu else [f'{IMU} not in the bag: the platform is drawn level']
    return BagInputs(Path(path), bag.duration_s, start, winch, x_p, arm, imu, notes)


# ---------------------------------------------------------------------- over the whole bag
@dataclass
class History:
    """The COM offset and the tilt over the whole bag, as the live view's plots show them."""

    t_com: np.ndarray  #: (k,) the good arm samples after the first good cable lengths [s]
    com: np.ndarray  #: (k, 3) the system COM in ``hook`` [m]
    t_tilt: np.ndarray | None  #: (j,) the good IMU samples [s]
    tilt_deg: np.ndarray | None  #: (j,) angle of the platform's z axis to the vertical [deg]


def history(inputs: BagInputs, scene: SceneModel) -> History:
    """The COM at every good arm sample, with the platform position of the newest good cable
    lengths at its time (the state the picture draws at that time), and the IMU tilt."""
    w, a = inputs.winch, inputs.arm
    t_w = w.t_ns[w.good]
    x_w = inputs.x_p[w.good]
    sel = a.good & (a.t_ns >= (t_w[0] if len(t_w) else np.iinfo(np.int64).max))
    held = np.searchsorted(t_w, a.t_ns[sel], side='right') - 1
    t_a = a.t[sel]
    com = system_com(scene.reduced, x_w[held], a.values[sel]) if len(t_a) else np.zeros((0, 3))
    t_tilt = tilt = None
    if inputs.imu is not None and inputs.imu.good.any():
        t_tilt = inputs.imu.t[inputs.imu.good]
        tilt = np.degrees(tilt_from_quaternion(inputs.imu.values[inputs.imu.good]))
    return History(t_a, com, t_tilt, tilt)


# ---------------------------------------------------------------------- the scene at one time
@dataclass
class Scene:
    """What the picture draws at time ``t``, in ``hook`` [m] unless said."""

    t: float  #: the drawn moment [s from the bag start]
    chosen: str  #: why this moment
    t_winch: float  #: receive time of the cable-length sample drawn [s]
    t_arm: float
    t_imu: float | None
    lengths: np.ndarray  #: (3,) [m]
    q_arm: np.ndarray  #: (7,) [rad]
    orientation: np.ndarray | None  #: (4,) IMU quaternion (x, y, z, w)
    x_p: np.ndarray  #: platform position (Frames.platform_position)
    tilt: tuple[float, float]  #: (roll, pitch) about A [rad] (tilt_angles; zero without an IMU)
    cables: np.ndarray  #: (3, 2, 3) SceneModel.cables: A -> a_i
    com: np.ndarray  #: (3,) SceneModel.com
    com_doc: dict  #: com_document: offset_mm x, y, horizontal
    tilt_doc: dict | None  #: tilt_document: roll_deg, pitch_deg, tilt_deg (None without an IMU)
    points: dict[str, np.ndarray]  #: frame -> its origin in ``hook`` (platform, ARM_CHAIN, ATTACHMENTS)
    label: str  #: the live view's COM label
    notes: list[str] = field(default_factory=list)


def scene_at(inputs: BagInputs, scene: SceneModel, t: float, chosen: str = '') -> Scene:
    """The scene at time ``t`` [s from the bag start], from the newest good sample of each input."""
    if not math.isfinite(t) or t < 0.0 or t > inputs.duration_s:
        msg = f'--at {t:g} s is outside the bag (0 .. {inputs.duration_s:.3f} s from its start)'
        raise RenderError(msg)
    notes = []
    kw, note = inputs.winch.at(t, 'cable lengths')
    notes += [note] if note else []
    ka, note = inputs.arm.at(t, 'arm joint positions')
    notes += [note] if note else []
    orientation = t_imu = None
    tilt = (0.0, 0.0)
    if inputs.imu is not None:
        try:
            ki, note = inputs.imu.at(t, 'IMU orientations')
        except RenderError as exc:
            notes.append(f'{exc}: the platform is drawn level')
        else:
            notes += [note] if note else []
            orientation, t_imu = inputs.imu.values[ki], float(inputs.imu.t[ki])
            tilt = tilt_angles(orientation)
    frames = scene.frames
    lengths, q = inputs.winch.values[kw], inputs.arm.values[ka]
    x_p = frames.platform_position(lengths)
    com = scene.com(x_p, q)
    stamp_ns = inputs.start_ns + round(t * 1e9)
    place = frames.placements(x_p, q, tilt)
    hook = place['hook']
    points = {n: np.asarray(hook.actInv(place[n]).translation) for n in ('platform', *ARM_CHAIN, *ATTACHMENTS)}
    return Scene(t=t, chosen=chosen, t_winch=float(inputs.winch.t[kw]), t_arm=float(inputs.arm.t[ka]), t_imu=t_imu,
                 lengths=lengths, q_arm=q, orientation=orientation, x_p=x_p, tilt=tilt,
                 cables=scene.cables(x_p, tilt), com=com, com_doc=com_document(com, stamp_ns),
                 tilt_doc=None if orientation is None else tilt_document(orientation, tilt, stamp_ns),
                 points=points, label=com_label(com), notes=[*inputs.notes, *notes])


def max_com_time(hist: History) -> float:
    """The moment of the largest horizontal COM offset of the bag (``--at max-com``)."""
    if not len(hist.t_com):
        msg = f'no arm sample after the first good cable lengths: no COM to draw ({ARM}, {WINCH})'
        raise RenderError(msg)
    return float(hist.t_com[int(np.argmax(np.hypot(hist.com[:, 0], hist.com[:, 1])))])


# ---------------------------------------------------------------------- drawing
def draw(s: Scene, hist: History, out: Path, *, ground_depth: float = DEFAULT_GROUND_DEPTH, title: str = '') -> None:
    """Write the picture of scene ``s`` and the bag's ``hist`` to the PNG ``out``."""
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    cable_c, com_c, hook_c = CABLE_RGBA[:3], COM_RGBA[:3], HOOK_RGBA[:3]
    ground = -float(ground_depth)
    fig = plt.figure(figsize=FIGSIZE, dpi=DPI)
    gs = fig.add_gridspec(3, 3, width_ratios=(1.0, 1.0, 0.95), left=0.01, right=0.97, top=0.9, bottom=0.08,
                          wspace=0.25, hspace=0.55)
    ax = fig.add_subplot(gs[:, :2], projection='3d')
    # the hook A and the chain above it; the hook vertical down to the ground
    ax.plot([0, 0], [0, 0], [0, 0.35], color='0.35', lw=3, solid_capstyle='round')
    ax.text(0.03, 0.0, 0.3, 'chain to the crane', color='0.3', fontsize=8)
    ax.scatter([0], [0], [0], color='k', s=60, depthshade=False)
    ax.text(0.04, 0.0, 0.02, 'hook A', color='k', fontsize=9)
    ax.plot([0, 0], [0, 0], [0, ground], color=hook_c, lw=1.2, ls=(0, (6, 3)))
    ax.scatter([0], [0], [ground], color=hook_c, s=60, marker='o', depthshade=False)
    # the cables A -> a_i and the platform's attachment triangle
    for i, c in enumerate(s.cables):
        ax.plot(c[:, 0], c[:, 1], c[:, 2], color=cable_c, lw=2.2, label='cables (rigging FK)' if i == 0 else None)
    tri = s.cables[:, 1]
    ax.add_collection3d(Poly3DCollection([tri], facecolor=(0.55, 0.55, 0.6, 0.45), edgecolor='0.3', lw=1.2))
    ax.scatter(tri[:, 0], tri[:, 1], tri[:, 2], color=cable_c, s=18, depthshade=False)
    # the arm: platform -> arm_base -> lwr_link_1..7 -> ee
    chain = np.array([s.points['platform'], *(s.points[n] for n in ARM_CHAIN)])
    ax.plot(chain[:, 0], chain[:, 1], chain[:, 2], color='0.15', lw=3, marker='o', ms=4,
            label='arm (frame origins, lwr_link_1..7, ee)')
    ee = s.points['ee']
    ax.text(ee[0] + 0.03, ee[1], ee[2], 'ee', fontsize=8)
    # the COM, its vertical, its ground projection and the live view's label
    x, y, z = s.com
    ax.plot([x, x], [y, y], [z, ground], color=com_c, lw=1.0, ls=':')
    ax.scatter([x], [y], [z], color=com_c, s=90, depthshade=False, label='system COM')
    ax.scatter([x], [y], [ground], color=com_c, s=30, depthshade=False)
    ax.text(x + 0.05, y, ground + 0.15, s.label, color=com_c, fontsize=9)
    # the ground plane
    half = 0.7
    ax.add_collection3d(Poly3DCollection([[(-half, -half, ground), (half, -half, ground), (half, half, ground),
                                           (-half, half, ground)]], facecolor=(0.5, 0.5, 0.5, 0.12),
                                         edgecolor=(0.5, 0.5, 0.5, 0.4)))
    ax.set_xlim(-half, half)
    ax.set_ylim(-half, half)
    ax.set_zlim(ground, 0.4)
    ax.set_box_aspect((2 * half, 2 * half, 0.4 - ground))
    ax.set_xticks((-0.5, 0.0, 0.5))
    ax.set_yticks((-0.5, 0.0, 0.5))
    ax.set_zticks(np.arange(0.0, ground - 1e-9, -0.5))
    ax.tick_params(labelsize=8)
    ax.set_xlabel('x [m]', fontsize=8)
    ax.set_ylabel('y [m]', fontsize=8)
    ax.set_zlabel('z [m]', fontsize=8)
    ax.view_init(elev=14, azim=-58)
    ax.legend(loc='upper left', fontsize=8, frameon=False)
    ax.set_title('frame hook (A at the origin, z up)', fontsize=9, loc='left')

    off = np.hypot(hist.com[:, 0], hist.com[:, 1]) * 1e3
    a1 = fig.add_subplot(gs[0, 2])
    a1.plot(hist.t_com, hist.com[:, 0] * 1e3, lw=0.7, color='#1971c2', label='x')
    a1.plot(hist.t_com, hist.com[:, 1] * 1e3, lw=0.7, color='#2f9e44', label='y')
    a1.plot(hist.t_com, off, lw=1.0, color='k', label='horizontal')
    a1.axvline(s.t, color=com_c, lw=1.0)
    a1.plot([s.t], [s.com_doc['offset_mm']['horizontal']], 'o', color=com_c, ms=4)
    a1.set_title('COM offset from the hook vertical [mm]', fontsize=9)
    a1.set_xlabel('t [s]', fontsize=8)
    a1.legend(fontsize=7, ncol=3, frameon=False, loc='best')
    a1.tick_params(labelsize=8)
    a2 = fig.add_subplot(gs[1, 2])
    if hist.t_tilt is not None:
        a2.plot(hist.t_tilt, hist.tilt_deg, lw=0.8, color='#e8590c')
        if s.tilt_doc is not None:
            a2.plot([s.t], [s.tilt_doc['tilt_deg']], 'o', color=com_c, ms=4)
    else:
        a2.text(0.5, 0.5, f'no {IMU}: drawn level', ha='center', va='center', transform=a2.transAxes, fontsize=8)
    a2.axvline(s.t, color=com_c, lw=1.0)
    a2.set_title('platform tilt (IMU) [deg]', fontsize=9)
    a2.set_xlabel('t [s]', fontsize=8)
    a2.tick_params(labelsize=8)
    a3 = fig.add_subplot(gs[2, 2])
    a3.plot(hist.com[:, 0] * 1e3, hist.com[:, 1] * 1e3, lw=0.6, color='0.6', label='over the bag')
    a3.plot([0], [0], '+', color=hook_c, ms=12, mew=2, label='hook vertical')
    a3.plot([x * 1e3], [y * 1e3], 'o', color=com_c, ms=6, label=f't = {s.t:.2f} s')
    a3.set_aspect('equal', adjustable='datalim')
    a3.set_title('COM ground projection, from above [mm]', fontsize=9)
    a3.set_xlabel('x [mm]', fontsize=8)
    a3.set_ylabel('y [mm]', fontsize=8)
    a3.legend(fontsize=7, frameon=False, loc='best')
    a3.tick_params(labelsize=8)
    tilt_txt = ('platform drawn level (no IMU)' if s.tilt_doc is None else
                f'tilt {s.tilt_doc["tilt_deg"]:.2f}°')
    fig.suptitle(f'{title}  t = {s.t:.3f} s ({s.chosen}): COM {s.com_doc["offset_mm"]["horizontal"]:.2f} mm from '
                 f'the hook vertical, {tilt_txt}', fontsize=11, x=0.02, ha='left')
    fig.text(0.02, 0.015, 'python -m sam_viz.render: the live view\'s scene (sam_viz.frames, sam_viz.foxglove_scene) '
             'at the bag\'s measured state', fontsize=7, color='0.4')
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=DPI)
    plt.close(fig)


# ---------------------------------------------------------------------- entry point
@dataclass
class Rendered:
    scene: Scene
    history: History
    out: Path


def render(bag: Path | str, out: Path | str = DEFAULT_OUT, *, at: float | str = 'middle',
           ground_depth: float = DEFAULT_GROUND_DEPTH, model: SceneModel | None = None) -> Rendered:
    """Read ``bag``, compute the scene at ``at`` (seconds from the bag start, ``'middle'`` or
    ``'max-com'``) and write the PNG ``out``."""
    if not (math.isfinite(ground_depth) and ground_depth > 0.0):
        msg = f'--ground-depth {ground_depth:g}: a depth > 0 m expected'
        raise RenderError(msg)
    sm = model if model is not None else SceneModel(load_config())
    inputs = read_inputs(bag, sm.frames)
    hist = history(inputs, sm)
    if at == 'middle':
        at, chosen = inputs.duration_s / 2.0, 'the middle of the bag'
    elif at == 'max-com':
        at, chosen = max_com_time(hist), 'the largest COM offset of the bag'
    elif isinstance(at, str):
        msg = f'--at {at}: seconds from the bag start, middle or max-com expected'
        raise RenderError(msg)
    else:
        chosen = '--at'
    s = scene_at(inputs, sm, float(at), chosen)
    out = Path(out)
    draw(s, hist, out, ground_depth=ground_depth, title=Path(bag).name)
    return Rendered(s, hist, out)


def report(r: Rendered) -> str:
    """What was rendered, as printed."""
    s = r.scene
    o = s.com_doc['offset_mm']
    lines = [f'rendered {s.t:.3f} s from the bag start ({s.chosen})',
             (f'  cable lengths [m]        {s.lengths[0]:.6f} {s.lengths[1]:.6f} {s.lengths[2]:.6f}'
              f'  (received {s.t_winch:.3f} s)'),
             f'  platform x_p in hook [m] {s.x_p[0]:+.6f} {s.x_p[1]:+.6f} {s.x_p[2]:+.6f}',
             f'  arm joints [rad]         {" ".join(f"{v:+.4f}" for v in s.q_arm)}  (received {s.t_arm:.3f} s)',
             f'  COM offset [mm]          x {o["x"]:+.4f}  y {o["y"]:+.4f}  horizontal {o["horizontal"]:.4f}']
    if s.tilt_doc is None:
        lines.append('  platform tilt            none (no IMU sample): drawn level')
    else:
        d = s.tilt_doc
        lines.append(f'  platform tilt [deg]      roll {d["roll_deg"]:+.4f}  pitch {d["pitch_deg"]:+.4f}  '
                     f'tilt {d["tilt_deg"]:.4f}  (received {s.t_imu:.3f} s)')
    lines += [f'  note: {n}' for n in s.notes]
    size = r.out.stat().st_size
    w, h = (round(v * DPI) for v in FIGSIZE)
    lines.append(f'wrote {r.out} ({w} x {h} px, {size / 1024:.0f} kB)')
    return '\n'.join(lines)


def _moment(text: str) -> float | str:
    if text in ('middle', 'max-com'):
        return text
    try:
        return float(text)
    except ValueError:
        msg = f'{text!r}: seconds from the bag start, middle or max-com expected'
        raise argparse.ArgumentTypeError(msg) from None


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog='python -m sam_viz.render', description=plain_text(__doc__),
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('bag', type=Path, help='the bag directory (or .mcap file)')
    ap.add_argument('--at', type=_moment, metavar='SECONDS', default='middle',
                    help='the moment: seconds from the bag start, middle (default) or max-com')
    ap.add_argument('--out', type=Path, default=DEFAULT_OUT, metavar='PNG',
                    help=f'the picture (default {DEFAULT_OUT})')
    ap.add_argument('--ground-depth', type=float, default=DEFAULT_GROUND_DEPTH, metavar='M',
                    help=f'depth of the ground plane below the hook A [m] (default {DEFAULT_GROUND_DEPTH})')
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        r = render(args.bag, args.out, at=args.at, ground_depth=args.ground_depth)
    except (RenderError, BagError, FrameError, ViewInputError) as exc:
        print(f'ERROR: {exc}', file=sys.stderr)
        return 1
    print(report(r))
    return 0


if __name__ == '__main__':
    sys.exit(main())
