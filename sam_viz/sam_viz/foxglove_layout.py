"""The Foxglove layout of the live view, ``sam_viz/layouts/sam_live.json``: built from the channel
names of :mod:`sam_viz.foxglove_scene` (plain Python, no rclpy).

The panels' configurations are written with foxglove-sdk's typed layout classes
(``foxglove.layouts``: the field names Foxglove reads) and put in Foxglove's layout file format
(``configById`` and the ``layout`` tree of splits), the one Foxglove's "Import from file" takes.

Every panel reads a topic that both the live server and a recorded bag have, except the scene,
the measured COM and the tilt, which the live server computes, and ``sam-foxglove-bag`` for a bag
(a file Foxglove opens together with it; sam_viz/README.md):

- 3D: the frames (``/sam/tf``: FrameTransforms live, tf2_msgs/TFMessage with ``/sam/tf_static`` in a
  bag), the model (a URDF layer on the topic ``/sam/robot_description``), the scene
  (``/sam/foxglove/scene``, live);
- the measured COM's offset from the hook vertical [mm] (``/sam/foxglove/com``, live) and the
  platform tilt [deg] (``/sam/foxglove/tilt``, live);
- the cable lengths [m] (``/sam/winch/joint_states.position``), the drives' CiA 402 states and
  currents (``/sam/winch/status.drives``), the controller's COM and its error [m]
  (``/sam/wbc/state``): the ROS topics' own message paths, so the same on a bag.

``python -m sam_viz.foxglove_layout --write`` rewrites the file; a test checks it is up to date.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import foxglove.layouts as fl
from sam_node import NAMESPACE

from .foxglove_scene import (
    COM_CHANNEL,
    DESCRIPTION_CHANNEL,
    SCENE_CHANNEL,
    STATUS_CHANNEL,
    TILT_CHANNEL,
    WBC_CHANNEL,
    WINCH_CHANNEL,
)

#: the layout file, in the source tree (installed to share/sam_viz/layouts)
LAYOUT_FILE = Path(__file__).resolve().parent.parent / 'layouts' / 'sam_live.json'
#: the namespace of the topics unless told otherwise (sam_node.NAMESPACE, absolute)
DEFAULT_NAMESPACE = f'/{NAMESPACE}'
COLORS = ('#e8590c', '#2f9e44', '#1971c2')
#: the key of a panel's own title in its configuration
TITLE = 'foxglovePanelTitle'


def installed_layout() -> Path | None:
    """The layout file this install has: the source tree's (an editable install), or
    ``share/sam_viz/layouts/sam_live.json`` of the install prefix (colcon); None if neither."""
    if LAYOUT_FILE.is_file():
        return LAYOUT_FILE
    for prefix in Path(__file__).resolve().parents:
        candidate = prefix / 'share' / 'sam_viz' / 'layouts' / LAYOUT_FILE.name
        if candidate.is_file():
            return candidate
    return None


def _config(obj: Any) -> dict[str, Any]:
    return json.loads(obj.to_json())


def _series(topic: str, fields: list[tuple[str, str]]) -> list[fl.PlotSeries]:
    return [fl.PlotSeries(value=f'{topic}.{path}', label=label, timestamp_method='receiveTime',
                          color=COLORS[k % len(COLORS)], enabled=True)
            for k, (path, label) in enumerate(fields)]


def panels(namespace: str = DEFAULT_NAMESPACE) -> dict[str, dict[str, Any]]:
    """{panel id: its configuration}, in the order the layout places them."""
    ns = namespace.rstrip('/')

    def topic(channel: str) -> str:
        return f'{ns}/{channel}'

    three_d = fl.ThreeDeeConfig(
        follow_tf='hook', follow_mode='follow-position',
        camera_state=fl.ThreeDeeCameraState(distance=5.0, perspective=True, phi=70.0, theta_offset=45.0,
                                            target_offset=(0.0, 0.0, -1.0)),
        topics={topic(SCENE_CHANNEL): fl.BaseRendererSceneUpdateTopicSettings(visible=True)},
        layers={'sam-urdf': fl.BaseRendererUrdfLayerSettings(
            visible=True, source_type='topic', topic=topic(DESCRIPTION_CHANNEL), display_mode='visual',
            frame_prefix='', label='SAM (robot_description)')})
    drives = [(f'drives[{i}].state_name', f'drive {i + 1}') for i in range(3)]
    return {
        '3D!sam-live': _config(three_d) | {TITLE: 'SAM under the hook'},
        'Plot!sam-com': _config(fl.PlotConfig(
            paths=_series(topic(COM_CHANNEL), [('offset_mm.x', 'x'), ('offset_mm.y', 'y'),
                                               ('offset_mm.horizontal', 'horizontal')]),
            show_legend=True, legend_display='top')) | {
            TITLE: 'measured COM from the hook vertical [mm] (live)'},
        'Plot!sam-tilt': _config(fl.PlotConfig(
            paths=_series(topic(TILT_CHANNEL), [('roll_deg', 'roll'), ('pitch_deg', 'pitch'), ('tilt_deg', 'tilt')]),
            show_legend=True, legend_display='top')) | {TITLE: 'platform tilt, IMU [deg] (live)'},
        'Plot!sam-cables': _config(fl.PlotConfig(
            paths=_series(topic(WINCH_CHANNEL), [(f'position[{i}]', f'cable {i + 1}') for i in range(3)]),
            show_legend=True, legend_display='top')) | {TITLE: 'cable lengths [m]'},
        'Plot!sam-currents': _config(fl.PlotConfig(
            paths=_series(topic(STATUS_CHANNEL), [(f'drives[{i}].current', f'drive {i + 1}') for i in range(3)]),
            show_legend=True, legend_display='top')) | {TITLE: 'motor currents [A]'},
        'StateTransitions!sam-drives': _config(fl.StateTransitionsConfig(
            paths=[fl.StateTransitionsSeries(value=f'{topic(STATUS_CHANNEL)}.{p}', label=label,
                                             timestamp_method='receiveTime') for p, label in drives]
            + [fl.StateTransitionsSeries(value=f'{topic(STATUS_CHANNEL)}.enabled', label='enabled',
                                         timestamp_method='receiveTime')])) | {
            TITLE: 'drive states (CiA 402)'},
        'Plot!sam-wbc-com': _config(fl.PlotConfig(
            paths=_series(topic(WBC_CHANNEL), [('com.x', 'COM x'), ('com.y', 'COM y'), ('com_error.x', 'error x')]),
            show_legend=True, legend_display='top')) | {TITLE: "controller's COM in hook [m] (wbc/state)"},
    }


def _split(first: Any, second: Any, direction: str, percent: float = 50.0) -> dict[str, Any]:
    return {'direction': direction, 'first': first, 'second': second, 'splitPercentage': percent}


def layout(namespace: str = DEFAULT_NAMESPACE) -> dict[str, Any]:
    """The layout document: the 3D panel on the left; on the right three rows of two panels (the
    COM and the tilt; the cables and the currents; the drive states and the controller's COM)."""
    config = panels(namespace)
    three_d, *plots = list(config)
    rows = [_split(plots[k], plots[k + 1], 'row') for k in range(0, len(plots), 2)]
    right = _split(rows[0], _split(rows[1], rows[2], 'column'), 'column', 100.0 / 3)
    return {
        'configById': config,
        'globalVariables': {},
        'userNodes': {},
        'playbackConfig': {'speed': 1.0},
        'layout': _split(three_d, right, 'row', 45.0),
    }


def layout_text(namespace: str = DEFAULT_NAMESPACE) -> str:
    return json.dumps(layout(namespace), indent=2, sort_keys=False) + '\n'


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog='python -m sam_viz.foxglove_layout', description=__doc__.split('\n')[0])
    p.add_argument('--write', action='store_true', help=f'write {LAYOUT_FILE.name} (else print it)')
    p.add_argument('--namespace', default=DEFAULT_NAMESPACE,
                   help=f'the robot namespace of the topics (default {DEFAULT_NAMESPACE})')
    a = p.parse_args(argv)
    text = layout_text(a.namespace)
    if a.write:
        LAYOUT_FILE.parent.mkdir(parents=True, exist_ok=True)
        LAYOUT_FILE.write_text(text)
        print(f'wrote {LAYOUT_FILE}')
    else:
        print(text, end='')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
