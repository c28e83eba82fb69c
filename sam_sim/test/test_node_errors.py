"""sam-sim's error paths as an operator sees them in the terminal: one line per problem, no
traceback (a parameter of the wrong type; the CAN hub killed under the running simulator)."""

from __future__ import annotations

import signal

import pytest
from sam_node.testing import wait_for

pytestmark = [pytest.mark.ros, pytest.mark.system]


def test_a_parameter_of_the_wrong_type_is_one_line_naming_it(spawn) -> None:
    proc = spawn('sam-sim', '--ros-args', '-p', 'rate_hz:=fast', name='sam-sim-fast')
    wait_for(lambda: not proc.alive(), 30.0, message='sam-sim to exit')
    assert proc.proc.returncode == 1
    lines = [ln for ln in proc.output().splitlines() if ln.strip()]
    expected = ("ERROR: sam-sim: parameter 'rate_hz' = 'fast' is invalid: expected a finite number "
                '(physics step rate [Hz], in [100, 10000])')
    assert lines == [expected], lines


def test_a_killed_can_hub_is_named_once_and_the_log_stays_short(spawn) -> None:
    """The hub dies under sam-sim (no driver: the drives' heartbeats are the only traffic): one
    line names the bus, the drives' failed frames are counted, not logged; the stop is clean."""
    hub = spawn('sam-can-hub', '-p', '0', name='hub')
    url = hub.wait_for_output(r'ws://127\.0\.0\.1:\d+/', 20.0).group(0)
    sim = spawn('sam-sim', '--ros-args', '-p', 'can_interface:=remote', '-p', f'can_channel:={url}',
                '-p', 'rate_hz:=500.0', '-p', 'can_sync_queue:=false', name='sim')
    sim.wait_for_output(r'sam-sim running', 30.0)
    hub.send_signal(signal.SIGKILL)
    sim.wait_for_output(r'CAN bus .* lost \(', 20.0)
    k = sim.output().count('no effort command')
    # two more of the sim's periodic lines (every 2 s): 2000 steps of drives with a dead bus
    wait_for(lambda: sim.output().count('no effort command') >= k + 2, 10.0, message='4 s after the loss')
    rc = sim.stop()
    out = sim.output()
    assert rc == 0, out
    assert 'Traceback' not in out, out
    assert out.count(' lost (') == 1, out
    assert len(out.splitlines()) < 30, out
