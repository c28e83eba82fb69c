"""URDF of SAM's reduced model (controller) and full model (simulator), generated from sam.yaml.

The committed files ``urdf/sam_reduced.urdf`` and ``urdf/sam_full.urdf`` are this module's
output (a test keeps them in sync); regenerate after changing the constants with::

    python -m sam_description.urdf --write

Reduced model (docs/design.md §7), root ``hook`` (A, gravity aligned):
    hook -platform_x/y/z (prismatic)-> platform -arm_mount (fixed)-> arm_base
    -lwr_joint_1..7-> lwr_link_1..7 -ee_joint (fixed)-> ee
Full model (docs/design.md §10), root ``world`` (crane jib tip O):
    world -crane_roll, crane_pitch-> chain -(fixed, l1 below O)-> hook_body (m1 at A)
    -hook_roll, hook_pitch-> rigging -platform_x/y/z-> platform -> ... as above
In the full model the platform translation is prescribed by rigging FK of the actual cable
lengths, and ``rigging`` is the frame of the rigid cable tripod (it turns with the platform).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from .config import SamConfig, load_config, share_dir

REDUCED_FILE = 'sam_reduced.urdf'
FULL_FILE = 'sam_full.urdf'

_LWR_SRC = 'CentroEPiaggio/kuka-lwr lwr_description kuka_lwr.urdf.xacro'


def _v(x: np.ndarray | list[float]) -> str:
    return ' '.join(repr(float(c)) if float(c) != int(float(c)) else str(int(float(c))) for c in np.ravel(x))


def _box_inertia(m: float, size: np.ndarray) -> tuple[float, float, float]:
    x, y, z = (float(s) for s in size)
    return m * (y * y + z * z) / 12.0, m * (x * x + z * z) / 12.0, m * (x * x + y * y) / 12.0


def _inertial(m: float, com: np.ndarray, size: np.ndarray) -> str:
    ixx, iyy, izz = _box_inertia(m, size)
    return (f'    <inertial>\n      <origin xyz="{_v(com)}" rpy="0 0 0"/>\n      <mass value="{m:.10g}"/>\n'
            f'      <inertia ixx="{ixx:.10g}" ixy="0" ixz="0" iyy="{iyy:.10g}" iyz="0" izz="{izz:.10g}"/>\n'
            f'    </inertial>\n')


def _point_mass(m: float, xyz: np.ndarray | list[float] = (0, 0, 0)) -> str:
    i = 1e-4 * m  # a small sphere: keeps the inertia matrix positive definite
    return (f'    <inertial>\n      <origin xyz="{_v(xyz)}" rpy="0 0 0"/>\n      <mass value="{m:.10g}"/>\n'
            f'      <inertia ixx="{i:.6g}" ixy="0" ixz="0" iyy="{i:.6g}" iyz="0" izz="{i:.6g}"/>\n'
            f'    </inertial>\n')


def _link(name: str, body: str = '', comment: str = '') -> str:
    c = f'  <!-- {comment} -->\n' if comment else ''
    return f'{c}  <link name="{name}">\n{body}  </link>\n'


def _joint(name: str, kind: str, parent: str, child: str, xyz: np.ndarray | list[float] = (0, 0, 0),
           rpy: np.ndarray | list[float] = (0, 0, 0), axis: np.ndarray | list[float] | None = None,
           limit: tuple[float, float, float, float] | None = None, damping: float | None = None,
           comment: str = '') -> str:
    c = f'  <!-- {comment} -->\n' if comment else ''
    s = (f'{c}  <joint name="{name}" type="{kind}">\n    <parent link="{parent}"/>\n    <child link="{child}"/>\n'
         f'    <origin xyz="{_v(xyz)}" rpy="{_v(rpy)}"/>\n')
    if axis is not None:
        s += f'    <axis xyz="{_v(axis)}"/>\n'
    if limit is not None:
        lo, hi, effort, vel = limit
        s += f'    <limit lower="{lo:.10g}" upper="{hi:.10g}" effort="{effort:.10g}" velocity="{vel:.10g}"/>\n'
    if damping is not None:
        s += f'    <dynamics damping="{damping:.10g}"/>\n'
    return s + '  </joint>\n'


def _platform_and_arm(cfg: SamConfig, parent: str) -> str:
    p, a = cfg.platform, cfg.arm
    s = ''
    chain = [('platform_x', [1, 0, 0], 'platform_x_link'), ('platform_y', [0, 1, 0], 'platform_y_link'),
             ('platform_z', [0, 0, 1], 'platform')]
    prev = parent
    for k, (jname, axis, child) in enumerate(chain):
        lim = (p.workspace_min[k], p.workspace_max[k], 1000.0, cfg.cable.max_rate)
        s += _joint(jname, 'prismatic', prev, child, axis=axis, limit=lim,
                    comment='platform translation x_p relative to A (limits: platform.workspace_*, sam.yaml)'
                    if k == 0 else '')
        if child != 'platform':
            s += _link(child)
        prev = child
    s += _link('platform', _inertial(p.mass, np.zeros(3), p.size),
               comment='platform C: mass/size from sam.yaml platform.* (assumption)')
    s += _joint('arm_mount', 'fixed', 'platform', 'arm_base', xyz=p.arm_mount_xyz, rpy=p.arm_mount_rpy,
                comment='arm mount D, arm hanging below the platform (sam.yaml platform.arm_mount_*)')
    s += _link('arm_base', _inertial(a.base_mass, [0, 0, 0.055], [0.12, 0.12, 0.11]),
               comment=f'LWR 4 base: {_LWR_SRC} (base_link, 2 kg)')
    prev = 'arm_base'
    for k in range(7):
        jname, child = a.joint_names[k], f'lwr_link_{k + 1}'
        lim = (-a.position_limit[k], a.position_limit[k], a.torque_limit[k], a.velocity_limit[k])
        s += _joint(jname, 'revolute', prev, child, xyz=[0, 0, a.joint_offsets[k]], axis=a.joint_axes[k],
                    limit=lim, comment=f'{_LWR_SRC}: offset, axis and limits of joint {k + 1}')
        s += _link(child, _inertial(a.link_masses[k], a.link_coms[k], a.link_boxes[k]),
                   comment=f'mass {a.link_masses[k]} kg (sam.yaml arm.link_masses), box inertia (arm.link_boxes)')
        prev = child
    s += _joint('ee_joint', 'fixed', prev, 'ee', xyz=[0, 0, a.tool_length],
                comment='TCP: arm.tool_length beyond the flange (assumption); the gripper mass rides on ee')
    # the gripper COM is given from the flange: tool_com - tool_length from ee
    tool_com_ee = np.asarray(a.tool_com) - np.array([0.0, 0.0, a.tool_length])
    s += _link('ee', _point_mass(a.tool_mass, tool_com_ee) if a.tool_mass > 0 else '',
               comment='end effector frame `ee` (gripper mass arm.tool_mass at arm.tool_com: assumption)')
    return s


def _header(kind: str, cfg: SamConfig) -> str:
    return ('<?xml version="1.0"?>\n'
            f'<!-- SAM {kind} model. GENERATED from {cfg.path.name} by the sam_description.urdf module (write mode):\n'
            '     edit the yaml, not this file. Units: m, kg, rad, N m. -->\n'
            f'<robot name="sam_{kind}">\n')


def reduced_urdf(config: SamConfig | None = None) -> str:
    """URDF text of the reduced model: gamma = [x_c, y_c, z_c, q_1..q_7] (nq = nv = 10)."""
    cfg = config if config is not None else load_config()
    body = _link('hook', comment='hook A: root of the reduced model, gravity aligned (frame `hook`)')
    body += _platform_and_arm(cfg, 'hook')
    return _header('reduced', cfg) + body + '</robot>\n'


def full_urdf(config: SamConfig | None = None) -> str:
    """URDF text of the simulator's full model (nq = nv = 14)."""
    cfg = config if config is not None else load_config()
    c = cfg.crane
    body = _link('world', comment='crane jib tip O (frame `world`, z up)')
    body += _joint('crane_roll', 'revolute', 'world', 'crane_roll_link', axis=[1, 0, 0],
                   limit=(-1.0, 1.0, 0.0, 10.0), damping=c.crane_damping,
                   comment='pendulum at O: roll then pitch; yaw held by the propellers (damping: assumption)')
    body += _link('crane_roll_link')
    body += _joint('crane_pitch', 'revolute', 'crane_roll_link', 'chain', axis=[0, 1, 0],
                   limit=(-1.0, 1.0, 0.0, 10.0), damping=c.crane_damping)
    body += _link('chain')
    body += _joint('chain_end', 'fixed', 'chain', 'hook_body', xyz=[0, 0, -c.chain_length],
                   comment='chain l1 = crane.chain_length (assumption)')
    body += _link('hook_body', _point_mass(c.hook_mass), comment='hook mass m1 = crane.hook_mass at A (assumption)')
    body += _joint('hook_roll', 'revolute', 'hook_body', 'hook_roll_link', axis=[1, 0, 0],
                   limit=(-1.0, 1.0, 0.0, 10.0), damping=c.hook_damping,
                   comment='platform pendulum about A: roll then pitch (damping: assumption)')
    body += _link('hook_roll_link')
    body += _joint('hook_pitch', 'revolute', 'hook_roll_link', 'rigging', axis=[0, 1, 0],
                   limit=(-1.0, 1.0, 0.0, 10.0), damping=c.hook_damping)
    body += _link('rigging', comment='frame of the rigid cable tripod at A, turning with the platform')
    body += _platform_and_arm(cfg, 'rigging')
    return _header('full', cfg) + body + '</robot>\n'


def urdf_dir() -> Path:
    return share_dir() / 'urdf'


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description='Generate the SAM URDFs from sam.yaml.')
    ap.add_argument('--write', action='store_true', help='write urdf/*.urdf (default: print the reduced model)')
    ap.add_argument('--config', help='constants file (default: the package sam.yaml)')
    args = ap.parse_args(argv)
    cfg = load_config(args.config)
    if not args.write:
        sys.stdout.write(reduced_urdf(cfg))
        return 0
    d = urdf_dir()
    d.mkdir(parents=True, exist_ok=True)
    (d / REDUCED_FILE).write_text(reduced_urdf(cfg))
    (d / FULL_FILE).write_text(full_urdf(cfg))
    print(f'wrote {d / REDUCED_FILE} and {d / FULL_FILE}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
