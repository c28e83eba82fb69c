"""Fixtures of the sam_bags tests."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest


def entry_point(name: str) -> Path:
    """Path of a sam_bags console script: the venv's bin/, or lib/sam_bags/ (the ament layout)."""
    base = Path(sys.executable).parent
    for p in (base / name, base.parent / 'lib' / 'sam_bags' / name):
        if p.exists():
            return p
    pytest.fail(f'console script {name} is not installed (run `make setup`)')


@pytest.fixture
def entry():
    return entry_point
