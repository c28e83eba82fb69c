"""Physical constants of SAM, loaded from ``config/sam.yaml`` (the single source of truth).

Each yaml leaf is ``{value, unit, source}``; this module turns the file into frozen dataclasses
of plain floats / numpy arrays in SI units (degrees, rpm converted) so that no caller parses
units or re-derives constants.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from .errors import ConfigError

PACKAGE = 'sam_description'

#: Environment variable that points every node at another constants file.
CONFIG_ENV = 'SAM_CONFIG'


def share_dir() -> Path:
    """Directory holding ``config/`` and ``urdf/``: the source tree or the colcon install."""
    src = Path(__file__).resolve().parent.parent
    if (src / 'config' / 'sam.yaml').is_file():
        return src
    try:
        from ament_index_python.packages import get_package_share_directory
    except ImportError as exc:  # pragma: no cover - only without the source tree and ROS
        msg = f'cannot locate the {PACKAGE} share directory'
        raise ConfigError(msg) from exc
    return Path(get_package_share_directory(PACKAGE))


def default_config_path() -> Path:
    env = os.environ.get(CONFIG_ENV)
    return Path(env) if env else share_dir() / 'config' / 'sam.yaml'


def _arr(x: Any) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class CableConfig:
    length_min: float  #: [m]
    length_max: float  #: [m]
    max_rate: float  #: [m/s]


@dataclass(frozen=True)
class WinchConfig:
    gear_ratio: float  #: motor turns per spool turn [-]
    encoder_counts_per_turn: int  #: [counts/turn]
    increments_per_turn: int  #: quadrature increments per motor turn [inc/turn]
    spool_radius: float  #: [m]
    length_ref: float  #: cable length at 0 increments [m]
    direction: np.ndarray  #: +1/-1 per winch: sign of increments when paying out cable
    motor_max_speed: float  #: [rad/s] of the motor shaft
    motor_max_acceleration: float  #: [rad/s^2] of the motor shaft
    motor_torque_constant: float  #: [N m/A]
    nominal_current: float  #: [A]
    max_current: float  #: [A]
    following_error_window: int  #: [inc]
    limit_sensor_margin: float  #: [m]

    @property
    def increments_per_meter(self) -> float:
        """Motor increments per metre of cable [inc/m] (docs/design.md §6)."""
        return self.gear_ratio * self.increments_per_turn / (2.0 * math.pi * self.spool_radius)

    @property
    def max_cable_rate(self) -> float:
        """Cable rate at the motor's maximum speed [m/s]."""
        return self.motor_max_speed / self.gear_ratio * self.spool_radius


@dataclass(frozen=True)
class CanConfig:
    bitrate: int  #: [bit/s]
    node_ids: tuple[int, ...]
    max_bus_load: float  #: [0..1]


@dataclass(frozen=True)
class AdmittanceConfig:
    mass: np.ndarray  #: diagonal of M_adm [kg]
    damping: np.ndarray  #: diagonal of D_adm [N s/m]


@dataclass(frozen=True)
class PlatformConfig:
    mass: float  #: [kg]
    size: np.ndarray  #: box [m]
    attachments: np.ndarray  #: (3, 3) attachment points a_i in `platform` [m]
    arm_mount_xyz: np.ndarray  #: D in `platform` [m]
    arm_mount_rpy: np.ndarray  #: [rad]
    nominal_position: np.ndarray  #: x_p at rest [m]
    workspace_min: np.ndarray  #: [m]
    workspace_max: np.ndarray  #: [m]


@dataclass(frozen=True)
class CraneConfig:
    chain_length: float  #: l1 [m]
    hook_mass: float  #: m1 [kg]
    crane_damping: float  #: [N m s/rad]
    hook_damping: float  #: [N m s/rad]


