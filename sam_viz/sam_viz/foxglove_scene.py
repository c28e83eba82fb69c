"""What ``sam-foxglove`` shows, as Foxglove messages and JSON documents: plain Python, no rclpy.

Numbers in (numpy arrays, floats, message-like objects read by attribute), Foxglove messages
(``foxglove.messages``, protobuf on the wire) or JSON-ready dicts out. The node
(:mod:`sam_viz.foxglove_view`) takes the inputs from ROS and hands these to the server.

Every quantity comes from sam_description's model through the code that already computes it:

- the platform position x_p: :meth:`sam_viz.frames.Frames.platform_position` (Rigging FK of the
  measured cable lengths), its tilt about the hook :func:`sam_viz.frames.tilt_angles` of the IMU;
- the cable attachment points and the hook A: :meth:`sam_viz.frames.Frames.placements` (Pinocchio
  FK of the full model, the same placements ``tf`` carries);
- the system COM in ``hook``: :func:`sam_bags.analysis.system_com` on the reduced model (what
  ``sam-analyze`` computes from a bag: FK platform position and measured arm joints; the platform
  level, as the controller's model has it);
- the tilt angle (body z from the vertical): :func:`sam_bags.analysis.tilt_from_quaternion`.

The scene is drawn in the frame ``hook`` (A, gravity aligned, z up): the three cables from A to
the attachment points a_i, the hook vertical from A down to the ground plane, the COM, its
vertical and its ground projection. The ground is the horizontal plane ``ground_depth`` below A
(nothing on the robot measures the ground: a viewer's parameter).

Nothing non-finite leaves this module: :class:`ViewInputError` refuses an input with a NaN or an
Inf in a number the view uses, and the JSON documents are encoded with ``allow_nan=False``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from foxglove import Schema
from foxglove.messages import (
    Color,
    CylinderPrimitive,
    FrameTransform,
    FrameTransforms,
    LinePrimitive,
    LinePrimitiveLineType,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    SpherePrimitive,
    TextPrimitive,
    Timestamp,
    Vector3,
)

from sam_bags.analysis import system_com, tilt_from_quaternion
from sam_description import SamConfig, load_config
from sam_description.model import SamModel, load_reduced_model

from .frames import ATTACHMENTS, Frames

# ---------------------------------------------------------------------- channels
#: the Foxglove channels, relative to the node's namespace (``/sam/...`` by default)
TF_CHANNEL = 'tf'  #: foxglove.FrameTransforms: the transforms of ``tf`` and ``tf_static``
DESCRIPTION_CHANNEL = 'robot_description'  #: JSON ``{"data": urdf}``, schema name std_msgs/msg/String
SCENE_CHANNEL = 'foxglove/scene'  #: foxglove.SceneUpdate: cables, COM, hook vertical
COM_CHANNEL = 'foxglove/com'  #: JSON: the measured COM's offset from the hook vertical
TILT_CHANNEL = 'foxglove/tilt'  #: JSON: the platform's roll, pitch and tilt from its IMU
WINCH_CHANNEL = 'winch/joint_states'  #: JSON mirror of the ROS topic (its field names)
STATUS_CHANNEL = 'winch/status'  #: JSON mirror of the ROS topic (its field names)
WBC_CHANNEL = 'wbc/state'  #: JSON mirror of the ROS topic (a subset of its fields)

#: the scene's entity ids
ENTITY_CABLES, ENTITY_COM, ENTITY_HOOK = 'cables', 'com', 'hook_vertical'

_NUM = {'type': 'number'}
_INT = {'type': 'integer'}
_BOOL = {'type': 'boolean'}
_STR = {'type': 'string'}
_VEC3 = {'type': 'object', 'properties': {'x': _NUM, 'y': _NUM, 'z': _NUM}}
_STAMP = {'type': 'object', 'properties': {'sec': _INT, 'nanosec': _INT}}
_HEADER = {'type': 'object', 'properties': {'stamp': _STAMP, 'frame_id': _STR}}


def _obj(**props: Any) -> dict[str, Any]:
    return {'type': 'object', 'properties': props}


def _array(items: dict[str, Any]) -> dict[str, Any]:
    return {'type': 'array', 'items': items}


#: channel -> (schema name, JSON schema) of the JSON channels
JSON_SCHEMAS: dict[str, tuple[str, dict[str, Any]]] = {
    DESCRIPTION_CHANNEL: ('std_msgs/msg/String', _obj(data=_STR)),
    COM_CHANNEL: ('sam_viz/ComOffset', _obj(
        header=_HEADER, com=_VEC3, offset_mm=_obj(x=_NUM, y=_NUM, horizontal=_NUM))),
    TILT_CHANNEL: ('sam_viz/PlatformTilt', _obj(header=_HEADER, roll_deg=_NUM, pitch_deg=_NUM, tilt_deg=_NUM)),
    WINCH_CHANNEL: ('sensor_msgs/msg/JointState', _obj(
        header=_HEADER, name=_array(_STR), position=_array(_NUM), velocity=_array(_NUM), effort=_array(_NUM))),
    STATUS_CHANNEL: ('sam_msgs/msg/WinchStatus', _obj(
        header=_HEADER, enabled=_BOOL, holding=_BOOL, bus_load=_NUM, message=_STR,
        drives=_array(_obj(node_id=_INT, name=_STR, nmt_state=_STR, state=_INT, state_name=_STR, statusword=_INT,
                           error_code=_INT, error_name=_STR, position_actual=_INT, position_target=_INT,
                           current=_NUM, limit_negative=_BOOL, limit_positive=_BOOL,
                           heartbeat_age={'type': ['number', 'null']})))),
    WBC_CHANNEL: ('sam_msgs/msg/WbcState', _obj(
        header=_HEADER, com=_VEC3, com_target=_VEC3, com_error=_VEC3, platform_position=_VEC3,
        ee_error=_array(_NUM), sigma_min=_NUM, compute_time=_NUM, holding=_BOOL)),
}


def json_schema(channel: str) -> Schema:
    """The foxglove Schema of a JSON channel (:data:`JSON_SCHEMAS`)."""
    name, schema = JSON_SCHEMAS[channel]
    return Schema(name=name, encoding='jsonschema', data=json.dumps(schema).encode())


def encode_json(doc: Mapping[str, Any]) -> bytes:
    """The JSON bytes of a document; a non-finite number raises ValueError (it never reaches a viewer)."""
    return json.dumps(doc, allow_nan=False, separators=(',', ':')).encode()


# ---------------------------------------------------------------------- checks
class ViewInputError(ValueError):
    """An input the view does not take (a non-finite number, a wrong shape)."""


def finite(name: str, values: Iterable[float]) -> list[float]:
    """``values`` as a list of floats, or ViewInputError naming ``name`` if one is NaN or Inf."""
    out = [float(v) for v in values]
    if not all(math.isfinite(v) for v in out):
        msg = f'{name}: non-finite value in {out}'
        raise ViewInputError(msg)
    return out


def header(stamp_ns: int, frame_id: str = '') -> dict[str, Any]:
    return {'stamp': {'sec': stamp_ns // 1_000_000_000, 'nanosec': stamp_ns % 1_000_000_000}, 'frame_id': frame_id}


def timestamp(stamp_ns: int) -> Timestamp:
    return Timestamp(sec=stamp_ns // 1_000_000_000, nsec=stamp_ns % 1_000_000_000)


def _vec(v: Any) -> dict[str, float]:
    return {'x': float(v.x), 'y': float(v.y), 'z': float(v.z)}


# ---------------------------------------------------------------------- plots
def com_document(com: np.ndarray, stamp_ns: int, frame_id: str = 'hook') -> dict[str, Any]:
    """COM_CHANNEL: the system COM (3,) [m] in ``hook`` and its offset from the hook vertical [mm]."""
    x, y, z = finite('com', com)
    return {'header': header(stamp_ns, frame_id), 'com': {'x': x, 'y': y, 'z': z},
            'offset_mm': {'x': 1e3 * x, 'y': 1e3 * y, 'horizontal': 1e3 * math.hypot(x, y)}}


def tilt_document(orientation: np.ndarray, roll_pitch: tuple[float, float], stamp_ns: int) -> dict[str, Any]:
    """TILT_CHANNEL: the model's roll and pitch about A (:func:`sam_viz.frames.tilt_angles`) and the
    angle between the platform's z axis and the vertical, from an IMU quaternion (x, y, z, w) [deg]."""
    roll, pitch = finite('roll, pitch', roll_pitch)
    (tilt,) = finite('tilt', np.atleast_1d(tilt_from_quaternion(np.asarray(orientation, dtype=float)[None]))[:1])
    return {'header': header(stamp_ns), 'roll_deg': math.degrees(roll), 'pitch_deg': math.degrees(pitch),
            'tilt_deg': math.degrees(tilt)}


