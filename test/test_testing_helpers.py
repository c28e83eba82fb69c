"""The shared test helpers: process lifetime by PID, condition waits, the private ROS domain."""

from __future__ import annotations

import os
import sys

import pytest

from sam_node.testing import EntryPointProcess, claim_ros_domain, wait_for

STUBBORN = r'''
import signal, sys, time
signal.signal(signal.SIGINT, signal.SIG_IGN)
print("ready", flush=True)
while True:
    time.sleep(0.1)
'''


def test_output_after_stop(tmp_path) -> None:
    p = EntryPointProcess(sys.executable, ['-c', 'print("hello")'], log_dir=tmp_path)
    p.proc.wait(10)
    assert p.stop() == 0
    assert 'hello' in p.output()
    assert p.stop() == 0  # idempotent


def test_a_process_ignoring_sigint_is_still_ended(tmp_path) -> None:
    p = EntryPointProcess(sys.executable, ['-c', STUBBORN], log_dir=tmp_path)
    p.wait_for_output('ready', 20)
    rc = p.stop(grace=0.5)
    assert not p.alive() and rc == -15  # SIGINT ignored, SIGTERM ended it
    with pytest.raises(ProcessLookupError):
        os.kill(p.pid, 0)


def test_wait_for_output_reports_an_early_exit(tmp_path) -> None:
    p = EntryPointProcess(sys.executable, ['-c', 'import sys; print("boom"); sys.exit(3)'], log_dir=tmp_path)
    with pytest.raises(RuntimeError, match='exited with 3'):
        p.wait_for_output('never printed', 20)
    p.stop()


def test_missing_entry_point_is_a_clear_error(tmp_path) -> None:
    with pytest.raises(FileNotFoundError, match='run `make setup`'):
        EntryPointProcess('sam-no-such-node', [], log_dir=tmp_path)


def test_wait_for_returns_the_value_or_times_out() -> None:
    calls = []
    assert wait_for(lambda: calls.append(1) or (len(calls) >= 3 and 'ok'), 5.0, interval=0.001) == 'ok'
    with pytest.raises(TimeoutError, match='the impossible'):
        wait_for(lambda: False, 0.05, message='the impossible')


def test_ros_isolation_is_exported_to_children() -> None:
    domain = claim_ros_domain()
    assert os.environ['ROS_DOMAIN_ID'] == str(domain) and 1 <= domain <= 100
    assert os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    assert claim_ros_domain() == domain  # one claim per process
