"""Each package's imports of the repository's packages are declared in its package.xml, and the
declared graph has no cycle.

For every folder with a ``package.xml``, every Python file is parsed (``ast``) and each import whose
top-level module is a package of this repository (its ``<name>``: ``sam_bags`` is the ``bags``
folder) is checked against the package's declared dependencies:

- a file outside ``test/`` may use what ``<depend>`` or ``<exec_depend>`` declares;
- a file under ``test/`` may also use ``<test_depend>``.

Lazy imports inside functions count, and so do ``importlib.import_module('x')`` and
``pytest.importorskip('x')`` with a literal name. A declared dependency on a repository package
that no file imports fails too. The graph of the declared dependencies between the repository's
packages (build, exec and test: colcon orders by all of them and refuses any cycle) must be
acyclic, so that every package's imports point downwards.
"""

from __future__ import annotations

import ast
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


def _python_files(pkg: Package) -> list[Path]:
    files = []
    for f in sorted(pkg.path.rglob('*.py')):
        rel = f.relative_to(pkg.path).parts
        if any(p in SKIP_DIRS or p.endswith('.egg-info') or p.startswith('.') for p in rel[:-1]):
            continue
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


def _repo_imports(pkg: Package) -> dict[Path, set[str]]:
    """{file: the repository packages (other than ``pkg``) it imports}."""
    out: dict[Path, set[str]] = {}
    for f in _python_files(pkg):
        tops = {m.split('.')[0] for m in _imported_modules(ast.parse(f.read_text(), filename=str(f)))}
        used = {t for t in tops if t in PACKAGES and t != pkg.name}
        if used:
            out[f] = used
    return out


def _is_test(pkg: Package, f: Path) -> bool:
    return f.relative_to(pkg.path).parts[0] == 'test'


def test_the_repository_has_its_packages() -> None:
    # the checks below are only as good as the package list they run over
    assert {'sam_msgs', 'tf2_msgs', 'sam_description', 'sam_node', 'sam_wbc', 'sam_admittance', 'sam_winch_driver',
            'sam_sim', 'sam_bags', 'sam_viz', 'sam_bringup'} <= set(PACKAGES)
    assert PACKAGES['sam_bags'].path.name == 'bags'


@pytest.mark.parametrize('name', sorted(PACKAGES))
def test_every_import_of_a_repository_package_is_declared(name: str) -> None:
    pkg = PACKAGES[name]
    missing = []
    for f, used in _repo_imports(pkg).items():
        test = _is_test(pkg, f)
        allowed = pkg.run | pkg.test if test else pkg.run
        for dep in sorted(used - allowed):
            tag = 'test_depend' if test else 'exec_depend'
            missing.append(f'{f.relative_to(ROOT)} imports {dep}: add <{tag}>{dep}</{tag}> to {name}/package.xml')
    assert not missing, '\n'.join(missing)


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
