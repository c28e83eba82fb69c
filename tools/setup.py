#!/usr/bin/env python3
"""One-command, idempotent setup of the SAM workspace (``make setup``).

Creates ``.venv`` with this machine's Python 3.11, installs the pinned dependencies
(``requirements.txt`` constrained by ``requirements.lock``), builds the interface packages
``sam_msgs`` and ``tf2_msgs`` (``TFMessage``, the type of ``/tf``, of which no wheel exists) with
plain CMake into the venv prefix (which is itself an ament prefix),
installs every ament_python package editable, and ends with a self-check: ``import rclpy``
and one ``sam_msgs`` message sent from one process to another.

Every step is skipped when the content hash of its inputs matches the stamp left by its
last successful run, so a second run with nothing changed takes seconds, and a changed
``.msg`` file triggers a rebuild of its own package only.

Run with any Python 3.11: ``python3 tools/setup.py [--force] [--skip-check]``.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
VENV = ROOT / '.venv'
VPY = VENV / 'bin' / 'python'
STAMPS = VENV / '.sam-stamps'
BUILD = ROOT / 'build'

#: ament_cmake packages built with CMake, in dependency order.
CMAKE_PACKAGES = ['sam_msgs', 'tf2_msgs']

#: Absolute paths of the wheel build machine baked into the wheels' exported CMake targets.
WHEEL_PY_INCLUDE = '/opt/python/cp311-cp311/include/python3.11'
WHEEL_SITE_PACKAGES = '/opt/python/cp311-cp311/lib/python3.11/site-packages'


def log(msg: str) -> None:
    print(f'[setup] {msg}', flush=True)


def fail(msg: str) -> None:
    print(f'[setup] ERROR: {msg}', file=sys.stderr, flush=True)
    raise SystemExit(1)


def run(cmd: list[str], *, env: dict[str, str] | None = None, cwd: Path | None = None,
        log: Path | None = None) -> None:
    """Run a command; with ``log``, its output goes there and is shown only if it fails."""
    if log is None:
        proc = subprocess.run(cmd, env=env, cwd=cwd, check=False)
    else:
        with log.open('a') as f:
            f.write(f'$ {" ".join(map(str, cmd))}\n')
            f.flush()
            proc = subprocess.run(cmd, env=env, cwd=cwd, check=False, stdout=f, stderr=subprocess.STDOUT)
        if proc.returncode != 0:
            sys.stderr.write(''.join(log.read_text().splitlines(keepends=True)[-60:]))
    if proc.returncode != 0:
        where = f' (full log: {log})' if log else ''
        fail(f'command failed with exit code {proc.returncode}: {" ".join(map(str, cmd))}{where}')


def hash_paths(paths: list[Path], extra: str = '') -> str:
    h = hashlib.sha256(extra.encode())
    for p in sorted(paths):
        files = sorted(f for f in p.rglob('*') if f.is_file()) if p.is_dir() else [p]
        for f in files:
            if '__pycache__' in f.parts or f.suffix == '.pyc' or '.egg-info' in str(f):
                continue
            h.update(str(f.relative_to(ROOT)).encode())
            h.update(f.read_bytes())
    return h.hexdigest()


def stamp_ok(name: str, digest: str) -> bool:
    f = STAMPS / name
    return f.is_file() and f.read_text().strip() == digest


def stamp_write(name: str, digest: str) -> None:
    STAMPS.mkdir(parents=True, exist_ok=True)
    (STAMPS / name).write_text(digest + '\n')


def venv_python_version() -> str:
    out = subprocess.run(
        [str(VPY), '-c', 'import sys; print("%d.%d" % sys.version_info[:2])'],
        capture_output=True, text=True, check=False,
    )
    return out.stdout.strip()


def ensure_venv() -> None:
    if VPY.exists() and venv_python_version() == '3.11':
        return
    if VENV.exists():
        log('.venv is broken or not Python 3.11: recreating it')
        shutil.rmtree(VENV)
    py = shutil.which('python3.11') or sys.executable
    if sys.version_info[:2] != (3, 11) and py == sys.executable:
        fail(f'Python 3.11 is required (the ROS 2 Jazzy wheels are cp311); found {sys.version.split()[0]}')
    log(f'creating .venv with {py}')
    run([py, '-m', 'venv', str(VENV)])


def ros_env() -> dict[str, str]:
    """Environment for processes started from the venv without the bootstrap re-exec."""
    out = subprocess.run(
        [str(VPY), '-c', 'import ros_wheels_bootstrapper as r; print(r.get_ros_paths())'],
        capture_output=True, text=True, check=False,
    )
    if out.returncode != 0:
        fail('cannot import ros_wheels_bootstrapper from .venv:\n' + out.stderr)
    env = dict(os.environ)
    ld = out.stdout.strip().splitlines()[-1]
    env['LD_LIBRARY_PATH'] = ld + (':' + env['LD_LIBRARY_PATH'] if env.get('LD_LIBRARY_PATH') else '')
    env['VIRTUAL_ENV'] = str(VENV)
    env['PATH'] = f'{VENV / "bin"}:{env.get("PATH", "")}'
    env['AMENT_PREFIX_PATH'] = str(VENV)
    env['CMAKE_PREFIX_PATH'] = str(VENV)
    for k in ('MAKEFLAGS', 'MFLAGS', 'MAKELEVEL'):  # `make setup` must not leak into CMake's own make
        env.pop(k, None)
    return env


def install_requirements(force: bool) -> None:
    req, lock = ROOT / 'requirements.txt', ROOT / 'requirements.lock'
    digest = hash_paths([req, lock])
    if not force and stamp_ok('requirements', digest):
        log('requirements: up to date')
        return
    log('installing pinned requirements (pip)')
    t0 = time.monotonic()
    run([str(VPY), '-m', 'pip', 'install', '--quiet', '-r', str(req), '-c', str(lock)])
    log(f'requirements installed in {time.monotonic() - t0:.0f} s')
    stamp_write('requirements', digest)
    (STAMPS / 'cmake-fixed').unlink(missing_ok=True)


def fix_wheel_cmake_paths() -> None:
    """Rewrite the wheel builder's absolute Python paths in the exported CMake targets."""
    if (STAMPS / 'cmake-fixed').exists():
        return
    out = subprocess.run(
        [str(VPY), '-c', ('import sysconfig; print(sysconfig.get_paths()["include"]); '
                          'print(sysconfig.get_paths()["purelib"])')],
        capture_output=True, text=True, check=True,
    )
    include, site = out.stdout.split()
    if not Path(include, 'Python.h').exists():
        fail(f'Python.h not found in {include}: the Python 3.11 development headers are needed')
    n = 0
    for f in (VENV / 'share').glob('*/cmake/*.cmake'):
        text = f.read_text()
        if WHEEL_PY_INCLUDE in text or WHEEL_SITE_PACKAGES in text:
            f.write_text(text.replace(WHEEL_SITE_PACKAGES, site).replace(WHEEL_PY_INCLUDE, include))
            n += 1
    log(f'rewrote wheel build paths in {n} CMake files')
    stamp_write('cmake-fixed', 'ok')


