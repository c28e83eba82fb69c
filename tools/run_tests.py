#!/usr/bin/env python3
"""Run pytest over every package's test/ and the top-level test/ (``make test``).

Test folders that do not exist yet are skipped, and pytest's "no tests collected" exit code (5)
counts as success only when there is genuinely nothing to run.
"""

from __future__ import annotations

import configparser
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def main(argv: list[str]) -> int:
    ini = configparser.ConfigParser()
    ini.read(ROOT / 'pytest.ini')
    paths = [p for p in ini['pytest']['testpaths'].split() if (ROOT / p).is_dir()]
    explicit = [a for a in argv if not a.startswith('-')]
    rc = pytest.main([*argv] if explicit else [*argv, *paths])
    if rc == pytest.ExitCode.NO_TESTS_COLLECTED and not explicit:
        print('run_tests: no tests collected', file=sys.stderr)
        return 0
    return int(rc)


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
