"""The live view on the demo's graph: a Foxglove client receives the scene and the plots.

The simulation-time graph as ``make demo`` runs it (every node a process, sam-state-publisher
among them, recording) runs a short experiment 1 with ``sam-foxglove`` beside it. A client of the
Foxglove WebSocket protocol (:class:`sam_viz.foxglove_client.FoxgloveClient`, decoding with the
schemas the server advertises) subscribes to the 3D and plot channels. What must hold:

- every channel of the layout carries messages while the graph runs;
- the frames are the model's tree (``world`` down to ``ee`` and the cable attachments), stamped
  on the graph's clock (simulation time, not the wall clock);
- the platform the viewer draws is the rigging FK of the cable lengths the bag holds at that moment
  (read with ``mcap``), and the COM plot is finite and near the hook vertical (the COM task
  keeps it there);
- the bag holds ``/sam/tf``, ``/sam/tf_static`` and ``/sam/robot_description``, so Foxglove opening
  the bag shows the same model and frames;
- with ``sam-foxglove-bag``'s view file beside it, every topic the layout reads has messages in the
  bag or in that file (both read with ``mcap``): the layout works on the bag.
"""

from __future__ import annotations

import bisect
import math
import socket
import time
from pathlib import Path

import numpy as np
import pytest

from sam_bringup.graph import Graph, Monitor, RunConfig, start_closed_loop, wait_exit

pytestmark = [pytest.mark.ros, pytest.mark.system, pytest.mark.timeout(600)]

SIM_END_S = 5.0
TRAJECTORY = ['-p', 'shape:=lateral', '-p', 'amplitude_m:=0.05', '-p', 'duration_s:=3.0', '-p', 'repetitions:=1',
              '-p', 'start_delay_s:=0.2', '-p', 'hold_final:=false', '-p', 'use_sim_time:=true']
CHANNELS = ('/sam/tf', '/sam/robot_description', '/sam/foxglove/scene', '/sam/foxglove/com', '/sam/foxglove/tilt',
            '/sam/winch/joint_states', '/sam/winch/status', '/sam/wbc/state')


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


