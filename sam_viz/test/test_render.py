"""python -m sam_viz.render on small bags made here (sam_bags' writer, real sensor_msgs types): the
PNG, the printed scene against sam_viz.frames / sam_viz.foxglove_scene at the same state (and the
drawn cables and COM against the SceneUpdate the live view sends), the choice of the moment, and
the bad inputs (missing bag or topic, a time outside the bag, rejected samples)."""

from __future__ import annotations

import re
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from foxglove.messages import SceneUpdate
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

from sam_bags.analysis import system_com
from sam_bags.synthetic import write_joint_state_bag, write_synthetic_run
from sam_description import Rigging, load_config
from sam_viz import render
from sam_viz.foxglove_scene import ENTITY_CABLES, ENTITY_COM, ENTITY_HOOK, SceneModel, com_document, tilt_document
from sam_viz.frames import ARM_LINKS, Frames, tilt_angles

CFG = load_config()
MODEL = SceneModel(CFG)
FRAMES: Frames = MODEL.frames
RATE = 50.0
START_NS = 1_700_000_000_000_000_000
LATENCY_NS = 200_000  # write_synthetic_run's receive time after the stamp


@pytest.fixture(scope='module')
def synthetic(tmp_path_factory: pytest.TempPathFactory):
    path = tmp_path_factory.mktemp('render') / 'run'
    truth = write_synthetic_run(path, duration_s=2.0, rate_hz=RATE, compression='none', start_ns=START_NS,
                                latency_ns=LATENCY_NS, amplitude_m=0.05, topics=('winch', 'arm', 'imu'))
    return path, truth


def _png_size(path: Path) -> tuple[int, int]:
    head = path.read_bytes()[:24]
    assert head[:8] == b'\x89PNG\r\n\x1a\n'
    return struct.unpack('>II', head[16:24])


def _expected_scene(lengths, q, orientation):
    """The scene straight from sam_viz.frames and sam_viz.foxglove_scene."""
    x_p = FRAMES.platform_position(np.asarray(lengths, dtype=float))
    tilt = (0.0, 0.0) if orientation is None else tilt_angles(np.asarray(orientation, dtype=float))
    com = MODEL.com(x_p, np.asarray(q, dtype=float))
    return x_p, tilt, com, MODEL.cables(x_p, tilt)


def _printed(out: str, label: str) -> list[float]:
    line = next(l for l in out.splitlines() if l.strip().startswith(label))
    return [float(v) for v in re.findall(r'[-+]?\d+\.\d+', line.split(label, 1)[1])]


def test_the_picture_and_the_printed_scene_are_the_live_views_at_that_state(synthetic, tmp_path, capsys) -> None:
    path, truth = synthetic
    png = tmp_path / 'img' / 'view.png'
    assert render.main([str(path), '--at', '0.71', '--out', str(png)]) == 0
    out = capsys.readouterr().out
    w, h = _png_size(png)
    assert (w, h) == (round(render.FIGSIZE[0] * render.DPI), round(render.FIGSIZE[1] * render.DPI)) == (1200, 750)
    assert png.stat().st_size < 300_000
    # at 0.71 s the newest sample of every topic is the one received at 0.70 s: k = 35
    k = 35
    orientation = np.array([np.sin(truth.tilt[k] / 2), 0.0, 0.0, np.cos(truth.tilt[k] / 2)])
    x_p, tilt, com, cables = _expected_scene(truth.lengths[k], truth.q_arm[k], orientation)
    doc = com_document(com, 0)['offset_mm']
    tdoc = tilt_document(orientation, tilt, 0)
    assert 'rendered 0.710 s from the bag start (--at)' in out
    assert _printed(out, 'COM offset [mm]') == pytest.approx([doc['x'], doc['y'], doc['horizontal']], abs=6e-5)
    assert _printed(out, 'platform tilt [deg]')[:3] == pytest.approx(
        [tdoc['roll_deg'], tdoc['pitch_deg'], tdoc['tilt_deg']], abs=6e-5)
    assert _printed(out, 'platform x_p in hook [m]') == pytest.approx(x_p, abs=6e-7)
    assert f'wrote {png} (1200 x 750 px' in out
    # the values the picture is drawn from: exactly the live view's
    r = render.render(path, tmp_path / 'again.png', at=0.71, model=MODEL)
    s = r.scene
    assert s.t_winch == s.t_arm == s.t_imu == pytest.approx(0.70, abs=1e-9)
    assert np.array_equal(s.x_p, x_p) and s.tilt == tilt
    assert np.array_equal(s.com, com) and np.array_equal(s.cables, cables)
    assert s.com_doc['offset_mm'] == doc and s.tilt_doc['tilt_deg'] == tdoc['tilt_deg']
    # the platform position is the rigging FK's of the lengths the bag holds (the synthetic truth)
    assert np.allclose(s.x_p, truth.x_p[k], atol=1e-9)
    # the arm's chain: the frames' origins, in hook, as tf places them
    place = FRAMES.placements(x_p, truth.q_arm[k], tilt)
    for name in ('arm_base', *ARM_LINKS, 'ee'):
        assert np.array_equal(s.points[name], place['hook'].actInv(place[name]).translation)


