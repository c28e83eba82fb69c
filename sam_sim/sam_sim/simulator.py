"""The simulator's step logic around the physics (no rclpy): commands, hold, disturbances.

:class:`Simulator` owns a :class:`~sam_sim.physics.SamPhysics` and decides, every step, which
arm torques are applied:

- the latest valid effort command while it is fresh (age <= ``command_timeout_s`` of sim time);
- otherwise the LWR's own behaviour when its external controller stops: gravity compensation
  plus a joint impedance around the configuration at the moment the command went missing
  (``hold_stiffness`` 0 gives pure gravity compensation).

It also applies the scheduled disturbances (:class:`Disturbances`): an external wrench on the
EE during a time window and a payload picked up at a given time. The ROS node and the
in-process closed loop both drive it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .errors import SimConfigError, SimInputError
from .physics import SamPhysics


def _vec(name: str, x: object, n: int) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise SimConfigError(name, np.asarray(x).tolist(), f'{n} finite numbers')
    return a


@dataclass(frozen=True)
class Disturbances:
    """Scheduled disturbances (times in sim time [s]).

    Attributes:
        ee_wrench: (6,) force [N] then torque [N m] at the EE origin, axes of ``world``.
        ee_wrench_start_s, ee_wrench_duration_s: the wrench acts on [start, start + duration).
        payload_mass: mass [kg] gripped at ``payload_time_s`` (0: none).
        payload_time_s: when the payload is picked up [s].
        payload_com_ee: (3,) payload COM in frame ``ee`` [m].
    """

    ee_wrench: np.ndarray = field(default_factory=lambda: np.zeros(6))
    ee_wrench_start_s: float = 0.0
    ee_wrench_duration_s: float = math.inf
    payload_mass: float = 0.0
    payload_time_s: float = math.inf
    payload_com_ee: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def validated(self) -> Disturbances:
        _vec('ee_wrench', self.ee_wrench, 6)
        _vec('payload_com_ee', self.payload_com_ee, 3)
        if not (math.isfinite(self.ee_wrench_start_s) and self.ee_wrench_start_s >= 0.0):
            raise SimConfigError('ee_wrench_start_s', self.ee_wrench_start_s, 'a time >= 0 s')
        if not self.ee_wrench_duration_s >= 0.0:
            raise SimConfigError('ee_wrench_duration_s', self.ee_wrench_duration_s, 'a duration >= 0 s (inf allowed)')
        if not (math.isfinite(self.payload_mass) and 0.0 <= self.payload_mass <= 20.0):
            raise SimConfigError('payload_mass', self.payload_mass, 'a mass in [0, 20] kg')
        if not self.payload_time_s >= 0.0:
            raise SimConfigError('payload_time_s', self.payload_time_s, 'a time >= 0 s (inf: never)')
        return self


@dataclass(frozen=True)
class HoldSettings:
    """What the arm does without a fresh command (the LWR's hold).

    Attributes:
        command_timeout_s: a command older than this (sim time) is stale [s], > 0.
        stiffness: joint stiffness around the held configuration [N m/rad], >= 0.
        damping: joint damping [N m s/rad], >= 0.
    """

    command_timeout_s: float = 0.05
    stiffness: float = 100.0
    damping: float = 10.0

    def validated(self) -> HoldSettings:
        if not (math.isfinite(self.command_timeout_s) and self.command_timeout_s > 0.0):
            raise SimConfigError('command_timeout_s', self.command_timeout_s, 'a timeout > 0 s')
        for name in ('stiffness', 'damping'):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise SimConfigError(f'hold_{name}', v, 'a finite value >= 0')
        return self


class Simulator:
    """Physics + command latch + hold + disturbances, stepped at the physics' fixed dt.

    Args:
        physics: the physics core (owns the winch back-end).
        disturbances: scheduled wrench / payload.
        hold: command timeout and the hold law.
    """

    def __init__(self, physics: SamPhysics, *, disturbances: Disturbances | None = None,
                 hold: HoldSettings | None = None) -> None:
        self.physics = physics
        self.disturbances = (disturbances or Disturbances()).validated()
        self.hold = (hold or HoldSettings()).validated()
        self._cmd: np.ndarray | None = None
        self._cmd_t = -math.inf
        self._q_hold: np.ndarray | None = None
        self.holding = True  #: the last step used the hold law
        self.hold_events = 0  #: how many times the arm went from commanded to held
        self.commands_rejected = 0
        self._payload_done = False
        self._wrench_on = False

    @property
    def t(self) -> float:
        return self.physics.t

    def command(self, tau: np.ndarray) -> None:
        """Latch arm torques (7,) [N m] received now (sim time); raises SimInputError if invalid."""
        a = np.asarray(tau, dtype=float)
        if a.shape != (7,) or not np.all(np.isfinite(a)):
            self.commands_rejected += 1
            raise SimInputError('effort command', a, '7 finite torques [N m]')
        self._cmd = a.copy()
        self._cmd_t = self.physics.t

    def command_age(self) -> float:
        """Sim time since the last valid command [s] (inf if none)."""
        return self.physics.t - self._cmd_t

    def arm_torques(self) -> np.ndarray:
        """Torques the next step applies (before the physics clamps them) [N m]."""
        fresh = self._cmd is not None and self.command_age() <= self.hold.command_timeout_s + 1e-12
        if fresh:
            self.holding = False
            self._q_hold = None
            return self._cmd  # type: ignore[return-value]
        if self._q_hold is None:
            self._q_hold = self.physics.q_arm.copy()
            if not self.holding:
                self.hold_events += 1
        self.holding = True
        return self.physics.hold_torque(self._q_hold, self.hold.stiffness, self.hold.damping)

    def _apply_disturbances(self) -> None:
        d, t = self.disturbances, self.physics.t
        on = d.ee_wrench_start_s <= t < d.ee_wrench_start_s + d.ee_wrench_duration_s and bool(np.any(d.ee_wrench))
        if on != self._wrench_on:
            self.physics.set_external_wrench(d.ee_wrench if on else np.zeros(6))
            self._wrench_on = on
        if not self._payload_done and d.payload_mass > 0.0 and t >= d.payload_time_s:
            self.physics.add_payload(d.payload_mass, d.payload_com_ee)
            self._payload_done = True

    def step(self) -> None:
        """One physics step with the torques of :meth:`arm_torques` and the disturbances due now."""
        self._apply_disturbances()
        self.physics.step(self.arm_torques())
