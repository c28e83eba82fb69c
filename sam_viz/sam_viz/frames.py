"""The frames of SAM's ``/tf`` from the measured state: plain Python, numpy in and out.

The tree (docs/design.md §4)::

    world -> hook -> platform -> arm_base -> lwr_link_1 -> ... -> lwr_link_7 -> ee
                     platform -> cable_attachment_1..3

Every placement comes from Pinocchio's forward kinematics of sam_description's full model
(:func:`sam_description.model.load_full_model`), and the platform position from
:meth:`sam_description.Rigging.fk` of the measured cable lengths; nothing here re-derives the
kinematics. What the model's configuration takes:

- the arm joints: the measured joint positions (``arm/joint_states``);
- the platform joints: x_p = FK of the measured cable lengths (``winch/joint_states``);
- the two pendulum joints at the jib tip O: zero. Nothing on the robot measures the crane's
  swing; the controller assumes it near zero (docs/design.md §4), and so does this view:
  ``hook`` hangs ``crane.chain_length`` below ``world``, gravity aligned. A swinging crane shows
  as a hook at rest.
- the two pendulum joints at the hook A (the platform's roll and pitch about A): the tilt of the
  platform's z axis that its IMU measures (:func:`tilt_angles`; its yaw is held by the
  propellers and is not a joint of the model), or zero without one: the platform level under
  the hook, as the controller assumes. The rigging turns with the platform about A, so a tilted
  platform is also displaced (its centre at R x_p below A).

``hook`` is the full model's ``hook_body`` (A) at zero pendulum angles. The transforms whose
child moves with a measurement are :data:`DYNAMIC`; the fixed ones (the mount of the hook, the
arm, the tool, the cable attachment points) are :data:`STATIC`, for ``/tf_static``.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import pairwise

import numpy as np
import pinocchio as pin

from sam_description import Rigging, SamConfig, load_config
from sam_description.model import SamModel, load_full_model

#: the arm's links, in chain order
ARM_LINKS = tuple(f'lwr_link_{k}' for k in range(1, 8))
#: the cable attachment frames a_i on the platform (winch i <-> a_i)
ATTACHMENTS = ('cable_attachment_1', 'cable_attachment_2', 'cable_attachment_3')
#: (parent, child) of every transform that follows the measured state
DYNAMIC = (('hook', 'platform'), ('arm_base', ARM_LINKS[0]),
           *pairwise(ARM_LINKS))
#: (parent, child) of the fixed transforms
STATIC = (('world', 'hook'), ('platform', 'arm_base'), (ARM_LINKS[-1], 'ee'),
          *(('platform', a) for a in ATTACHMENTS))
#: our frame -> the full model's frame of the same point
MODEL_FRAME = {'hook': 'hook_body'}


@dataclass(frozen=True)
class Transforms:
    """``n`` transforms parent -> child: ``translation`` (n, 3) [m] of the child's origin in the
    parent, ``rotation`` (n, 4) unit quaternions (x, y, z, w), as geometry_msgs/Transform has them."""

    parents: tuple[str, ...]
    children: tuple[str, ...]
    translation: np.ndarray
    rotation: np.ndarray

    def __len__(self) -> int:
        return len(self.children)

    def matrix(self, k: int) -> np.ndarray:
        """The 4x4 homogeneous matrix of transform ``k`` (parent <- child)."""
        x, y, z, w = self.rotation[k]
        out = np.eye(4)
        out[:3, :3] = pin.Quaternion(w, x, y, z).toRotationMatrix()
        out[:3, 3] = self.translation[k]
        return out

    @property
    def finite(self) -> bool:
        return bool(np.isfinite(self.translation).all() and np.isfinite(self.rotation).all())


class FrameError(ValueError):
    """A measured state the frames cannot be computed from (wrong shape, non-finite, no FK)."""


def tilt_angles(orientation: np.ndarray) -> tuple[float, float]:
    """(hook roll, hook pitch) [rad] of the full model from a platform orientation in ``world``, a
    quaternion (x, y, z, w) as an IMU reports it.

    The model turns the platform about A by R = R_x(roll) R_y(pitch), whose z axis is
    (sin pitch, -sin roll cos pitch, cos roll cos pitch); the angles are those of the measured
    platform z axis, and the rotation about it (yaw) is dropped.
    """
    o = np.asarray(orientation, dtype=float)
    n = float(np.linalg.norm(o)) if o.shape == (4,) else 0.0
    if o.shape != (4,) or not np.isfinite(o).all() or abs(n - 1.0) > 1e-3:
        msg = f'orientation {np.asarray(orientation).tolist()}: a finite unit quaternion (x, y, z, w) expected'
        raise FrameError(msg)
    x, y, z, w = o / n
    zx, zy, zz = 2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)
    return float(np.arctan2(-zy, zz)), float(np.arcsin(np.clip(zx, -1.0, 1.0)))


class Frames:
    """The transforms of the tree from measured cable lengths and arm joint positions."""

    def __init__(self, config: SamConfig | None = None, model: SamModel | None = None,
                 rigging: Rigging | None = None) -> None:
        self.config = config if config is not None else load_config()
        self.model = model if model is not None else load_full_model(self.config)
        self.rigging = rigging if rigging is not None else Rigging.from_config(self.config)
        self._data = self.model.data()
        m = self.model.model
        self._frame_ids = {}
        for name in ('hook', 'platform', 'arm_base', *ARM_LINKS, 'ee'):
            fid = m.getFrameId(MODEL_FRAME.get(name, name))
            if fid >= m.nframes:
                msg = f'frame {MODEL_FRAME.get(name, name)!r} missing from the model {m.name!r}'
                raise FrameError(msg)
            self._frame_ids[name] = fid
        self.static = self._static()

    # ------------------------------------------------------------------ inputs
    def platform_position(self, lengths: np.ndarray) -> np.ndarray:
        """x_p (3,) [m] in ``hook``: Rigging.fk of the three measured cable lengths [m]."""
        l = np.asarray(lengths, dtype=float)
        if l.shape != (3,) or not np.isfinite(l).all():
            msg = f'cable lengths {np.asarray(lengths).tolist()}: three finite lengths [m] expected'
            raise FrameError(msg)
        try:
            return self.rigging.fk(l)
        except ValueError as exc:  # RiggingError: the three spheres do not meet
            raise FrameError(f'cable lengths {l.tolist()}: no platform position ({exc})') from None

    def configuration(self, x_p: np.ndarray, q_arm: np.ndarray, tilt: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
        """The full model's q: crane pendulum zero, hook pendulum ``tilt`` (roll, pitch) [rad]
        (:func:`tilt_angles`), platform ``x_p`` (3,) [m] in the rigging frame, arm ``q_arm`` (7,) [rad]."""
        x = np.asarray(x_p, dtype=float)
        q = np.asarray(q_arm, dtype=float)
        t = np.asarray(tilt, dtype=float)
        if x.shape != (3,) or q.shape != (7,) or t.shape != (2,) or not (
                np.isfinite(x).all() and np.isfinite(q).all() and np.isfinite(t).all()):
            msg = f'platform {x.tolist()}, arm {q.tolist()}, tilt {t.tolist()}: 3, 7 and 2 finite values expected'
            raise FrameError(msg)
        full = pin.neutral(self.model.model)
        full[self.model.pendulum_idx] = [0.0, 0.0, *t]  # crane roll, pitch at O; hook roll, pitch at A
        full[self.model.platform_idx] = x
        full[self.model.arm_idx] = q
        return full

    # ------------------------------------------------------------------ outputs
    def placements(self, x_p: np.ndarray, q_arm: np.ndarray, tilt: tuple[float, float] = (0.0, 0.0)) -> dict[str, pin.SE3]:
        """Every frame's placement in ``world`` (``world`` itself the identity)."""
        m, d = self.model.model, self._data
        pin.framesForwardKinematics(m, d, self.configuration(x_p, q_arm, tilt))
        out = {'world': pin.SE3.Identity()}
        out.update({name: pin.SE3(d.oMf[fid]) for name, fid in self._frame_ids.items()})
        for name, a in zip(ATTACHMENTS, self.config.platform.attachments, strict=True):
            out[name] = out['platform'] * pin.SE3(np.eye(3), np.asarray(a, dtype=float))
        return out

    def dynamic(self, x_p: np.ndarray, q_arm: np.ndarray, tilt: tuple[float, float] = (0.0, 0.0)) -> Transforms:
        """The :data:`DYNAMIC` transforms at platform position ``x_p`` (3,) [m] (:meth:`platform_position`
        of the measured cable lengths), measured arm positions ``q_arm`` (7,) [rad] and platform
        ``tilt`` about A (:func:`tilt_angles` of the IMU; zero: level)."""
        return self._relative(DYNAMIC, self.placements(x_p, q_arm, tilt))

    def _static(self) -> Transforms:
        x0 = np.asarray(self.config.platform.nominal_position, dtype=float)
        return self._relative(STATIC, self.placements(x0, np.zeros(7)))

    @staticmethod
    def _relative(pairs: tuple[tuple[str, str], ...], placements: dict[str, pin.SE3]) -> Transforms:
        trans = np.empty((len(pairs), 3))
        rot = np.empty((len(pairs), 4))
        for k, (parent, child) in enumerate(pairs):
            rel = placements[parent].actInv(placements[child])
            trans[k] = rel.translation
            rot[k] = pin.Quaternion(rel.rotation).normalized().coeffs()  # (x, y, z, w)
        return Transforms(tuple(p for p, _ in pairs), tuple(c for _, c in pairs), trans, rot)
