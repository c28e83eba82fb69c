"""End to end: the real-time (wall-clock) closed loop as separate processes (`make demo --real-time`, shorter).

The simulation-time graph (`make demo`'s default) has its own tests in ``test_sim_time_graph.py``.

Each test starts the real entry points (``sam-sim`` with the emulated EPOS4 drives on a
``udp_multicast`` CAN bus of the graph's own, ``sam-winch-driver``, ``sam-admittance``,
``sam-wbc``, ``sam-trajectory``, ``sam-record``) through ``sam_bringup.graph`` at the default
control rate (500 Hz), observes the graph over ROS from this process, and ends every process it
started by its PID.

Bounds and why:
- the EE runs experiment 1's lateral path (``sam-trajectory``, a closed path: out and back), then
  moves the same ``amplitude`` sideways again and *holds* there (minimum-jerk target ramp from
  this process), so the steady state has the arm's weight displaced: the path alone ends where it
  started, with nothing displaced, and the winches-off static estimate would be ~0;
- winches on, steady state (after the lateral EE move, held): horizontal COM offset from the hook
  axis < 1 mm (rigging frame, as the controller regulates it; `sam-analyze` on the bag) and tilt
  < 0.1° (ground truth);
- winches off: tilt above 80 % of the analytic static estimate atan(offset / depth) of the
  displaced COM (``Rigging.equilibrium_tilt``);
- driver ↔ sim messages: no drive may report a fault (a lost TPDO or SYNC shows up as a TPDO
  watchdog or a following-error fault in ``winch/status``); the driver keeps publishing its cable
  lengths (``publish_rate_hz`` = 100 Hz; more than a fifth of them, by its own count: the rate under
  load is a host figure, ``ros_loop_sync_kept_pct`` in the benchmark).
"""

from __future__ import annotations

import json
import math
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent

from sam_node.testing import venv_bin, wait_for
from sam_bringup.graph import Graph, Monitor, RunConfig, start_closed_loop, wait_exit

from sam_description import Rigging, load_config

pytestmark = [pytest.mark.ros, pytest.mark.system, pytest.mark.timeout(420)]

TRAJECTORY = ['-p', 'shape:=lateral', '-p', 'amplitude_m:=0.12', '-p', 'duration_s:=10.0', '-p', 'repetitions:=1',
              '-p', 'start_delay_s:=0.5', '-p', 'hold_final:=false']


@pytest.fixture
def monitor():
    m = Monitor(fast_topics=True)  # the COM from the arm's joints, the platform reference
    try:
        yield m
    finally:
        m.close()


def _steady_tilt(monitor: Monitor, seconds: float) -> float:
    """Max ground-truth tilt [rad] over a window (the loop keeps running meanwhile)."""
    worst = 0.0
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        gt = monitor.get('sim/ground_truth')
        worst = max(worst, abs(gt.platform_tilt))
        time.sleep(0.05)
    return worst


def _com_and_platform(monitor: Monitor) -> tuple[np.ndarray, np.ndarray]:
    """System COM [m] in `hook` with the platform level at x_p = FK(measured lengths), and that x_p.

    This is the COM the controller regulates (the reduced model at the measured cable lengths and
    arm joints), independent of the WBC's own estimate.
    """
    import pinocchio as pin
    from sam_description.model import load_reduced_model

    sam = load_reduced_model()
    lengths = np.array(monitor.get('winch/joint_states').position) if monitor.get('winch/joint_states') else \
        np.array(monitor.get('sim/ground_truth').cable_lengths)
    x_p = Rigging.from_config(sam.config).fk(lengths)
    js = monitor.get('arm/joint_states')
    q_by_name = dict(zip(js.name, js.position, strict=True))
    q = np.concatenate((x_p, [q_by_name[n] for n in sam.config.arm.joint_names]))
    com = pin.centerOfMass(sam.model, sam.model.createData(), q)
    return np.asarray(com).copy(), x_p


AMPLITUDE_M = 0.12
DIRECTION = np.array([0.0, 1.0, 0.0])  # sam-trajectory's default direction (hook)