@dataclass(frozen=True)
class ArmConfig:
    joint_names: tuple[str, ...]
    joint_offsets: np.ndarray  #: [m]
    joint_axes: np.ndarray  #: (7, 3)
    position_limit: np.ndarray  #: symmetric [rad]
    velocity_limit: np.ndarray  #: [rad/s]
    torque_limit: np.ndarray  #: [N m]
    base_mass: float  #: [kg]
    link_masses: np.ndarray  #: [kg]
    link_coms: np.ndarray  #: (7, 3) [m]
    link_boxes: np.ndarray  #: (7, 3) [m]
    armature: np.ndarray  #: [kg m^2]
    tool_mass: float  #: [kg]
    tool_com: np.ndarray  #: [m]
    tool_length: float  #: [m]
    home_position: np.ndarray  #: [rad]

    @property
    def total_mass(self) -> float:
        return float(self.base_mass + self.link_masses.sum() + self.tool_mass)


@dataclass(frozen=True)
class SamConfig:
    cable: CableConfig
    winch: WinchConfig
    can: CanConfig
    admittance: AdmittanceConfig
    platform: PlatformConfig
    crane: CraneConfig
    arm: ArmConfig
    gravity: float  #: [m/s^2]
    path: Path = field(compare=False)
    sources: dict[str, str] = field(compare=False, repr=False)

    @property
    def system_mass(self) -> float:
        """Mass hanging on the cables: platform + arm + tool [kg]."""
        return self.platform.mass + self.arm.total_mass


_UNIT_SCALE = {'deg': math.pi / 180.0, 'deg/s': math.pi / 180.0, 'rpm': 2.0 * math.pi / 60.0,
               'rpm/s': 2.0 * math.pi / 60.0}


class _Reader:
    def __init__(self, data: dict[str, Any], path: Path) -> None:
        self.data = data
        self.path = path
        self.sources: dict[str, str] = {}

    def get(self, key: str) -> Any:
        node: Any = self.data
        for part in key.split('.'):
            if not isinstance(node, dict) or part not in node:
                msg = f'{self.path}: missing constant {key!r}'
                raise ConfigError(msg)
            node = node[part]
        if not isinstance(node, dict) or not {'value', 'unit', 'source'} <= node.keys():
            msg = f'{self.path}: {key!r} must be {{value, unit, source}}, got {node!r}'
            raise ConfigError(msg)
        if not str(node['source']).strip():
            msg = f'{self.path}: {key!r} has an empty source'
            raise ConfigError(msg)
        self.sources[key] = str(node['source'])
        value = node['value']
        scale = _UNIT_SCALE.get(str(node['unit']))
        if scale is not None:
            value = (np.asarray(value, dtype=float) * scale).tolist()
        return value

    def f(self, key: str, *, positive: bool = True) -> float:
        v = float(self.get(key))
        if not math.isfinite(v) or (positive and v <= 0.0):
            msg = f'{self.path}: {key!r} = {v} must be a finite {"positive " if positive else ""}number'
            raise ConfigError(msg)
        return v

    def a(self, key: str, shape: tuple[int, ...]) -> np.ndarray:
        v = _arr(self.get(key))
        if v.shape != shape or not np.all(np.isfinite(v)):
            msg = f'{self.path}: {key!r} must be a finite array of shape {shape}, got {v.tolist()}'
            raise ConfigError(msg)
        return v


def _attachments(r: _Reader) -> np.ndarray:
    radius = r.f('platform.attachment_radius')
    angles = r.a('platform.attachment_angles', (3,))
    height = r.f('platform.attachment_height', positive=False)
    pts = np.stack([radius * np.cos(angles), radius * np.sin(angles), np.full(3, height)], axis=1)
    return _arr(pts)


def load_config(path: str | os.PathLike[str] | None = None) -> SamConfig:
    """Load and validate the constants file (default: ``$SAM_CONFIG`` or the package's)."""
    return _load_cached(str(Path(path) if path is not None else default_config_path()))


