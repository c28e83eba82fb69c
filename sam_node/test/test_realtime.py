"""sam_node.realtime: SCHED_FIFO for a whole node process, or a clear refusal."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest

from sam_node.realtime import (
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
        from sam_node.realtime import make_process_realtime, process_policy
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
    from sam_node.realtime import thread_ids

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
    import sam_node.realtime as rt

    node = _Node()
    assert rt.make_node_realtime(node, 0) is False and node.log.lines == []
    monkeypatch.setattr(rt, 'make_process_realtime', lambda prio: 'SCHED_FIFO refused (needs root)')
    assert rt.make_node_realtime(node, 7, 'process_realtime_priority') is False
    assert node.log.lines == [('warn', 'process_realtime_priority 7: SCHED_FIFO refused (needs root)')]
    monkeypatch.setattr(rt, 'make_process_realtime', lambda prio: '')
    assert rt.make_node_realtime(node, 7) is True
    assert node.log.lines[-1] == ('info', 'every thread of sam_test at SCHED_FIFO priority 7')


# ---------------------------------------------------------------------------- CPU affinity
@pytest.mark.parametrize('bad', ['1', 1, [1.0], [True], [-1], [10_000]])
def test_invalid_cpu_lists_are_refused_naming_the_machines_cpus(bad) -> None:
    from sam_node.realtime import validate_cpus

    with pytest.raises(ValueError, match='cpu_affinity'):
        validate_cpus(bad)


def test_empty_cpu_list_changes_nothing() -> None:
    from sam_node.realtime import process_affinity, set_process_affinity, validate_cpus

    assert validate_cpus([]) is None and validate_cpus(None) is None
    before = process_affinity()
    assert set_process_affinity([]) == ''
    assert process_affinity() == before


def test_every_thread_of_another_process_is_pinned_and_new_threads_inherit() -> None:
    """In a child (this test process keeps its CPUs): the threads started before the call are
    moved by pid; a thread the child starts afterwards has the same mask."""
    from sam_node.realtime import available_cpus, process_affinity, set_process_affinity

    cpu = max(available_cpus())
    code = textwrap.dedent('''
        import os, sys, threading
        t = threading.Thread(target=sys.stdin.readline); t.start()
        print("up", flush=True); t.join()
        after = []
        n = threading.Thread(target=lambda: after.append(sorted(os.sched_getaffinity(0)))); n.start(); n.join()
        print(after[0], flush=True)
        sys.stdin.read()
    ''')
    child = subprocess.Popen([sys.executable, '-c', code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == 'up'
        assert set_process_affinity([cpu], pid=child.pid) == ''
        masks = process_affinity(child.pid)
        assert len(masks) >= 2 and all(m == {cpu} for m in masks), masks
        child.stdin.write('\n')
        child.stdin.flush()
        assert child.stdout.readline().strip() == f'[{cpu}]'
    finally:
        child.communicate('', timeout=30)


# ---------------------------------------------------------------------------- wake-up latency
@pytest.mark.parametrize('bad', [-2, 1.5, '0', True, None, 2_000_000_001])
def test_invalid_latencies_are_refused_with_the_range(bad) -> None:
    from sam_node.realtime import validate_latency

    with pytest.raises(ValueError, match=r'cpu_dma_latency_us must be -1 \(no request\) or 0\.\.2000000000'):
        validate_latency(bad, allow_none=True)


def test_minus_one_is_no_request_and_an_unwritable_device_is_a_reason(tmp_path) -> None:
    from sam_node.realtime import CpuLatencyRequest

    assert CpuLatencyRequest.open(-1) == (None, '')
    request, why = CpuLatencyRequest.open(0, path=str(tmp_path / 'missing' / 'cpu_dma_latency'))
    assert request is None
    assert 'request of 0 us refused' in why and 'No such file' in why and 'CPUs may idle deeply' in why


def test_the_request_is_written_as_the_kernel_reads_it_and_released_on_close(tmp_path) -> None:
    """On a regular file standing in for the device: a 32-bit little-endian int, as the kernel's
    PM QoS interface takes it; closing ends the request (the descriptor is gone)."""
    from sam_node.realtime import CpuLatencyRequest

    fake = tmp_path / 'cpu_dma_latency'
    fake.write_bytes(b'')
    with CpuLatencyRequest(25, path=str(fake)) as request:
        assert request.held and fake.read_bytes() == (25).to_bytes(4, 'little')
        assert CpuLatencyRequest.current(str(fake)) == 25
    assert not request.held
    request.close()  # twice is harmless


def test_the_machines_limit_is_held_while_open(tmp_path) -> None:
    """On the real device where this user may write it: 0 while held (the lowest request wins)."""
    from sam_node.realtime import CpuLatencyRequest

    if not os.access(CpuLatencyRequest.PATH, os.W_OK):
        request, why = CpuLatencyRequest.open(0)
        assert request is None and 'refused' in why
        return
    before = CpuLatencyRequest.current()
    with CpuLatencyRequest(0):
        assert CpuLatencyRequest.current() == 0
    assert 0 <= CpuLatencyRequest.current() <= before


def test_node_cpu_helper_logs_what_it_applied_and_what_was_refused(monkeypatch, tmp_path) -> None:
    import sam_node.realtime as rt

    node = _Node()
    assert rt.tune_node_cpus(node, None, -1) is None and node.log.lines == []
    monkeypatch.setattr(rt, 'set_process_affinity', lambda cpus: 'CPU affinity [0] refused (Invalid argument)')
    monkeypatch.setattr(rt.CpuLatencyRequest, 'PATH', str(tmp_path / 'none'))
    assert rt.tune_node_cpus(node, [0], 0) is None
    assert node.log.lines[0] == ('warn', 'cpu_affinity: CPU affinity [0] refused (Invalid argument)')
    assert node.log.lines[1][0] == 'warn' and node.log.lines[1][1].startswith('cpu_dma_latency_us: CPU wake-up')
    fake = tmp_path / 'dev'
    fake.write_bytes(b'')
    monkeypatch.setattr(rt.CpuLatencyRequest, 'PATH', str(fake))
    monkeypatch.setattr(rt, 'set_process_affinity', lambda cpus: '')
    request = rt.tune_node_cpus(node, [0], 0)
    assert request is not None and request.held
    assert node.log.lines[-2:] == [('info', 'every thread of sam_test on CPU [0]'),
                                   ('info', 'CPU wake-up latency held at 0 us (machine-wide, while sam_test runs)')]
    request.close()
