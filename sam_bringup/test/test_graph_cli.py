"""sam-graph's options reach the graph it starts: which processes, on which clock (no process started)."""

from __future__ import annotations

from pathlib import Path

import pytest

from sam_bringup import graph


class _Monitor:
    def __init__(self, namespace: str) -> None:
        self.namespace = namespace

    def close(self) -> None:
        pass


@pytest.mark.parametrize(('args', 'sim_time', 'tf'), [
    ([], True, True),  # simulation time: the viewer's tf by default (in the bag too)
    (['--no-tf'], True, False),
    (['--real-time'], False, False),  # real time: no process beside the loop unless asked
    (['--real-time', '--tf'], False, True),
])
def test_tf_is_started_as_asked(monkeypatch, tmp_path: Path, args: list[str], sim_time: bool, tf: bool) -> None:
    seen = []

    def start(g, run, *rest, **kw):
        seen.append(run)
        raise KeyboardInterrupt  # as Ctrl-C: the graph ends before anything ran

    monkeypatch.setattr(graph, 'start_closed_loop', start)
    monkeypatch.setattr(graph, 'Monitor', _Monitor)
    monkeypatch.setattr(graph.signal, 'signal', lambda *a: None)  # keep this process's SIGTERM handler
    assert graph.main([*args, '--logs', str(tmp_path / 'logs')]) == 0
    (run,) = seen
    assert run.sim_time == sim_time and run.starts_state_publisher() == tf