def build_cmake_package(pkg: str, env: dict[str, str], force: bool) -> None:
    src = ROOT / pkg
    digest = hash_paths([src], extra=str(VENV))
    if not force and stamp_ok(f'cmake-{pkg}', digest):
        log(f'{pkg}: up to date')
        return
    log(f'{pkg}: building with CMake')
    t0 = time.monotonic()
    bdir = BUILD / pkg
    if bdir.exists():
        shutil.rmtree(bdir)  # a clean build: rosidl caches the interface list
    bdir.mkdir(parents=True)
    log_file = BUILD / f'{pkg}.log'
    log_file.unlink(missing_ok=True)
    run(['cmake', '-S', str(src), '-B', str(bdir), '-DCMAKE_BUILD_TYPE=Release',
         f'-DCMAKE_PREFIX_PATH={VENV}', f'-DCMAKE_INSTALL_PREFIX={VENV}',
         f'-DPython3_EXECUTABLE={VPY}', '-DBUILD_TESTING=OFF', '-DCMAKE_INSTALL_MESSAGE=NEVER',
         '--log-level=WARNING'], env=env, log=log_file)
    run(['cmake', '--build', str(bdir), '-j', str(os.cpu_count() or 2)], env=env, log=log_file)
    run(['cmake', '--install', str(bdir)], env=env, log=log_file)
    log(f'{pkg}: built in {time.monotonic() - t0:.0f} s')
    stamp_write(f'cmake-{pkg}', digest)


def python_packages() -> list[Path]:
    return sorted(p.parent for p in ROOT.glob('*/setup.py') if (p.parent / 'package.xml').exists())


def install_python_packages(force: bool) -> None:
    for pkg in python_packages():
        meta = [pkg / n for n in ('setup.py', 'setup.cfg', 'package.xml') if (pkg / n).exists()]
        digest = hash_paths(meta, extra=str(VENV))
        if not force and stamp_ok(f'py-{pkg.name}', digest):
            log(f'{pkg.name}: up to date (editable)')
            continue
        log(f'{pkg.name}: pip install -e')
        run([str(VPY), '-m', 'pip', 'install', '--quiet', '--no-deps', '--no-build-isolation',
             '-e', str(pkg)])
        stamp_write(f'py-{pkg.name}', digest)
    link_console_scripts()


