"""sam_viz.foxglove_scene and sam_viz.foxglove_layout without ROS: the scene against sam_description's
model, the refusal of non-finite input, and the layout file against the channels."""

from __future__ import annotations

import json
import math
from types import SimpleNamespace

import numpy as np
import pinocchio as pin
import pytest
from foxglove.messages import SceneUpdate

from sam_description import Rigging, load_config
from sam_description.model import load_reduced_model
from sam_viz import foxglove_layout
from sam_viz.foxglove_scene import (
    COM_CHANNEL,
    DESCRIPTION_CHANNEL,
    JSON_SCHEMAS,
    SCENE_CHANNEL,
    STATUS_CHANNEL,
    TILT_CHANNEL,
    WBC_CHANNEL,
    WINCH_CHANNEL,
    SceneModel,
    ViewInputError,
    com_document,
    encode_json,
    joint_state_document,
    tilt_document,
    winch_status_document,
)
from sam_viz.frames import tilt_angles

CFG = load_config()
RIG = Rigging.from_config(CFG)
MODEL = SceneModel(CFG)
X_P = np.array([0.04, -0.02, -0.88])
Q = np.array([0.1, -0.45, 0.2, -1.7, 0.0, -1.3, 0.3])


def test_the_cables_run_from_the_hook_to_the_attachment_points_of_the_rigging_fk() -> None:
    lengths = RIG.ik(X_P).lengths
    x_p = RIG.fk(lengths)
    cables = MODEL.cables(x_p)
    assert np.allclose(cables[:, 0], 0.0)  # every cable from A
    assert np.allclose(cables[:, 1], x_p + CFG.platform.attachments, atol=1e-12)
    assert np.allclose(np.linalg.norm(cables[:, 1] - cables[:, 0], axis=1), lengths, atol=1e-12)


def test_a_tilted_platform_turns_the_attachment_points_about_the_hook() -> None:
    tilt = (0.02, -0.03)
    cables = MODEL.cables(X_P, tilt)
    place = MODEL.frames.placements(X_P, np.zeros(7), tilt)
    for i, name in enumerate(('cable_attachment_1', 'cable_attachment_2', 'cable_attachment_3')):
        assert np.allclose(cables[i, 1], place['hook'].actInv(place[name]).translation, atol=1e-12)
    # the rigging is rigid: the cable lengths are those of the level platform
    assert np.allclose(np.linalg.norm(cables[:, 1], axis=1), RIG.ik(X_P).lengths, atol=1e-12)


def test_the_com_is_the_reduced_models() -> None:
    reduced = load_reduced_model(CFG)
    q = np.zeros(reduced.model.nq)
    q[reduced.platform_idx], q[reduced.arm_idx] = X_P, Q
    expected = pin.centerOfMass(reduced.model, reduced.model.createData(), q)
    assert np.allclose(MODEL.com(X_P, Q), expected, atol=1e-15)
    doc = com_document(expected, 5_000_000_123)
    assert doc['header']['stamp'] == {'sec': 5, 'nanosec': 123}
    assert doc['offset_mm']['x'] == pytest.approx(1e3 * expected[0])
    assert doc['offset_mm']['horizontal'] == pytest.approx(1e3 * math.hypot(expected[0], expected[1]))


def test_the_scene_encodes_with_every_entity() -> None:
    scene = MODEL.scene(X_P, MODEL.com(X_P, Q), (0.0, 0.0), 1, ground_depth=2.5, frame_prefix='sam2/')
    assert isinstance(scene, SceneUpdate)
    data = scene.encode()
    for text in (b'sam2/hook', b'cables', b'com', b'hook_vertical', b'from the hook vertical'):
        assert text in data
    with pytest.raises(ViewInputError):
        MODEL.scene(X_P, np.array([math.nan, 0.0, -1.0]), (0.0, 0.0), 1, ground_depth=2.5)


def _joint_state(position, velocity=(), effort=()):
    return SimpleNamespace(header=SimpleNamespace(frame_id=''), name=['winch_1', 'winch_2', 'winch_3'],
                           position=list(position), velocity=list(velocity), effort=list(effort))


def _drive(i, current=0.5, heartbeat_age=0.1):
    return SimpleNamespace(node_id=i, name=f'winch_{i}', nmt_state='OPERATIONAL', state=5,
                           state_name='OPERATION_ENABLED', statusword=0x0637, error_code=0, error_name='',
                           position_actual=100 * i, position_target=100 * i, current=current,
                           limit_negative=False, limit_positive=False, heartbeat_age=heartbeat_age)


