"""sam-foxglove-bag: the live view's computed channels of a bag, read back by the mcap library
(an independent reader) and decoded from the schemas in the file (protobuf FileDescriptorSet,
JSON schema), against the scene computed straight from the bag's truth."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.reader import make_reader

from sam_bags.synthetic import write_joint_state_bag, write_synthetic_run
from sam_description import Rigging, load_config
from sam_viz import foxglove_bag
from sam_viz.foxglove_scene import ENTITY_CABLES, ENTITY_COM, SceneModel, com_document, encode_json, tilt_document
from sam_viz.frames import tilt_angles

CFG = load_config()
MODEL = SceneModel(CFG)
RATE = 50.0
START_NS = 1_700_000_000_000_000_000
LATENCY_NS = 200_000
SCENE, COM, TILT = '/sam/foxglove/scene', '/sam/foxglove/com', '/sam/foxglove/tilt'


@pytest.fixture(scope='module')
def synthetic(tmp_path_factory: pytest.TempPathFactory):
    path = tmp_path_factory.mktemp('fxbag') / 'run'
    truth = write_synthetic_run(path, duration_s=2.0, rate_hz=RATE, compression='none', start_ns=START_NS,
                                latency_ns=LATENCY_NS, amplitude_m=0.05, topics=('winch', 'arm', 'imu', 'wbc'))
    return path, truth


def read_view(path: Path) -> dict[str, list[tuple[int, object]]]:
    """channel -> [(log time, decoded message)], decoded from the schemas the file holds."""
    out: dict[str, list[tuple[int, object]]] = {}
    classes = {}
    with path.open('rb') as f:
        for schema, channel, message in make_reader(f).iter_messages():
            if channel.message_encoding == 'protobuf':
                assert schema.encoding == 'protobuf'
                if schema.id not in classes:
                    pool = descriptor_pool.DescriptorPool()
                    for fd in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
                        pool.Add(fd)
                    classes[schema.id] = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
                msg = classes[schema.id].FromString(message.data)
            else:
                assert channel.message_encoding == 'json' and schema.encoding == 'jsonschema'
                msg = json.loads(message.data)
            out.setdefault(channel.topic, []).append((message.log_time, msg))
    return out


def test_every_tick_is_the_live_views_scene_of_the_bags_state(synthetic, capsys) -> None:
    path, truth = synthetic
    assert foxglove_bag.main([str(path)]) == 0
    out = capsys.readouterr().out
    written = path / foxglove_bag.DEFAULT_NAME
    assert f'wrote {written}' in out
    view = read_view(written)
    assert set(view) == {SCENE, COM, TILT}
    with written.open('rb') as f:
        summary = make_reader(f).get_summary()
    schemas = {summary.channels[c].topic: summary.schemas[summary.channels[c].schema_id].name for c in summary.channels}
    assert schemas == {SCENE: 'foxglove.SceneUpdate', COM: 'sam_viz/ComOffset', TILT: 'sam_viz/PlatformTilt'}
    # 25 ticks a second over the 1.98 s from the first sample; each has a new sample of every input
    n = len(np.arange(0, round(1.98e9) + 1, round(1e9 / 25)))
    assert [len(view[c]) for c in (SCENE, COM, TILT)] == [n, n, n]
    assert f'{SCENE}: {n} messages' in out
    for j, ((t_scene, scene), (t_com, com), (t_tilt, tilt)) in enumerate(zip(view[SCENE], view[COM], view[TILT],
                                                                             strict=True)):
        k = 2 * j  # the 50 Hz sample received at the tick (ticks at 25 Hz)
        stamp = START_NS + round(truth.t[k] * 1e9)
        assert t_scene == t_com == t_tilt == stamp + LATENCY_NS  # log time: the bag's receive time
        x_p = MODEL.frames.platform_position(truth.lengths[k])
        quat = np.array([np.sin(truth.tilt[k] / 2), 0.0, 0.0, np.cos(truth.tilt[k] / 2)])
        tilt_rp = tilt_angles(quat)
        c = MODEL.com(x_p, truth.q_arm[k])
        ent = {e.id: e for e in scene.entities}
        cables = [[(p.x, p.y, p.z) for p in line.points] for line in ent[ENTITY_CABLES].lines]
        assert np.allclose(cables, MODEL.cables(x_p, tilt_rp), atol=1e-9)
        p = ent[ENTITY_COM].spheres[0].pose.position
        assert np.allclose((p.x, p.y, p.z), c, atol=1e-9)
        assert ent[ENTITY_CABLES].frame_id == 'hook'
        assert ent[ENTITY_CABLES].timestamp.seconds * 1_000_000_000 + ent[ENTITY_CABLES].timestamp.nanos == stamp
        assert com == json.loads(encode_json(com_document(c, stamp)))  # header stamp: the graph's clock
        assert tilt == json.loads(encode_json(tilt_document(quat, tilt_rp, stamp)))


def _joint_state_bag(path: Path, lengths: np.ndarray, q: np.ndarray, rate: float = 10.0) -> None:
    write_joint_state_bag(path, lengths, q, rate_hz=rate, start_ns=START_NS)


def test_a_rejected_sample_is_never_drawn_and_nothing_non_finite_is_written(tmp_path) -> None:
    rig = Rigging.from_config(CFG)
    x_p = np.asarray(CFG.platform.nominal_position) + np.linspace(0, 0.02, 10)[:, None] * np.array([1.0, -0.5, 0.1])
    lengths = rig.ik(x_p).lengths
    lengths[4] = [np.nan, 0.9, 0.9]
    lengths[6] = [0.1, 0.1, 3.0]  # no platform position
    q = np.tile([0.1, -0.45, 0.2, -1.7, 0.0, -1.3, 0.3], (10, 1))
    q[8, 2] = np.inf
    path = tmp_path / 'bad'
    _joint_state_bag(path, lengths, q)
    w = foxglove_bag.write_view(path, tmp_path / 'v.mcap', rate_hz=20.0)
    view = read_view(tmp_path / 'v.mcap')
    assert TILT not in view and w.messages[TILT] == 0 and any('drawn level' in n for n in w.notes)
    # ticks at 20 Hz over samples at 10 Hz: a tick with no new sample sends nothing, as live
    assert [round((t - START_NS) / 1e8) for t, _ in view[SCENE]] == list(range(10)) == \
        [round((t - START_NS) / 1e8) for t, _ in view[COM]]
    # a rejected sample is never drawn: the last good one of that input is held
    held = {0.4: (3, 4), 0.6: (5, 6), 0.8: (8, 7)}  # the tick -> (cable lengths, arm joints) drawn
    for t, doc in view[COM]:
        com = (doc['com']['x'], doc['com']['y'], doc['com']['z'])
        assert all(np.isfinite(com))
        kw, ka = held.get(round((t - START_NS) * 1e-9, 3), (round((t - START_NS) / 1e8),) * 2)
        assert com == pytest.approx(tuple(MODEL.com(MODEL.frames.platform_position(lengths[kw]), q[ka])), abs=1e-12)
    for _, scene in view[SCENE]:
        for e in scene.entities:
            assert all(np.isfinite([p.x, p.y, p.z]).all() for line in e.lines for p in line.points)


def test_errors_are_one_line_and_an_existing_file_is_kept(synthetic, tmp_path, capsys) -> None:
    path, _ = synthetic
    out = tmp_path / 'v.mcap'
    out.write_bytes(b'mine')
    assert foxglove_bag.main([str(path), '--out', str(out)]) == 1
    assert capsys.readouterr().err.startswith(f'ERROR: {out} exists (--overwrite replaces it)')
    assert out.read_bytes() == b'mine'
    assert foxglove_bag.main([str(path), '--out', str(out), '--overwrite', '--rate', '5']) == 0
    assert len(read_view(out)[SCENE]) == 10
    for args, text in ((['--rate', '0'], '--rate 0: expected 0.1 .. 1000 Hz'),
                       (['--namespace', 'sam'], "--namespace 'sam': expected an absolute name"),
                       (['--ground-depth', 'nan'], '--ground-depth nan')):
        assert foxglove_bag.main([str(path), '--out', str(tmp_path / 'x.mcap'), *args]) == 1
        assert capsys.readouterr().err.startswith(f'ERROR: {text}')
    assert foxglove_bag.main([str(tmp_path / 'nothing'), '--out', str(tmp_path / 'x.mcap')]) == 1
    assert 'no such bag' in capsys.readouterr().err
    assert not (tmp_path / 'x.mcap').exists()


def test_a_namespace_and_a_frame_prefix_as_sam_foxglove_takes_them(synthetic, tmp_path) -> None:
    path, _ = synthetic
    foxglove_bag.write_view(path, tmp_path / 'v.mcap', namespace='/sam2', frame_prefix='sam2/', rate_hz=5.0)
    view = read_view(tmp_path / 'v.mcap')
    assert set(view) == {'/sam2/foxglove/scene', '/sam2/foxglove/com', '/sam2/foxglove/tilt'}
    assert all(e.frame_id == 'sam2/hook' for _, s in view['/sam2/foxglove/scene'] for e in s.entities)
    assert all(d['header']['frame_id'] == 'sam2/hook' for _, d in view['/sam2/foxglove/com'])


def test_help_is_plain_text_and_the_console_script_runs() -> None:
    r = subprocess.run([sys.executable, '-m', 'sam_viz.foxglove_bag', '--help'], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stderr
    for text in ('foxglove_view.mcap', '--rate', '--overwrite', 'sam_live.json', 'foxglove/scene'):
        assert text in r.stdout
    for markup in ('``', ':class:', ':func:', ':meth:'):
        assert markup not in r.stdout, markup
    exe = Path(sys.executable).parent / 'sam-foxglove-bag'
    assert exe.is_file(), 'sam-foxglove-bag is not installed (make setup)'
    r = subprocess.run([str(exe), '--help'], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stdout.startswith('usage: sam-foxglove-bag')
