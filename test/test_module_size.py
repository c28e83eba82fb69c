"""Every package's Python modules stay short, or say at their top why not; none edits ``sys.path``.

The packages are the top-level folders with a ``package.xml``; their Python files are every
``*.py`` below them (``test/`` included) outside ``build/``, ``install/``, ``log/``, ``.venv/``,
``__pycache__/`` and ``*.egg-info/``.

- **Size**: a module of more than :data:`MAX_LINES` lines must state the reason at its top: its
  first line (after a ``#!`` line, if any) is a ``#`` comment starting with :data:`MARKER`, the
  comment going on to say what makes it the longest and why it stays one module, e.g.::

      # The longest node module by its docstring, which is sam-sim's --help: every topic, ...

  Any other long module is to be split along its seams (one job per module, its name saying it).
- **Imports**: no module of a package, nor of the top-level ``test/`` (and its ``conftest.py``),
  calls ``sys.path.insert``, ``sys.path.append`` or ``sys.path.extend``: the packages are
  installed in the venv and imported by their names.
- **Test folders are not packages**: no ``test/`` folder holds an ``__init__.py``. The packages'
  source folders are on ``sys.path`` (editable installs), so such a folder would be imported as the
  top-level package ``test``, a name the standard library and the top-level ``test/`` (with its
  ``conftest.py``) also take, and relative imports between test modules would depend on which of
  them was imported first. A helper that tests share lives in its package, imported by its name.
- **One way to declare and validate parameters**: outside :mod:`sam_node.params`, no package
  module (tests aside) calls rclpy's ``declare_parameter(s)`` or ``add_on_set_parameters_callback``;
  every node declares a ``ParamTable`` and validates changes with ``install_param_validation``.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
#: the longest a module may be without a stated reason [lines]
MAX_LINES = 600
#: how the first line of a longer module starts
MARKER = '# The longest'
#: folders that hold no sources of the package
SKIP_DIRS = {'build', 'install', 'log', '.venv', '__pycache__'}


def _skipped(path: Path) -> bool:
    return any(part in SKIP_DIRS or part.endswith('.egg-info') for part in path.relative_to(ROOT).parts[:-1])


def package_modules() -> list[Path]:
    """The Python files of every package (module doc)."""
    return sorted(py for xml in sorted(ROOT.glob('*/package.xml')) for py in xml.parent.rglob('*.py')
                  if not _skipped(py))


def states_its_length(text: str) -> bool:
    """Whether a module's first line (after a ``#!`` line) is the :data:`MARKER` comment."""
    lines = text.splitlines()
    if lines and lines[0].startswith('#!'):
        lines = lines[1:]
    return bool(lines) and lines[0].startswith(MARKER + ' ')


def edits_sys_path(text: str) -> list[int]:
    """The lines of ``sys.path.insert/append/extend(...)`` calls in a module's source."""
    out = []
    for node in ast.walk(ast.parse(text)):
        f = node.func if isinstance(node, ast.Call) else None
        if (isinstance(f, ast.Attribute) and f.attr in ('insert', 'append', 'extend')
                and isinstance(f.value, ast.Attribute) and f.value.attr == 'path'
                and isinstance(f.value.value, ast.Name) and f.value.value.id == 'sys'):
            out.append(node.lineno)
    return out


def test_the_walk_finds_every_package() -> None:
    found = {py.relative_to(ROOT).parts[0] for py in package_modules()}
    assert {'sam_wbc', 'sam_sim', 'sam_node', 'bags'} <= found, found
    assert all('build' not in py.relative_to(ROOT).parts for py in package_modules())


def test_the_marker_rule() -> None:
    assert states_its_length(f'{MARKER} node module by its docstring: ...\n"""Doc."""\n')
    assert states_its_length(f'#!/usr/bin/env python3\n{MARKER} module: ...\n')
    assert not states_its_length('"""Doc."""\n' + f'{MARKER} module: ...\n')
    assert not states_its_length('# the longest, in lower case\n')
    assert not states_its_length('')
    assert edits_sys_path('import sys\nsys.path.insert(0, "x")\n') == [2]
    assert edits_sys_path('"""sys.path.append is not called here."""\n') == []


def test_no_long_module_without_its_reason() -> None:
    long = []
    for py in package_modules():
        text = py.read_text(encoding='utf-8')
        n = len(text.splitlines())
        if n > MAX_LINES and not states_its_length(text):
            long.append(f'{py.relative_to(ROOT)}: {n} lines')
    assert not long, (f'modules over {MAX_LINES} lines without a reason at their top (a first line '
                      f'"{MARKER} ...", see this test\'s docstring); split them or state why: ' + '; '.join(long))


#: the rclpy calls that only sam_node.params makes (module doc)
PARAMETER_CALLS = ('declare_parameter', 'declare_parameters', 'add_on_set_parameters_callback')


def parameter_calls(text: str) -> list[tuple[int, str]]:
    """The lines and names of :data:`PARAMETER_CALLS` made as methods in a module's source."""
    return [(node.lineno, node.func.attr) for node in ast.walk(ast.parse(text))
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
            and node.func.attr in PARAMETER_CALLS]


def test_parameter_calls_are_found() -> None:
    assert parameter_calls('n.declare_parameter("a", 1)\nself.add_on_set_parameters_callback(f)\n') == [
        (1, 'declare_parameter'), (2, 'add_on_set_parameters_callback')]
    assert parameter_calls('declare(node, spec)\n') == []


def test_parameters_only_through_the_node_toolkit() -> None:
    toolkit = ROOT / 'sam_node' / 'sam_node' / 'params.py'
    found = [f'{py.relative_to(ROOT)}:{line} {name}' for py in package_modules()
             if py != toolkit and 'test' not in py.relative_to(ROOT).parts
             for line, name in parameter_calls(py.read_text(encoding='utf-8'))]
    assert toolkit.is_file() and parameter_calls(toolkit.read_text(encoding='utf-8'))
    assert not found, ('parameters declared or validated outside sam_node.params (use ParamTable and '
                       'install_param_validation): ' + ', '.join(found))


def test_no_module_edits_sys_path() -> None:
    files = [*package_modules(), *sorted((ROOT / 'test').rglob('*.py')), ROOT / 'conftest.py']
    found = [f'{py.relative_to(ROOT)}:{line}' for py in files if py.is_file() and not _skipped(py)
             for line in edits_sys_path(py.read_text(encoding='utf-8'))]
    assert not found, 'sys.path edited (import the installed packages by their names instead): ' + ', '.join(found)


def test_no_test_folder_is_a_python_package() -> None:
    found = [str(init.relative_to(ROOT)) for init in sorted(ROOT.glob('*/test/__init__.py'))
             + sorted(ROOT.glob('test/__init__.py'))]
    assert not found, ('test folders with an __init__.py (imported as the top-level package "test", '
                       'which the standard library and test/ also are): ' + ', '.join(found))
