"""Plausibility of the platform reference: only what sam-admittance can publish is applied.

sam-wbc takes sam-admittance's x_p^des, xd_p^des, xdd_p^des (``platform/reference``) as the
platform's state (docs/design.md §7). A finite but impossible reference (``[5, 5, 5]``, all zeros,
a value from another source) would be taken for the platform's state and the task forces
computed against it would throw the real platform. The admittance's own limits
(:class:`sam_admittance.AdmittanceConfig`, from sam.yaml, the config sam-wbc's latency replay
uses) and the rigging (:class:`sam_description.Rigging`) say what it can publish:

- **workspace**: the position lies in the platform box ``workspace_min .. workspace_max``
  (the admittance clips to it; its cable correction may leave it by a fraction of a step,
  :data:`WORKSPACE_TOLERANCE_M`);
- **cable range**: every cable length of the position (IK) lies in ``[length_min, length_max]``
  (the admittance never publishes another);
- **speed**: ``|xd| <= max_speed`` (the admittance's first limit);
- **acceleration**: ``|xdd| <= 2 max_speed / dt`` (its acceleration is the velocity change of
  one step, both velocities within the speed limit);
- **jump**: the position is within ``max_speed (elapsed + dt) + jump_tolerance_m`` of the last
  good one. Each admittance step moves the position by at most ``max_speed dt`` plus the force's
  own term ``tau dt^2 / (2 m)`` within the step (``jump_tolerance_m`` covers it: 5 mm is a
  2000 N force at 500 Hz); one step more than the elapsed time allows for stamps closer than dt
  (a late control step followed by a quick one). ``elapsed`` is the stamps' difference, and on
  the wall clock the arrival interval when it is larger (a stamp difference beyond the stamp
  tolerance or negative is two clocks, not a time: sam-admittance stamps a held reference with
  its own clock);
- **stamp**: the stamp is within ``stamp_tolerance_s`` of one of the clocks it may be on (the
  node's clock; the joint states' stamps, which the forces and so the references carry).

A reference the admittance really publishes can still fail the jump check: when it
re-anchors on the measured platform position (winches not following) or restarts from the
measured lengths. The stream after it is continuous, so :data:`REANCHOR_REFERENCES` consecutive
references each plausible after the previous one are accepted as the new stream
(:attr:`ReferenceCheck.reanchored` counts it); a single wrong value is followed by references
continuous with the last good one and is never accepted. A new writer (a restarted
sam-admittance, :class:`sam_node.ownership.SingleWriter`) is held to the same checks: it starts
from the measured platform position, where the last good reference had put the platform, and a
single message of another publisher is a new writer too.

No rclpy: numpy arrays in, a :class:`Verdict` out (the per-reference path computes on Python
floats).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from sam_admittance import AdmittanceConfig
from sam_description import Rigging

#: the rejection reasons, in the order they are checked (each a key of the diagnostics)
REASONS = ('workspace', 'cable range', 'speed', 'acceleration', 'stamp', 'jump')
#: how far [m] outside the platform box a published position may lie (the admittance's cable
#: correction after the box clip moves it by less than one step)
WORKSPACE_TOLERANCE_M = 1e-3
#: numerical tolerance [m] on the cable range (the admittance publishes lengths within it exactly)
CABLE_TOLERANCE_M = 1e-6
#: relative tolerance on the speed and acceleration limits (rounding of the admittance's clamp)
RELATIVE_TOLERANCE = 1e-6
#: consecutive references continuous among themselves that replace the last good one (a re-anchor)
REANCHOR_REFERENCES = 5
#: default of ``jump_tolerance_m`` [m] (the module doc)
JUMP_TOLERANCE_M = 0.005
#: default of ``stamp_tolerance_s`` [s]: a stalled admittance answers forces queued up to 1 s
#: before (its queue), which are the admittance's real state; a stamp seconds off is not
STAMP_TOLERANCE_S = 2.0


class Verdict(NamedTuple):
    """The outcome of one check: ``reason`` is '' for a plausible reference, else one of :data:`REASONS`."""

    reason: str
    detail: str = ''

    @property
    def ok(self) -> bool:
        return not self.reason


@dataclass(frozen=True)
class ReferenceLimits:
    """What sam-admittance can publish (frame ``hook``, SI units)."""

    workspace_min: np.ndarray  #: (3,) platform box [m]
    workspace_max: np.ndarray  #: (3,) [m]
    length_min: float  #: cable range [m]
    length_max: float  #: [m]
    max_speed: float  #: platform speed limit [m/s]
    dt: float  #: the admittance step [s]
    jump_tolerance_m: float = JUMP_TOLERANCE_M  #: allowed beyond the speed limit's travel [m]
    stamp_tolerance_s: float = STAMP_TOLERANCE_S  #: largest |stamp - clock| [s]; 0 = stamps not checked
    #: the box with its tolerance, the speed and acceleration bounds, as Python floats (the per-reference path)
    _box: tuple[tuple[float, float], ...] = field(init=False, repr=False, compare=False)
    _bounds: tuple[float, float] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        box = tuple((lo - WORKSPACE_TOLERANCE_M, hi + WORKSPACE_TOLERANCE_M)
                    for lo, hi in zip(np.asarray(self.workspace_min, dtype=float).tolist(),
                                      np.asarray(self.workspace_max, dtype=float).tolist(), strict=True))
        object.__setattr__(self, '_box', box)
        object.__setattr__(self, '_bounds', (self.max_speed * (1.0 + RELATIVE_TOLERANCE),
                                             2.0 * self.max_speed / self.dt * (1.0 + RELATIVE_TOLERANCE)))

    @classmethod
    def from_admittance(cls, config: AdmittanceConfig, rigging: Rigging, *,
                        jump_tolerance_m: float = JUMP_TOLERANCE_M,
                        stamp_tolerance_s: float = STAMP_TOLERANCE_S) -> ReferenceLimits:
        """The limits of the admittance ``config`` (``AdmittanceConfig.from_description``) and ``rigging``."""
        if not (math.isfinite(jump_tolerance_m) and jump_tolerance_m >= 0.0):
            raise ValueError(f'jump_tolerance_m = {jump_tolerance_m}: expected a finite value >= 0 m')
        if not (math.isfinite(stamp_tolerance_s) and stamp_tolerance_s >= 0.0):
            raise ValueError(f'stamp_tolerance_s = {stamp_tolerance_s}: expected a finite value >= 0 s')
        return cls(np.array(config.workspace_min, dtype=float), np.array(config.workspace_max, dtype=float),
                   float(rigging.length_min), float(rigging.length_max), float(config.max_speed),
                   float(config.dt), float(jump_tolerance_m), float(stamp_tolerance_s))


def check_state(x: np.ndarray, v: np.ndarray, a: np.ndarray, limits: ReferenceLimits, rigging: Rigging) -> Verdict:
    """Workspace, cable range, speed and acceleration of one reference (finite (3,) arrays).

    On Python floats: a reference arrives every control cycle, and numpy's per-call overhead
    would be most of the cost of nine numbers.
    """
    x0, x1, x2 = x.tolist() if isinstance(x, np.ndarray) else (float(c) for c in x)
    (lo0, hi0), (lo1, hi1), (lo2, hi2) = limits._box
    if not (lo0 <= x0 <= hi0 and lo1 <= x1 <= hi1 and lo2 <= x2 <= hi2):
        return Verdict('workspace', f'position {_fmt(x)} m outside the platform box '
                                    f'{_fmt(limits.workspace_min)} .. {_fmt(limits.workspace_max)} m')
    try:
        lengths, _ = rigging.ik_jacobian_single(x0, x1, x2)
    except ZeroDivisionError:  # at an attachment point: a cable of length 0
        lengths = [0.0, 0.0, 0.0]
    lmin, lmax = limits.length_min - CABLE_TOLERANCE_M, limits.length_max + CABLE_TOLERANCE_M
    if not all(lmin <= length <= lmax for length in lengths):
        return Verdict('cable range', f'position {_fmt(x)} m needs cables {_fmt(lengths)} m, outside '
                                      f'{limits.length_min:g} .. {limits.length_max:g} m')
    max_speed, max_acc = limits._bounds
    v0, v1, v2 = v.tolist() if isinstance(v, np.ndarray) else (float(c) for c in v)
    speed = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
    if speed > max_speed:
        return Verdict('speed', f'speed {speed:.4g} m/s above the admittance limit {limits.max_speed:g} m/s')
    a0, a1, a2 = a.tolist() if isinstance(a, np.ndarray) else (float(c) for c in a)
    acc = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
    if acc > max_acc:
        return Verdict('acceleration', f'acceleration {acc:.4g} m/s^2 above '
                                       f'{2.0 * limits.max_speed / limits.dt:.4g} m/s^2 (2 max_speed / dt)')
    return Verdict('')


def check_stamp(stamp_ns: int, clocks_ns: tuple[int, ...], limits: ReferenceLimits) -> Verdict:
    """The stamp within ``stamp_tolerance_s`` of one of ``clocks_ns`` (none given, or tolerance 0: not checked)."""
    if limits.stamp_tolerance_s <= 0.0 or not clocks_ns:
        return Verdict('')
    off = min(abs(stamp_ns - c) for c in clocks_ns) * 1e-9
    if off > limits.stamp_tolerance_s:
        return Verdict('stamp', f'stamp {stamp_ns * 1e-9:.3f} s is {off:.3f} s from the clock '
                                f'({", ".join(f"{c * 1e-9:.3f}" for c in clocks_ns)} s), beyond {limits.stamp_tolerance_s:g} s')
    return Verdict('')


def max_jump(elapsed_s: float, limits: ReferenceLimits) -> float:
    """The farthest [m] the admittance's position can move in ``elapsed_s`` (the module doc)."""
    return limits.max_speed * (max(elapsed_s, 0.0) + limits.dt) + limits.jump_tolerance_m


