"""Each package's imports are declared in its package.xml, and the declared graph of the
repository's packages has no cycle.

For every folder with a ``package.xml``, every Python file is parsed (``ast``) and the top-level
module of each import is checked against the package's declared dependencies:

- a file outside ``test/`` may use what ``<depend>`` or ``<exec_depend>`` declares;
- a file under ``test/`` may also use ``<test_depend>``.

The dependency an import needs is its rosdep key: for a package of this repository its
``<name>`` (``sam_bags`` is the ``bags`` folder); for a third-party Python library the key in
``THIRD_PARTY``; for any other module a ROS package of the same name, which the ament index must
know. Standard-library modules (``sys.stdlib_module_names``) and the package's own modules need
nothing; a package's ``setup.py`` is its build script, run by colcon and pip, not installed, and
is not checked.

Lazy imports inside functions count, and so do ``importlib.import_module('x')`` and
``pytest.importorskip('x')`` with a literal name. A declared dependency on a repository package
that no file imports fails too. The graph of the declared dependencies between the repository's
packages (build, exec and test: colcon orders by all of them and refuses any cycle) must be
acyclic, so that every package's imports point downwards.
"""

from __future__ import annotations

import ast
import os
import sys
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
#: the folders of a package that are not its sources
SKIP_DIRS = {'build', 'install', 'log', '__pycache__', 'resource'}

RUN_TAGS = ('depend', 'exec_depend', 'build_export_depend')
TEST_TAGS = ('test_depend',)
BUILD_TAGS = ('depend', 'build_depend', 'buildtool_depend')

#: The rosdep key of each third-party library the packages import, by its top-level module. The
#: key is the rosdep database's where it has one (``pinocchio`` and ``eigenpy`` are ROS packages
#: there, from the ``pin`` wheel here; ``canopen-pip``, ``mcap-ros2-support`` and
#: ``python3-rosbags-pip`` install with pip). A library that the database has no key for gets
#: the name a rule for it would take: ``python3-<name>`` where Debian ships it as that package,
#: otherwise the database's convention for pip-only libraries, ``python3-<PyPI
#: name>-pip`` (``python-`` dropped, as ``python-can`` is ``python3-can``). Those keys are
#: ``NO_ROSDEP_RULE``: ``rosdep install`` must skip them (``--skip-keys``), and requirements.txt
#: installs them.
THIRD_PARTY = {
    'numpy': 'python3-numpy',
    'yaml': 'python3-yaml',
    'can': 'python3-can',
    'msgpack': 'python3-msgpack',
    'matplotlib': 'python3-matplotlib',
    'mpl_toolkits': 'python3-matplotlib',
    'tqdm': 'python3-tqdm',
    'websockets': 'python3-websockets',
    'google': 'python3-protobuf',  # google.protobuf
    'pytest': 'python3-pytest',
    'hypothesis': 'python3-hypothesis',
    'pinocchio': 'pinocchio',
    'eigenpy': 'eigenpy',
    'canopen': 'canopen-pip',
    'mcap_ros2': 'mcap-ros2-support',
    'rosbags': 'python3-rosbags-pip',
    'zstandard': 'python3-zstandard',
    'lz4': 'python3-lz4',
    'mcap': 'python3-mcap-pip',
    'foxglove': 'python3-foxglove-sdk-pip',
    'can_remote': 'python3-can-remote-pip',
}
NO_ROSDEP_RULE = {'python3-zstandard', 'python3-lz4', 'python3-mcap-pip', 'python3-foxglove-sdk-pip',
                  'python3-can-remote-pip'}


@dataclass
class Package:
    name: str
    path: Path
    run: set[str] = field(default_factory=set)
    test: set[str] = field(default_factory=set)
    build: set[str] = field(default_factory=set)


def _packages() -> dict[str, Package]:
    out: dict[str, Package] = {}
    for xml in sorted(ROOT.glob('*/package.xml')):
        root = ET.parse(xml).getroot()
        pkg = Package(root.findtext('name', '').strip(), xml.parent)

        def deps(tags: tuple[str, ...], root: ET.Element = root) -> set[str]:
            return {(e.text or '').strip() for t in tags for e in root.findall(t)}
        pkg.run, pkg.test, pkg.build = deps(RUN_TAGS), deps(TEST_TAGS), deps(BUILD_TAGS)
        out[pkg.name] = pkg
    return out


PACKAGES = _packages()