def _move_and_hold(monitor: Monitor, offset: np.ndarray, duration: float, rate_hz: float = 50.0) -> None:
    """Move the EE target by ``offset`` [m] from the measured pose (minimum jerk) and hold it there."""
    ws = monitor.get('wbc/state')
    p0 = np.array([ws.ee_pose.position.x, ws.ee_pose.position.y, ws.ee_pose.position.z])
    o = ws.ee_pose.orientation
    quat = [o.x, o.y, o.z, o.w]
    t0 = time.monotonic()
    while True:
        tau = min((time.monotonic() - t0) / duration, 1.0)
        s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
        monitor.publish_target(p0 + s * offset, quat)
        if tau >= 1.0:
            return
        time.sleep(1.0 / rate_hz)  # paces the target stream (not a wait on a condition)


def _run_lateral(tmp_path: Path, monitor: Monitor, *, winches: bool, settle_s: float) -> dict:
    bag = tmp_path / ('on' if winches else 'off')
    out: dict = {'bag': bag}
    with Graph(tmp_path / 'logs' / bag.name, say=lambda m: None) as g:
        procs = start_closed_loop(g, RunConfig(bag.name, winches_enabled=winches, control_rate_hz=500.0,
                                               can_rate_hz=500.0, sim_time=False), bag, monitor)
        # the driver's own count of what it published (its /diagnostics, once a second): the rate it
        # publishes at, not what this normally scheduled test process manages to take beside the loop
        joints = f'{monitor.namespace}/winch/joint_states'
        wait_for(lambda: joints in monitor.sent(), 30, interval=0.1, message='the driver to report its sent count')
        n0, t0 = monitor.sent()[joints], time.monotonic()
        out['start_lengths'] = np.array(monitor.get('sim/ground_truth').cable_lengths)
        traj = g.start('sam-trajectory', '--ros-args', *TRAJECTORY, name='sam-trajectory', ready=r"trajectory '")
        assert wait_exit(traj, 90) == 0, traj.output()[-2000:]
        _move_and_hold(monitor, AMPLITUDE_M * DIRECTION, 5.0)
        time.sleep(settle_s)  # steady state: the COM task and the pendulum settle (the loop keeps running)
        out['tilt_steady'] = _steady_tilt(monitor, 2.0)
        out['com'], out['x_p'] = _com_and_platform(monitor)
        gt = monitor.get('sim/ground_truth')
        out['gt'] = gt
        out['rate_joint_states'] = (monitor.sent()[joints] - n0) / (time.monotonic() - t0)
        st = monitor.get('winch/status')
        out['faults'] = [d.error_name for d in st.drives if d.error_code]
        out['dead'] = [p.name for p in g.dead() if p is not traj]
        codes = g.stop_all()
        out['codes'] = codes
        del procs
    return out


def _analyze(bag: Path, out: Path) -> dict:
    r = subprocess.run([str(venv_bin('sam-analyze')), str(bag), '-o', str(out), '--no-plots', '--no-progress'],
                       check=False, capture_output=True, text=True, timeout=180)
    assert r.returncode == 0, r.stdout + r.stderr
    return json.loads((out / 'metrics.json').read_text())


