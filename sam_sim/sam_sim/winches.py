"""Winch back-ends of the simulator: where the three actual cable lengths come from.

The physics only needs :class:`WinchBackend`: ``advance(dt)`` moves the winches to the end of
the step, ``cable_lengths()`` returns the actual lengths there. The platform translation is
prescribed by rigging FK of these lengths (docs/design.md §10), so a back-end fully defines the
platform's motion relative to the cable tripod.

- :class:`FrozenWinches`: brakes engaged, lengths constant (the paper's "winches off").
- :class:`IdealWinches`: each cable tracks a commanded length with the cable rate and
  acceleration limits of sam.yaml, no CAN (unit tests, the physics benchmark).
- The emulated EPOS4 bank (``sam_sim.epos4``) is the back-end of the real simulator; it
  satisfies the same protocol (see :mod:`sam_bringup.closed_loop` and :mod:`sam_sim.node`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol, runtime_checkable

import numpy as np

from sam_description import SamConfig, load_config

from .errors import SimInputError


@runtime_checkable
class WinchBackend(Protocol):
    """Anything that moves three cables in time steps."""

    def advance(self, dt: float) -> None:
        """Move the winches from t to t + dt [s]."""

    def cable_lengths(self) -> np.ndarray:
        """Actual cable lengths (3,) [m] at the current time."""


class FrozenWinches:
    """Three cables held at fixed lengths (brakes engaged, drives disabled)."""

    def __init__(self, lengths: np.ndarray) -> None:
        l = np.asarray(lengths, dtype=float)
        if l.shape != (3,) or not np.all(np.isfinite(l)) or np.any(l <= 0.0):
            raise SimInputError('lengths', lengths, 'three finite positive cable lengths [m]')
        self._lengths = l.copy()
        self._lengths.setflags(write=False)

    def advance(self, dt: float) -> None:
        return

    def cable_lengths(self) -> np.ndarray:
        return self._lengths


class IdealWinches:
    """Cables tracking commanded lengths within rate and acceleration limits (no CAN, no faults).

    Each cable is a double integrator driven by a time-optimal-like rule: accelerate towards
    the target at ``max_acceleration`` while respecting ``max_rate`` and the distance needed to
    stop, so the motion is smooth enough for the prescribed platform acceleration to stay
    bounded. Lengths are kept inside the cable range (the limit sensors' job on the robot).

    Args:
        lengths: initial lengths (3,) [m].
        config: constants (cable range, ``cable.max_rate``, motor acceleration limit).
        max_rate: cable rate limit [m/s] (default ``cable.max_rate``).
        max_acceleration: cable acceleration limit [m/s^2] (default: the motor's, through the gear
            and spool).
    """

    def __init__(self, lengths: np.ndarray, *, config: SamConfig | None = None,
                 max_rate: float | None = None, max_acceleration: float | None = None) -> None:
        cfg = config if config is not None else load_config()
        l = np.asarray(lengths, dtype=float)
        if l.shape != (3,) or not np.all(np.isfinite(l)):
            raise SimInputError('lengths', lengths, 'three finite cable lengths [m]')
        self.length_min, self.length_max = cfg.cable.length_min, cfg.cable.length_max
        self.max_rate = float(max_rate if max_rate is not None else cfg.cable.max_rate)
        acc = cfg.winch.motor_max_acceleration / cfg.winch.gear_ratio * cfg.winch.spool_radius
        self.max_acceleration = float(max_acceleration if max_acceleration is not None else acc)
        self._l = np.clip(l, self.length_min, self.length_max)
        self._v = np.zeros(3)
        self._target = self._l.copy()
        self._rate_ff = np.zeros(3)
        self.braked = False

    def command(self, lengths: np.ndarray, rates: np.ndarray | None = None) -> np.ndarray:
        """Set the target lengths (3,) [m] and a rate feed-forward [m/s].

        Returns the per-cable flags of the lengths that were clamped into the cable range.
        """
        l = np.asarray(lengths, dtype=float)
        if l.shape != (3,) or not np.all(np.isfinite(l)):
            raise SimInputError('lengths', lengths, 'three finite cable lengths [m]')
        self._target = np.clip(l, self.length_min, self.length_max)
        clamped = self._target != l
        self._rate_ff = np.zeros(3)
        if rates is not None:
            r = np.asarray(rates, dtype=float)
            if r.shape != (3,) or not np.all(np.isfinite(r)):
                raise SimInputError('rates', rates, 'three finite cable rates [m/s]')
            self._rate_ff = np.where(clamped, 0.0, np.clip(r, -self.max_rate, self.max_rate))
        return clamped

    def set_brake(self, engaged: bool) -> None:
        """Engage (lengths frozen, velocity zeroed) or release the brakes."""
        self.braked = bool(engaged)
        if self.braked:
            self._v[:] = 0.0

    def advance(self, dt: float) -> None:
        if self.braked:
            return
        err = self._target - self._l
        # rate that still allows stopping at the target: v^2 = 2 a |err|
        v_stop = np.sqrt(2.0 * self.max_acceleration * np.abs(err)) * np.sign(err)
        v_des = np.clip(v_stop + self._rate_ff, -self.max_rate, self.max_rate)
        # never overshoot within this step
        v_des = np.where(np.abs(v_des) * dt > np.abs(err), err / dt, v_des) if dt > 0 else v_des
        dv = np.clip(v_des - self._v, -self.max_acceleration * dt, self.max_acceleration * dt)
        self._v = self._v + dv
        self._l = np.clip(self._l + self._v * dt, self.length_min, self.length_max)
        at_stop = (self._l <= self.length_min) | (self._l >= self.length_max)
        self._v[at_stop] = 0.0

    def cable_lengths(self) -> np.ndarray:
        return self._l

    def cable_rates(self) -> np.ndarray:
        """Cable rates (3,) [m/s]."""
        return self._v


#: Winch back-ends the node and the closed loop can build by name.
WINCH_KINDS = ('epos4', 'frozen', 'ideal')
#: CAN interfaces the emulated drives can sit on, and their default channels.
CAN_DEFAULT_CHANNELS = {'virtual': 'sam', 'udp_multicast': '239.74.163.2:43113', 'remote': 'ws://127.0.0.1:54701/',
                        'socketcan': 'can0'}


def open_epos4_bank(lengths: np.ndarray, *, interface: str = 'virtual', channel: str | None = None,
                    config: SamConfig | None = None, clock: Callable[[], float] | None = None) -> WinchBackend:
    """Three emulated EPOS4 drives (``sam_sim.epos4.Epos4Bank``) on a CAN bus, at ``lengths`` [m].

    The bank is the owner of its bus and threads: call its ``close()`` when done. ``clock`` [s]
    times the drives' bus timers (default the wall clock).
    """
    from .epos4 import (
        Epos4Bank,  # the drives pull in canopen; not needed by the pure physics
    )

    if interface not in CAN_DEFAULT_CHANNELS:
        from .errors import SimConfigError

        raise SimConfigError('can_interface', interface, f'one of {sorted(CAN_DEFAULT_CHANNELS)}')
    ch = channel or CAN_DEFAULT_CHANNELS[interface]
    kwargs: dict = {} if config is None else {'config': config}
    if clock is not None:  # the drives' bus timers (heartbeats): e.g. simulated time
        kwargs['clock'] = clock
    return Epos4Bank.open(interface=interface, channel=ch, initial_lengths=np.asarray(lengths, dtype=float).tolist(),
                          **kwargs)
