"""The fault campaign, continued: a crash, a restart, a stall or a dead bus, each on a graph of
its own (the real-time graph at 250 Hz, normally scheduled, as ``test_fault_campaign.py`` starts
it), with the outcome measured on the simulator's ground truth.
"""

from __future__ import annotations

import os
import signal
import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest

from sam_bringup.graph import Graph, Monitor, RunConfig, start_closed_loop
from sam_node.testing import wait_for

from sam_bringup.observe import Watch, settle

pytestmark = [pytest.mark.ros, pytest.mark.system, pytest.mark.timeout(600)]

RATE_HZ = 250.0
#: as test_fault_campaign's graph: real time, 250 Hz, normal scheduling
CAMPAIGN = {'sim_time': False, 'control_rate_hz': RATE_HZ, 'can_rate_hz': RATE_HZ, 'realtime_priority': 0, 'record': False}


def pause(seconds: float) -> None:
    """Let ``seconds`` of wall time pass: the length of an injected stall or outage (not a wait for a state)."""
    threading.Event().wait(seconds)


@pytest.fixture
def graph(tmp_path, request) -> Iterator[tuple[Graph, dict, Monitor]]:
    """A held graph of its own (for a crash, a restart, a stall or a dead bus); a test's indirect
    parameter adds RunConfig fields (e.g. the CAN transport)."""
    monitor = Monitor(fast_topics=True)
    try:
        with Graph(tmp_path / 'logs', say=lambda m: None) as g:
            run = RunConfig('fault', **CAMPAIGN, **getattr(request, 'param', {}))
            procs = start_closed_loop(g, run, None, monitor, timeout=300)
            settle(monitor)
            yield g, procs, monitor
    finally:
        monitor.close()


def _enabled(monitor: Monitor) -> bool:
    from sam_msgs.msg import DriveStatus

    st = monitor.get('winch/status')
    return bool(st is not None and st.enabled and all(d.state == DriveStatus.STATE_OPERATION_ENABLED
                                                       for d in st.drives))


def _lengths(monitor: Monitor) -> np.ndarray:
    return np.asarray(monitor.get('sim/ground_truth').cable_lengths, dtype=float)


def test_a_driver_killed_and_restarted_with_the_same_command_enables_again_without_a_length_jump(graph) -> None:
    """kill -9 of sam-winch-driver: the drives stop by themselves (0x8130, their consumer
    heartbeat) and the platform stays level; the same command again resets that fault, enables,
    and the cables go on from where they stopped."""
    g, procs, monitor = graph
    drv = procs['driver']
    def heartbeat_faults() -> bool:  # sam-sim's emulated drives, on its /diagnostics (1 Hz)
        codes = str((monitor.diagnostic('sam_sim') or {}).get('drive_errors', '')).split()
        return bool(codes) and all(c == '0x8130' for c in codes)
    with Watch(monitor) as ex:
        t_kill = time.monotonic()
        drv.send_signal(signal.SIGKILL)
        wait_for(lambda: not drv.alive(), 10, message='the driver killed')
        g.procs.remove(drv)
        wait_for(heartbeat_faults, 10, interval=0.02, message="every drive's own heartbeat fault (0x8130)")
        stopped_s = time.monotonic() - t_kill  # to the 1 s of sam-sim's /diagnostics
        pause(max(0.0, 2.0 - stopped_s))  # past the drives' consumer heartbeat timeout
        before = _lengths(monitor)
        t_start = time.monotonic()
        n0 = monitor.n('winch/status')  # the last one, the killed driver's, still says enabled
        again = g.start(drv.argv[0], *drv.argv[1:], name='sam-winch-driver-again')
        wait_for(lambda: monitor.n('winch/status') > n0 and _enabled(monitor), 120, interval=0.05,
                 message=f'the restarted driver to enable the drives:\n{again.output()[-2000:]}')
        enabled_s = time.monotonic() - t_start
        jump = 1e3 * float(np.max(np.abs(_lengths(monitor) - before)))
        pause(2.0)
    assert again.alive(), again.output()[-2000:]
    assert jump < 1.0, f'{jump:.3f} mm length jump at the re-enable'
    print(f'[campaign] {os.environ.get("PYTEST_CURRENT_TEST", "").split(" ")[0]}: driver killed -> 0x8130 on every '
          f'drive seen {stopped_s:.2f} s later (1 Hz diagnostics); restart -> enabled in {enabled_s:.2f} s '
          f'(process start included), length jump {jump:.3f} mm; {ex}')
    assert ex.tilt_deg < 0.2 and ex.ee_mm < 5.0, ex


