"""sam_description.realtime: SCHED_FIFO for a whole node process, or a clear refusal."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest

from sam_description.realtime import (
    MAX_PRIORITY,
    can_use_realtime,
    make_process_realtime,
    process_policy,
    validate_priority,
)


@pytest.mark.parametrize('bad', [-1, MAX_PRIORITY + 1, 1.5, '10', True, None])
def test_invalid_priorities_are_refused_with_the_range(bad) -> None:
    with pytest.raises(ValueError, match=r'realtime_priority must be 0 .* 1\.\.98'):
        validate_priority(bad)


def test_zero_is_normal_scheduling_and_changes_nothing() -> None:
    before = process_policy()
    assert make_process_realtime(0) == ''
    assert process_policy() == before


def test_every_thread_of_the_process_is_switched_or_none_is() -> None:
    """In a child process (this one keeps normal scheduling): threads started before and after the
    call are all SCHED_FIFO when permitted; when refused, none is and the reason is returned."""
    code = textwrap.dedent('''
        import os, threading, time
        from sam_description.realtime import make_process_realtime, process_policy
        stop = threading.Event()
        before = threading.Thread(target=stop.wait); before.start()
        why = make_process_realtime(5)
        after_policy = []
        t = threading.Thread(target=lambda: after_policy.append(os.sched_getscheduler(0))); t.start(); t.join()
        pol = process_policy()
        stop.set(); before.join()
        print(repr(why), sorted(pol), after_policy)
    ''')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=60, check=True).stdout
    why, rest = out.split(' ', 1)
    if can_use_realtime():
        assert why == "''", out
        assert rest.strip() == f'[{os.SCHED_FIFO}] [{os.SCHED_FIFO}]', out
    else:
        assert 'refused' in why, out
        assert str(os.SCHED_FIFO) not in rest, out


def test_another_process_is_switched_by_pid() -> None:
    """``pid``: every thread of a child (started before the call) under SCHED_FIFO, or a refusal."""
    from sam_description.realtime import thread_ids

    code = 'import threading, sys; t = threading.Thread(target=sys.stdin.read); t.start(); print("up", flush=True); t.join()'
    child = subprocess.Popen([sys.executable, '-c', code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == 'up'
        tids = thread_ids(child.pid)
        assert len(tids) >= 2
        why = make_process_realtime(5, pid=child.pid)
        policies = {os.sched_getscheduler(t) for t in tids}
        if can_use_realtime():
            assert why == '' and policies == {os.SCHED_FIFO}
        else:
            assert 'refused' in why and os.SCHED_FIFO not in policies
    finally:
        child.communicate('', timeout=30)
    assert make_process_realtime(5, pid=child.pid) == ''  # ended: nothing left to switch


class _Logger:
    def __init__(self) -> None:
        self.lines: list[tuple[str, str]] = []

    def warning(self, text: str) -> None:
        self.lines.append(('warn', text))

    def info(self, text: str) -> None:
        self.lines.append(('info', text))


class _Node:
    def __init__(self) -> None:
        self.log = _Logger()

    def get_logger(self) -> _Logger:
        return self.log

    def get_name(self) -> str:
        return 'sam_test'


def test_node_helper_logs_a_refusal_naming_the_parameter(monkeypatch) -> None:
    import sam_description.realtime as rt

    node = _Node()
    assert rt.make_node_realtime(node, 0) is False and node.log.lines == []
    monkeypatch.setattr(rt, 'make_process_realtime', lambda prio: 'SCHED_FIFO refused (needs root)')
    assert rt.make_node_realtime(node, 7, 'process_realtime_priority') is False
    assert node.log.lines == [('warn', 'process_realtime_priority 7: SCHED_FIFO refused (needs root)')]
    monkeypatch.setattr(rt, 'make_process_realtime', lambda prio: '')
    assert rt.make_node_realtime(node, 7) is True
    assert node.log.lines[-1] == ('info', 'every thread of sam_test at SCHED_FIFO priority 7')
