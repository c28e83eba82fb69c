"""URDFs: in sync with sam.yaml, load in Pinocchio, masses and kinematics as documented."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin
import pytest

from sam_description import load_config
from sam_description.errors import ModelError
from sam_description.model import load_full_model, load_reduced_model, robot_description
from sam_description.urdf import FULL_FILE, REDUCED_FILE, full_urdf, reduced_urdf, urdf_dir

CFG = load_config()


def test_committed_urdfs_match_the_generator() -> None:
    # sam.yaml is the single source of truth: the committed files must be regenerated when it changes
    assert (urdf_dir() / REDUCED_FILE).read_text() == reduced_urdf(CFG), 'run python -m sam_description.urdf --write'
    assert (urdf_dir() / FULL_FILE).read_text() == full_urdf(CFG), 'run python -m sam_description.urdf --write'


@pytest.mark.parametrize('text', [reduced_urdf(CFG), full_urdf(CFG)])
def test_urdf_is_well_formed_and_every_joint_has_a_cited_source(text: str) -> None:
    root = ET.fromstring(text)
    assert root.tag == 'robot'
    assert 'GENERATED from sam.yaml' in text
    for j in root.iter('joint'):
        if j.get('type') == 'revolute' and j.get('name', '').startswith('lwr_joint'):
            lim = j.find('limit')
            assert lim is not None and float(lim.get('effort')) > 0 and float(lim.get('velocity')) > 0
    assert text.count('lwr_description') >= 7  # each arm joint cites the public model


def test_reduced_model_structure() -> None:
    m = load_reduced_model()
    assert m.model.nq == m.model.nv == 10
    assert m.platform_idx.tolist() == [0, 1, 2] and m.arm_idx.tolist() == list(range(3, 10))
    names = [m.model.names[i] for i in range(1, m.model.njoints)]
    assert names == ['platform_x', 'platform_y', 'platform_z', *[f'lwr_joint_{i}' for i in range(1, 8)]]
    for f in ('hook', 'platform', 'arm_base', 'ee', *[f'lwr_link_{i}' for i in range(1, 8)]):
        assert m.model.existFrame(f), f
    np.testing.assert_allclose(m.model.armature[m.arm_idx], CFG.arm.armature)
    np.testing.assert_allclose(m.model.armature[m.platform_idx], 0.0)
    np.testing.assert_allclose(m.model.effortLimit[m.arm_idx], CFG.arm.torque_limit)
    np.testing.assert_allclose(m.model.velocityLimit[m.arm_idx], CFG.arm.velocity_limit)
    np.testing.assert_allclose(m.model.upperPositionLimit[m.arm_idx], CFG.arm.position_limit)


def test_full_model_structure() -> None:
    m = load_full_model()
    assert m.model.nq == 14
    assert m.pendulum_idx.tolist() == [0, 1, 2, 3] and m.platform_idx.tolist() == [4, 5, 6]
    assert m.arm_idx.tolist() == list(range(7, 14))


@pytest.mark.parametrize('loader,extra', [(load_reduced_model, 0.0), (load_full_model, None)])
def test_total_mass_equals_the_yaml(loader, extra) -> None:
    m = loader()
    total = sum(inertia.mass for inertia in m.model.inertias)
    expected = CFG.system_mass + (CFG.crane.hook_mass if extra is None else extra)
    assert total == pytest.approx(expected, rel=1e-12)
    assert CFG.arm.total_mass == pytest.approx(2.0 + 5 * 2.35 + 1.1 + 0.25 + CFG.arm.tool_mass)


def test_straight_arm_hangs_below_the_mount_by_the_link_lengths() -> None:
    m = load_reduced_model()
    d = m.model.createData()
    q = np.zeros(10)
    q[:3] = CFG.platform.nominal_position
    pin.framesForwardKinematics(m.model, d, q)
    ee = d.oMf[m.ee_frame].translation
    # arm straight down from D: 0.3105 + 0.40 + 0.39 + 0.078 (docs/design.md §5) + the TCP offset
    reach = 0.3105 + 0.40 + 0.39 + 0.078 + CFG.arm.tool_length
    expected = CFG.platform.nominal_position + CFG.platform.arm_mount_xyz + np.array([0, 0, -reach])
    np.testing.assert_allclose(ee, expected, atol=1e-12)
    # the flange points down: ee z axis = -hook z
    np.testing.assert_allclose(d.oMf[m.ee_frame].rotation[:, 2], [0, 0, -1], atol=1e-12)


def test_wrist_roll_axis_is_the_arm_axis_when_straight() -> None:
    # joints 1, 3, 5, 7 turn about the arm's own axis: with the arm straight they do not move the TCP
    m = load_reduced_model()
    d = m.model.createData()
    q0 = np.zeros(10)
    pin.framesForwardKinematics(m.model, d, q0)
    ee0 = d.oMf[m.ee_frame].translation.copy()
    for k in (0, 2, 4, 6):
        q = q0.copy()
        q[3 + k] = 0.7
        pin.framesForwardKinematics(m.model, d, q)
        np.testing.assert_allclose(d.oMf[m.ee_frame].translation, ee0, atol=1e-12)
    # joint 2 (axis -y in the base frame, which is flipped about x): +q2 swings the TCP towards -x
    q = q0.copy()
    q[4] = 0.3
    pin.framesForwardKinematics(m.model, d, q)
    assert d.oMf[m.ee_frame].translation[0] < ee0[0] - 0.1
    assert math.isclose(CFG.arm.position_limit[1], math.radians(120))


def test_robot_description_kinds() -> None:
    assert '<robot name="sam_reduced">' in robot_description('reduced')
    assert '<robot name="sam_full">' in robot_description('full')
    with pytest.raises(ModelError, match='unknown model kind'):
        robot_description('nope')


def test_missing_urdf_is_a_clear_error(tmp_path) -> None:
    with pytest.raises(ModelError, match='not found'):
        load_reduced_model(urdf=tmp_path / 'missing.urdf')
