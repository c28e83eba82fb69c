"""Each entry point of sam_bringup answers --help without starting ROS or any process."""

from __future__ import annotations

import subprocess

import pytest
from sam_node.testing import venv_bin

ENTRY_POINTS = ['sam-demo', 'sam-graph', 'sam-soak', 'sam-sim-samples']


@pytest.mark.parametrize('entry_point', ENTRY_POINTS)
def test_help_exits_zero_and_names_the_command(entry_point: str) -> None:
    r = subprocess.run([str(venv_bin(entry_point)), '--help'], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith(f'usage: {entry_point}'), r.stdout