def _decode_scene(scene: SceneUpdate):
    schema = SceneUpdate.get_schema()
    pool = descriptor_pool.DescriptorPool()
    for f in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name)).FromString(scene.encode())


def test_what_is_drawn_is_the_scene_update_the_live_view_sends(synthetic, tmp_path) -> None:
    path, _truth = synthetic
    s = render.render(path, tmp_path / 'v.png', at=1.3, model=MODEL).scene
    sent = _decode_scene(MODEL.scene(s.x_p, s.com, s.tilt, 0, ground_depth=render.DEFAULT_GROUND_DEPTH))
    ent = {e.id: e for e in sent.entities}
    lines = [[(p.x, p.y, p.z) for p in line.points] for line in ent[ENTITY_CABLES].lines]
    assert np.allclose(lines, s.cables, atol=1e-12)
    hook = [(p.x, p.y, p.z) for p in ent[ENTITY_HOOK].lines[0].points]
    assert np.allclose(hook, [(0, 0, 0), (0, 0, -render.DEFAULT_GROUND_DEPTH)])
    com = ent[ENTITY_COM]
    p = com.spheres[0].pose.position
    assert np.allclose((p.x, p.y, p.z), s.com, atol=1e-12)
    assert com.texts[0].text == s.label


def test_the_default_moment_is_the_middle_and_max_com_the_largest_offset(synthetic, tmp_path, capsys) -> None:
    path, truth = synthetic
    r = render.render(path, tmp_path / 'm.png', model=MODEL)
    duration = (len(truth.t) - 1) / RATE
    assert r.scene.t == pytest.approx(duration / 2) and r.scene.chosen == 'the middle of the bag'
    r = render.render(path, tmp_path / 'c.png', at='max-com', model=MODEL)
    com = system_com(MODEL.reduced, Rigging.from_config(CFG).fk(truth.lengths), truth.q_arm)
    k = int(np.argmax(np.hypot(com[:, 0], com[:, 1])))
    assert r.scene.t == pytest.approx(truth.t[k], abs=1e-9)
    assert r.scene.com == pytest.approx(com[k], abs=1e-12)
    assert np.array_equal(r.history.t_com, r.history.t_com[np.argsort(r.history.t_com)])
    assert len(r.history.t_com) == len(truth.t) and len(r.history.t_tilt) == len(truth.t)
    assert r.history.tilt_deg == pytest.approx(np.degrees(truth.tilt), abs=1e-9)


def test_a_time_outside_the_bag_or_no_bag_is_one_error_line(synthetic, tmp_path, capsys) -> None:
    path, _truth = synthetic
    for at in ('-0.5', '2.5', 'nan'):
        assert render.main([str(path), '--at', at, '--out', str(tmp_path / 'x.png')]) == 1
        err = capsys.readouterr().err
        assert err.startswith('ERROR: --at') and 'outside the bag (0 .. 1.980 s from its start)' in err, err
    assert not (tmp_path / 'x.png').exists()
    assert render.main([str(tmp_path / 'nothing'), '--out', str(tmp_path / 'x.png')]) == 1
    assert 'no such bag' in capsys.readouterr().err


def test_a_bag_without_the_arm_is_refused_naming_the_topic(tmp_path, capsys) -> None:
    path = tmp_path / 'no_arm'
    write_synthetic_run(path, duration_s=0.2, rate_hz=RATE, compression='none', topics=('winch', 'imu'))
    assert render.main([str(path), '--out', str(tmp_path / 'x.png')]) == 1
    err = capsys.readouterr().err
    assert err.startswith('ERROR: ') and 'no topic /sam/arm/joint_states (sensor_msgs/msg/JointState)' in err
    assert '/sam/winch/joint_states' in err  # what the bag has