def test_winches_on_keep_the_com_under_the_hook_and_winches_off_tilt(tmp_path: Path, monitor: Monitor) -> None:
    on = _run_lateral(tmp_path, monitor, winches=True, settle_s=6.0)
    assert not on['dead'], on
    assert not on['faults'], on['faults']
    # the driver keeps publishing its state through the run (publish_rate_hz 100, counted by the
    # driver, each end of the window up to one 1-Hz report old). How close to 100 Hz is a host figure:
    # on a 2-core machine this graph fills both cores, the driver drops SYNC slots and its timer the
    # ticks it serves late (bench_ros_loop's ros_loop_sync_kept_pct), so the bound tells only a
    # publisher that stopped or runs at another rate
    assert on['rate_joint_states'] > 0.2 * 100.0, f'driver joint states at {on["rate_joint_states"]:.1f} Hz'
    assert math.degrees(on['tilt_steady']) < 0.1, f'tilt {math.degrees(on["tilt_steady"]):.3f} deg'
    assert all(c in (0, -2) for c in on['codes'].values()), on['codes']
    com_xy = np.abs(on['com'][:2])
    assert com_xy.max() < 1e-3, f'steady horizontal COM offset {com_xy} m from the hook axis'
    _analyze(on['bag'], tmp_path / 'on_analysis')  # the recorded bag analyses without error

    off = _run_lateral(tmp_path, monitor, winches=False, settle_s=6.0)
    assert not off['dead'], off
    # winches off: the lengths stayed frozen, so the COM offset the arm created tilts the platform
    cfg = load_config()
    rig = Rigging.from_config(cfg)
    lengths = np.array(off['gt'].cable_lengths)
    assert np.abs(lengths - off['start_lengths']).max() < 1e-4, 'winches off: the cable lengths must stay frozen'
    # the analytic static tilt of the COM offset the arm created (COM relative to C, platform frame)
    x_p = off['x_p']
    expected = float(rig.equilibrium_tilt(off['com'] - x_p, x_p).angle)
    assert expected > math.radians(0.2), f'the lateral move should displace the COM (expected tilt {expected})'
    assert off['tilt_steady'] > 0.8 * expected, (math.degrees(off['tilt_steady']), math.degrees(expected))
    del cfg
    _analyze(off['bag'], tmp_path / 'off_analysis')


def test_killing_the_driver_holds_and_a_restart_recovers(tmp_path: Path, monitor: Monitor) -> None:
    from sam_msgs.msg import DriveStatus

    with Graph(tmp_path / 'logs', say=lambda m: None) as g:
        run = RunConfig('kill', control_rate_hz=500.0, can_rate_hz=500.0, sim_time=False)
        procs = start_closed_loop(g, run, None, monitor)
        # the graph's driver runs pinned (RunConfig.driver_cpus): every thread of it
        from sam_node.realtime import process_affinity

        pinned = set(run.resolved_driver_cpus())
        if pinned:
            masks = process_affinity(procs['driver'].pid)
            assert masks and all(m == pinned for m in masks), masks
        ref0 = monitor.get('platform/reference').position
        procs['driver'].send_signal(signal.SIGKILL)
        wait_for(lambda: not procs['driver'].alive(), 10, message='driver killed')
        # the admittance sees the winches stop reporting and holds its reference; the WBC keeps control
        t_end = time.monotonic() + 5.0
        max_move = 0.0
        while time.monotonic() < t_end:
            ref = monitor.get('platform/reference').position
            max_move = max(max_move, abs(ref.x - ref0.x), abs(ref.y - ref0.y), abs(ref.z - ref0.z))
            assert not [p.name for p in g.dead() if p is not procs['driver']]
            time.sleep(0.05)
        assert max_move < 0.05, f'reference moved {max_move} m without a driver'
        assert 'hold' in procs['admittance'].output().lower() or 'winch' in procs['admittance'].output().lower()
        # restart the driver on the same bus (the sim's interface and channel): drives recover and
        # the loop closes again
        iface, url = (next(a for a in procs['sim'].argv if a.startswith(f'{k}:=')).split(':=', 1)[1]
                      for k in ('can_interface', 'can_channel'))
        drv = g.start('sam-winch-driver', '--ros-args', '-p', f'interface:={iface}', '-p', f'channel:={url}',
                      '-p', 'sync_period_s:=0.002', '-p', 'auto_enable:=true', '-p', 'heartbeat_timeout_s:=1.0',
                      name='sam-winch-driver-2')

        def recovered() -> bool:
            st = monitor.get('winch/status')
            return bool(st is not None and st.enabled
                        and all(d.state == DriveStatus.STATE_OPERATION_ENABLED for d in st.drives))

        try:
            wait_for(recovered, 60, interval=0.1, message='drives enabled again after the restart')
        except TimeoutError:
            pytest.fail(f'no recovery:\n{drv.output()[-3000:]}')
        assert drv.alive()