def test_a_simulator_stalled_for_a_second_and_a_half_is_recovered_without_a_human(graph) -> None:
    """SIGSTOP of sam-sim (the plant and the emulated drives) for 1.5 s, past the graph's 1 s
    heartbeat timeout: the winches stop, and once the drives answer again the driver re-enables
    them by itself (a communication fault, inside the documented bound)."""
    _g, procs, monitor = graph
    sim = procs['sim']
    with Watch(monitor) as ex:
        t_stop = time.monotonic()
        sim.send_signal(signal.SIGSTOP)
        try:
            detected_s = _first_off(monitor, 1.5)
            pause(max(0.0, 1.5 - (time.monotonic() - t_stop)))
        finally:
            sim.send_signal(signal.SIGCONT)
        wait_for(lambda: not _enabled(monitor), 10, interval=0.01, message='the driver to notice the stall')
        if detected_s is None:
            detected_s = time.monotonic() - t_stop
        t0 = time.monotonic()
        wait_for(lambda: _enabled(monitor), 30, interval=0.02, message='the winches re-enabled by themselves')
        recovered_s = time.monotonic() - t0
        pause(2.0)
    assert recovered_s < 10.0, recovered_s
    print(f'[campaign] {os.environ.get("PYTEST_CURRENT_TEST", "").split(" ")[0]}: winches stopped {detected_s:.3f} s '
          f'after SIGSTOP, enabled {recovered_s:.3f} s after SIGCONT; {ex}')
    assert ex.tilt_deg < 0.5 and ex.ee_mm < 10.0, ex


def _first_off(monitor: Monitor, seconds: float) -> float | None:
    """Poll winch/status for ``seconds``; the seconds from now to the first not-enabled status, or None."""
    t0 = time.monotonic()
    while (now := time.monotonic()) - t0 < seconds:
        if not _enabled(monitor):
            return now - t0
        pause(0.005)
    return None


def test_a_controller_killed_holds_the_arm_and_a_simulator_stall_after_it_is_recovered_without_a_human(graph) -> None:
    """kill -9 of sam-wbc on the held graph: sam-sim's hold law on the stale command (its
    ``command_timeout_s``) holds the arm where it is. Then, with sam-wbc still dead, SIGSTOP of
    sam-sim for 1 s (the graph's heartbeat timeout): the winches must not stay off (the driver
    re-enables them by itself if it stopped them) and the platform stays level."""
    g, procs, monitor = graph
    wbc, sim = procs['wbc'], procs['sim']
    def holds() -> int:
        return int((monitor.diagnostic('sam_sim') or {}).get('hold_events', -1))
    holds0 = wait_for(lambda: holds() + 1, 10, message="sam-sim's hold_events on /diagnostics") - 1
    with Watch(monitor) as held:
        wbc.send_signal(signal.SIGKILL)
        wait_for(lambda: not wbc.alive(), 10, message='sam-wbc killed')
        g.procs.remove(wbc)
        # sam-sim's hold law takes over from the stale command (command_timeout_s, 0.05 s); its
        # /diagnostics (1 Hz) counts the hold
        wait_for(lambda: holds() > holds0, 5, interval=0.05, message='sam-sim to hold the arm on the stale command')
        pause(2.0)  # sam-wbc dead: the arm holds on sam-sim's hold law
    tag = os.environ.get('PYTEST_CURRENT_TEST', '').split(' ')[0]
    print(f'[campaign] {tag}: sam-wbc killed, the arm held over its 2+ s dead: {held}')
    # the issue measured 2.5 mm; a falling arm (zero efforts) moved 41.6 mm in 0.19 s
    assert held.ee_mm < 10.0 and held.tilt_deg < 0.2, held
    with Watch(monitor) as ex:
        t_stop = time.monotonic()
        sim.send_signal(signal.SIGSTOP)
        try:
            off_in_stall = _first_off(monitor, 1.0)
        finally:
            sim.send_signal(signal.SIGCONT)
        t_cont = time.monotonic()
        off_after = _first_off(monitor, 3.0) if off_in_stall is None else None
        went_off = off_in_stall is not None or off_after is not None
        detected_s = (off_in_stall if off_in_stall is not None
                      else None if off_after is None else t_cont - t_stop + off_after)
        wait_for(lambda: _enabled(monitor), 30, interval=0.01,
                 message=f'the winches re-enabled by themselves:\n{procs["driver"].output()[-2000:]}')
        recovered_s = time.monotonic() - t_cont
        pause(1.0)
        still = _first_off(monitor, 1.0)  # enabled, and they stay so
        pause(1.0)
    detected = 'never stopped' if not went_off else f'stopped {detected_s:.3f} s after SIGSTOP'
    print(f'[campaign] {tag}: 1 s stall of sam-sim with sam-wbc dead: winches {detected}, '
          f'enabled {recovered_s:.3f} s after SIGCONT; {ex}')
    assert still is None, f'the winches went off again {still:.3f} s after the re-enable'
    assert recovered_s < 10.0, recovered_s
    assert ex.tilt_deg < 0.5 and ex.ee_mm < 10.0, ex


