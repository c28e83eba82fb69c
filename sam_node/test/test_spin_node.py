"""cli.init_ros and cli.spin_node: a node ends cleanly whenever SIGINT or SIGTERM comes.

rclpy's C++ EventsExecutor aborts the process when it is destroyed with callbacks still
registered, which is what an exception out of its ``spin_once`` leaves (a KeyboardInterrupt, or
the context shut down under it by rclpy's signal handler), as a node signalled in its first
milliseconds of spinning can be: it then exits -6 (SIGABRT).
"""

from __future__ import annotations

import sys
import textwrap

import pytest

from sam_node import cli


class FakeExecutor:
    def __init__(self, interrupt_in: str, times: int = 1) -> None:
        self.calls: list[str] = []
        self.interrupt_in, self.times = interrupt_in, times

    def _maybe(self, name: str) -> None:
        self.calls.append(name)
        if name == self.interrupt_in and self.times > 0:
            self.times -= 1
            raise KeyboardInterrupt

    def add_node(self, node) -> None:
        self._maybe('add_node')

    def spin_once(self, timeout_sec: float) -> None:
        self._maybe('spin_once')

    def remove_node(self, node) -> None:
        self._maybe('remove_node')

    def shutdown(self) -> None:
        self._maybe('shutdown')


class FakeNode:
    context = None


@pytest.mark.parametrize('where', ['remove_node', 'shutdown'])
def test_an_interrupt_in_the_teardown_does_not_cut_it_short(monkeypatch, where):
    ex = FakeExecutor(where, times=2)
    monkeypatch.setattr(cli, 'make_executor', lambda context=None: ex)
    with pytest.raises(KeyboardInterrupt):
        cli.spin_node(FakeNode(), until=lambda: True)
    # both steps ran to their end (the interrupted one again), then the interrupt went on
    assert ex.calls[-1] == 'shutdown' and ex.calls.count(where) == 3
    assert 'remove_node' in ex.calls


def test_an_interrupt_while_spinning_still_tears_down(monkeypatch):
    import rclpy

    ex = FakeExecutor('spin_once')
    monkeypatch.setattr(cli, 'make_executor', lambda context=None: ex)
    monkeypatch.setattr(rclpy, 'ok', lambda *a, **k: True)
    with pytest.raises(KeyboardInterrupt):
        cli.spin_node(FakeNode())
    assert ex.calls == ['add_node', 'spin_once', 'remove_node', 'shutdown']


def test_a_clean_end_tears_down_once(monkeypatch):
    ex = FakeExecutor('none')
    monkeypatch.setattr(cli, 'make_executor', lambda context=None: ex)
    cli.spin_node(FakeNode(), until=lambda: True)
    assert ex.calls == ['add_node', 'remove_node', 'shutdown']


#: a node on init_ros + spin_node that signals itself after argv[2] seconds (argv[1]: INT or TERM)
_SELF_STOPPING_NODE = textwrap.dedent("""
    import os, signal, sys, threading
    import rclpy
    from std_msgs.msg import String
    from sam_node.cli import init_ros, spin_node

    sys.setswitchinterval(2.5e-4)  # as the driver: the GIL changes hands often
    init_ros()
    node = rclpy.create_node('self_stopping')
    try:  # as the entry points: a signal during start-up raises KeyboardInterrupt
        pubs = [node.create_publisher(String, f'x{i}', 10) for i in range(4)]
        subs = [node.create_subscription(String, f'x{i}', lambda m: None, 10) for i in range(4)]
        sig = getattr(signal, 'SIG' + sys.argv[1])
        threading.Timer(float(sys.argv[2]), os.kill, (os.getpid(), sig)).start()
        node.create_timer(0.002, lambda: [p.publish(String(data='a')) for p in pubs])
        spin_node(node)
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    print('clean end', flush=True)
""")


def test_a_signal_in_the_first_milliseconds_of_spinning_ends_the_node_cleanly(spawn):
    """SIGINT or SIGTERM while the executor registers the node's entities (where rclpy's own
    handling could abort the process): spin_node returns, the node is torn down,
    exit 0, every time."""
    procs = []
    for i in range(24):
        sig = ('INT', 'TERM')[i % 2]
        delay = f'{(i // 2) * 0.001:.3f}'  # 0 to 11 ms after the timer, around the first spin_once
        procs.append((sig, delay, spawn(sys.executable, '-c', _SELF_STOPPING_NODE, sig, delay, name=f'node-{i}')))
        if len(procs) % 4 == 0:  # four at a time: the machine has two cores
            for _sig, _delay, p in procs[-4:]:
                p.proc.wait(timeout=60)
    for sig, delay, p in procs:
        rc = p.proc.wait(timeout=60)
        assert rc == 0 and 'clean end' in p.output(), (sig, delay, rc, p.output())
        assert 'callbacks remaining' not in p.output()


def test_a_signal_during_start_up_still_interrupts_it(spawn):
    """Before the node spins, SIGINT raises KeyboardInterrupt as usual: a start-up that waits
    (for drives to boot ...) ends at once."""
    script = textwrap.dedent("""
        import time
        from sam_node.cli import init_ros
        init_ros()
        print('starting', flush=True)
        try:
            time.sleep(60)
        except KeyboardInterrupt:
            print('interrupted', flush=True)
    """)
    p = spawn(sys.executable, '-c', script, name='starting-node')
    p.wait_for_output('starting', 30)
    assert p.stop() == 0
    assert 'interrupted' in p.output()


def test_spin_node_spins_in_the_executor_it_is_given(monkeypatch):
    made = []
    monkeypatch.setattr(cli, 'make_executor', lambda context=None: made.append(context))
    ex = FakeExecutor('none')
    cli.spin_node(FakeNode(), until=lambda: True, executor=ex)
    assert ex.calls == ['add_node', 'remove_node', 'shutdown'] and made == []


def test_without_interrupt_a_signal_during_start_up_only_stops_the_spin(spawn):
    """init_ros(interrupt=False): SIGINT during start-up raises nothing (a teardown that must run
    to its end is not cut short); it sets STOP, and spin_node then returns at once."""
    script = textwrap.dedent("""
        import os, signal, time
        import rclpy
        from sam_node import cli
        cli.init_ros(interrupt=False)
        node = rclpy.create_node('uninterrupted')
        print('starting', flush=True)
        deadline = time.monotonic() + 60
        while not cli.STOP.is_set() and time.monotonic() < deadline:
            time.sleep(0.01)
        cli.spin_node(node)
        node.destroy_node()
        rclpy.try_shutdown()
        print('not interrupted' if cli.STOP.is_set() else 'no signal', flush=True)
    """)
    p = spawn(sys.executable, '-c', script, name='uninterrupted-node')
    p.wait_for_output('starting', 30)
    assert p.stop() == 0
    assert 'not interrupted' in p.output()
