"""sam_node.cli.quiet_after_shutdown: silent only once the node's context is down."""

from __future__ import annotations

import pytest

from sam_node.cli import quiet_after_shutdown


class _Ctx:
    def __init__(self, ok: bool) -> None:
        self._ok = ok

    def ok(self) -> bool:
        return self._ok


class _Node:
    def __init__(self, ok: bool) -> None:
        self.context = _Ctx(ok)
        self.calls = 0

    @quiet_after_shutdown
    def callback(self, x: int) -> int:
        self.calls += 1
        if x < 0:
            raise RuntimeError('publisher context is invalid')
        return 2 * x


def test_results_pass_through() -> None:
    assert _Node(True).callback(3) == 6
    assert _Node(False).callback(3) == 6


def test_an_error_while_running_propagates() -> None:
    with pytest.raises(RuntimeError, match='invalid'):
        _Node(True).callback(-1)


def test_an_error_after_shutdown_ends_the_callback_silently() -> None:
    n = _Node(False)
    assert n.callback(-1) is None
    assert n.calls == 1