def joint_state_document(msg: Any, stamp_ns: int) -> dict[str, Any]:
    """WINCH_CHANNEL: a sensor_msgs/JointState's fields, every number checked finite."""
    return {'header': header(stamp_ns, msg.header.frame_id), 'name': [str(n) for n in msg.name],
            'position': finite('position', msg.position), 'velocity': finite('velocity', msg.velocity),
            'effort': finite('effort', msg.effort)}


def winch_status_document(msg: Any, stamp_ns: int) -> dict[str, Any]:
    """STATUS_CHANNEL: a sam_msgs/WinchStatus's fields. ``heartbeat_age`` +Inf (never heard) is
    ``null``; any other non-finite number refuses the message."""
    drives = []
    for d in msg.drives:
        (current,) = finite(f'drive {d.name} current', [d.current])
        age = float(d.heartbeat_age)
        if age == math.inf:
            age_out: float | None = None
        else:
            (age_out,) = finite(f'drive {d.name} heartbeat_age', [age])
        drives.append({'node_id': int(d.node_id), 'name': str(d.name), 'nmt_state': str(d.nmt_state),
                       'state': int(d.state), 'state_name': str(d.state_name), 'statusword': int(d.statusword),
                       'error_code': int(d.error_code), 'error_name': str(d.error_name),
                       'position_actual': int(d.position_actual), 'position_target': int(d.position_target),
                       'current': current, 'limit_negative': bool(d.limit_negative),
                       'limit_positive': bool(d.limit_positive), 'heartbeat_age': age_out})
    (bus_load,) = finite('bus_load', [msg.bus_load])
    return {'header': header(stamp_ns, msg.header.frame_id), 'drives': drives, 'enabled': bool(msg.enabled),
            'holding': bool(msg.holding), 'bus_load': bus_load, 'message': str(msg.message)}