@lru_cache(maxsize=8)
def _load_cached(path_str: str) -> SamConfig:
    path = Path(path_str)
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as exc:
        msg = f'cannot read the SAM constants file {path}: {exc}'
        raise ConfigError(msg) from exc
    except yaml.YAMLError as exc:
        msg = f'{path} is not valid YAML: {exc}'
        raise ConfigError(msg) from exc
    if not isinstance(data, dict):
        msg = f'{path}: expected a mapping at the top level'
        raise ConfigError(msg)
    r = _Reader(data, path)
    cable = CableConfig(r.f('cable.length_min'), r.f('cable.length_max'), r.f('cable.max_rate'))
    if cable.length_min >= cable.length_max:
        msg = f'{path}: cable.length_min {cable.length_min} must be < cable.length_max {cable.length_max}'
        raise ConfigError(msg)
    direction = r.a('winch.direction', (3,))
    if not np.all(np.abs(direction) == 1.0):
        msg = f'{path}: winch.direction must be +1/-1 per winch, got {direction.tolist()}'
        raise ConfigError(msg)
    winch = WinchConfig(
        gear_ratio=r.f('winch.gear_ratio'),
        encoder_counts_per_turn=int(r.f('winch.encoder_counts_per_turn')),
        increments_per_turn=int(r.f('winch.increments_per_turn')),
        spool_radius=r.f('winch.spool_radius'),
        length_ref=r.f('winch.length_ref'),
        direction=direction,
        motor_max_speed=r.f('winch.motor_max_speed'),
        motor_max_acceleration=r.f('winch.motor_max_acceleration'),
        motor_torque_constant=r.f('winch.motor_torque_constant'),
        nominal_current=r.f('winch.nominal_current'),
        max_current=r.f('winch.max_current'),
        following_error_window=int(r.f('winch.following_error_window')),
        limit_sensor_margin=r.f('winch.limit_sensor_margin', positive=False),
    )
    node_ids = tuple(int(i) for i in r.get('can.node_ids'))
    if len(node_ids) != 3 or len(set(node_ids)) != 3 or not all(1 <= i <= 127 for i in node_ids):
        msg = f'{path}: can.node_ids must be three distinct ids in 1..127, got {list(node_ids)}'
        raise ConfigError(msg)
    can = CanConfig(int(r.f('can.bitrate')), node_ids, r.f('can.max_bus_load'))
    admittance = AdmittanceConfig(r.a('admittance.mass', (3,)), r.a('admittance.damping', (3,)))
    platform = PlatformConfig(
        mass=r.f('platform.mass'),
        size=r.a('platform.size', (3,)),
        attachments=_attachments(r),
        arm_mount_xyz=r.a('platform.arm_mount_xyz', (3,)),
        arm_mount_rpy=r.a('platform.arm_mount_rpy', (3,)),
        nominal_position=r.a('platform.nominal_position', (3,)),
        workspace_min=r.a('platform.workspace_min', (3,)),
        workspace_max=r.a('platform.workspace_max', (3,)),
    )
    crane = CraneConfig(r.f('crane.chain_length'), r.f('crane.hook_mass'),
                        r.f('crane.crane_damping', positive=False), r.f('crane.hook_damping', positive=False))
    names = tuple(str(n) for n in r.get('arm.joint_names'))
    if len(names) != 7:
        msg = f'{path}: arm.joint_names must name 7 joints, got {list(names)}'
        raise ConfigError(msg)
    arm = ArmConfig(
        joint_names=names,
        joint_offsets=r.a('arm.joint_offsets', (7,)),
        joint_axes=r.a('arm.joint_axes', (7, 3)),
        position_limit=r.a('arm.position_limit', (7,)),
        velocity_limit=r.a('arm.velocity_limit', (7,)),
        torque_limit=r.a('arm.torque_limit', (7,)),
        base_mass=r.f('arm.base_mass'),
        link_masses=r.a('arm.link_masses', (7,)),
        link_coms=r.a('arm.link_coms', (7, 3)),
        link_boxes=r.a('arm.link_boxes', (7, 3)),
        armature=r.a('arm.armature', (7,)),
        tool_mass=r.f('arm.tool_mass', positive=False),
        tool_com=r.a('arm.tool_com', (3,)),
        tool_length=r.f('arm.tool_length', positive=False),
        home_position=r.a('arm.home_position', (7,)),
    )
    return SamConfig(cable=cable, winch=winch, can=can, admittance=admittance, platform=platform,
                     crane=crane, arm=arm, gravity=r.f('gravity'), path=path, sources=r.sources)