def test_a_controller_restarted_during_a_trajectory_ramps_to_the_target_instead_of_stepping(graph) -> None:
    """kill -9 of sam-wbc while sam-trajectory runs its lateral path: the arm holds (sam-sim's hold
    law on the stale command); the same command again finds the trajectory's target centimetres
    away and approaches it at its ramp speed."""
    g, procs, monitor = graph
    traj = g.start('sam-trajectory', '--ros-args', '-p', 'shape:=lateral', '-p', 'amplitude_m:=0.05', '-p',
                   'duration_s:=8.0', '-p', 'repetitions:=1', '-p', 'start_delay_s:=0.2', '-p', 'hold_final:=true',
                   name='sam-trajectory', ready=r"trajectory '", timeout=300)
    wbc = procs['wbc']
    with Watch(monitor) as ex:
        pause(3.0)  # mid-path: the target moves at its fastest
        wbc.send_signal(signal.SIGKILL)
        wait_for(lambda: not wbc.alive(), 10, message='sam-wbc killed')
        g.procs.remove(wbc)
        pause(2.0)  # the trajectory's target moves on while the arm holds
        again = g.start(wbc.argv[0], *wbc.argv[1:], name='sam-wbc-again')
        n0 = monitor.n('wbc/state')
        wait_for(lambda: monitor.n('wbc/state') > n0 + 50, 120, interval=0.05,
                 message=f'the restarted sam-wbc to control:\n{again.output()[-2000:]}')
        traj.wait_for_output('holding the final pose', 120)
        pause(3.0)
    assert again.alive() and traj.alive()
    print(f'[campaign] {os.environ.get("PYTEST_CURRENT_TEST", "").split(" ")[0]}: {ex}')
    assert ex.tilt_deg < 0.3, ex


@pytest.mark.parametrize('graph', [{'can_transport': 'hub'}], indirect=True)
def test_a_dead_can_bus_is_named_as_the_bus_and_logged_in_a_few_lines(graph) -> None:
    """The CAN bus a process can kill: kill -9 of sam-can-hub: winch/status names the bus (not three lost heartbeats), the driver
    and the simulator log it in a few lines without a traceback, and the platform stays level (the
    drives stop by themselves)."""
    _g, procs, monitor = graph
    hub = procs['hub']
    lines0 = {k: len(procs[k].output().splitlines()) for k in ('driver', 'sim')}
    with Watch(monitor) as ex:
        t_kill = time.monotonic()
        hub.send_signal(signal.SIGKILL)
        wait_for(lambda: not hub.alive(), 10, message='the hub killed')

        def named() -> bool:
            st = monitor.get('winch/status')
            return bool(st is not None and not st.enabled and 'bus' in st.message.lower())
        wait_for(named, 10, interval=0.01, message='winch/status to name the bus')
        named_s = time.monotonic() - t_kill
        pause(5.0)
    for k in ('driver', 'sim'):
        new = procs[k].output().splitlines()[lines0[k]:]
        assert not [ln for ln in new if 'Traceback' in ln], (k, new[-40:])
        assert len(new) < 30, (k, len(new), new[-40:])
    print(f'[campaign] {os.environ.get("PYTEST_CURRENT_TEST", "").split(" ")[0]}: sam-can-hub killed -> the bus named'
          f' on winch/status {named_s:.3f} s later; {ex}')
    assert ex.tilt_deg < 0.2 and ex.ee_mm < 5.0, ex