def elapsed(stamp_ns: int, last_stamp_ns: int, limits: ReferenceLimits, arrival_s: float | None = None) -> float:
    """The time [s] between two references: their stamps' difference (when it is one clock's:
    within 0 .. stamp tolerance, or 0 .. 1 s with the stamp check off), and the arrival
    interval ``arrival_s`` when it is larger (given on the wall clock only)."""
    d = (stamp_ns - last_stamp_ns) * 1e-9
    bound = limits.stamp_tolerance_s if limits.stamp_tolerance_s > 0.0 else 1.0
    t = d if 0.0 <= d <= bound else 0.0
    return max(t, arrival_s or 0.0)


@dataclass
class _Good:
    position: tuple[float, float, float]
    stamp_ns: int
    arrival_s: float | None


@dataclass
class ReferenceCheck:
    """The checks of one reference stream (module doc), with the last good reference and the counts."""

    limits: ReferenceLimits
    rigging: Rigging
    rejected: dict[str, int] = field(default_factory=dict)  #: per reason of :data:`REASONS`
    reanchored: int = 0  #: times a continuous new stream replaced the last good reference
    _good: _Good | None = field(default=None, repr=False)
    _candidate: _Good | None = field(default=None, repr=False)
    _run: int = field(default=0, repr=False)

    def check(self, x: np.ndarray, v: np.ndarray, a: np.ndarray, stamp_ns: int,
              clocks_ns: tuple[int, ...] = (), arrival_s: float | None = None) -> Verdict:
        """Check one finite reference; a plausible one becomes the last good one.

        Args:
            x, v, a: position [m], velocity [m/s], acceleration [m/s^2] (3,) in ``hook``.
            stamp_ns: its stamp [ns].
            clocks_ns: the clocks its stamp may be on [ns] (:func:`check_stamp`).
            arrival_s: its arrival time [s] on a monotonic clock, on the wall clock only (on
                simulation time every decision must follow from the stamps).
        """
        verdict = check_state(x, v, a, self.limits, self.rigging)
        if verdict.ok:
            verdict = check_stamp(stamp_ns, clocks_ns, self.limits)
        if verdict.ok and self._good is not None:
            verdict = self._jump(x, stamp_ns, arrival_s, self._good)
            if not verdict.ok:
                c = self._candidate
                self._run = self._run + 1 if c is not None and self._jump(x, stamp_ns, arrival_s, c).ok else 1
                self._candidate = _Good(_floats(x), stamp_ns, arrival_s)
                if self._run >= REANCHOR_REFERENCES:
                    self.reanchored += 1
                    verdict = Verdict('')
        if not verdict.ok:
            self.rejected[verdict.reason] = self.rejected.get(verdict.reason, 0) + 1
            return verdict
        self._good = _Good(_floats(x), stamp_ns, arrival_s)
        self._candidate, self._run = None, 0
        return verdict

    def _jump(self, x: np.ndarray, stamp_ns: int, arrival_s: float | None, last: _Good) -> Verdict:
        arrived = None if arrival_s is None or last.arrival_s is None else arrival_s - last.arrival_s
        t = elapsed(stamp_ns, last.stamp_ns, self.limits, arrived)
        (p0, p1, p2), (x0, x1, x2) = last.position, _floats(x)
        d = math.sqrt((x0 - p0) ** 2 + (x1 - p1) ** 2 + (x2 - p2) ** 2)
        bound = max_jump(t, self.limits)
        if d > bound:
            return Verdict('jump', f'position {_fmt(x)} m is {d * 1e3:.1f} mm from the last good one '
                                   f'{_fmt(last.position)} m; the admittance moves at most {bound * 1e3:.1f} mm '
                                   f'in {t * 1e3:.1f} ms')
        return Verdict('')


def _floats(x: np.ndarray) -> tuple[float, float, float]:
    x0, x1, x2 = x.tolist() if isinstance(x, np.ndarray) else (float(c) for c in x)
    return x0, x1, x2


def _fmt(v: np.ndarray | list[float] | tuple[float, ...]) -> str:
    return '[' + ', '.join(f'{float(c):.3f}' for c in v) + ']'
