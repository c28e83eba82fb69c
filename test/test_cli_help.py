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


def _console_scripts() -> list[str]:
    """Every console script the repository's packages install (their setup.py entry points)."""
    import re
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    names = set()
    for setup_py in root.glob('*/setup.py'):
        names.update(re.findall(r"'(sam-[a-z0-9-]+)\s*=", setup_py.read_text()))
    return sorted(names)


def test_every_console_script_is_found() -> None:
    assert set(NODES) <= set(_console_scripts()) and len(_console_scripts()) > len(NODES)


@pytest.mark.parametrize('entry_point', _console_scripts())
def test_every_console_script_answers_help_in_plain_text(entry_point: str) -> None:
    """Nodes and tools alike (sam-demo, sam-record, sam-winch-commission, ...): --help exits 0,
    names its program, and carries no reST markup of the module docstrings it is made from."""
    r = subprocess.run([str(venv_bin(entry_point)), '--help'], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith(f'usage: {entry_point}'), r.stdout[:200]
    for markup in ('``', ':class:', ':func:', ':mod:', ':meth:', '`'):
        assert markup not in r.stdout, (markup, r.stdout)


def test_stray_arguments_are_the_ones_before_ros_args() -> None:
    from sam_node.cli import stray_arguments

    assert stray_arguments(['-p', 'a:=1']) == ['-p', 'a:=1']
    assert stray_arguments(['x', '--ros-args', '-p', 'a:=1']) == ['x']
    assert stray_arguments(['--ros-args', '-p', 'a:=1']) == []
    assert stray_arguments([]) == []


@pytest.mark.parametrize('entry_point', ['sam-sim', 'sam-wbc'])
def test_a_parameter_without_ros_args_is_refused_not_ignored(entry_point: str) -> None:
    """rcl would ignore ``-p rate_hz:=250.0`` without ``--ros-args`` and run at the default: the
    node refuses to start, naming the argument and the form that works."""
    r = subprocess.run([str(venv_bin(entry_point)), '-p', 'rate_hz:=250.0'], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert "'-p rate_hz:=250.0' comes before --ros-args" in r.stderr
    assert f'{entry_point} --ros-args -p NAME:=VALUE' in r.stderr