def _ament_packages() -> set[str]:
    """The ROS packages the ament index of this interpreter's prefix and of AMENT_PREFIX_PATH knows."""
    prefixes = [sys.prefix, *filter(None, os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep))]
    names: set[str] = set()
    for prefix in prefixes:
        index = Path(prefix) / 'share' / 'ament_index' / 'resource_index' / 'packages'
        if index.is_dir():
            names.update(f.name for f in index.iterdir())
    return names


ROS_PACKAGES = _ament_packages()


def _python_files(pkg: Package) -> list[Path]:
    files = []
    for f in sorted(pkg.path.rglob('*.py')):
        rel = f.relative_to(pkg.path).parts
        if any(p in SKIP_DIRS or p.endswith('.egg-info') or p.startswith('.') for p in rel[:-1]):
            continue
        if rel == ('setup.py',):
            continue  # the build script
        files.append(f)
    return files


def _imported_modules(tree: ast.AST) -> set[str]:
    """The absolute module names ``tree`` imports (relative imports stay inside the package)."""
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module)
        elif isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant) \
                and isinstance(node.args[0].value, str):
            func = node.func
            called = func.attr if isinstance(func, ast.Attribute) else getattr(func, 'id', None)
            if called in ('import_module', 'importorskip'):
                names.add(node.args[0].value)
    return names


def _imports(pkg: Package) -> dict[Path, set[str]]:
    """{file: the top-level modules it imports, less the standard library and ``pkg`` itself}."""
    out: dict[Path, set[str]] = {}
    for f in _python_files(pkg):
        tops = {m.split('.')[0] for m in _imported_modules(ast.parse(f.read_text(), filename=str(f)))}
        used = tops - sys.stdlib_module_names - {'__future__', pkg.name}
        if used:
            out[f] = used
    return out


def _repo_imports(pkg: Package) -> dict[Path, set[str]]:
    """{file: the repository packages (other than ``pkg``) it imports}."""
    out = {f: used & set(PACKAGES) for f, used in _imports(pkg).items()}
    return {f: used for f, used in out.items() if used}


def _key(module: str) -> str | None:
    """The rosdep key an import of top-level ``module`` needs, or None for an unknown module."""
    if module in THIRD_PARTY:
        return THIRD_PARTY[module]
    if module in PACKAGES or module in ROS_PACKAGES:
        return module
    return None


def _is_test(pkg: Package, f: Path) -> bool:
    return f.relative_to(pkg.path).parts[0] == 'test'


def test_the_repository_has_its_packages() -> None:
    # the checks below are only as good as the package lists they run over
    assert {'rclpy', 'sensor_msgs', 'std_msgs', 'builtin_interfaces', 'rcl_interfaces'} <= ROS_PACKAGES
    assert {'sam_msgs', 'tf2_msgs', 'sam_description', 'sam_node', 'sam_wbc', 'sam_admittance', 'sam_winch_driver',
            'sam_sim', 'sam_bags', 'sam_viz', 'sam_bringup'} <= set(PACKAGES)
    assert PACKAGES['sam_bags'].path.name == 'bags'


def _undeclared(pkg: Package) -> list[str]:
    """One line for each import of ``pkg`` (by its code, and by its tests) that its package.xml does
    not declare, naming the first file that imports it."""
    files: dict[tuple[str, str], list[Path]] = {}
    for f, used in _imports(pkg).items():
        test = _is_test(pkg, f)
        allowed = pkg.run | pkg.test if test else pkg.run
        for module in used:
            if _key(module) not in allowed:
                files.setdefault(('test_depend' if test else 'exec_depend', module), []).append(f)
    missing = []
    for (tag, module), where in sorted(files.items()):
        first = f'{pkg.name}: {where[0].relative_to(pkg.path.parent)}'
        more = f' (and {len(where) - 1} more)' if len(where) > 1 else ''
        key = _key(module)
        if key is None:
            missing.append(f'{first}{more} imports {module}, which is neither a ROS package the ament index '
                           f'knows nor a library of THIRD_PARTY: add its rosdep key to THIRD_PARTY in '
                           f'{Path(__file__).name}')
        else:
            missing.append(f'{first}{more} imports {module}: add <{tag}>{key}</{tag}> to '
                           f'{pkg.path.name}/package.xml')
    return missing


@pytest.mark.parametrize('name', sorted(PACKAGES))
def test_every_import_is_declared(name: str) -> None:
    missing = _undeclared(PACKAGES[name])
    assert not missing, '\n'.join(missing)


