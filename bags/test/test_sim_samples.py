"""sam-analyze on the simulated experiment-1 sample bags: cross-checks against independent sources.

The bags were written by ``sam-sim-samples`` (sam_bringup) from the in-process closed loop; the
analysis must agree with what the simulator and the controller computed themselves: the FK of the
measured cable lengths with the simulator's ``platform_translation``, the tilt from the IMU with
the simulator's true tilt, the post-hoc COM with the COM the WBC published. None of this needs
sam_sim: only the recorded bags.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from sam_bags.analysis import analyse
from sam_bags.run_data import load_run
from sam_bags.cli.analyze import analyze_command
from sam_bags.reader import Bag
from sam_bags.samples import SAMPLES_DIR

RUNS = ('sim_experiment1_winches_on', 'sim_experiment1_winches_off')


@pytest.mark.parametrize('name', RUNS)
def test_analysis_agrees_with_the_simulator_and_the_controller(name):
    bag = Bag.open(SAMPLES_DIR / name)
    assert sum(f.stat().st_size for f in (SAMPLES_DIR / name).iterdir()) < 2_000_000
    res = analyse(load_run(bag))
    f = bag.read_fields({
        '/sam/sim/ground_truth': [f'platform_translation.{a}' for a in 'xyz'],
        '/sam/wbc/state': [f'com.{a}' for a in 'xyz'],
    })
    gt = np.stack([f['/sam/sim/ground_truth'].fields[f'platform_translation.{a}'] for a in 'xyz'], axis=1)
    wbc_com = np.stack([f['/sam/wbc/state'].fields[f'com.{a}'] for a in 'xyz'], axis=1)
    assert np.max(np.abs(res.x_p - gt)) < 1e-9  # the same FK, on the same lengths
    assert np.max(np.abs(res.tilt_imu - res.tilt_gt)) < 1e-8  # IMU = true orientation in the sim
    # the WBC's COM uses x_p^des, ours the FK of the measured lengths: they differ by the tracking error
    assert np.max(np.abs(res.com - wbc_com)) < 1e-3
    assert res.metrics['platform_tracking_max_m'] < 1e-3


def test_winches_off_keeps_the_cables_still_and_compare_reports_both(tmp_path, capsys):
    on, off = (SAMPLES_DIR / r for r in RUNS)
    assert analyze_command(on, compare=off, labels=['winches on', 'winches off'], output=tmp_path,
                           progress=False) == 0
    runs = json.loads((tmp_path / 'metrics.json').read_text())['runs']
    m_on, m_off = runs[0]['metrics'], runs[1]['metrics']
    assert max(m_off[f'platform_displacement_max_{a}_m'] for a in 'xyz') < 1e-6  # brakes on
    assert max(m_on[f'platform_displacement_max_{a}_m'] for a in 'xyz') > 5e-3  # the winches move it
    assert 'winches on' in capsys.readouterr().out
