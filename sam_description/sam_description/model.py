"""Load SAM's reduced and full models in Pinocchio, with the joint armature from sam.yaml."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from .config import SamConfig, load_config
from .errors import ModelError
from .urdf import FULL_FILE, REDUCED_FILE, urdf_dir

#: Joint order of the reduced model's configuration gamma (nq = nv = 10).
PLATFORM_JOINTS = ('platform_x', 'platform_y', 'platform_z')
#: Passive pendulum joints of the full model, in configuration order.
PENDULUM_JOINTS = ('crane_roll', 'crane_pitch', 'hook_roll', 'hook_pitch')


@dataclass(frozen=True)
class SamModel:
    """A Pinocchio model with the index bookkeeping callers need."""

    model: pin.Model
    config: SamConfig
    urdf_path: Path
    platform_idx: np.ndarray  #: indices of x_c, y_c, z_c in q (== in v, all joints are 1-DOF)
    arm_idx: np.ndarray  #: indices of lwr_joint_1..7 in q
    pendulum_idx: np.ndarray  #: indices of the pendulum joints in q (full model only, else empty)
    ee_frame: int  #: frame id of `ee`
    platform_frame: int  #: frame id of `platform`

    def data(self) -> pin.Data:
        return self.model.createData()


def _index(model: pin.Model, name: str) -> int:
    if not model.existJointName(name):
        msg = f'joint {name!r} missing from the model {model.name!r}'
        raise ModelError(msg)
    return model.joints[model.getJointId(name)].idx_q


def _load(path: Path, cfg: SamConfig, pendulum: tuple[str, ...]) -> SamModel:
    if not path.is_file():
        msg = f'URDF {path} not found (regenerate with `python -m sam_description.urdf --write`)'
        raise ModelError(msg)
    try:
        model = pin.buildModelFromUrdf(str(path))
    except (RuntimeError, ValueError) as exc:
        msg = f'Pinocchio cannot load {path}: {exc}'
        raise ModelError(msg) from exc
    model.gravity.linear = np.array([0.0, 0.0, -cfg.gravity])
    arm_idx = np.array([_index(model, n) for n in cfg.arm.joint_names])
    armature = np.zeros(model.nv)
    armature[arm_idx] = cfg.arm.armature
    model.armature = armature
    return SamModel(model=model, config=cfg, urdf_path=path,
                    platform_idx=np.array([_index(model, n) for n in PLATFORM_JOINTS]),
                    arm_idx=arm_idx,
                    pendulum_idx=np.array([_index(model, n) for n in pendulum], dtype=int),
                    ee_frame=model.getFrameId('ee'), platform_frame=model.getFrameId('platform'))


def load_reduced_model(config: SamConfig | None = None, urdf: Path | None = None) -> SamModel:
    """The controller's model: gamma = [x_c, y_c, z_c, q_1..q_7], root frame `hook`."""
    cfg = config if config is not None else load_config()
    return _load(urdf or urdf_dir() / REDUCED_FILE, cfg, ())


def load_full_model(config: SamConfig | None = None, urdf: Path | None = None) -> SamModel:
    """The simulator's model: [crane roll, pitch, hook roll, pitch, x_c, y_c, z_c, q_1..q_7]."""
    cfg = config if config is not None else load_config()
    return _load(urdf or urdf_dir() / FULL_FILE, cfg, PENDULUM_JOINTS)


def robot_description(kind: str = 'reduced') -> str:
    """URDF text for `/robot_description` (kind 'reduced' or 'full')."""
    name = {'reduced': REDUCED_FILE, 'full': FULL_FILE}.get(kind)
    if name is None:
        msg = f"unknown model kind {kind!r}: expected 'reduced' or 'full'"
        raise ModelError(msg)
    return (urdf_dir() / name).read_text()
