"""sam_viz.frames and sam_viz.description against Pinocchio FK and Rigging.fk at random states."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sam_description import Rigging, load_config
from sam_description.model import load_reduced_model
from sam_viz.description import viewer_urdf
from sam_viz.frames import ARM_LINKS, ATTACHMENTS, DYNAMIC, STATIC, FrameError, Frames, Transforms, tilt_angles

CFG = load_config()
FRAMES = Frames(CFG)
RIG = Rigging.from_config(CFG)
REDUCED = load_reduced_model(CFG)
CHAIN = ('world', 'hook', 'platform', 'arm_base', *ARM_LINKS, 'ee')


@st.composite
def states(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray]:
    """(measured cable lengths, arm positions): a platform in the workspace with its cables in range."""
    lo, hi = CFG.platform.workspace_min, CFG.platform.workspace_max
    while True:
        x = np.array([draw(st.floats(float(lo[k]), float(hi[k]))) for k in range(3)])
        ik = RIG.ik(x)
        if ik.ok:
            break
    lim = CFG.arm.position_limit
    q = np.array([draw(st.floats(-float(lim[k]), float(lim[k]))) for k in range(7)])
    return ik.lengths, q


def _world(tfs: list[Transforms]) -> dict[str, np.ndarray]:
    """Every frame's 4x4 placement in ``world``, composed along the parents of ``tfs``."""
    edges = {c: (t, k) for t in tfs for k, c in enumerate(t.children)}
    out = {'world': np.eye(4)}

    def place(name: str) -> np.ndarray:
        if name not in out:
            t, k = edges[name]
            out[name] = place(t.parents[k]) @ t.matrix(k)
        return out[name]

    for name in edges:
        place(name)
    return out


def test_the_tree_is_one_chain_from_world_with_the_attachments_on_the_platform() -> None:
    parent = {c: p for p, c in (*DYNAMIC, *STATIC)}
    assert len(parent) == len(DYNAMIC) + len(STATIC), 'a frame has two parents'
    assert [parent.get(c) for c in CHAIN[1:]] == list(CHAIN[:-1])
    assert {parent[a] for a in ATTACHMENTS} == {'platform'}
    assert set(parent) | {'world'} == {*CHAIN, *ATTACHMENTS}
    assert FRAMES.static.parents == tuple(p for p, _ in STATIC)
    assert FRAMES.static.children == tuple(c for _, c in STATIC)


@settings(max_examples=60, deadline=None)
@given(states())
def test_frames_equal_rigging_fk_and_pinocchio_fk_of_the_reduced_model(state) -> None:
    lengths, q = state
    x_p = FRAMES.platform_position(lengths)
    assert np.allclose(x_p, RIG.fk(lengths), atol=1e-12)
    dyn = FRAMES.dynamic(x_p, q)
    assert dyn.parents == tuple(p for p, _ in DYNAMIC) and dyn.children == tuple(c for _, c in DYNAMIC)
    assert dyn.finite and np.allclose(np.linalg.norm(dyn.rotation, axis=1), 1.0)
    world = _world([FRAMES.static, dyn])
    # the reference: the controller's reduced model (root hook) at gamma = [FK of the lengths, q]
    d = REDUCED.data()
    gamma = np.zeros(REDUCED.model.nq)
    gamma[REDUCED.platform_idx], gamma[REDUCED.arm_idx] = RIG.fk(lengths), q
    pin.framesForwardKinematics(REDUCED.model, d, gamma)
    hook = np.eye(4)
    hook[2, 3] = -CFG.crane.chain_length  # A below O at rest, gravity aligned
    assert np.allclose(world['hook'], hook, atol=1e-12)
    for name in CHAIN[2:]:
        ref = hook @ d.oMf[REDUCED.model.getFrameId(name)].homogeneous
        assert np.allclose(world[name], ref, atol=1e-9), name
    for name, a in zip(ATTACHMENTS, CFG.platform.attachments, strict=True):
        assert np.allclose(world[name][:3, 3], world['platform'][:3, 3] + a, atol=1e-12)
    # every cable runs from its attachment point to A: the measured length
    assert np.allclose([np.linalg.norm(world[a][:3, 3] - world['hook'][:3, 3]) for a in ATTACHMENTS], lengths,
                       atol=1e-9)


