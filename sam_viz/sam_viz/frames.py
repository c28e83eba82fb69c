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
- the four pendulum joints (at the jib tip O and at the hook A): zero. Nothing on the robot
  measures them; the controller assumes them near zero (docs/design.md §4), and so does this
  view: ``hook`` hangs ``crane.chain_length`` below ``world``, gravity aligned, and the platform
  is level under it (the rigging frame equals ``hook``). This is the frame the controller works
  in, not a measured swing: a swinging crane shows as the whole view at rest.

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

    def configuration(self, x_p: np.ndarray, q_arm: np.ndarray) -> np.ndarray:
        """The full model's q: pendulum zero, platform ``x_p`` (3,) [m], arm ``q_arm`` (7,) [rad]."""
        x = np.asarray(x_p, dtype=float)
        q = np.asarray(q_arm, dtype=float)
        if x.shape != (3,) or q.shape != (7,) or not (np.isfinite(x).all() and np.isfinite(q).all()):
            msg = f'platform {x.tolist()}, arm {q.tolist()}: 3 and 7 finite values expected'
            raise FrameError(msg)
        full = pin.neutral(self.model.model)
        full[self.model.pendulum_idx] = 0.0
        full[self.model.platform_idx] = x
        full[self.model.arm_idx] = q
        return full

    # ------------------------------------------------------------------ outputs
    def placements(self, x_p: np.ndarray, q_arm: np.ndarray) -> dict[str, pin.SE3]:
        """Every frame's placement in ``world`` (``world`` itself the identity)."""
        m, d = self.model.model, self._data
        pin.framesForwardKinematics(m, d, self.configuration(x_p, q_arm))
        out = {'world': pin.SE3.Identity()}
        out.update({name: pin.SE3(d.oMf[fid]) for name, fid in self._frame_ids.items()})
        for name, a in zip(ATTACHMENTS, self.config.platform.attachments, strict=True):
            out[name] = out['platform'] * pin.SE3(np.eye(3), np.asarray(a, dtype=float))
        return out

    def dynamic(self, x_p: np.ndarray, q_arm: np.ndarray) -> Transforms:
        """The :data:`DYNAMIC` transforms at platform position ``x_p`` (3,) [m] (:meth:`platform_position`
        of the measured cable lengths) and measured arm positions ``q_arm`` (7,) [rad]."""
        return self._relative(DYNAMIC, self.placements(x_p, q_arm))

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
