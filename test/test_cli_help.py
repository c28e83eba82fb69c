"""Every node's entry point answers --help without starting ROS or touching hardware."""

from __future__ import annotations

import subprocess

import pytest

from sam_node.cli import help_requested
from sam_node.testing import venv_bin

NODES = ['sam-winch-driver', 'sam-sim', 'sam-wbc', 'sam-admittance', 'sam-teleop', 'sam-joy', 'sam-trajectory']


@pytest.mark.parametrize('entry_point', NODES)
def test_help_exits_zero_and_describes_the_node(entry_point: str) -> None:
    r = subprocess.run([str(venv_bin(entry_point)), '--help'], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith(f'usage: {entry_point}')
    assert '--ros-args' in r.stdout and 'Topics' in r.stdout or 'topic' in r.stdout.lower()


def test_help_only_before_ros_args() -> None:
    assert help_requested(['--help'])
    assert help_requested(['-h', '--ros-args', '-p', 'a:=1'])
    assert not help_requested(['--ros-args', '-p', 'help:=1', '--help'])
    assert not help_requested([])


@pytest.mark.parametrize('entry_point', NODES)
def test_help_is_plain_text_for_a_terminal(entry_point: str) -> None:
    r = subprocess.run([str(venv_bin(entry_point)), '--help'], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    for markup in ('``', ':class:', ':func:', ':mod:', ':meth:', '`'):
        assert markup not in r.stdout, (markup, r.stdout)


def test_plain_text_strips_rest_markup() -> None:
    from sam_node.cli import plain_text

    doc = """``sam-x``: :class:`~a.b.Teleop` and :mod:`sam_wbc.latency`, `interpreted`, **bold**.

    Example::

        sam-x --ros-args -p rate_hz:=``1``
    """
    assert plain_text(doc) == ('sam-x: Teleop and sam_wbc.latency, interpreted, bold.\n\nExample:\n\n'
                               '    sam-x --ros-args -p rate_hz:=1')
