"""The fault soak, short: the simulation-time graph, recorded, with each scripted drive fault of
``sam_bringup.fault_soak.FAULTS`` once (every 5 s of simulated time), ending with the platform
level, every fault cleared and every message sent in the bag. ``sam-fault-soak --minutes 30``
runs the full one (a fault a minute)."""

from __future__ import annotations

from pathlib import Path

import pytest

from sam_bringup.fault_soak import FAULTS, run_fault_soak

pytestmark = [pytest.mark.ros, pytest.mark.system, pytest.mark.timeout(900)]


def test_every_scripted_fault_is_detected_and_cleared_and_the_bag_holds_everything(tmp_path: Path) -> None:
    res = run_fault_soak(sim_time_s=5.0 * (len(FAULTS) + 1), interval_s=5.0, out_dir=tmp_path, say=print)
    assert [f.kind for f in res.faults] == [k for k, _ in FAULTS], res.faults
    assert res.sim_time_s >= 5.0 * (len(FAULTS) + 1), res  # the whole time asked for, the last interval too
    for f in res.faults:
        assert 0.0 <= f.detected_s < 1.5, f  # within the graph's heartbeat timeout (1 s) plus a few cycles
        assert f.recovered_s < 5.0, f
        assert f.max_tilt_deg < 0.2, f  # the winches stop where they are: the platform is not thrown
    assert res.drives_ok and res.final_tilt_deg < 0.05, res
    assert res.messages_sent > 10_000 and res.messages_missing == 0, res