def wbc_state_document(msg: Any, stamp_ns: int) -> dict[str, Any]:
    """WBC_CHANNEL: the COM, its target and error, the platform position, the EE error, sigma_min,
    the compute time and ``holding`` of a sam_msgs/WbcState, every number checked finite."""
    doc: dict[str, Any] = {'header': header(stamp_ns, msg.header.frame_id)}
    for f in ('com', 'com_target', 'com_error', 'platform_position'):
        v = getattr(msg, f)
        doc[f] = dict(zip('xyz', finite(f, (v.x, v.y, v.z)), strict=True))
    doc['ee_error'] = finite('ee_error', msg.ee_error)
    (doc['sigma_min'],) = finite('sigma_min', [msg.sigma_min])
    (doc['compute_time'],) = finite('compute_time', [msg.compute_time])
    doc['holding'] = bool(msg.holding)
    return doc


# ---------------------------------------------------------------------- frames
@dataclass(frozen=True)
class Transform:
    """One received transform parent -> child, as ``tf`` carries it."""

    parent: str
    child: str
    translation: tuple[float, float, float]
    rotation: tuple[float, float, float, float]  #: (x, y, z, w)
    stamp_ns: int


def transforms_from(tf_msg: Any) -> list[Transform]:
    """The transforms of a tf2_msgs/TFMessage-like object, or ViewInputError if one is not finite
    (or its rotation is no unit quaternion)."""
    out = []
    for t in tf_msg.transforms:
        tr, r = t.transform.translation, t.transform.rotation
        xyz = finite(f'{t.child_frame_id} translation', (tr.x, tr.y, tr.z))
        q = finite(f'{t.child_frame_id} rotation', (r.x, r.y, r.z, r.w))
        if abs(math.sqrt(sum(c * c for c in q)) - 1.0) > 1e-3:
            msg = f'{t.child_frame_id} rotation {q}: not a unit quaternion'
            raise ViewInputError(msg)
        stamp = int(t.header.stamp.sec) * 1_000_000_000 + int(t.header.stamp.nanosec)
        out.append(Transform(str(t.header.frame_id), str(t.child_frame_id), tuple(xyz), tuple(q), stamp))
    return out


