"""The CAN path in separate processes: sam-sim (hosting the emulated EPOS4 drives) + the real
sam-winch-driver, commanded over ROS, through sam-can-hub and on udp_multicast; the soak
(:mod:`sam_bringup.soak`, udp_multicast) under motion and under stalls of the sim process."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from sam_bringup.soak import AMPLITUDE, gap_tolerant_peak_speed, run
from sam_node.testing import spin_until, venv_bin

from sam_description import Rigging, load_config
from sam_msgs.msg import SimGroundTruth, WinchCommand

pytestmark = pytest.mark.ros
CFG = load_config()


def _entry(name: str, package: str) -> str:
    """The console script: the venv's bin/, or lib/<pkg>/ where setup.cfg's script_dir puts it."""
    exe = venv_bin(name)
    if exe.exists():
        return str(exe)
    return str(Path(exe).parent.parent / 'lib' / package / name)


def _start(spawn):
    def start(cmd: str, *args: str, name: str):
        return spawn(_entry(cmd, 'sam_sim' if cmd == 'sam-sim' else 'sam_winch_driver'), *args, name=name)
    return start


@pytest.mark.system
def test_sim_hosts_the_drives_for_a_driver_in_another_process(spawn, ros_context) -> None:
    """sam-can-hub + sam-sim (EPOS4 bank, remote) + sam-winch-driver: commanded lengths move the platform."""
    hub = spawn(_entry('sam-can-hub', 'sam_winch_driver'), '--port', '0', name='sam-can-hub')
    url = hub.wait_for_output(r'CAN hub on (ws://\S+/)', 30.0)[1]
    sim = spawn(_entry('sam-sim', 'sam_sim'), '--ros-args', '-p', 'can_interface:=remote', '-p', f'can_channel:={url}',
                name='sam-sim')
    sim.wait_for_output('sam-sim running', 60.0)
    drv = spawn(_entry('sam-winch-driver', 'sam_winch_driver'), '--ros-args', '-p', 'interface:=remote',
                '-p', f'channel:={url}', '-p', 'auto_enable:=true',
                # tolerant heartbeats: on a machine shared with other test runs a process can starve
                '-p', 'heartbeat_timeout_s:=2.0', name='sam-winch-driver')
    drv.wait_for_output('drives enabled', 60.0)
    node = rclpy.create_node('winch_commander', context=ros_context, namespace='/sam')
    gts: list[SimGroundTruth] = []
    node.create_subscription(SimGroundTruth, 'sim/ground_truth', gts.append, 10)
    pub = node.create_publisher(WinchCommand, 'winch/command', 10)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    try:
        spin_until(ex, lambda: gts, 30.0, message='ground truth')
        l0 = np.array(gts[-1].cable_lengths)
        target = l0 + np.array([0.005, -0.004, 0.003])  # small: see the README on real-time stalls

        def reached() -> bool:
            pub.publish(WinchCommand(length=target.tolist(), velocity=[]))
            return np.abs(np.array(gts[-1].cable_lengths) - target).max() < 2e-4
        spin_until(ex, reached, 30.0, message='cable lengths at the command')
        g = gts[-1]
        x_p = [g.platform_translation.x, g.platform_translation.y, g.platform_translation.z]
        assert np.allclose(x_p, Rigging.from_config(CFG).fk(np.array(g.cable_lengths)), atol=1e-12)
        assert sim.alive() and drv.alive()
    finally:
        node.destroy_node()


@pytest.mark.system
@pytest.mark.timeout(300)
def test_can_path_at_500_hz_commanded_motion_without_faults(spawn, ros_context) -> None:
    """sam-sim + the real sam-winch-driver at 500 Hz on udp_multicast (the product's graph), 15 s of
    commanded motion at the gap-tolerant speed (``soak.gap_tolerant_peak_speed``: at the full
    0.23 m/s of cable a driver process starved for ~15 ms is a genuine following error;
    ``sam-soak`` runs full speed): no drive fault, winch joint states at the driver's
    publish rate, the cables really moved.

    The drives' master-heartbeat timeout is 1 s instead of 0.35 s: on a loaded machine the
    driver process itself can be starved that long, which a real drive would rightly report.
    """
    start = _start(spawn)
    peak, _ = gap_tolerant_peak_speed(CFG)
    res = run(15.0, 500.0, start=start, context=ros_context, heartbeat_timeout_s=1.0, peak_speed=peak)
    report = '\n'.join(res.lines())
    assert not res.faults, report
    assert res.sim.get('drive_errors') == '0x0000 0x0000 0x0000', report
    assert res.joint_state_rate_hz > 0.8 * 100.0, report  # the driver's publish_rate_hz
    assert np.all(res.length_span_m > 0.05), report  # +-8 cm of platform motion: each cable moved
    assert res.sync_cycles > 0.8 * 500 * res.seconds, report


@pytest.mark.system
@pytest.mark.timeout(300)
def test_can_path_rides_out_stalls_of_the_sim_process(spawn, ros_context) -> None:
    """The artefact this design removes: the sim process stopped (SIGSTOP) while the cables move.
    Short stalls (0.1 and 0.2 s, 2-4x the 2000-increment following-error window's worth of
    motion) are caught up by replaying the queued set-points; a 0.5 s stall (> max_catch_up_s)
    re-anchors the sim's schedule and the drives catch up on the live set-points. No drive
    faults; the sim reports the overruns and the re-anchor.

    The cables move at 80 % of the one speed at which a drive survives *any* gap in the master's
    SYNCs (sqrt(2 a W): a motor on the reference stops within the window W when the set-points
    stop): on a loaded machine the driver process is starved too, for tens of ms,
    and at the full 0.23 m/s that alone is a genuine following error — a fault
    of the driver's process, not the sim stall this test is about. Full speed is
    test_can_path_at_500_hz_commanded_motion_without_faults.
    """
    start = _start(spawn)
    w = CFG.winch
    inc_per_m = w.increments_per_turn * w.gear_ratio / (2.0 * math.pi * w.spool_radius)
    peak, ratio = gap_tolerant_peak_speed(CFG)
    # at the speed peaks (the window starts 2 s into the motion), the 0.2 s stall spans more than
    # twice the window's worth of motion: without the queue it would fault
    half = math.pi * AMPLITUDE / peak  # half a period of the oscillation [s]
    stalls = ((half - 2.0, 0.1), (2.0 * half - 2.0, 0.2), (3.0 * half - 2.0, 0.5))
    assert stalls[-1][0] < 11.0
    assert 0.2 * peak * ratio * inc_per_m > 2 * w.following_error_window
    res = run(12.0, 500.0, start=start, context=ros_context, heartbeat_timeout_s=1.0, stalls=stalls,
              sim_args=('-p', 'overrun_report_period_s:=1.0'), peak_speed=peak)
    report = '\n'.join(res.lines())
    assert not res.faults, report
    assert res.sim.get('drive_errors') == '0x0000 0x0000 0x0000', report
    # the stalls were seen: overruns, and the 0.5 s one either re-anchored the schedule or (when the
    # process is resumed between two SYNC windows) made the drives drop the stale backlog
    assert int(res.sim['overruns']) > 0, report
    assert int(res.sim['can_resyncs']) >= 1, report
    assert int(res.sim['reanchors']) >= 1 or int(res.sim['can_setpoints_dropped']) > 0, report
    assert np.all(res.length_span_m > 0.05), report
    overrun_lines = [ln for ln in res.sim_log if 'real-time overrun' in ln]
    assert overrun_lines and all('worst' in ln and 'in total' in ln for ln in overrun_lines), report
