"""Bag files: rosbag2 layout, third-party readers, chunk bounds, splitting, crash recovery (no ROS graph)."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import yaml
from sam_bags.reader import Bag
from sam_bags.recovery import recover
from sam_bags.writer import BagWriter, TopicSpec
from sam_bags.errors import BagFormatError, BagNotClosedError, TopicNotFoundError
from sam_bags.msgdefs import message_definition
from sam_bags.qos import dump_profiles, load_profiles, profile
from sam_bags.synthetic import serialize

T0 = 1_700_000_000_000_000_000


def _ref(k: int) -> bytes:
    from sam_msgs.msg import PlatformReference

    m = PlatformReference(clamped=bool(k % 2))
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(T0 + k * 1_000_000, 1_000_000_000)
    m.position.x, m.position.y, m.position.z = 0.001 * k, -0.002 * k, -0.9
    return serialize(m)


def _js(k: int) -> bytes:
    from sensor_msgs.msg import JointState

    return serialize(JointState(name=['winch_1', 'winch_2', 'winch_3'], position=[0.8, 0.9, 1.0 + 1e-4 * k]))


def _spec(name: str, msgtype: str, qos=None) -> TopicSpec:
    return TopicSpec(name, msgtype, message_definition(msgtype), tuple(qos) if qos else (profile(),))


def _write(path: Path, n: int, **kw) -> BagWriter:
    w = BagWriter(path, **kw)
    a = w.add_topic(_spec('/sam/platform/reference', 'sam_msgs/msg/PlatformReference',
                          (profile(reliability='best_effort', depth=1),)))
    b = w.add_topic(_spec('/sam/winch/joint_states', 'sensor_msgs/msg/JointState'))
    for k in range(n):
        w.write(a, T0 + k * 1_000_000, _ref(k))
        w.write(b, T0 + k * 1_000_000 + 500, _js(k))
    return w


def test_metadata_is_rosbag2_v9(tmp_path):
    _write(tmp_path / 'b', 300, compression='zstd').close()
    meta = yaml.safe_load((tmp_path / 'b' / 'metadata.yaml').read_text())
    info = meta['rosbag2_bagfile_information']
    assert info['version'] == 9 and info['storage_identifier'] == 'mcap' and info['ros_distro'] == 'jazzy'
    assert set(info) >= {'duration', 'starting_time', 'message_count', 'topics_with_message_count',
                         'compression_format', 'compression_mode', 'relative_file_paths', 'files', 'custom_data'}
    assert info['message_count'] == 600
    assert info['starting_time']['nanoseconds_since_epoch'] == T0
    assert info['duration']['nanoseconds'] == 299 * 1_000_000 + 500
    assert info['relative_file_paths'] == ['b_0.mcap'] and (tmp_path / 'b' / 'b_0.mcap').is_file()
    assert info['files'][0]['message_count'] == 600 and info['files'][0]['path'] == 'b_0.mcap'
    topics = {t['topic_metadata']['name']: t for t in info['topics_with_message_count']}
    ref = topics['/sam/platform/reference']
    assert ref['message_count'] == 300
    tm = ref['topic_metadata']
    assert tm['type'] == 'sam_msgs/msg/PlatformReference' and tm['serialization_format'] == 'cdr'
    assert tm['type_description_hash'] == message_definition('sam_msgs/msg/PlatformReference').type_hash
    assert tm['offered_qos_profiles'][0]['reliability'] == 'best_effort'
    assert tm['offered_qos_profiles'][0]['deadline'] == {'sec': 0, 'nsec': 0}
    # chunk compression is the storage's business: rosbag2 leaves the bag-level fields empty
    assert info['compression_format'] == '' and info['compression_mode'] == ''


def test_rosbags_anyreader_reads_everything(tmp_path):
    from rosbags.highlevel import AnyReader

    _write(tmp_path / 'b', 200, compression='lz4').close()
    with AnyReader([tmp_path / 'b']) as reader:
        assert reader.message_count == 400
        seen = {}
        last = 0
        for conn, t, raw in reader.messages():
            assert t >= last
            last = t
            msg = reader.deserialize(raw, conn.msgtype)
            seen.setdefault(conn.topic, []).append(msg)
    refs = seen['/sam/platform/reference']
    assert len(refs) == 200 and refs[7].position.x == pytest.approx(0.007) and refs[7].clamped
    assert list(seen['/sam/winch/joint_states'][5].name) == ['winch_1', 'winch_2', 'winch_3']


def test_mcap_ros2_decoder_and_channel_metadata(tmp_path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    _write(tmp_path / 'b', 50).close()
    with (tmp_path / 'b' / 'b_0.mcap').open('rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == 'ros2'
        summary = reader.get_summary()
        assert {s.encoding for s in summary.schemas.values()} == {'ros2msg'}
        for ch in summary.channels.values():
            assert ch.message_encoding == 'cdr'
            assert set(ch.metadata) == {'offered_qos_profiles', 'topic_type_hash'}
            assert load_profiles(ch.metadata['offered_qos_profiles'])[0]['history'] == 'keep_last'
        msgs = list(reader.iter_decoded_messages(topics=['/sam/platform/reference']))
        assert [m.decoded_message.position.x for m in msgs[:3]] == pytest.approx([0.0, 0.001, 0.002])
        assert {m.name for m in reader.iter_metadata()} == {'rosbag2'}


def test_sam_msgs_decoded_without_sam_msgs_installed(tmp_path):
    """A reader that cannot import sam_msgs decodes a WbcState from the schema embedded in the bag."""
    from sam_msgs.msg import WbcState

    m = WbcState(ee_error=[0.1, 0.2, 0.3, 0.4, 0.5, 0.6], tasks_enabled=['ee_pose', 'com', 'elbow'], sigma_min=0.5)
    m.header.frame_id = 'hook'
    with BagWriter(tmp_path / 'b') as w:
        w.write(w.add_topic(_spec('/sam/wbc/state', 'sam_msgs/msg/WbcState')), T0, serialize(m))
    script = textwrap.dedent(f'''
        import importlib.abc, sys
        class Block(importlib.abc.MetaPathFinder):
            def find_spec(self, name, path=None, target=None):
                if name == 'sam_msgs' or name.startswith('sam_msgs.'):
                    raise ImportError('sam_msgs is not installed here')
        sys.meta_path.insert(0, Block())
        try:
            import sam_msgs  # noqa
            print('SAM_MSGS_IMPORTABLE'); sys.exit(1)
        except ImportError:
            pass
        from mcap.reader import make_reader
        from mcap_ros2.decoder import DecoderFactory
        from rosbags.highlevel import AnyReader
        from pathlib import Path
        with open({str(tmp_path / "b" / "b_0.mcap")!r}, 'rb') as f:
            for _s, _c, _m, msg in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
                print('mcap', list(msg.ee_error), list(msg.tasks_enabled), msg.header.frame_id)
        with AnyReader([Path({str(tmp_path / "b")!r})]) as r:
            for conn, t, raw in r.messages():
                msg = r.deserialize(raw, conn.msgtype)
                print('rosbags', conn.msgtype, msg.sigma_min, list(msg.tasks_enabled))
        print('sam_msgs' in sys.modules)
    ''')
    out = subprocess.run([sys.executable, '-c', script], capture_output=True, text=True, timeout=60, check=False)
    assert out.returncode == 0, out.stdout + out.stderr
    lines = out.stdout.strip().splitlines()
    assert lines[0] == "mcap [0.1, 0.2, 0.3, 0.4, 0.5, 0.6] ['ee_pose', 'com', 'elbow'] hook"
    assert lines[1] == "rosbags sam_msgs/msg/WbcState 0.5 ['ee_pose', 'com', 'elbow']"
    assert lines[2] == 'False'


def test_fast_columns_equal_message_iteration(tmp_path):
    _write(tmp_path / 'b', 3000, compression='zstd', chunk_size=16 * 1024).close()
    bag = Bag.open(tmp_path / 'b')
    assert bag.chunk_count > 5
    cols = bag.read_raw(['/sam/platform/reference', '/sam/winch/joint_states'])
    for topic, c in cols.items():
        msgs = list(bag.iter_messages([topic]))
        assert len(c) == len(msgs) == 3000
        np.testing.assert_array_equal(c.log_time, [m.log_time for m in msgs])
        assert isinstance(c.payload, np.ndarray)
        assert all(c.message(i) == msgs[i].data for i in (0, 1, 1234, 2999))


def test_chunks_are_bounded_by_size_and_age(tmp_path):
    w = _write(tmp_path / 'b', 0, chunk_size=4096, chunk_interval_s=0.5)
    tid = 1
    for k in range(100):  # ~130 B per record: a 4 KiB chunk closes about every 30 messages
        w.write(tid, T0 + k, _js(k))
    assert 2 <= w.chunks_closed <= 5
    before = w.chunks_closed
    w.write(tid, T0 + 1000, _js(0))
    w.poll(now=0.0)  # not old yet (monotonic time 0 is long past, but the chunk opened just now)
    w.poll(now=w._chunk_opened + 0.49)
    assert w.chunks_closed == before
    w.poll(now=w._chunk_opened + 0.5)
    assert w.chunks_closed == before + 1 and w.messages_flushed == w.message_count
    w.close()
    with (tmp_path / 'b' / 'b_0.mcap').open('rb') as f:
        from mcap.reader import make_reader

        summary = make_reader(f).get_summary()
    chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    # the first chunk also carries the schemas and channels; the others hold messages only
    assert all(ci.uncompressed_size <= 4096 + 200 for ci in chunks[1:])


def test_split_by_size_and_duration(tmp_path):
    w = _write(tmp_path / 's', 2000, max_file_size=64 * 1024, chunk_size=8 * 1024)
    w.close()
    meta = yaml.safe_load((tmp_path / 's' / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert len(meta['relative_file_paths']) >= 3
    assert sum(f['message_count'] for f in meta['files']) == meta['message_count'] == 4000
    for f in meta['relative_file_paths']:
        assert (tmp_path / 's' / f).stat().st_size < 64 * 1024 + 16 * 1024
    bag = Bag.open(tmp_path / 's')
    times = [m.log_time for m in bag.iter_messages()]
    assert len(times) == 4000 and times == sorted(times)
    assert len(bag.read_raw(['/sam/winch/joint_states'])['/sam/winch/joint_states']) == 2000

    w = _write(tmp_path / 'd', 1000, max_file_duration_s=0.25)  # 1 kHz for 1 s -> 4 files
    w.close()
    meta = yaml.safe_load((tmp_path / 'd' / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert len(meta['files']) == 4
    assert all(f['duration']['nanoseconds'] < 250_000_000 for f in meta['files'])


def test_unclosed_bag_is_reported_and_recovered(tmp_path):
    w = _write(tmp_path / 'b', 400, chunk_size=8 * 1024)
    w.close_chunk()
    flushed = w.messages_flushed
    for k in range(50):  # these stay in the open chunk: lost by design
        w.write(0, T0 + 10**9 + k, _ref(k))
    crashed = tmp_path / 'crashed'
    shutil.copytree(tmp_path / 'b', crashed)  # the file as a kill -9 would leave it
    os.rename(crashed / 'b_0.mcap', crashed / 'crashed_0.mcap')
    with pytest.raises(BagNotClosedError, match='sam-record --recover'):
        Bag.open(crashed)
    report = recover(crashed)
    assert report.recovered == {'crashed_0.mcap': flushed}
    bag = Bag.open(crashed)
    assert bag.message_count == flushed == 800
    assert {t: i.message_count for t, i in bag.topics.items()} == {'/sam/platform/reference': 400,
                                                                  '/sam/winch/joint_states': 400}
    # QoS and type hashes survive in the regenerated metadata
    meta = yaml.safe_load((crashed / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    tm = {t['topic_metadata']['name']: t['topic_metadata'] for t in meta['topics_with_message_count']}
    assert tm['/sam/platform/reference']['offered_qos_profiles'][0]['reliability'] == 'best_effort'
    assert recover(crashed).intact == ['crashed_0.mcap']  # idempotent
    w.close()


def test_truncated_mid_chunk_keeps_the_complete_chunks(tmp_path):
    _write(tmp_path / 'b', 1000, chunk_size=8 * 1024, compression='zstd').close()
    original = [m.log_time for m in Bag.open(tmp_path / 'b').iter_messages()]
    f = tmp_path / 'b' / 'b_0.mcap'
    from mcap.reader import make_reader

    with f.open('rb') as fh:
        chunks = sorted(make_reader(fh).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    cut = chunks[5].chunk_start_offset + chunks[5].chunk_length // 2  # half of chunk 5 survives
    f.write_bytes(f.read_bytes()[:cut])
    (tmp_path / 'b' / 'metadata.yaml').unlink()
    with pytest.raises(BagNotClosedError):
        Bag.open(tmp_path / 'b')
    report = recover(tmp_path / 'b')
    assert report.lost_bytes['b_0.mcap'] > 0
    bag = Bag.open(tmp_path / 'b')
    got = [m.log_time for m in bag.iter_messages()]
    # exactly the messages of the complete chunks 0..4 (written in time order), nothing else
    assert got == [t for t in original if t <= chunks[4].message_end_time]
    assert bag.message_count == len(got) > 0


WRITER_SCRIPT = '''
import sys, time
from sam_bags.writer import BagWriter, TopicSpec
from sam_bags.msgdefs import message_definition
from sam_bags.qos import profile
w = BagWriter(sys.argv[1], chunk_size=4096, chunk_interval_s=10.0)
tid = w.add_topic(TopicSpec('/sam/x', 'sensor_msgs/msg/Joy', message_definition('sensor_msgs/msg/Joy'), (profile(),)))
payload = bytes.fromhex('000100000000000000000000010000000000000002000000000000000000803f0100000001000000')
closed = 0
for k in range(10**7):
    w.write(tid, 1_000_000_000 + k, payload)
    if w.chunks_closed != closed:
        closed = w.chunks_closed
        print('flushed', w.messages_flushed, flush=True)
        if closed == 5:
            time.sleep(60)   # wait here to be killed: the open chunk is never written
'''


def test_kill_9_of_a_writer_loses_only_the_open_chunk(tmp_path):
    bag_dir = tmp_path / 'killed'
    proc = subprocess.Popen([sys.executable, '-c', WRITER_SCRIPT, str(bag_dir)], stdout=subprocess.PIPE, text=True)
    try:
        flushed = 0
        for _ in range(5):
            line = proc.stdout.readline()
            assert line.startswith('flushed'), line
            flushed = int(line.split()[1])
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait()
        proc.stdout.close()
    report = recover(bag_dir)
    bag = Bag.open(bag_dir)
    assert report.recovered['killed_0.mcap'] == flushed == bag.message_count
    t = [m.log_time for m in bag.iter_messages()]
    assert t == list(range(1_000_000_000, 1_000_000_000 + flushed))


def test_reader_errors_are_specific(tmp_path):
    with pytest.raises(BagFormatError, match='no such bag'):
        Bag.open(tmp_path / 'nope')
    (tmp_path / 'empty').mkdir()
    with pytest.raises(BagFormatError, match='not a bag'):
        Bag.open(tmp_path / 'empty')
    (tmp_path / 'junk.mcap').write_bytes(b'hello world, not mcap')
    with pytest.raises(BagFormatError, match='not an MCAP file'):
        Bag.open(tmp_path / 'junk.mcap')
    _write(tmp_path / 'b', 3).close()
    with pytest.raises(TopicNotFoundError, match='/nope'):
        Bag.open(tmp_path / 'b').read_raw(['/nope'])
    with pytest.raises(Exception, match='exists already'):
        BagWriter(tmp_path / 'b')


def test_qos_yaml_round_trip():
    p = [profile(reliability='best_effort', deadline_ns=2**63 - 1, lease_ns=1_500_000_000)]
    text = dump_profiles(p)
    assert 'sec: 9223372036' in text and 'nsec: 854775807' in text
    assert load_profiles(text) == p
    assert load_profiles(p) == p and load_profiles('') == []


def test_read_fields_streams_equal_per_message_decoding_even_when_layouts_change(tmp_path):
    from sam_bags.cdr import decode_slow
    from sam_bags.msgdefs import typestore_from_definition
    from sensor_msgs.msg import JointState

    w = BagWriter(tmp_path / 'b', chunk_size=2048)
    tid = w.add_topic(_spec('/js', 'sensor_msgs/msg/JointState'))
    raws = []
    for k in range(600):  # the joint names change length half-way: two layouts, chunks of both
        names = ['a', 'b', 'c'] if k < 300 else ['alpha', 'b', 'c']
        raws.append(serialize(JointState(name=names, position=[k, 2.0 * k, -k])))
        w.write(tid, T0 + k, raws[-1])
    w.close()
    fields = ['name', 'position']
    cols = Bag.open(tmp_path / 'b').read_fields({'/js': fields})['/js']
    ts = typestore_from_definition('sensor_msgs/msg/JointState', message_definition('sensor_msgs/msg/JointState').text)
    ref = decode_slow(ts, 'sensor_msgs/msg/JointState', raws, fields)
    assert cols.fields['name'] == ref['name']
    np.testing.assert_array_equal(cols.fields['position'], ref['position'])
    np.testing.assert_array_equal(cols.log_time, T0 + np.arange(600))
