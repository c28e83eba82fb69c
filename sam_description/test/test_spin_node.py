"""cli.spin_node: the executor lets go of the node however spinning ends, Ctrl-C in the teardown included.

The EventsExecutor aborts the process when it is destroyed with callbacks still registered; a
KeyboardInterrupt landing between the end of spinning and the executor's shutdown (rclpy's signal
handler ends the loop at once, Python raises the interrupt at the next bytecode) once cut the
teardown short in CI and the driver exited -6.
"""

from __future__ import annotations

import pytest

from sam_description import cli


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