def _frame_transform(t: Transform, stamp_ns: int) -> FrameTransform:
    return FrameTransform(timestamp=timestamp(stamp_ns), parent_frame_id=t.parent, child_frame_id=t.child,
                          translation=Vector3(x=t.translation[0], y=t.translation[1], z=t.translation[2]),
                          rotation=Quaternion(x=t.rotation[0], y=t.rotation[1], z=t.rotation[2], w=t.rotation[3]))


def frame_transforms(dynamic: Iterable[Transform], static: Iterable[Transform] = (),
                     static_stamp_ns: int = 0) -> FrameTransforms:
    """foxglove.FrameTransforms: the ``dynamic`` transforms each with its own stamp, the ``static``
    ones stamped ``static_stamp_ns`` (they are sent again with every message, so that a viewer
    that connects late has the whole tree, at the time of the moving ones)."""
    return FrameTransforms(transforms=[*(_frame_transform(t, t.stamp_ns) for t in dynamic),
                                       *(_frame_transform(t, static_stamp_ns) for t in static)])


# ---------------------------------------------------------------------- scene
#: the scene's colours (r, g, b, a), 0..1 (also :mod:`sam_viz.render`'s)
CABLE_RGBA = (1.0, 0.6, 0.1, 1.0)
COM_RGBA = (0.9, 0.1, 0.1, 1.0)
HOOK_RGBA = (0.2, 0.6, 1.0, 1.0)
CABLE_COLOR = Color(r=CABLE_RGBA[0], g=CABLE_RGBA[1], b=CABLE_RGBA[2], a=CABLE_RGBA[3])
COM_COLOR = Color(r=COM_RGBA[0], g=COM_RGBA[1], b=COM_RGBA[2], a=COM_RGBA[3])
HOOK_COLOR = Color(r=HOOK_RGBA[0], g=HOOK_RGBA[1], b=HOOK_RGBA[2], a=HOOK_RGBA[3])
_IDENTITY = Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)


def com_label(com: Sequence[float]) -> str:
    """The COM's label in the scene: its horizontal offset from the hook vertical [mm]."""
    return f'COM {1e3 * math.hypot(float(com[0]), float(com[1])):.2f} mm from the hook vertical'


def _pose(p: Sequence[float]) -> Pose:
    return Pose(position=Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2])), orientation=_IDENTITY)


def _line(points: Sequence[Sequence[float]], color: Color, thickness: float) -> LinePrimitive:
    return LinePrimitive(type=LinePrimitiveLineType.LineStrip, pose=_pose((0.0, 0.0, 0.0)), thickness=thickness,
                         scale_invariant=False, points=[Point3(x=float(p[0]), y=float(p[1]), z=float(p[2]))
                                                        for p in points], color=color)