@settings(max_examples=30, deadline=None)
@given(states(), st.floats(-0.5, 0.5), st.floats(-0.5, 0.5))
def test_the_viewer_urdf_has_the_frames_of_tf(state, roll, pitch) -> None:
    lengths, q = state
    model = pin.buildModelFromXML(viewer_urdf(CFG))
    data = model.createData()
    dyn = FRAMES.dynamic(FRAMES.platform_position(lengths), q, (roll, pitch))
    cfg = pin.neutral(model)
    # the floating joint hook -> platform takes tf's transform (translation, quaternion x y z w)
    cfg[:3], cfg[3:7] = dyn.translation[0], dyn.rotation[0]
    for k, name in enumerate(CFG.arm.joint_names):
        cfg[model.joints[model.getJointId(name)].idx_q] = q[k]
    pin.framesForwardKinematics(model, data, cfg)
    world = _world([FRAMES.static, dyn])
    for name in (*CHAIN, *ATTACHMENTS):
        assert np.allclose(data.oMf[model.getFrameId(name)].homogeneous, world[name], atol=1e-9), name


def test_the_viewer_urdf_joints_and_visuals() -> None:
    import xml.etree.ElementTree as ET

    text = viewer_urdf(CFG)
    model = pin.buildModelFromXML(text)
    assert list(model.names) == ['universe', 'platform_joint', *CFG.arm.joint_names]
    assert model.nq == 7 + 7
    root = ET.fromstring(text)
    joints = {j.get('name'): j for j in root.findall('joint')}
    assert joints['platform_joint'].get('type') == 'floating'
    assert {n for n, j in joints.items() if j.get('type') == 'fixed'} == {
        'hook_mount', 'arm_mount', 'ee_joint', *(f'{a}_joint' for a in ATTACHMENTS)}
    with_visual = {link.get('name') for link in root.findall('link') if link.find('visual') is not None}
    assert {'hook', 'platform', *ATTACHMENTS, 'arm_base', *ARM_LINKS, 'ee'} <= with_visual
    # the copied links keep the full model's inertias: the same total mass below the hook
    full_mass = sum(float(m.get('value')) for m in root.iter('mass'))
    assert full_mass == pytest.approx(CFG.system_mass + CFG.crane.hook_mass)


@pytest.mark.parametrize('lengths', [[np.nan, 0.8, 0.8], [0.8, 0.8], [0.8, np.inf, 0.8], [0.05, 0.05, 1.3]])
def test_lengths_without_a_platform_position_are_refused(lengths) -> None:
    with pytest.raises(FrameError):
        FRAMES.platform_position(np.array(lengths))


def test_a_non_finite_arm_position_is_refused() -> None:
    q = np.zeros(7)
    q[3] = np.nan
    with pytest.raises(FrameError):
        FRAMES.dynamic(CFG.platform.nominal_position, q)


def _rot(axis: int, angle: float) -> np.ndarray:
    return pin.AngleAxis(angle, np.eye(3)[axis]).toRotationMatrix()


angles = st.floats(-0.9, 0.9)


@settings(max_examples=60, deadline=None)
@given(angles, angles, st.floats(-3.1, 3.1))
def test_tilt_angles_of_an_imu_orientation_drop_the_yaw(roll, pitch, yaw) -> None:
    r = _rot(0, roll) @ _rot(1, pitch) @ _rot(2, yaw)
    quat = pin.Quaternion(r).coeffs()  # (x, y, z, w)
    assert np.allclose(tilt_angles(quat), (roll, pitch), atol=1e-9)
    assert np.allclose(tilt_angles(-quat), (roll, pitch), atol=1e-9)  # the same rotation


@pytest.mark.parametrize('quat', [[0, 0, 0, 0], [np.nan, 0, 0, 1], [0, 0, 0, 2], [0, 0, 1]])
def test_tilt_angles_refuse_what_is_no_unit_quaternion(quat) -> None:
    with pytest.raises(FrameError):
        tilt_angles(np.array(quat, dtype=float))


@settings(max_examples=40, deadline=None)
@given(states(), angles, angles)
def test_a_tilted_platform_turns_with_its_rigging_about_the_hook(state, roll, pitch) -> None:
    lengths, q = state
    x_p = FRAMES.platform_position(lengths)
    level = _world([FRAMES.static, FRAMES.dynamic(x_p, q)])
    tilted = _world([FRAMES.static, FRAMES.dynamic(x_p, q, (roll, pitch))])
    turn = np.eye(4)
    turn[:3, :3] = _rot(0, roll) @ _rot(1, pitch)
    about_a = level['hook'] @ turn @ np.linalg.inv(level['hook'])  # the rigid body turned about A
    assert np.allclose(tilted['hook'], level['hook'])
    for name in (*CHAIN[2:], *ATTACHMENTS):
        assert np.allclose(tilted[name], about_a @ level[name], atol=1e-9), name
    # the cables still meet at A with their measured lengths
    assert np.allclose([np.linalg.norm(tilted[a][:3, 3] - tilted['hook'][:3, 3]) for a in ATTACHMENTS], lengths,
                       atol=1e-9)
