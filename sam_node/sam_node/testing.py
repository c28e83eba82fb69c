"""Test helpers shared by every package's tests (no rclpy import at module level).

- :func:`claim_ros_domain`: a private ``ROS_DOMAIN_ID`` per test run (a lock file per id, so two
  runs on one machine never share a domain), with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``.
- :func:`wait_for`: poll a condition with a timeout instead of sleeping.
- :class:`EntryPointProcess`: start a console script (``sam-sim``, ...) from the venv as a
  subprocess, capture its output, and always end it by its own PID.
- :func:`spin_until`: spin rclpy executors until a condition holds, with a timeout.
- :func:`busy_loops`: a normally scheduled busy loop per core beside a test (the loaded machine
  the stack's figures must hold on), each ended by its PID.

The root ``conftest.py`` turns these into fixtures (``ros_context``, ``spawn``).
"""

from __future__ import annotations

import fcntl
import os
import random
import re
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

_DOMAIN_LOCK: IO[str] | None = None


def claim_ros_domain(lo: int = 1, hi: int = 100) -> int:
    """Pick a ROS domain id no other test run on this machine holds, and export it.

    Sets ``ROS_DOMAIN_ID``, ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and clears
    ``ROS_STATIC_PEERS`` in ``os.environ`` so that child processes inherit the isolation.
    The lock is held for the life of this process.
    """
    global _DOMAIN_LOCK
    if _DOMAIN_LOCK is not None:
        return int(os.environ['ROS_DOMAIN_ID'])
    ids = list(range(lo, hi + 1))
    random.Random(os.getpid()).shuffle(ids)
    lock_dir = Path(tempfile.gettempdir())
    for i in ids:
        f = (lock_dir / f'sam-ros-domain-{i}.lock').open('w')
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.close()
            continue
        _DOMAIN_LOCK = f
        os.environ['ROS_DOMAIN_ID'] = str(i)
        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
        os.environ.pop('ROS_STATIC_PEERS', None)
        os.environ.pop('ROS_LOCALHOST_ONLY', None)
        return i
    msg = f'every ROS domain id in {lo}..{hi} is held by another test run'
    raise RuntimeError(msg)


def wait_for(condition: Callable[[], Any], timeout: float, *, interval: float = 0.01,
             message: str = 'condition') -> Any:
    """Poll ``condition`` until it returns a truthy value; return it, or raise TimeoutError."""
    deadline = time.monotonic() + timeout
    while True:
        value = condition()
        if value:
            return value
        if time.monotonic() > deadline:
            msg = f'timed out after {timeout} s waiting for {message}'
            raise TimeoutError(msg)
        time.sleep(interval)


def spin_until(executor: Any, condition: Callable[[], Any], timeout: float, *,
               message: str | Callable[[], str] = 'condition') -> Any:
    """Spin an rclpy executor (or node) until ``condition()`` is truthy, or raise TimeoutError.

    ``message`` names what was awaited in the error; a callable is evaluated then (to show the
    last state seen).
    """
    import rclpy

    deadline = time.monotonic() + timeout
    while True:
        value = condition()
        if value:
            return value
        if time.monotonic() > deadline:
            msg = f'timed out after {timeout} s waiting for {message() if callable(message) else message}'
            raise TimeoutError(msg)
        if hasattr(executor, 'spin_once') and not hasattr(executor, 'get_name'):
            executor.spin_once(timeout_sec=0.01)
        else:
            rclpy.spin_once(executor, timeout_sec=0.01)


@contextmanager
def busy_loops(n: int | None = None) -> Iterator[list[int]]:
    """Run ``n`` (default: one per CPU) normally scheduled ``while True: pass`` processes; yield their PIDs."""
    procs = [subprocess.Popen([sys.executable, '-c', 'while True: pass'], stdin=subprocess.DEVNULL)
             for _ in range((os.cpu_count() or 1) if n is None else n)]
    try:
        yield [p.pid for p in procs]
    finally:
        for p in procs:
            p.kill()
        for p in procs:
            p.wait()


def venv_bin(name: str) -> Path:
    """Path of a console script installed next to the running interpreter."""
    return Path(sys.executable).parent / name


class EntryPointProcess:
    """A console script run as a subprocess; output goes to a log file that tests can poll.

    Always call :meth:`stop` (the ``spawn`` fixture does it at teardown): SIGINT, then SIGTERM,
    then SIGKILL, each to this process's own PID, with a grace period between them.
    """

    def __init__(self, cmd: str | Path, args: Iterable[str] = (), *, log_dir: Path,
                 env: dict[str, str] | None = None, name: str | None = None) -> None:
        exe = Path(cmd) if os.sep in str(cmd) else venv_bin(str(cmd))
        if not exe.exists():
            msg = f'entry point {cmd!r} not found at {exe} (run `make setup`)'
            raise FileNotFoundError(msg)
        self.name = name or Path(str(cmd)).name
        self.argv = [str(exe), *args]
        log_dir.mkdir(parents=True, exist_ok=True)
        self.log_path = log_dir / f'{self.name}-{time.monotonic_ns()}.log'
        self._log = self.log_path.open('w')
        full_env = dict(os.environ)
        full_env['PYTHONUNBUFFERED'] = '1'
        if env:
            full_env.update(env)
        self.proc = subprocess.Popen(self.argv, stdout=self._log, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, env=full_env)
        self.pid = self.proc.pid

    def output(self) -> str:
        """Everything the process printed so far (also after :meth:`stop`)."""
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(errors='replace')

    def alive(self) -> bool:
        return self.proc.poll() is None

    def wait_for_output(self, pattern: str, timeout: float) -> re.Match[str]:
        """Wait until the process output matches ``pattern`` (a regex)."""
        rx = re.compile(pattern)

        def check() -> re.Match[str] | None:
            m = rx.search(self.output())
            if m is None and not self.alive():
                msg = f'{self.name} exited with {self.proc.returncode} before printing {pattern!r}:\n{self.output()}'
                raise RuntimeError(msg)
            return m

        return wait_for(check, timeout, message=f'{self.name} to print {pattern!r}')

    def send_signal(self, sig: int) -> None:
        if self.alive():
            os.kill(self.pid, sig)

    def stop(self, grace: float = 5.0) -> int:
        """End the process (SIGINT -> SIGTERM -> SIGKILL, by PID) and return its exit code."""
        for sig, wait in ((signal.SIGINT, grace), (signal.SIGTERM, grace), (signal.SIGKILL, grace)):
            if not self.alive():
                break
            os.kill(self.pid, sig)
            try:
                self.proc.wait(timeout=wait)
            except subprocess.TimeoutExpired:
                continue
        rc = self.proc.wait()
        if not self._log.closed:
            self._log.close()
        return rc
