"""What a run does to the platform, from the simulator's ground truth (``sim/ground_truth``).

For the fault campaign and anyone rehearsing faults on a running graph: :class:`Watch` samples
every ground truth a :class:`~sam_bringup.monitor.Monitor` receives into an :class:`Excursion`
(the largest tilt, EE displacement and cable motion while it watched), :func:`settle` waits until
the platform is level again.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sam_node.testing import wait_for

from .graph import Monitor


@dataclass
class Excursion:
    """The largest motion the ground truth showed while it was watched."""

    tilt_deg: float = 0.0  #: platform tilt (absolute) [deg]
    ee_mm: float = 0.0  #: EE displacement from its pose at the start of the watch [mm]
    cables_mm: float = 0.0  #: largest cable length change from the start of the watch [mm]
    samples: int = 0
    _ee0: Any = field(default=None, repr=False)
    _len0: Any = field(default=None, repr=False)

    def add(self, gt: Any) -> None:
        ee = np.array([gt.ee_pose.position.x, gt.ee_pose.position.y, gt.ee_pose.position.z])
        lengths = np.asarray(gt.cable_lengths, dtype=float)
        if self._ee0 is None:
            self._ee0, self._len0 = ee, lengths
        self.tilt_deg = max(self.tilt_deg, math.degrees(abs(gt.platform_tilt)))
        self.ee_mm = max(self.ee_mm, 1e3 * float(np.linalg.norm(ee - self._ee0)))
        self.cables_mm = max(self.cables_mm, 1e3 * float(np.max(np.abs(lengths - self._len0))))
        self.samples += 1


class Watch:
    """Samples every ground-truth message the monitor receives into an :class:`Excursion`."""

    def __init__(self, monitor: Monitor) -> None:
        self.monitor = monitor
        self.excursion = Excursion()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        seen = -1
        while not self._stop.is_set():
            n = self.monitor.n('sim/ground_truth')
            if n != seen:
                gt = self.monitor.get('sim/ground_truth')
                if gt is not None:
                    self.excursion.add(gt)
                seen = n
            self._stop.wait(0.002)

    def __enter__(self) -> Excursion:
        self._thread.start()
        wait_for(lambda: self.excursion.samples > 0, 10, message='a ground truth to watch from')
        return self.excursion

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(5)


def watch_for(monitor: Monitor, seconds: float, during: Callable[[], None] | None = None) -> Excursion:
    """The excursion over ``during()`` and then ``seconds`` of wall time (the loop runs on it)."""
    with Watch(monitor) as ex:
        if during is not None:
            during()
        t_end = time.monotonic() + seconds
        wait_for(lambda: time.monotonic() >= t_end, seconds + 10, interval=0.05)
    return ex


def settle(monitor: Monitor, seconds: float = 3.0, tilt_deg: float = 0.05) -> None:
    """Wait until the held platform is level again (``seconds`` in a row under ``tilt_deg``)."""
    quiet_since = [time.monotonic()]

    def level() -> bool:
        gt = monitor.get('sim/ground_truth')
        now = time.monotonic()
        if gt is None or math.degrees(abs(gt.platform_tilt)) > tilt_deg:
            quiet_since[0] = now
        return now - quiet_since[0] >= seconds
    wait_for(level, 120, interval=0.05, message=f'the platform level within {tilt_deg} deg for {seconds} s')