def _bag_messages(bag: Path) -> dict[str, list[tuple[int, object]]]:
    """topic -> [(header stamp [ns] or log time, decoded)] of the bag, read with mcap / mcap_ros2."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out: dict[str, list[tuple[int, object]]] = {}
    for f in sorted(bag.glob('*.mcap')):
        with f.open('rb') as fh:
            for _s, channel, message, decoded in make_reader(fh, decoder_factories=[DecoderFactory()]) \
                    .iter_decoded_messages():
                header = getattr(decoded, 'header', None)
                t = (header.stamp.sec * 1_000_000_000 + header.stamp.nanosec) if header else message.log_time
                out.setdefault(channel.topic, []).append((t, decoded))
    return out


def test_a_foxglove_client_sees_the_running_graph(tmp_path: Path, monitor: Monitor) -> None:
    from sam_description import Rigging
    from sam_viz.foxglove_client import FoxgloveClient
    from sam_viz.frames import ARM_LINKS, ATTACHMENTS

    port = _free_port()
    bag = tmp_path / 'bag'
    with Graph(tmp_path / 'logs', say=lambda m: None) as g:
        view = g.start('sam-foxglove', '--ros-args', '-p', 'use_sim_time:=true', '-p', f'port:={port}',
                       name='sam-foxglove', ready='Foxglove WebSocket server on', timeout=120.0)
        g.start('sam-trajectory', '--ros-args', *TRAJECTORY, name='sam-trajectory', ready=r"trajectory '")
        procs = start_closed_loop(g, RunConfig('live', sim={'duration_s': SIM_END_S}), bag, monitor, timeout=180)
        assert 'state_publisher' in procs, sorted(procs)
        with FoxgloveClient(port) as c:
            c.wait_for_channels(CHANNELS, timeout=30.0)
            c.subscribe(CHANNELS)
            deadline = time.monotonic() + 300.0
            while procs['sim'].alive():  # the run: every message the view sends meanwhile
                assert time.monotonic() < deadline, 'the simulation to end'
                c.poll(timeout=0.1)
            c.poll(timeout=1.0)
        assert wait_exit(procs['sim'], 60) == 0, procs['sim'].output()[-2000:]
        g.stop(procs['record'])
        view_out = view.output()
        g.stop_all()
    assert 'Traceback' not in view_out, view_out[-3000:]

    # the frames: the model's tree from world, stamped on simulation time
    parents: dict[str, str] = {}
    stamps: list[int] = []
    for stamp, msg in c.messages['/sam/tf']:
        stamps.append(stamp)
        for t in msg.transforms:
            parents[t.child_frame_id] = t.parent_frame_id
            v = (t.translation.x, t.translation.y, t.translation.z, t.rotation.x, t.rotation.y, t.rotation.z,
                 t.rotation.w)
            assert all(math.isfinite(x) for x in v), t
    chain = ['ee', ARM_LINKS[-1]]
    while chain[-1] != 'world':
        assert chain[-1] in parents, (chain, parents)
        chain.append(parents[chain[-1]])
    assert chain[::-1] == ['world', 'hook', 'platform', 'arm_base', *ARM_LINKS, 'ee'], chain
    assert all(parents.get(a) == 'platform' for a in ATTACHMENTS), parents
    for topic in ('/sam/tf', '/sam/foxglove/scene', '/sam/foxglove/com', '/sam/winch/joint_states'):
        ts = [s for s, _ in c.messages[topic]]
        assert 0 <= min(ts) and max(ts) <= (SIM_END_S + 1.0) * 1e9, (topic, min(ts), max(ts))
    assert '<robot' in c.messages['/sam/robot_description'][-1][1]['data']

    # the drawn platform is the rigging FK of cable lengths the bag holds from the 0.1 s up to the
    # frames' stamp (the publisher's newest winch sample at its tick; its arm sample may be newer),
    # turned about the hook A by the platform's tilt: as far from A as the FK position, in a
    # direction at most the tilt bound away from it
    recorded = _bag_messages(bag)
    for topic in ('/sam/tf', '/sam/tf_static', '/sam/robot_description'):
        assert recorded.get(topic), (topic, sorted(recorded))
    rig = Rigging.from_config()
    winch = sorted((t, rig.fk(np.array(m.position))) for t, m in recorded['/sam/winch/joint_states'])
    times = [t for t, _ in winch]
    compared = 0
    for stamp, msg in c.messages['/sam/tf']:
        t = next((t for t in msg.transforms if t.child_frame_id == 'platform'), None)
        if t is None:
            continue
        drawn = np.array([t.translation.x, t.translation.y, t.translation.z])
        near = winch[bisect.bisect_left(times, stamp - 100_000_000):bisect.bisect_right(times, stamp)]
        assert near, (stamp, times[:3])
        x_p = min((x for _t, x in near), key=lambda x: abs(np.linalg.norm(drawn) - np.linalg.norm(x)))
        assert abs(np.linalg.norm(drawn) - np.linalg.norm(x_p)) < 1e-7, (stamp, drawn, x_p)
        turn = math.degrees(math.acos(min(1.0, drawn @ x_p / (np.linalg.norm(drawn) * np.linalg.norm(x_p)))))
        assert turn < 0.1, (stamp, drawn, x_p, turn)
        compared += 1
    assert compared >= 3, compared

    # the plots
    for _s, doc in c.messages['/sam/foxglove/com']:
        assert math.isfinite(doc['offset_mm']['horizontal']) and doc['offset_mm']['horizontal'] < 5.0, doc
    for _s, doc in c.messages['/sam/foxglove/tilt']:
        assert math.isfinite(doc['tilt_deg']) and doc['tilt_deg'] < 0.5, doc
    states = {d['state_name'] for _s, doc in c.messages['/sam/winch/status'] for d in doc['drives']}
    assert states == {'OPERATION ENABLED'}, states  # every drive enabled through the run
    cables = [e for _s, scene in c.messages['/sam/foxglove/scene'] for e in scene.entities if e.id == 'cables']
    assert cables and all(len(e.lines) == 3 for e in cables), len(cables)

    # the layout on the bag: every topic a panel reads is in the bag or in sam-foxglove-bag's file
    import json
    import subprocess

    from mcap.reader import make_reader
    from sam_node.testing import venv_bin
    from sam_viz.foxglove_layout import layout

    r = subprocess.run([str(venv_bin('sam-foxglove-bag')), str(bag)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    view_file = bag / 'foxglove_view.mcap'
    counts: dict[str, int] = {}
    for f in (*sorted(f for f in bag.glob('*.mcap') if f != view_file), view_file):
        with f.open('rb') as fh:
            for _s, channel, _m in make_reader(fh).iter_messages():
                counts[channel.topic] = counts.get(channel.topic, 0) + 1
    text = json.dumps(layout())
    for topic in ('/sam/foxglove/scene', '/sam/foxglove/com', '/sam/foxglove/tilt', '/sam/robot_description',
                  '/sam/winch/joint_states', '/sam/winch/status', '/sam/wbc/state'):
        assert topic in text, topic  # the layout reads it ...
        assert counts.get(topic, 0) > 0, (topic, sorted(counts))  # ... and the bag or the view file has it
