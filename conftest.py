"""Pytest plugin for the whole repository: ROS isolation and process fixtures.

Every test run gets its own ``ROS_DOMAIN_ID`` (claimed before any test imports rclpy) and
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``; child processes inherit both. Fixtures:

- ``ros_domain_id``: the claimed id.
- ``ros_context``: a private, initialised ``rclpy.context.Context`` shut down at teardown.
- ``spawn``: ``spawn('sam-sim', '--ros-args', ...)`` starts a venv entry point and ends it by
  PID at teardown (see :class:`sam_node.testing.EntryPointProcess`).
"""

from __future__ import annotations

import importlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from sam_node.testing import EntryPointProcess, claim_ros_domain

# pytest's importlib mode names a test module after its path (``sam_msgs.test.test_x``) and inserts
# missing parents into sys.modules as namespace packages built from the source folders, which would
# shadow the installed packages of the same name (``sam_msgs`` has no Python in its source folder).
# Importing the real packages first keeps them in place.
for _pkg_xml in Path(__file__).resolve().parent.glob('*/package.xml'):
    try:
        importlib.import_module(_pkg_xml.parent.name)
    except ImportError:
        pass


def pytest_configure(config: pytest.Config) -> None:
    claim_ros_domain()
    config.addinivalue_line('markers', 'ros: test starts ROS nodes (in-process or subprocess)')
    config.addinivalue_line('markers', 'system: multi-process end-to-end test')


def pytest_report_header(config: pytest.Config) -> str:
    import os

    return (f'ROS_DOMAIN_ID={os.environ.get("ROS_DOMAIN_ID")} '
            f'ROS_AUTOMATIC_DISCOVERY_RANGE={os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE")}')


@pytest.fixture(scope='session')
def ros_domain_id() -> int:
    return claim_ros_domain()


@pytest.fixture
def ros_context() -> Iterator[Any]:
    import rclpy
    from rclpy.context import Context

    ctx = Context()
    rclpy.init(context=ctx)
    try:
        yield ctx
    finally:
        rclpy.try_shutdown(context=ctx)


@pytest.fixture
def spawn(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    procs: list[EntryPointProcess] = []
    log_dir = tmp_path_factory.mktemp('proc-logs')

    def _spawn(cmd: str, *args: str, env: dict[str, str] | None = None,
               name: str | None = None) -> EntryPointProcess:
        p = EntryPointProcess(cmd, args, log_dir=log_dir, env=env, name=name)
        procs.append(p)
        return p

    try:
        yield _spawn
    finally:
        for p in reversed(procs):
            p.stop()
