"""`make colcon-check` in the test suite: every package builds with colcon (as a ROS 2 fleet builds
it) and every console script is installed where `ros2 run` looks and imports from the install tree.

The editable installs of `make setup` do not see what only colcon refuses (a test-dependency cycle
between packages, a setup.py colcon would take for a package), so the suite builds with colcon.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_colcon_builds_every_package_and_each_entry_point_imports_from_the_install_tree() -> None:
    r = subprocess.run([sys.executable, str(ROOT / 'tools' / 'colcon_check.py')], capture_output=True, text=True,
                       timeout=900, cwd=ROOT)
    out = r.stdout + r.stderr
    assert r.returncode == 0, out[-4000:]
    assert 'Unable to order packages' not in out
    checked = re.findall(r'\[colcon-check\] (\S+/\S+): ok', out)
    # every entry point of docs/design.md §3 (sam-can-hub included) was found and imported from the install tree
    names = {c.split('/')[1] for c in checked}
    assert {'sam-sim', 'sam-winch-driver', 'sam-admittance', 'sam-wbc', 'sam-teleop', 'sam-joy', 'sam-trajectory',
            'sam-record', 'sam-replay', 'sam-analyze', 'sam-can-hub', 'sam-graph', 'sam-demo', 'sam-soak',
            'sam-sim-samples', 'sam-state-publisher', 'sam-foxglove', 'sam-winch-commission',
            'sam-fault-soak', 'sam-foxglove-bag'} <= names, checked
