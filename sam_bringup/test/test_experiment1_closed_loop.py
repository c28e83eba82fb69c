"""The paper's experiment 1 with the *default* gains in the full in-process closed loop.

``sam_bringup.closed_loop.ClosedLoop``: simulator (double pendulum + arm) + this package's
``WholeBodyController`` + ``sam_admittance`` + winch driver + three emulated EPOS4 drives on a
CAN link; ``sam_wbc.trajectory``'s default ``lateral`` path (15 cm sideways and back in 30 s) from
sam.yaml's home pose. The paper reports < 0.85 mm (RMSE 0.13 mm) on hardware. The bound is on
the rigging-frame COM (what FK of the measured lengths + joints gives), during the motion. The
path's velocity is tracked (``target_velocity_feedforward``): the COM stays within 0.1 mm,
where the regulation law lags the moving EE by ~0.9 v D/K (~0.6 mm on this path).

The second test shows why the defaults are what they are: the same loop with the platform
reference delayed by 20 ms (two rclpy hops on a loaded machine) stays stable and near 1 mm,
where a lightly damped COM task of the same lag (K = 5000 N/m, D = 50 N s/m) oscillates.
"""

from __future__ import annotations

import collections

import numpy as np
from sam_bringup.closed_loop import ClosedLoop
from sam_bringup.scenarios import experiment1, summarize
from sam_wbc.config import WbcConfig


class _DelayedReference:
    """The admittance as the WBC sees it through ROS: its published state ``n`` steps late."""

    def __init__(self, adm: object, n: int) -> None:
        self._adm = adm
        self._states = collections.deque([adm.state] * (n + 1), maxlen=n + 1)  # type: ignore[attr-defined]

    def __getattr__(self, name: str) -> object:
        return getattr(self._adm, name)

    @property
    def state(self) -> object:
        return self._states[0]

    def step(self, force: np.ndarray) -> object:
        s = self._adm.step(force)  # type: ignore[attr-defined]
        self._states.append(s)
        return s

    def hold(self) -> object:
        s = self._adm.hold()  # type: ignore[attr-defined]
        self._states.append(s)
        return s


def _experiment1(link: str = 'can', wbc_config: WbcConfig | None = None, delay_steps: int = 0):
    with ClosedLoop(x_p='balanced', link=link, wbc_config=wbc_config) as loop:
        if delay_steps:
            loop.admittance = _DelayedReference(loop.admittance, delay_steps)
        loop.run(0.5)
        traj = experiment1(loop)
        t0 = loop.physics.t
        saturated = 0

        def count(lp: ClosedLoop) -> None:
            nonlocal saturated
            saturated += bool(lp.last_output.saturated)

        loop.run(traj.total_s + 3.0, count)  # type: ignore[attr-defined]
        return summarize(loop.trace, t0), summarize(loop.trace, loop.physics.t - 0.5), saturated, traj


def test_experiment1_default_gains_keep_the_horizontal_com_within_1mm():
    during, end, saturated, traj = _experiment1()
    assert traj.config.amplitude_m >= 0.15  # the arm's weight really shifts (the test can fail) ...
    assert during.ee_error_max_mm < 5.0, during  # ... and the EE follows the path
    assert during.com_max_mm < 0.1, during  # within the paper's 0.85 mm and the 0.5 mm goal
    assert during.com_rmse_mm < 0.05, during
    assert during.tilt_max_deg < 0.02, during
    assert end.com_max_mm < 0.1 and end.tilt_max_deg < 0.01 and end.ee_error_max_mm < 0.1, end
    assert saturated == 0


def test_default_gains_tolerate_a_20ms_late_platform_reference():
    delayed, end, saturated, _ = _experiment1('ideal', delay_steps=20)
    assert delayed.com_max_mm < 0.5, delayed
    assert end.com_max_mm < 0.1 and saturated == 0, end
    # a lightly damped COM task with the same (or a smaller) lag D/K rings with the same delay
    light = WbcConfig.from_description(com_stiffness=[5000.0] * 3, com_damping=[50.0] * 3)
    ringing, _, _, _ = _experiment1('ideal', light, delay_steps=20)
    assert ringing.com_max_mm > 2.0 * delayed.com_max_mm, (ringing, delayed)