def test_without_an_imu_the_platform_is_drawn_level(tmp_path, capsys) -> None:
    path = tmp_path / 'no_imu'
    truth = write_synthetic_run(path, duration_s=0.4, rate_hz=RATE, compression='none', topics=('winch', 'arm'))
    assert render.main([str(path), '--at', '0.1', '--out', str(tmp_path / 'x.png')]) == 0
    out = capsys.readouterr().out
    assert 'drawn level' in out and '/sam/platform/imu not in the bag' in out
    s = render.render(path, tmp_path / 'y.png', at=0.1, model=MODEL).scene
    _x_p, tilt, com, cables = _expected_scene(truth.lengths[5], truth.q_arm[5], None)
    assert s.tilt == (0.0, 0.0) == tilt and s.tilt_doc is None
    assert np.array_equal(s.com, com) and np.array_equal(s.cables, cables)


def _joint_state_bag(path: Path, lengths: np.ndarray, q: np.ndarray, rate: float = 10.0) -> None:
    write_joint_state_bag(path, lengths, q, rate_hz=rate, start_ns=START_NS)


def test_rejected_cable_lengths_are_skipped_as_the_live_view_holds_the_last_good_state(tmp_path, capsys) -> None:
    rig = Rigging.from_config(CFG)
    x_p = np.asarray(CFG.platform.nominal_position) + np.linspace(0, 0.02, 10)[:, None] * np.array([1.0, -0.5, 0.1])
    lengths = rig.ik(x_p).lengths
    lengths[4] = [np.nan, 0.9, 0.9]  # non-finite
    lengths[5] = [np.inf, 0.9, 0.9]
    lengths[6] = [0.1, 0.1, 3.0]  # no platform position: the spheres do not meet
    q = np.tile([0.1, -0.45, 0.2, -1.7, 0.0, -1.3, 0.3], (10, 1))
    q[8, 2] = np.nan
    path = tmp_path / 'bad'
    _joint_state_bag(path, lengths, q)
    for at, kw in ((0.45, 3), (0.55, 3), (0.65, 3), (0.75, 7)):
        s = render.render(path, tmp_path / 'x.png', at=at, model=MODEL).scene
        assert s.t_winch == pytest.approx(kw / 10.0)
        assert np.array_equal(s.x_p, FRAMES.platform_position(lengths[kw]))
        assert np.array_equal(s.com, MODEL.com(s.x_p, q[min(int(at * 10), 9)]))
        assert any(n.startswith(render.WINCH) for n in s.notes) == (kw != int(at * 10))
    assert render.main([str(path), '--at', '0.6', '--out', str(tmp_path / 'x.png')]) == 0
    out = capsys.readouterr().out
    assert ('note: /sam/winch/joint_states: the sample at 0.600 s is rejected (a non-finite cable length, or '
            'lengths with no platform position); drawn: the last good one, at 0.300 s') in out
    # a rejected arm sample: the one before it
    s = render.render(path, tmp_path / 'x.png', at=0.85, model=MODEL).scene
    assert s.t_arm == pytest.approx(0.7) and any('/sam/arm/joint_states: the sample at 0.800 s' in n for n in s.notes)
    # the history leaves the rejected samples out
    h = render.render(path, tmp_path / 'x.png', model=MODEL).history
    assert np.isfinite(h.com).all() and len(h.t_com) == 9


def test_no_good_sample_at_or_before_the_time_is_an_error(tmp_path, capsys) -> None:
    lengths = np.tile(Rigging.from_config(CFG).ik(np.asarray(CFG.platform.nominal_position)).lengths, (5, 1))
    lengths[:3] = np.nan
    path = tmp_path / 'bad_start'
    _joint_state_bag(path, lengths, np.zeros((5, 7)))
    assert render.main([str(path), '--at', '0.2', '--out', str(tmp_path / 'x.png')]) == 1
    err = capsys.readouterr().err
    assert err.startswith('ERROR: /sam/winch/joint_states: the cable lengths up to t = 0.200 s are all rejected')
    assert render.main([str(path), '--at', '0.3', '--out', str(tmp_path / 'x.png')]) == 0


def test_help_is_plain_text() -> None:
    r = subprocess.run([sys.executable, '-m', 'sam_viz.render', '--help'], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith('usage: python -m sam_viz.render')
    for text in ('--at SECONDS', 'middle', 'max-com', '--out PNG', 'docs/images/live_view.png', '/sam/platform/imu'):
        assert text in r.stdout
    for markup in ('``', ':class:', ':func:', ':mod:', ':meth:', '`'):
        assert markup not in r.stdout, markup
