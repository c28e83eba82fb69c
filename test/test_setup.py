"""tools/setup.py: the stamps that make a second `make setup` fast and a changed .msg rebuild."""

from __future__ import annotations

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
_spec = importlib.util.spec_from_file_location('sam_setup', ROOT / 'tools' / 'setup.py')
setup = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(setup)


def test_hash_changes_with_a_msg_file_and_ignores_caches(tmp_path, monkeypatch) -> None:
    monkeypatch.setattr(setup, 'ROOT', tmp_path)
    pkg = tmp_path / 'pkg'
    (pkg / 'msg').mkdir(parents=True)
    (pkg / 'msg' / 'A.msg').write_text('float64 x\n')
    h1 = setup.hash_paths([pkg])
    (pkg / '__pycache__').mkdir()
    (pkg / '__pycache__' / 'x.pyc').write_bytes(b'junk')
    assert setup.hash_paths([pkg]) == h1
    (pkg / 'msg' / 'A.msg').write_text('float64 x  # [m]\n')
    assert setup.hash_paths([pkg]) != h1
    (pkg / 'msg' / 'A.msg').write_text('float64 x\n')
    assert setup.hash_paths([pkg]) == h1
    (pkg / 'msg' / 'B.msg').write_text('float64 y\n')
    assert setup.hash_paths([pkg]) != h1


def test_stamps_round_trip(tmp_path, monkeypatch) -> None:
    monkeypatch.setattr(setup, 'STAMPS', tmp_path / 'stamps')
    assert not setup.stamp_ok('cmake-sam_msgs', 'abc')
    setup.stamp_write('cmake-sam_msgs', 'abc')
    assert setup.stamp_ok('cmake-sam_msgs', 'abc')
    assert not setup.stamp_ok('cmake-sam_msgs', 'abd')


def test_every_ament_python_package_is_found() -> None:
    names = {p.name for p in setup.python_packages()}
    assert 'sam_description' in names
    for p in setup.python_packages():
        assert (p / 'resource' / p.name).exists() or (p / 'resource').is_dir(), p
        assert (p / 'setup.cfg').exists(), p


def test_installed_sam_msgs_matches_the_sources() -> None:
    import sys

    installed = Path(sys.prefix) / 'share' / 'sam_msgs' / 'msg'
    for src in (ROOT / 'sam_msgs' / 'msg').glob('*.msg'):
        assert (installed / src.name).read_text() == src.read_text(), f'{src.name} is stale: run make setup'


def test_every_declared_console_script_is_on_the_venv_path() -> None:
    import re
    import sys

    bindir = Path(sys.executable).parent
    for pkg in setup.python_packages():
        for script in re.findall(r"'([a-z0-9-]+) = [\w.]+:\w+'", (pkg / 'setup.py').read_text()):
            exe = bindir / script
            assert exe.exists(), f'{script} of {pkg.name} is not in {bindir} (run make setup)'
