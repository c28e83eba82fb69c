#!/usr/bin/env python3
"""``make colcon-check``: build every package with colcon, as a ROS 2 fleet would, and check the result.

Installs the pinned colcon (``requirements-colcon.txt``) into ``.venv``, runs ``colcon build`` over
the repository into ``build/colcon/`` (a merged-free, per-package install tree), then checks that
every console script declared by an ament_python package is in ``install/<pkg>/lib/<pkg>/`` (where
``ros2 run`` looks) and that its entry point imports from the install tree (not from the sources or
the editable install), with the install tree first on ``PYTHONPATH``.
"""

from __future__ import annotations

import configparser
import os
import re
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
VENV = ROOT / '.venv'
VPY = VENV / 'bin' / 'python'
OUT = ROOT / 'build' / 'colcon'


def ros_env() -> dict[str, str]:
    ld = subprocess.run([str(VPY), '-c', 'import ros_wheels_bootstrapper as r; print(r.get_ros_paths())'],
                        capture_output=True, text=True, check=True).stdout.strip().splitlines()[-1]
    env = {k: v for k, v in os.environ.items() if k not in ('MAKEFLAGS', 'MFLAGS', 'MAKELEVEL')}
    env.update(LD_LIBRARY_PATH=ld, AMENT_PREFIX_PATH=str(VENV), CMAKE_PREFIX_PATH=str(VENV),
               VIRTUAL_ENV=str(VENV), PATH=f'{VENV / "bin"}:{env.get("PATH", "")}')
    return env


def declared_scripts(pkg: Path) -> list[tuple[str, str, str]]:
    """(script, module, function) for each console script of a package's setup.py."""
    text = (pkg / 'setup.py').read_text()
    return re.findall(r"'([a-z0-9-]+) = ([\w.]+):(\w+)'", text)


def main() -> int:
    env = ros_env()
    subprocess.run([str(VPY), '-m', 'pip', 'install', '--quiet', '-r', str(ROOT / 'requirements-colcon.txt'),
                    '-c', str(ROOT / 'requirements.lock')], check=True)
    t0 = time.monotonic()
    cmd = [str(VENV / 'bin' / 'colcon'), '--log-base', str(OUT / 'log'), 'build',
           '--build-base', str(OUT / 'build'), '--install-base', str(OUT / 'install'),
           '--paths', *[str(p.parent) for p in sorted(ROOT.glob('*/package.xml'))],
           '--cmake-args', f'-DPython3_EXECUTABLE={VPY}', '-DBUILD_TESTING=OFF']
    print('[colcon-check] ' + ' '.join(cmd[1:4]) + ' ...', flush=True)
    if subprocess.run(cmd, env=env, cwd=ROOT).returncode != 0:
        print('[colcon-check] ERROR: colcon build failed', file=sys.stderr)
        return 1
    print(f'[colcon-check] built in {time.monotonic() - t0:.0f} s', flush=True)
    install = OUT / 'install'
    pypath = os.pathsep.join(str(p) for p in sorted(install.glob('*/lib/python3.11/site-packages')))
    failures = []
    for pkg_xml in sorted(ROOT.glob('*/package.xml')):
        pkg = pkg_xml.parent
        if not (pkg / 'setup.py').exists():
            continue
        cfg = configparser.ConfigParser()
        cfg.read(pkg / 'setup.cfg')
        name = re.search(r"package_name = '(\w+)'", (pkg / 'setup.py').read_text()).group(1)
        for script, module, func in declared_scripts(pkg):
            exe = install / name / 'lib' / name / script
            if not exe.exists():
                failures.append(f'{name}: {script} missing from {exe.relative_to(ROOT)}')
                continue
            run_env = dict(env, PYTHONPATH=pypath + os.pathsep + env.get('PYTHONPATH', ''))
            probe = f'import {module} as m; assert callable(m.{func}); print(m.__file__)'
            r = subprocess.run([str(VPY), '-c', probe], env=run_env, capture_output=True, text=True,
                               timeout=120, cwd='/')
            origin = r.stdout.strip().splitlines()[-1] if r.stdout.strip() else ''
            ok = r.returncode == 0 and origin.startswith(str(install))
            print(f'[colcon-check] {name}/{script}: {"ok" if ok else "FAILED"} ({module}:{func} from {origin or "?"})')
            if not ok:
                failures.append(f'{name}: {script}: {module}:{func} not importable from the install tree: '
                                f'{r.stderr.strip()[-400:] or origin}')
    for f in failures:
        print(f'[colcon-check] ERROR: {f}', file=sys.stderr)
    return 1 if failures else 0


if __name__ == '__main__':
    sys.exit(main())