def _disc(center: Sequence[float], diameter: float, color: Color) -> CylinderPrimitive:
    return CylinderPrimitive(pose=_pose(center), size=Vector3(x=diameter, y=diameter, z=0.005),
                             bottom_scale=1.0, top_scale=1.0, color=color)


class SceneModel:
    """The model the view draws from: sam_description's full model (frames, rigging) and reduced
    model (the COM), loaded once."""

    def __init__(self, config: SamConfig | None = None, frames: Frames | None = None,
                 reduced: SamModel | None = None) -> None:
        self.config = config if config is not None else load_config()
        self.frames = frames if frames is not None else Frames(self.config)
        self.reduced = reduced if reduced is not None else load_reduced_model(self.config)

    def com(self, x_p: np.ndarray, q_arm: np.ndarray) -> np.ndarray:
        """The system COM (3,) [m] in ``hook`` at platform position x_p and arm joints q_arm, by
        :func:`sam_bags.analysis.system_com` (sam-analyze's COM)."""
        x = np.asarray(finite('x_p', x_p))
        q = np.asarray(finite('q_arm', q_arm))
        return system_com(self.reduced, x[None], q[None])[0]

    def cables(self, x_p: np.ndarray, tilt: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
        """(3, 2, 3): cable i from the hook A (the origin of ``hook``) to the attachment point a_i, in
        ``hook`` [m], at platform position x_p and tilt (roll, pitch) about A."""
        place = self.frames.placements(x_p, np.zeros(7), tilt)
        hook = place['hook']
        out = np.zeros((3, 2, 3))
        for i, name in enumerate(ATTACHMENTS):
            out[i, 1] = hook.actInv(place[name]).translation
        return out

    def scene(self, x_p: np.ndarray, com: np.ndarray | None, tilt: tuple[float, float], stamp_ns: int, *,
              ground_depth: float, frame_prefix: str = '') -> SceneUpdate:
        """foxglove.SceneUpdate in ``{frame_prefix}hook``: the cables, the hook vertical down to the
        ground ``ground_depth`` [m] below A, and (with a COM) the COM, its vertical and its ground
        projection, labelled with its horizontal offset."""
        frame = frame_prefix + 'hook'
        stamp = timestamp(stamp_ns)
        cables = self.cables(x_p, tilt)
        if not np.isfinite(cables).all():
            msg = 'non-finite cable end points'
            raise ViewInputError(msg)
        ground = -float(ground_depth)
        entities = [
            SceneEntity(timestamp=stamp, frame_id=frame, id=ENTITY_CABLES, frame_locked=True,
                        lines=[_line(c, CABLE_COLOR, 0.01) for c in cables]),
            SceneEntity(timestamp=stamp, frame_id=frame, id=ENTITY_HOOK, frame_locked=True,
                        lines=[_line(((0.0, 0.0, 0.0), (0.0, 0.0, ground)), HOOK_COLOR, 0.004)],
                        cylinders=[_disc((0.0, 0.0, ground), 0.06, HOOK_COLOR)]),
        ]
        if com is not None:
            x, y, z = finite('com', com)
            entities.append(SceneEntity(
                timestamp=stamp, frame_id=frame, id=ENTITY_COM, frame_locked=True,
                spheres=[SpherePrimitive(pose=_pose((x, y, z)), size=Vector3(x=0.05, y=0.05, z=0.05), color=COM_COLOR)],
                lines=[_line(((x, y, z), (x, y, ground)), COM_COLOR, 0.003)],
                cylinders=[_disc((x, y, ground), 0.04, COM_COLOR)],
                texts=[TextPrimitive(pose=_pose((x, y, ground + 0.05)), billboard=True, font_size=14.0,
                                     scale_invariant=True, color=COM_COLOR,
                                     text=com_label((x, y, z)))]))
        return SceneUpdate(entities=entities)
