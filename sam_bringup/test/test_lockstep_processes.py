"""sam-sim in lockstep with the real sam-wbc as separate processes: two runs, the same final state."""

from __future__ import annotations

from pathlib import Path

import pytest
from sam_node.testing import venv_bin

pytestmark = pytest.mark.ros


def _entry(name: str, package: str) -> str:
    """The console script: the venv's bin/, or lib/<pkg>/ where setup.cfg's script_dir puts it."""
    exe = venv_bin(name)
    if exe.exists():
        return str(exe)
    return str(Path(exe).parent.parent / 'lib' / package / name)


@pytest.mark.system
def test_lockstep_with_sam_wbc_is_bit_identical(spawn) -> None:
    """sam-sim lockstep + the real sam-wbc (one command per joint state), twice: same final state."""
    digests = []
    for run in range(2):
        wbc = spawn(_entry('sam-wbc', 'sam_wbc'), '--ros-args', '-p', 'trigger:=joint_state',
                    '-p', 'use_sim_time:=true', '-p', 'start_reference_timeout_s:=0.0', name=f'sam-wbc-{run}')
        sim = spawn(_entry('sam-sim', 'sam_sim'), '--ros-args', '-p', 'mode:=lockstep', '-p', 'winches:=ideal',
                    '-p', 'duration_s:=0.5', '-p', 'lockstep_timeout_s:=5.0', name=f'sam-sim-{run}')
        m = sim.wait_for_output(r'sam-sim finished: .* lockstep_timeouts=(\d+) digest=([0-9a-f]{64})', 120.0)
        assert int(m[1]) == 0, sim.output()
        digests.append(m[2])
        sim.stop()
        wbc.stop()
    assert digests[0] == digests[1]
