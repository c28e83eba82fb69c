"""Fixtures of the system tests."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from sam_bringup.monitor import Monitor


@pytest.fixture
def monitor() -> Iterator[Monitor]:
    """The run's observer of the robot under /sam (test_system.py has its own, with the fast topics)."""
    m = Monitor()
    try:
        yield m
    finally:
        m.close()
