"""sam-analyze on synthetic bags with known content: FK, metrics, plots, compare, errors, spans,
coverage, gaps, the recorder's losses and the time axis."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sam_bags.analysis import analyse, system_com, tilt_from_quaternion
from sam_bags.coverage import nominal_interval, stream_coverage
from sam_bags.run_data import load_run
from sam_bags.cli.analyze import analyze_command
from sam_bags.layout import TopicLoss, format_losses
from sam_bags.reader import Bag
from sam_bags.writer import BagWriter, TopicSpec
from sam_bags.msgdefs import message_definition
from sam_bags.plots import decimate
from sam_bags.synthetic import write_synthetic_run

WINCH, REF, ARM, IMU = '/sam/winch/joint_states', '/sam/platform/reference', '/sam/arm/joint_states', '/sam/platform/imu'


@pytest.fixture(scope='module')
def run(tmp_path_factory):
    path = tmp_path_factory.mktemp('analyze') / 'run'
    truth = write_synthetic_run(path, duration_s=2.0, rate_hz=1000.0, ref_offset=(0.003, -0.004, 0.0))
    return path, truth


def test_fk_displacement_equals_the_generating_trajectory(run):
    path, truth = run
    res = analyse(load_run(Bag.open(path)))
    assert res.x_p.shape == truth.x_p.shape
    assert np.max(np.abs(res.x_p - truth.x_p)) < 1e-9
    assert np.max(np.abs(res.displacement - (truth.x_p - truth.x_p[0]))) < 1e-9
    np.testing.assert_allclose(res.t_platform, truth.t, atol=1e-12)  # header stamps, from 0
    assert res.data.time_source == 'header'


def test_metrics_match_hand_computed_values(run):
    import pinocchio as pin
    from sam_description.model import load_reduced_model

    path, truth = run
    m = analyse(load_run(Bag.open(path))).metrics
    disp = truth.x_p - truth.x_p[0]
    for j, ax in enumerate('xyz'):
        assert m[f'platform_displacement_max_{ax}_m'] == pytest.approx(np.max(np.abs(disp[:, j])), abs=1e-9)
    assert m['platform_tracking_rmse_m'] == pytest.approx(0.005, abs=1e-9)  # |(3, -4, 0)| mm
    assert m['platform_tracking_max_m'] == pytest.approx(0.005, abs=1e-9)
    assert m['tilt_imu_max_rad'] == pytest.approx(np.max(truth.tilt), abs=1e-12)
    assert m['tilt_imu_rmse_rad'] == pytest.approx(np.sqrt(np.mean(truth.tilt ** 2)), abs=1e-12)
    assert m['tilt_gt_max_rad'] == pytest.approx(np.max(truth.tilt_gt), abs=1e-12)
    assert m['tilt_gt_rmse_rad'] == pytest.approx(np.sqrt(np.mean(truth.tilt_gt ** 2)), abs=1e-12)
    ep = np.linalg.norm(truth.ee_error[:, :3], axis=1)
    eo = np.linalg.norm(truth.ee_error[:, 3:], axis=1)
    assert m['ee_position_error_max_m'] == pytest.approx(ep.max(), abs=1e-12)
    assert m['ee_position_error_rmse_m'] == pytest.approx(np.sqrt(np.mean(ep ** 2)), abs=1e-12)
    assert m['ee_orientation_error_max_rad'] == pytest.approx(eo.max(), abs=1e-12)
    # COM: an independent per-sample Pinocchio evaluation at the true platform position
    sm = load_reduced_model()
    data = sm.model.createData()
    com = np.empty((len(truth.t), 3))
    for i in range(len(truth.t)):
        q = np.zeros(sm.model.nq)
        q[sm.platform_idx], q[sm.arm_idx] = truth.x_p[i], truth.q_arm[i]
        com[i] = pin.centerOfMass(sm.model, data, q)
    assert m['com_dx_max_abs_m'] == pytest.approx(np.max(np.abs(com[:, 0])), abs=1e-9)
    assert m['com_dy_max_abs_m'] == pytest.approx(np.max(np.abs(com[:, 1])), abs=1e-9)
    assert m['com_dx_rmse_m'] == pytest.approx(np.sqrt(np.mean(com[:, 0] ** 2)), abs=1e-9)
    assert m['com_horizontal_rmse_m'] == pytest.approx(np.sqrt(np.mean(com[:, 0] ** 2 + com[:, 1] ** 2)), abs=1e-9)
    assert m['duration_s'] == pytest.approx(1.999, abs=1e-9)


def test_steady_state_metrics_are_the_maxima_of_the_last_seconds(run, tmp_path, capsys):
    path, truth = run
    res = analyse(load_run(Bag.open(path)), steady_s=0.5)
    m = res.metrics
    assert m['steady_window_s'] == 0.5
    t_end = max(res.t_platform[-1], res.t_com[-1], res.t_imu[-1], res.t_gt[-1], res.t_ee[-1])
    last = res.t_com >= t_end - 0.5
    assert 0 < last.sum() < len(last)
    assert m['steady_com_dx_max_abs_m'] == pytest.approx(np.max(np.abs(res.com[last, 0])), abs=1e-15)
    assert m['steady_com_dy_max_abs_m'] == pytest.approx(np.max(np.abs(res.com[last, 1])), abs=1e-15)
    assert m['steady_com_dy_max_abs_m'] <= m['com_dy_max_abs_m']
    last_imu = res.t_imu >= t_end - 0.5
    assert m['steady_tilt_imu_max_rad'] == pytest.approx(np.max(truth.tilt[last_imu]), abs=1e-12)
    assert 'steady_window_s' not in analyse(load_run(Bag.open(path))).metrics  # only on request
    # the CLI: table rows, and a bad window is one clear error line
    assert analyze_command(path, output=tmp_path / 'o', plots=False, progress=False, steady_s=0.5) == 0
    assert 'steady state: COM max |Δy_com| [mm]' in capsys.readouterr().out
    assert analyze_command(path, output=tmp_path / 'o', plots=False, progress=False, steady_s=0.0) == 1
    assert capsys.readouterr().err.startswith('ERROR: --steady must be > 0 s')


def test_com_follows_the_platform_translation():
    from sam_description.model import load_reduced_model

    sm = load_reduced_model()
    rng = np.random.default_rng(4)
    q = rng.uniform(-1, 1, (20, 7))
    x = np.array([0.0, 0.0, -0.9]) + rng.uniform(-0.1, 0.1, (20, 3))
    shift = np.array([0.05, -0.02, 0.01])
    np.testing.assert_allclose(system_com(sm, x + shift, q) - system_com(sm, x, q), np.tile(shift, (20, 1)),
                               atol=1e-12)


def test_cli_writes_metrics_table_and_plots(run, tmp_path, capsys):
    import matplotlib.image as mpimg

    path, _truth = run
    out = tmp_path / 'out'
    assert analyze_command(path, output=out, progress=False) == 0
    table = capsys.readouterr().out
    assert 'platform tracking RMSE |x_p - x_p^des| [mm]' in table and '5.000' in table
    metrics = json.loads((out / 'metrics.json').read_text())
    assert metrics['label'] == 'run' and metrics['metrics']['platform_tracking_rmse_m'] == pytest.approx(0.005)
    for name in ('fig7_tracking_platform_com.png', 'fig9_admittance_com_tilt.png'):
        img = mpimg.imread(out / name)
        assert img.shape[0] > 600 and img.shape[1] > 600
        assert img[..., :3].std() > 0.05  # not a blank canvas


def test_compare_two_runs(run, tmp_path, capsys):
    path, _truth = run
    other = tmp_path / 'off'
    write_synthetic_run(other, duration_s=1.0, ref_offset=(0.0, 0.0, 0.01), topics=('winch', 'reference', 'imu'))
    out = tmp_path / 'cmp'
    assert analyze_command(path, compare=other, labels=['winches on', 'winches off'], output=out,
                           progress=False) == 0
    text = capsys.readouterr().out
    assert 'winches on' in text and 'winches off' in text
    assert 'not in the bag: arm skipped' in text  # what the second run lacks is said, not hidden
    report = json.loads((out / 'metrics.json').read_text())
    assert [r['label'] for r in report['runs']] == ['winches on', 'winches off']
    assert report['runs'][1]['metrics']['platform_tracking_rmse_m'] == pytest.approx(0.01, abs=1e-9)
    assert 'com_dx_max_abs_m' not in report['runs'][1]['metrics']
    assert (out / 'fig9_admittance_com_tilt.png').stat().st_size > 50_000
    assert analyze_command(path, compare=other, labels=['only one'], output=out, progress=False) == 1


def test_errors_are_one_clear_line(tmp_path, capsys):
    write_synthetic_run(tmp_path / 'nowinch', duration_s=0.1, topics=('imu',))
    assert analyze_command(tmp_path / 'nowinch', output=tmp_path / 'o', progress=False) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith('ERROR:') and '/sam/winch/joint_states' in err[0]

    write_synthetic_run(tmp_path / 'cut', duration_s=0.5)
    f = tmp_path / 'cut' / 'cut_0.mcap'
    f.write_bytes(f.read_bytes()[:-100])
    assert analyze_command(tmp_path / 'cut', output=tmp_path / 'o', progress=False) == 1
    err = capsys.readouterr().err
    assert err.startswith('ERROR:') and 'sam-record --recover' in err


def test_time_source_log_and_nan_samples(tmp_path):
    truth = write_synthetic_run(tmp_path / 'r', duration_s=0.5, latency_ns=300_000, topics=('winch',))
    data = load_run(Bag.open(tmp_path / 'r'), time_source='log')
    assert data.time_source == 'log'
    np.testing.assert_allclose(data.streams['winch'].t, truth.t, atol=1e-9)
    data.streams['winch'].fields['position'][10] = np.nan
    res = analyse(data)
    assert len(res.x_p) == len(truth.t) - 1 and any('NaN' in n for n in data.notes)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(lambda v: np.linalg.norm(v) > 1e-3))
def test_tilt_from_quaternion_is_the_angle_of_body_z_to_vertical(q):
    q = np.asarray(q) / np.linalg.norm(q)
    x, y, z, w = q
    zb = np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])
    expected = np.arccos(np.clip(zb[2] / np.linalg.norm(zb), -1, 1))
    assert tilt_from_quaternion(q[None])[0] == pytest.approx(expected, abs=1e-7)


def test_decimate_keeps_peaks():
    t = np.linspace(0, 10, 100_000)
    y = np.sin(t)
    y[54_321] = 5.0
    tt, yy = decimate(t, y, 1000)
    assert len(tt) <= 1100 and yy.max() == 5.0 and np.all(np.diff(tt) >= 0)


def test_auto_time_axis_uses_receive_times_when_stamps_are_on_different_clocks(tmp_path):
    """A real-time sam-sim stamps arm joint states, IMU and ground truth with sim time (from 0);
    the driver and the admittance stamp with the wall clock. Mixing the two put the samples years
    apart (the COM paired every arm sample with one platform sample): 'auto' must take the
    receive times, and the results must equal those of the all-wall-clock run."""
    sim_topics = ('arm', 'imu', 'ground_truth')
    write_synthetic_run(tmp_path / 'mixed', duration_s=1.0, rate_hz=200.0, sim_time_topics=sim_topics)
    write_synthetic_run(tmp_path / 'wall', duration_s=1.0, rate_hz=200.0)
    mixed = load_run(Bag.open(tmp_path / 'mixed'))
    assert mixed.time_source == 'log'
    assert any('different clocks' in n for n in mixed.notes)
    assert load_run(Bag.open(tmp_path / 'wall')).time_source == 'header'
    a, b = analyse(mixed).metrics, analyse(load_run(Bag.open(tmp_path / 'wall'))).metrics
    for key in ('com_dx_max_abs_m', 'com_dy_max_abs_m', 'com_dx_rmse_m', 'tilt_imu_max_rad', 'duration_s',
                'platform_tracking_rmse_m'):
        assert a[key] == pytest.approx(b[key], rel=1e-6, abs=1e-9), key
    assert a['duration_s'] < 2.0


def test_a_simulation_time_bag_starting_at_t0_is_analysed_on_its_header_stamps(tmp_path):
    """On simulation time the first step's messages are stamped 0 and the log times are sim time
    too: one clock, so the header stamps are the axis (a zero stamp later on is a missing one)."""
    write_synthetic_run(tmp_path / 'sim', duration_s=2.0, rate_hz=200.0, start_ns=0)
    data = load_run(Bag.open(tmp_path / 'sim'))
    assert data.time_source == 'header', data.notes
    assert not any('receive times' in n for n in data.notes)


# ================================================================ real samples, coverage, losses, time axis
def _copy_bag(src, dst, *, keep=lambda topic, t: True, custom_data=None):
    """Write bag ``src`` again as ``dst`` with BagWriter, keeping the messages ``keep(topic, t)``
    accepts (t: receive time [s] from the bag's first message)."""
    bag = Bag.open(src)
    with BagWriter(dst, custom_data=custom_data) as w:
        tids = {name: w.add_topic(TopicSpec(name, info.msgtype, message_definition(info.msgtype),
                                            tuple(info.offered_qos)))
                for name, info in bag.topics.items()}
        for m in bag.iter_messages():
            if keep(m.topic, (m.log_time - bag.start_ns) * 1e-9):
                w.write(tids[m.topic], m.log_time, m.data, m.publish_time)


def test_metrics_start_at_the_latest_first_sample_and_end_at_the_earliest_last_one(tmp_path, capsys):
    """Cable lengths from 0.5 s, the reference until 1.5 s, the rest 0..1.995 s (200 Hz): nothing
    is held at a first or last value. The COM starts at the first cable length, the tracking
    error spans 0.5..1.5 s (with a constant reference offset it stays exactly 5 mm), and
    duration_s is the span where every input has samples."""
    from sam_description.model import load_reduced_model

    truth = write_synthetic_run(tmp_path / 'full', duration_s=2.0, rate_hz=200.0, ref_offset=(0.003, -0.004, 0.0))
    _copy_bag(tmp_path / 'full', tmp_path / 'late',
              keep=lambda topic, t: not ((topic == WINCH and t < 0.4975) or (topic == REF and t > 1.5025)))
    res = analyse(load_run(Bag.open(tmp_path / 'late')))
    m = res.metrics
    assert (m['start_s'], m['end_s'], m['duration_s']) == (pytest.approx(0.5), pytest.approx(1.5), pytest.approx(1.0))
    assert m['platform_samples'] == 300
    assert m['spans']['com']['start_s'] == pytest.approx(0.5) and m['spans']['com']['end_s'] == pytest.approx(1.995)
    assert m['spans']['com']['inputs'] == [WINCH, ARM]
    assert (m['spans']['tracking']['start_s'], m['spans']['tracking']['end_s']) == (pytest.approx(0.5),
                                                                                    pytest.approx(1.5))
    assert m['spans']['tilt_imu']['start_s'] == 0.0  # one input: its own span
    assert m['platform_tracking_max_m'] == pytest.approx(0.005, abs=1e-9)
    assert m['platform_tracking_rmse_m'] == pytest.approx(0.005, abs=1e-9)
    np.testing.assert_allclose(res.t_com, truth.t[100:], atol=1e-9)
    com = system_com(load_reduced_model(), truth.x_p[100:], truth.q_arm[100:])
    assert m['com_dx_max_abs_m'] == pytest.approx(np.max(np.abs(com[:, 0])), abs=1e-9)
    assert m['com_dy_rmse_m'] == pytest.approx(np.sqrt(np.mean(com[:, 1] ** 2)), abs=1e-9)
    assert any(n.startswith(f'{WINCH} starts 0.500 s after') for n in res.data.notes), res.data.notes
    assert any(n.startswith(f'{REF} ends 0.495 s before') for n in res.data.notes), res.data.notes
    assert not res.warnings  # late and early, but every stream complete over its own span
    assert all(v == pytest.approx(100.0) for v in m['coverage_pct'].values())
    # the CLI says the span
    assert analyze_command(tmp_path / 'late', output=tmp_path / 'o', plots=False, progress=False) == 0
    out = capsys.readouterr().out
    assert 'metrics from 0.500 to 1.500 s' in out and 'duration (every input has samples) [s]' in out


def test_a_gap_lowers_the_coverage_is_counted_and_warned_about(run, tmp_path, capsys):
    """200 Hz for 2 s with the cable lengths of 0.8..0.995 s dropped: 360 of 400 samples (90 %),
    one gap 0.795..1.000 s, no COM inside it; every other input 100 %, no gap. The complete bag:
    no warning."""
    write_synthetic_run(tmp_path / 'full', duration_s=2.0, rate_hz=200.0)
    _copy_bag(tmp_path / 'full', tmp_path / 'gap', keep=lambda topic, t: not (topic == WINCH and 0.7975 < t < 0.9975))
    assert analyze_command(tmp_path / 'gap', output=tmp_path / 'o', plots=False, progress=False) == 0
    cap = capsys.readouterr()
    report = json.loads((tmp_path / 'o' / 'metrics.json').read_text())
    m = report['metrics']
    assert m['coverage_pct'][WINCH] == pytest.approx(90.0)
    assert m['streams'][WINCH]['samples'] == 360 and m['streams'][WINCH]['expected_samples'] == 400
    assert m['streams'][WINCH]['rate_hz'] == pytest.approx(200.0)
    g = m['gaps'][WINCH]
    assert g['count'] == 1 and g['total_s'] == pytest.approx(0.205) and g['longest_s'] == pytest.approx(0.205)
    assert g['intervals'] == [[pytest.approx(0.795), pytest.approx(1.0)]] and g['threshold_s'] == pytest.approx(0.05)
    assert m['spans']['com']['samples'] == 360  # no COM from a platform position interpolated across the gap
    for topic, cov in m['coverage_pct'].items():
        if topic != WINCH:
            assert cov == pytest.approx(100.0) and m['gaps'][topic]['count'] == 0, topic
    warnings = [line for line in cap.err.splitlines() if line.startswith('WARNING')]
    assert len(warnings) == 1 and len(report['warnings']) == 1, cap.err
    assert warnings[0].startswith(f'WARNING (gap): {WINCH}: coverage 90.0 % (360 of 400 expected samples')
    assert '1 gap(s) longer than 50 ms, 0.205 s in all' in warnings[0]
    assert '90.00 %' in cap.out and '1 gap(s) > 50 ms, 0.205 s' in cap.out
    # the complete run: every input 100 %, nothing to warn about, no loss record, none invented
    path, _truth = run
    assert analyze_command(path, output=tmp_path / 'o2', plots=False, progress=False) == 0
    cap = capsys.readouterr()
    m = json.loads((tmp_path / 'o2' / 'metrics.json').read_text())['metrics']
    assert 'WARNING' not in cap.err and 'lost' not in cap.out + cap.err and 'losses' not in m
    assert len(m['coverage_pct']) == 6 and all(v == pytest.approx(100.0) for v in m['coverage_pct'].values())


def test_the_recorders_loss_record_is_warned_about_per_topic(tmp_path, capsys):
    """metadata.yaml custom_data 'losses' (sam-record's record): a warning naming each topic with
    lost messages, a note for a topic whose losses could not be counted, nothing for the others."""
    write_synthetic_run(tmp_path / 'full', duration_s=0.5, rate_hz=200.0)
    losses = {IMU: TopicLoss(7, 2), ARM: TopicLoss(0, 0, counted=False), WINCH: TopicLoss(0),
              '/sam/winch/status': TopicLoss(3)}
    _copy_bag(tmp_path / 'full', tmp_path / 'lossy', custom_data={'losses': format_losses(losses)})
    assert Bag.open(tmp_path / 'lossy').losses == losses
    assert analyze_command(tmp_path / 'lossy', output=tmp_path / 'o', plots=False, progress=False) == 0
    cap = capsys.readouterr()
    warnings = [line for line in cap.err.splitlines() if line.startswith('WARNING')]
    assert warnings == [
        (f"WARNING (lossy): {IMU} (an analysed input): the recorder lost messages: 7 message(s) missing from the "
         "publisher's sequence numbers, 2 reported lost by DDS"),
        ('WARNING (lossy): /sam/winch/status (not analysed): the recorder lost messages: 3 message(s) missing from '
         "the publisher's sequence numbers")], cap.err
    assert (f'note (lossy): {ARM}: lost messages not countable (several publishers); DDS reported none lost'
            in cap.out)
    report = json.loads((tmp_path / 'o' / 'metrics.json').read_text())
    assert report['metrics']['losses'][IMU] == {'lost': 7, 'dds_lost': 2, 'counted': True, 'analysed': True}
    assert report['metrics']['losses'][ARM]['counted'] is False
    assert len(report['warnings']) == 2


def test_mixed_clocks_fall_back_to_log_time_and_say_so(tmp_path, capsys):
    """Sim-time stamps on the arm, IMU and ground truth, wall-clock stamps on the rest: the time
    axis is the receive time, in the metrics and the report; the all-wall-clock run keeps the
    header stamps."""
    write_synthetic_run(tmp_path / 'mixed', duration_s=1.0, rate_hz=200.0, sim_time_topics=('arm', 'imu', 'ground_truth'))
    write_synthetic_run(tmp_path / 'wall', duration_s=1.0, rate_hz=200.0, latency_ns=3_000_000)
    assert analyze_command(tmp_path / 'mixed', compare=tmp_path / 'wall', output=tmp_path / 'o', plots=False,
                           progress=False) == 0
    out = capsys.readouterr().out
    mixed, wall = json.loads((tmp_path / 'o' / 'metrics.json').read_text())['runs']
    assert mixed['metrics']['time_axis'] == 'log_time' and mixed['time_source'] == 'log'
    assert wall['metrics']['time_axis'] == 'header_stamp' and wall['time_source'] == 'header'
    assert mixed['metrics']['time_origin_ns'] == 1_700_000_000_000_000_000 + 200_000  # the first receive time
    assert wall['metrics']['time_origin_ns'] == 1_700_000_000_000_000_000  # the first stamp
    assert 'mixed: time axis log_time: receive (log) times' in out
    assert 'wall: time axis header_stamp: header stamps' in out
    for r in (mixed, wall):
        assert r['metrics']['duration_s'] == pytest.approx(0.995) and not r['warnings']
        assert all(v == pytest.approx(100.0) for v in r['metrics']['coverage_pct'].values())


def test_coverage_of_patterned_jittered_and_thinned_streams():
    """The nominal rate survives interval patterns (4/6 ms: 200 Hz on a 2 ms step), receive-time
    jitter and missing samples; missing samples lower the coverage, a long interval is a gap."""
    rng = np.random.default_rng(3)
    alternating = np.cumsum(np.tile([0.004, 0.006], 2000))
    assert nominal_interval(alternating) == pytest.approx(0.005)
    assert stream_coverage(alternating)['coverage_pct'] == pytest.approx(100.0)
    jittered = np.sort(np.arange(20000) * 1e-3 + rng.normal(0.0, 50e-6, 20000))
    assert stream_coverage(jittered)['coverage_pct'] == pytest.approx(100.0, abs=0.05)
    thinned = np.arange(4000) * 0.005
    thinned = thinned[np.arange(4000) % 20 != 7]  # 5 % missing, one at a time: no gap
    c = stream_coverage(thinned)
    assert c['coverage_pct'] == pytest.approx(95.0, abs=0.05) and c['gaps']['count'] == 0
    assert stream_coverage(np.r_[0.0, 1.0])['coverage_pct'] is None  # too few samples to tell a rate