def link_console_scripts() -> None:
    """Put every package's console scripts on the venv's PATH.

    ament_python packages set ``script_dir=$base/lib/<pkg>`` in setup.cfg, where ``ros2 run`` and
    colcon expect them; for the editable install that is ``.venv/lib/<pkg>/``. A symlink in
    ``.venv/bin`` makes ``sam-wbc`` etc. callable from an activated venv as well.
    """
    n = 0
    for script in sorted((VENV / 'lib').glob('*/sam-*')):
        if not (script.is_file() and os.access(script, os.X_OK)):
            continue
        link = VENV / 'bin' / script.name
        if link.is_symlink() and link.resolve() == script.resolve():
            continue
        link.unlink(missing_ok=True)
        link.symlink_to(script)
        n += 1
    if n:
        log(f'linked {n} console scripts into .venv/bin')


SELF_CHECK_PUB = r'''
import sys, time, rclpy
from rclpy.qos import QoSProfile, DurabilityPolicy, ReliabilityPolicy
from sam_msgs.msg import WinchCommand
rclpy.init()
node = rclpy.create_node('sam_setup_check_pub')
qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
pub = node.create_publisher(WinchCommand, 'sam_setup_check', qos)
msg = WinchCommand(length=[0.5, 0.9, 1.3])
deadline = time.monotonic() + 20.0
while time.monotonic() < deadline and pub.get_subscription_count() == 0:
    rclpy.spin_once(node, timeout_sec=0.05)
pub.publish(msg)
end = time.monotonic() + 5.0
while time.monotonic() < end:   # stay alive so the late-joining reader gets the sample
    rclpy.spin_once(node, timeout_sec=0.05)
    if sys.stdin.closed:
        break
node.destroy_node(); rclpy.try_shutdown()
'''

SELF_CHECK_SUB = r'''
import sys, time, rclpy
from rclpy.qos import QoSProfile, DurabilityPolicy, ReliabilityPolicy
from sam_msgs.msg import WinchCommand
rclpy.init()
node = rclpy.create_node('sam_setup_check_sub')
got = []
qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
node.create_subscription(WinchCommand, 'sam_setup_check', got.append, qos)
deadline = time.monotonic() + 20.0
while not got and time.monotonic() < deadline:
    rclpy.spin_once(node, timeout_sec=0.05)
node.destroy_node(); rclpy.try_shutdown()
if not got or list(got[0].length) != [0.5, 0.9, 1.3]:
    print('no sam_msgs/WinchCommand received within 20 s', file=sys.stderr)
    sys.exit(1)
print('received', list(got[0].length))
'''


def self_check() -> None:
    log('self-check: import rclpy, sam_msgs pub/sub between two processes')
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(100 + os.getpid() % 100)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    chk = subprocess.run([str(VPY), '-c', 'import rclpy, sam_msgs.msg, tf2_msgs.msg, pinocchio, canopen, rosbags, mcap'],
                         env=env, capture_output=True, text=True, check=False)
    if chk.returncode != 0:
        fail('import check failed:\n' + chk.stderr)
    t0 = time.monotonic()
    sub = subprocess.Popen([str(VPY), '-c', SELF_CHECK_SUB], env=env,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    pub = subprocess.Popen([str(VPY), '-c', SELF_CHECK_PUB], env=env,
                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        out, err = sub.communicate(timeout=40)
    except subprocess.TimeoutExpired:
        sub.kill()
        out, err = sub.communicate()
    finally:
        pub.terminate()
        try:
            pub.wait(timeout=10)
        except subprocess.TimeoutExpired:
            pub.kill()
            pub.wait()
    if sub.returncode != 0:
        fail('self-check: the sam_msgs message did not cross between processes:\n' + err)
    log(f'self-check passed ({out.strip()}, {time.monotonic() - t0:.1f} s)')


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--force', action='store_true', help='redo every step, ignoring the stamps')
    ap.add_argument('--skip-check', action='store_true', help='skip the final pub/sub self-check')
    args = ap.parse_args(argv)
    t0 = time.monotonic()
    ensure_venv()
    install_requirements(args.force)
    fix_wheel_cmake_paths()
    env = ros_env()
    for pkg in CMAKE_PACKAGES:
        build_cmake_package(pkg, env, args.force)
    install_python_packages(args.force)
    if not args.skip_check:
        self_check()
    log(f'done in {time.monotonic() - t0:.1f} s')
    return 0


if __name__ == '__main__':
    sys.exit(main())