def test_non_finite_numbers_are_refused() -> None:
    with pytest.raises(ViewInputError, match='position'):
        joint_state_document(_joint_state([0.8, math.nan, 0.8]), 0)
    with pytest.raises(ViewInputError, match='effort'):
        joint_state_document(_joint_state([0.8, 0.8, 0.8], effort=[0.0, math.inf, 0.0]), 0)
    status = SimpleNamespace(header=SimpleNamespace(frame_id=''), drives=[_drive(1), _drive(2, current=math.nan)],
                             enabled=True, holding=False, bus_load=0.3, message='')
    with pytest.raises(ViewInputError, match='winch_2 current'):
        winch_status_document(status, 0)
    with pytest.raises(ViewInputError):
        tilt_document(np.array([0.0, 0.0, 0.0, 1.0]), (math.nan, 0.0), 0)
    with pytest.raises(ValueError):
        encode_json({'a': math.nan})


def test_a_drive_never_heard_has_a_null_heartbeat_age() -> None:
    status = SimpleNamespace(header=SimpleNamespace(frame_id=''), drives=[_drive(1, heartbeat_age=math.inf)],
                             enabled=False, holding=True, bus_load=0.3, message='waiting')
    doc = winch_status_document(status, 0)
    assert doc['drives'][0]['heartbeat_age'] is None
    json.loads(encode_json(doc))
    bad = SimpleNamespace(header=SimpleNamespace(frame_id=''), drives=[_drive(1, heartbeat_age=math.nan)],
                          enabled=False, holding=True, bus_load=0.3, message='')
    with pytest.raises(ViewInputError, match='heartbeat_age'):
        winch_status_document(bad, 0)


def test_the_tilt_document_has_the_models_roll_and_pitch() -> None:
    quat = pin.Quaternion(pin.rpy.rpyToMatrix(0.02, -0.03, 0.4)).coeffs()
    roll, pitch = tilt_angles(quat)
    doc = tilt_document(quat, (roll, pitch), 0)
    assert doc['roll_deg'] == pytest.approx(math.degrees(roll))
    assert doc['pitch_deg'] == pytest.approx(math.degrees(pitch))
    # the angle between the platform's z axis and the vertical: the yaw does not count
    z = pin.rpy.rpyToMatrix(0.02, -0.03, 0.4)[:, 2]
    assert doc['tilt_deg'] == pytest.approx(math.degrees(math.acos(z[2])), abs=1e-9)


def test_the_layout_file_is_up_to_date() -> None:
    assert foxglove_layout.LAYOUT_FILE.read_text() == foxglove_layout.layout_text(), (
        'regenerate it: python -m sam_viz.foxglove_layout --write')
    assert foxglove_layout.installed_layout() == foxglove_layout.LAYOUT_FILE  # the editable install's


def _paths(doc: dict) -> list[str]:
    out = []
    for panel in doc['configById'].values():
        out += [p['value'] for p in panel.get('paths', [])]
    return out


def test_the_layout_reads_the_live_channels_and_the_bag_topics() -> None:
    doc = json.loads(foxglove_layout.LAYOUT_FILE.read_text())
    channels = {f'/sam/{c}' for c in (COM_CHANNEL, TILT_CHANNEL, WINCH_CHANNEL, STATUS_CHANNEL, WBC_CHANNEL)}
    topics = {p.split('.')[0] for p in _paths(doc)}
    assert topics == channels
    # the panels on ROS topics of a bag: the live channels that mirror them carry the same field names
    props = {c: JSON_SCHEMAS[c][1]['properties'] for c in (WINCH_CHANNEL, STATUS_CHANNEL, WBC_CHANNEL)}
    for path in _paths(doc):
        topic, field = path.split('.', 1)
        channel = topic.removeprefix('/sam/')
        if channel in props:
            assert field.split('[')[0].split('.')[0] in props[channel], path
    three_d = doc['configById']['3D!sam-live']
    assert three_d['layers']['sam-urdf']['topic'] == f'/sam/{DESCRIPTION_CHANNEL}'
    assert f'/sam/{SCENE_CHANNEL}' in three_d['topics']
    assert JSON_SCHEMAS[DESCRIPTION_CHANNEL][0] == 'std_msgs/msg/String'  # what the URDF layer reads
    # every panel of the tree has a configuration
    def leaves(node):
        return [node] if isinstance(node, str) else leaves(node['first']) + leaves(node['second'])
    assert sorted(leaves(doc['layout'])) == sorted(doc['configById'])