def test_an_undeclared_import_is_named_with_the_key_to_add(tmp_path: Path) -> None:
    (tmp_path / 'pkg' / 'pkg').mkdir(parents=True)
    (tmp_path / 'pkg' / 'test').mkdir()
    (tmp_path / 'pkg' / 'setup.py').write_text('import setuptools\n')
    (tmp_path / 'pkg' / 'pkg' / 'helper.py').write_text('import json\n')
    (tmp_path / 'pkg' / 'pkg' / 'node.py').write_text(
        'import os\nimport numpy as np\nfrom rclpy.node import Node\nfrom sensor_msgs.msg import Joy\n'
        'from pkg import helper\nimport sam_msgs.msg\n'
        'def f():\n    import mcap.reader\n    import no_such_module_anywhere\n')
    (tmp_path / 'pkg' / 'pkg' / 'scene.py').write_text('import mcap\nimport pytest\n')
    (tmp_path / 'pkg' / 'test' / 'test_node.py').write_text(
        'import pytest\nimport numpy\ncanopen = pytest.importorskip("canopen")\n')
    pkg = Package('pkg', tmp_path / 'pkg', run={'rclpy', 'sam_msgs', 'python3-numpy'}, test={'python3-pytest'})
    assert _undeclared(pkg) == [
        ('pkg: pkg/pkg/node.py (and 1 more) imports mcap: add <exec_depend>python3-mcap-pip</exec_depend> to '
         'pkg/package.xml'),
        ('pkg: pkg/pkg/node.py imports no_such_module_anywhere, which is neither a ROS package the ament index '
         'knows nor a library of THIRD_PARTY: add its rosdep key to THIRD_PARTY in test_package_dependencies.py'),
        'pkg: pkg/pkg/scene.py imports pytest: add <exec_depend>python3-pytest</exec_depend> to pkg/package.xml',
        'pkg: pkg/pkg/node.py imports sensor_msgs: add <exec_depend>sensor_msgs</exec_depend> to pkg/package.xml',
        'pkg: pkg/test/test_node.py imports canopen: add <test_depend>canopen-pip</test_depend> to pkg/package.xml',
    ]
    # declared, only the unknown module is left
    pkg.run |= {'sensor_msgs', 'python3-mcap-pip', 'python3-pytest', 'canopen-pip'}
    assert [line.split(',')[0] for line in _undeclared(pkg)] == ['pkg: pkg/pkg/node.py imports no_such_module_anywhere']


@pytest.mark.parametrize('name', sorted(PACKAGES))
def test_every_declared_repository_dependency_is_imported(name: str) -> None:
    pkg = PACKAGES[name]
    imports = _repo_imports(pkg)
    used_by_code = set().union(*(u for f, u in imports.items() if not _is_test(pkg, f)))
    used_by_tests = set().union(*(u for f, u in imports.items() if _is_test(pkg, f)))
    unused = [f'<exec_depend>{d}</exec_depend>: no file outside test/ imports it'
              for d in sorted((pkg.run & set(PACKAGES)) - used_by_code)]
    unused += [f'<test_depend>{d}</test_depend>: no test imports it'
               for d in sorted((pkg.test & set(PACKAGES)) - used_by_tests - pkg.run)]
    assert not unused, f'{name}/package.xml declares unused dependencies:\n' + '\n'.join(unused)


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """A cycle of ``graph`` as a path [a, b, ..., a], or None."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(n: str) -> list[str] | None:
        state[n] = 1
        path.append(n)
        for m in sorted(graph.get(n, ())):
            if state.get(m) == 1:
                return path[path.index(m):] + [m]
            if m not in state:
                found = visit(m)
                if found:
                    return found
        path.pop()
        state[n] = 2
        return None

    for n in sorted(graph):
        if n not in state:
            found = visit(n)
            if found:
                return found
    return None


def test_the_declared_dependency_graph_is_acyclic() -> None:
    graph = {n: (p.run | p.test | p.build) & set(PACKAGES) for n, p in PACKAGES.items()}
    cycle = _cycle(graph)
    assert cycle is None, 'dependency cycle between packages: ' + ' -> '.join(cycle)


def test_the_cycle_check_finds_a_cycle() -> None:
    assert _cycle({'a': {'b'}, 'b': {'c'}, 'c': {'a'}, 'd': set()}) == ['a', 'b', 'c', 'a']
    assert _cycle({'a': {'b'}, 'b': set(), 'c': {'a', 'b'}}) is None
